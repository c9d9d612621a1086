//! Dense variational optical flow: TV-L1 (Zach, Pock and Bischof 2007; the duality-based scheme
//! as in Wedel et al. 2009 and Sánchez, Meinhardt-Llopis and Facciolo, IPOL 2013), with a
//! per-pixel confidence on the data term and an optional prior flow.
//!
//! The energy minimised at every pyramid level (coarse to fine, a few warps each) is
//!
//! ```text
//!   sum_x |grad (u - prior)(x)|  +  lambda * c(x) * |I1(x + u(x)) - I0(x)|
//! ```
//!
//! where `c` is the confidence (for instance 1 - the frame model's highlight map, 0 outside
//! frame B). Where `c` is 0 the data term is silent and the total variation alone decides: the
//! flow is carried in from the surface around, instead of Lucas-Kanade's window averaging whatever
//! the glare's edge says. With a `prior` (the motion model's homographies, say) it is the
//! *difference* from the prior that is carried in, so a plane's perspective flow is kept under the
//! glare and only the prior's error around it is corrected.
//!
//! Images are taken in [0, 1] and scaled to [0, 255] inside, so that [`TvL1Params::default`]'s
//! `lambda` reads as in the literature.
use crate::align::{Field, Grey};
use crate::motion::{FillParams, Homography, RingParams, StepFrame};

/// The estimator's settings ([`Default`]: those measured in docs/aligned.md).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TvL1Params {
    /// Weight of the data term (intensities in [0, 255]).
    pub lambda: f32,
    /// Coupling between the flow and its auxiliary variable (smaller: closer to the energy).
    pub theta: f32,
    /// Dual step (<= 0.25 for convergence).
    pub tau: f32,
    /// Warps (relinearisations) per level.
    pub warps: usize,
    /// Primal-dual iterations per warp.
    pub iterations: usize,
    /// Coarsest level: halve while the short side stays at or above this.
    pub min_side: usize,
    /// Box blur radius applied to both frames first (sensor noise, compression blocks).
    pub smooth: usize,
    /// Edge-aware total variation: the smoothness weighs exp(-edge * |grad a|^0.5) (a in [0, 1])
    /// at each pixel, so the flow may change where frame A has an edge (an object's outline)
    /// rather than carry the background's motion into a flat surface. 0: plain TV.
    pub edge: f32,
}

impl Default for TvL1Params {
    fn default() -> Self {
        TvL1Params {
            lambda: 0.15,
            theta: 0.3,
            tau: 0.25,
            warps: 5,
            iterations: 30,
            min_side: 16,
            smooth: 1,
            edge: 0.0,
        }
    }
}

