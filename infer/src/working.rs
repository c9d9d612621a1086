//! Working resolution and sparse tiles: what lets a model trained on 128 or 256 pixel frames
//! remove highlights from 720p-4K video, in bounded time and memory.
//!
//! [`Working`] wraps any method. Each frame is reduced (area average) to the working resolution,
//! where its highlights are about the size they were in training; the method runs there, only on
//! the tiles that hold highlight candidates (bright pixels, widened by the network's reach); its
//! correction comes back to full resolution through a guided filter (He & Sun's fast guided
//! filter: per channel, the working-resolution output as a local linear function of the
//! working-resolution input, its coefficients upsampled and applied to the full-resolution input,
//! so edges and texture are the full-resolution frame's), and it is applied only where the
//! correction map says (the working-resolution output differs from its input): everywhere else the
//! output is the input's own pixels, bit for bit.

use crate::methods::{Method, MethodError, MethodKind};
use crate::onnx_method::{MAX_PIXELS_PER_CALL, TileRect, run_tiled_sparse, tile_rects};
use rayon::prelude::*;
use spade_core::Frame;

/// How far to reduce frames before the model sees them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Scale {
    /// From the frame size and the model's training resolution ([`auto_factor`]).
    Auto,
    /// Working size = full size x this (0 < f <= 1; 1: full resolution).
    Factor(f32),
}

impl std::str::FromStr for Scale {
    type Err = MethodError;
    fn from_str(s: &str) -> Result<Scale, MethodError> {
        if s == "auto" {
            return Ok(Scale::Auto);
        }
        match s.parse::<f32>() {
            Ok(f) if f > 0.0 && f <= 1.0 => Ok(Scale::Factor(f)),
            _ => Err(MethodError::Model(format!(
                "--scale {s}: expected auto or a factor in (0, 1] (1: full resolution, 0.5: half)"
            ))),
        }
    }
}

/// The working frame's short side is this many times the model's training side (measured on real
/// clips and the 4x renders: docs/realworld.md).
pub const AUTO_SIDE_RATIO: f32 = 1.0;

/// Working size over full size for a `w` x `h` frame and a model trained on `train_side` frames:
/// the short side brought to `AUTO_SIDE_RATIO x train_side`, never enlarged.
pub fn auto_factor(w: usize, h: usize, train_side: usize) -> f32 {
    let short = w.min(h).max(1) as f32;
    (AUTO_SIDE_RATIO * train_side as f32 / short).min(1.0)
}

/// Working size over full size for a `w` x `h` frame under `scale`, for a model trained on
/// `train_side` frames (`None`: no stated side, so `auto` keeps the full size).
pub fn factor_for(scale: Scale, train_side: Option<usize>, w: usize, h: usize) -> f32 {
    match (scale, train_side) {
        (Scale::Factor(f), _) => f,
        (Scale::Auto, Some(t)) => auto_factor(w, h, t),
        (Scale::Auto, None) => 1.0,
    }
}

/// The working size for `factor` (each side at least 1 pixel).
pub fn working_dims(w: usize, h: usize, factor: f32) -> (usize, usize) {
    if factor >= 1.0 {
        return (w, h);
    }
    let s = |n: usize| ((n as f32 * factor).round() as usize).clamp(1, n);
    (s(w), s(h))
}

/// The training side a model's metadata states (`training_resolution`, or the `-rN-` of its
/// dataset id); `None` when it states neither.
pub fn training_side(metadata: &std::collections::HashMap<String, String>) -> Option<usize> {
    if let Some(r) = metadata.get("training_resolution").and_then(|r| r.parse().ok()) {
        return Some(r);
    }
    let id = metadata.get("training_data")?;
    id.split('-')
        .find_map(|part| part.strip_prefix('r').and_then(|n| n.parse::<usize>().ok()))
        .filter(|&r| r >= 16)
}

/// Per output sample: the first source sample and the weights of those it covers (area average).
fn area_weights(n_in: usize, n_out: usize) -> Vec<(usize, Vec<f32>)> {
    let scale = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|o| {
            let (a, b) = (o as f64 * scale, ((o + 1) as f64 * scale).min(n_in as f64));
            let first = a.floor() as usize;
            let last = (b.ceil() as usize).min(n_in).max(first + 1);
            let w: Vec<f32> = (first..last)
                .map(|i| ((b.min((i + 1) as f64) - a.max(i as f64)).max(0.0) / (b - a)) as f32)
                .collect();
            (first, w)
        })
        .collect()
}

