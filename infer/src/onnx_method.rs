//! Trained models as methods: reflect padding to the model's stride, optional overlapping tiles
//! for frames too large for one pass, frame batches or temporal windows through ONNX Runtime.

use crate::methods::{Method, MethodError, MethodKind};
use crate::model::OnnxModel;
use spade_core::Frame;

/// The embedded default models (compiled in from models/ when present at build time).
pub mod embedded {
    include!(concat!(env!("OUT_DIR"), "/embedded.rs"));
}

/// Reflect index `i` (may be out of range) into [0, n).
fn reflect(i: isize, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let period = 2 * (n as isize - 1);
    let m = i.rem_euclid(period);
    (if m < n as isize { m } else { period - m }) as usize
}

/// Pad to `(w, h)` by reflection (bottom and right).
pub fn pad_reflect(f: &Frame, w: usize, h: usize) -> Frame {
    if f.dims() == (w, h) {
        return f.clone();
    }
    let mut out = Frame::new(w, h);
    for y in 0..h {
        let sy = reflect(y as isize, f.height());
        for x in 0..w {
            out.set_pixel(x, y, f.pixel(reflect(x as isize, f.width()), sy));
        }
    }
    out
}

pub fn crop(f: &Frame, x0: usize, y0: usize, w: usize, h: usize) -> Frame {
    assert!(x0 + w <= f.width() && y0 + h <= f.height(), "crop outside the frame");
    let mut data = Vec::with_capacity(w * h * 3);
    for y in y0..y0 + h {
        let row = (y * f.width() + x0) * 3;
        data.extend_from_slice(&f.data()[row..row + w * 3]);
    }
    Frame::from_vec(w, h, data).expect("crop size")
}

/// Tile origins along one axis: tiles of `t` with at least `ov` overlap covering `n`.
fn origins(n: usize, t: usize, ov: usize) -> Vec<usize> {
    if n <= t {
        return vec![0];
    }
    let step = t - ov;
    let mut v: Vec<usize> = (0..).map(|k| k * step).take_while(|&o| o + t < n).collect();
    v.push(n - t);
    v.dedup();
    v
}

/// Feathering weight of position `i` in a tile of size `t` with overlap `ov` (never zero).
fn ramp(i: usize, t: usize, ov: usize) -> f32 {
    let r = (ov + 1) as f32;
    (((i + 1) as f32 / r).min((t - i) as f32 / r)).min(1.0)
}

pub type Processed = (Vec<Frame>, Vec<Frame>);

/// Run `f` on overlapping `tile` x `tile` crops of same-size `frames` (or on whole frames when
/// they fit), blending overlaps with feathered weights normalised to 1, so an identity `f`
/// reassembles the input exactly (up to float rounding).
pub fn run_tiled(
    frames: &[Frame],
    tile: Option<usize>,
    f: &mut dyn FnMut(&[Frame]) -> Result<Processed, MethodError>,
) -> Result<Processed, MethodError> {
    run_tiled_sparse(frames, tile, None, f)
}

/// The tiles [`run_tiled_sparse`] cuts a `w` x `h` frame into for tiles of `t` (one when it fits).
pub fn tile_rects(w: usize, h: usize, t: usize) -> Vec<TileRect> {
    if w <= t && h <= t {
        return vec![TileRect { x0: 0, y0: 0, w, h }];
    }
    let ov = (t / 8).max(4).min(t / 2);
    let (tw, th) = (t.min(w), t.min(h));
    let (xs, ys) = (origins(w, tw, ov), origins(h, th, ov));
    ys.iter()
        .flat_map(|&y0| xs.iter().map(move |&x0| TileRect { x0, y0, w: tw, h: th }))
        .collect()
}

/// A tile's place in the frame: origin and size, in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TileRect {
    pub x0: usize,
    pub y0: usize,
    pub w: usize,
    pub h: usize,
}

