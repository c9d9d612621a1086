//! Aligning neighbouring frames: dense optical flow estimated from the video itself, bilinear
//! warping, composition of flows, and forward-backward validity.
//!
//! A [`Field`] from frame A to frame B says, for the centre of pixel (x, y) of A, where the same
//! surface point lies in B: at (x + u, y + v) (the convention of [`crate::flow`]; pixel centres
//! at integer coordinates). Warping B by it ([`warp`]) gives B seen in A's coordinates.
//!
//! The estimator ([`estimate`]) is pyramidal Lucas-Kanade made dense: at every pyramid level
//! (halving until the short side is below `min_side`), a few Gauss-Newton steps each solve, per
//! pixel, the 2x2 normal equations of brightness constancy summed over a (2r+1)^2 box (Tikhonov
//! term `lambda` so flat regions keep the coarser level's flow), followed by a 3x3 median of the
//! flow (robustness to outliers, Sun, Roth and Black 2010). Optional per-pixel confidences (for
//! instance 1 - the highlight map) weight the sums, so that highlights, which move with the
//! light and not with the surface, do not drag the flow.

use crate::Frame;
use crate::flow::Flow;

/// One channel, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Grey {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Grey {
    pub fn new(width: usize, height: usize, value: f32) -> Self {
        Grey {
            width,
            height,
            data: vec![value; width * height],
        }
    }
    /// Rec. 709 luma of the frame's (sRGB-encoded) values.
    pub fn luma(f: &Frame) -> Self {
        let (width, height) = f.dims();
        let data = f
            .data()
            .chunks_exact(3)
            .map(|p| 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2])
            .collect();
        Grey { width, height, data }
    }
    #[inline]
    fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }
    /// Half size: 2x2 means (an odd last row/column is dropped).
    pub(crate) fn half(&self) -> Grey {
        let (w, h) = ((self.width / 2).max(1), (self.height / 2).max(1));
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            let (y0, y1) = ((2 * y).min(self.height - 1), (2 * y + 1).min(self.height - 1));
            for x in 0..w {
                let (x0, x1) = ((2 * x).min(self.width - 1), (2 * x + 1).min(self.width - 1));
                data.push(0.25 * (self.at(x0, y0) + self.at(x1, y0) + self.at(x0, y1) + self.at(x1, y1)));
            }
        }
        Grey { width: w, height: h, data }
    }
    /// Bilinear sample at a continuous position (clamped to the border).
    #[inline]
    pub fn sample(&self, x: f32, y: f32) -> f32 {
        Taps::at(x, y, self.width, self.height).of(&self.data, 1, 0)
    }
    /// [`Grey::sample`] of several images of one size at one position, the taps found once: the
    /// same values as sampling each.
    #[inline]
    pub fn sample_each<const N: usize>(greys: [&Grey; N], x: f32, y: f32) -> [f32; N] {
        let (w, h) = (greys[0].width, greys[0].height);
        debug_assert!(greys.iter().all(|g| g.width == w && g.height == h), "sample_each: sizes differ");
        let t = Taps::at(x, y, w, h);
        greys.map(|g| t.of(&g.data, 1, 0))
    }
}

/// The four pixels around a continuous position (clamped to the border) and the bilinear
/// weights: one place for every sampler here (grey images, fields, interleaved frames).
#[derive(Clone, Copy)]
struct Taps {
    /// Pixel indices (row-major): top-left, top-right, bottom-left, bottom-right.
    i: [usize; 4],
    fx: f32,
    fy: f32,
}

impl Taps {
    #[inline]
    fn at(x: f32, y: f32, w: usize, h: usize) -> Taps {
        let x = x.clamp(0.0, (w - 1) as f32);
        let y = y.clamp(0.0, (h - 1) as f32);
        // Clamped to 0 or more, the cast is the floor (and a NaN goes to 0 as floor's would),
        // without a call to floorf where the target has no rounding instruction.
        let (x0, y0) = (x as usize, y as usize);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        Taps {
            i: [y0 * w + x0, y0 * w + x1, y1 * w + x0, y1 * w + x1],
            fx: x - x0 as f32,
            fy: y - y0 as f32,
        }
    }
    /// Channel `k` of an interleaved image with `ch` channels, interpolated.
    #[inline]
    fn of(&self, c: &[f32], ch: usize, k: usize) -> f32 {
        let v = |n: usize| c[self.i[n] * ch + k];
        let top = v(0) * (1.0 - self.fx) + v(1) * self.fx;
        let bottom = v(2) * (1.0 - self.fx) + v(3) * self.fx;
        top * (1.0 - self.fy) + bottom * self.fy
    }
}

/// A displacement per pixel from one frame to another.
#[derive(Clone, Debug, PartialEq)]
pub struct Field {
    pub width: usize,
    pub height: usize,
    pub u: Vec<f32>,
    pub v: Vec<f32>,
}

impl Field {
    pub fn zeros(width: usize, height: usize) -> Self {
        Field {
            width,
            height,
            u: vec![0.0; width * height],
            v: vec![0.0; width * height],
        }
    }
    /// A dataset flow's forward (frame t to t+1) or backward (t to t-1) half.
    pub fn from_flow(f: &Flow, forward: bool) -> Self {
        let k = if forward { 2 } else { 0 };
        Field {
            width: f.width,
            height: f.height,
            u: f.data.iter().map(|p| p[k]).collect(),
            v: f.data.iter().map(|p| p[k + 1]).collect(),
        }
    }
    /// The displacement at a continuous position, bilinear (clamped to the border).
    #[inline]
    pub fn sample(&self, x: f32, y: f32) -> (f32, f32) {
        let t = Taps::at(x, y, self.width, self.height);
        (t.of(&self.u, 1, 0), t.of(&self.v, 1, 0))
    }
    /// Half the size (2x2 means, an odd last row/column dropped, as [`Grey`]'s pyramid), the
    /// displacements scaled with it (for the next coarser pyramid level).
    pub(crate) fn downsample_to(&self, width: usize, height: usize) -> Field {
        let half = |c: &[f32], s: f32| {
            let g = Grey {
                width: self.width,
                height: self.height,
                data: c.to_vec(),
            }
            .half();
            assert_eq!((g.width, g.height), (width, height), "downsample_to: not a halving");
            g.data.iter().map(|v| v * s).collect::<Vec<f32>>()
        };
        let (sx, sy) = (width as f32 / self.width as f32, height as f32 / self.height as f32);
        Field {
            width,
            height,
            u: half(&self.u, sx),
            v: half(&self.v, sy),
        }
    }
    /// Twice the size, displacements doubled (for the next finer pyramid level).
    pub(crate) fn upsample_to(&self, width: usize, height: usize) -> Field {
        let mut out = Field::zeros(width, height);
        let (sx, sy) = (self.width as f32 / width as f32, self.height as f32 / height as f32);
        for y in 0..height {
            for x in 0..width {
                let (u, v) = self.sample((x as f32 + 0.5) * sx - 0.5, (y as f32 + 0.5) * sy - 0.5);
                out.u[y * width + x] = u / sx;
                out.v[y * width + x] = v / sy;
            }
        }
        out
    }
    /// Mean end-point error against another field over the pixels where `mask` (if any) is set.
    pub fn epe(&self, other: &Field, mask: Option<&[bool]>) -> f64 {
        let (mut sum, mut n) = (0.0f64, 0usize);
        for i in 0..self.u.len() {
            if mask.is_some_and(|m| !m[i]) {
                continue;
            }
            let (du, dv) = (self.u[i] - other.u[i], self.v[i] - other.v[i]);
            sum += ((du * du + dv * dv) as f64).sqrt();
            n += 1;
        }
        if n == 0 { 0.0 } else { sum / n as f64 }
    }
    /// The largest displacement length.
    pub fn max_len(&self) -> f32 {
        self.u.iter().zip(&self.v).map(|(u, v)| (u * u + v * v).sqrt()).fold(0.0, f32::max)
    }
}

/// The estimator's settings ([`Default`]: those measured in docs/aligned.md).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FlowParams {
    /// Coarsest level: halve while the short side stays at or above this.
    pub min_side: usize,
    /// Gauss-Newton steps per level.
    pub iterations: usize,
    /// Box radius of the normal equations' sums.
    pub radius: usize,
    /// Tikhonov weight relative to the window's pixel count (flat areas keep the coarse flow).
    pub lambda: f32,
    /// Box blur radius applied to both frames first (sensor noise, compression blocks).
    pub smooth: usize,
    /// Scale of the robust (Cauchy) weighting of brightness-constancy residuals, re-weighted at
    /// every step: residuals much above it (occlusion boundaries, moving highlights) count less.
    /// 0: plain least squares.
    pub robust: f32,
}

impl Default for FlowParams {
    fn default() -> Self {
        FlowParams {
            min_side: 8,
            iterations: 6,
            radius: 5,
            lambda: 1e-3,
            smooth: 2,
            robust: 0.03,
        }
    }
}

/// A box blur of radius `r` (the window clamped at the borders; 0: a copy).
pub fn box_blur(g: &Grey, r: usize) -> Grey {
    if r == 0 {
        return g.clone();
    }
    let mut planes = vec![g.data.clone(), vec![1.0; g.data.len()]];
    box_sum(&mut planes, g.width, g.height, r);
    let data = planes[0].iter().zip(&planes[1]).map(|(s, n)| s / n).collect();
    Grey { data, ..g.clone() }
}

/// The image and its halvings, finest first, while the short side stays at or above `min_side`.
pub(crate) fn pyramid(g: &Grey, min_side: usize) -> Vec<Grey> {
    let mut levels = vec![g.clone()];
    while levels.last().unwrap().width.min(levels.last().unwrap().height) / 2 >= min_side.max(2) {
        let next = levels.last().unwrap().half();
        levels.push(next);
    }
    levels
}

/// Box sums of radius r of several planes at once (clamped window at the borders), in place.
fn box_sum(planes: &mut [Vec<f32>], w: usize, h: usize, r: usize) {
    let mut tmp = vec![0.0f32; w.max(h)];
    for p in planes.iter_mut() {
        // Rows.
        for y in 0..h {
            let row = &mut p[y * w..(y + 1) * w];
            let mut acc: f32 = row[..=r.min(w - 1)].iter().sum();
            for x in 0..w {
                tmp[x] = acc;
                if x + r + 1 < w {
                    acc += row[x + r + 1];
                }
                if x >= r {
                    acc -= row[x - r];
                }
            }
            row.copy_from_slice(&tmp[..w]);
        }
        // Columns.
        for x in 0..w {
            let mut acc = 0.0f32;
            for y in 0..=r.min(h - 1) {
                acc += p[y * w + x];
            }
            for y in 0..h {
                tmp[y] = acc;
                if y + r + 1 < h {
                    acc += p[(y + r + 1) * w + x];
                }
                if y >= r {
                    acc -= p[(y - r) * w + x];
                }
            }
            for y in 0..h {
                p[y * w + x] = tmp[y];
            }
        }
    }
}