/// Reduce `f` to `w` x `h` by area averaging (each output pixel the mean of the input area it
/// covers); enlarging is not supported (the size is kept where asked).
pub fn resize_area(f: &Frame, w: usize, h: usize) -> Frame {
    let (fw, fh) = f.dims();
    if (w, h) == (fw, fh) || w > fw || h > fh {
        return f.clone();
    }
    let xw = area_weights(fw, w);
    let yw = area_weights(fh, h);
    // Rows first (fh rows of w pixels), then columns.
    let src = f.data();
    let mut rows = vec![0.0f32; fh * w * 3];
    rows.par_chunks_mut(w * 3).enumerate().for_each(|(y, dst)| {
        let line = &src[y * fw * 3..(y + 1) * fw * 3];
        for (x, (first, ws)) in xw.iter().enumerate() {
            let mut acc = [0.0f32; 3];
            for (k, &wt) in ws.iter().enumerate() {
                let p = &line[(first + k) * 3..(first + k) * 3 + 3];
                acc[0] += wt * p[0];
                acc[1] += wt * p[1];
                acc[2] += wt * p[2];
            }
            dst[x * 3..x * 3 + 3].copy_from_slice(&acc);
        }
    });
    let mut out = vec![0.0f32; w * h * 3];
    out.par_chunks_mut(w * 3).zip(yw.par_iter()).for_each(|(dst, (first, ws))| {
        for (k, &wt) in ws.iter().enumerate() {
            let line = &rows[(first + k) * w * 3..(first + k + 1) * w * 3];
            for (d, s) in dst.iter_mut().zip(line) {
                *d += wt * s;
            }
        }
    });
    Frame::from_vec(w, h, out).expect("resize size")
}

/// Mean over the (2r+1)^2 window of a `w` x `h` plane, the window clamped at the edges (so a
/// constant stays itself); separable prefix sums, constant time per pixel whatever the radius.
pub(crate) fn box_mean(v: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let mut tmp = vec![0.0f32; w * h];
    let mut prefix = vec![0.0f64; w.max(h) + 1];
    for y in 0..h {
        let row = &v[y * w..(y + 1) * w];
        for x in 0..w {
            prefix[x + 1] = prefix[x] + row[x] as f64;
        }
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r + 1).min(w));
            tmp[y * w + x] = ((prefix[b] - prefix[a]) / (b - a) as f64) as f32;
        }
    }
    let mut out = vec![0.0f32; w * h];
    for x in 0..w {
        for y in 0..h {
            prefix[y + 1] = prefix[y] + tmp[y * w + x] as f64;
        }
        for y in 0..h {
            let (a, b) = (y.saturating_sub(r), (y + r + 1).min(h));
            out[y * w + x] = ((prefix[b] - prefix[a]) / (b - a) as f64) as f32;
        }
    }
    out
}

/// A single-channel image.
#[derive(Clone, Debug)]
struct Plane {
    w: usize,
    h: usize,
    v: Vec<f32>,
}

impl Plane {
    fn channel(f: &Frame, c: usize) -> Plane {
        Plane {
            w: f.width(),
            h: f.height(),
            v: f.data().iter().skip(c).step_by(3).copied().collect(),
        }
    }

    /// Mean over the (2r+1)^2 window, clamped at the edges ([`box_mean`]).
    fn box_mean(&self, r: usize) -> Plane {
        Plane {
            w: self.w,
            h: self.h,
            v: box_mean(&self.v, self.w, self.h, r),
        }
    }

    /// Bilinear sample at full-resolution pixel (x, y) of a `fw` x `fh` frame (pixel centres
    /// aligned, clamped at the edges).
    #[inline]
    fn sample(&self, sx: f32, sy: f32) -> f32 {
        let x = sx.clamp(0.0, (self.w - 1) as f32);
        let y = sy.clamp(0.0, (self.h - 1) as f32);
        let (x0, y0) = (x as usize, y as usize);
        let (x1, y1) = ((x0 + 1).min(self.w - 1), (y0 + 1).min(self.h - 1));
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let r0 = self.v[y0 * self.w + x0] * (1.0 - fx) + self.v[y0 * self.w + x1] * fx;
        let r1 = self.v[y1 * self.w + x0] * (1.0 - fx) + self.v[y1 * self.w + x1] * fx;
        r0 * (1.0 - fy) + r1 * fy
    }