/// [`run_tiled`] that leaves out tiles: where `keep` says no, `f` is not called and the tile's
/// output is its input (its highlight map zero). With `keep` and no tiling the whole frame is one
/// tile.
pub fn run_tiled_sparse(
    frames: &[Frame],
    tile: Option<usize>,
    keep: Option<&mut dyn FnMut(TileRect) -> bool>,
    f: &mut dyn FnMut(&[Frame]) -> Result<Processed, MethodError>,
) -> Result<Processed, MethodError> {
    let (w, h) = frames[0].dims();
    let mut keep = keep;
    let t = match tile {
        Some(t) if w > t || h > t => t,
        _ => {
            let whole = TileRect { x0: 0, y0: 0, w, h };
            let kept = keep.as_mut().is_none_or(|k| k(whole));
            return if kept { f(frames) } else { Ok(passed_through(frames)) };
        }
    };
    let ov = (t / 8).max(4).min(t / 2);
    let (xs, ys) = (origins(w, t.min(w), ov), origins(h, t.min(h), ov));
    let (tw, th) = (t.min(w), t.min(h));
    // Which tiles run, decided up front: when none does the frames come back exactly.
    let decisions: Vec<bool> = ys
        .iter()
        .flat_map(|&y0| xs.iter().map(move |&x0| TileRect { x0, y0, w: tw, h: th }))
        .map(|r| keep.as_mut().is_none_or(|k| k(r)))
        .collect();
    if !decisions.iter().any(|&d| d) {
        return Ok(passed_through(frames));
    }
    let mut decision = decisions.into_iter();
    let n = frames.len();
    let mut acc_d = vec![vec![0.0f32; w * h * 3]; n];
    let mut acc_h = vec![vec![0.0f32; w * h * 3]; n];
    let mut wsum = vec![0.0f32; w * h];
    let mut with_h = true;
    for &y0 in &ys {
        for &x0 in &xs {
            if crate::interrupt::requested() {
                return Err(MethodError::Interrupted);
            }
            let crops: Vec<Frame> = frames.iter().map(|fr| crop(fr, x0, y0, tw, th)).collect();
            let kept = decision.next().unwrap_or(true);
            let (d, hl) = if kept {
                let (d, hl) = f(&crops)?;
                // No highlight maps when the method was told to skip them.
                with_h = !hl.is_empty();
                (d, hl)
            } else {
                let (d, hl) = passed_through(&crops);
                (d, if with_h { hl } else { Vec::new() })
            };
            if with_h && hl.is_empty() {
                // An earlier skipped tile assumed maps; this method makes none.
                with_h = false;
            }
            for y in 0..th {
                for x in 0..tw {
                    let wt = ramp(x, tw, ov) * ramp(y, th, ov);
                    let p = (y0 + y) * w + x0 + x;
                    wsum[p] += wt;
                    for k in 0..n {
                        let a = d[k].pixel(x, y);
                        for c in 0..3 {
                            acc_d[k][p * 3 + c] += wt * a[c];
                        }
                        if with_h {
                            let b = hl[k].pixel(x, y);
                            for c in 0..3 {
                                acc_h[k][p * 3 + c] += wt * b[c];
                            }
                        }
                    }
                }
            }
        }
    }
    let finish = |acc: Vec<Vec<f32>>| -> Vec<Frame> {
        acc.into_iter()
            .map(|mut v| {
                for (i, s) in v.iter_mut().enumerate() {
                    *s /= wsum[i / 3];
                }
                Frame::from_vec(w, h, v).expect("tile sizes")
            })
            .collect()
    };
    let hl = if with_h { finish(acc_h) } else { Vec::new() };
    Ok((finish(acc_d), hl))
}

/// Frames passed through untouched, with zero highlight maps.
fn passed_through(frames: &[Frame]) -> Processed {
    let zeros = frames.iter().map(|f| Frame::new(f.width(), f.height())).collect();
    (frames.to_vec(), zeros)
}

/// Pixels one ONNX call may hold (frames x height x width). Measured on this model family: a
/// temporal window of 8 frames at 1920x1080 (17M pixels) exhausted 24 GB; 4M pixels stays near 6 GB.
pub const MAX_PIXELS_PER_CALL: usize = 4_000_000;

pub struct OnnxMethod {
    kind: MethodKind,
    id: String,
    model: OnnxModel,
    tile: Option<usize>,
    /// Frames per ONNX call for the frame model.
    batch: usize,
    last_highlight: Vec<Frame>,
    /// Build highlight maps (the CLI turns this off unless --mask-out).
    highlights: bool,
    label: Option<String>,
}

impl OnnxMethod {
    pub fn set_label(&mut self, label: &str) {
        self.label = Some(label.to_string());
    }

    pub fn new(model: OnnxModel, kind: MethodKind, id: String, tile: Option<usize>) -> Result<OnnxMethod, MethodError> {
        let want_temporal = kind == MethodKind::Temporal;
        if model.names != crate::model::Names::REMOVER {
            return Err(MethodError::Model(format!(
                "{id}: is the aligned temporal model's fusion stage (input `candidates`), not a highlight remover"
            )));
        }
        if model.temporal != want_temporal {
            return Err(MethodError::Model(format!(
                "{id}: is a {} model but --method {} needs a {} model",
                if model.temporal { "temporal" } else { "frame" },
                kind.name(),
                if want_temporal {
                    "temporal ([N,T,3,H,W])"
                } else {
                    "frame ([N,3,H,W])"
                }
            )));
        }
        if let Some(t) = tile
            && (t < 16 || t % model.stride.max(1) != 0)
        {
            return Err(MethodError::Model(format!(
                "--tile {t}: must be at least 16 and a multiple of the model's stride {}",
                model.stride
            )));
        }
        Ok(OnnxMethod {
            kind,
            id,
            model,
            tile,
            // One frame per call: measured faster here than batches of 4 or 2 (256x256, 2 threads:
            // 60-61 vs 66-73 ms per frame inside the model; docs/performance.md).
            batch: 1,
            last_highlight: Vec::new(),
            highlights: true,
            label: None,
        })
    }