/// Dense flow from `a` to `b` (where each pixel of `a` lies in `b`), minimising TV-L1 with the
/// data term weighted by `conf_a` at the pixel times `conf_b` where the flow lands in `b` (each in
/// [0, 1]; none: 1 everywhere) and the total variation taken of the difference from `prior`
/// (none: of the flow itself). The prior also starts the coarsest level.
// Per-pixel arithmetic over parallel planes reads clearest indexed.
#[allow(clippy::needless_range_loop)]
pub fn estimate(a: &Grey, b: &Grey, (conf_a, conf_b): (Option<&Grey>, Option<&Grey>), prior: Option<&Field>, p: &TvL1Params) -> Field {
    assert_eq!(
        (a.width, a.height),
        (b.width, b.height),
        "tvl1::estimate: frames of different sizes"
    );
    for c in [conf_a, conf_b].into_iter().flatten() {
        assert_eq!((c.width, c.height), (a.width, a.height), "tvl1::estimate: confidence size");
    }
    if let Some(f) = prior {
        assert_eq!((f.width, f.height), (a.width, a.height), "tvl1::estimate: prior size");
    }
    // Both frames stretched together to [0, 255] (a dark surface's texture counts as much as a
    // bright one's: the data term is not contrast invariant), then blurred.
    let (lo, hi) = a
        .data
        .iter()
        .chain(&b.data)
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    let gain = if hi - lo > 1e-6 { 255.0 / (hi - lo) } else { 0.0 };
    let scaled = |g: &Grey| Grey {
        data: crate::align::box_blur(g, p.smooth).data.iter().map(|v| (v - lo) * gain).collect(),
        ..g.clone()
    };
    let pa = smoothed_pyramid(&scaled(a), p.min_side);
    let pb = smoothed_pyramid(&scaled(b), p.min_side);
    let pc = conf_a.map(|c| crate::align::pyramid(c, p.min_side));
    let pcb = conf_b.map(|c| crate::align::pyramid(c, p.min_side));
    let levels = pa.len();
    let pp: Option<Vec<Field>> = prior.map(|f| {
        let mut v = vec![f.clone()];
        for l in 1..levels {
            let next = v[l - 1].downsample_to(pa[l].width, pa[l].height);
            v.push(next);
        }
        v
    });
    let coarsest = &pa[levels - 1];
    let mut f = match &pp {
        Some(v) => v[levels - 1].clone(),
        None => Field::zeros(coarsest.width, coarsest.height),
    };
    for level in (0..levels).rev() {
        let (ga, gb) = (&pa[level], &pb[level]);
        let (w, h) = (ga.width, ga.height);
        if (f.width, f.height) != (w, h) {
            f = f.upsample_to(w, h);
        }
        let n = w * h;
        let zero = Field::zeros(w, h);
        let prior = pp.as_ref().map_or(&zero, |v| &v[level]);
        // Gradient of b, once per level (central differences), warped with b at every warp.
        let (bx, by) = gradient(&gb.data, w, h);
        let (gbx, gby) = (Grey { data: bx, ..gb.clone() }, Grey { data: by, ..gb.clone() });
        // The smoothness weights (Chambolle's projection onto |p| <= g).
        let g: Vec<f32> = if p.edge > 0.0 {
            let (ax, ay) = gradient(&ga.data, w, h);
            ax.iter()
                .zip(&ay)
                .map(|(x, y)| (-p.edge * ((x * x + y * y).sqrt() / 255.0).sqrt()).exp().max(1e-3))
                .collect()
        } else {
            vec![1.0; n]
        };
        // Dual variables of the two flow components' total variation.
        let mut dual = [vec![0.0f32; n], vec![0.0f32; n], vec![0.0f32; n], vec![0.0f32; n]];
        let (mut iw, mut ix, mut iy, mut rho_c, mut grad2, mut lt) = (
            vec![0.0f32; n],
            vec![0.0f32; n],
            vec![0.0f32; n],
            vec![0.0f32; n],
            vec![0.0f32; n],
            vec![0.0f32; n],
        );
        let lt0 = p.lambda * p.theta;
        for _ in 0..p.warps {
            for y in 0..h {
                for x in 0..w {
                    let i = y * w + x;
                    let (px, py) = (x as f32 + f.u[i], y as f32 + f.v[i]);
                    let inside = px >= 0.0 && py >= 0.0 && px <= (w - 1) as f32 && py <= (h - 1) as f32;
                    iw[i] = gb.sample(px, py);
                    ix[i] = gbx.sample(px, py);
                    iy[i] = gby.sample(px, py);
                    grad2[i] = ix[i] * ix[i] + iy[i] * iy[i];
                    rho_c[i] = iw[i] - ix[i] * f.u[i] - iy[i] * f.v[i] - ga.data[i];
                    let c = if inside {
                        pc.as_ref().map_or(1.0, |c| c[level].data[i]) * pcb.as_ref().map_or(1.0, |c| c[level].sample(px, py))
                    } else {
                        0.0
                    };
                    lt[i] = lt0 * c;
                }
            }
            let (mut vu, mut vv) = (vec![0.0f32; n], vec![0.0f32; n]);
            for _ in 0..p.iterations {
                // The data term's pointwise minimiser (thresholding).
                for i in 0..n {
                    let rho = rho_c[i] + ix[i] * f.u[i] + iy[i] * f.v[i];
                    let (l, g2) = (lt[i], grad2[i]);
                    let (du, dv) = if rho < -l * g2 {
                        (l * ix[i], l * iy[i])
                    } else if rho > l * g2 {
                        (-l * ix[i], -l * iy[i])
                    } else if g2 > 1e-10 {
                        (-rho * ix[i] / g2, -rho * iy[i] / g2)
                    } else {
                        (0.0, 0.0)
                    };
                    vu[i] = f.u[i] + du;
                    vv[i] = f.v[i] + dv;
                }
                // The total variation's step (Chambolle's projection), on the difference from the
                // prior.
                let [p1, p2, p3, p4] = &mut dual;
                let du = divergence(p1, p2, w, h);
                let dv = divergence(p3, p4, w, h);
                for i in 0..n {
                    f.u[i] = vu[i] + p.theta * du[i];
                    f.v[i] = vv[i] + p.theta * dv[i];
                }
                let ru: Vec<f32> = f.u.iter().zip(&prior.u).map(|(a, b)| a - b).collect();
                let rv: Vec<f32> = f.v.iter().zip(&prior.v).map(|(a, b)| a - b).collect();
                dual_step(&ru, (p1, p2), &g, (w, h), p.tau / p.theta);
                dual_step(&rv, (p3, p4), &g, (w, h), p.tau / p.theta);
            }
            f.u = crate::align::median3(&f.u, w, h);
            f.v = crate::align::median3(&f.v, w, h);
        }
    }
    f
}