    fn dilate(&self, r: usize) -> Plane {
        let (w, h) = (self.w, self.h);
        let mut tmp = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let (a, b) = (x.saturating_sub(r), (x + r + 1).min(w));
                tmp[y * w + x] = self.v[y * w + a..y * w + b].iter().copied().fold(0.0, f32::max);
            }
        }
        let mut out = vec![0.0f32; w * h];
        for y in 0..h {
            let (a, b) = (y.saturating_sub(r), (y + r + 1).min(h));
            for x in 0..w {
                out[y * w + x] = (a..b).map(|yy| tmp[yy * w + x]).fold(0.0, f32::max);
            }
        }
        Plane { w, h, v: out }
    }
}

/// Guided-filter window radius and regulariser at working resolution.
pub const GUIDE_RADIUS: usize = 2;
pub const GUIDE_EPS: f32 = 1e-3;
/// The correction map: a pixel is corrected fully where the working-resolution output differs
/// from its input by `MASK_HI` or more (largest channel), not at all below `MASK_LO`.
pub const MASK_LO: f32 = 0.01;
pub const MASK_HI: f32 = spade_core::align::Gate::CHANGE;

/// The correction map at working resolution: smoothstep of the largest channel change, widened
/// by one pixel so the upsampled map covers the highlight's rim.
fn correction_map(low_in: &Frame, low_out: &Frame) -> Plane {
    let v = low_in
        .data()
        .chunks_exact(3)
        .zip(low_out.data().chunks_exact(3))
        .map(|(a, b)| {
            let d = (0..3).map(|c| (a[c] - b[c]).abs()).fold(0.0, f32::max);
            let t = ((d - MASK_LO) / (MASK_HI - MASK_LO)).clamp(0.0, 1.0);
            t * t * (3.0 - 2.0 * t)
        })
        .collect();
    Plane {
        w: low_in.width(),
        h: low_in.height(),
        v,
    }
    .dilate(1)
}

/// Bring a working-resolution result back to full resolution: the fast guided filter of the
/// working output on the working input, applied to the full-resolution input, blended in by the
/// upsampled correction map. Where the map is zero the result is `full` exactly.
pub fn guided_upsample(full: &Frame, low_in: &Frame, low_out: &Frame) -> Frame {
    let (w, h) = full.dims();
    let (lw, lh) = low_in.dims();
    let mask = correction_map(low_in, low_out);
    if mask.v.iter().all(|&m| m == 0.0) {
        return full.clone();
    }
    let mut coef: Vec<(Plane, Plane)> = Vec::with_capacity(3);
    for c in 0..3 {
        let i = Plane::channel(low_in, c);
        let p = Plane::channel(low_out, c);
        let ip = Plane {
            w: lw,
            h: lh,
            v: i.v.iter().zip(&p.v).map(|(a, b)| a * b).collect(),
        };
        let ii = Plane {
            w: lw,
            h: lh,
            v: i.v.iter().map(|a| a * a).collect(),
        };
        let (mi, mp, mip, mii) = (
            i.box_mean(GUIDE_RADIUS),
            p.box_mean(GUIDE_RADIUS),
            ip.box_mean(GUIDE_RADIUS),
            ii.box_mean(GUIDE_RADIUS),
        );
        let mut a = Plane {
            w: lw,
            h: lh,
            v: vec![0.0; lw * lh],
        };
        let mut b = a.clone();
        for k in 0..lw * lh {
            let var = (mii.v[k] - mi.v[k] * mi.v[k]).max(0.0);
            let cov = mip.v[k] - mi.v[k] * mp.v[k];
            a.v[k] = cov / (var + GUIDE_EPS);
            b.v[k] = mp.v[k] - a.v[k] * mi.v[k];
        }
        coef.push((a.box_mean(GUIDE_RADIUS), b.box_mean(GUIDE_RADIUS)));
    }
    // The mask and the six coefficient planes, interleaved per working pixel, interpolated
    // row by row: vertically once per output row, then horizontally per output pixel.
    const K: usize = 7;
    let mut packed = vec![0.0f32; lw * lh * K];
    for i in 0..lw * lh {
        packed[i * K] = mask.v[i];
        for (c, (a, b)) in coef.iter().enumerate() {
            packed[i * K + 1 + 2 * c] = a.v[i];
            packed[i * K + 2 + 2 * c] = b.v[i];
        }
    }
    let xt = taps(w, lw);
    let yt = taps(h, lh);
    let mut out = full.clone();
    out.data_mut()
        .par_chunks_mut(w * 3)
        .zip(yt.par_iter())
        .for_each(|(row, &(y0, y1, fy))| {
            let (r0, r1) = (&packed[y0 * lw * K..(y0 + 1) * lw * K], &packed[y1 * lw * K..(y1 + 1) * lw * K]);
            // Skip rows whose mask is zero on both working rows.
            if (0..lw).all(|x| r0[x * K] <= 0.0 && r1[x * K] <= 0.0) {
                return;
            }
            let line: Vec<f32> = r0.iter().zip(r1).map(|(a, b)| a + fy * (b - a)).collect();
            for (x, &(x0, x1, fx)) in xt.iter().enumerate() {
                let (p0, p1) = (&line[x0 * K..x0 * K + K], &line[x1 * K..x1 * K + K]);
                let m = p0[0] + fx * (p1[0] - p0[0]);
                if m <= 0.0 {
                    continue;
                }
                let px = &mut row[x * 3..x * 3 + 3];
                for c in 0..3 {
                    let a = p0[1 + 2 * c] + fx * (p1[1 + 2 * c] - p0[1 + 2 * c]);
                    let b = p0[2 + 2 * c] + fx * (p1[2 + 2 * c] - p0[2 + 2 * c]);
                    let q = (a * px[c] + b).clamp(0.0, 1.0);
                    px[c] += m * (q - px[c]);
                }
            }
        });
    out
}

