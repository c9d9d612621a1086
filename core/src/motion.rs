//! A model of the motion: planar homographies fitted robustly to a dense flow where it can be
//! trusted, then used where it cannot (under glare, where the pictures say nothing about where the
//! surface went, but the surface around it does).
//!
//! A camera moving over a plane moves every point of that plane by one homography; the scenes
//! where glare hides detail (prints, pages, pictures, screens, the faces of boxes) are planar or
//! nearly so at the scale of a highlight. [`fit`] solves the normalised direct linear transform
//! (Hartley 1997) with weights, [`ransac`] finds the model most sample points agree with (Fischler
//! and Bolles 1981) and refits it on them, [`samples`] picks the points worth fitting to (trusted,
//! textured, out of the highlights), and [`tiled`] fits one model per tile so that curved and
//! several-faced objects are covered piece by piece.

use crate::align::{Field, Grey};
use crate::rng::Rng;

/// x' ~ H x in pixel coordinates (row-major 3x3).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Homography(pub [f64; 9]);

impl Homography {
    pub const IDENTITY: Homography = Homography([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);

    /// Where (x, y) goes; `None` where the point maps to infinity (behind the camera's plane).
    #[inline]
    pub fn apply(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let h = &self.0;
        let w = h[6] * x + h[7] * y + h[8];
        if w.abs() < 1e-9 {
            return None;
        }
        Some(((h[0] * x + h[1] * y + h[2]) / w, (h[3] * x + h[4] * y + h[5]) / w))
    }

    /// The displacement at (x, y); a point mapped to infinity gets `fallback`.
    #[inline]
    pub fn displacement(&self, x: f64, y: f64, fallback: (f32, f32)) -> (f32, f32) {
        match self.apply(x, y) {
            Some((px, py)) if (px - x).abs() < 1e4 && (py - y).abs() < 1e4 => ((px - x) as f32, (py - y) as f32),
            _ => fallback,
        }
    }

    /// The dense field this homography induces over a width x height frame.
    pub fn field(&self, width: usize, height: usize) -> Field {
        let mut f = Field::zeros(width, height);
        for y in 0..height {
            for x in 0..width {
                let (u, v) = self.displacement(x as f64, y as f64, (0.0, 0.0));
                f.u[y * width + x] = u;
                f.v[y * width + x] = v;
            }
        }
        f
    }

    /// This homography followed by `next` (A -> B, then B -> C: A -> C).
    pub fn then(&self, next: &Homography) -> Homography {
        next.mul(self)
    }

    fn mul(&self, o: &Homography) -> Homography {
        let (a, b) = (&self.0, &o.0);
        let mut c = [0.0; 9];
        for r in 0..3 {
            for k in 0..3 {
                c[r * 3 + k] = (0..3).map(|m| a[r * 3 + m] * b[m * 3 + k]).sum();
            }
        }
        Homography(c)
    }
}

/// One correspondence: the point (x, y) of frame A lies at (x + u, y + v) in frame B; `w` its
/// weight in the fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub x: f64,
    pub y: f64,
    pub u: f64,
    pub v: f64,
    pub w: f64,
}

impl Sample {
    /// How far the model puts B's point from this sample's (pixels).
    #[inline]
    pub fn residual(&self, h: &Homography) -> f64 {
        match h.apply(self.x, self.y) {
            Some((px, py)) => ((px - self.x - self.u).powi(2) + (py - self.y - self.v).powi(2)).sqrt(),
            None => f64::INFINITY,
        }
    }
}

/// Similarity taking points to mean 0 and mean distance sqrt 2 (Hartley's normalisation), and its
/// inverse.
fn normaliser(pts: impl Iterator<Item = (f64, f64, f64)> + Clone) -> (Homography, Homography) {
    let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
    for (x, y, w) in pts.clone() {
        sx += w * x;
        sy += w * y;
        sw += w;
    }
    let (cx, cy) = (sx / sw, sy / sw);
    let d: f64 = pts.map(|(x, y, w)| w * ((x - cx).powi(2) + (y - cy).powi(2)).sqrt()).sum::<f64>() / sw;
    let s = if d > 1e-12 { std::f64::consts::SQRT_2 / d } else { 1.0 };
    (
        Homography([s, 0.0, -s * cx, 0.0, s, -s * cy, 0.0, 0.0, 1.0]),
        Homography([1.0 / s, 0.0, cx, 0.0, 1.0 / s, cy, 0.0, 0.0, 1.0]),
    )
}

/// Solves the n x n system `a` x = `b` (row-major, overwritten) by Gaussian elimination with
/// partial pivoting; `None` when it is singular to working precision.
pub fn solve(a: &mut [f64], b: &mut [f64], n: usize) -> Option<Vec<f64>> {
    let scale = a.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
    for c in 0..n {
        let p = (c..n).max_by(|&i, &j| a[i * n + c].abs().total_cmp(&a[j * n + c].abs()))?;
        if a[p * n + c].abs() < 1e-12 * scale {
            return None;
        }
        if p != c {
            for k in 0..n {
                a.swap(p * n + k, c * n + k);
            }
            b.swap(p, c);
        }
        for r in c + 1..n {
            let f = a[r * n + c] / a[c * n + c];
            if f != 0.0 {
                for k in c..n {
                    a[r * n + k] -= f * a[c * n + k];
                }
                b[r] -= f * b[c];
            }
        }
    }
    let mut x = vec![0.0; n];
    for r in (0..n).rev() {
        let s: f64 = (r + 1..n).map(|k| a[r * n + k] * x[k]).sum();
        x[r] = (b[r] - s) / a[r * n + r];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// The homography that best explains the samples in the weighted algebraic least-squares sense,
/// on normalised coordinates (h33 = 1). `None` with fewer than 4 samples of positive weight or a
/// degenerate configuration (collinear points).
pub fn fit(samples: &[Sample]) -> Option<Homography> {
    let live = || samples.iter().filter(|s| s.w > 0.0);
    if live().count() < 4 {
        return None;
    }
    let (ta, ta_inv) = normaliser(live().map(|s| (s.x, s.y, s.w)));
    let (tb, tb_inv) = normaliser(live().map(|s| (s.x + s.u, s.y + s.v, s.w)));
    let _ = ta_inv;
    let (mut ata, mut atb) = (vec![0.0f64; 64], vec![0.0f64; 8]);
    for s in live() {
        let (x, y) = ta.apply(s.x, s.y)?;
        let (xp, yp) = tb.apply(s.x + s.u, s.y + s.v)?;
        let rows = [
            ([x, y, 1.0, 0.0, 0.0, 0.0, -x * xp, -y * xp], xp),
            ([0.0, 0.0, 0.0, x, y, 1.0, -x * yp, -y * yp], yp),
        ];
        for (r, rhs) in rows {
            for i in 0..8 {
                atb[i] += s.w * r[i] * rhs;
                for j in i..8 {
                    ata[i * 8 + j] += s.w * r[i] * r[j];
                }
            }
        }
    }
    for i in 0..8 {
        for j in 0..i {
            ata[i * 8 + j] = ata[j * 8 + i];
        }
    }
    let h = solve(&mut ata, &mut atb, 8)?;
    let hn = Homography([h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0]);
    let mut out = tb_inv.mul(&hn).mul(&ta);
    let n = out.0[8];
    if n.abs() < 1e-12 || !out.0.iter().all(|v| v.is_finite()) {
        return None;
    }
    out.0.iter_mut().for_each(|v| *v /= n);
    Some(out)
}

/// RANSAC's settings ([`Default`]: those measured in docs/aligned.md).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RansacParams {
    /// Random 4-point hypotheses tried.
    pub iterations: usize,
    /// A sample agrees with a model within this many pixels.
    pub threshold: f64,
    /// Seed of the sampling (the result is reproducible).
    pub seed: u64,
}

impl Default for RansacParams {
    fn default() -> Self {
        RansacParams {
            iterations: 200,
            threshold: 1.0,
            seed: 0x5ade,
        }
    }
}

/// The model most samples agree with (summed weight within `threshold`), refitted on those that
/// agree, twice; and which samples agree with the final one. `None` when no hypothesis can be
/// fitted (fewer than 4 samples, all collinear).
pub fn ransac(samples: &[Sample], p: &RansacParams) -> Option<(Homography, Vec<bool>)> {
    if samples.len() < 4 {
        return None;
    }
    let mut rng = Rng::new(p.seed);
    let score = |h: &Homography| -> f64 { samples.iter().filter(|s| s.residual(h) <= p.threshold).map(|s| s.w).sum() };
    let mut best: Option<(Homography, f64)> = None;
    for _ in 0..p.iterations {
        let pick: [usize; 4] = std::array::from_fn(|_| rng.below(samples.len()));
        if (0..4).any(|a| (a + 1..4).any(|b| pick[a] == pick[b])) {
            continue;
        }
        let four: Vec<Sample> = pick.iter().map(|&i| Sample { w: 1.0, ..samples[i] }).collect();
        let Some(h) = fit(&four) else { continue };
        let s = score(&h);
        if best.as_ref().is_none_or(|(_, b)| s > *b) {
            best = Some((h, s));
        }
    }
    let (mut h, _) = best?;
    for _ in 0..2 {
        let agree: Vec<Sample> = samples.iter().filter(|s| s.residual(&h) <= p.threshold).copied().collect();
        match fit(&agree) {
            Some(r) => h = r,
            None => break,
        }
    }
    let inliers = samples.iter().map(|s| s.residual(&h) <= p.threshold).collect();
    Some((h, inliers))
}

/// Points worth fitting a model to, on a grid of `step` pixels: where `trust` holds (the flow
/// forward-backward consistent, out of the highlights) and the frame is textured (the smaller
/// eigenvalue of the structure tensor over a 5x5 box at least the median of the trusted grid
/// points'), since Lucas-Kanade's flow on flat surfaces is the coarse levels' guess.
pub fn samples(a: &Grey, f: &Field, trust: &[bool], step: usize) -> Vec<Sample> {
    let (w, h) = (a.width, a.height);
    let step = step.max(1);
    let mut pts: Vec<(Sample, f32)> = Vec::new();
    for y in (3..h.saturating_sub(3)).step_by(step) {
        for x in (3..w.saturating_sub(3)).step_by(step) {
            let i = y * w + x;
            if !trust[i] {
                continue;
            }
            let s = Sample {
                x: x as f64,
                y: y as f64,
                u: f.u[i] as f64,
                v: f.v[i] as f64,
                w: 1.0,
            };
            pts.push((s, texture_at(a, x, y)));
        }
    }
    if pts.is_empty() {
        return Vec::new();
    }
    let median = median_texture(pts.iter().map(|p| p.1).collect());
    pts.into_iter().filter(|p| p.1 >= median).map(|p| p.0).collect()
}

fn median_texture(mut l: Vec<f32>) -> f32 {
    l.sort_unstable_by(|a, b| a.total_cmp(b));
    l[l.len() / 2].max(1e-8)
}

/// The smaller eigenvalue of the structure tensor over the 5x5 box around (x, y) (central
/// differences; at least 3 pixels from the border): how well the picture pins the flow there.
fn texture_at(a: &Grey, x: usize, y: usize) -> f32 {
    let w = a.width;
    let g = |x: usize, y: usize| a.data[y * w + x];
    let (mut xx, mut xy, mut yy) = (0.0f32, 0.0f32, 0.0f32);
    for py in y - 2..=y + 2 {
        for px in x - 2..=x + 2 {
            let gx = 0.5 * (g(px + 1, py) - g(px - 1, py));
            let gy = 0.5 * (g(px, py + 1) - g(px, py - 1));
            xx += gx * gx;
            xy += gx * gy;
            yy += gy * gy;
        }
    }
    let tr = 0.5 * (xx + yy);
    let det = xx * yy - xy * xy;
    tr - (tr * tr - det).max(0.0).sqrt()
}

/// One model per `tile` x `tile` block, each fitted by [`ransac`] to the samples within the
/// block widened by `tile` / 2 on every side and kept where at least `min_inliers` samples and
/// [`MIN_SHARE`] of those in reach agree; the whole frame's model (fitted the same way) stands in for a
/// block without one, and also where it explains the block's samples nearly as well (mean
/// residual, truncated at the threshold, within 10% + 0.05 px of the block model's: one model
/// fitted to many points is steadier than one fitted to a few). The field is each block's model
/// evaluated over the block, and `covered` says where a model was kept: where the block has one
/// that at least 4 of its samples agree with and it stays within [`RANGE_MARGIN`] of their flows.
pub fn tiled(samples: &[Sample], width: usize, height: usize, tile: usize, min_inliers: usize, p: &RansacParams) -> (Field, Vec<bool>) {
    // Mean residual, each truncated at the threshold (an outlier costs the threshold).
    let cost = |s: &[Sample], h: &Homography| s.iter().map(|q| q.residual(h).min(p.threshold)).sum::<f64>() / s.len().max(1) as f64;
    let keep = |s: &[Sample]| -> Option<Homography> {
        let (h, inl) = ransac(s, p)?;
        let n = inl.iter().filter(|&&b| b).count();
        (n >= min_inliers && n as f64 >= MIN_SHARE * s.len() as f64).then_some(h)
    };
    let global = keep(samples);
    let mut f = Field::zeros(width, height);
    let mut covered = vec![false; width * height];
    let tile = tile.max(1);
    let half = (tile / 2) as f64;
    for ty in (0..height).step_by(tile) {
        for tx in (0..width).step_by(tile) {
            let (x1, y1) = ((tx + tile).min(width), (ty + tile).min(height));
            let near: Vec<Sample> = samples
                .iter()
                .filter(|s| s.x >= tx as f64 - half && s.x < x1 as f64 + half && s.y >= ty as f64 - half && s.y < y1 as f64 + half)
                .copied()
                .collect();
            let model = match (keep(&near), global) {
                (Some(l), Some(g)) => Some(if cost(&near, &g) <= 1.1 * cost(&near, &l) + 0.05 { g } else { l }),
                (l, g) => l.or(g),
            };
            let Some(h) = model else { continue };
            // The model is kept where it interpolates: within RANGE_MARGIN of the range of the
            // flows it agrees with here. A plane fitted beside the glare and extrapolated across
            // a surface it does not belong to (a screen whose glare fills it) leaves that range.
            let agree: Vec<&Sample> = near.iter().filter(|q| q.residual(&h) <= p.threshold).collect();
            if agree.len() < 4 {
                continue;
            }
            let (ur, vr) = (agreed_range(&agree, |q| q.u), agreed_range(&agree, |q| q.v));
            for y in ty..y1 {
                for x in tx..x1 {
                    let i = y * width + x;
                    let (u, v) = h.displacement(x as f64, y as f64, (0.0, 0.0));
                    if ur.contains(&(u as f64)) && vr.contains(&(v as f64)) {
                        (f.u[i], f.v[i]) = (u, v);
                        covered[i] = true;
                    }
                }
            }
        }
    }
    (f, covered)
}

/// The share of a block's samples that must agree with its model for it to be kept ([`tiled`]):
/// curved and several-faced surfaces fail it and keep Lucas-Kanade's flow (0.5 let a can's label
/// be modelled by a plane and doubled its error under glare on SPADE-2 test, docs/aligned.md).
pub const MIN_SHARE: f64 = 0.7;

/// How far (pixels) a block's model may go beyond the flows of the samples it agrees with there
/// before it counts as extrapolating ([`tiled`]).
pub const RANGE_MARGIN: f64 = 1.0;

/// Where the flow `ab` can be fitted to: forward-backward consistent with `ba` and not `unsure`.
fn trusted(ab: &Field, ba: &Field, unsure: &[bool]) -> Vec<bool> {
    crate::align::consistent(ab, ba)
        .iter()
        .zip(unsure)
        .map(|(c, u)| *c && !*u)
        .collect()
}

/// The range of one component (`g`) of the flows a model agrees with, widened by
/// [`RANGE_MARGIN`]: where the model interpolates rather than extrapolates.
fn agreed_range(agree: &[&Sample], g: fn(&Sample) -> f64) -> std::ops::RangeInclusive<f64> {
    let (lo, hi) = agree
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), q| (lo.min(g(q)), hi.max(g(q))));
    (lo - RANGE_MARGIN)..=(hi + RANGE_MARGIN)
}