    fn run_padded(&mut self, frames: &[Frame]) -> Result<Processed, MethodError> {
        let (w, h) = frames[0].dims();
        let s = self.model.stride.max(1);
        let (pw, ph) = (w.div_ceil(s) * s, h.div_ceil(s) * s);
        // Frames already a multiple of the stride are used as they are, not copied.
        let padded: Vec<std::borrow::Cow<Frame>> = frames
            .iter()
            .map(|f| {
                if f.dims() == (pw, ph) {
                    std::borrow::Cow::Borrowed(f)
                } else {
                    std::borrow::Cow::Owned(pad_reflect(f, pw, ph))
                }
            })
            .collect();
        let mut diffuse = Vec::with_capacity(frames.len());
        let mut highlight = Vec::with_capacity(frames.len());
        let chunks: Vec<&[std::borrow::Cow<Frame>]> = if self.model.temporal {
            vec![&padded[..]]
        } else {
            padded.chunks(self.batch).collect()
        };
        for chunk in chunks {
            let n = chunk.len();
            let mut data = Vec::with_capacity(n * 3 * pw * ph);
            for f in chunk {
                f.write_planar(&mut data);
            }
            let shape: Vec<i64> = if self.model.temporal {
                vec![1, n as i64, 3, ph as i64, pw as i64]
            } else {
                vec![n as i64, 3, ph as i64, pw as i64]
            };
            let out = self.model.run(&shape, &data).map_err(|e| MethodError::Model(e.to_string()))?;
            let plane = pw * ph;
            for k in 0..n {
                let d = Frame::from_planar(pw, ph, &out.diffuse[k * 3 * plane..(k + 1) * 3 * plane])
                    .map_err(|e| MethodError::Model(e.to_string()))?;
                diffuse.push(if (pw, ph) == (w, h) { d } else { crop(&d, 0, 0, w, h) });
                if self.highlights {
                    let hp = &out.highlight[k * plane..(k + 1) * plane];
                    let hrgb: Vec<f32> = hp.iter().flat_map(|&v| [v, v, v]).collect();
                    let hf = Frame::from_vec(pw, ph, hrgb).map_err(|e| MethodError::Model(e.to_string()))?;
                    highlight.push(if (pw, ph) == (w, h) { hf } else { crop(&hf, 0, 0, w, h) });
                }
            }
        }
        Ok((diffuse, highlight))
    }
}

impl Method for OnnxMethod {
    fn kind(&self) -> MethodKind {
        self.kind
    }
    fn id(&self) -> String {
        self.id.clone()
    }
    fn name(&self) -> String {
        self.label.clone().unwrap_or_else(|| self.kind.name().to_string())
    }
    fn process(&mut self, frames: &[Frame]) -> Result<Vec<Frame>, MethodError> {
        let tile = self.tile;
        let (d, h) = run_tiled(frames, tile, &mut |fs| self.run_padded(fs))?;
        self.last_highlight = h;
        Ok(d)
    }
    fn take_highlight(&mut self) -> Option<Vec<Frame>> {
        self.highlights.then(|| std::mem::take(&mut self.last_highlight))
    }
    fn set_highlights(&mut self, on: bool) {
        self.highlights = on;
    }
    fn is_temporal(&self) -> bool {
        self.model.temporal
    }
    fn training_side(&self) -> Option<usize> {
        crate::working::training_side(&self.model.metadata)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn textured(w: usize, h: usize) -> Frame {
        let mut f = Frame::new(w, h);
        for (i, v) in f.data_mut().iter_mut().enumerate() {
            *v = ((i * 7919) % 256) as f32 / 255.0;
        }
        f
    }

    #[test]
    fn reflect_padding_mirrors_without_repeating_the_edge() {
        assert_eq!((0..7).map(|i| reflect(i, 4)).collect::<Vec<_>>(), vec![0, 1, 2, 3, 2, 1, 0]);
        assert_eq!(reflect(-1, 4), 1);
        assert_eq!(reflect(5, 1), 0);
        let f = textured(5, 3);
        let p = pad_reflect(&f, 8, 4);
        assert_eq!(p.pixel(5, 0), f.pixel(3, 0));
        assert_eq!(p.pixel(0, 3), f.pixel(0, 1));
        assert_eq!(crop(&p, 0, 0, 5, 3), f);
    }

    #[test]
    fn tiles_reassemble_exactly_for_an_identity_model() {
        let frames = vec![textured(150, 97), textured(150, 97)];
        let mut calls = 0;
        let (d, h) = run_tiled(&frames, Some(48), &mut |fs| {
            calls += 1;
            assert!(fs[0].width() <= 48 && fs[0].height() <= 48);
            Ok((fs.to_vec(), fs.to_vec()))
        })
        .unwrap();
        assert!(calls > 4, "{calls} tiles");
        for (a, b) in d.iter().zip(&frames) {
            let worst = a.data().iter().zip(b.data()).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
            assert!(worst < 1e-6, "worst difference {worst}");
            assert!(a.to_rgb8() == b.to_rgb8(), "8-bit output differs from the input");
        }
        assert_eq!(h.len(), 2);
        assert_eq!(origins(150, 48, 6), vec![0, 42, 84, 102]);
    }
}
