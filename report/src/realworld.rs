//! `spade-report realworld`: methods scored on real footage, where there is no ground truth.
//!
//! Per clip and method, from the input and the output alone:
//! - **saturated pixels removed**: of the input's saturated pixels (every channel >= `saturated`,
//!   0.95 by default: clipped glare), the share whose grey level the output brings down by at
//!   least 0.15, and the mean fall in grey level over all of them;
//! - **bright spots removed**: highlights that need not clip (largest channel >= 0.5, grey level
//!   0.15 or more above the mean of a window 20% of the short side across): the share brought
//!   down by 0.1 or more, and their mean fall;
//! - **outside**: PSNR of the output against the input over the pixels far from any highlight
//!   candidate (largest channel below 0.5, widened by 2% of the short side): a remover should
//!   leave them as they were (infinite PSNR: untouched);
//! - **flicker**: the warping error of the output along the input's own estimated flow
//!   (`spade_core::align::estimate`, frames t-1 -> t at 320 pixels on the short side, where
//!   forward and backward flow agree), beside the input's own: above the input's, the method
//!   adds flicker;
//! - **ms per frame**, decode to the last metric (the run-time side of error against run time).

use spade_core::Frame;
use spade_core::align::{self, FlowParams, Grey};
use spade_infer::methods::Method;
use spade_infer::pipeline::{self, RunOptions};
use spade_infer::working::{resize_area, working_dims};
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

#[derive(Clone, Debug)]
pub struct RealworldOptions {
    /// Every channel at least this: a saturated pixel.
    pub saturated: f32,
    /// At most this many frames of each clip.
    pub frames: usize,
    pub window: usize,
    pub overlap: usize,
}

impl Default for RealworldOptions {
    fn default() -> Self {
        RealworldOptions {
            saturated: 0.95,
            frames: 30,
            window: 16,
            overlap: 4,
        }
    }
}

/// One clip through one method.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct RealworldRow {
    pub clip: String,
    pub width: usize,
    pub height: usize,
    pub method: String,
    pub frames: u64,
    /// Share of all pixels that are saturated in the input.
    pub saturated_share: f64,
    /// Share of saturated pixels brought down by 0.15 or more.
    pub removed: f64,
    /// Mean fall in grey level over saturated pixels.
    pub mean_drop: f64,
    /// Share of all pixels that are bright spots: largest channel >= 0.5 and grey level 0.15 or
    /// more above the mean of a window 20% of the short side across (highlights that need not clip).
    pub spot_share: f64,
    /// Share of bright-spot pixels brought down by 0.1 or more, and their mean fall.
    pub spot_removed: f64,
    pub spot_drop: f64,
    /// How far bright-spot pixels lie from the surface colour around them (mean over channels of
    /// |pixel - mean colour of the spot-free, unsaturated pixels within `SURFACE_SIDE` of the
    /// short side|), in the input and in the output: a highlight removed to the surface's colour
    /// brings the output's gap near 0, one that is only dimmed (a grey or beige patch) does not.
    /// Spot pixels with under 10% of such neighbours are left out.
    pub surface_gap_input: f64,
    pub surface_gap_output: f64,
    /// PSNR against the input away from highlight candidates (dB; `None`: untouched, infinite).
    pub psnr_outside: Option<f64>,
    pub flicker_output: f64,
    pub flicker_input: f64,
    pub ms_per_frame: f64,
    /// Share of working-frame tiles the model left out (`None`: a method without sparse tiles).
    pub tiles_left_out: Option<f64>,
}

#[derive(Default)]
struct Acc {
    px: f64,
    sat: f64,
    removed: f64,
    drop: f64,
    spot: f64,
    spot_removed: f64,
    spot_drop: f64,
    gap_in: f64,
    gap_out: f64,
    gap_n: f64,
    out_sq: f64,
    out_n: f64,
    flick_o: f64,
    flick_i: f64,
    flick_n: f64,
}

const FLOW_SIDE: usize = 320;
const REMOVED_DROP: f32 = 0.15;
const CANDIDATE: f32 = 0.5;