/// 3x3 median (clamped at the borders).
pub(crate) fn median3(c: &[f32], w: usize, h: usize) -> Vec<f32> {
    let mut out = vec![0.0; c.len()];
    // The edge pixels, their window clamped at the frame's border.
    let clamped = |x: usize, y: usize| {
        let mut win = [0.0f32; 9];
        let mut k = 0;
        for dy in -1i64..=1 {
            for dx in -1i64..=1 {
                let yy = (y as i64 + dy).clamp(0, h as i64 - 1) as usize;
                let xx = (x as i64 + dx).clamp(0, w as i64 - 1) as usize;
                win[k] = c[yy * w + xx];
                k += 1;
            }
        }
        win.sort_unstable_by(|a, b| a.total_cmp(b));
        win[4]
    };
    // The interior a row at a time: the nine neighbours of every pixel as nine planes, put in
    // order by a 19-exchange network (Paeth) run on whole planes (min and max, which the
    // compiler vectorises), whose middle plane is the median: the value a sort gives, for
    // finite values.
    let n = w.saturating_sub(2);
    let mut p: [Vec<f32>; 9] = std::array::from_fn(|_| vec![0.0f32; n]);
    for y in 0..h {
        if y == 0 || y + 1 >= h || n == 0 {
            for x in 0..w {
                out[y * w + x] = clamped(x, y);
            }
            continue;
        }
        for (k, plane) in p.iter_mut().enumerate() {
            let (dy, dx) = (k / 3, k % 3);
            let start = (y + dy - 1) * w + dx;
            plane.copy_from_slice(&c[start..start + n]);
        }
        for (a, b) in [
            (1, 2),
            (4, 5),
            (7, 8),
            (0, 1),
            (3, 4),
            (6, 7),
            (1, 2),
            (4, 5),
            (7, 8),
            (0, 3),
            (5, 8),
            (4, 7),
            (3, 6),
            (1, 4),
            (2, 5),
            (4, 7),
            (4, 2),
            (6, 4),
            (4, 2),
        ] {
            let (lo, hi) = if a < b { p.split_at_mut(b) } else { p.split_at_mut(a) };
            let (pa, pb) = if a < b {
                (&mut lo[a], &mut hi[0])
            } else {
                (&mut hi[0], &mut lo[b])
            };
            for (u, v) in pa.iter_mut().zip(pb.iter_mut()) {
                let (s, t) = (u.min(*v), u.max(*v));
                *u = s;
                *v = t;
            }
        }
        out[y * w] = clamped(0, y);
        out[y * w + 1..y * w + 1 + n].copy_from_slice(&p[4]);
        out[y * w + w - 1] = clamped(w - 1, y);
    }
    out
}

// Per-pixel arithmetic over parallel planes reads clearest indexed.
#[allow(clippy::needless_range_loop)]
/// Dense flow from `a` to `b` (where each pixel of `a` lies in `b`). `conf_a`, `conf_b`: optional
/// per-pixel confidences in [0, 1] weighting the data term (e.g. 1 - highlight map).
pub fn estimate(a: &Grey, b: &Grey, conf_a: Option<&Grey>, conf_b: Option<&Grey>, p: &FlowParams) -> Field {
    assert_eq!((a.width, a.height), (b.width, b.height), "estimate: frames of different sizes");
    let pa = pyramid(&box_blur(a, p.smooth), p.min_side);
    let pb = pyramid(&box_blur(b, p.smooth), p.min_side);
    let ca = conf_a.map(|c| pyramid(c, p.min_side));
    let cb = conf_b.map(|c| pyramid(c, p.min_side));
    let coarsest = pa.last().unwrap();
    let mut f = Field::zeros(coarsest.width, coarsest.height);
    for level in (0..pa.len()).rev() {
        let (ga, gb) = (&pa[level], &pb[level]);
        let (w, h) = (ga.width, ga.height);
        if (f.width, f.height) != (w, h) {
            f = f.upsample_to(w, h);
        }
        let n = w * h;
        let win = ((2 * p.radius + 1) * (2 * p.radius + 1)) as f32;
        // Gradients of a (central differences), once per level.
        let (mut ax, mut ay) = (vec![0.0f32; n], vec![0.0f32; n]);
        for y in 0..h {
            for x in 0..w {
                let (xl, xr) = (x.saturating_sub(1), (x + 1).min(w - 1));
                let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
                ax[y * w + x] = (ga.at(xr, y) - ga.at(xl, y)) / (xr - xl).max(1) as f32;
                ay[y * w + x] = (ga.at(x, yd) - ga.at(x, yu)) / (yd - yu).max(1) as f32;
            }
        }
        let mut bw = vec![0.0f32; n];
        let mut wt = vec![0.0f32; n];
        for _ in 0..p.iterations {
            // b warped into a's frame, and where the sample is valid (inside b, confident).
            for y in 0..h {
                for x in 0..w {
                    let i = y * w + x;
                    let (px, py) = (x as f32 + f.u[i], y as f32 + f.v[i]);
                    bw[i] = gb.sample(px, py);
                    let inside = px >= 0.0 && py >= 0.0 && px <= (w - 1) as f32 && py <= (h - 1) as f32;
                    let mut c = if inside { 1.0 } else { 0.0 };
                    if let Some(ca) = &ca {
                        c *= ca[level].data[i];
                    }
                    if let Some(cb) = &cb {
                        c *= cb[level].sample(px, py);
                    }
                    wt[i] = c;
                }
            }
            let mut sums = vec![vec![0.0f32; n]; 5];
            for y in 0..h {
                let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
                for x in 0..w {
                    let i = y * w + x;
                    let (xl, xr) = (x.saturating_sub(1), (x + 1).min(w - 1));
                    // The gradient of the warped b by differences, averaged with a's.
                    let bx = (bw[y * w + xr] - bw[y * w + xl]) / (xr - xl).max(1) as f32;
                    let by = (bw[yd * w + x] - bw[yu * w + x]) / (yd - yu).max(1) as f32;
                    let (gx, gy) = (0.5 * (ax[i] + bx), 0.5 * (ay[i] + by));
                    let it = bw[i] - ga.data[i];
                    let c = if p.robust > 0.0 {
                        let r = it / p.robust;
                        wt[i] / (1.0 + r * r)
                    } else {
                        wt[i]
                    };
                    sums[0][i] = c * gx * gx;
                    sums[1][i] = c * gx * gy;
                    sums[2][i] = c * gy * gy;
                    sums[3][i] = c * gx * it;
                    sums[4][i] = c * gy * it;
                }
            }
            box_sum(&mut sums, w, h, p.radius);
            let reg = p.lambda * win;
            for i in 0..n {
                let (a11, a12, a22) = (sums[0][i] + reg, sums[1][i], sums[2][i] + reg);
                let (b1, b2) = (-sums[3][i], -sums[4][i]);
                let det = a11 * a22 - a12 * a12;
                if det > 1e-12 {
                    let du = (a22 * b1 - a12 * b2) / det;
                    let dv = (a11 * b2 - a12 * b1) / det;
                    // A step is at most one pixel of this level: the linearisation holds no further.
                    f.u[i] += du.clamp(-1.0, 1.0);
                    f.v[i] += dv.clamp(-1.0, 1.0);
                }
            }
        }
        f.u = median3(&f.u, w, h);
        f.v = median3(&f.v, w, h);
    }
    f
}

/// Bilinear sample of an interleaved image with `ch` channels at (px, py), clamped to the
/// border, appended to `out`.
#[inline]
fn sample_into(src: &[f32], sw: usize, sh: usize, ch: usize, px: f32, py: f32, out: &mut Vec<f32>) {
    let t = Taps::at(px, py, sw, sh);
    out.extend((0..ch).map(|c| t.of(src, ch, c)));
}

/// `src` (interleaved, `ch` channels, sw x sh) seen from the frame the field starts in, over the
/// field's own extent placed at `origin` in that frame: out(x) = src(origin + x + f(x)),
/// bilinear. Returns the warped values and, per pixel, whether the sample lies inside `src`.
pub fn warp_region(src: &[f32], sw: usize, sh: usize, ch: usize, f: &Field, origin: (usize, usize)) -> (Vec<f32>, Vec<bool>) {
    assert_eq!(src.len(), sw * sh * ch, "warp_region: source size");
    let mut out = Vec::with_capacity(f.width * f.height * ch);
    let mut inside = Vec::with_capacity(f.width * f.height);
    for y in 0..f.height {
        for x in 0..f.width {
            let i = y * f.width + x;
            let (px, py) = ((origin.0 + x) as f32 + f.u[i], (origin.1 + y) as f32 + f.v[i]);
            inside.push(px >= -0.5 && py >= -0.5 && px <= sw as f32 - 0.5 && py <= sh as f32 - 0.5);
            sample_into(src, sw, sh, ch, px, py, &mut out);
        }
    }
    (out, inside)
}

/// The whole frame warped: out(x) = src(x + f(x)), and where the sample fell inside `src`.
pub fn warp(src: &Frame, f: &Field) -> (Frame, Vec<bool>) {
    let (sw, sh) = src.dims();
    let (data, inside) = warp_region(src.data(), sw, sh, 3, f, (0, 0));
    (Frame::from_vec(f.width, f.height, data).expect("sized by the field"), inside)
}

/// Displacements the learned refinement's cost volume tries around the initial flow: every
/// integer offset within this radius (both axes).
pub const COST_RADIUS: usize = 3;
/// Box radius over which the cost volume's absolute luma differences are averaged.
pub const COST_BOX: usize = 2;
/// Cost planes: one per offset, (2 * COST_RADIUS + 1)^2.
pub const COST_PLANES: usize = (2 * COST_RADIUS + 1) * (2 * COST_RADIUS + 1);
/// The cost volume's values are scaled by this (a luma difference of 0.1 reads 1).
pub const COST_GAIN: f32 = 10.0;
/// Channels of the learned flow refinement's input (`refine_input`): the frame the flow starts
/// in (RGB), the other frame warped into it by the initial flow (RGB), the initial flow divided by
/// [`FLOW_SCALE`] (u, v), whether the warped sample fell inside the other frame, then the local
/// cost volume ([`COST_PLANES`] planes: for each integer offset d within [`COST_RADIUS`], the
/// mean absolute luma difference between A and B at initial flow + d over a
/// (2 [`COST_BOX`] + 1)^2 box, times [`COST_GAIN`]). A convolution finds correspondences poorly
/// by itself; the cost volume hands it the matching evidence, as in PWC-Net and RAFT.
pub const REFINE_CHANNELS: usize = 9 + COST_PLANES;
/// The learned flow refinement sees and predicts flow in units of this many pixels.
pub const FLOW_SCALE: f32 = 4.0;
/// The refinement network halves three times: its input's sides are multiples of this.
pub const REFINE_STRIDE: usize = 8;

/// The learned flow refinement's input for the flow `init` from frame A to frame B (both
/// interleaved RGB, `sw` x `sh`): planar [[`REFINE_CHANNELS`], h, w] (see the constant).
/// The network (spade-train's `net::FlowRefine`) returns the refined flow in pixels.
///
/// `init` may cover a region of the frames placed at `origin` (a training crop); the cost
/// volume's boxes are then clamped at the region's edges.
pub fn refine_input(a: &[f32], b: &[f32], (sw, sh): (usize, usize), init: &Field, origin: (usize, usize)) -> Vec<f32> {
    let (w, h) = (init.width, init.height);
    let n = w * h;
    assert_eq!(a.len(), sw * sh * 3, "refine_input: frame A's size");
    assert_eq!(b.len(), sw * sh * 3, "refine_input: frame B's size");
    assert!(origin.0 + w <= sw && origin.1 + h <= sh, "refine_input: region outside the frame");
    let (warped, inside) = warp_region(b, sw, sh, 3, init, origin);
    let mut out = vec![0.0f32; REFINE_CHANNELS * n];
    let luma = |p: &[f32]| 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2];
    let mut la = vec![0.0f32; n];
    for i in 0..n {
        let src = ((origin.1 + i / w) * sw + origin.0 + i % w) * 3;
        for c in 0..3 {
            out[c * n + i] = a[src + c];
            out[(3 + c) * n + i] = warped[i * 3 + c];
        }
        out[6 * n + i] = init.u[i] / FLOW_SCALE;
        out[7 * n + i] = init.v[i] / FLOW_SCALE;
        out[8 * n + i] = inside[i] as u8 as f32;
        la[i] = luma(&a[src..src + 3]);
    }
    let lb = Grey {
        width: sw,
        height: sh,
        data: b.chunks_exact(3).map(luma).collect(),
    };
    let r = COST_RADIUS as i64;
    let mut planes: Vec<Vec<f32>> = Vec::with_capacity(COST_PLANES + 1);
    for dy in -r..=r {
        for dx in -r..=r {
            let mut d = vec![0.0f32; n];
            for (i, v) in d.iter_mut().enumerate() {
                let (x, y) = ((origin.0 + i % w) as f32, (origin.1 + i / w) as f32);
                let s = lb.sample(x + init.u[i] + dx as f32, y + init.v[i] + dy as f32);
                *v = (la[i] - s).abs();
            }
            planes.push(d);
        }
    }
    planes.push(vec![1.0; n]);
    box_sum(&mut planes, w, h, COST_BOX);
    let count = planes.pop().expect("the count plane");
    for (k, p) in planes.iter().enumerate() {
        let base = (9 + k) * n;
        for i in 0..n {
            out[base + i] = COST_GAIN * p[i] / count[i];
        }
    }
    out
}