/// Bilinear taps from `n` full-resolution samples onto `ln` working ones (pixel centres aligned,
/// clamped at the edges): per full sample, the two working samples and the weight of the second.
fn taps(n: usize, ln: usize) -> Vec<(usize, usize, f32)> {
    let s = ln as f32 / n as f32;
    (0..n)
        .map(|i| {
            let l = ((i as f32 + 0.5) * s - 0.5).clamp(0.0, (ln - 1) as f32);
            let l0 = l as usize;
            (l0, (l0 + 1).min(ln - 1), l - l0 as f32)
        })
        .collect()
}

/// Bilinear enlargement of a (grey-in-RGB) map to `w` x `h`.
pub fn upsample_bilinear(f: &Frame, w: usize, h: usize) -> Frame {
    if f.dims() == (w, h) {
        return f.clone();
    }
    let planes: Vec<Plane> = (0..3).map(|c| Plane::channel(f, c)).collect();
    let (sx, sy) = (f.width() as f32 / w as f32, f.height() as f32 / h as f32);
    let mut out = Frame::new(w, h);
    for y in 0..h {
        let ly = (y as f32 + 0.5) * sy - 0.5;
        for x in 0..w {
            let lx = (x as f32 + 0.5) * sx - 0.5;
            out.set_pixel(x, y, [planes[0].sample(lx, ly), planes[1].sample(lx, ly), planes[2].sample(lx, ly)]);
        }
    }
    out
}

/// Sparse tiles: tiles with no highlight candidate skip the model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sparse {
    /// A candidate is a pixel whose largest channel reaches this (0-1)...
    pub threshold: f32,
    /// ... and whose grey level stands this far above the mean of its surroundings (a window of
    /// radius `CONTRAST_RADIUS`), or that is saturated (every channel at 0.98 or more): a white
    /// wall is bright but not a highlight.
    pub contrast: f32,
    /// Tile side at working resolution.
    pub tile: usize,
    /// Candidates widened by this many working pixels (the network's reach).
    pub reach: usize,
    /// When no tile can be left out, one call on the whole working frame (if it fits one call)
    /// instead of tiles; off when the user asked for tiles (`--tile`).
    pub whole_when_dense: bool,
}

/// Default candidate level: measured on SPADE-2 and SPADE-mini (docs/realworld.md).
pub const CANDIDATE_THRESHOLD: f32 = 0.5;
pub const CANDIDATE_CONTRAST: f32 = 0.03;
/// The surroundings a candidate must stand out from: a window of this radius (working pixels).
pub const CONTRAST_RADIUS: usize = 24;
pub const SPARSE_TILE: usize = 128;
pub const SPARSE_REACH: usize = 8;

impl Default for Sparse {
    fn default() -> Self {
        Sparse {
            threshold: CANDIDATE_THRESHOLD,
            contrast: CANDIDATE_CONTRAST,
            tile: SPARSE_TILE,
            reach: SPARSE_REACH,
            whole_when_dense: true,
        }
    }
}

/// The candidate map (1 where a pixel of any of `frames` reaches `threshold` in some channel),
/// widened by `reach`, as a summed-area table for constant-time tile queries.
pub struct Candidates {
    w: usize,
    sat: Vec<u32>,
}