fn grey(p: &[f32]) -> f32 {
    (p[0] + p[1] + p[2]) / 3.0
}

/// A summed-area table of one value per pixel: window sums in constant time.
struct Sat {
    w: usize,
    h: usize,
    s: Vec<f64>,
}

impl Sat {
    fn new(w: usize, h: usize, v: impl Iterator<Item = f64>) -> Sat {
        let mut s = vec![0.0f64; (w + 1) * (h + 1)];
        for (i, x) in v.enumerate() {
            let (px, py) = (i % w, i / w);
            s[(py + 1) * (w + 1) + px + 1] = x;
        }
        for y in 1..=h {
            let mut row = 0.0;
            for x in 1..=w {
                row += s[y * (w + 1) + x];
                s[y * (w + 1) + x] = s[(y - 1) * (w + 1) + x] + row;
            }
        }
        Sat { w, h, s }
    }

    /// Sum and pixel count of the (2r+1)^2 window around (x, y), clamped at the edges.
    fn window(&self, x: usize, y: usize, r: usize) -> (f64, usize) {
        let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(self.w));
        let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(self.h));
        let at = |x: usize, y: usize| self.s[y * (self.w + 1) + x];
        (at(x1, y1) + at(x0, y0) - at(x1, y0) - at(x0, y1), (x1 - x0) * (y1 - y0))
    }
}

/// Far from any pixel whose largest channel reaches `CANDIDATE`: true where nothing within
/// `r` pixels (a (2r+1)^2 window) does.
fn far_from_candidates(f: &Frame, r: usize) -> Vec<bool> {
    let (w, h) = f.dims();
    let bright = Sat::new(
        w,
        h,
        f.data()
            .chunks_exact(3)
            .map(|p| (p[0].max(p[1]).max(p[2]) >= CANDIDATE) as u8 as f64),
    );
    (0..w * h).map(|i| bright.window(i % w, i / w, r).0 < 0.5).collect()
}

/// Bright spots: largest channel >= 0.5 and grey level `SPOT_CONTRAST` or more above the mean of
/// the (2r+1)^2 window around it (clamped at the edges).
fn bright_spots(f: &Frame, r: usize) -> Vec<bool> {
    let (w, h) = f.dims();
    let g: Vec<f64> = f.data().chunks_exact(3).map(|p| grey(p) as f64).collect();
    let sat = Sat::new(w, h, g.iter().copied());
    f.data()
        .chunks_exact(3)
        .enumerate()
        .map(|(i, p)| {
            if p[0].max(p[1]).max(p[2]) < CANDIDATE {
                return false;
            }
            let (s, n) = sat.window(i % w, i / w, r);
            g[i] - s / n as f64 >= SPOT_CONTRAST as f64
        })
        .collect()
}

const SPOT_CONTRAST: f32 = 0.15;
const SPOT_DROP: f32 = 0.1;
/// The surface colour around a spot: the window's half side as a share of the short side.
const SURFACE_SIDE: f32 = 0.03;

/// Per spot pixel, the mean colour of the pixels within `r` (a (2r+1)^2 window) that are neither
/// spots nor saturated, where they are at least a tenth of the window (else, and off the spots,
/// `None`: only the spots' gap is scored).
fn surface_colour(f: &Frame, spots: &[bool], saturated: f32, r: usize) -> Vec<Option<[f32; 3]>> {
    let (w, h) = f.dims();
    let clean: Vec<bool> = f
        .data()
        .chunks_exact(3)
        .zip(spots)
        .map(|(p, &s)| !s && p[0].min(p[1]).min(p[2]) < saturated)
        .collect();
    let count = Sat::new(w, h, clean.iter().map(|&c| c as u8 as f64));
    let sums: Vec<Sat> = (0..3)
        .map(|c| {
            Sat::new(
                w,
                h,
                f.data()
                    .chunks_exact(3)
                    .zip(&clean)
                    .map(|(p, &k)| if k { p[c] as f64 } else { 0.0 }),
            )
        })
        .collect();
    (0..w * h)
        .map(|i| {
            if !spots[i] {
                return None;
            }
            let (x, y) = (i % w, i / w);
            let (n, all) = count.window(x, y, r);
            (n >= 0.1 * all as f64 && n > 0.0).then(|| std::array::from_fn(|c| (sums[c].window(x, y, r).0 / n) as f32))
        })
        .collect()
}

