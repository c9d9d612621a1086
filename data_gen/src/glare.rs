//! Glare statistics of a rendered pair (SPADE-2): how much of the object the input's highlights
//! clip, how much of that some neighbouring frame shows unclipped (what time can recover), and
//! how large the highlights are. Measured on the 8-bit input before camera artefacts, with the
//! exact flow of the render; definitions in [`spade_core::dataset::GlareStats`].

use spade_core::Frame;
use spade_core::dataset::GlareStats;
use spade_core::flow::Flow;

/// The farthest neighbour searched for `frames_to_uncover`.
pub const MAX_UNCOVER: usize = 16;
/// Forward-backward consistency: a step whose round trip misses by more than this (pixels) is an
/// occlusion, and the track ends there.
pub const CONSISTENCY_PX: f32 = 1.0;

/// Every channel rounds to 255 in the 8-bit input.
pub fn saturated(f: &Frame, x: usize, y: usize) -> bool {
    f.pixel(x, y).iter().all(|&v| v >= 254.5 / 255.0)
}

/// Bilinear sample of one flow direction (`forward`: the B, A channels), clamped to the frame.
fn flow_at(f: &Flow, x: f32, y: f32, forward: bool) -> [f32; 2] {
    let (w, h) = (f.width, f.height);
    let x = x.clamp(0.0, (w - 1) as f32);
    let y = y.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let o = if forward { 2 } else { 0 };
    let g = |xx: usize, yy: usize| {
        let d = f.data[yy * w + xx];
        [d[o], d[o + 1]]
    };
    let (a, b, c, d) = (g(x0, y0), g(x1, y0), g(x0, y1), g(x1, y1));
    std::array::from_fn(|i| (a[i] * (1.0 - fx) + b[i] * fx) * (1.0 - fy) + (c[i] * (1.0 - fx) + d[i] * fx) * fy)
}

/// The statistics of one sequence. `masks[t]` is the object mask of frame t (row-major);
/// `flows[t]` the exact flow of frame t. Without flow (a render without `--flow`) nothing is
/// recoverable by definition and the shares are 0.
pub fn stats(spec: &[Frame], masks: &[Vec<bool>], flows: Option<&[Flow]>) -> GlareStats {
    let n = spec.len();
    let (w, h) = spec[0].dims();
    let sat: Vec<Vec<bool>> = spec
        .iter()
        .zip(masks)
        .map(|(f, m)| (0..w * h).map(|i| m[i] && saturated(f, i % w, i / w)).collect())
        .collect();
    let object: usize = masks.iter().map(|m| m.iter().filter(|&&b| b).count()).sum();
    let n_sat: usize = sat.iter().map(|s| s.iter().filter(|&&b| b).count()).sum();
    // Mean area of 4-connected saturated regions.
    let (mut regions, mut area) = (0usize, 0usize);
    for s in &sat {
        let r = spade_core::motion::regions(s, w, h);
        regions += r.len();
        area += r.iter().map(Vec::len).sum::<usize>();
    }
    let mut within4 = 0usize;
    let mut within8 = 0usize;
    let mut uncover: Vec<usize> = Vec::with_capacity(n_sat);
    if let Some(flows) = flows {
        for t in 0..n {
            for i in 0..w * h {
                if !sat[t][i] {
                    continue;
                }
                let first = [true, false]
                    .iter()
                    .filter_map(|&fwd| first_unsaturated(&sat, masks, flows, t, i, fwd))
                    .min();
                if let Some(k) = first {
                    within4 += (k <= 4) as usize;
                    within8 += (k <= 8) as usize;
                    uncover.push(k);
                }
            }
        }
    }
    let frames_to_uncover = if n_sat > 0 && uncover.len() * 2 > n_sat {
        // The median over all saturated pixels, those never uncovered counting as beyond 16.
        uncover.sort_unstable();
        Some(uncover[n_sat / 2] as f64)
    } else {
        None
    };
    let share = |k: usize| if n_sat == 0 { 0.0 } else { k as f64 / n_sat as f64 };
    GlareStats {
        saturated: if object == 0 { 0.0 } else { n_sat as f64 / object as f64 },
        recoverable_4: share(within4),
        recoverable_8: share(within8),
        mean_highlight_px: if regions == 0 { 0.0 } else { area as f64 / regions as f64 },
        frames_to_uncover,
    }
}