/// The initial flow the learned refinement starts from: this estimator on the input frames'
/// luma (no confidence: the network sees the glare itself).
pub fn initial_flow(a: &Frame, b: &Frame) -> Field {
    estimate(&Grey::luma(a), &Grey::luma(b), None, None, &FlowParams::default())
}

/// A refined flow from the network's planar [2, h, w] output (pixels).
pub fn field_from_planar(w: usize, h: usize, uv: &[f32]) -> Field {
    assert_eq!(uv.len(), 2 * w * h, "field_from_planar: size");
    Field {
        width: w,
        height: h,
        u: uv[..w * h].to_vec(),
        v: uv[w * h..].to_vec(),
    }
}

/// One frame of a window as the aligned model's fusion stage sees it: the input (interleaved RGB)
/// and the frame model's highlight map, both `width` x `height`.
#[derive(Clone, Copy)]
pub struct View<'a> {
    pub input: &'a [f32],
    pub highlight: &'a [f32],
}

/// A neighbour of the centre frame: its view, the field from the centre to it over the region,
/// and where that field is valid (forward-backward consistent; in view is checked here).
#[derive(Clone, Copy)]
pub struct Neighbour<'a> {
    pub view: View<'a>,
    pub field: &'a Field,
    pub valid: &'a [bool],
}

/// Channels per candidate, in this order: rgb, highlight, valid, centre estimate rgb, is-estimate.
pub const CANDIDATE_CHANNELS: usize = 9;

/// The fusion stage's input for one region of the centre frame, planar [K, 9, h, w] with
/// K = slots + 1: each slot of the window in time order (`None`: the centre itself; `Some(None)`:
/// a neighbour beyond the video's ends, filled with the centre and marked invalid; `Some(Some)`:
/// a neighbour warped into the centre's coordinates), then the frame model's estimate of the
/// centre (valid, flagged). `region` = (x0, y0, w, h) in the frame (w x h = the fields' extent).
/// `unchecked`: the validity written where a neighbour's pixel is in view but failed the flow's
/// checks (`Neighbour::valid` false): 0 masks it out of the fusion's softmax; a value v in (0, 1)
/// costs its score 30 (1 - v) (`net::Fusion::MASK_PENALTY`), a prior the fusion stage can learn to
/// overrule where the warped colour looks right. Out of view and beyond the clip's ends stay 0.
pub fn candidates(
    frame: (usize, usize),
    centre: View,
    estimate: &[f32],
    slots: &[Option<Option<Neighbour>>],
    region: (usize, usize, usize, usize),
    unchecked: f32,
) -> Vec<f32> {
    let (fw, fh) = frame;
    let (x0, y0, w, h) = region;
    let n = w * h;
    let k = slots.len() + 1;
    let mut out = vec![0.0f32; k * CANDIDATE_CHANNELS * n];
    let crop = |src: &[f32], ch: usize| -> Vec<f32> {
        let mut v = Vec::with_capacity(n * ch);
        for y in y0..y0 + h {
            v.extend_from_slice(&src[(y * fw + x0) * ch..(y * fw + x0 + w) * ch]);
        }
        v
    };
    let (c_in, c_hl, c_est) = (crop(centre.input, 3), crop(centre.highlight, 1), crop(estimate, 3));
    let mut put = |slot: usize, rgb: &[f32], hl: &[f32], valid: &dyn Fn(usize) -> f32, flag: f32| {
        let base = slot * CANDIDATE_CHANNELS * n;
        for i in 0..n {
            for c in 0..3 {
                out[base + c * n + i] = rgb[i * 3 + c];
                out[base + (5 + c) * n + i] = c_est[i * 3 + c];
            }
            out[base + 3 * n + i] = hl[i];
            out[base + 4 * n + i] = valid(i);
            out[base + 8 * n + i] = flag;
        }
    };
    for (s, slot) in slots.iter().enumerate() {
        match slot {
            None => put(s, &c_in, &c_hl, &|_| 1.0, 0.0),
            Some(None) => put(s, &c_in, &c_hl, &|_| 0.0, 0.0),
            Some(Some(nb)) => {
                assert_eq!((nb.field.width, nb.field.height), (w, h), "candidates: field extent");
                let (rgb, inside) = warp_region(nb.view.input, fw, fh, 3, nb.field, (x0, y0));
                let (hl, _) = warp_region(nb.view.highlight, fw, fh, 1, nb.field, (x0, y0));
                let ok = |i: usize| match (inside[i], nb.valid[i]) {
                    (true, true) => 1.0,
                    (true, false) => unchecked,
                    (false, _) => 0.0,
                };
                put(s, &rgb, &hl, &ok, 0.0);
            }
        }
    }
    put(k - 1, &c_est, &c_hl, &|_| 1.0, 1.0);
    out
}

/// The checks of [`glare_median`], chosen on val (docs/aligned.md, twelfth session).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GlareRule {
    /// The most the neighbours' luma may spread at a pixel ([`lower_middle`]).
    pub spread: f32,
    /// The least share of the neighbours valid at a pixel that must see it unsaturated (0: no
    /// check). A highlight moves across the surface, so most views see the point clear; a bright
    /// surface (a white bottle, saturated in the clean target too) stays saturated in every view,
    /// and the few left are the views the flow misplaces.
    pub cover: f32,
    /// The most the fill may differ from its surroundings at a region's edge (infinity: no
    /// check): the mean over the region's border pixels (4-adjacent to outside) of the luma
    /// difference between the fill and the frame model's estimate on the outside pixels next to
    /// them. Misplaced neighbours put other content (the dark background onto a white bottle) in
    /// the region; the right ones continue what surrounds it. A region that fails keeps the
    /// fusion stage's output, all of it.
    pub edge: f32,
}

impl GlareRule {
    /// No check beyond the spread (the eleventh session's rule, `glare_fill` = `median` alone).
    pub const SPREAD_ONLY: GlareRule = GlareRule {
        spread: GLARE_SPREAD,
        cover: 0.0,
        edge: f32::INFINITY,
    };
}

/// The masked lower median under the centre's glare, a fusion by rule: at each pixel of `mask`
/// (spade-infer: the centre's saturated regions that touch no edge, `motion::enclosed` of
/// `motion::saturated`) of a [`candidates`] array (`k`
/// candidates of `w` x `h`), over the warped neighbours that are fully valid there (validity 1:
/// in view and through the flow's checks), not the frame model's estimate (flagged) and not
/// saturated themselves (`motion::saturated` of each warped candidate, so the centre, saturated
/// there, never counts): [`lower_middle`] of their colours (the mean of the lower middle quarter
/// by luma, where they agree). Highlights are bright, so the lower middle; the mean over a
/// quarter of the candidates takes the renders' grain and the frame-to-frame flicker of a single
/// pick out. `None` where no candidate is left, they disagree, too few of the valid ones see the
/// point unsaturated (`rule.cover`), or the pixel's region of `mask` (4-connected) fails the edge
/// check (`rule.edge`; a region whose border has no fill fails it). On SPADE-2g heldout the lower median alone, put into the
/// frame model's estimate with `tvl1-plane`'s flow (the forward-backward test waived under the
/// glare, `motion::waive_under_glare`), gains +0.99 dB of whole-frame PSNR on the frames with
/// glare, the exact flow's +2.54 (docs/aligned.md, eleventh session).
pub fn glare_median(cand: &[f32], k: usize, (w, h): (usize, usize), mask: &[bool], rule: &GlareRule) -> Vec<Option<[f32; 3]>> {
    let n = w * h;
    assert_eq!(cand.len(), k * CANDIDATE_CHANNELS * n, "glare_median: candidates size");
    assert_eq!(mask.len(), n, "glare_median: mask size");
    let plane = |s: usize, c: usize| &cand[(s * CANDIDATE_CHANNELS + c) * n..(s * CANDIDATE_CHANNELS + c + 1) * n];
    // Only the slots that can count anywhere: neighbours, valid somewhere under the mask.
    let usable: Vec<usize> = (0..k)
        .filter(|&s| plane(s, 8).iter().all(|&f| f == 0.0))
        .filter(|&s| plane(s, 4).iter().zip(mask).any(|(&v, &m)| m && v >= 1.0))
        .collect();
    let blind: Vec<Vec<bool>> = usable
        .iter()
        .map(|&s| {
            let rgb: Vec<f32> = (0..n).flat_map(|i| [plane(s, 0)[i], plane(s, 1)[i], plane(s, 2)[i]]).collect();
            crate::motion::saturated(&rgb, w, h)
        })
        .collect();
    let mut out = vec![None; n];
    let mut v: Vec<[f32; 3]> = Vec::with_capacity(usable.len());
    for i in (0..n).filter(|&i| mask[i]) {
        v.clear();
        let mut valid = 0usize;
        for (u, &s) in usable.iter().enumerate() {
            if plane(s, 4)[i] >= 1.0 {
                valid += 1;
                if !blind[u][i] {
                    v.push([plane(s, 0)[i], plane(s, 1)[i], plane(s, 2)[i]]);
                }
            }
        }
        if (v.len() as f32) < rule.cover * valid as f32 {
            continue;
        }
        out[i] = lower_middle(&mut v, rule.spread);
    }
    if rule.edge.is_finite() && k > 0 {
        let luma = |r: f32, g: f32, b: f32| 0.299 * r + 0.587 * g + 0.114 * b;
        let est = |i: usize| luma(plane(0, 5)[i], plane(0, 6)[i], plane(0, 7)[i]);
        for region in crate::motion::regions(mask, w, h) {
            let (mut sum, mut count) = (0.0f64, 0usize);
            for &i in &region {
                let Some(f) = out[i] else { continue };
                let (x, y) = (i % w, i / w);
                let outside: Vec<usize> = [
                    (x > 0).then(|| i - 1),
                    (x + 1 < w).then(|| i + 1),
                    (y > 0).then(|| i - w),
                    (y + 1 < h).then(|| i + w),
                ]
                .into_iter()
                .flatten()
                .filter(|&j| !mask[j])
                .collect();
                if outside.is_empty() {
                    continue;
                }
                let e = outside.iter().map(|&j| est(j)).sum::<f32>() / outside.len() as f32;
                sum += (luma(f[0], f[1], f[2]) - e).abs() as f64;
                count += 1;
            }
            if count == 0 || sum / count as f64 > rule.edge as f64 {
                for &i in &region {
                    out[i] = None;
                }
            }
        }
    }
    out
}

/// The flag (channel 8) of the masked lower median's candidate ([`with_glare_median`]); the
/// frame model's estimate's is 1, the window's 0.
pub const MEDIAN_FLAG: f32 = 0.5;

/// `cand` ([`candidates`]: `k` of `w` x `h`) with the masked lower median of its neighbours under
/// `mask` ([`glare_median`] with `rule`) put in as one more candidate, just before the frame
/// model's estimate (k + 1 in all; the estimate stays last): its colour the fill where there is
/// one and the estimate's elsewhere, valid only where there is a fill, highlight 0, the centre's
/// estimate as every candidate has it, flagged [`MEDIAN_FLAG`]. A trained fusion stage then
/// learns where the rule is right (glare over a print moving as its plane) and where not (a
/// bright surface saturated in the target too, neighbours misplaced on a curved object), instead
/// of the rule replacing its output.
pub fn with_glare_median(cand: &[f32], k: usize, (w, h): (usize, usize), mask: &[bool], rule: &GlareRule) -> Vec<f32> {
    let n = w * h;
    let fill = glare_median(cand, k, (w, h), mask, rule);
    let c = CANDIDATE_CHANNELS * n;
    let mut out = Vec::with_capacity((k + 1) * c);
    out.extend_from_slice(&cand[..(k - 1) * c]);
    let est = &cand[(k - 1) * c..k * c];
    let mut m = est.to_vec();
    for (i, f) in fill.iter().enumerate() {
        if let Some(rgb) = f {
            for ch in 0..3 {
                m[ch * n + i] = rgb[ch];
            }
        }
        m[3 * n + i] = 0.0;
        m[4 * n + i] = if f.is_some() { 1.0 } else { 0.0 };
        m[8 * n + i] = MEDIAN_FLAG;
    }
    out.extend_from_slice(&m);
    out.extend_from_slice(est);
    out
}