impl Candidates {
    pub fn new(frames: &[Frame], sp: &Sparse) -> Candidates {
        let (w, h) = frames[0].dims();
        let reach = sp.reach;
        let mut hit = Plane { w, h, v: vec![0.0; w * h] };
        for f in frames {
            let grey = Plane {
                w,
                h,
                v: f.data().chunks_exact(3).map(|p| (p[0] + p[1] + p[2]) / 3.0).collect(),
            };
            let local = if sp.contrast > 0.0 {
                grey.box_mean(CONTRAST_RADIUS)
            } else {
                grey.clone()
            };
            for (k, (m, p)) in hit.v.iter_mut().zip(f.data().chunks_exact(3)).enumerate() {
                let bright = p[0].max(p[1]).max(p[2]) >= sp.threshold;
                let stands_out = sp.contrast <= 0.0 || grey.v[k] - local.v[k] >= sp.contrast;
                let saturated = p[0].min(p[1]).min(p[2]) >= 0.98;
                if bright && (stands_out || saturated) {
                    *m = 1.0;
                }
            }
        }
        let hit = if reach > 0 { hit.dilate(reach) } else { hit };
        let mut sat = vec![0u32; (w + 1) * (h + 1)];
        for y in 0..h {
            let mut row = 0u32;
            for x in 0..w {
                row += (hit.v[y * w + x] > 0.0) as u32;
                sat[(y + 1) * (w + 1) + x + 1] = sat[y * (w + 1) + x + 1] + row;
            }
        }
        Candidates { w, sat }
    }

    /// Candidate pixels inside `r`.
    pub fn count(&self, r: TileRect) -> u32 {
        let s = |x: usize, y: usize| self.sat[y * (self.w + 1) + x];
        s(r.x0 + r.w, r.y0 + r.h) + s(r.x0, r.y0) - s(r.x0 + r.w, r.y0) - s(r.x0, r.y0 + r.h)
    }
}

/// Tiles the model ran on and tiles it left out, over a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct TileStats {
    pub run: u64,
    pub skipped: u64,
}

/// A method at working resolution with sparse tiles (see the module documentation).
pub struct Working {
    inner: Box<dyn Method>,
    scale: Scale,
    train_side: Option<usize>,
    sparse: Option<Sparse>,
    highlights: bool,
    last_highlight: Vec<Frame>,
    pub stats: TileStats,
    /// The working size of the last call.
    pub last_working: Option<(usize, usize)>,
    /// The frames of the next call whose outputs are used (`Method::set_emit`; `None`: all).
    emit: Option<std::ops::Range<usize>>,
    /// Frames the next call shares with the last one (`Method::carried`), whose working frames
    /// (`low_cache`, the last call's) are kept rather than made again.
    carry: usize,
    low_cache: Vec<Frame>,
    /// The last call reduced its frames and kept them (`low_cache`): carried frames may come as
    /// placeholders.
    kept_reduced: bool,
    /// The surface's colour under the highlights the model dimmed (`crate::recolour`), applied
    /// to its output at working resolution; None: the model's output as it is.
    recolour: Option<crate::recolour::Recolour>,
}

impl Working {
    pub fn new(inner: Box<dyn Method>, scale: Scale, train_side: Option<usize>, sparse: Option<Sparse>) -> Working {
        Working {
            inner,
            scale,
            train_side,
            sparse,
            highlights: false,
            last_highlight: Vec::new(),
            stats: TileStats::default(),
            last_working: None,
            emit: None,
            carry: 0,
            low_cache: Vec::new(),
            kept_reduced: false,
            recolour: None,
        }
    }

    /// Recolour the model's output under the highlights it dimmed (`crate::recolour`).
    pub fn with_recolour(mut self, r: Option<crate::recolour::Recolour>) -> Working {
        self.recolour = r;
        self
    }

