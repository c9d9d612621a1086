//! How much of the diffuse colour under a highlight is visible in the neighbouring frames? An
//! ORACLE bound, not a method: it uses the dataset's exact flow (from Blender's Vector pass),
//! which a user's video does not have.
//!
//! For each frame t and pixel, the same surface point is followed through frames t-K..t+K by
//! chaining the exact flow (dropping a frame where the forward/backward round trip says the point
//! is hidden), and the frame's value there is replaced by the per-channel median (or minimum) of
//! the point's observations. A diffuse surface under fixed lights looks the same from every view
//! while a highlight moves over it, so the median of aligned views removes a highlight that covers
//! the point in fewer than half of them: the classical multi-view route to the diffuse layer. The
//! same without the flow (each pixel's own history) shows what a network that does not align
//! frames can get from time.
//!
//! Writes spade-report results (`RESULTS/DATASET_ID/LABEL.jsonl`, scored by the same
//! SequenceScorer as `spade-report eval`), so `spade-report --results RESULTS` tables the bound:
//!   cargo run --release -p spade-metrics --example multiview_oracle -- DATA SPLIT RESULTS [K [ONLY]]
//! (K frames each side, default 3; ONLY: run the labels containing it). `--check-flow SEQ_DIR`
//! prints how well the exact flow aligns consecutive targets (over the frame and the object).
//! Labels: multiview-median-oracle, multiview-min-oracle, multiview-min-gated-oracle (aligned);
//! pixel-median, pixel-min-gated (not aligned). "Gated": the pooled value only where it is darker
//! than the frame by more than luminance 0.1, the frame elsewhere.

use spade_core::Frame;
use spade_core::dataset::{Manifest, Split};
use spade_core::flow::Flow;
use spade_core::folder::ImageFolder;
use spade_metrics::SsimKind;
use spade_metrics::records::{FrameRecord, Record, SequenceRecord, results_file};
use spade_metrics::score::SequenceScorer;
use std::io::Write;
use std::path::Path;

/// What is pooled: the input frames, or the shipped frame model's outputs.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Source {
    Input,
    FrameModel,
    /// The target itself: what aligning and pooling costs on frames with nothing to remove.
    Target,
}

/// Where the pooled value replaces the frame's.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Gate {
    /// Everywhere on the object.
    All,
    /// Where it is darker than the frame by more than this luminance.
    Darker(f32),
    /// Where the input frame is a highlight by the highlight-error metric's rule (gray > 0.8),
    /// grown by 2 pixels: a rule a user's video allows.
    InputHighlight,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Pool {
    Median,
    Min,
    Mean,
}

fn bilinear<const N: usize>(w: usize, h: usize, x: f32, y: f32, get: impl Fn(usize, usize) -> [f32; N]) -> [f32; N] {
    let x0 = (x.floor() as isize).clamp(0, w as isize - 1) as usize;
    let y0 = (y.floor() as isize).clamp(0, h as isize - 1) as usize;
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = ((x - x0 as f32).clamp(0.0, 1.0), (y - y0 as f32).clamp(0.0, 1.0));
    let (a, b, c, d) = (get(x0, y0), get(x1, y0), get(x0, y1), get(x1, y1));
    std::array::from_fn(|k| (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + d[k] * fx) * fy)
}

/// Where the point at (x, y) of frame `t` is in frame `t + step` (step = +-1), if it is visible
/// there: the flow out of t, then the round trip back with the other frame's opposite flow (the
/// occlusion test of the warping error).
fn follow(flows: &[Flow], t: usize, step: isize, x: f32, y: f32) -> Option<(f32, f32)> {
    let (w, h) = (flows[t].width, flows[t].height);
    let (out, back) = if step > 0 { (2, 0) } else { (0, 2) };
    let f = bilinear(w, h, x, y, |a, b| {
        let p = flows[t].at(a, b);
        [p[out], p[out + 1]]
    });
    let (qx, qy) = (x + f[0], y + f[1]);
    if qx < 0.0 || qy < 0.0 || qx > (w - 1) as f32 || qy > (h - 1) as f32 {
        return None;
    }
    let n = (t as isize + step) as usize;
    let g = bilinear(w, h, qx, qy, |a, b| {
        let p = flows[n].at(a, b);
        [p[back], p[back + 1]]
    });
    let rt = (f[0] + g[0]).powi(2) + (f[1] + g[1]).powi(2);
    (rt < 0.01 * (f[0] * f[0] + f[1] * f[1] + g[0] * g[0] + g[1] * g[1]) + 0.5).then_some((qx, qy))
}