/// The settings of [`fill`] ([`Default`]: those measured in docs/aligned.md).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FillParams {
    /// Grid step of the samples ([`samples`]).
    pub step: usize,
    /// Block size of the models ([`tiled`]).
    pub tile: usize,
    /// Samples that must agree for a block's model to be kept.
    pub min_inliers: usize,
    pub ransac: RansacParams,
    /// Where the model replaces the flow besides the unsure pixels: nowhere (`None`), or also
    /// wherever the picture is flat (Lucas-Kanade's flow there is the coarse levels' guess) or
    /// the flow is within this many pixels of the model (`Some(tolerance)`): Lucas-Kanade's own
    /// flow stays only where the picture pins it and it disagrees with the model (another
    /// surface, an occlusion).
    pub beyond: Option<f32>,
}

impl Default for FillParams {
    fn default() -> Self {
        FillParams {
            step: 4,
            tile: 64,
            min_inliers: 12,
            ransac: RansacParams::default(),
            beyond: Some(1.0),
        }
    }
}

/// The flow `ab` (frame A to B) with the pixels where it is `unsure` (under glare, say) replaced by
/// the motion model fitted where it is sure: forward-backward consistent with `ba` and textured
/// in `a` ([`samples`], [`tiled`]). Where no model is kept the flow is left as it was.
pub fn fill(a: &Grey, ab: &Field, ba: &Field, unsure: &[bool], p: &FillParams) -> Field {
    let (w, h) = (ab.width, ab.height);
    let trust = trusted(ab, ba, unsure);
    let smp = samples(a, ab, &trust, p.step);
    let (model, covered) = tiled(&smp, w, h, p.tile, p.min_inliers, &p.ransac);
    let mut out = ab.clone();
    // The texture below which the picture does not pin the flow: the samples' own median.
    let flat_below = p.beyond.map(|_| {
        let t: Vec<f32> = (3..h.saturating_sub(3))
            .step_by(p.step.max(1))
            .flat_map(|y| (3..w.saturating_sub(3)).step_by(p.step.max(1)).map(move |x| (x, y)))
            .filter(|&(x, y)| trust[y * w + x])
            .map(|(x, y)| texture_at(a, x, y))
            .collect();
        if t.is_empty() { f32::INFINITY } else { median_texture(t) }
    });
    for i in 0..w * h {
        if !covered[i] {
            continue;
        }
        let replace = unsure[i]
            || match (p.beyond, flat_below) {
                (Some(tol), Some(flat)) => {
                    let (x, y) = (i % w, i / w);
                    let inner = x >= 3 && y >= 3 && x + 3 < w && y + 3 < h;
                    let near = (ab.u[i] - model.u[i]).powi(2) + (ab.v[i] - model.v[i]).powi(2) <= tol * tol;
                    near || !inner || texture_at(a, x, y) < flat
                }
                _ => false,
            };
        if replace {
            out.u[i] = model.u[i];
            out.v[i] = model.v[i];
        }
    }
    out
}

/// The settings of [`fill_rings`] ([`Default`]: those measured in docs/aligned.md).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RingParams {
    /// The ring around a glare region spans this share of the region's size (the square root of
    /// its area), clamped to `min_width..=max_width` pixels.
    pub share: f64,
    pub min_width: usize,
    pub max_width: usize,
    /// Grid step of the ring's samples.
    pub step: usize,
    /// Samples that must agree for the region's model to be kept (and [`MIN_SHARE`] of them).
    pub min_inliers: usize,
    /// Of the 8 octants around the region's centre, how many must hold agreeing samples: the model
    /// interpolates across the region, it does not extrapolate from one side of it.
    pub min_octants: usize,
    pub ransac: RansacParams,
}

impl Default for RingParams {
    fn default() -> Self {
        RingParams {
            share: 0.5,
            min_width: 6,
            max_width: 24,
            step: 2,
            min_inliers: 12,
            min_octants: 6,
            ransac: RansacParams::default(),
        }
    }
}