    /// One call of the inner method on all of `frames` (a temporal window, or one frame).
    fn process_group(&mut self, frames: &[Frame]) -> Result<Vec<Frame>, MethodError> {
        // The last frame: carried ones may be placeholders (`holds_carried`), never the last.
        let (w, h) = frames[frames.len() - 1].dims();
        let (lw, lh) = working_dims(w, h, self.factor(w, h));
        self.last_working = Some((lw, lh));
        let carry = std::mem::take(&mut self.carry);
        let emit = self.emit.take().unwrap_or(0..frames.len());
        let reuse = carry <= frames.len() && carry <= self.low_cache.len() && self.low_cache.first().is_some_and(|f| f.dims() == (lw, lh));
        // Placeholders only where the reduced copy is kept.
        let kept_here = if reuse && (lw, lh) != (w, h) { carry } else { 0 };
        if let Some(i) = (kept_here..frames.len()).find(|&i| frames[i].dims() != (w, h)) {
            return Err(MethodError::Model(format!(
                "{}: frame {i} of the call is {}x{}, not {w}x{h}, and was not carried over",
                self.inner.id(),
                frames[i].width(),
                frames[i].height()
            )));
        }
        let low: Vec<Frame> = if (lw, lh) == (w, h) {
            frames.to_vec()
        } else {
            let kept = if reuse { carry } else { 0 };
            let mut low: Vec<Frame> = self.low_cache.drain(self.low_cache.len() - kept..).collect();
            low.extend(frames[kept..].iter().map(|f| resize_area(f, lw, lh)));
            low
        };
        // The inner method gets the same hints, for the same frames.
        self.inner.carried(if reuse || (lw, lh) == (w, h) { carry } else { 0 });
        self.inner.set_emit(emit.clone());
        let inner = &mut self.inner;
        // The recolouring reads the model's highlight maps.
        inner.set_highlights(self.highlights || self.recolour.is_some());
        let mut run = |fs: &[Frame]| -> Result<(Vec<Frame>, Vec<Frame>), MethodError> {
            let d = inner.process(fs)?;
            let hl = inner.take_highlight().unwrap_or_default();
            Ok((d, hl))
        };
        let (mut low_out, low_hl) = match self.sparse {
            None => run(&low)?,
            Some(sp) => {
                let cands = Candidates::new(&low, &sp);
                let rects = tile_rects(lw, lh, sp.tile);
                let kept: Vec<&TileRect> = rects.iter().filter(|&&r| cands.count(r) > 0).collect();
                let kept_area: usize = kept.iter().map(|r| r.w * r.h).sum();
                let whole = sp.whole_when_dense && 2 * kept_area >= lw * lh && lw * lh * frames.len() <= MAX_PIXELS_PER_CALL;
                // What actually runs: every tile when the whole frame does.
                let ran = if whole { rects.len() } else { kept.len() };
                self.stats.run += ran as u64;
                self.stats.skipped += (rects.len() - ran) as u64;
                if kept.is_empty() {
                    // Nothing shines: the model is not run; zero highlight maps if asked for.
                    let zeros = if self.highlights {
                        low.iter().map(|_| Frame::new(lw, lh)).collect()
                    } else {
                        Vec::new()
                    };
                    (low.clone(), zeros)
                } else if whole {
                    // Tiles would cover half the frame or more: one call on the whole frame is
                    // faster (measured: benches/working.rs) and has no seams.
                    run(&low)?
                } else {
                    let mut keep = |r: TileRect| cands.count(r) > 0;
                    run_tiled_sparse(&low, Some(sp.tile), Some(&mut keep), &mut run)?
                }
            }
        };
        // Outside the frames whose outputs are used, empty placeholders (nothing brought back).
        let used = |i: usize| emit.contains(&i);
        if let Some(r) = &self.recolour {
            for (i, ((li, lo), m)) in low.iter().zip(low_out.iter_mut()).zip(&low_hl).enumerate() {
                if used(i) && m.dims() == lo.dims() {
                    *lo = r.apply(li, lo, m).0;
                }
            }
        }
        self.last_highlight = if self.highlights && !low_hl.is_empty() {
            low_hl
                .iter()
                .enumerate()
                .map(|(i, m)| if used(i) { upsample_bilinear(m, w, h) } else { Frame::new(0, 0) })
                .collect()
        } else {
            Vec::new()
        };
        if (lw, lh) == (w, h) {
            return Ok(low_out);
        }
        let out = frames
            .iter()
            .zip(&low)
            .zip(&low_out)
            .enumerate()
            .map(|(i, ((full, li), lo))| if used(i) { guided_upsample(full, li, lo) } else { Frame::new(0, 0) })
            .collect();
        self.kept_reduced = self.inner.context() > 0;
        if self.kept_reduced {
            self.low_cache = low;
        }
        Ok(out)
    }

    /// Working size over full size for frames of `w` x `h`.
    pub fn factor(&self, w: usize, h: usize) -> f32 {
        factor_for(self.scale, self.train_side, w, h)
    }
}