/// Frame t re-estimated from the observations of each pixel's surface point in frames t-k..t+k
/// (`flows`: the exact flow, or None to take each pixel's own history).
/// Only the object's pixels (`mask`, also from the dataset) are pooled: the Vector pass gives the
/// background no motion, though it changes as the camera turns; the background stays frame t's.
fn pooled(frames: &[Frame], flows: Option<&[Flow]>, mask: Option<&Frame>, t: usize, k: usize, pool: Pool) -> Frame {
    let (w, h) = frames[t].dims();
    let mut out = frames[t].clone();
    let mut obs: Vec<[f32; 3]> = Vec::with_capacity(2 * k + 1);
    for y in 0..h {
        for x in 0..w {
            if mask.is_some_and(|m| m.pixel(x, y)[0] <= 0.5) {
                continue;
            }
            obs.clear();
            obs.push(frames[t].pixel(x, y));
            for step in [-1isize, 1] {
                let (mut px, mut py, mut cur) = (x as f32, y as f32, t as isize);
                for _ in 0..k {
                    let next = cur + step;
                    if next < 0 || next >= frames.len() as isize {
                        break;
                    }
                    if let Some(fl) = flows {
                        match follow(fl, cur as usize, step, px, py) {
                            Some((qx, qy)) => (px, py) = (qx, qy),
                            None => break,
                        }
                    }
                    cur = next;
                    let f = &frames[cur as usize];
                    obs.push(bilinear(w, h, px, py, |a, b| f.pixel(a, b)));
                }
            }
            let v: [f32; 3] = std::array::from_fn(|c| {
                let mut vals: Vec<f32> = obs.iter().map(|o| o[c]).collect();
                vals.sort_by(f32::total_cmp);
                match pool {
                    Pool::Min => vals[0],
                    // The lower median for an even count: a highlight is the bright outlier.
                    Pool::Median => vals[(vals.len() - 1) / 2],
                    Pool::Mean => vals.iter().sum::<f32>() / vals.len() as f32,
                }
            });
            out.set_pixel(x, y, v);
        }
    }
    out
}

/// The pooled estimate only where it is darker than the frame by more than `threshold` in
/// luminance, the frame elsewhere: what a highlight remover would take from it.
fn gated(frame: &Frame, pooled: &Frame, threshold: f32) -> Frame {
    let lum = |p: [f32; 3]| 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2];
    let (w, h) = frame.dims();
    let mut out = frame.clone();
    for y in 0..h {
        for x in 0..w {
            let (f, p) = (frame.pixel(x, y), pooled.pixel(x, y));
            if lum(f) - lum(p) > threshold {
                out.set_pixel(x, y, p);
            }
        }
    }
    out
}