/// The flow `ab` (frame A to B) with each connected region where it is `unsure` (a highlight,
/// widened) replaced by one homography fitted to the trusted flow in a ring around that region
/// (forward-backward consistent with `ba`, not unsure), where the ring's samples agree on one
/// ([`ransac`], [`MIN_SHARE`]) all around it (`min_octants`) and the model stays within
/// [`RANGE_MARGIN`] of the flows it agrees with. A dense flow (TV-L1) carries its neighbours' flow
/// into the region as a smooth, nearly constant patch; a plane seen by a moving camera moves by a
/// homography, whose gradient (rotation, zoom, perspective) the ring pins. Where a ring does not
/// agree (the region spans two surfaces, a curved one, an edge) the flow is left as it was.
pub fn fill_rings(ab: &Field, ba: &Field, unsure: &[bool], p: &RingParams) -> Field {
    let (w, h) = (ab.width, ab.height);
    let trust = trusted(ab, ba, unsure);
    let mut out = ab.clone();
    let mut label = vec![usize::MAX; w * h];
    let mut stack = Vec::new();
    let mut region = Vec::new();
    for start in 0..w * h {
        if !unsure[start] || label[start] != usize::MAX {
            continue;
        }
        // The 8-connected region of unsure pixels holding `start`.
        region.clear();
        label[start] = start;
        stack.push(start);
        while let Some(i) = stack.pop() {
            region.push(i);
            let (x, y) = ((i % w) as isize, (i / w) as isize);
            for dy in -1..=1isize {
                for dx in -1..=1isize {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx < 0 || ny < 0 || nx >= w as isize || ny >= h as isize {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if unsure[j] && label[j] == usize::MAX {
                        label[j] = start;
                        stack.push(j);
                    }
                }
            }
        }
        if let Some(model) = ring_model(&trust, ab, &label, start, &region, (w, h), p) {
            for (&i, d) in region.iter().zip(model) {
                (out.u[i], out.v[i]) = d;
            }
        }
    }
    out
}

/// [`fill_rings`]'s model of one region (`label` == `id`): the displacement of each of its pixels
/// in `region`'s order, or `None` where the ring does not agree on a plane.
fn ring_model(
    trust: &[bool],
    ab: &Field,
    label: &[usize],
    id: usize,
    region: &[usize],
    (w, h): (usize, usize),
    p: &RingParams,
) -> Option<Vec<(f32, f32)>> {
    let width = ((region.len() as f64).sqrt() * p.share)
        .round()
        .clamp(p.min_width as f64, p.max_width as f64) as usize;
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    let (mut cx, mut cy) = (0.0f64, 0.0f64);
    for &i in region {
        let (x, y) = (i % w, i / w);
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
        cx += x as f64;
        cy += y as f64;
    }
    (cx, cy) = (cx / region.len() as f64, cy / region.len() as f64);
    let (bx0, by0) = (x0.saturating_sub(width), y0.saturating_sub(width));
    let (bx1, by1) = ((x1 + width).min(w - 1), (y1 + width).min(h - 1));
    // The region's mask over its widened box, dilated by the ring's width.
    let (bw, bh) = (bx1 - bx0 + 1, by1 - by0 + 1);
    let mask: Vec<bool> = (0..bw * bh).map(|k| label[(by0 + k / bw) * w + bx0 + k % bw] == id).collect();
    let near = dilate(&mask, bw, bh, width);
    let step = p.step.max(1);
    let mut smp = Vec::new();
    for by in (0..bh).step_by(step) {
        for bx in (0..bw).step_by(step) {
            let i = (by0 + by) * w + bx0 + bx;
            if near[by * bw + bx] && !mask[by * bw + bx] && trust[i] {
                smp.push(Sample {
                    x: (bx0 + bx) as f64,
                    y: (by0 + by) as f64,
                    u: ab.u[i] as f64,
                    v: ab.v[i] as f64,
                    w: 1.0,
                });
            }
        }
    }
    let (model, inl) = ransac(&smp, &p.ransac)?;
    // Between neighbouring frames a plane's homography is nearly affine: its denominator stays
    // near 1 over the box. One with a pole near the region (which can bend to fit two surfaces
    // within the threshold) is no plane.
    let m = &model.0;
    let corners = [(bx0, by0), (bx1, by0), (bx0, by1), (bx1, by1)];
    if corners
        .iter()
        .any(|&(x, y)| !(0.8..=1.25).contains(&((m[6] * x as f64 + m[7] * y as f64 + m[8]) / m[8])))
    {
        return None;
    }
    let agree: Vec<&Sample> = smp.iter().zip(&inl).filter(|(_, k)| **k).map(|(s, _)| s).collect();
    if agree.len() < p.min_inliers || (agree.len() as f64) < MIN_SHARE * smp.len() as f64 {
        return None;
    }
    let mut octants = [false; 8];
    for s in &agree {
        let a = (s.y - cy).atan2(s.x - cx);
        let o = (((a + std::f64::consts::PI) / (std::f64::consts::PI / 4.0)) as usize).min(7);
        octants[o] = true;
    }
    if octants.iter().filter(|&&o| o).count() < p.min_octants {
        return None;
    }
    let (ur, vr) = (agreed_range(&agree, |q| q.u), agreed_range(&agree, |q| q.v));
    Some(
        region
            .iter()
            .map(|&i| {
                let (u, v) = model.displacement((i % w) as f64, (i / w) as f64, (ab.u[i], ab.v[i]));
                let keep = ur.contains(&(u as f64)) && vr.contains(&(v as f64));
                if keep { (u, v) } else { (ab.u[i], ab.v[i]) }
            })
            .collect(),
    )
}

/// A pixel is unsure where the input is saturated (any channel at or above this) ...
pub const SATURATED: f32 = 250.0 / 255.0;
/// ... or the frame model's highlight map exceeds this, ...
pub const UNSURE_MAP: f32 = 0.2;
/// ... widened by this many pixels (Lucas-Kanade's window straddles the glare's edge).
pub const UNSURE_WIDEN: usize = 4;

/// Where a frame's flow is not to be trusted: under glare ([`SATURATED`], [`UNSURE_MAP`],
/// widened by [`UNSURE_WIDEN`]). `input`: interleaved RGB in [0, 1]; `map`: the highlight map.
pub fn unsure(input: &[f32], map: &[f32], width: usize, height: usize) -> Vec<bool> {
    let raw: Vec<bool> = input
        .chunks_exact(3)
        .zip(map)
        .map(|(p, m)| p.iter().any(|&v| v >= SATURATED) || *m > UNSURE_MAP)
        .collect();
    dilate(&raw, width, height, UNSURE_WIDEN)
}

/// Where a frame's input is saturated (any channel at or above [`SATURATED`]), widened by
/// [`UNSURE_WIDEN`]: the pixels whose flow the picture cannot give at all, a small part of
/// [`unsure`] (which also holds where the frame model merely sees a highlight; on SPADE-2's
/// heldout scenes 3% of the object against 68%: docs/aligned.md, seventh session).
pub fn saturated(input: &[f32], width: usize, height: usize) -> Vec<bool> {
    let raw: Vec<bool> = input.chunks_exact(3).map(|p| p.iter().any(|&v| v >= SATURATED)).collect();
    dilate(&raw, width, height, UNSURE_WIDEN)
}

/// Where a frame's input is white with glare: every channel at or above [`SATURATED`], widened
/// by [`UNSURE_WIDEN`]. A highlight of a white light saturates all three; a bright coloured
/// surface (a pink stripe on SPADE-mini-g's vases, saturated in red and blue in the clean target
/// too) only some ([`saturated`]'s any channel).
pub fn glare(input: &[f32], width: usize, height: usize) -> Vec<bool> {
    let raw: Vec<bool> = input.chunks_exact(3).map(|p| p.iter().all(|&v| v >= SATURATED)).collect();
    dilate(&raw, width, height, UNSURE_WIDEN)
}

/// The centre's pixels treated as glare by the aligned model's rules under it (the waiver of the
/// forward-backward test, the masked lower median, the second alignment): [`glare`] (every
/// channel saturated) with `white`, otherwise [`saturated`] (any channel).
pub fn glare_mask(input: &[f32], width: usize, height: usize, white: bool) -> Vec<bool> {
    if white {
        glare(input, width, height)
    } else {
        saturated(input, width, height)
    }
}

/// The dominant plane of a step a -> b: the homography [`ransac`] finds (default settings) in
/// `ab` over the textured pixels ([`samples`], every 2nd) where it is forward-backward consistent
/// with `ba` and not `blind` (saturated). `None` where no model can be fitted.
pub fn dominant_plane(a: &Grey, ab: &Field, ba: &Field, blind: &[bool]) -> Option<Homography> {
    let s = samples(a, ab, &trusted(ab, ba, blind), 2);
    ransac(&s, &RansacParams::default()).map(|r| r.0)
}

/// The flow from frame `t` to frame `j` (t != j) of single steps chained ([`crate::align::chain_by`],
/// `step(a, b)` the field from a to its neighbour b = a +- 1), with `t`'s `blind` pixels (where its
/// input is saturated) moved instead by the steps' dominant planes (`plane(a, b)`) composed as
/// matrices, where every step on the way has one: a chained dense field drifts under glare with
/// every step it samples there, a product of homographies does not.
pub fn chain_planes<'a>(
    t: usize,
    j: usize,
    step: impl Fn(usize, usize) -> &'a Field,
    plane: impl Fn(usize, usize) -> Option<Homography>,
    blind: &[bool],
) -> Field {
    chain_with_plane(t, j, step, composed_plane(t, j, plane), blind)
}

/// [`chain_planes`] with the plane under `t`'s `blind` pixels given (the composed plane refined:
/// [`refined_planes`]); `None`: the plain chain everywhere.
pub fn chain_with_plane<'a>(
    t: usize,
    j: usize,
    step: impl Fn(usize, usize) -> &'a Field,
    plane: Option<Homography>,
    blind: &[bool],
) -> Field {
    let mut f = crate::align::chain_by(t, j, &step);
    if let Some(h) = plane {
        let w = f.width;
        for i in (0..f.u.len()).filter(|&i| blind[i]) {
            let fallback = (f.u[i], f.v[i]);
            let (u, v) = h.displacement((i % w) as f64, (i / w) as f64, fallback);
            f.u[i] = u;
            f.v[i] = v;
        }
    }
    f
}

/// A pixel of a frame's estimate takes part in [`photometric_plane`]'s fit where its highlight map
/// is under this (a highlight's halo moves with the light, not with the surface) ...
pub const PHOTO_MAP: f32 = 0.05;
/// ... and [`refined_planes`] keeps a refined plane where the refined plane back undoes it within
/// this many pixels on average over the glare it moves (docs/aligned.md, thirty-sixth session).
pub const PHOTO_ROUND_TRIP: f64 = 1.0;

/// Where a frame's estimate lends itself to [`photometric_plane`]: not `saturated` (the input,
/// widened: [`saturated`]) and its highlight `map` under [`PHOTO_MAP`].
pub fn photo_usable(saturated: &[bool], map: &[f32]) -> Vec<bool> {
    saturated.iter().zip(map).map(|(&s, &m)| !s && m < PHOTO_MAP).collect()
}

/// The homography taking `a`'s pixels to `b`'s that minimises the Tukey-weighted photometric
/// residual |b(H x) - a(x)| over the pixels `use_a` of `a` that land where `ok_b` holds in `b`,
/// started from `h0`: Gauss-Newton on H's 8 entries (in coordinates centred and divided by the
/// width), up to 10 iterations on both frames box-blurred with radius 8, then 4, then 1 (the
/// widest first, for the capture range), every 2nd pixel of every 2nd row. A frame's dominant
/// planes composed over several steps drift with each step's error (TV-L1 is short by about the
/// same amount every step); fitted directly between the two frames, the plane of the surface
/// around a glare carries under it. `None` where fewer than 200 pixels take part, the system is
/// singular or the result is not finite.
pub fn photometric_plane(a: &Grey, b: &Grey, h0: &Homography, use_a: &[bool], ok_b: &[bool]) -> Option<Homography> {
    photometric_plane_on(&PhotoPyramid::new(a), &PhotoPyramid::new(b), h0, use_a, ok_b)
}

/// The box-blur radii of [`photometric_plane`]'s levels, the widest first.
const PHOTO_RADII: [usize; 3] = [8, 4, 1];

/// A frame's estimate as [`photometric_plane`] fits on it: box-blurred with each level's radius,
/// and each blur's gradient. Made once per frame, it serves every pair the frame is in.
pub struct PhotoPyramid {
    width: usize,
    height: usize,
    /// Per level (`PHOTO_RADII`): the blurred frame and its gradient along x and y.
    levels: Vec<(Grey, Grey, Grey)>,
}

impl PhotoPyramid {
    pub fn new(g: &Grey) -> PhotoPyramid {
        let (w, h) = (g.width, g.height);
        let levels = PHOTO_RADII
            .iter()
            .map(|&r| {
                let blurred = crate::align::box_blur(g, r);
                let (gx, gy) = crate::tvl1::gradient(&blurred.data, w, h);
                let grey = |data| Grey { data, width: w, height: h };
                (blurred, grey(gx), grey(gy))
            })
            .collect();
        PhotoPyramid {
            width: w,
            height: h,
            levels,
        }
    }
}