impl Method for Working {
    fn kind(&self) -> MethodKind {
        self.inner.kind()
    }
    fn name(&self) -> String {
        self.inner.name()
    }
    fn id(&self) -> String {
        let scale = match self.scale {
            Scale::Auto => "auto".to_string(),
            Scale::Factor(f) => format!("{f}"),
        };
        let sparse = match self.sparse {
            Some(s) => format!("+sparse{}t{}r{}", s.threshold, s.tile, s.reach),
            None => String::new(),
        };
        let recolour = self.recolour.map(|r| format!("+{}", r.id())).unwrap_or_default();
        format!("{}+scale-{scale}{sparse}{recolour}", self.inner.id())
    }
    fn process(&mut self, frames: &[Frame]) -> Result<Vec<Frame>, MethodError> {
        if self.inner.is_temporal() || frames.len() <= 1 {
            return self.process_group(frames);
        }
        // A frame method: each frame's tiles decided on its own candidates.
        let mut out = Vec::with_capacity(frames.len());
        let mut hl = Vec::new();
        for f in frames {
            out.extend(self.process_group(std::slice::from_ref(f))?);
            hl.append(&mut self.last_highlight);
        }
        self.last_highlight = hl;
        Ok(out)
    }
    fn take_highlight(&mut self) -> Option<Vec<Frame>> {
        self.highlights.then(|| std::mem::take(&mut self.last_highlight))
    }
    fn set_highlights(&mut self, on: bool) {
        self.highlights = on;
    }
    fn is_temporal(&self) -> bool {
        self.inner.is_temporal()
    }
    fn set_exact_flow(&mut self, flows: Option<Vec<spade_core::flow::Flow>>) {
        self.inner.set_exact_flow(flows)
    }
    fn context(&self) -> usize {
        self.inner.context()
    }
    fn set_emit(&mut self, range: std::ops::Range<usize>) {
        self.emit = Some(range);
    }
    fn carried(&mut self, n: usize) {
        self.carry = n;
    }
    fn holds_carried(&self) -> bool {
        self.kept_reduced
    }
    fn training_side(&self) -> Option<usize> {
        self.train_side
    }
    fn tile_stats(&self) -> Option<TileStats> {
        self.sparse.map(|_| self.stats)
    }
    fn gate_counts(&self) -> Option<crate::aligned::GateCounts> {
        self.inner.gate_counts()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(w: usize, h: usize) -> Frame {
        let mut f = Frame::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let v = ((x * 3 + y * 5) % 17) as f32 / 40.0 + 0.1;
                f.set_pixel(x, y, [v, v * 0.8, v * 0.5]);
            }
        }
        f
    }

    /// A method that darkens every pixel brighter than 0.7 to 0.3: a stand-in remover whose
    /// result is known exactly.
    struct Clamp;
    impl Method for Clamp {
        fn kind(&self) -> MethodKind {
            MethodKind::Frame
        }
        fn process(&mut self, frames: &[Frame]) -> Result<Vec<Frame>, MethodError> {
            Ok(frames.iter().map(|f| f.map(|v| if v > 0.7 { 0.3 } else { v })).collect())
        }
    }

    struct Count(usize);
    impl Method for Count {
        fn kind(&self) -> MethodKind {
            MethodKind::Frame
        }
        fn process(&mut self, frames: &[Frame]) -> Result<Vec<Frame>, MethodError> {
            self.0 += 1;
            Ok(frames.to_vec())
        }
    }

    #[test]
    fn area_resize_keeps_the_mean_and_flat_frames() {
        let f = ramp(101, 67);
        let r = resize_area(&f, 23, 15);
        assert_eq!(r.dims(), (23, 15));
        let mean = |f: &Frame| f.data().iter().sum::<f32>() / f.data().len() as f32;
        assert!((mean(&f) - mean(&r)).abs() < 2e-3, "{} vs {}", mean(&f), mean(&r));
        let flat = Frame::filled(1920, 1080, [0.25, 0.5, 1.0]);
        let s = resize_area(&flat, 227, 128);
        assert!(
            s.data()
                .chunks_exact(3)
                .all(|p| (p[0] - 0.25).abs() < 1e-5 && (p[2] - 1.0).abs() < 1e-5)
        );
        // Down to one pixel: the mean.
        let one = resize_area(&f, 1, 1);
        assert!(
            (one.pixel(0, 0)[0] - mean(&Frame::from_vec(101, 67, f.data().iter().step_by(3).flat_map(|&v| [v, v, v]).collect()).unwrap()))
                .abs()
                < 1e-3
        );
    }

    #[test]
    fn auto_scale_follows_the_training_side() {
        assert_eq!(working_dims(1920, 1080, auto_factor(1920, 1080, 128)), (228, 128));
        assert_eq!(working_dims(3840, 2160, auto_factor(3840, 2160, 256)), (455, 256));
        // Never enlarged.
        assert_eq!(auto_factor(100, 80, 128), 1.0);
        let md = |k: &str, v: &str| std::collections::HashMap::from([(k.to_string(), v.to_string())]);
        assert_eq!(
            training_side(&md("training_data", "spade-s0-n250-f32-r128-spp16-same-roughness")),
            Some(128)
        );
        assert_eq!(training_side(&md("training_resolution", "256")), Some(256));
        assert_eq!(training_side(&md("training_data", "mixed")), None);
        assert!("0".parse::<Scale>().is_err() && "1.5".parse::<Scale>().is_err());
        assert_eq!("0.5".parse::<Scale>().unwrap(), Scale::Factor(0.5));
    }

    #[test]
    fn outside_the_correction_the_output_is_the_input_bit_for_bit() {
        let mut f = ramp(400, 240);
        // A 40 px highlight.
        for y in 100..140 {
            for x in 200..240 {
                f.set_pixel(x, y, [1.0, 1.0, 1.0]);
            }
        }
        let mut m = Working::new(Box::new(Clamp), Scale::Factor(0.25), None, None);
        let out = m.process(std::slice::from_ref(&f)).unwrap().remove(0);
        assert_eq!(out.dims(), (400, 240));
        // Far from the highlight: untouched.
        for (x, y) in [(10, 10), (399, 239), (100, 120), (300, 50)] {
            assert_eq!(out.pixel(x, y), f.pixel(x, y), "({x}, {y})");
        }
        // Inside it: brought down to the stand-in's 0.3, within the filter's smoothing.
        let c = out.pixel(220, 120);
        assert!(c.iter().all(|&v| (v - 0.3).abs() < 0.05), "{c:?}");
    }

    #[test]
    fn frames_and_tiles_without_candidates_skip_the_method() {
        let dark = ramp(512, 256).map(|v| v * 0.5);
        let mut m = Working::new(Box::new(Count(0)), Scale::Factor(1.0), None, Some(Sparse::default()));
        let out = m.process(std::slice::from_ref(&dark)).unwrap();
        assert!(out[0] == dark, "a frame without candidates must come back exactly");
        assert_eq!(m.stats, TileStats { run: 0, skipped: 15 });
        // One bright pixel: only the tiles that reach it run.
        let mut lit = dark.clone();
        lit.set_pixel(20, 20, [0.9, 0.9, 0.9]);
        let out = m.process(std::slice::from_ref(&lit)).unwrap();
        let worst = out[0].data().iter().zip(lit.data()).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(worst < 1e-6, "identity through tiles moved a pixel by {worst}");
        assert_eq!(m.stats.run, 1);
        // A temporal window: a tile runs when any frame has a candidate in it.
        let mut m = Working::new(Box::new(Count(0)), Scale::Factor(1.0), None, Some(Sparse::default()));
        m.process(&[dark.clone(), lit.clone(), dark.clone()]).unwrap();
        assert_eq!(m.stats.run, 1);
    }

    #[test]
    fn box_mean_matches_the_direct_sum() {
        let f = ramp(37, 23);
        let p = Plane::channel(&f, 1);
        for r in [0, 1, 5, 40] {
            let m = p.box_mean(r);
            for (x, y) in [(0usize, 0usize), (36, 22), (18, 11), (3, 20)] {
                let (x0, x1, y0, y1) = (x.saturating_sub(r), (x + r + 1).min(37), y.saturating_sub(r), (y + r + 1).min(23));
                let mut s = 0.0;
                for yy in y0..y1 {
                    for xx in x0..x1 {
                        s += p.v[yy * 37 + xx];
                    }
                }
                let want = s / ((x1 - x0) * (y1 - y0)) as f32;
                assert!(
                    (m.v[y * 37 + x] - want).abs() < 1e-5,
                    "r={r} ({x},{y}): {} vs {want}",
                    m.v[y * 37 + x]
                );
            }
        }
    }

    #[test]
    fn stiff_cases_flat_saturated_and_one_pixel() {
        // A saturated frame: zero variance everywhere; the filter must stay finite.
        let white = Frame::filled(300, 200, [1.0, 1.0, 1.0]);
        let mut m = Working::new(Box::new(Clamp), Scale::Factor(0.1), None, None);
        let out = m.process(std::slice::from_ref(&white)).unwrap().remove(0);
        assert!(out.data().iter().all(|v| v.is_finite() && (v - 0.3).abs() < 1e-4));
        // A 1x1 frame at a tiny factor stays 1x1.
        let one = Frame::filled(1, 1, [0.9, 0.2, 0.2]);
        let out = m.process(std::slice::from_ref(&one)).unwrap().remove(0);
        assert_eq!(out.dims(), (1, 1));
        // Black: nothing to correct, the input comes back.
        let black = Frame::new(64, 48);
        assert_eq!(m.process(std::slice::from_ref(&black)).unwrap()[0], black);
    }
}