/// What [`step`] does under glare after TV-L1: nothing, the motion model's fill
/// (`motion::fill`, blocks of planes), or each glare region's ring plane (`motion::fill_rings`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StepFill {
    Plain,
    Model(FillParams),
    Rings(RingParams),
}

impl TvL1Params {
    /// A short name of the settings that change the flow, for cache files
    /// (`l0.15t0.3w2i10m16s1e0`).
    pub fn tag(&self) -> String {
        format!(
            "l{}t{}w{}i{}m{}s{}e{}",
            self.lambda, self.theta, self.warps, self.iterations, self.min_side, self.smooth, self.edge
        )
    }
}

/// The flows between neighbouring frames a and b both ways, a -> b and b -> a, by TV-L1 on the
/// frame model's estimates with each frame's confidence (1 - highlight map) on its data term:
/// what `motion::step` does with Lucas-Kanade, with the total variation carrying the flow
/// across glare; then each filled under its frame's glare as `fill` says. Flows to farther
/// frames chain these steps (`align::chain_by`).
pub fn step(a: &StepFrame, b: &StepFrame, p: &TvL1Params, fill: &StepFill) -> (Field, Field) {
    // The two directions are independent: on two threads where there are two.
    let (ab, ba) = rayon::join(
        || estimate(a.grey, b.grey, (Some(a.conf), Some(b.conf)), None, p),
        || estimate(b.grey, a.grey, (Some(b.conf), Some(a.conf)), None, p),
    );
    match fill {
        StepFill::Plain => (ab, ba),
        StepFill::Model(fp) => (
            crate::motion::fill(a.grey, &ab, &ba, a.unsure, fp),
            crate::motion::fill(b.grey, &ba, &ab, b.unsure, fp),
        ),
        StepFill::Rings(rp) => rayon::join(
            || crate::motion::fill_rings(&ab, &ba, a.unsure, rp),
            || crate::motion::fill_rings(&ba, &ab, b.unsure, rp),
        ),
    }
}