/// [`photometric_plane`] on the frames' pyramids ([`PhotoPyramid`]): the same fit.
pub fn photometric_plane_on(pa: &PhotoPyramid, pb: &PhotoPyramid, h0: &Homography, use_a: &[bool], ok_b: &[bool]) -> Option<Homography> {
    let (w, h) = (pa.width, pa.height);
    if w < 2 || h < 2 || pb.width != w || pb.height != h {
        return None;
    }
    let (cx, cy, sc) = (w as f64 / 2.0, h as f64 / 2.0, w as f64);
    let to_norm = Homography([1.0 / sc, 0.0, -cx / sc, 0.0, 1.0 / sc, -cy / sc, 0.0, 0.0, 1.0]);
    let to_pix = Homography([sc, 0.0, cx, 0.0, sc, cy, 0.0, 0.0, 1.0]);
    let unit = |mut m: Homography| {
        let d = m.0[8];
        (d.abs() > 1e-12).then(|| {
            m.0.iter_mut().for_each(|v| *v /= d);
            m
        })
    };
    // H in normalised coordinates: from normalised to pixels, H0, back.
    let mut hn = unit(to_pix.then(h0).then(&to_norm))?;
    let pts: Vec<(usize, f64, f64)> = (0..h)
        .step_by(2)
        .flat_map(|y| (0..w).step_by(2).map(move |x| (y * w + x, x, y)))
        .filter(|&(i, _, _)| use_a[i])
        .map(|(i, x, y)| (i, (x as f64 - cx) / sc, (y as f64 - cy) / sc))
        .collect();
    let (mut res, mut rows) = (Vec::with_capacity(pts.len()), Vec::with_capacity(pts.len()));
    for (la, lb) in pa.levels.iter().zip(&pb.levels) {
        let (ba, (bb, gx, gy)) = (&la.0, lb);
        // The residuals (and with `jac` the Jacobian's rows) of the points `m` keeps in view.
        let eval = |m: &[f64; 9], jac: bool, res: &mut Vec<f64>, rows: &mut Vec<[f64; 8]>| {
            res.clear();
            rows.clear();
            for &(i, xn, yn) in &pts {
                let den = m[6] * xn + m[7] * yn + m[8];
                if den.abs() < 1e-6 {
                    continue;
                }
                let (qx, qy) = ((m[0] * xn + m[1] * yn + m[2]) / den, (m[3] * xn + m[4] * yn + m[5]) / den);
                let (px, py) = (qx * sc + cx, qy * sc + cy);
                if !(0.0..=(w - 1) as f64).contains(&px) || !(0.0..=(h - 1) as f64).contains(&py) {
                    continue;
                }
                if !ok_b[py.round() as usize * w + px.round() as usize] {
                    continue;
                }
                let (fx, fy) = (px as f32, py as f32);
                let sampled = if jac {
                    let [sb, sgx, sgy] = Grey::sample_each([bb, gx, gy], fx, fy);
                    let (ix, iy) = (sgx as f64 * sc, sgy as f64 * sc);
                    let q = -(ix * qx + iy * qy);
                    rows.push([ix * xn, ix * yn, ix, iy * xn, iy * yn, iy, q * xn, q * yn].map(|v| v / den));
                    sb
                } else {
                    bb.sample(fx, fy)
                };
                res.push((sampled - ba.data[i]) as f64);
            }
        };
        // Tukey's biweight with scale c, averaged (a point out of view costs as an outlier).
        let cost = |res: &[f64], c: f64| -> f64 {
            let sum: f64 = res
                .iter()
                .map(|r| {
                    let q = (r / c).clamp(-1.0, 1.0);
                    1.0 - (1.0 - q * q).powi(3)
                })
                .sum();
            (sum + (pts.len() - res.len()) as f64) / pts.len() as f64
        };
        let level_start = hn;
        let mut c0 = None;
        for _ in 0..10 {
            eval(&hn.0, true, &mut res, &mut rows);
            if res.len() < 200 {
                return None;
            }
            let mut absr: Vec<f64> = res.iter().map(|r| r.abs()).collect();
            let mid = absr.len() / 2;
            let median = *absr.select_nth_unstable_by(mid, f64::total_cmp).1;
            let c = (4.685 * 1.4826 * median).max(1e-4);
            c0.get_or_insert(c);
            let (mut jtj, mut jtr) = ([0.0f64; 64], [0.0f64; 8]);
            for (r, jr) in res.iter().zip(&rows) {
                let q = r / c;
                if q.abs() >= 1.0 {
                    continue;
                }
                let wt = (1.0 - q * q) * (1.0 - q * q);
                for a in 0..8 {
                    let wa = wt * jr[a];
                    for b in a..8 {
                        jtj[a * 8 + b] += wa * jr[b];
                    }
                    jtr[a] += wa * r;
                }
            }
            for a in 0..8 {
                for b in 0..a {
                    jtj[a * 8 + b] = jtj[b * 8 + a];
                }
            }
            let d = solve(&mut jtj, &mut jtr, 8)?;
            for (hk, dk) in hn.0.iter_mut().zip(&d) {
                *hk -= dk;
            }
            if d.iter().map(|v| v.abs()).sum::<f64>() * sc < 1e-3 {
                break;
            }
        }
        // A level that fits worse than it started (a blur that leaves too little texture to
        // hold the fit) is undone: scored at the level's first scale, both ways.
        if let Some(c) = c0 {
            eval(&level_start.0, false, &mut res, &mut rows);
            let before = cost(&res, c);
            eval(&hn.0, false, &mut res, &mut rows);
            if cost(&res, c) > before {
                hn = level_start;
            }
        }
    }
    let out = unit(to_norm.then(&hn).then(&to_pix))?;
    out.0.iter().all(|v| v.is_finite()).then_some(out)
}

/// The planes `ab` (frame a to b) and `ba` (b to a), each [`photometric_plane`]-refined from
/// itself (`use_a`, `use_b`: [`photo_usable`]), and each refined one kept where the other refined
/// one takes its `glare` pixels back within [`PHOTO_ROUND_TRIP`] on average: where a fit locks
/// on to another surface or drifts on a textureless one, the two directions disagree. Otherwise
/// (or without glare, or without a refinement) the plane given.
pub fn refined_planes(
    a: &Grey,
    b: &Grey,
    planes: (Option<Homography>, Option<Homography>),
    usable: (&[bool], &[bool]),
    glare: (&[bool], &[bool]),
) -> (Option<Homography>, Option<Homography>) {
    // Without glare nothing is refined: no pyramids made.
    if !glare.0.contains(&true) && !glare.1.contains(&true) {
        return planes;
    }
    refined_planes_on(&PhotoPyramid::new(a), &PhotoPyramid::new(b), planes, usable, glare)
}

/// [`refined_planes`] on the frames' pyramids ([`PhotoPyramid`]): the same planes.
pub fn refined_planes_on(
    a: &PhotoPyramid,
    b: &PhotoPyramid,
    (ab, ba): (Option<Homography>, Option<Homography>),
    (use_a, use_b): (&[bool], &[bool]),
    (glare_a, glare_b): (&[bool], &[bool]),
) -> (Option<Homography>, Option<Homography>) {
    if !glare_a.contains(&true) && !glare_b.contains(&true) {
        return (ab, ba);
    }
    // The two fits are independent: on two threads where there are two.
    let (fwd, back) = rayon::join(
        || ab.and_then(|h| photometric_plane_on(a, b, &h, use_a, use_b)),
        || ba.and_then(|h| photometric_plane_on(b, a, &h, use_b, use_a)),
    );
    let (Some(f), Some(k)) = (fwd, back) else { return (ab, ba) };
    let w = a.width;
    let round = |there: &Homography, again: &Homography, glare: &[bool]| -> bool {
        let trip = there.then(again);
        let (mut sum, mut n) = (0.0f64, 0usize);
        for i in (0..glare.len()).filter(|&i| glare[i]) {
            let (u, v) = trip.displacement((i % w) as f64, (i / w) as f64, (1e3, 1e3));
            sum += ((u * u + v * v) as f64).sqrt();
            n += 1;
        }
        n > 0 && sum / n as f64 <= PHOTO_ROUND_TRIP
    };
    (
        if round(&f, &k, glare_a) { Some(f) } else { ab },
        if round(&k, &f, glare_b) { Some(k) } else { ba },
    )
}

/// [`region_shift`]'s search reaches this many pixels beyond zero and the displacement it is
/// given, along each axis.
pub const SHIFT_MARGIN: i64 = 6;

/// The whole-pixel shift (sx, sy) in the box between `lo` and `hi` (inclusive) that best lays
/// `region` (pixel indices of a `w` x `h` frame) on the mask `white` of another frame: its pixels
/// landing on white, less the pixels of `ring` (those just outside it) landing on white, so that
/// a region on a wide white area fits no shift better than another. Ties go to the smaller shift.
/// `None` where even the best shift scores under half the region's pixels (the region is not
/// found again: a glare gone in the other frame, or one on a wide white area there).
pub fn region_shift(
    region: &[usize],
    ring: &[usize],
    white: &[bool],
    (w, h): (usize, usize),
    lo: (i64, i64),
    hi: (i64, i64),
) -> Option<(i64, i64)> {
    let hits = |px: &[usize], sx: i64, sy: i64| -> i64 {
        px.iter()
            .filter(|&&i| {
                let (x, y) = ((i % w) as i64 + sx, (i / w) as i64 + sy);
                x >= 0 && y >= 0 && x < w as i64 && y < h as i64 && white[y as usize * w + x as usize]
            })
            .count() as i64
    };
    let mut best = ((0, 0), i64::MIN);
    for sy in lo.1..=hi.1 {
        for sx in lo.0..=hi.0 {
            let score = hits(region, sx, sy) - hits(ring, sx, sy);
            let nearer = sx * sx + sy * sy < best.0.0 * best.0.0 + best.0.1 * best.0.1;
            if score > best.1 || (score == best.1 && nearer) {
                best = ((sx, sy), score);
            }
        }
    }
    (!region.is_empty() && 2 * best.1 >= region.len() as i64).then_some(best.0)
}

/// A region's own motion to another frame (`region`: pixel indices of a `w` x `h` frame): its
/// [`region_shift`] onto that frame's glare `glare_j`, the ring 2 px outside it left out, searched
/// within [`SHIFT_MARGIN`] of zero and of the displacement `(du, dv)` it is expected near.
pub fn region_motion(region: &[usize], glare_j: &[bool], (w, h): (usize, usize), (du, dv): (f64, f64)) -> Option<(i64, i64)> {
    let mut mask = vec![false; w * h];
    for &i in region {
        mask[i] = true;
    }
    let near = dilate(&mask, w, h, 2);
    let ring: Vec<usize> = (0..w * h).filter(|&i| near[i] && !mask[i]).collect();
    let lo = (du.min(0.0).floor() as i64 - SHIFT_MARGIN, dv.min(0.0).floor() as i64 - SHIFT_MARGIN);
    let hi = (du.max(0.0).ceil() as i64 + SHIFT_MARGIN, dv.max(0.0).ceil() as i64 + SHIFT_MARGIN);
    region_shift(region, &ring, glare_j, (w, h), lo, hi)
}

/// The pixels of the centre's glare regions (`regions`, e.g. [`regions`] of [`enclosed`] glare)
/// whose own motion to a neighbour is more than `limit` pixels off the motion `field` gives them
/// there (its mean displacement over the region: under the glare, the plane the neighbour is
/// moved by). A region's own motion is its [`region_motion`] onto the neighbour's glare
/// `glare_j` near the field's displacement; a region not found again there is not marked. A white object's saturated face moves with its outline, a turning
/// object's far from its backdrop's plane; a glare slides over its surface by less (SPADE-2g
/// held-out's neighbours that help under the glare: 3% of their gain more than 6% of the frame's
/// side off; SPADE-mini's that hurt: 72%; docs/aligned.md, thirty-eighth session).
pub fn off_plane_regions(regions: &[Vec<usize>], glare_j: &[bool], field: &Field, limit: f64) -> Vec<bool> {
    let (w, h) = (field.width, field.height);
    let mut out = vec![false; w * h];
    for region in regions.iter().filter(|r| !r.is_empty()) {
        let n = region.len() as f64;
        let (su, sv) = region
            .iter()
            .fold((0.0, 0.0), |(u, v), &i| (u + field.u[i] as f64, v + field.v[i] as f64));
        let (du, dv) = (su / n, sv / n);
        if !du.is_finite() || !dv.is_finite() {
            continue;
        }
        let Some((sx, sy)) = region_motion(region, glare_j, (w, h), (du, dv)) else {
            continue;
        };
        if (sx as f64 - du).hypot(sy as f64 - dv) > limit {
            for &i in region {
                out[i] = true;
            }
        }
    }
    out
}

/// The pixels of `m` (`w` x `h`) in 4-connected regions that touch none of the frame's edges: a
/// highlight on a surface is bounded by the surface around it; what is saturated up to the frame's
/// edge is as often the world behind the scene (a sky, a lamp), bright in the clean target too,
/// whose motion the surface's plane does not give (SPADE-2g val seq_00085: the lower median under
/// every saturated pixel loses 6.2 dB there; docs/aligned.md, eleventh session).
pub fn enclosed(m: &[bool], w: usize, h: usize) -> Vec<bool> {
    let mut out = vec![false; m.len()];
    for region in regions(m, w, h) {
        let touches = region.iter().any(|&i| {
            let (x, y) = (i % w, i / w);
            x == 0 || y == 0 || x + 1 == w || y + 1 == h
        });
        if !touches {
            for i in region {
                out[i] = true;
            }
        }
    }
    out
}