/// A second alignment of each neighbour as more candidates, just before the frame model's
/// estimate (which stays last): `alt` is [`candidates`]' output for the same centre and region
/// with the neighbours aligned another way (the same slots, the same count `k_alt` = slots + 1);
/// its neighbour slots (those of `slots_alt` that are not the centre: `Some(_)`) are inserted, and
/// their validity is zeroed wherever `only` is false (w x h of the region), so that a second
/// alignment that equals the first away from the glare (`tvl1-plane`'s chain against its
/// composed planes) is a candidate only where the two differ. `cand` holds `k` candidates; the
/// result `k + (slots_alt.len() - 1)`.
pub fn with_alternatives(
    cand: &[f32],
    k: usize,
    alt: &[f32],
    slots_alt: &[Option<Option<Neighbour>>],
    (w, h): (usize, usize),
    only: &[bool],
) -> Vec<f32> {
    let n = w * h;
    let c = CANDIDATE_CHANNELS * n;
    assert_eq!(cand.len(), k * c, "with_alternatives: candidates");
    assert_eq!(alt.len(), (slots_alt.len() + 1) * c, "with_alternatives: the second alignment");
    assert_eq!(only.len(), n, "with_alternatives: mask");
    let mut out = Vec::with_capacity((k + slots_alt.len()) * c);
    out.extend_from_slice(&cand[..(k - 1) * c]);
    for (s, slot) in slots_alt.iter().enumerate() {
        if slot.is_none() {
            continue;
        }
        let start = out.len();
        out.extend_from_slice(&alt[s * c..(s + 1) * c]);
        for (i, &keep) in only.iter().enumerate() {
            if !keep {
                out[start + 4 * n + i] = 0.0;
            }
        }
    }
    out.extend_from_slice(&cand[(k - 1) * c..]);
    out
}

/// The most the neighbours' luma may spread (interquartile range) for [`lower_middle`] to trust
/// them: aligned, they see one surface point (their spread is the renders' grain and what is
/// left of a highlight); misaligned (a plane that is the background's on an orbited box), they
/// see different points. Chosen on SPADE-2g val (median_check: the rule's whole-frame PSNR gain
/// over the frame model's estimate, mean over the sequences with glare, +0.32 / +0.42 / +0.46 /
/// +0.44 / +0.34 dB at no check / 0.2 / 0.12 / 0.08 / 0.05; docs/aligned.md, eleventh session).
pub const GLARE_SPREAD: f32 = 0.12;

/// How an aligned model's output is let differ from the frame model's estimate: only where the
/// frame model changed its input (largest channel by `change` or more) or the input is
/// saturated, widened by `radius` pixels and feathered over `2 radius` more (`radius` 0: no gate).
/// Outside, the output is the estimate exactly: a neighbour's pixels come in only where the
/// centre frame has a highlight to remove, not where the centre already shows the surface (its
/// grain, its noise, its detail stay its own).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gate {
    pub radius: usize,
    pub change: f32,
    /// Only glare regions at least this deep open the gate (`motion::deep_regions` of the mask
    /// it is given, which in the aligned model is `motion::glare_mask`'s, widened by
    /// `motion::UNSURE_WIDEN`: one saturated pixel is 5 deep there; 0 or 1: every one): a glint
    /// a few pixels wide is the frame model's to fill from the surface around
    /// it, which it does within a few hundredths on SPADE-mini, while the neighbours' fill of a
    /// turning object's glint is as often another part of it.
    pub depth: usize,
    /// Only glare regions that touch no edge of the frame open the gate (`motion::enclosed`):
    /// what is white up to the frame's edge is as often the world behind the scene (a white
    /// backdrop, a sky, a window), white in the clean target too, and a neighbour misaligned
    /// there pulls the object over it (SPADE-2g heldout seq_00026, docs/aligned.md).
    pub enclosed: bool,
}

impl Gate {
    /// The change below which a pixel is the frame model's input kept (spade-infer's working
    /// resolution uses the same 0.04 for "corrected in full").
    pub const CHANGE: f32 = 0.04;

    /// A change no pixel reaches (levels are 0-1): with it only the glare opens the gate
    /// (`spade-train fuse --gate`, which trains the stage behind such a gate).
    pub const GLARE_ONLY: f32 = 2.0;

    /// The gate's weight per pixel, 0 to 1: 1 on the changed or saturated pixels and within
    /// `radius` of them, falling to 0 at `3 radius + 1` (the mask widened by `2 radius`, box
    /// blurred over `radius`).
    pub fn weights(&self, input: &[f32], est: &[f32], saturated: &[bool], (w, h): (usize, usize)) -> Vec<f32> {
        let open = self.open(input, est, saturated, (w, h));
        let wide = crate::motion::dilate(&open, w, h, 2 * self.radius);
        let g = Grey {
            width: w,
            height: h,
            data: wide.iter().map(|&o| if o { 1.0 } else { 0.0 }).collect(),
        };
        box_blur(&g, self.radius).data
    }

    /// Whether the gate is shut on the whole frame: no pixel opens it (no glare region that
    /// counts, no pixel changed by `change`), so that `apply` leaves every pixel the estimate
    /// whatever the stage's output was (the aligned model then skips the flow and the stage).
    /// A gate of radius 0 is no gate: never shut.
    pub fn is_shut(&self, input: &[f32], est: &[f32], saturated: &[bool], dims: (usize, usize)) -> bool {
        self.radius > 0 && !self.open(input, est, saturated, dims).contains(&true)
    }

    /// The pixels that open the gate, before it is widened: the glare regions that count
    /// (enclosed, deep enough) and the pixels the frame model changed by `change` or more.
    fn open(&self, input: &[f32], est: &[f32], saturated: &[bool], (w, h): (usize, usize)) -> Vec<bool> {
        let inside;
        let saturated = if self.enclosed {
            inside = crate::motion::enclosed(saturated, w, h);
            &inside[..]
        } else {
            saturated
        };
        let deep;
        let saturated = if self.depth > 1 {
            deep = crate::motion::deep_regions(saturated, w, h, self.depth);
            &deep[..]
        } else {
            saturated
        };
        input
            .chunks_exact(3)
            .zip(est.chunks_exact(3))
            .zip(saturated)
            .map(|((a, b), &s)| s || (0..3).map(|c| (a[c] - b[c]).abs()).fold(0.0, f32::max) >= self.change)
            .collect()
    }

    /// `out` (interleaved RGB) brought back to `est` where the gate is closed:
    /// out = est + g (out - est), in place.
    pub fn apply(&self, out: &mut [f32], input: &[f32], est: &[f32], saturated: &[bool], dims: (usize, usize)) {
        if self.radius == 0 {
            return;
        }
        let g = self.weights(input, est, saturated, dims);
        for ((o, e), &gi) in out.chunks_exact_mut(3).zip(est.chunks_exact(3)).zip(&g) {
            for c in 0..3 {
                o[c] = e[c] + gi * (o[c] - e[c]);
            }
        }
    }
}

/// A check of each warped neighbour against the centre frame's own texture around every pixel:
/// where the centre is saturated its pixel cannot be compared, but the surface around the glare
/// can. For every neighbour candidate, the mean absolute colour difference to the centre over
/// the pixels where both are comparable (the neighbour valid, the centre not saturated, neither
/// frame-model highlight map above [`TextureCheck::HIGHLIGHT`]) is averaged over a window of
/// `radius` (two box passes: weights falling off like a Gaussian of about `radius` 0.8), and the
/// neighbour is made invalid wherever that average exceeds `limit`. A neighbour whose flow does
/// not follow the surface (a turning textured object, a plane fitted to the wrong surface) shows
/// its misalignment on the unsaturated texture beside the glare before it fills the glare with the
/// wrong pixels. Where fewer than [`TextureCheck::SUPPORT`] of the window is comparable the
/// neighbour is left as it was (nothing to check it by).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TextureCheck {
    pub radius: usize,
    pub limit: f32,
}

impl TextureCheck {
    /// A pixel of either frame whose highlight map exceeds this is not compared (highlights move
    /// across the surface: a neighbour legitimately differs there).
    pub const HIGHLIGHT: f32 = 0.3;
    /// The least share of the (weighted) window that must be comparable.
    pub const SUPPORT: f32 = 0.05;

    /// Each neighbour's averaged difference per pixel (`None` where the support is too small),
    /// for the slots of `cand` ([`candidates`]' layout over a `w` x `h` region, its neighbours as
    /// in `slots`; the centre is the slot that is `None`). `blind`: where the centre is
    /// saturated, over the region.
    pub fn mismatch(
        &self,
        cand: &[f32],
        slots: &[Option<Option<Neighbour>>],
        (w, h): (usize, usize),
        blind: &[bool],
    ) -> Vec<Option<Vec<Option<f32>>>> {
        let n = w * h;
        let c = CANDIDATE_CHANNELS * n;
        let centre = slots.iter().position(|s| s.is_none()).expect("candidates: one slot is the centre");
        let cc = &cand[centre * c..(centre + 1) * c];
        let blur = |v: Vec<f32>| -> Vec<f32> {
            let g = Grey {
                width: w,
                height: h,
                data: v,
            };
            box_blur(&box_blur(&g, self.radius), self.radius).data
        };
        slots
            .iter()
            .enumerate()
            .map(|(s, slot)| {
                if !matches!(slot, Some(Some(_))) {
                    return None;
                }
                let nc = &cand[s * c..(s + 1) * c];
                let mut m = vec![0.0f32; n];
                let mut md = vec![0.0f32; n];
                for i in 0..n {
                    let ok = nc[4 * n + i] > 0.5 && !blind[i] && cc[3 * n + i] <= Self::HIGHLIGHT && nc[3 * n + i] <= Self::HIGHLIGHT;
                    if ok {
                        let d = (0..3).map(|ch| (nc[ch * n + i] - cc[ch * n + i]).abs()).sum::<f32>() / 3.0;
                        m[i] = 1.0;
                        md[i] = d;
                    }
                }
                let (bm, bd) = (blur(m), blur(md));
                Some(bm.iter().zip(&bd).map(|(&a, &b)| (a >= Self::SUPPORT).then(|| b / a)).collect())
            })
            .collect()
    }

    /// The check applied: each neighbour's validity (channel 4) set to 0
    /// where its [`TextureCheck::mismatch`] exceeds `limit`. Returns the share of the neighbours'
    /// valid pixels it took away.
    pub fn apply(&self, cand: &mut [f32], slots: &[Option<Option<Neighbour>>], dims: (usize, usize), blind: &[bool]) -> f64 {
        let n = dims.0 * dims.1;
        let c = CANDIDATE_CHANNELS * n;
        let (mut was, mut taken) = (0usize, 0usize);
        for (s, mm) in self.mismatch(cand, slots, dims, blind).into_iter().enumerate() {
            let Some(mm) = mm else { continue };
            let valid = &mut cand[s * c + 4 * n..s * c + 5 * n];
            for (v, m) in valid.iter_mut().zip(&mm) {
                if *v > 0.0 {
                    was += 1;
                    if m.is_some_and(|m| m > self.limit) {
                        *v = 0.0;
                        taken += 1;
                    }
                }
            }
        }
        taken as f64 / was.max(1) as f64
    }
}

/// The rule of [`glare_median`] at one pixel over the colours `v` seen there (reordered): ranked
/// by luma, the mean of the ranks from the lower median down by a quarter of them (m colours:
/// ranks (m-1)/2 - m/4 ..= (m-1)/2; the lower median alone for up to 3); `None` if `v` is empty
/// or, from 4 colours on, their interquartile luma range (ranks (m-1)/4 to 3(m-1)/4) exceeds
/// `spread` ([`GLARE_SPREAD`] in [`glare_median`]).
pub fn lower_middle(v: &mut [[f32; 3]], spread: f32) -> Option<[f32; 3]> {
    if v.is_empty() {
        return None;
    }
    let luma = |p: &[f32; 3]| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2];
    v.sort_by(|a, b| luma(a).total_cmp(&luma(b)));
    let m = v.len();
    if m >= 4 && luma(&v[3 * (m - 1) / 4]) - luma(&v[(m - 1) / 4]) > spread {
        return None;
    }
    let hi = (m - 1) / 2;
    let lo = hi.saturating_sub(m / 4);
    let mut rgb = [0.0f32; 3];
    for p in &v[lo..=hi] {
        for (x, c) in rgb.iter_mut().zip(p) {
            *x += c;
        }
    }
    Some(rgb.map(|x| x / (hi - lo + 1) as f32))
}