/// One step of `--flow tvl1-plane` between neighbouring frames a and b, both ways: TV-L1 as
/// [`step`] runs it, each direction filled by ring planes only where its frame's input is
/// saturated (`blind`, `motion::saturated`; not the wider `unsure` of the frame's `StepFrame`,
/// where TV-L1's own flow is better: docs/aligned.md, seventh session), and each direction's
/// dominant plane (`motion::dominant_plane`), which `motion::chain_planes` composes under the
/// centre's glare.
pub fn plane_step(
    a: &StepFrame,
    b: &StepFrame,
    (blind_a, blind_b): (&[bool], &[bool]),
    p: &TvL1Params,
) -> ((Field, Option<Homography>), (Field, Option<Homography>)) {
    let sa = StepFrame { unsure: blind_a, ..*a };
    let sb = StepFrame { unsure: blind_b, ..*b };
    let (ab, ba) = step(&sa, &sb, p, &StepFill::Rings(RingParams::default()));
    let (pa, pb) = rayon::join(
        || crate::motion::dominant_plane(a.grey, &ab, &ba, blind_a),
        || crate::motion::dominant_plane(b.grey, &ba, &ab, blind_b),
    );
    ((ab, pa), (ba, pb))
}

/// The image and its halvings, each blurred (box, radius 1) before it is halved so that fine
/// print does not alias into a false coarse motion.
fn smoothed_pyramid(g: &Grey, min_side: usize) -> Vec<Grey> {
    let mut levels = vec![g.clone()];
    while let Some(last) = levels.last()
        && last.width.min(last.height) / 2 >= min_side.max(2)
    {
        let next = crate::align::box_blur(last, 1).half();
        levels.push(next);
    }
    levels
}

/// Central differences (one-sided at the borders) of the `w` x `h` plane `c`: (d/dx, d/dy).
pub fn gradient(c: &[f32], w: usize, h: usize) -> (Vec<f32>, Vec<f32>) {
    let (mut gx, mut gy) = (vec![0.0f32; w * h], vec![0.0f32; w * h]);
    for y in 0..h {
        let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
        for x in 0..w {
            let (xl, xr) = (x.saturating_sub(1), (x + 1).min(w - 1));
            gx[y * w + x] = (c[y * w + xr] - c[y * w + xl]) / (xr - xl).max(1) as f32;
            gy[y * w + x] = (c[yd * w + x] - c[yu * w + x]) / (yd - yu).max(1) as f32;
        }
    }
    (gx, gy)
}

/// One dual step of Chambolle's projection with weights g: p <- (p + s grad r) / (1 + s |grad r| / g)
/// (so that |p| <= g), forward differences (zero at the last column / row, Neumann).
fn dual_step(r: &[f32], (px, py): (&mut [f32], &mut [f32]), g: &[f32], (w, h): (usize, usize), s: f32) {
    // One pixel's update; `gx`, `gy` the forward differences (0 past the last column / row).
    #[inline(always)]
    fn update(px: &mut f32, py: &mut f32, gx: f32, gy: f32, g: f32, s: f32) {
        let norm = 1.0 + s * (gx * gx + gy * gy).sqrt() / g;
        *px = (*px + s * gx) / norm;
        *py = (*py + s * gy) / norm;
    }
    if w == 0 {
        return;
    }
    for y in 0..h {
        let row = y * w;
        let last_row = y + 1 == h;
        // The row's pixels but the last, without a branch (the compiler vectorises it); the
        // same arithmetic in the same order as pixel by pixel, so the same values.
        for x in 0..w - 1 {
            let i = row + x;
            let gx = r[i + 1] - r[i];
            let gy = if last_row { 0.0 } else { r[i + w] - r[i] };
            update(&mut px[i], &mut py[i], gx, gy, g[i], s);
        }
        let i = row + w - 1;
        let gy = if last_row { 0.0 } else { r[i + w] - r[i] };
        update(&mut px[i], &mut py[i], 0.0, gy, g[i], s);
    }
}