fn gap(p: &[f32], s: &[f32; 3]) -> f64 {
    (0..3).map(|c| (p[c] - s[c]).abs() as f64).sum::<f64>() / 3.0
}

fn small(f: &Frame) -> Frame {
    let (w, h) = f.dims();
    let (sw, sh) = working_dims(w, h, FLOW_SIDE as f32 / w.min(h) as f32);
    resize_area(f, sw, sh)
}

/// Mean absolute difference of `b` and `a` warped onto `b` where `valid`.
fn warp_error(a: &Frame, b: &Frame, field: &align::Field, valid: &[bool]) -> (f64, f64) {
    let (wa, inside) = align::warp(a, field);
    let mut s = 0.0;
    let mut n = 0.0;
    for (i, (p, q)) in wa.data().chunks_exact(3).zip(b.data().chunks_exact(3)).enumerate() {
        if valid[i] && inside[i] {
            s += ((p[0] - q[0]).abs() + (p[1] - q[1]).abs() + (p[2] - q[2]).abs()) as f64 / 3.0;
            n += 1.0;
        }
    }
    (s, n)
}

/// Run `method` over the first frames of `clip` and score it.
pub fn score_clip(clip: &Path, method: &mut dyn Method, opts: &RealworldOptions) -> anyhow::Result<RealworldRow> {
    let source = spade_core::FrameSource::open(clip)?;
    let (width, height) = (source.info().width, source.info().height);
    let mut frames = source.take(opts.frames.max(1));
    let mut acc = Acc::default();
    let r = (width.min(height) as f32 * 0.02).round() as usize;
    let mut prev: Option<(Frame, Frame)> = None; // small input, small output
    let params = FlowParams::default();
    let t0 = Instant::now();
    let run_opts = RunOptions {
        window: opts.window,
        overlap: opts.overlap,
        skip_clean: None,
        ..Default::default()
    };
    let summary = pipeline::run(&mut frames, method, &run_opts, &AtomicBool::new(false), &mut |e| {
        let (inp, out) = (e.input, &e.output);
        let far = far_from_candidates(inp, r);
        let spots = bright_spots(inp, (width.min(height) as f32 * 0.1).round().max(1.0) as usize);
        let surface = surface_colour(
            inp,
            &spots,
            opts.saturated,
            (width.min(height) as f32 * SURFACE_SIDE).round().max(1.0) as usize,
        );
        for (i, (p, q)) in inp.data().chunks_exact(3).zip(out.data().chunks_exact(3)).enumerate() {
            acc.px += 1.0;
            if p[0].min(p[1]).min(p[2]) >= opts.saturated {
                acc.sat += 1.0;
                let d = grey(p) - grey(q);
                acc.drop += d as f64;
                if d >= REMOVED_DROP {
                    acc.removed += 1.0;
                }
            }
            if spots[i] {
                acc.spot += 1.0;
                let d = grey(p) - grey(q);
                acc.spot_drop += d as f64;
                if d >= SPOT_DROP {
                    acc.spot_removed += 1.0;
                }
                if let Some(sc) = &surface[i] {
                    acc.gap_in += gap(p, sc);
                    acc.gap_out += gap(q, sc);
                    acc.gap_n += 1.0;
                }
            }
            if far[i] {
                for c in 0..3 {
                    acc.out_sq += ((p[c] - q[c]) as f64).powi(2);
                }
                acc.out_n += 3.0;
            }
        }
        let (si, so) = (small(inp), small(out));
        if let Some((pi, po)) = &prev {
            let (ga, gb) = (Grey::luma(pi), Grey::luma(&si));
            // Flow from frame t to t-1: out_t(x) is compared with out_{t-1}(x + f(x)).
            let back = align::estimate(&gb, &ga, None, None, &params);
            let fwd = align::estimate(&ga, &gb, None, None, &params);
            let valid = align::consistent(&back, &fwd);
            let (fo, n) = warp_error(po, &so, &back, &valid);
            let (fi, _) = warp_error(pi, &si, &back, &valid);
            acc.flick_o += fo;
            acc.flick_i += fi;
            acc.flick_n += n;
        }
        prev = Some((si, so));
        Ok(())
    });
    let summary = summary.map_err(|e| anyhow::anyhow!("{}: {e}", clip.display()))?;
    let ms = t0.elapsed().as_secs_f64() * 1e3 / summary.frames.max(1) as f64;
    let mse = acc.out_sq / acc.out_n.max(1.0);
    Ok(RealworldRow {
        clip: clip.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        width,
        height,
        method: method.name(),
        frames: summary.frames,
        saturated_share: acc.sat / acc.px.max(1.0),
        removed: if acc.sat > 0.0 { acc.removed / acc.sat } else { 0.0 },
        mean_drop: if acc.sat > 0.0 { acc.drop / acc.sat } else { 0.0 },
        spot_share: acc.spot / acc.px.max(1.0),
        spot_removed: if acc.spot > 0.0 { acc.spot_removed / acc.spot } else { 0.0 },
        spot_drop: if acc.spot > 0.0 { acc.spot_drop / acc.spot } else { 0.0 },
        surface_gap_input: acc.gap_in / acc.gap_n.max(1.0),
        surface_gap_output: acc.gap_out / acc.gap_n.max(1.0),
        psnr_outside: (mse > 0.0).then(|| 10.0 * (1.0 / mse).log10()),
        flicker_output: acc.flick_o / acc.flick_n.max(1.0),
        flicker_input: acc.flick_i / acc.flick_n.max(1.0),
        ms_per_frame: ms,
        tiles_left_out: method
            .tile_stats()
            .filter(|t| t.run + t.skipped > 0)
            .map(|t| t.skipped as f64 / (t.run + t.skipped) as f64),
    })
}