/// The slots of [`candidates`] for centre `t` of an `n`-frame clip with `before` and `after`
/// neighbours, in time order: the centre itself, neighbours beyond the clip's ends (invalid), and
/// the others from `neighbour(j, k)` (frame j, the k-th neighbour of the window counting those
/// beyond the ends; `None`: not usable, as beyond the ends).
pub fn window_slots<'a>(
    t: usize,
    n: usize,
    before: usize,
    after: usize,
    mut neighbour: impl FnMut(usize, usize) -> Option<Neighbour<'a>>,
) -> Vec<Option<Option<Neighbour<'a>>>> {
    let mut k = 0;
    let mut slots = Vec::with_capacity(before + after + 1);
    for o in -(before as i64)..=after as i64 {
        if o == 0 {
            slots.push(None);
            continue;
        }
        let j = t as i64 + o;
        slots.push(Some(if j >= 0 && (j as usize) < n {
            neighbour(j as usize, k)
        } else {
            None
        }));
        k += 1;
    }
    slots
}

impl Field {
    /// The part of the field over [x0, x0 + w) x [y0, y0 + h).
    pub fn crop(&self, x0: usize, y0: usize, w: usize, h: usize) -> Field {
        let mut out = Field::zeros(w, h);
        for y in 0..h {
            let s = (y0 + y) * self.width + x0;
            out.u[y * w..(y + 1) * w].copy_from_slice(&self.u[s..s + w]);
            out.v[y * w..(y + 1) * w].copy_from_slice(&self.v[s..s + w]);
        }
        out
    }
}

/// A grey image warped the same way (values outside are the border's).
pub fn warp_grey(src: &Grey, f: &Field) -> Grey {
    let mut out = Grey::new(f.width, f.height, 0.0);
    for y in 0..f.height {
        for x in 0..f.width {
            let i = y * f.width + x;
            out.data[i] = src.sample(x as f32 + f.u[i], y as f32 + f.v[i]);
        }
    }
    out
}

/// A to C through B: ac(x) = ab(x) + bc(x + ab(x)).
pub fn compose(ab: &Field, bc: &Field) -> Field {
    let mut out = ab.clone();
    for y in 0..ab.height {
        for x in 0..ab.width {
            let i = y * ab.width + x;
            let (u, v) = bc.sample(x as f32 + ab.u[i], y as f32 + ab.v[i]);
            out.u[i] += u;
            out.v[i] += v;
        }
    }
    out
}

/// Where the forward field A->B and the backward B->A agree (Sundaram, Brox and Keutzer 2010:
/// |ab + ba(x + ab)|^2 <= 0.01 (|ab|^2 + |ba|^2) + 0.5) and the point stays inside B: pixels of
/// A visible in B. Occluded and out-of-view pixels fail.
pub fn consistent(ab: &Field, ba: &Field) -> Vec<bool> {
    let (w, h) = (ab.width, ab.height);
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let (px, py) = (x as f32 + ab.u[i], y as f32 + ab.v[i]);
            let inside = px >= -0.5 && py >= -0.5 && px <= w as f32 - 0.5 && py <= h as f32 - 0.5;
            let (bu, bv) = ba.sample(px, py);
            let (su, sv) = (ab.u[i] + bu, ab.v[i] + bv);
            let mag = ab.u[i] * ab.u[i] + ab.v[i] * ab.v[i] + bu * bu + bv * bv;
            out.push(inside && su * su + sv * sv <= 0.01 * mag + 0.5);
        }
    }
    out
}

/// A sequence's exact single steps, as [`chain`] takes them: the dataset's flow files
/// `DIR/flow/0001.exr`.. for `frames` frames, split into forward (t to t+1) and backward (t to
/// t-1) fields ([`Field::from_flow`]).
pub fn exact_steps(dir: &std::path::Path, frames: usize) -> crate::error::Result<(Vec<Field>, Vec<Field>)> {
    let flows: Vec<Flow> = (0..frames)
        .map(|t| Flow::read(dir.join("flow").join(format!("{:04}.exr", t + 1))))
        .collect::<crate::error::Result<_>>()?;
    Ok((
        flows.iter().map(|f| Field::from_flow(f, true)).collect(),
        flows.iter().map(|f| Field::from_flow(f, false)).collect(),
    ))
}

/// The exact field from frame `t` to frame `j` (t != j) composed of a dataset's single steps:
/// `fwd[k]` from k to k+1, `bwd[k]` from k to k-1 ([`Field::from_flow`]).
pub fn chain(fwd: &[Field], bwd: &[Field], t: usize, j: usize) -> Field {
    chain_by(t, j, |a, b| if b > a { &fwd[a] } else { &bwd[a] })
}

/// The field from frame `t` to frame `j` (t != j) composed of single steps, `step(a, b)` the
/// field from a to its neighbour b = a +- 1.
pub fn chain_by<'a>(t: usize, j: usize, step: impl Fn(usize, usize) -> &'a Field) -> Field {
    assert_ne!(t, j, "chain: a frame to itself");
    if j > t {
        (t + 1..j).fold(step(t, t + 1).clone(), |f, k| compose(&f, step(k, k + 1)))
    } else {
        (j + 1..t).rev().fold(step(t, t - 1).clone(), |f, k| compose(&f, step(k, k - 1)))
    }
}

/// Where an exact field from t (its steps `fwd_t`, `bwd_t`) can be trusted: forward-backward
/// consistent with `back`, and where Blender wrote a vector. It writes none where no geometry is
/// (the world behind the scene, which does move when the camera turns), and a pixel whose vector
/// is exactly zero both ways may be that: unknown, not static, so never trusted (a truly still
/// shot then leans on the centre frame alone, which costs nothing there).
pub fn exact_valid(tj: &Field, back: &Field, fwd_t: &Field, bwd_t: &Field) -> Vec<bool> {
    consistent(tj, back)
        .into_iter()
        .enumerate()
        .map(|(i, c)| c && (fwd_t.u[i] != 0.0 || fwd_t.v[i] != 0.0 || bwd_t.u[i] != 0.0 || bwd_t.v[i] != 0.0))
        .collect()
}

/// Tolerance of [`valid`]'s photometric test (luma, on values in [0, 1]).
pub const PHOTOMETRIC_TOLERANCE: f32 = 0.1;

/// Where frame A's pixel can be taken from frame B: the forward-backward check ([`consistent`])
/// and, since flow between unrelated pictures (a cut between shots) can be small and consistent,
/// a photometric one: B's grey image warped by `ab` within [`PHOTOMETRIC_TOLERANCE`] of A's. Run
/// it on highlight-free images (the frame model's estimates), so that glare, which moves with the
/// light, does not fail it.
pub fn valid(a: &Grey, b: &Grey, ab: &Field, ba: &Field) -> Vec<bool> {
    valid_waived(a, b, ab, ba, None)
}