/// The divergence adjoint to [`dual_step`]'s forward differences (backward differences).
fn divergence(px: &[f32], py: &[f32], w: usize, h: usize) -> Vec<f32> {
    let mut d = vec![0.0f32; w * h];
    // The backward difference of `p` at index `i` along a line of `n` steps `s` apart (`k` the
    // position on the line): p[i] at the start, -p[i - s] at the end, the difference between.
    #[inline(always)]
    fn back(p: &[f32], i: usize, k: usize, n: usize, s: usize) -> f32 {
        if k + 1 == n {
            if k > 0 { -p[i - s] } else { 0.0 }
        } else if k == 0 {
            p[i]
        } else {
            p[i] - p[i - s]
        }
    }
    for y in 0..h {
        let row = y * w;
        if w >= 3 {
            d[row] = back(px, row, 0, w, 1) + back(py, row, y, h, w);
            // The interior of the row without a branch on x (the compiler vectorises it); the
            // same sums as pixel by pixel.
            if y > 0 && y + 1 < h {
                for i in row + 1..row + w - 1 {
                    d[i] = (px[i] - px[i - 1]) + (py[i] - py[i - w]);
                }
            } else {
                for x in 1..w - 1 {
                    let i = row + x;
                    d[i] = (px[i] - px[i - 1]) + back(py, i, y, h, w);
                }
            }
            let i = row + w - 1;
            d[i] = back(px, i, w - 1, w, 1) + back(py, i, y, h, w);
        } else {
            for x in 0..w {
                let i = row + x;
                d[i] = back(px, i, x, w, 1) + back(py, i, y, h, w);
            }
        }
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_dual_step_is_the_pixel_by_pixel_update_at_every_size() {
        let mut r = crate::rng::Rng::new(5);
        for (w, h) in [(1, 1), (1, 3), (3, 1), (4, 4), (9, 6)] {
            let n = w * h;
            let rr: Vec<f32> = (0..n).map(|_| r.f64() as f32).collect();
            let g: Vec<f32> = (0..n).map(|_| 0.2 + r.f64() as f32).collect();
            let (mut px, mut py): (Vec<f32>, Vec<f32>) = (
                (0..n).map(|_| r.f64() as f32 - 0.5).collect(),
                (0..n).map(|_| r.f64() as f32 - 0.5).collect(),
            );
            let (mut qx, mut qy) = (px.clone(), py.clone());
            dual_step(&rr, (&mut px, &mut py), &g, (w, h), 0.25);
            for y in 0..h {
                for x in 0..w {
                    let i = y * w + x;
                    let gx = if x + 1 < w { rr[i + 1] - rr[i] } else { 0.0 };
                    let gy = if y + 1 < h { rr[i + w] - rr[i] } else { 0.0 };
                    let norm = 1.0 + 0.25 * (gx * gx + gy * gy).sqrt() / g[i];
                    qx[i] = (qx[i] + 0.25 * gx) / norm;
                    qy[i] = (qy[i] + 0.25 * gy) / norm;
                }
            }
            assert_eq!(
                px.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                qx.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                "{w}x{h}"
            );
            assert_eq!(
                py.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                qy.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                "{w}x{h}"
            );
        }
    }

    #[test]
    fn the_divergence_is_the_backward_difference_at_every_size() {
        // Against the definition pixel by pixel, bit for bit, with and without an interior.
        let mut r = crate::rng::Rng::new(3);
        for (w, h) in [(1, 1), (1, 4), (2, 2), (3, 1), (3, 3), (9, 6)] {
            let px: Vec<f32> = (0..w * h).map(|_| r.f64() as f32 - 0.5).collect();
            let py: Vec<f32> = (0..w * h).map(|_| r.f64() as f32 - 0.5).collect();
            let d = divergence(&px, &py, w, h);
            for y in 0..h {
                for x in 0..w {
                    let i = y * w + x;
                    let dx = if x + 1 == w {
                        if x > 0 { -px[i - 1] } else { 0.0 }
                    } else if x == 0 {
                        px[i]
                    } else {
                        px[i] - px[i - 1]
                    };
                    let dy = if y + 1 == h {
                        if y > 0 { -py[i - w] } else { 0.0 }
                    } else if y == 0 {
                        py[i]
                    } else {
                        py[i] - py[i - w]
                    };
                    assert_eq!(d[i].to_bits(), (dx + dy).to_bits(), "{w}x{h} at {x},{y}");
                }
            }
        }
    }

    /// A smooth, textured pattern (sums of sines), in [0, 1].
    fn pattern(w: usize, h: usize, dx: f32, dy: f32) -> Grey {
        let mut g = Grey::new(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                let (xf, yf) = (x as f32 - dx, y as f32 - dy);
                g.data[y * w + x] =
                    0.5 + 0.2 * (0.31 * xf).sin() * (0.23 * yf).cos() + 0.15 * (0.17 * xf + 0.29 * yf).sin() + 0.1 * (0.53 * yf).sin();
            }
        }
        g
    }

    fn mean_err(f: &Field, u: f32, v: f32, margin: usize) -> f32 {
        let (w, h) = (f.width, f.height);
        let (mut s, mut n) = (0.0, 0);
        for y in margin..h - margin {
            for x in margin..w - margin {
                let i = y * w + x;
                s += ((f.u[i] - u).powi(2) + (f.v[i] - v).powi(2)).sqrt();
                n += 1;
            }
        }
        s / n as f32
    }

    #[test]
    fn a_translation_is_recovered() {
        // b is a shifted by (3.5, -2.25): a's pixel x lies at x + (3.5, -2.25) in b.
        let a = pattern(64, 64, 0.0, 0.0);
        let b = pattern(64, 64, 3.5, -2.25);
        let f = estimate(&a, &b, (None, None), None, &TvL1Params::default());
        let e = mean_err(&f, 3.5, -2.25, 8);
        assert!(e < 0.15, "mean end-point error {e}");
    }

    #[test]
    fn identical_frames_give_zero_flow() {
        let a = pattern(48, 40, 0.0, 0.0);
        let f = estimate(&a, &a, (None, None), None, &TvL1Params::default());
        assert!(f.max_len() < 1e-3, "largest displacement {}", f.max_len());
    }

    #[test]
    fn flat_frames_give_zero_flow_and_no_nan() {
        // The stiff case: no gradient anywhere, the data term's division guarded.
        let a = Grey::new(32, 32, 0.5);
        let f = estimate(&a, &a, (None, None), None, &TvL1Params::default());
        assert!(f.u.iter().chain(&f.v).all(|x| x.is_finite() && x.abs() < 1e-6));
    }

    #[test]
    fn the_flow_is_carried_across_a_blind_disc() {
        // A disc of zero confidence in a where b is replaced by a saturated blob: without the
        // confidence the flow there follows the blob (which does not move); with it, the total
        // variation carries the surface's translation in from around.
        let (w, h) = (64, 64);
        let a0 = pattern(w, h, 0.0, 0.0);
        let b0 = pattern(w, h, 3.0, 1.0);
        let disc = |x: usize, y: usize| ((x as f32 - 32.0).powi(2) + (y as f32 - 32.0).powi(2)).sqrt() < 9.0;
        let glare = |g: &Grey| Grey {
            data: g
                .data
                .iter()
                .enumerate()
                .map(|(i, v)| if disc(i % w, i / w) { 1.0 } else { *v })
                .collect(),
            ..g.clone()
        };
        let (a, b) = (glare(&a0), glare(&b0));
        let conf = Grey {
            data: (0..w * h).map(|i| if disc(i % w, i / w) { 0.0 } else { 1.0 }).collect(),
            width: w,
            height: h,
        };
        let err_in_disc = |f: &Field| {
            let (mut s, mut n) = (0.0f32, 0);
            for i in (0..w * h).filter(|&i| disc(i % w, i / w)) {
                s += ((f.u[i] - 3.0).powi(2) + (f.v[i] - 1.0).powi(2)).sqrt();
                n += 1;
            }
            s / n as f32
        };
        let p = TvL1Params::default();
        let blind = err_in_disc(&estimate(&a, &b, (None, None), None, &p));
        let seen = err_in_disc(&estimate(&a, &b, (Some(&conf), None), None, &p));
        assert!(seen < 0.5, "with the confidence: {seen} px in the disc");
        assert!(seen < 0.5 * blind, "with {seen} px, without {blind} px");
        // 2 x 10 iterations (closer on SPADE-2's mean end-point error, docs/aligned.md) carry it
        // only part of the way into a disc this wide; the ring plane around the disc
        // (`StepFill::Rings`) takes it the rest.
        let short_p = TvL1Params {
            warps: 2,
            iterations: 10,
            ..p
        };
        let short_blind = err_in_disc(&estimate(&a, &b, (None, None), None, &short_p));
        let short = err_in_disc(&estimate(&a, &b, (Some(&conf), None), None, &short_p));
        assert!(short < short_blind, "with {short} px, without {short_blind} px");
        let unsure: Vec<bool> = (0..w * h).map(|i| disc(i % w, i / w)).collect();
        let conf_b = Grey {
            data: vec![1.0; w * h],
            ..conf.clone()
        };
        let (fa, fb) = (
            crate::motion::StepFrame {
                grey: &a,
                conf: &conf,
                unsure: &unsure,
            },
            crate::motion::StepFrame {
                grey: &b,
                conf: &conf_b,
                unsure: &vec![false; w * h],
            },
        );
        let ringed = err_in_disc(&step(&fa, &fb, &short_p, &StepFill::Rings(RingParams::default())).0);
        assert!(ringed < 0.25, "ring-filled: {ringed} px in the disc (TV-L1 alone {short})");
    }

    #[test]
    fn a_frame_silent_but_for_its_border_takes_the_border_s_flow_without_drifting() {
        // The stiff case of the confidence: data only on a 4-pixel frame around the picture. The
        // total variation must carry that translation across the whole interior (the primal-dual
        // iterations stay bounded where the data term is off).
        let (w, h) = (64, 64);
        let a = pattern(w, h, 0.0, 0.0);
        let b = pattern(w, h, 2.0, -1.0);
        let edge = |i: usize| {
            let (x, y) = (i % w, i / w);
            x < 4 || y < 4 || x + 4 >= w || y + 4 >= h
        };
        let conf = Grey {
            data: (0..w * h).map(|i| if edge(i) { 1.0 } else { 0.0 }).collect(),
            width: w,
            height: h,
        };
        let f = estimate(&a, &b, (Some(&conf), None), None, &TvL1Params::default());
        let e = mean_err(&f, 2.0, -1.0, 8);
        assert!(e < 0.5, "mean end-point error inside {e}");
        assert!(f.max_len() < 3.0, "largest displacement {}", f.max_len());
    }

    #[test]
    fn a_prior_is_kept_where_the_data_is_silent() {
        // Zero confidence everywhere: the result is the prior (its variation is not penalised).
        let a = pattern(40, 40, 0.0, 0.0);
        let mut prior = Field::zeros(40, 40);
        for i in 0..40 * 40 {
            prior.u[i] = 0.05 * (i % 40) as f32;
            prior.v[i] = -1.5;
        }
        let conf = Grey::new(40, 40, 0.0);
        let f = estimate(&a, &a, (Some(&conf), None), Some(&prior), &TvL1Params::default());
        let worst =
            f.u.iter()
                .zip(&prior.u)
                .chain(f.v.iter().zip(&prior.v))
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
        assert!(worst < 0.05, "largest difference from the prior {worst}");
    }
}