/// Follow the surface point under pixel `i` of frame `t` one frame at a time (forward or
/// backward) and return the first step k <= MAX_UNCOVER at which it lands on an unsaturated
/// object pixel; None when the track leaves the frame or the object, is occluded, or stays
/// saturated.
fn first_unsaturated(sat: &[Vec<bool>], masks: &[Vec<bool>], flows: &[Flow], t: usize, i: usize, forward: bool) -> Option<usize> {
    let (w, h) = (flows[0].width, flows[0].height);
    let n = sat.len();
    let (mut x, mut y) = ((i % w) as f32, (i / w) as f32);
    let mut cur = t;
    for k in 1..=MAX_UNCOVER {
        let next = if forward {
            if cur + 1 >= n {
                return None;
            }
            cur + 1
        } else {
            cur.checked_sub(1)?
        };
        let d = flow_at(&flows[cur], x, y, forward);
        let (nx, ny) = (x + d[0], y + d[1]);
        if nx < -0.5 || ny < -0.5 || nx > w as f32 - 0.5 || ny > h as f32 - 0.5 {
            return None;
        }
        // Round trip: the next frame's flow back should bring us home.
        let back = flow_at(&flows[next], nx, ny, !forward);
        if ((nx + back[0] - x).powi(2) + (ny + back[1] - y).powi(2)).sqrt() > CONSISTENCY_PX {
            return None;
        }
        let j = (ny.round().clamp(0.0, (h - 1) as f32) as usize) * w + nx.round().clamp(0.0, (w - 1) as f32) as usize;
        if !masks[next][j] {
            return None;
        }
        if !sat[next][j] {
            return Some(k);
        }
        (x, y, cur) = (nx, ny, next);
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 32x8 strip, all object; a 4x4 white square that moves `speed` pixels a frame across a
    /// grey surface that itself does not move (flow zero): the camera is still, the light moves.
    fn moving_highlight(frames: usize, speed: usize) -> (Vec<Frame>, Vec<Vec<bool>>, Vec<Flow>) {
        let (w, h) = (32, 8);
        let spec = (0..frames)
            .map(|t| {
                let mut f = Frame::filled(w, h, [0.5; 3]);
                for y in 2..6 {
                    for x in 0..4 {
                        f.set_pixel((2 + t * speed + x) % w, y, [1.0; 3]);
                    }
                }
                f
            })
            .collect();
        (spec, vec![vec![true; w * h]; frames], vec![Flow::zeros(w, h); frames])
    }

    #[test]
    fn a_highlight_that_moves_its_width_in_four_frames_is_recoverable_within_four() {
        let (s, m, f) = moving_highlight(12, 1);
        let g = stats(&s, &m, Some(&f));
        assert!((g.saturated - 16.0 / 256.0).abs() < 1e-12, "{g:?}");
        assert_eq!(g.mean_highlight_px, 16.0);
        assert_eq!(
            g.recoverable_4, 1.0,
            "every pixel of a 4-wide square moving 1 px/frame is off it within 4 frames"
        );
        assert_eq!(g.recoverable_8, 1.0);
        assert!(g.frames_to_uncover.unwrap() >= 1.0 && g.frames_to_uncover.unwrap() <= 4.0);
    }

    #[test]
    fn a_highlight_that_does_not_move_is_never_recoverable() {
        let (s, m, f) = moving_highlight(10, 0);
        let g = stats(&s, &m, Some(&f));
        assert!(g.saturated > 0.0);
        assert_eq!((g.recoverable_4, g.recoverable_8, g.frames_to_uncover), (0.0, 0.0, None));
        // Without flow nothing is recoverable by definition.
        let g = stats(&s, &m, None);
        assert_eq!(g.recoverable_8, 0.0);
    }

    #[test]
    fn no_glare_no_object_and_a_single_frame_are_zeros_not_nan() {
        let f = Frame::filled(8, 8, [0.9; 3]);
        let g = stats(std::slice::from_ref(&f), &[vec![true; 64]], Some(&[Flow::zeros(8, 8)]));
        assert_eq!((g.saturated, g.recoverable_8, g.mean_highlight_px), (0.0, 0.0, 0.0));
        let white = Frame::filled(8, 8, [1.0; 3]);
        let g = stats(&[white.clone(), white], &[vec![false; 64], vec![false; 64]], None);
        assert_eq!(g.saturated, 0.0, "saturated background is not glare");
    }

    #[test]
    fn tracks_end_at_occlusions_and_at_the_object_edge() {
        // The surface moves 3 px/frame to the right; the highlight stays put, so the point under
        // it would be uncovered in frame 2. But the flow of frame 1 points back elsewhere (an
        // occlusion): the forward track breaks, and the backward one leaves the object.
        let (w, h) = (16, 4);
        let mut spec = vec![Frame::filled(w, h, [0.4; 3]); 3];
        for f in &mut spec {
            for y in 0..h {
                f.set_pixel(5, y, [1.0; 3]);
            }
        }
        let mut flows = vec![Flow::zeros(w, h); 3];
        for f in &mut flows {
            for d in &mut f.data {
                *d = [-3.0, 0.0, 3.0, 0.0];
            }
        }
        let masks = vec![vec![true; w * h]; 3];
        let ok = stats(&spec, &masks, Some(&flows));
        assert_eq!(ok.recoverable_4, 1.0, "{ok:?}");
        for d in &mut flows[1].data {
            *d = [5.0, 0.0, 3.0, 0.0];
        }
        for d in &mut flows[2].data {
            *d = [5.0, 0.0, 3.0, 0.0];
        }
        let broken = stats(&spec, &masks, Some(&flows));
        assert!(broken.recoverable_4 < ok.recoverable_4, "{broken:?}");
    }
}