/// [`valid`], with the photometric test waived where either frame's highlight map (`maps`: A's,
/// and B's warped by `ab`) exceeds `waiver`: there the frame model's estimate may still hold
/// glare it could not remove, which is exactly where a neighbour is needed, so only the
/// forward-backward check decides.
pub fn valid_waived(a: &Grey, b: &Grey, ab: &Field, ba: &Field, maps: Option<(&Grey, &Grey, f32)>) -> Vec<bool> {
    let warped = warp_grey(b, ab);
    let hb = maps.map(|(_, hb, _)| warp_grey(hb, ab));
    consistent(ab, ba)
        .into_iter()
        .enumerate()
        .map(|(i, c)| {
            let waived = match (maps, &hb) {
                (Some((ha, _, t)), Some(hb)) => ha.data[i] > t || hb.data[i] > t,
                _ => false,
            };
            c && (waived || (warped.data[i] - a.data[i]).abs() <= PHOTOMETRIC_TOLERANCE)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_median_filter_is_the_sorted_windows_middle_value_everywhere() {
        // Against the window sorted, clamped at the border, on sizes with and without interior.
        let mut r = crate::rng::Rng::new(7);
        for (w, h) in [(1, 1), (2, 3), (3, 3), (7, 5), (16, 9)] {
            let c: Vec<f32> = (0..w * h).map(|_| (r.f64() * 8.0 - 4.0) as f32).collect();
            let got = median3(&c, w, h);
            for y in 0..h {
                for x in 0..w {
                    let mut win = Vec::new();
                    for dy in -1i64..=1 {
                        for dx in -1i64..=1 {
                            let yy = (y as i64 + dy).clamp(0, h as i64 - 1) as usize;
                            let xx = (x as i64 + dx).clamp(0, w as i64 - 1) as usize;
                            win.push(c[yy * w + xx]);
                        }
                    }
                    win.sort_by(|a, b| a.total_cmp(b));
                    assert_eq!(got[y * w + x], win[4], "{w}x{h} at {x},{y}");
                }
            }
        }
        // Ties and equal values.
        assert_eq!(median3(&[1.0; 12], 4, 3), vec![1.0; 12]);
    }

    /// The gate on a 21 x 9 frame whose estimate differs from the input at one pixel (10, 4):
    /// open there and within the radius, falling to 0 by three radii, 0 beyond; nothing
    /// changed: closed everywhere, the output the estimate; all saturated: open everywhere, the
    /// output untouched; radius 0: no gate.
    #[test]
    fn the_gate_opens_on_the_change_and_closes_three_radii_away() {
        let (w, h) = (21usize, 9usize);
        let input = vec![0.5f32; w * h * 3];
        let mut est = input.clone();
        est[(4 * w + 10) * 3 + 1] = 0.3;
        let none = vec![false; w * h];
        let g = Gate {
            radius: 2,
            change: 0.04,
            depth: 0,
            enclosed: false,
        };
        let wts = g.weights(&input, &est, &none, (w, h));
        for x in 0..w {
            let d = x.abs_diff(10);
            let v = wts[4 * w + x];
            match d {
                0..=2 => assert_eq!(v, 1.0, "x {x}"),
                3..=6 => assert!(v > 0.0 && v < 1.0, "x {x}: {v}"),
                _ => assert_eq!(v, 0.0, "x {x}"),
            }
        }
        assert!(wts[4 * w + 13] > wts[4 * w + 15], "the ramp falls");
        let mut out = vec![0.9f32; w * h * 3];
        g.apply(&mut out, &input, &est, &none, (w, h));
        assert_eq!(out[0..3], est[0..3], "closed: the estimate");
        assert_eq!(out[(4 * w + 10) * 3 + 1], 0.9, "open: the output");
        let mut same = vec![0.9f32; w * h * 3];
        g.apply(&mut same, &input, &input, &none, (w, h));
        assert_eq!(same, input, "the estimate changed nothing: the output is the estimate");
        let all = vec![true; w * h];
        let mut sat = vec![0.9f32; w * h * 3];
        g.apply(&mut sat, &input, &input, &all, (w, h));
        assert!(sat.iter().all(|&v| v == 0.9), "all saturated: the output untouched");
        let mut off = vec![0.9f32; w * h * 3];
        Gate {
            radius: 0,
            change: 0.04,
            depth: 0,
            enclosed: false,
        }
        .apply(&mut off, &input, &est, &none, (w, h));
        assert!(off.iter().all(|&v| v == 0.9), "radius 0: no gate");
        // Shut on the whole frame exactly when nothing opens it.
        assert!(!g.is_shut(&input, &est, &none, (w, h)), "one changed pixel opens it");
        assert!(g.is_shut(&input, &input, &none, (w, h)), "nothing changed: shut");
        assert!(!g.is_shut(&input, &input, &all, (w, h)), "saturated: open");
        let radius0 = Gate { radius: 0, ..g };
        assert!(!radius0.is_shut(&input, &input, &none, (w, h)), "no gate is never shut");
    }

    /// Enclosed: a white region reaching the frame's edge (a backdrop) keeps the gate shut, a
    /// glare inside the frame opens it as before; with the frame all white nothing opens it.
    #[test]
    fn the_enclosed_gate_opens_only_on_glare_that_touches_no_edge() {
        let (w, h) = (30usize, 12usize);
        let input = vec![0.5f32; w * h * 3];
        let mut sat = vec![false; w * h];
        // A backdrop: the left five columns, top to bottom.
        for y in 0..h {
            for x in 0..5 {
                sat[y * w + x] = true;
            }
        }
        // A glare disc inside.
        for (y, x) in (5..8).flat_map(|y| (20..23).map(move |x| (y, x))) {
            sat[y * w + x] = true;
        }
        let gate = |enclosed| Gate {
            radius: 1,
            change: Gate::GLARE_ONLY,
            depth: 0,
            enclosed,
        };
        let (all, inside) = (
            gate(false).weights(&input, &input, &sat, (w, h)),
            gate(true).weights(&input, &input, &sat, (w, h)),
        );
        assert_eq!(all[6 * w + 2], 1.0, "every region: the backdrop opens it");
        assert_eq!(inside[6 * w + 2], 0.0, "enclosed: the backdrop does not");
        assert!((12..w).all(|x| inside[6 * w + x] == all[6 * w + x]), "the disc as before");
        assert_eq!(inside[6 * w + 21], 1.0);
        let white = gate(true).weights(&input, &input, &vec![true; w * h], (w, h));
        assert!(white.iter().all(|&v| v == 0.0), "a white frame is all backdrop");
        assert!(gate(true).is_shut(&input, &input, &vec![true; w * h], (w, h)));
        assert!(!gate(true).is_shut(&input, &input, &sat, (w, h)), "the disc opens it");
        let mut backdrop = sat.clone();
        for (y, x) in (5..8).flat_map(|y| (20..23).map(move |x| (y, x))) {
            backdrop[y * w + x] = false;
        }
        assert!(gate(true).is_shut(&input, &input, &backdrop, (w, h)), "the backdrop alone: shut");
        assert!(!gate(false).is_shut(&input, &input, &backdrop, (w, h)), "not enclosed: open");
    }

    /// With a depth, a glint 3 px across (depth 2) keeps the gate shut while a 7 x 7 glare
    /// (depth 4) opens it, and the wide one opens it as a depth-less gate would; depth 1 is every
    /// region.
    #[test]
    fn the_gate_opens_only_on_glare_regions_as_deep_as_asked() {
        let (w, h) = (40usize, 20usize);
        let input = vec![0.5f32; w * h * 3];
        let mut sat = vec![false; w * h];
        for (y, x) in (9..12).flat_map(|y| (5..8).map(move |x| (y, x))) {
            sat[y * w + x] = true;
        }
        for (y, x) in (7..14).flat_map(|y| (26..33).map(move |x| (y, x))) {
            sat[y * w + x] = true;
        }
        let deep = crate::motion::deep_regions(&sat, w, h, 3);
        assert!(
            !deep[10 * w + 6] && deep[10 * w + 29] && deep[7 * w + 26],
            "the wide region whole, the glint not"
        );
        assert_eq!(crate::motion::deep_regions(&sat, w, h, 4), deep, "7 x 7 is 4 deep");
        assert!(!crate::motion::deep_regions(&sat, w, h, 5).iter().any(|&d| d), "nothing 5 deep");
        assert_eq!(crate::motion::deep_regions(&sat, w, h, 1), sat);
        let gate = |depth| Gate {
            radius: 1,
            change: Gate::GLARE_ONLY,
            depth,
            enclosed: false,
        };
        let (all, some) = (
            gate(0).weights(&input, &input, &sat, (w, h)),
            gate(3).weights(&input, &input, &sat, (w, h)),
        );
        assert_eq!(all[10 * w + 6], 1.0, "no depth: the glint opens it");
        assert_eq!(some[10 * w + 6], 0.0, "depth 3: the glint does not");
        assert!(
            (0..w).all(|x| x < 16 || some[10 * w + x] == all[10 * w + x]),
            "the wide one as before"
        );
        assert_eq!(gate(1).weights(&input, &input, &sat, (w, h)), all);
        assert!(!gate(4).is_shut(&input, &input, &sat, (w, h)) && gate(5).is_shut(&input, &input, &sat, (w, h)));
    }

    /// The texture check on a 40 x 24 frame of vertical stripes (period 6) whose centre has a
    /// saturated disc: a neighbour showing the same stripes stays valid under the disc (its
    /// surroundings match); one whose stripes are three pixels off (a flow that does not follow
    /// the surface) is made invalid there and around; with the whole centre saturated nothing
    /// can be compared and nothing changes; the centre and frames beyond the ends are left alone.
    #[test]
    fn the_texture_check_drops_the_neighbour_whose_stripes_do_not_line_up() {
        let (w, h) = (40usize, 24usize);
        let stripes = |shift: usize| -> Vec<f32> {
            (0..w * h)
                .flat_map(|i| {
                    let v = if (((i % w) + shift) / 3).is_multiple_of(2) { 0.2 } else { 0.6 };
                    [v; 3]
                })
                .collect()
        };
        let disc = |i: usize| {
            let (x, y) = ((i % w) as f32 - 20.0, (i / w) as f32 - 12.0);
            x * x + y * y <= 25.0
        };
        let mut centre = stripes(0);
        for i in (0..w * h).filter(|&i| disc(i)) {
            centre[i * 3..i * 3 + 3].copy_from_slice(&[1.0; 3]);
        }
        let (good, bad) = (stripes(0), stripes(3));
        let zero_hl = vec![0.0f32; w * h];
        let field = Field::zeros(w, h);
        let all_valid = vec![true; w * h];
        let view = |input| View {
            input,
            highlight: &zero_hl,
        };
        let nb = |input| {
            Some(Some(Neighbour {
                view: view(input),
                field: &field,
                valid: &all_valid,
            }))
        };
        let slots = vec![Some(None), nb(&good), None, nb(&bad)];
        let blind: Vec<bool> = (0..w * h).map(disc).collect();
        let mut cand = candidates((w, h), view(&centre), &good, &slots, (0, 0, w, h), 0.0);
        let before = cand.clone();
        let check = TextureCheck { radius: 6, limit: 0.1 };
        let taken = check.apply(&mut cand, &slots, (w, h), &blind);
        let n = w * h;
        let valid = |c: &[f32], s: usize, i: usize| c[(s * CANDIDATE_CHANNELS + 4) * n + i];
        let mid = 12 * w + 20;
        assert_eq!(valid(&cand, 1, mid), 1.0, "the matching neighbour is kept under the disc");
        assert!(
            (0..n).all(|i| valid(&cand, 1, i) == 1.0),
            "the matching neighbour is kept everywhere"
        );
        assert_eq!(valid(&cand, 3, mid), 0.0, "the misaligned neighbour is dropped under the disc");
        assert!(
            (0..n).all(|i| valid(&cand, 3, i) == 0.0),
            "stripes off by half a period: dropped everywhere"
        );
        assert!((taken - 0.5).abs() < 1e-9, "half the neighbours' valid pixels taken: {taken}");
        for s in [0, 2, 4] {
            assert_eq!(
                cand[s * CANDIDATE_CHANNELS * n..(s + 1) * CANDIDATE_CHANNELS * n],
                before[s * CANDIDATE_CHANNELS * n..(s + 1) * CANDIDATE_CHANNELS * n],
                "slot {s} (beyond the end, the centre, the estimate) untouched"
            );
        }
        let m = check.mismatch(&before, &slots, (w, h), &blind);
        let bad_m = m[3].as_ref().expect("a neighbour")[mid].expect("supported");
        assert!((bad_m - 0.4).abs() < 1e-4, "every compared pixel differs by 0.4: {bad_m}");
        assert_eq!(m[1].as_ref().expect("a neighbour")[mid], Some(0.0));
        // All saturated: no support anywhere, nothing changed.
        let mut blank = before.clone();
        let all = vec![true; n];
        assert_eq!(check.apply(&mut blank, &slots, (w, h), &all), 0.0);
        assert_eq!(blank, before);
        // The neighbour's own highlight over its surroundings is not compared either.
        let hl_all = vec![1.0f32; n];
        let lit = Some(Some(Neighbour {
            view: View {
                input: &bad,
                highlight: &hl_all,
            },
            field: &field,
            valid: &all_valid,
        }));
        let slots_lit = vec![Some(None), nb(&good), None, lit];
        let mut c2 = candidates((w, h), view(&centre), &good, &slots_lit, (0, 0, w, h), 0.0);
        check.apply(&mut c2, &slots_lit, (w, h), &blind);
        assert_eq!(valid(&c2, 3, mid), 1.0, "a neighbour lit all over has nothing to be checked by");
    }

    /// Candidates of uniform grey per slot: (grey, validity, flag), the estimate's colour
    /// (channels 5..8) `est` everywhere.
    fn uniform(w: usize, h: usize, slots: &[(f32, f32, f32)], est: f32) -> Vec<f32> {
        let n = w * h;
        let mut c = vec![0.0f32; slots.len() * CANDIDATE_CHANNELS * n];
        for (s, &(g, v, f)) in slots.iter().enumerate() {
            for i in 0..n {
                for ch in 0..3 {
                    c[(s * CANDIDATE_CHANNELS + ch) * n + i] = g;
                    c[(s * CANDIDATE_CHANNELS + 5 + ch) * n + i] = est;
                }
                c[(s * CANDIDATE_CHANNELS + 4) * n + i] = v;
                c[(s * CANDIDATE_CHANNELS + 8) * n + i] = f;
            }
        }
        c
    }

    /// `cover`: a pixel most of whose valid neighbours see it saturated (a bright surface) is
    /// left to the stage. `edge`: a region whose fill does not continue the estimate around it
    /// (other content put in) is left to the stage whole; one that does is filled.
    #[test]
    fn the_cover_and_edge_checks_leave_to_the_stage_what_the_neighbours_do_not_continue() {
        let (w, h) = (12usize, 12usize);
        let n = w * h;
        // Three neighbours see 0.33, two see the point saturated, then the estimate (0.9).
        let slots = [
            (0.33, 1.0, 0.0),
            (0.33, 1.0, 0.0),
            (0.33, 1.0, 0.0),
            (1.0, 1.0, 0.0),
            (1.0, 1.0, 0.0),
            (0.9, 1.0, 1.0),
        ];
        let k = slots.len();
        // The region: x, y in 4..8.
        let mask: Vec<bool> = (0..n).map(|i| (4..8).contains(&(i % w)) && (4..8).contains(&(i / w))).collect();
        let rule = |cover, edge| GlareRule {
            cover,
            edge,
            ..GlareRule::SPREAD_ONLY
        };
        let filled = |c: &[f32], r: GlareRule| glare_median(c, k, (w, h), &mask, &r).iter().filter(|v| v.is_some()).count();
        let c = uniform(w, h, &slots, 0.33);
        assert_eq!(filled(&c, rule(0.0, f32::INFINITY)), 16);
        assert_eq!(filled(&c, rule(0.6, f32::INFINITY)), 16, "3 of 5 valid see it unsaturated");
        assert_eq!(filled(&c, rule(0.61, f32::INFINITY)), 0);
        // The fill (0.33) continues the estimate around the region (0.33): kept.
        assert_eq!(filled(&c, rule(0.0, 0.05)), 16);
        // Around the region the estimate is 0.8: the fill is other content, the region is left.
        let c = uniform(w, h, &slots, 0.8);
        assert_eq!(filled(&c, rule(0.0, 0.05)), 0);
        assert_eq!(filled(&c, rule(0.0, 0.5)), 16);
    }

    /// The masked lower median goes in as one more candidate just before the estimate: its
    /// colour the fill and valid where there is one, the estimate's and invalid elsewhere,
    /// flagged; every other candidate as it was.
    #[test]
    fn the_median_candidate_goes_in_before_the_estimate() {
        let (w, h) = (12usize, 12usize);
        let n = w * h;
        let slots = [(0.30, 1.0, 0.0), (0.36, 1.0, 0.0), (0.33, 1.0, 0.0), (0.2, 1.0, 1.0)];
        let c = uniform(w, h, &slots, 0.2);
        let mut mask = vec![false; n];
        mask[5 * w + 5] = true;
        let out = with_glare_median(&c, 4, (w, h), &mask, &GlareRule::SPREAD_ONLY);
        let ch = CANDIDATE_CHANNELS * n;
        assert_eq!(out.len(), 5 * ch);
        assert_eq!(&out[..3 * ch], &c[..3 * ch], "the window's candidates");
        assert_eq!(&out[4 * ch..], &c[3 * ch..], "the estimate, last");
        let m = &out[3 * ch..4 * ch];
        let at = |c: usize, i: usize| m[c * n + i];
        let i = 5 * w + 5;
        assert!((at(0, i) - 0.33).abs() < 1e-6 && at(4, i) == 1.0, "the fill, valid");
        assert!(at(0, 0) == 0.2 && at(4, 0) == 0.0, "no fill: the estimate's colour, invalid");
        assert!((0..n).all(|i| at(8, i) == MEDIAN_FLAG && at(3, i) == 0.0 && at(5, i) == 0.2));
    }

    /// A second alignment: its neighbour slots (not its centre, not its estimate) go in before the
    /// estimate, valid only inside the mask; every first-alignment candidate as it was.
    #[test]
    fn the_second_alignment_goes_in_before_the_estimate_and_only_inside_the_mask() {
        let (w, h) = (2usize, 1usize);
        let n = w * h;
        let (centre, hl, est) = (vec![0.5f32; 6], vec![0.0f32; 2], vec![0.25f32; 6]);
        let right = vec![0.9f32; 6];
        let still = Field::zeros(w, h);
        let nb = Neighbour {
            view: View {
                input: &right,
                highlight: &hl,
            },
            field: &still,
            valid: &[true, true],
        };
        let view = View {
            input: &centre,
            highlight: &hl,
        };
        let slots = [Some(None), None, Some(Some(nb))];
        let first = candidates((w, h), view, &est, &slots, (0, 0, w, h), 0.0);
        let second = candidates((w, h), view, &est, &slots, (0, 0, w, h), 0.0);
        let ch = CANDIDATE_CHANNELS * n;
        let out = with_alternatives(&first, 4, &second, &slots, (w, h), &[true, false]);
        assert_eq!(out.len(), 6 * ch, "4 + the 2 neighbour slots");
        assert_eq!(&out[..3 * ch], &first[..3 * ch], "the first alignment");
        assert_eq!(&out[5 * ch..], &first[3 * ch..], "the estimate, last");
        let plane = |k: usize, c: usize| out[k * ch + c * n..k * ch + (c + 1) * n].to_vec();
        // Slot 3: the second alignment's beyond-the-end slot (invalid everywhere); slot 4: its
        // neighbour, valid only at the first pixel.
        assert_eq!(plane(3, 4), vec![0.0, 0.0]);
        assert_eq!(plane(4, 0), vec![0.9, 0.9]);
        assert_eq!(plane(4, 4), vec![1.0, 0.0]);
        assert_eq!(
            plane(2, 4),
            vec![1.0, 1.0],
            "the first alignment's neighbour stays valid everywhere"
        );
    }

    /// The rule of `glare_median`: only fully valid, unflagged, unsaturated candidates count; of
    /// those the mean of the lower middle quarter by luma; nothing where none is left or outside
    /// the mask.
    #[test]
    fn the_glare_median_averages_the_lower_middle_of_the_valid_unsaturated_neighbours() {
        let (w, h, k) = (12usize, 12usize, 6usize);
        let n = w * h;
        let mut c = vec![0.0f32; k * CANDIDATE_CHANNELS * n];
        // slot, grey level everywhere, validity, flag.
        let slots = [
            (0, 0.30, 1.0, 0.0),
            (1, 0.36, 1.0, 0.0),
            (2, 0.33, 1.0, 0.0),
            (3, 0.10, 0.5, 0.0),
            (4, 0.20, 1.0, 1.0),
            (5, 0.35, 1.0, 0.0),
        ];
        for &(s, g, v, f) in &slots {
            for i in 0..n {
                for ch in 0..3 {
                    c[(s * CANDIDATE_CHANNELS + ch) * n + i] = g;
                }
                c[(s * CANDIDATE_CHANNELS + 4) * n + i] = v;
                c[(s * CANDIDATE_CHANNELS + 8) * n + i] = f;
            }
        }
        // Slot 5 saturated at (0, 0): blind there (and within 4 px), not at (11, 11).
        for ch in 0..3 {
            c[(5 * CANDIDATE_CHANNELS + ch) * n] = 1.0;
        }
        let mut mask = vec![false; n];
        mask[0] = true;
        mask[n - 1] = true;
        let close = |a: Option<[f32; 3]>, x: f32| a.is_some_and(|a| a.iter().all(|&y| (y - x).abs() < 1e-6));
        let m = glare_median(&c, k, (w, h), &mask, &GlareRule::SPREAD_ONLY);
        // At (0, 0): slots 0, 1, 2 count (3 half valid, 4 the estimate, 5 saturated): 0.30 0.33
        // 0.36 -> the lower median 0.33. At (11, 11) slot 5 counts too: 0.30 0.33 0.35 0.36 ->
        // ranks 0 ..= 1, the mean of 0.30 and 0.33.
        assert!(close(m[0], 0.33), "{:?}", m[0]);
        assert!(close(m[n - 1], 0.315), "{:?}", m[n - 1]);
        assert!(m.iter().enumerate().all(|(i, v)| mask[i] || v.is_none()));
        // Neighbours that disagree (a spread of luma beyond GLARE_SPREAD): nothing.
        let mut v = vec![[0.30; 3], [0.33; 3], [0.60; 3], [0.70; 3], [0.31; 3]];
        assert_eq!(lower_middle(&mut v, GLARE_SPREAD), None);
        // One bright outlier among five does not stop it.
        let mut v = vec![[0.30; 3], [0.33; 3], [0.95; 3], [0.32; 3], [0.31; 3]];
        assert!(close(lower_middle(&mut v, GLARE_SPREAD), 0.315), "{:?}", v);
        // No valid neighbour: nothing.
        for s in [0, 1, 2, 5] {
            for i in 0..n {
                c[(s * CANDIDATE_CHANNELS + 4) * n + i] = 0.0;
            }
        }
        assert!(
            glare_median(&c, k, (w, h), &mask, &GlareRule::SPREAD_ONLY)
                .iter()
                .all(|v| v.is_none())
        );
    }

    /// A smooth texture with detail at several scales.
    fn texture(w: usize, h: usize, dx: f32, dy: f32) -> Grey {
        let mut g = Grey::new(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                let (xf, yf) = (x as f32 - dx, y as f32 - dy);
                g.data[y * w + x] = 0.5
                    + 0.2 * (xf * 0.21).sin() * (yf * 0.17).cos()
                    + 0.15 * ((xf + 2.0 * yf) * 0.07).sin()
                    + 0.1 * ((xf * 0.5).sin() * (yf * 0.43).sin());
            }
        }
        g
    }

    fn interior(w: usize, h: usize, m: usize) -> Vec<bool> {
        (0..w * h)
            .map(|i| (i % w) >= m && (i % w) < w - m && (i / w) >= m && (i / w) < h - m)
            .collect()
    }

    #[test]
    fn a_translation_is_recovered_to_a_tenth_of_a_pixel() {
        // b is a shifted by (+5.5, -3.25): the point at x in a is at x + (5.5, -3.25) in b.
        let (w, h) = (96, 80);
        let a = texture(w, h, 0.0, 0.0);
        let b = texture(w, h, 5.5, -3.25);
        let f = estimate(&a, &b, None, None, &FlowParams::default());
        let truth = Field {
            width: w,
            height: h,
            u: vec![5.5; w * h],
            v: vec![-3.25; w * h],
        };
        let e = f.epe(&truth, Some(&interior(w, h, 10)));
        assert!(e < 0.1, "end-point error {e}");
    }

    #[test]
    fn no_motion_gives_zero_flow_and_flat_frames_do_not_blow_up() {
        let a = texture(64, 48, 0.0, 0.0);
        let f = estimate(&a, &a, None, None, &FlowParams::default());
        assert!(f.max_len() < 1e-4, "{}", f.max_len());
        // Stiff case: no texture at all (the normal equations are singular but for lambda).
        let flat = Grey::new(64, 48, 0.5);
        let f = estimate(&flat, &Grey::new(64, 48, 0.7), None, None, &FlowParams::default());
        assert!(f.u.iter().chain(&f.v).all(|v| v.is_finite()));
        assert!(f.max_len() < 1e-3, "{}", f.max_len());
        // Zero confidence everywhere: no data term, the flow stays zero.
        let b = texture(64, 48, 3.0, 0.0);
        let zero = Grey::new(64, 48, 0.0);
        let f = estimate(&a, &b, Some(&zero), None, &FlowParams::default());
        assert_eq!(f.max_len(), 0.0);
    }

    #[test]
    fn warping_by_the_estimated_flow_aligns_and_composition_adds() {
        let (w, h) = (64, 64);
        let a = texture(w, h, 0.0, 0.0);
        let b = texture(w, h, 2.0, 1.0);
        let f = estimate(&a, &b, None, None, &FlowParams::default());
        let back = warp_grey(&b, &f);
        let m = interior(w, h, 8);
        let err: f32 =
            (0..w * h).filter(|&i| m[i]).map(|i| (back.data[i] - a.data[i]).abs()).sum::<f32>() / m.iter().filter(|&&x| x).count() as f32;
        assert!(err < 0.01, "mean abs error after warping {err}");
        // Constant fields compose by addition; a field and its inverse are consistent.
        let c = |u: f32, v: f32| Field {
            width: w,
            height: h,
            u: vec![u; w * h],
            v: vec![v; w * h],
        };
        let ac = compose(&c(1.5, -2.0), &c(0.5, 1.0));
        assert!(ac.u.iter().all(|&u| (u - 2.0).abs() < 1e-6) && ac.v.iter().all(|&v| (v + 1.0).abs() < 1e-6));
        let ok = consistent(&c(3.0, 0.0), &c(-3.0, 0.0));
        // Visible except the 3 columns that leave the frame on the right.
        assert_eq!(ok.iter().filter(|&&x| !x).count(), 3 * h);
        let bad = consistent(&c(3.0, 0.0), &c(3.0, 0.0));
        assert!(bad.iter().all(|&x| !x));
        // Exact flow chained over frames; a zero vector both ways is unknown (the world behind
        // the scene), never trusted.
        let (fwd, bwd) = (vec![c(1.0, 0.5); 4], vec![c(-1.0, -0.5); 4]);
        let (f03, f30) = (chain(&fwd, &bwd, 0, 3), chain(&fwd, &bwd, 3, 0));
        assert!(f03.u.iter().all(|&u| (u - 3.0).abs() < 1e-5) && f03.v.iter().all(|&v| (v - 1.5).abs() < 1e-5));
        assert!(f30.u.iter().all(|&u| (u + 3.0).abs() < 1e-5));
        let ok = exact_valid(&f03, &f30, &fwd[0], &bwd[0]);
        assert_eq!(ok.iter().filter(|&&x| x).count(), (w - 3) * (h - 1));
        let none = exact_valid(&c(0.0, 0.0), &c(0.0, 0.0), &c(0.0, 0.0), &c(0.0, 0.0));
        assert!(none.iter().all(|&x| !x));
    }

    #[test]
    fn candidates_put_the_window_in_time_order_then_the_estimate() {
        let (w, h) = (4, 2);
        let centre: Vec<f32> = (0..w * h * 3).map(|i| i as f32).collect();
        let hl = vec![0.5; w * h];
        let est = vec![7.0; w * h * 3];
        let right: Vec<f32> = centre.iter().map(|v| v + 100.0).collect();
        // The neighbour moved left by one pixel: centre pixel x is at x - 1 there.
        let f = Field {
            width: 2,
            height: 1,
            u: vec![-1.0; 2],
            v: vec![0.0; 2],
        };
        let nb = Neighbour {
            view: View {
                input: &right,
                highlight: &hl,
            },
            field: &f,
            valid: &[true, false],
        };
        let run = |nb: Neighbour, unchecked: f32| {
            candidates(
                (w, h),
                View {
                    input: &centre,
                    highlight: &hl,
                },
                &est,
                &[Some(None), None, Some(Some(nb))],
                (1, 1, 2, 1),
                unchecked,
            )
        };
        let (c, soft) = (run(nb, 0.0), run(nb, 0.9));
        let n = 2;
        let plane = |k: usize, ch: usize| c[(k * CANDIDATE_CHANNELS + ch) * n..(k * CANDIDATE_CHANNELS + ch + 1) * n].to_vec();
        assert_eq!(c.len(), 4 * CANDIDATE_CHANNELS * n);
        // Slot 0: beyond the video, the centre marked invalid; slot 1: the centre (pixels 5, 6).
        assert_eq!(plane(0, 0), vec![15.0, 18.0]);
        assert_eq!(plane(0, 4), vec![0.0, 0.0]);
        assert_eq!(plane(1, 0), vec![15.0, 18.0]);
        assert_eq!(plane(1, 4), vec![1.0, 1.0]);
        // Slot 2: the neighbour's pixels 4 and 5 (one to the left), the first valid, the second
        // failing the checks: masked, or with `unchecked` 0.9 carried as 0.9; nothing else changes.
        assert_eq!(plane(2, 0), vec![112.0, 115.0]);
        assert_eq!(plane(2, 4), vec![1.0, 0.0]);
        let soft_valid = &soft[(2 * CANDIDATE_CHANNELS + 4) * n..(2 * CANDIDATE_CHANNELS + 5) * n];
        assert_eq!(soft_valid, [1.0, 0.9]);
        let differ = soft.iter().zip(&c).filter(|(a, b)| a != b).count();
        assert_eq!(differ, 1);
        // Beyond the clip's ends stays 0 whatever `unchecked` says.
        assert_eq!(soft[4 * n..5 * n], [0.0, 0.0]);
        // Last: the estimate, flagged; every candidate carries the centre estimate.
        assert_eq!(plane(3, 0), vec![7.0, 7.0]);
        assert_eq!(plane(3, 8), vec![1.0, 1.0]);
        assert_eq!(plane(2, 5), vec![7.0, 7.0]);
        assert_eq!(plane(2, 8), vec![0.0, 0.0]);
    }

    fn share(v: &[bool]) -> f64 {
        v.iter().filter(|&&x| x).count() as f64 / v.len() as f64
    }

    /// Stiff cases, and what happens: a cut between shots and motion beyond what the pyramid can
    /// follow both fail the forward-backward check on most pixels, so the fusion stage sees those
    /// neighbours as invalid and falls back on the frames it can align (or the frame estimate).
    #[test]
    fn a_cut_and_motion_too_large_to_follow_are_marked_invalid() {
        let (w, h) = (64, 64);
        let a = texture(w, h, 0.0, 0.0);
        // A different shot: another texture altogether.
        let mut other = Grey::new(w, h, 0.0);
        for (i, v) in other.data.iter_mut().enumerate() {
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            *v = 0.5 + 0.3 * (x * 0.9 + y * 0.13).sin() * (y * 0.71).cos();
        }
        let p = FlowParams::default();
        let (ab, ba) = (estimate(&a, &other, None, None, &p), estimate(&other, &a, None, None, &p));
        let cut_fb = share(&consistent(&ab, &ba));
        let cut = share(&valid(&a, &other, &ab, &ba));
        // Motion the same scene makes, small: consistent almost everywhere.
        let b = texture(w, h, 2.0, 1.0);
        let (sb, bs) = (estimate(&a, &b, None, None, &p), estimate(&b, &a, None, None, &p));
        let small = share(&valid(&a, &b, &sb, &bs));
        assert!(small > 0.8, "small motion: {small:.2} valid");
        // The forward-backward check alone lets most of a cut through: flow between unrelated
        // pictures is small and consistent. The photometric test stops it.
        assert!(cut_fb > 0.5, "{cut_fb:.2}");
        assert!(cut < 0.35, "a cut: {cut:.2} of the pixels pass the check");
        // 30 pixels in a 64-pixel frame: beyond the coarsest level's reach, not recovered.
        let far = texture(w, h, 30.0, 0.0);
        let (fa, af) = (estimate(&a, &far, None, None, &p), estimate(&far, &a, None, None, &p));
        let truth = Field {
            width: w,
            height: h,
            u: vec![30.0; w * h],
            v: vec![0.0; w * h],
        };
        let ok = valid(&a, &far, &fa, &af);
        let right: Vec<bool> = (0..w * h)
            .map(|i| ((fa.u[i] - 30.0).powi(2) + fa.v[i].powi(2)).sqrt() < 1.0)
            .collect();
        let wrongly_trusted = ok.iter().zip(&right).filter(|(o, r)| **o && !**r).count() as f64 / (w * h) as f64;
        assert!(fa.epe(&truth, None) > 5.0, "not expected to follow 30 px");
        assert!(wrongly_trusted < 0.3, "{wrongly_trusted:.2} of the pixels wrongly pass the check");
    }

    #[test]
    fn window_slots_mark_the_ends_and_number_the_neighbours() {
        let f = Field::zeros(1, 1);
        let (input, hl) = ([0.0f32; 3], [0.0f32]);
        let mut seen = Vec::new();
        let slots = window_slots(0, 3, 2, 2, |j, k| {
            seen.push((j, k));
            (j == 1).then_some(Neighbour {
                view: View {
                    input: &input,
                    highlight: &hl,
                },
                field: &f,
                valid: &[true],
            })
        });
        // -2, -1 beyond the start; the centre; +1 given; +2 refused by the closure.
        let shape: Vec<&str> = slots
            .iter()
            .map(|s| match s {
                None => "centre",
                Some(None) => "invalid",
                Some(Some(_)) => "neighbour",
            })
            .collect();
        assert_eq!(shape, ["invalid", "invalid", "centre", "neighbour", "invalid"]);
        assert_eq!(seen, [(1, 2), (2, 3)]);
    }

    /// Bilinear sampling by hand: inside, on the last row and column, clamped beyond the border
    /// on every side; `sample_each` gives each image's `sample` to the bit.
    #[test]
    fn sampling_is_bilinear_clamped_and_the_same_for_several_images_at_once() {
        let (w, h) = (4, 3);
        let a = Grey {
            data: (0..w * h).map(|i| (i % w) as f32 + 10.0 * (i / w) as f32).collect(),
            width: w,
            height: h,
        };
        // a(x, y) = x + 10 y is bilinear, so sampling reproduces it inside the frame.
        assert_eq!(a.sample(1.5, 0.25), 4.0);
        assert_eq!(a.sample(3.0, 2.0), 23.0);
        assert_eq!(a.sample(2.75, 1.0), 12.75);
        // Beyond the border the position is clamped to it.
        assert_eq!(a.sample(-3.0, -0.5), 0.0);
        assert_eq!(a.sample(9.0, 1.5), 18.0);
        assert_eq!(a.sample(0.5, 7.0), 20.5);
        let mut r = crate::rng::Rng::new(3);
        let b = Grey {
            data: (0..w * h).map(|_| r.f64() as f32).collect(),
            width: w,
            height: h,
        };
        for _ in 0..200 {
            let (x, y) = ((r.f64() * 7.0 - 1.5) as f32, (r.f64() * 6.0 - 1.5) as f32);
            let [sa, sb] = Grey::sample_each([&a, &b], x, y);
            assert_eq!(
                (sa.to_bits(), sb.to_bits()),
                (a.sample(x, y).to_bits(), b.sample(x, y).to_bits()),
                "at {x}, {y}"
            );
        }
    }

    #[test]
    fn warp_samples_bilinearly_and_flags_outside() {
        let mut src = Frame::new(4, 1);
        for x in 0..4 {
            src.set_pixel(x, 0, [x as f32, 0.0, 1.0]);
        }
        let f = Field {
            width: 4,
            height: 1,
            u: vec![0.5, 0.25, 0.0, 2.0],
            v: vec![0.0; 4],
        };
        let (out, inside) = warp(&src, &f);
        let r: Vec<f32> = (0..4).map(|x| out.pixel(x, 0)[0]).collect();
        assert_eq!(r, vec![0.5, 1.25, 2.0, 3.0]);
        assert_eq!(inside, vec![true, true, true, false]);
    }

    /// The learned refinement's input over a region: A's pixels at the region, B warped by the
    /// region's flow from the region's place in the frame, the flow scaled, and the inside mask;
    /// the whole frame equals the region at origin (0, 0).
    #[test]
    fn refine_input_lays_out_the_region_planar() {
        let (sw, sh) = (6, 4);
        let a: Vec<f32> = (0..sw * sh * 3).map(|i| i as f32).collect();
        let b: Vec<f32> = (0..sw * sh * 3).map(|i| 1000.0 + i as f32).collect();
        // A 2 x 2 region at (3, 1), flow +1 px right everywhere but the last pixel (+4: outside).
        let f = Field {
            width: 2,
            height: 2,
            u: vec![1.0, 1.0, 1.0, 4.0],
            v: vec![0.0; 4],
        };
        let x = refine_input(&a, &b, (sw, sh), &f, (3, 1));
        assert_eq!(x.len(), REFINE_CHANNELS * 4);
        let px = |xx: usize, yy: usize, c: usize| ((yy * sw + xx) * 3 + c) as f32;
        // A's red at the region's pixels.
        assert_eq!(&x[..4], &[px(3, 1, 0), px(4, 1, 0), px(3, 2, 0), px(4, 2, 0)]);
        // B's green one pixel to the right.
        assert_eq!(
            &x[4 * 4..4 * 4 + 3],
            &[1000.0 + px(4, 1, 1), 1000.0 + px(5, 1, 1), 1000.0 + px(4, 2, 1)]
        );
        assert_eq!(&x[6 * 4..7 * 4], &[0.25, 0.25, 0.25, 1.0]);
        assert_eq!(&x[7 * 4..8 * 4], &[0.0; 4]);
        assert_eq!(&x[8 * 4..9 * 4], &[1.0, 1.0, 1.0, 0.0]);
        assert_eq!(x.len(), (9 + COST_PLANES) * 4);
        let back = field_from_planar(2, 2, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]);
        assert_eq!((back.u, back.v), (vec![1.0, 2.0, 3.0, 4.0], vec![5.0, 6.0, 7.0, 8.0]));
    }

    /// The cost volume is lowest at the offset that corrects the initial flow: B is A shifted 2
    /// px right, the initial flow is zero, so the plane of offset (+2, 0) is (near) zero inside
    /// and the others are not.
    #[test]
    fn the_cost_volume_points_at_the_correction() {
        let (w, h) = (32, 24);
        let ta = texture(w, h, 0.0, 0.0);
        let tb = texture(w, h, 2.0, 0.0);
        let rgb = |g: &Grey| g.data.iter().flat_map(|&v| [v, v, v]).collect::<Vec<f32>>();
        let inp = refine_input(&rgb(&ta), &rgb(&tb), (w, h), &Field::zeros(w, h), (0, 0));
        let r = COST_RADIUS as i64;
        let plane = |dx: i64, dy: i64| ((dy + r) * (2 * r + 1) + dx + r) as usize;
        let n = w * h;
        let mean = |k: usize| {
            let (mut s, mut c) = (0.0, 0);
            for y in 6..h - 6 {
                for x in 6..w - 6 {
                    s += inp[(9 + k) * n + y * w + x];
                    c += 1;
                }
            }
            s / c as f32
        };
        let best = mean(plane(2, 0));
        assert!(best < 1e-4, "{best}");
        for (dx, dy) in [(0, 0), (1, 0), (3, 0), (2, 1), (-2, 0)] {
            assert!(mean(plane(dx, dy)) > 10.0 * best.max(1e-3), "({dx}, {dy})");
        }
    }
}