/// The rows as a markdown table.
pub fn markdown(rows: &[RealworldRow]) -> String {
    let mut s = String::from(
        "| clip | size | method | frames | saturated px | removed (fell >= 0.15) | mean fall | bright spots | removed (fell >= 0.1) | mean fall | gap to surface colour out / in | PSNR outside (dB) | flicker out / in | ms / frame | tiles left out |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        s.push_str(&format!(
            "| {} | {}x{} | {} | {} | {:.2}% | {:.1}% | {:.3} | {:.2}% | {:.1}% | {:.3} | {:.3} / {:.3} | {} | {:.4} / {:.4} | {:.0} | {} |\n",
            r.clip,
            r.width,
            r.height,
            r.method,
            r.frames,
            100.0 * r.saturated_share,
            100.0 * r.removed,
            r.mean_drop,
            100.0 * r.spot_share,
            100.0 * r.spot_removed,
            r.spot_drop,
            r.surface_gap_output,
            r.surface_gap_input,
            r.psnr_outside.map_or("untouched".into(), |p| format!("{p:.1}")),
            r.flicker_output,
            r.flicker_input,
            r.ms_per_frame,
            r.tiles_left_out.map_or("-".into(), |t| format!("{:.0}%", 100.0 * t))
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bright_spots_stand_out_from_their_surroundings() {
        // A dark frame with a 3x3 spot, and a uniformly white half (a wall, not a highlight).
        let mut f = Frame::filled(40, 20, [0.1, 0.1, 0.1]);
        for y in 0..20 {
            for x in 30..40 {
                f.set_pixel(x, y, [0.9, 0.9, 0.9]);
            }
        }
        for y in 9..12 {
            for x in 9..12 {
                f.set_pixel(x, y, [0.8, 0.7, 0.7]);
            }
        }
        let s = bright_spots(&f, 4);
        assert!(s[10 * 40 + 10]);
        assert!(!s[10 * 40 + 38] && !s[0] && !s[10 * 40 + 20]);
    }

    #[test]
    fn a_method_that_removes_spots_scores_and_one_that_does_not_does_not() {
        let d = tempfile::tempdir().unwrap();
        let dir = d.path().join("clip");
        std::fs::create_dir(&dir).unwrap();
        for i in 0..3 {
            let mut f = Frame::filled(64, 48, [0.2, 0.15, 0.1]);
            for y in 20..26 {
                for x in 20 + i..26 + i {
                    f.set_pixel(x, y, [1.0, 1.0, 1.0]);
                }
            }
            spade_core::image_io::write_png(dir.join(format!("{:04}.png", i + 1)), &f, spade_core::image_io::PngDepth::Eight).unwrap();
        }
        struct Flatten;
        impl Method for Flatten {
            fn kind(&self) -> spade_infer::methods::MethodKind {
                spade_infer::methods::MethodKind::Frame
            }
            fn process(&mut self, frames: &[Frame]) -> Result<Vec<Frame>, spade_infer::methods::MethodError> {
                Ok(frames.iter().map(|f| f.map(|v| v.min(0.3))).collect())
            }
        }
        /// Every bright pixel set to the surface colour.
        struct Fill([f32; 3]);
        impl Method for Fill {
            fn kind(&self) -> spade_infer::methods::MethodKind {
                spade_infer::methods::MethodKind::Frame
            }
            fn process(&mut self, frames: &[Frame]) -> Result<Vec<Frame>, spade_infer::methods::MethodError> {
                Ok(frames
                    .iter()
                    .map(|f| {
                        let mut g = f.clone();
                        for p in g.data_mut().chunks_exact_mut(3) {
                            if p[0] > 0.5 {
                                p.copy_from_slice(&self.0);
                            }
                        }
                        g
                    })
                    .collect())
            }
        }
        let opts = RealworldOptions::default();
        let id = score_clip(&dir, &mut spade_infer::methods::Identity, &opts).unwrap();
        assert_eq!((id.frames, id.removed, id.spot_removed, id.psnr_outside), (3, 0.0, 0.0, None));
        assert!(id.saturated_share > 0.01 && id.spot_share > 0.01);
        let fl = score_clip(&dir, &mut Flatten, &opts).unwrap();
        assert_eq!((fl.removed, fl.spot_removed), (1.0, 1.0));
        // The spot (white on brown) dimmed to grey 0.3 is nearer its surface but not on it; the
        // identity's gap is the input's; filled with the surface colour, no gap.
        assert!(
            id.surface_gap_input > 0.5 && id.surface_gap_output == id.surface_gap_input,
            "{id:?}"
        );
        assert!((fl.surface_gap_output - (0.1 + 0.15 + 0.2) / 3.0).abs() < 0.01, "{fl:?}");
        let fill = score_clip(&dir, &mut Fill([0.2, 0.15, 0.1]), &opts).unwrap();
        assert!(
            fill.surface_gap_output < 0.01 && fill.surface_gap_input == id.surface_gap_input,
            "{fill:?}"
        );
        assert!((fl.mean_drop - 0.7).abs() < 1e-3, "{}", fl.mean_drop);
        // Away from the spot nothing changed (all below 0.3 already).
        assert_eq!(fl.psnr_outside, None);
    }

    #[test]
    fn far_from_candidates_is_a_dilation() {
        let mut f = Frame::filled(20, 10, [0.2, 0.2, 0.2]);
        f.set_pixel(5, 5, [0.9, 0.9, 0.9]);
        let far = far_from_candidates(&f, 2);
        assert!(!far[5 * 20 + 5] && !far[3 * 20 + 7] && !far[7 * 20 + 3]);
        assert!(far[5 * 20 + 8] && far[2 * 20 + 5] && far[0]);
    }
}