/// The regions of `m` (4-connected) at least `depth` pixels deep: those holding a pixel that
/// survives `depth - 1` erosions by the 4-neighbour cross (a diamond of `2 depth - 1` pixels
/// across fits inside); `depth` 0 or 1: every region.
pub fn deep_regions(m: &[bool], w: usize, h: usize, depth: usize) -> Vec<bool> {
    if depth <= 1 {
        return m.to_vec();
    }
    let mut core = m.to_vec();
    for _ in 1..depth {
        let prev = core.clone();
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                core[i] = prev[i] && x > 0 && prev[i - 1] && x + 1 < w && prev[i + 1] && y > 0 && prev[i - w] && y + 1 < h && prev[i + w];
            }
        }
    }
    let mut out = vec![false; m.len()];
    for region in regions(m, w, h) {
        if region.iter().any(|&i| core[i]) {
            for i in region {
                out[i] = true;
            }
        }
    }
    out
}

/// The 4-connected regions of `m` (`w` x `h`), each as its pixels' indices.
pub fn regions(m: &[bool], w: usize, h: usize) -> Vec<Vec<usize>> {
    let mut seen = vec![false; m.len()];
    let mut out = Vec::new();
    for start in 0..m.len() {
        if !m[start] || seen[start] {
            continue;
        }
        let mut region = vec![start];
        seen[start] = true;
        let mut k = 0;
        while k < region.len() {
            let i = region[k];
            k += 1;
            let (x, y) = (i % w, i / w);
            let mut visit = |j: usize| {
                if m[j] && !seen[j] {
                    seen[j] = true;
                    region.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
        out.push(region);
    }
    out
}

/// The single steps from frame `t` to frame `j`, in order: (a, a + 1) forward, (a, a - 1) back.
pub fn step_path(t: usize, j: usize) -> Vec<(usize, usize)> {
    if j > t {
        (t..j).map(|a| (a, a + 1)).collect()
    } else {
        (j + 1..=t).rev().map(|a| (a, a - 1)).collect()
    }
}

/// The steps' planes from `t` to `j` composed as matrices; `None` where a step has none.
pub fn composed_plane(t: usize, j: usize, plane: impl Fn(usize, usize) -> Option<Homography>) -> Option<Homography> {
    step_path(t, j)
        .iter()
        .try_fold(Homography::IDENTITY, |acc, &(a, b)| plane(a, b).map(|h| acc.then(&h)))
}

/// Where `m` holds within `r` pixels (a square window): a row pass, then a column pass.
pub fn dilate(m: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    let mut rows = vec![false; w * h];
    for y in 0..h {
        spread(m, &mut rows, y * w, 1, w, r);
    }
    let mut out = vec![false; w * h];
    for x in 0..w {
        spread(&rows, &mut out, x, w, h, r);
    }
    out
}

/// One line of [`dilate`]: the `len` elements from `start` `stride` apart are set in `dst` where
/// `src` holds within `r` of them, from the distance to the last set one on each side (a pass each).
fn spread(src: &[bool], dst: &mut [bool], start: usize, stride: usize, len: usize, r: usize) {
    let at = |i: usize| start + i * stride;
    let mut last: Option<usize> = None;
    for i in 0..len {
        if src[at(i)] {
            last = Some(i);
        }
        dst[at(i)] = last.is_some_and(|l| i - l <= r);
    }
    let mut next: Option<usize> = None;
    for i in (0..len).rev() {
        if src[at(i)] {
            next = Some(i);
        }
        dst[at(i)] |= next.is_some_and(|n| n - i <= r);
    }
}

/// One frame as [`step`] needs it: the frame model's highlight-free estimate (luma), the
/// confidence 1 - highlight map, and where its flow is unsure ([`unsure`]).
pub struct StepFrame<'a> {
    pub grey: &'a Grey,
    pub conf: &'a Grey,
    pub unsure: &'a [bool],
}

/// The flows between neighbouring frames a and b both ways, a -> b and b -> a: Lucas-Kanade on
/// the estimates (highlights down-weighted), then each filled under its frame's glare by the
/// motion model fitted around it ([`fill`]). Flows to farther frames chain these steps
/// (`align::chain_by`): a planar model stays right over several frames where Lucas-Kanade on
/// glare does not.
pub fn step(a: &StepFrame, b: &StepFrame, p: &crate::align::FlowParams, fp: &FillParams) -> (Field, Field) {
    let ab = crate::align::estimate(a.grey, b.grey, Some(a.conf), Some(b.conf), p);
    let ba = crate::align::estimate(b.grey, a.grey, Some(b.conf), Some(a.conf), p);
    (fill(a.grey, &ab, &ba, a.unsure, fp), fill(b.grey, &ba, &ab, b.unsure, fp))
}

/// Where frame A's pixel can be taken from B along the motion model's flow: forward-backward
/// consistent and, where neither frame is [`unsure`] there (A's mask, and B's at the point the flow
/// reaches), photometrically too (`align::valid_waived`). Under glare the frame model's estimate
/// may still hold the glare a neighbour does not, so the photometric test would reject exactly the
/// neighbours that see under it; it stays wherever the flow is Lucas-Kanade's own, so a cut
/// between shots still fails it.
pub fn valid(a: &Grey, b: &Grey, ab: &Field, ba: &Field, unsure_a: &[bool], unsure_b: &[bool]) -> Vec<bool> {
    let grey = |m: &[bool]| Grey {
        width: a.width,
        height: a.height,
        data: m.iter().map(|&u| if u { 1.0 } else { 0.0 }).collect(),
    };
    crate::align::valid_waived(a, b, ab, ba, Some((&grey(unsure_a), &grey(unsure_b), 0.5)))
}

/// A neighbour's validity at the centre's pixels (`valid`, from [`valid`] or
/// `align::valid_waived`) with the forward-backward test waived where the centre's input is
/// saturated (`blind`, [`saturated`]): there the backward flow from the neighbour lands in the
/// centre's glare, where no step had data, so it fails the test although the forward flow (the
/// composed plane of `chain_planes`) is right (SPADE-2g val, pictures: 6-16% of the centre's
/// saturated pixels pass it, 61-100% along the exact flow; docs/aligned.md, eleventh session). The
/// photometric test is waived there already (the centre is [`unsure`] wherever it is saturated),
/// so under glare a neighbour's pixel then counts wherever it is in view; the fusion stage weighs
/// it by its own highlight map.
pub fn waive_under_glare(valid: &mut [bool], blind: &[bool]) {
    assert_eq!(valid.len(), blind.len(), "waive_under_glare: sizes");
    for (v, &b) in valid.iter_mut().zip(blind) {
        *v |= b;
    }
}

/// The centre's `blind` pixels (frame `t`) where [`waive_under_glare`] may waive the test for
/// neighbour `j` when only the regions the composed plane explains are to be waived: those whose
/// ring the steps' planes composed t -> j ([`composed_plane`]) move within `tol` px of the chained
/// dense flow ([`plane_explained`]); none where the steps give no plane. Under glare `tvl1-plane`
/// moves the centre's pixels by that plane; a region it does not explain (a turning box, a screen
/// whose frame-wide plane is the table's) is better left to the centre's estimate.
pub fn explained_blind<'a>(
    (t, j): (usize, usize),
    step: impl Fn(usize, usize) -> &'a Field,
    plane: impl Fn(usize, usize) -> Option<Homography>,
    blind: &[bool],
    tol: f32,
) -> Vec<bool> {
    match composed_plane(t, j, plane) {
        Some(h) => plane_explained(&crate::align::chain_by(t, j, step), &h, blind, tol),
        None => vec![false; blind.len()],
    }
}

/// How far outside a saturated region [`plane_explained`] compares the plane with the data (in
/// pixels beyond the region, which [`saturated`] has already widened by [`UNSURE_WIDEN`]).
pub const RING: usize = 3;

/// The pixels of `blind` (`f`'s extent) in 4-connected regions whose motion the plane `h` gives:
/// on the region's ring (the pixels within [`RING`] of it, outside `blind`, where `f` is the
/// chained dense flow of data), the median distance between `h`'s displacement and `f` is at
/// most `tol` pixels. A print or a varnished panel moves as its plane on every side of its glare;
/// a curved object turning (SPADE-mini-g's vases and cylinders) does not, and there the plane
/// moves the glare's pixels to another part of the surface, or off it. A region with no ring
/// pixel is not explained.
pub fn plane_explained(f: &Field, h: &Homography, blind: &[bool], tol: f32) -> Vec<bool> {
    let (w, ht) = (f.width, f.height);
    assert_eq!(blind.len(), w * ht, "plane_explained: sizes");
    let mut out = vec![false; w * ht];
    let mut label = vec![usize::MAX; w * ht];
    let regions = regions(blind, w, ht);
    for (r, region) in regions.iter().enumerate() {
        for &i in region {
            label[i] = r;
        }
    }
    let mut d: Vec<f32> = Vec::new();
    for (r, region) in regions.iter().enumerate() {
        // The region's bounding box widened by RING, and the ring within it.
        let (mut x0, mut y0, mut x1, mut y1) = (w, ht, 0, 0);
        for &i in region {
            let (x, y) = (i % w, i / w);
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
        }
        let (x0, y0) = (x0.saturating_sub(RING), y0.saturating_sub(RING));
        let (x1, y1) = ((x1 + RING).min(w - 1), (y1 + RING).min(ht - 1));
        let (bw, bh) = (x1 - x0 + 1, y1 - y0 + 1);
        let own: Vec<bool> = (0..bw * bh).map(|k| label[(y0 + k / bw) * w + x0 + k % bw] == r).collect();
        let near = dilate(&own, bw, bh, RING);
        d.clear();
        for k in (0..bw * bh).filter(|&k| near[k]) {
            let i = (y0 + k / bw) * w + x0 + k % bw;
            if blind[i] {
                continue;
            }
            let (u, v) = h.displacement((i % w) as f64, (i / w) as f64, (f32::NAN, f32::NAN));
            d.push(((u - f.u[i]).powi(2) + (v - f.v[i]).powi(2)).sqrt());
        }
        d.retain(|x| x.is_finite());
        if d.is_empty() {
            continue;
        }
        let m = d.len() / 2;
        let (_, median, _) = d.select_nth_unstable_by(m, f32::total_cmp);
        if *median <= tol {
            for &i in region {
                out[i] = true;
            }
        }
    }
    out
}

/// The pixels of `blind` (`a`'s extent) in 4-connected regions whose surroundings the plane `h`
/// (a -> b) carries onto `b`'s picture: on the region's ring (the pixels within [`RING`] of it,
/// outside `blind`), the mean absolute difference between `a` and `b` sampled where `h` puts
/// them is at most `tol`. A photometric test of the plane where the picture has data, with no
/// dense flow chained across the window (whose drift grows with the offset). A region with no
/// ring pixel in `b`'s view is not carried.
pub fn plane_carries(a: &Grey, b: &Grey, h: &Homography, blind: &[bool], tol: f32) -> Vec<bool> {
    let (w, ht) = (a.width, a.height);
    assert_eq!(blind.len(), w * ht, "plane_carries: sizes");
    let mut out = vec![false; w * ht];
    for region in regions(blind, w, ht) {
        let (mut x0, mut y0, mut x1, mut y1) = (w, ht, 0, 0);
        for &i in &region {
            let (x, y) = (i % w, i / w);
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
        }
        let (x0, y0) = (x0.saturating_sub(RING), y0.saturating_sub(RING));
        let (x1, y1) = ((x1 + RING).min(w - 1), (y1 + RING).min(ht - 1));
        let (bw, bh) = (x1 - x0 + 1, y1 - y0 + 1);
        let mut own = vec![false; bw * bh];
        for &i in &region {
            own[(i / w - y0) * bw + i % w - x0] = true;
        }
        let near = dilate(&own, bw, bh, RING);
        let (mut sum, mut count) = (0.0f64, 0usize);
        for k in (0..bw * bh).filter(|&k| near[k]) {
            let i = (y0 + k / bw) * w + x0 + k % bw;
            if blind[i] {
                continue;
            }
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            let Some((px, py)) = h.apply(x, y) else { continue };
            if px < 0.0 || py < 0.0 || px > (w - 1) as f64 || py > (ht - 1) as f64 {
                continue;
            }
            sum += (b.sample(px as f32, py as f32) - a.data[i]).abs() as f64;
            count += 1;
        }
        if count > 0 && sum / count as f64 <= tol as f64 {
            for &i in &region {
                out[i] = true;
            }
        }
    }
    out
}

#[cfg(test)]
// Per-pixel checks over parallel planes read clearest indexed.
#[allow(clippy::needless_range_loop)]
mod tests {

    /// A region is explained where the plane moves its ring as the data does, not where the
    /// surface around it moves otherwise; a region with no ring outside the glare is not.
    #[test]
    fn the_plane_explains_a_region_only_where_its_ring_moves_with_it() {
        let (w, h) = (24, 12);
        // Two glare regions: A (x 3..7, y 4..8) on a surface moving by (2, 0) as the plane,
        // B (x 15..19, y 4..8) on a surface moving by (0, 3).
        let mut blind = vec![false; w * h];
        let mut f = crate::align::Field::zeros(w, h);
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                blind[i] = (4..8).contains(&y) && ((3..7).contains(&x) || (15..19).contains(&x));
                if x >= 12 {
                    f.v[i] = 3.0;
                } else {
                    f.u[i] = 2.0;
                }
                // Inside the glare the chained field is anything (no data there).
                if blind[i] {
                    f.u[i] = -9.0;
                }
            }
        }
        let plane = Homography([1.0, 0.0, 2.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        let e = plane_explained(&f, &plane, &blind, 0.5);
        for i in 0..w * h {
            let a = blind[i] && i % w < 12;
            assert_eq!(e[i], a, "pixel ({}, {})", i % w, i / w);
        }
        // Off by 0.4 px on the ring: within 0.5, not within 0.3.
        let off = Homography([1.0, 0.0, 2.4, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        assert!(plane_explained(&f, &off, &blind, 0.5)[5 * w + 4]);
        assert!(!plane_explained(&f, &off, &blind, 0.3)[5 * w + 4]);
        // A frame that is all glare has no ring.
        let all = vec![true; w * h];
        assert!(plane_explained(&f, &plane, &all, 100.0).iter().all(|&v| !v));
    }

    /// A region is carried where the plane puts its surroundings on the same picture in the
    /// other frame: a texture moved by (2, 0) is carried by that translation, not by none, and
    /// not by (2, 0) where the surroundings moved otherwise.
    #[test]
    fn the_plane_carries_a_region_only_where_its_ring_lands_on_the_same_picture() {
        let (w, h) = (32, 16);
        let tex = |x: f32, y: f32| 0.5 + 0.3 * (0.9 * x).sin() * (0.7 * y).cos();
        let mut a = Grey::new(w, h, 0.0);
        let mut b = Grey::new(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                a.data[y * w + x] = tex(x as f32, y as f32);
                // The left half moves by (2, 0), the right half stays.
                let dx = if x < 16 { 2.0 } else { 0.0 };
                b.data[y * w + x] = tex(x as f32 - dx, y as f32);
            }
        }
        let mut blind = vec![false; w * h];
        for y in 6..10 {
            for x in 5..9 {
                blind[y * w + x] = true;
                blind[y * w + x + 16] = true;
            }
        }
        let shift = Homography([1.0, 0.0, 2.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        let c = plane_carries(&a, &b, &shift, &blind, 0.02);
        assert!(c[7 * w + 6], "the left region moved by the plane");
        assert!(!c[7 * w + 22], "the right region did not move");
        assert!(c.iter().zip(&blind).all(|(&c, &b)| !c || b), "only glare pixels");
        assert!(plane_carries(&a, &b, &Homography::IDENTITY, &blind, 0.02)[7 * w + 22]);
        assert!(!plane_carries(&a, &b, &Homography::IDENTITY, &blind, 0.02)[7 * w + 6]);
    }

    /// Regions touching an edge are left out, enclosed ones kept whole.
    #[test]
    fn only_the_regions_that_touch_no_edge_are_enclosed() {
        // 5 x 4:  X . . . .
        //         . . X X .
        //         . . X . .
        //         . . . . X
        let m: Vec<bool> = "X......XX...X......X".chars().map(|c| c == 'X').collect();
        assert_eq!(m.len(), 20);
        let e = enclosed(&m, 5, 4);
        let want: Vec<bool> = (0..20).map(|i| [7, 8, 12].contains(&i)).collect();
        assert_eq!(e, want);
        assert!(enclosed(&[true; 12], 4, 3).iter().all(|&v| !v), "the whole frame touches its edges");
    }

    /// The waiver only ever adds validity, and only at the blind pixels.
    #[test]
    fn the_waiver_adds_validity_only_where_blind() {
        let mut v = vec![true, false, false, true];
        waive_under_glare(&mut v, &[false, true, false, true]);
        assert_eq!(v, vec![true, true, false, true]);
    }

    /// 4-connected regions: a diagonal touch does not join two, a region wraps no row, and every
    /// marked pixel is in exactly one.
    #[test]
    fn regions_are_4_connected_and_cover_the_mask_once() {
        // 5 x 3:  X X . . X
        //         . . X . X
        //         X . . X X
        let m: Vec<bool> = "XX..X..X.XX..XX".chars().map(|c| c == 'X').collect();
        let mut r = regions(&m, 5, 3);
        for g in &mut r {
            g.sort();
        }
        r.sort();
        assert_eq!(r, vec![vec![0, 1], vec![4, 9, 13, 14], vec![7], vec![10]]);
        assert!(regions(&[false; 6], 3, 2).is_empty());
    }
    use super::*;

    fn grid(h: &Homography, n: usize) -> Vec<Sample> {
        let mut s = Vec::new();
        for y in 0..n {
            for x in 0..n {
                let (xf, yf) = (x as f64 * 8.0, y as f64 * 8.0);
                let (px, py) = h.apply(xf, yf).unwrap();
                s.push(Sample {
                    x: xf,
                    y: yf,
                    u: px - xf,
                    v: py - yf,
                    w: 1.0,
                });
            }
        }
        s
    }

    const PERSPECTIVE: Homography = Homography([1.02, 0.03, 3.5, -0.02, 0.99, -2.25, 1e-4, -5e-5, 1.0]);

    #[test]
    fn fit_recovers_a_perspective_homography_exactly() {
        let h = fit(&grid(&PERSPECTIVE, 8)).unwrap();
        for (a, b) in h.0.iter().zip(&PERSPECTIVE.0) {
            assert!((a - b).abs() < 1e-9, "{:?} vs {:?}", h.0, PERSPECTIVE.0);
        }
    }

    #[test]
    fn fit_refuses_too_few_or_collinear_points() {
        let s = grid(&PERSPECTIVE, 8);
        assert!(fit(&s[..3]).is_none());
        // One row of the grid: all on a line.
        assert!(fit(&s[..8]).is_none());
        let zero: Vec<Sample> = s.iter().map(|p| Sample { w: 0.0, ..*p }).collect();
        assert!(fit(&zero).is_none());
    }

    #[test]
    fn ransac_ignores_a_third_of_gross_outliers() {
        let mut s = grid(&PERSPECTIVE, 12);
        let mut rng = Rng::new(7);
        for (k, p) in s.iter_mut().enumerate() {
            if k % 3 == 0 {
                p.u += rng.range(-20.0, 20.0);
                p.v += rng.range(-20.0, 20.0);
            }
        }
        let (h, inl) = ransac(&s, &RansacParams::default()).unwrap();
        let good = inl.iter().filter(|&&b| b).count();
        assert!(good >= s.len() * 2 / 3 - 2, "{good} of {}", s.len());
        // The model's field matches the true one to a hundredth of a pixel over the frame.
        let (a, b) = (h.field(96, 96), PERSPECTIVE.field(96, 96));
        assert!(a.epe(&b, None) < 0.01, "{}", a.epe(&b, None));
    }

    #[test]
    fn the_identity_is_recovered_from_a_still_shot_and_nothing_from_nothing() {
        let s = grid(&Homography::IDENTITY, 6);
        let (h, _) = ransac(&s, &RansacParams::default()).unwrap();
        assert!(h.field(48, 48).max_len() < 1e-9);
        assert!(ransac(&[], &RansacParams::default()).is_none());
        let (f, covered) = tiled(&[], 16, 16, 8, 10, &RansacParams::default());
        assert!(covered.iter().all(|&c| !c) && f.max_len() == 0.0);
    }

    #[test]
    fn dilate_widens_by_exactly_r_and_keeps_nothing_from_nothing() {
        let (w, h) = (9, 7);
        let mut m = vec![false; w * h];
        assert!(dilate(&m, w, h, 3).iter().all(|&b| !b));
        m[3 * w + 4] = true;
        let d = dilate(&m, w, h, 2);
        for y in 0..h {
            for x in 0..w {
                let inside = (x as i64 - 4).abs() <= 2 && (y as i64 - 3).abs() <= 2;
                assert_eq!(d[y * w + x], inside, "({x}, {y})");
            }
        }
    }

    /// A disc of unsure pixels at (cx, cy), radius r, over a w x h frame.
    fn disc(w: usize, h: usize, cx: f64, cy: f64, r: f64) -> Vec<bool> {
        (0..w * h)
            .map(|i| ((i % w) as f64 - cx).powi(2) + ((i / w) as f64 - cy).powi(2) < r * r)
            .collect()
    }

    /// The field's inverse, close enough for the forward-backward check.
    fn negated(f: &Field) -> Field {
        Field {
            u: f.u.iter().map(|u| -u).collect(),
            v: f.v.iter().map(|v| -v).collect(),
            ..f.clone()
        }
    }

    #[test]
    fn a_glare_region_gets_the_plane_its_ring_agrees_on() {
        // A plane rotating and zooming: a dense flow smooths a constant patch across the glare
        // (what TV-L1 leaves there); the ring around it pins the homography.
        let (w, h) = (96, 96);
        let truth = Homography([1.03, 0.04, -1.0, -0.04, 1.03, 2.0, 0.0, 0.0, 1.0]);
        let exact = truth.field(w, h);
        let unsure = disc(w, h, 48.0, 44.0, 14.0);
        let mut ab = exact.clone();
        let c = 44 * w + 48;
        for i in (0..w * h).filter(|&i| unsure[i]) {
            (ab.u[i], ab.v[i]) = (exact.u[c], exact.v[c]);
        }
        let before = ab.epe(&exact, Some(&unsure));
        assert!(before > 0.2, "the test's patch must be wrong to begin with: {before}");
        let out = fill_rings(&ab, &negated(&ab), &unsure, &RingParams::default());
        let after = out.epe(&exact, Some(&unsure));
        assert!(after < 0.01, "{before} -> {after}");
        // Outside the glare nothing changes.
        assert!(
            (0..w * h)
                .filter(|&i| !unsure[i])
                .all(|i| out.u[i] == ab.u[i] && out.v[i] == ab.v[i])
        );
    }

    /// How many pixels two fields differ at.
    fn changed(a: &Field, b: &Field) -> usize {
        (0..a.u.len()).filter(|&i| a.u[i] != b.u[i] || a.v[i] != b.v[i]).count()
    }

    #[test]
    fn a_ring_over_two_surfaces_or_one_side_leaves_the_flow_alone() {
        let (w, h) = (96, 96);
        // Two surfaces meeting at x = 48 under the glare: left still, right moving 8 px.
        let mut ab = Field::zeros(w, h);
        for i in (0..w * h).filter(|&i| i % w >= 48) {
            ab.u[i] = 8.0;
        }
        let unsure = disc(w, h, 48.0, 48.0, 12.0);
        let out = fill_rings(&ab, &negated(&ab), &unsure, &RingParams::default());
        assert_eq!(changed(&out, &ab), 0, "no plane fits both surfaces");
        // Glare at the frame's corner: the ring sees it from two octants only.
        let still = Homography([1.02, 0.0, 0.5, 0.0, 1.02, 0.5, 0.0, 0.0, 1.0]).field(w, h);
        let mut ab = still.clone();
        let unsure = disc(w, h, 0.0, 0.0, 20.0);
        for i in (0..w * h).filter(|&i| unsure[i]) {
            ab.u[i] = 9.0;
        }
        let out = fill_rings(&ab, &negated(&ab), &unsure, &RingParams::default());
        assert_eq!(changed(&out, &ab), 0, "a corner region is extrapolated from one side: left alone");
        // Nothing unsure, or everything: the flow as it was, no NaN.
        let none = vec![false; w * h];
        assert_eq!(
            changed(&fill_rings(&still, &negated(&still), &none, &RingParams::default()), &still),
            0
        );
        let all = vec![true; w * h];
        assert_eq!(
            changed(&fill_rings(&still, &negated(&still), &all, &RingParams::default()), &still),
            0
        );
    }

    #[test]
    fn glare_is_filled_by_the_plane_around_it() {
        // A textured plane moved by a known homography; Lucas-Kanade's flow is replaced by
        // garbage inside a disc (as glare would drag it), which `fill` must repair from around it.
        let (w, h) = (96, 96);
        let truth = Homography([1.01, 0.02, 1.5, -0.015, 1.0, -0.75, 0.0, 0.0, 1.0]);
        let exact = truth.field(w, h);
        let tex = |x: f64, y: f64| (0.5 + 0.25 * (x * 0.7).sin() * (y * 0.45).cos() + 0.2 * ((x + 2.0 * y) * 0.31).sin()) as f32;
        let a = Grey {
            width: w,
            height: h,
            data: (0..w * h).map(|i| tex((i % w) as f64, (i / w) as f64)).collect(),
        };
        let mut ab = exact.clone();
        // The backward field: the inverse map sampled at B's pixels, close enough for the check.
        let mut ba = Field::zeros(w, h);
        for i in 0..w * h {
            ba.u[i] = -exact.u[i];
            ba.v[i] = -exact.v[i];
        }
        let mut unsure = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                if (x as f64 - 48.0).powi(2) + (y as f64 - 40.0).powi(2) < 144.0 {
                    let i = y * w + x;
                    unsure[i] = true;
                    ab.u[i] = -6.0;
                    ab.v[i] = 5.0;
                }
            }
        }
        let only = FillParams {
            beyond: None,
            ..FillParams::default()
        };
        let filled = fill(&a, &ab, &ba, &unsure, &only);
        let m: Vec<bool> = unsure.clone();
        assert!(ab.epe(&exact, Some(&m)) > 5.0);
        assert!(filled.epe(&exact, Some(&m)) < 0.05, "{}", filled.epe(&exact, Some(&m)));
        // Outside the glare the flow is left exactly as it was.
        for i in 0..w * h {
            if !unsure[i] {
                assert_eq!((filled.u[i], filled.v[i]), (ab.u[i], ab.v[i]));
            }
        }
        // Beyond the glare (the default): a flow 0.5 px off on a flat patch is replaced by the
        // model; one 4 px off where the picture is strongly textured (another surface) is kept.
        let mut a2 = a.clone();
        let mut ab2 = ab.clone();
        let (flat, other) = (
            |x: usize, y: usize| (8..20).contains(&x) && (70..84).contains(&y),
            |x: usize, y: usize| (70..84).contains(&x) && (70..84).contains(&y),
        );
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if flat(x, y) {
                    a2.data[i] = 0.5;
                    ab2.u[i] += 0.5;
                } else if other(x, y) {
                    a2.data[i] = if (x / 2 + y / 2) % 2 == 0 { 0.0 } else { 1.0 };
                    ab2.u[i] += 4.0;
                }
            }
        }
        let f2 = fill(&a2, &ab2, &ba, &unsure, &FillParams::default());
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if flat(x, y) && x > 10 && x < 18 && y > 72 && y < 82 {
                    assert!(
                        (f2.u[i] - exact.u[i]).abs() < 0.05,
                        "flat ({x}, {y}): {} vs {}",
                        f2.u[i],
                        exact.u[i]
                    );
                }
                if other(x, y) && x > 72 && x < 82 && y > 72 && y < 82 {
                    assert_eq!(f2.u[i], ab2.u[i], "textured ({x}, {y})");
                }
            }
        }
    }

    fn texture(w: usize, h: usize, dx: f64, dy: f64) -> Grey {
        let t = |x: f64, y: f64| (0.5 + 0.22 * (x * 0.61).sin() * (y * 0.43).cos() + 0.18 * ((x + 1.7 * y) * 0.29).sin()) as f32;
        Grey {
            width: w,
            height: h,
            data: (0..w * h).map(|i| t((i % w) as f64 - dx, (i / w) as f64 - dy)).collect(),
        }
    }

    /// The 3x3 inverse of a homography (cofactors), scaled to h33 = 1.
    fn inverse(m: &Homography) -> Homography {
        let a = &m.0;
        let c = [
            a[4] * a[8] - a[5] * a[7],
            a[2] * a[7] - a[1] * a[8],
            a[1] * a[5] - a[2] * a[4],
            a[5] * a[6] - a[3] * a[8],
            a[0] * a[8] - a[2] * a[6],
            a[2] * a[3] - a[0] * a[5],
            a[3] * a[7] - a[4] * a[6],
            a[1] * a[6] - a[0] * a[7],
            a[0] * a[4] - a[1] * a[3],
        ];
        Homography(c.map(|v| v / c[8]))
    }

    /// Frame a: the texture with a saturated disc (glare) at (cx, cy); frame b: the same surface
    /// moved by `truth` (a(x) = b(truth x)), the glare where it was (it follows the light), and
    /// where each lends itself to the fit (off the disc, widened).
    fn glare_pair(w: usize, h: usize, truth: &Homography, (cx, cy, r): (f64, f64, f64)) -> (Grey, Grey, Vec<bool>, Vec<bool>) {
        // Fine detail and a broad shading (periods of 10-22 px and about 70 px), as a print has.
        let t = |x: f64, y: f64| {
            (0.45 + 0.18 * (x * 0.61).sin() * (y * 0.43).cos() + 0.14 * ((x + 1.7 * y) * 0.29).sin() + 0.12 * (x * 0.09 - y * 0.07).sin())
                as f32
        };
        let back = inverse(truth);
        let sat = disc(w, h, cx, cy, r);
        let mut a = Grey::new(w, h, 0.0);
        let mut b = Grey::new(w, h, 0.0);
        for i in 0..w * h {
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            let (sx, sy) = back.apply(x, y).unwrap();
            a.data[i] = if sat[i] { 1.0 } else { t(x, y) };
            b.data[i] = if sat[i] { 1.0 } else { t(sx, sy) };
        }
        let usable = photo_usable(&dilate(&sat, w, h, UNSURE_WIDEN), &vec![0.0; w * h]);
        (a, b, usable.clone(), usable)
    }

    /// The mean distance between two homographies' displacements over `at`'s pixels.
    fn apart(p: &Homography, q: &Homography, at: &[bool], w: usize) -> f64 {
        let pts: Vec<usize> = (0..at.len()).filter(|&i| at[i]).collect();
        pts.iter()
            .map(|&i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                let (a, b) = (p.displacement(x, y, (0.0, 0.0)), q.displacement(x, y, (0.0, 0.0)));
                (((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)) as f64).sqrt()
            })
            .sum::<f64>()
            / pts.len() as f64
    }

    #[test]
    fn the_plane_fitted_between_two_frames_takes_out_the_composed_steps_drift() {
        // The surface turns, zooms and moves by several pixels; the plane to refine is 3 px and
        // 1.5% off (what composing eight steps that are each a little short leaves); a glare disc
        // stays put in both frames, saturated.
        let (w, h) = (96, 96);
        let truth = Homography([1.02, 0.03, 4.0, -0.03, 1.02, -3.0, 1e-5, -2e-5, 1.0]);
        let (a, b, ua, ub) = glare_pair(w, h, &truth, (50.0, 44.0, 12.0));
        let off = Homography([1.005, 0.03, 1.0, -0.03, 1.005, -1.5, 1e-5, -2e-5, 1.0]);
        let under = disc(w, h, 50.0, 44.0, 12.0);
        assert!(apart(&off, &truth, &under, w) > 2.0, "the start was meant to be off");
        let fitted = photometric_plane(&a, &b, &off, &ua, &ub).expect("a fit");
        let e = apart(&fitted, &truth, &under, w);
        assert!(e < 0.1, "refined plane {e} px off under the glare");
        // Both ways, each kept: the other undoes it.
        let (ab, ba) = refined_planes(&a, &b, (Some(off), Some(inverse(&off))), (&ua, &ub), (&under, &under));
        assert!(apart(&ab.unwrap(), &truth, &under, w) < 0.1);
        assert!(apart(&ba.unwrap(), &inverse(&truth), &under, w) < 0.1);
        // On the frames' pyramids, made once (as spade-infer shares them between pairs): the
        // same planes to the bit, whichever way round the pair is taken.
        let (pa, pb) = (PhotoPyramid::new(&a), PhotoPyramid::new(&b));
        assert_eq!(photometric_plane_on(&pa, &pb, &off, &ua, &ub), Some(fitted));
        assert_eq!(
            refined_planes_on(&pa, &pb, (Some(off), Some(inverse(&off))), (&ua, &ub), (&under, &under)),
            (ab, ba)
        );
        assert_eq!(
            refined_planes_on(&pb, &pa, (Some(inverse(&off)), Some(off)), (&ub, &ua), (&under, &under)),
            (ba, ab)
        );
        // No glare in either frame: nothing under it to move, the planes as given.
        let none = vec![false; w * h];
        assert_eq!(
            refined_planes(&a, &b, (Some(off), None), (&ua, &ub), (&none, &none)),
            (Some(off), None)
        );
    }

    #[test]
    fn a_region_that_moves_off_the_plane_is_marked_one_that_slides_less_or_vanishes_is_not() {
        // A white disc of radius 6 in the centre frame; the plane moves the surface 3 px right.
        let (w, h) = (64, 48);
        let centre = disc(w, h, 30.0, 24.0, 6.0);
        let regions = regions(&enclosed(&centre, w, h), w, h);
        assert_eq!(regions.len(), 1);
        let mut field = Field::zeros(w, h);
        field.u.iter_mut().for_each(|u| *u = 3.0);
        let limit = 4.5;
        // Found again 9 px right, 1 down (a white object carried off by its own motion): 6.1 px off.
        let moved = disc(w, h, 39.0, 25.0, 6.0);
        assert_eq!(region_shift(&regions[0], &[], &moved, (w, h), (-10, -10), (20, 10)), Some((9, 1)));
        assert!(
            off_plane_regions(&regions, &moved, &field, limit)
                .iter()
                .zip(&centre)
                .all(|(&o, &c)| o == c)
        );
        // Found 1 px left (a glare that slides over its surface less than the surface moves): 4 px
        // off, under the limit.
        let slid = disc(w, h, 29.0, 24.0, 6.0);
        assert!(!off_plane_regions(&regions, &slid, &field, limit).contains(&true));
        // Gone in the neighbour (the glare uncovered there), or the neighbour white all over: not
        // found again, so not marked.
        assert_eq!(
            region_shift(&regions[0], &[], &vec![false; w * h], (w, h), (-10, -10), (20, 10)),
            None
        );
        assert!(!off_plane_regions(&regions, &vec![false; w * h], &field, limit).contains(&true));
        assert!(!off_plane_regions(&regions, &vec![true; w * h], &field, limit).contains(&true));
        // Moved farther than the search reaches (6 px beyond 0 and the plane's 3): not found.
        let far = disc(w, h, 50.0, 24.0, 6.0);
        assert!(!off_plane_regions(&regions, &far, &field, limit).contains(&true));
    }

    #[test]
    fn a_plane_on_a_surface_without_texture_is_left_as_composed() {
        // A flat grey frame pins no motion: the fit has nothing to go on (a singular system) and
        // the composed planes stand; so does a frame whose every pixel is saturated (none usable).
        let (w, h) = (64, 64);
        let flat = Grey::new(w, h, 0.4);
        let start = Homography([1.0, 0.0, 2.0, 0.0, 1.0, -1.0, 0.0, 0.0, 1.0]);
        let all = vec![true; w * h];
        assert_eq!(photometric_plane(&flat, &flat, &start, &all, &all), None);
        let glare = disc(w, h, 32.0, 32.0, 8.0);
        let planes = (Some(start), Some(inverse(&start)));
        assert_eq!(refined_planes(&flat, &flat, planes, (&all, &all), (&glare, &glare)), planes);
        let none = vec![false; w * h];
        let tex = texture(w, h, 0.0, 0.0);
        assert_eq!(photometric_plane(&tex, &tex, &start, &none, &all), None);
        // Frames of another size than the first: no fit.
        assert_eq!(photometric_plane(&tex, &Grey::new(32, 32, 0.5), &start, &all, &all), None);
    }

    #[test]
    fn a_step_under_still_glare_follows_the_surface_not_the_glare() {
        // The surface moves by (1.5, -0.75) px; a saturated disc stays where it is in both frames
        // (glare moves with the light, not the surface), and the highlight map marks it.
        let (w, h) = (96, 96);
        let (mut a, mut b) = (texture(w, h, 0.0, 0.0), texture(w, h, 1.5, -0.75));
        let disc: Vec<bool> = (0..w * h)
            .map(|i| ((i % w) as f64 - 50.0).powi(2) + ((i / w) as f64 - 44.0).powi(2) < 100.0)
            .collect();
        let mut map = vec![0.0f32; w * h];
        for i in 0..w * h {
            if disc[i] {
                a.data[i] = 1.0;
                b.data[i] = 1.0;
                map[i] = 1.0;
            }
        }
        let conf = Grey {
            data: map.iter().map(|m| 1.0 - m).collect(),
            ..a.clone()
        };
        let rgb = |g: &Grey| g.data.iter().flat_map(|&v| [v, v, v]).collect::<Vec<f32>>();
        let (ua, ub) = (unsure(&rgb(&a), &map, w, h), unsure(&rgb(&b), &map, w, h));
        let fa = StepFrame {
            grey: &a,
            conf: &conf,
            unsure: &ua,
        };
        let fb = StepFrame {
            grey: &b,
            conf: &conf,
            unsure: &ub,
        };
        let (ab, ba) = step(&fa, &fb, &crate::align::FlowParams::default(), &FillParams::default());
        let mut truth = Field::zeros(w, h);
        truth.u.iter_mut().for_each(|u| *u = 1.5);
        truth.v.iter_mut().for_each(|v| *v = -0.75);
        let e = ab.epe(&truth, Some(&disc));
        let lk = crate::align::estimate(&a, &b, Some(&conf), Some(&conf), &crate::align::FlowParams::default());
        let e_lk = lk.epe(&truth, Some(&disc));
        assert!(e < 0.1 && e_lk > 3.0 * e, "EPE under the glare {e}, Lucas-Kanade alone {e_lk}");
        let back = Field {
            u: vec![-1.5; w * h],
            v: vec![0.75; w * h],
            width: w,
            height: h,
        };
        assert!(ba.epe(&back, Some(&disc)) < 0.1);
        // Valid there: the photometric test is waived under the glare, the flows agree.
        let v = valid(&a, &b, &ab, &ba, &ua, &ub);
        let inner: Vec<usize> = (0..w * h).filter(|&i| disc[i]).collect();
        assert!(inner.iter().filter(|&&i| v[i]).count() * 10 >= inner.len() * 9);
    }

    #[test]
    fn a_cut_fails_the_photometric_test_except_where_unsure() {
        let (w, h) = (64, 64);
        let (a, b) = (texture(w, h, 0.0, 0.0), texture(w, h, 17.0, 5.0));
        let b = Grey {
            data: b.data.iter().map(|v| 1.0 - v).collect(),
            ..b
        };
        let zero = Field::zeros(w, h);
        let none = vec![false; w * h];
        let all = vec![true; w * h];
        let share = |v: Vec<bool>| v.iter().filter(|&&b| b).count() as f64 / (w * h) as f64;
        assert!(share(valid(&a, &b, &zero, &zero, &none, &none)) < 0.35);
        assert_eq!(share(valid(&a, &b, &zero, &zero, &all, &none)), 1.0);
    }

    #[test]
    fn a_model_is_not_extrapolated_beyond_the_flows_it_was_fitted_to() {
        // Samples only in the left quarter, the flow growing to the right (u = 0.2 x): the model
        // is exact, but far from its samples it would predict flows none of them had.
        let mut s = Vec::new();
        for y in (0..64).step_by(2) {
            for x in (0..16).step_by(2) {
                s.push(Sample {
                    x: x as f64,
                    y: y as f64,
                    u: 0.2 * x as f64,
                    v: 0.0,
                    w: 1.0,
                });
            }
        }
        let (f, covered) = tiled(&s, 64, 64, 64, 10, &RansacParams::default());
        assert!(covered[30 * 64 + 10] && (f.u[30 * 64 + 10] - 2.0).abs() < 1e-4);
        // Within RANGE_MARGIN of the samples' largest flow (2.8 px): x up to 19.
        assert!(covered[30 * 64 + 18]);
        assert!(!covered[30 * 64 + 40] && !covered[30 * 64 + 63]);
    }

    #[test]
    fn tiles_follow_two_planes_that_one_model_cannot() {
        // Left half shifted right by 3 px, right half down by 2 px.
        let mut s = Vec::new();
        for y in (0..64).step_by(2) {
            for x in (0..64).step_by(2) {
                let (u, v) = if x < 32 { (3.0, 0.0) } else { (0.0, 2.0) };
                s.push(Sample {
                    x: x as f64,
                    y: y as f64,
                    u,
                    v,
                    w: 1.0,
                });
            }
        }
        let (f, covered) = tiled(&s, 64, 64, 16, 10, &RansacParams::default());
        assert!(covered.iter().all(|&c| c));
        assert!((f.u[10 * 64 + 5] - 3.0).abs() < 1e-4 && f.v[10 * 64 + 5].abs() < 1e-4);
        assert!(
            f.u[10 * 64 + 60].abs() < 1e-4 && (f.v[10 * 64 + 60] - 2.0).abs() < 1e-4,
            "{} {}",
            f.u[10 * 64 + 60],
            f.v[10 * 64 + 60]
        );
    }

    #[test]
    fn the_dominant_planes_composed_carry_a_saturated_disc_where_the_chain_drifts() {
        // Three steps of a plane turning and zooming; the dense steps know nothing inside a
        // saturated disc (zero there, as TV-L1 leaves a region without data at worst).
        let (w, h) = (96, 96);
        let hs = [
            Homography([1.01, 0.02, 2.0, -0.02, 1.01, -1.0, 0.0, 0.0, 1.0]),
            Homography([1.0, -0.015, 1.5, 0.015, 0.99, 0.5, 2e-5, 0.0, 1.0]),
            Homography([0.995, 0.01, -1.0, -0.01, 1.005, 2.0, 0.0, -1e-5, 1.0]),
        ];
        let blind = disc(w, h, 48.0, 44.0, 14.0);
        let dense: Vec<Field> = hs
            .iter()
            .map(|m| {
                let mut f = m.field(w, h);
                for i in (0..w * h).filter(|&i| blind[i]) {
                    f.u[i] = 0.0;
                    f.v[i] = 0.0;
                }
                f
            })
            .collect();
        // The dominant plane of a step is its homography, found outside the disc.
        let a = texture(w, h, 0.0, 0.0);
        let found = dominant_plane(&a, &dense[0], &negated(&dense[0]), &blind).expect("a plane");
        let (fu, tu) = (found.field(w, h), hs[0].field(w, h));
        assert!(fu.epe(&tu, None) < 0.05, "dominant plane {} px off", fu.epe(&tu, None));
        // Composed over three steps: exact under the disc, the chain elsewhere.
        let truth = |x: f64, y: f64| {
            let p = hs.iter().fold((x, y), |(x, y), m| m.apply(x, y).unwrap());
            (p.0 - x, p.1 - y)
        };
        let chained = crate::align::chain_by(0, 3, |a, _| &dense[a]);
        let planes = chain_planes(0, 3, |a, _| &dense[a], |a, _| Some(hs[a]), &blind);
        let (mut in_plane, mut in_chain, mut n) = (0.0f64, 0.0f64, 0usize);
        for i in 0..w * h {
            if blind[i] {
                let (u, v) = truth((i % w) as f64, (i / w) as f64);
                in_plane += ((planes.u[i] as f64 - u).powi(2) + (planes.v[i] as f64 - v).powi(2)).sqrt();
                in_chain += ((chained.u[i] as f64 - u).powi(2) + (chained.v[i] as f64 - v).powi(2)).sqrt();
                n += 1;
            } else {
                assert_eq!(
                    (planes.u[i], planes.v[i]),
                    (chained.u[i], chained.v[i]),
                    "changed outside the disc at {i}"
                );
            }
        }
        let (in_plane, in_chain) = (in_plane / n as f64, in_chain / n as f64);
        assert!(in_plane < 1e-3, "composed planes {in_plane} px off in the disc");
        assert!(in_chain > 1.0, "the chain was expected to drift in the disc ({in_chain} px)");
        // A step without a plane: the chain alone, everywhere.
        let gap = chain_planes(0, 3, |a, _| &dense[a], |a, _| (a != 1).then_some(hs[a]), &blind);
        assert_eq!((gap.u, gap.v), (chained.u.clone(), chained.v.clone()));
        // Backwards the steps are composed from t down to j, in that order.
        let order = std::cell::RefCell::new(Vec::new());
        let back: Vec<Field> = dense.iter().map(negated).collect();
        chain_planes(
            3,
            0,
            |a, _| &back[a - 1],
            |a, b| {
                order.borrow_mut().push((a, b));
                Some(Homography::IDENTITY)
            },
            &blind,
        );
        assert_eq!(order.into_inner(), vec![(3, 2), (2, 1), (1, 0)]);
    }

    #[test]
    fn saturated_widens_only_the_clipped_pixels() {
        let (w, h) = (20, 10);
        let mut input = vec![0.5f32; w * h * 3];
        input[(5 * w + 10) * 3 + 1] = 1.0;
        let m = saturated(&input, w, h);
        assert_eq!(m.iter().filter(|&&b| b).count(), (2 * UNSURE_WIDEN + 1).pow(2));
        assert!(m[5 * w + 10] && m[(5 + UNSURE_WIDEN) * w + 10 - UNSURE_WIDEN] && !m[5 * w + 10 + UNSURE_WIDEN + 1]);
        assert!(saturated(&vec![0.97f32; w * h * 3], w, h).iter().all(|&b| !b));
    }
}