/// The pooled estimate where the input is a highlight (gray > 0.8, grown by 2 pixels), the
/// frame elsewhere.
fn in_highlights(input: &Frame, frame: &Frame, pooled: &Frame) -> Frame {
    let (w, h) = input.dims();
    let bright: Vec<bool> = input.data().chunks_exact(3).map(|p| (p[0] + p[1] + p[2]) / 3.0 > 0.8).collect();
    let mut out = frame.clone();
    for y in 0..h {
        for x in 0..w {
            let near = (y.saturating_sub(2)..(y + 3).min(h)).any(|yy| (x.saturating_sub(2)..(x + 3).min(w)).any(|xx| bright[yy * w + xx]));
            if near {
                out.set_pixel(x, y, pooled.pixel(x, y));
            }
        }
    }
    out
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("--check-flow") {
        let dir = Path::new(&args[1]);
        let g = ImageFolder::open(dir.join("diffuse"))?;
        let fl = ImageFolder::open(dir.join("flow"))?;
        let flows: Vec<Flow> = fl.files().iter().map(Flow::read).collect::<Result<_, _>>()?;
        let masks = ImageFolder::open(dir.join("mask"))?;
        for t in 1..4 {
            let (a, b) = (g.read(t - 1)?, g.read(t)?);
            let m = masks.read(t)?;
            let (mut ai, mut ui, mut ni) = (0.0, 0.0, 0);
            let (w, h) = b.dims();
            let (mut al, mut un, mut n, mut vis) = (0.0, 0.0, 0, 0);
            for y in 0..h {
                for x in 0..w {
                    let p = b.pixel(x, y);
                    un += (0..3).map(|c| (p[c] - a.pixel(x, y)[c]).abs()).sum::<f32>();
                    n += 1;
                    if let Some((qx, qy)) = follow(&flows, t, -1, x as f32, y as f32) {
                        let q = bilinear(w, h, qx, qy, |i, j| a.pixel(i, j));
                        al += (0..3).map(|c| (p[c] - q[c]).abs()).sum::<f32>();
                        vis += 1;
                        if m.pixel(x, y)[0] > 0.5 {
                            ai += (0..3).map(|c| (p[c] - q[c]).abs()).sum::<f32>();
                            ui += (0..3).map(|c| (p[c] - a.pixel(x, y)[c]).abs()).sum::<f32>();
                            ni += 1;
                        }
                    }
                }
            }
            let mx = flows[t].data.iter().map(|d| d[0].abs().max(d[1].abs())).fold(0.0f32, f32::max);
            println!(
                "  object ({ni} px): unaligned {:.5} aligned {:.5}",
                ui / ni.max(1) as f32,
                ai / ni.max(1) as f32
            );
            println!(
                "t {t}: unaligned {:.5} aligned {:.5} visible {vis}/{n} max |backward| {mx:.2}",
                un / n as f32,
                al / vis.max(1) as f32
            );
        }
        return Ok(());
    }
    if args.len() < 3 {
        anyhow::bail!("usage: multiview_oracle DATA SPLIT RESULTS [K (frames each side, default 3)]");
    }
    let (data, results) = (Path::new(&args[0]), Path::new(&args[2]));
    let split: Split = args[1].parse().map_err(|e| anyhow::anyhow!("{}: {e}", args[1]))?;
    let k: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(3);
    let manifest = Manifest::load(data)?;
    // (label, pooled frames, aligned by the exact flow, pool, gate threshold)
    let variants = [
        ("multiview-median-oracle", Source::Input, true, Pool::Median, Gate::All),
        ("multiview-min-oracle", Source::Input, true, Pool::Min, Gate::All),
        ("multiview-min-gated-oracle", Source::Input, true, Pool::Min, Gate::Darker(0.1)),
        ("pixel-median", Source::Input, false, Pool::Median, Gate::All),
        ("pixel-min-gated", Source::Input, false, Pool::Min, Gate::Darker(0.1)),
        ("frame+multiview-mean-oracle", Source::FrameModel, true, Pool::Mean, Gate::All),
        ("frame+multiview-median-oracle", Source::FrameModel, true, Pool::Median, Gate::All),
        (
            "frame+multiview-min-gated-oracle",
            Source::FrameModel,
            true,
            Pool::Min,
            Gate::Darker(0.05),
        ),
        ("frame+pixel-mean", Source::FrameModel, false, Pool::Mean, Gate::All),
        (
            "frame+multiview-mean-in-highlights-oracle",
            Source::FrameModel,
            true,
            Pool::Mean,
            Gate::InputHighlight,
        ),
        (
            "frame+multiview-median-in-highlights-oracle",
            Source::FrameModel,
            true,
            Pool::Median,
            Gate::InputHighlight,
        ),
        ("target+multiview-mean-oracle", Source::Target, true, Pool::Mean, Gate::All),
    ];
    // An optional fifth argument keeps only the labels that contain it.
    let only = args.get(4).cloned().unwrap_or_default();
    let variants: Vec<_> = variants.into_iter().filter(|v| v.0.contains(only.as_str())).collect();
    for &(label, ..) in &variants {
        let f = results_file(results, &manifest.dataset_id, label);
        anyhow::ensure!(!f.exists(), "{}: exists; move it away to rerun", f.display());
    }
    std::fs::create_dir_all(results.join(&manifest.dataset_id))?;
    // The shipped frame model (embedded in spade-infer), one frame at a time as spade-infer runs it.
    let mut model = spade_infer::methods::open_method(spade_infer::methods::MethodKind::Frame)?;
    for seq in manifest.split(split) {
        let dir = data.join(&seq.path);
        let read = |sub: &str| -> anyhow::Result<Vec<Frame>> {
            let folder = ImageFolder::open(dir.join(sub))?;
            (0..folder.len()).map(|i| Ok(folder.read(i)?)).collect()
        };
        let (inputs, targets) = (read("specular")?, read("diffuse")?);
        let masks = read("mask").map_err(|e| anyhow::anyhow!("{}: the oracle needs the object masks: {e}", dir.display()))?;
        let flow_dir = ImageFolder::open(dir.join("flow"))
            .map_err(|e| anyhow::anyhow!("{}: the oracle needs the exact flow (render with --flow): {e}", dir.display()))?;
        let flows: Vec<Flow> = flow_dir.files().iter().map(Flow::read).collect::<Result<_, _>>()?;
        anyhow::ensure!(
            flows.len() == inputs.len() && targets.len() == inputs.len() && masks.len() == inputs.len(),
            "{}: frame counts differ",
            dir.display()
        );
        let started = std::time::Instant::now();
        let mut cleaned = Vec::with_capacity(inputs.len());
        if variants.iter().any(|v| v.1 == Source::FrameModel) {
            for f in &inputs {
                cleaned.extend(model.process(std::slice::from_ref(f))?);
            }
        }
        let model_ms = started.elapsed().as_secs_f64() * 1e3 / inputs.len() as f64;
        for &(label, source, aligned, pool, gate) in &variants {
            let started = std::time::Instant::now();
            let frames = match source {
                Source::Input => &inputs,
                Source::FrameModel => &cleaned,
                Source::Target => &targets,
            };
            let outs: Vec<Frame> = (0..inputs.len())
                .map(|t| {
                    let p = pooled(frames, aligned.then_some(&flows[..]), Some(&masks[t]), t, k, pool);
                    match gate {
                        Gate::All => p,
                        Gate::Darker(th) => gated(&frames[t], &p, th),
                        Gate::InputHighlight => in_highlights(&inputs[t], &frames[t], &p),
                    }
                })
                .collect();
            let mut ms = started.elapsed().as_secs_f64() * 1e3 / inputs.len() as f64;
            if source == Source::FrameModel {
                ms += model_ms;
            }
            let mut scorer = SequenceScorer::new(SsimKind::Uniform7);
            let mut block = String::new();
            for (t, out) in outs.into_iter().enumerate() {
                let score = scorer
                    .push(out, targets[t].clone(), Some(&inputs[t]), Some(flows[t].clone()))?
                    .clone();
                let r = Record::Frame(FrameRecord {
                    sequence: seq.id.clone(),
                    score,
                    ms,
                });
                block += &(serde_json::to_string(&r)? + "\n");
            }
            let s = scorer.finish();
            let method_id = format!("oracle:{label}:k{k}:{}", model.id());
            let rec = Record::Sequence(SequenceRecord::new(&manifest.dataset_id, (label, &method_id), seq, &s, ms));
            block += &(serde_json::to_string(&rec)? + "\n");
            let path = results_file(results, &manifest.dataset_id, label);
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)?
                .write_all(block.as_bytes())?;
        }
        eprintln!("multiview_oracle: {} done", seq.id);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A static textured surface with a bright spot that moves one pixel a frame, no camera motion
    /// (zero flow): the median of each pixel's 7 observations is the surface, the minimum too.
    #[test]
    fn the_median_of_aligned_views_removes_a_moving_highlight() {
        let (w, h) = (16, 8);
        let surface = |x: usize, y: usize| [0.2 + 0.03 * x as f32, 0.1 + 0.05 * y as f32, 0.3];
        let frames: Vec<Frame> = (0..7)
            .map(|t| {
                let mut f = Frame::new(w, h);
                for y in 0..h {
                    for x in 0..w {
                        let s = surface(x, y);
                        let spot = if x == 4 + t && y == 3 { 0.5 } else { 0.0 };
                        f.set_pixel(x, y, [s[0] + spot, s[1] + spot, s[2] + spot]);
                    }
                }
                f
            })
            .collect();
        let flows = vec![Flow::zeros(w, h); 7];
        for pool in [Pool::Median, Pool::Min] {
            let out = pooled(&frames, Some(&flows), None, 3, 3, pool);
            for y in 0..h {
                for x in 0..w {
                    let (o, s) = (out.pixel(x, y), surface(x, y));
                    assert!((0..3).all(|c| (o[c] - s[c]).abs() < 1e-6), "{pool:?} ({x}, {y}): {o:?} vs {s:?}");
                }
            }
        }
        // A camera pan of one pixel a frame (the surface moves with it): with the flow the views
        // line up again; each pixel's own history (no flow) mixes different surface points.
        let panned: Vec<Frame> = (0..7)
            .map(|t| {
                let mut f = Frame::new(w, h);
                for y in 0..h {
                    for x in 0..w {
                        f.set_pixel(x, y, surface((x + t).min(w - 1), y));
                    }
                }
                f
            })
            .collect();
        let mut pan = Flow::zeros(w, h);
        for p in pan.data.iter_mut() {
            *p = [1.0, 0.0, -1.0, 0.0];
        }
        let pans = vec![pan; 7];
        let aligned = pooled(&panned, Some(&pans), None, 3, 3, Pool::Median);
        let unaligned = pooled(&panned, None, None, 3, 3, Pool::Median);
        let err = |f: &Frame| {
            (4..10)
                .map(|x| (f.pixel(x, 2)[0] - panned[3].pixel(x, 2)[0]).abs())
                .fold(0.0f32, f32::max)
        };
        assert!(err(&aligned) < 1e-5, "{}", err(&aligned));
        assert!(
            unaligned.pixel(6, 2)[0] == panned[3].pixel(6, 2)[0],
            "median of a ramp is its middle"
        );
        // On this ramp the unaligned median happens to be right; the unaligned minimum takes the
        // darkest neighbouring point: the texture shifts.
        assert!(pooled(&panned, None, None, 3, 3, Pool::Min).pixel(6, 2)[0] < panned[3].pixel(6, 2)[0] - 0.05);
    }
}
