//! Training the learned flow refinement (`net::FlowRefine`), the aligned model's flow estimator.
//!
//! For every pair of frames t -> j = t + o (0 < |o| <= `max_offset`) of a dataset with exact flow:
//! the initial flow (`spade_core::align::initial_flow`: pyramidal Lucas-Kanade on the input's
//! luma, glare included, cached in DATA/cache/flow-init/SEQ-rR.bin), the network's input built by
//! `align::refine_input` exactly as at inference, and the target: the dataset's exact flow
//! composed from t to j (`align::chain`), scored only where it can be trusted
//! (`align::exact_valid`: Blender wrote a vector, forward-backward consistent). The loss is a
//! robust end-point error there ([`robust_epe`]). The network never sees the exact flow at inference.

use crate::fit::{save_vs, write_json};
use crate::fuse::{Link, exact_links, link_pairs, offsets, read_links, read_rgb, write_links};
use crate::model::FlowModel;
use anyhow::Context;
use serde::{Deserialize, Serialize};
use spade_core::align::{self, Field};
use spade_core::dataset::{Manifest, Split};
use std::path::{Path, PathBuf};
use std::time::Instant;
use tch::{Device, Kind, Tensor, nn, nn::OptimizerConfig};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FlowFitConfig {
    pub width: i64,
    pub data: PathBuf,
    #[serde(default)]
    pub mix: Vec<PathBuf>,
    /// Pairs up to this many frames apart (the fusion stage's radius).
    pub max_offset: usize,
    pub epochs: usize,
    pub steps_per_epoch: usize,
    pub crop: usize,
    pub batch: usize,
    pub threads: i32,
    pub seed: u64,
    pub lr: f64,
    pub bf16: bool,
    #[serde(default)]
    pub dataset_id: String,
    /// `Some(CACHE)`: refine `--flow tvl1-plane`'s chained flow (the fusion stage's, read from or
    /// written to DATA/cache/CACHE/SEQ/ as `spade-train fuse` does) between the frame model's
    /// estimates in that cache; `None` (runs from before the field): Lucas-Kanade on the input.
    #[serde(default)]
    pub chain_cache: Option<String>,
    /// Score (train and validate) only the object's pixels (the dataset's `mask`), not the
    /// background's, whose often textureless flow no picture gives and which no fusion needs;
    /// false (runs from before the field): every pixel where the exact flow is trusted.
    #[serde(default)]
    pub object_only: bool,
    /// The loss: mean end-point error (true) or the robust `(EPE + 0.01)^0.4` (false, runs from
    /// before the field), which discounts the large errors a far chain has under glare.
    #[serde(default)]
    pub plain_epe: bool,
    /// Train only on pixels whose initial flow is within this many pixels of the target (the
    /// correction's reach; a few sequences' chains are 70-139 px off under glare and would rule
    /// the loss); validation still scores every pixel. None: every pixel.
    #[serde(default)]
    pub max_error: Option<f32>,
}

/// Keep a target's trust only on the object: `mask` frames of `dir` (> 0.5 in the first channel).
fn restrict_to_object(dir: &Path, target: &mut [Vec<Option<Link>>]) -> anyhow::Result<()> {
    let mk = spade_core::folder::ImageFolder::open(dir.join("mask")).with_context(|| format!("{}: no object masks", dir.display()))?;
    for (t, row) in target.iter_mut().enumerate() {
        let object: Vec<bool> = mk.read(t)?.data().chunks_exact(3).map(|p| p[0] > 0.5).collect();
        for l in row.iter_mut().flatten() {
            anyhow::ensure!(l.valid.len() == object.len(), "{}: mask {t} is not the frames' size", dir.display());
            for (v, o) in l.valid.iter_mut().zip(&object) {
                *v &= *o;
            }
        }
    }
    Ok(())
}

/// Where a flow run stands (`state.json`).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct FlowState {
    pub epoch: usize,
    /// Validation end-point error (px) of the refined flow at the best epoch.
    pub best_val_epe: f64,
    pub best_epoch: usize,
    /// The initial flow's validation end-point error (what the refinement has to beat).
    pub init_val_epe: f64,
    pub seconds: f64,
}

/// One sequence: its input frames, and per centre t and offset slot the initial flow and the
/// exact target (its `valid`: where the target is trusted).
pub struct FlowSeq {
    pub id: String,
    pub frames: usize,
    pub width: usize,
    pub height: usize,
    /// The frames the flow is between: the input (Lucas-Kanade runs) or the frame model's
    /// estimates (chain runs), 8-bit RGB.
    specular: Vec<u8>,
    /// Per frame, where its input is saturated (`motion::saturated`): the validation's second score.
    saturated: Vec<Vec<bool>>,
    init: Vec<Vec<Option<Link>>>,
    target: Vec<Vec<Option<Link>>>,
}

/// Per frame of 8-bit interleaved RGB frames, where the frame is saturated.
fn saturated_frames(rgb: &[u8], frames: usize, (w, h): (usize, usize)) -> Vec<Vec<bool>> {
    let n = w * h * 3;
    (0..frames)
        .map(|t| {
            let f: Vec<f32> = rgb[t * n..(t + 1) * n].iter().map(|&v| v as f32 / 255.0).collect();
            spade_core::motion::saturated(&f, w, h)
        })
        .collect()
}

impl FlowSeq {
    fn frame(&self, t: usize) -> Vec<f32> {
        let n = self.width * self.height * 3;
        self.specular[t * n..(t + 1) * n].iter().map(|&v| v as f32 / 255.0).collect()
    }
}

fn initial_links(specular: &[u8], (frames, w, h): (usize, usize, usize), radius: usize) -> anyhow::Result<Vec<Vec<Option<Link>>>> {
    let n = w * h * 3;
    let frame = |t: usize| {
        spade_core::Frame::from_vec(w, h, specular[t * n..(t + 1) * n].iter().map(|&v| v as f32 / 255.0).collect()).expect("sized")
    };
    let fr: Vec<spade_core::Frame> = (0..frames).map(frame).collect();
    link_pairs(frames, radius, |t, j| {
        let tj = align::initial_flow(&fr[t], &fr[j]);
        let jt = align::initial_flow(&fr[j], &fr[t]);
        let (vt, vj) = (align::consistent(&tj, &jt), align::consistent(&jt, &tj));
        Ok(((tj, vt), (jt, vj)))
    })
}

/// Load a split with its initial flows (computed in `threads` threads where not cached):
/// `chain_cache` as in [`FlowFitConfig`].
pub fn load(
    root: &Path,
    split: Split,
    radius: usize,
    threads: usize,
    (chain_cache, object_only): (Option<&str>, bool),
) -> anyhow::Result<(String, Vec<FlowSeq>)> {
    if let Some(cache) = chain_cache {
        let (id, seqs) = crate::fuse::load(root, split, &crate::fuse::FuseConfig::chain(cache, radius), threads)?;
        let mut out = Vec::with_capacity(seqs.len());
        for s in seqs {
            let mut target = exact_links(&s.path, s.frames, radius)?;
            if object_only {
                restrict_to_object(&s.path, &mut target)?;
            }
            out.push(FlowSeq {
                id: s.id,
                frames: s.frames,
                width: s.width,
                height: s.height,
                saturated: saturated_frames(&s.specular, s.frames, (s.width, s.height)),
                specular: s.estimate,
                init: s.links,
                target,
            });
        }
        return Ok((id, out));
    }
    let m = Manifest::load(root)?;
    let cache = root.join("cache").join("flow-init");
    std::fs::create_dir_all(&cache)?;
    let entries: Vec<_> = m.split(split).cloned().collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..threads.max(1) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(e) = entries.get(i) else { break };
                    let r = (|| -> anyhow::Result<FlowSeq> {
                        let dir = root.join(&e.path);
                        anyhow::ensure!(dir.join("flow").is_dir(), "{}: no exact flow (render with --flow)", dir.display());
                        let (specular, frames) = read_rgb(&dir.join("specular"), "input")?;
                        let (w, h) = (e.width, e.height);
                        let lp = cache.join(format!("{}-r{radius}.bin", e.id));
                        let slots = offsets(radius).len();
                        let init = match read_links(&lp, frames, slots, w * h) {
                            Ok(l) => l,
                            Err(_) => {
                                let l = initial_links(&specular, (frames, w, h), radius)?;
                                write_links(&lp, &l)?;
                                l
                            }
                        };
                        let mut target = exact_links(&dir, frames, radius)?;
                        if object_only {
                            restrict_to_object(&dir, &mut target)?;
                        }
                        Ok(FlowSeq {
                            id: e.id.clone(),
                            frames,
                            width: w,
                            height: h,
                            saturated: saturated_frames(&specular, frames, (w, h)),
                            specular,
                            init,
                            target,
                        })
                    })();
                    results.lock().unwrap().push((i, r));
                }
            });
        }
    });
    let mut r = results.into_inner().unwrap();
    r.sort_by_key(|(i, _)| *i);
    let seqs = r.into_iter().map(|(_, s)| s).collect::<anyhow::Result<Vec<_>>>()?;
    Ok((m.dataset_id, seqs))
}

/// One training or validation example: the network's input [9, h, w] (the initial flow is in
/// it), the target [2, h, w] and the mask [h, w] (1 where the target is trusted).
pub struct Example {
    pub input: Vec<f32>,
    pub target: Vec<f32>,
    pub mask: Vec<f32>,
}

/// The example of pair (t, slot) over a region of the frames.
pub fn example(s: &FlowSeq, t: usize, slot: usize, offset: i64, region: (usize, usize, usize, usize)) -> Option<Example> {
    let (x0, y0, w, h) = region;
    let init = s.init[t][slot].as_ref()?;
    let tgt = s.target[t][slot].as_ref()?;
    let j = (t as i64 + offset) as usize;
    let (fi, _) = init.crop(s.width, x0, y0, w, h);
    let (ft, valid) = tgt.crop(s.width, x0, y0, w, h);
    let input = align::refine_input(&s.frame(t), &s.frame(j), (s.width, s.height), &fi, (x0, y0));
    let mut target = ft.u;
    target.extend(ft.v);
    Some(Example {
        input,
        target,
        mask: valid.iter().map(|&v| v as u8 as f32).collect(),
    })
}

/// Drop from an example's mask the pixels whose initial flow (in its input) is more than `reach`
/// pixels from the target; `n`: pixels per plane.
fn within_reach(e: &mut Example, n: usize, reach: f32) {
    let f = crate::net::FlowRefine::FLOW as usize;
    for i in 0..n {
        let du = e.input[f * n + i] * align::FLOW_SCALE - e.target[i];
        let dv = e.input[(f + 1) * n + i] * align::FLOW_SCALE - e.target[n + i];
        if (du * du + dv * dv).sqrt() > reach {
            e.mask[i] = 0.0;
        }
    }
}

/// Mirror planar maps left-right (`flip_x`) and/or top-bottom, negating the u (v) channels of
/// flows: `flow_u`, `flow_v` name those channel indices.
fn flip(v: &mut [f32], (w, h): (usize, usize), flip_x: bool, flip_y: bool, flow_u: Option<usize>, flow_v: Option<usize>) {
    let planes = v.len() / (w * h);
    for p in 0..planes {
        let plane = &mut v[p * w * h..(p + 1) * w * h];
        if flip_x {
            for row in plane.chunks_exact_mut(w) {
                row.reverse();
            }
            if flow_u == Some(p) {
                plane.iter_mut().for_each(|x| *x = -*x);
            }
        }
        if flip_y {
            for y in 0..h / 2 {
                for x in 0..w {
                    plane.swap(y * w + x, (h - 1 - y) * w + x);
                }
            }
            if flow_v == Some(p) {
                plane.iter_mut().for_each(|x| *x = -*x);
            }
        }
    }
}

/// After a flip, the cost plane of offset (dx, dy) holds what offset (-dx, dy) (left-right) or
/// (dx, -dy) (top-bottom) measured: swap the planes back into their offsets' places.
fn mirror_costs(input: &mut [f32], n: usize, flip_x: bool, flip_y: bool) {
    if !flip_x && !flip_y {
        return;
    }
    let side = 2 * align::COST_RADIUS + 1;
    let costs = input[9 * n..].to_vec();
    for dy in 0..side {
        for dx in 0..side {
            let sx = if flip_x { side - 1 - dx } else { dx };
            let sy = if flip_y { side - 1 - dy } else { dy };
            let (to, from) = (dy * side + dx, sy * side + sx);
            input[(9 + to) * n..(10 + to) * n].copy_from_slice(&costs[from * n..(from + 1) * n]);
        }
    }
}

struct FlowBatch {
    input: Tensor,
    target: Tensor,
    mask: Tensor,
}

fn sample(seqs: &[FlowSeq], cfg: &FlowFitConfig, rng: &mut crate::data::Rng) -> FlowBatch {
    let stride = crate::net::FlowRefine::STRIDE as usize;
    let crop = cfg.crop.min(seqs.iter().map(|s| s.width.min(s.height)).min().unwrap()) / stride * stride;
    let offs = offsets(cfg.max_offset);
    let (mut inp, mut tgt, mut msk) = (Vec::new(), Vec::new(), Vec::new());
    let mut got = 0;
    while got < cfg.batch {
        let s = &seqs[rng.below(seqs.len())];
        let t = rng.below(s.frames);
        let slot = rng.below(offs.len());
        let (x0, y0) = (rng.below(s.width - crop + 1), rng.below(s.height - crop + 1));
        let Some(mut e) = example(s, t, slot, offs[slot], (x0, y0, crop, crop)) else {
            continue;
        };
        if let Some(reach) = cfg.max_error {
            within_reach(&mut e, crop * crop, reach);
        }
        // A crop with (nearly) nothing to score teaches nothing (object-only runs: the background).
        if e.mask.iter().sum::<f32>() < 0.05 * (crop * crop) as f32 {
            continue;
        }
        let (fx, fy) = (rng.below(2) == 1, rng.below(2) == 1);
        let u = crate::net::FlowRefine::FLOW as usize;
        flip(&mut e.input, (crop, crop), fx, fy, Some(u), Some(u + 1));
        mirror_costs(&mut e.input, crop * crop, fx, fy);
        flip(&mut e.target, (crop, crop), fx, fy, Some(0), Some(1));
        flip(&mut e.mask, (crop, crop), fx, fy, None, None);
        inp.extend(e.input);
        tgt.extend(e.target);
        msk.extend(e.mask);
        got += 1;
    }
    let (b, c) = (cfg.batch as i64, crop as i64);
    FlowBatch {
        input: Tensor::from_slice(&inp).reshape([b, align::REFINE_CHANNELS as i64, c, c]),
        target: Tensor::from_slice(&tgt).reshape([b, 2, c, c]),
        mask: Tensor::from_slice(&msk).reshape([b, 1, c, c]),
    }
}

/// Mean end-point error of `flow` against `target` over `mask` [N, 1, H, W].
pub fn masked_epe(flow: &Tensor, target: &Tensor, mask: &Tensor) -> Tensor {
    let d = (flow - target).square().sum_dim_intlist([1i64].as_slice(), true, Kind::Float);
    let epe = (d + 1e-6).sqrt();
    (epe * mask).sum(Kind::Float) / mask.sum(Kind::Float).clamp_min(1.0)
}

/// The training loss: mean of (EPE + 0.01)^0.4 over `mask` (PWC-Net's robust loss). A plain
/// mean EPE is ruled by the few pixels Lucas-Kanade gets wholly wrong (7% are off by 8 px or
/// more on SPADE-2 val), which no local correction can fix; with it the network learned nothing
/// in 1000 steps, and with this loss it has not either (docs/aligned.md, "A learned flow").
pub fn robust_epe(flow: &Tensor, target: &Tensor, mask: &Tensor) -> Tensor {
    let d = (flow - target).square().sum_dim_intlist([1i64].as_slice(), true, Kind::Float);
    let epe = (d + 1e-6).sqrt();
    ((epe + 0.01).pow_tensor_scalar(0.4) * mask).sum(Kind::Float) / mask.sum(Kind::Float).clamp_min(1.0)
}

/// Validation scores (px): the refined and the initial flow's mean end-point error per pair over
/// the trusted target, over all of it and over the centre's saturated pixels, and per offset.
#[derive(Clone, Debug, Default)]
pub struct FlowScores {
    pub refined: f64,
    pub initial: f64,
    pub refined_saturated: f64,
    pub initial_saturated: f64,
    /// (offset, refined, initial, refined on saturated, initial on saturated) for offsets 1, 2, 4, 8
    /// within the run's reach.
    pub by_offset: Vec<(i64, f64, f64, f64, f64)>,
}

/// Validation: pairs t -> t + d (d = 1..=max_offset) of every 4th frame, whole frames.
pub fn validate(model: &FlowModel, seqs: &[FlowSeq], max_offset: usize) -> FlowScores {
    let offs = offsets(max_offset);
    // Per offset: sums of [refined, initial, refined sat, initial sat] and counts [all, sat].
    let mut acc: std::collections::BTreeMap<i64, ([f64; 4], [usize; 2])> = Default::default();
    tch::no_grad(|| {
        for s in seqs {
            let stride = crate::net::FlowRefine::STRIDE as usize;
            let (w, h) = (s.width / stride * stride, s.height / stride * stride);
            for t in (0..s.frames).step_by(4) {
                for (slot, &o) in offs.iter().enumerate().filter(|(_, o)| **o > 0) {
                    let Some(e) = example(s, t, slot, o, (0, 0, w, h)) else { continue };
                    if e.mask.iter().all(|&m| m == 0.0) {
                        continue;
                    }
                    let (wi, hi) = (w as i64, h as i64);
                    let x = Tensor::from_slice(&e.input).reshape([1, align::REFINE_CHANNELS as i64, hi, wi]);
                    let g = Tensor::from_slice(&e.target).reshape([1, 2, hi, wi]);
                    let m = Tensor::from_slice(&e.mask).reshape([1, 1, hi, wi]);
                    let sat: Vec<f32> = (0..w * h)
                        .map(|i| (s.saturated[t][(i / w) * s.width + i % w] && e.mask[i] > 0.0) as u8 as f32)
                        .collect();
                    let ms = Tensor::from_slice(&sat).reshape([1, 1, hi, wi]);
                    let f = model.forward(&x);
                    let f0 = x.narrow(1, crate::net::FlowRefine::FLOW, 2) * align::FLOW_SCALE as f64;
                    let a = acc.entry(o).or_default();
                    a.0[0] += masked_epe(&f, &g, &m).double_value(&[]);
                    a.0[1] += masked_epe(&f0, &g, &m).double_value(&[]);
                    a.1[0] += 1;
                    if sat.iter().sum::<f32>() >= 16.0 {
                        a.0[2] += masked_epe(&f, &g, &ms).double_value(&[]);
                        a.0[3] += masked_epe(&f0, &g, &ms).double_value(&[]);
                        a.1[1] += 1;
                    }
                }
            }
        }
    });
    let mut sc = FlowScores::default();
    let (mut all, mut sat) = ([0.0; 4], [0usize; 2]);
    for (&o, (v, n)) in &acc {
        for k in 0..4 {
            all[k] += v[k];
        }
        sat[0] += n[0];
        sat[1] += n[1];
        if [1, 2, 4, 8].contains(&o) {
            let (na, ns) = (n[0].max(1) as f64, n[1].max(1) as f64);
            sc.by_offset.push((o, v[0] / na, v[1] / na, v[2] / ns, v[3] / ns));
        }
    }
    let (na, ns) = (sat[0].max(1) as f64, sat[1].max(1) as f64);
    sc.refined = all[0] / na;
    sc.initial = all[1] / na;
    sc.refined_saturated = all[2] / ns;
    sc.initial_saturated = all[3] / ns;
    sc
}

/// Steps of linear warm-up at the start of a run.
pub const WARMUP_STEPS: usize = 200;
/// The gradient's norm is clipped to this.
pub const CLIP_NORM: f64 = 1.0;

/// The rate at `step` of `epoch` (1-based) of `epochs`: a linear warm-up over the first
/// [`WARMUP_STEPS`] of epoch 1, then `lr`, and a fifth of it for the last third of the epochs.
/// Without the warm-up and the clipping ([`CLIP_NORM`]) a single batch repeated diverged within
/// 20 steps even at 2e-5 (docs/aligned.md, "A learned flow").
pub fn rate(lr: f64, (epoch, epochs): (usize, usize), step: usize) -> f64 {
    let base = if epoch * 3 > epochs * 2 { lr * 0.2 } else { lr };
    if epoch == 1 && step < WARMUP_STEPS {
        base * (step + 1) as f64 / WARMUP_STEPS as f64
    } else {
        base
    }
}

/// One optimiser step on a batch at rate `lr`: the robust loss, the gradient clipped to
/// [`CLIP_NORM`]. Returns the loss and the flow it was computed on.
fn train_step(
    model: &FlowModel,
    opt: &mut nn::Optimizer,
    b: &FlowBatch,
    (lr, plain): (f64, bool),
    dir: &Path,
    at: (usize, usize),
) -> anyhow::Result<(f64, Tensor)> {
    opt.set_lr(lr);
    let f = model.forward(&b.input);
    let l = if plain {
        masked_epe(&f, &b.target, &b.mask)
    } else {
        robust_epe(&f, &b.target, &b.mask)
    };
    let v = l.double_value(&[]);
    crate::fit::check_loss(v, at.0, at.1, dir)?;
    opt.backward_step_clip_norm(&l, CLIP_NORM);
    Ok((v, f))
}

/// Train (or with `resume`, continue) a flow run in `dir`.
pub fn fit_flow(dir: &Path, mut cfg: FlowFitConfig, resume: bool, quiet: bool) -> anyhow::Result<FlowState> {
    tch::set_num_threads(cfg.threads);
    let t_load = Instant::now();
    let (mut train, mut val, mut ids) = (Vec::new(), Vec::new(), Vec::new());
    let threads = cfg.threads.max(1) as usize;
    for root in std::iter::once(&cfg.data).chain(&cfg.mix) {
        let how = (cfg.chain_cache.as_deref(), cfg.object_only);
        let (id, tr) = load(root, Split::Train, cfg.max_offset, threads, how)?;
        let (_, va) = load(root, Split::Val, cfg.max_offset, threads, how)?;
        ids.push(id);
        train.extend(tr);
        val.extend(va);
    }
    anyhow::ensure!(!train.is_empty(), "{}: no training sequences", cfg.data.display());
    cfg.dataset_id = ids.join("+");
    if !quiet {
        eprintln!(
            "flow: {} train / {} val sequences loaded in {:.0} s",
            train.len(),
            val.len(),
            t_load.elapsed().as_secs_f64()
        );
    }
    std::fs::create_dir_all(dir)?;
    let cfg_path = dir.join("config.json");
    let mut vs = nn::VarStore::new(Device::Cpu);
    tch::manual_seed(cfg.seed as i64);
    let mut model = FlowModel::new(&vs.root(), cfg.width);
    let mut state = FlowState::default();
    if resume && dir.join("state.json").is_file() {
        let saved: FlowFitConfig = crate::runfile::read_json(&cfg_path)?;
        let mut a = saved.clone();
        a.epochs = cfg.epochs;
        anyhow::ensure!(
            a == cfg,
            "{}: --resume needs the same settings (only --epochs may change)",
            cfg_path.display()
        );
        state = crate::runfile::read_json(&dir.join("state.json"))?;
        crate::runfile::load_vars(&mut vs, &dir.join("last.safetensors"))?;
    } else {
        write_json(&cfg_path, &cfg)?;
        std::fs::write(dir.join("epochs.csv"), "epoch,train_loss,val_epe,val_epe_initial,seconds\n")?;
    }
    model.bf16 = cfg.bf16;
    model.set_channels_last(true);
    let mut opt = nn::Adam::default().build(&vs, cfg.lr)?;
    while state.epoch < cfg.epochs {
        let epoch = state.epoch + 1;
        let t0 = Instant::now();
        let mut rng = crate::data::Rng::new(cfg.seed.wrapping_add(epoch as u64 * 7919));
        // Step decay: the last third of the epochs at a fifth of the rate.
        let mut sum = 0.0;
        let overfit = std::env::var("SPADE_FLOW_OVERFIT").is_ok().then(|| sample(&train, &cfg, &mut rng));
        for step in 0..cfg.steps_per_epoch {
            let fresh;
            let b = match &overfit {
                Some(b) => b,
                None => {
                    fresh = sample(&train, &cfg, &mut rng);
                    &fresh
                }
            };
            let lr = rate(cfg.lr, (epoch, cfg.epochs), step);
            let (v, f) = train_step(&model, &mut opt, b, (lr, cfg.plain_epe), dir, (epoch, step))?;
            if overfit.is_some() && step % 20 == 0 {
                let init = b.input.narrow(1, crate::net::FlowRefine::FLOW, 2) * align::FLOW_SCALE as f64;
                eprintln!(
                    "step {step}: loss {v:.4} (initial flow's {:.4}), EPE {:.3} (initial {:.3})",
                    robust_epe(&init, &b.target, &b.mask).double_value(&[]),
                    masked_epe(&f, &b.target, &b.mask).double_value(&[]),
                    masked_epe(&init, &b.target, &b.mask).double_value(&[])
                );
            }
            sum += v;
        }
        let train_loss = sum / cfg.steps_per_epoch.max(1) as f64;
        let scores = validate(&model, &val, cfg.max_offset);
        let (val_epe, init_epe) = (scores.refined, scores.initial);
        let secs = t0.elapsed().as_secs_f64();
        state.epoch = epoch;
        state.seconds += secs;
        state.init_val_epe = init_epe;
        save_vs(&vs, &dir.join("last.safetensors"))?;
        if val_epe < state.best_val_epe || state.best_epoch == 0 {
            state.best_val_epe = val_epe;
            state.best_epoch = epoch;
            save_vs(&vs, &dir.join("best.safetensors"))?;
        }
        let mut csv = crate::runfile::read_text(&dir.join("epochs.csv"))?;
        csv.push_str(&format!("{epoch},{train_loss:.4},{val_epe:.4},{init_epe:.4},{secs:.2}\n"));
        spade_core::atomic::write_atomic(dir.join("epochs.csv"), csv.as_bytes())?;
        write_json(&dir.join("state.json"), &state)?;
        if !quiet {
            eprintln!(
                "flow epoch {epoch}/{}: train loss {train_loss:.3}, val EPE {val_epe:.3} px (initial flow {init_epe:.3}), lr {:.1e}, {secs:.1} s",
                cfg.epochs,
                rate(cfg.lr, (epoch, cfg.epochs), usize::MAX)
            );
            eprintln!(
                "  on the centre's saturated pixels {:.3} px (initial {:.3}); by offset (refined / initial, saturated): {}",
                scores.refined_saturated,
                scores.initial_saturated,
                scores
                    .by_offset
                    .iter()
                    .map(|(o, r, i, rs, is)| format!("t+{o} {r:.2}/{i:.2} ({rs:.2}/{is:.2})"))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
    }
    Ok(state)
}

/// A flow run's model from its best checkpoint, with its settings and a hash of the checkpoint.
pub fn load_flow_run(dir: &Path) -> anyhow::Result<(nn::VarStore, FlowModel, FlowFitConfig, FlowState, String)> {
    let read =
        |name: &str| std::fs::read_to_string(dir.join(name)).with_context(|| format!("{}: not a flow run", dir.join(name).display()));
    let cfg: FlowFitConfig = serde_json::from_str(&read("config.json")?)?;
    let state: FlowState = serde_json::from_str(&read("state.json")?)?;
    let best = dir.join("best.safetensors");
    let bytes = std::fs::read(&best).with_context(|| format!("{}", best.display()))?;
    let mut vs = nn::VarStore::new(Device::Cpu);
    let model = FlowModel::new(&vs.root(), cfg.width);
    crate::runfile::load_vars(&mut vs, &best)?;
    // FNV-1a, as spade-infer's model_hash (a dev-dependency only here).
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in &bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    Ok((vs, model, cfg, state, format!("{:08x}", h >> 32)))
}

/// The learned flow from frame `t` to frame `j` of a sequence's input frames (8-bit RGB,
/// `w` x `h`, sides multiples of the network's stride), as inference computes it.
pub fn refined_flow(model: &FlowModel, specular: &[u8], (w, h): (usize, usize), t: usize, j: usize) -> anyhow::Result<Field> {
    let s = align::REFINE_STRIDE;
    anyhow::ensure!(w % s == 0 && h % s == 0, "learned flow: frames of {w}x{h} are not multiples of {s}");
    let n = w * h * 3;
    let frame = |k: usize| spade_core::Frame::from_vec(w, h, specular[k * n..(k + 1) * n].iter().map(|&v| v as f32 / 255.0).collect());
    let (a, b) = (frame(t)?, frame(j)?);
    let init = align::initial_flow(&a, &b);
    let x = align::refine_input(a.data(), b.data(), (w, h), &init, (0, 0));
    let out = tch::no_grad(|| model.forward(&Tensor::from_slice(&x).reshape([1, align::REFINE_CHANNELS as i64, h as i64, w as i64])));
    let v: Vec<f32> = Vec::try_from(out.flatten(0, -1).to_kind(Kind::Float))?;
    Ok(align::field_from_planar(w, h, &v))
}

/// `init`, a flow from frame `a` to frame `b` (interleaved RGB in [0, 1], `w` x `h`, sides
/// multiples of the network's stride), refined by the network: the chain runs' use
/// (`--flow tvl1-plane-learned`), as spade-infer's `aligned::refined_chain` computes it.
pub fn refine_field(model: &FlowModel, a: &[f32], b: &[f32], (w, h): (usize, usize), init: &Field) -> anyhow::Result<Field> {
    let s = align::REFINE_STRIDE;
    anyhow::ensure!(w % s == 0 && h % s == 0, "learned flow: frames of {w}x{h} are not multiples of {s}");
    let x = align::refine_input(a, b, (w, h), init, (0, 0));
    let out = tch::no_grad(|| model.forward(&Tensor::from_slice(&x).reshape([1, align::REFINE_CHANNELS as i64, h as i64, w as i64])));
    let v: Vec<f32> = Vec::try_from(out.flatten(0, -1).to_kind(Kind::Float))?;
    Ok(align::field_from_planar(w, h, &v))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flipped example is the example of the flipped frames: flipping the refinement's input
    /// (planes mirrored, u negated, cost planes re-ordered) gives what `refine_input` computes
    /// on mirrored frames with the mirrored flow.
    #[test]
    fn a_flipped_input_is_the_input_of_the_flipped_frames() {
        let (w, h) = (16usize, 16usize);
        let img = |dx: f32| -> Vec<f32> {
            (0..w * h)
                .flat_map(|i| {
                    let (x, y) = ((i % w) as f32 - dx, (i / w) as f32);
                    let v = 0.5 + 0.3 * (x * 0.7).sin() * (y * 0.4).cos() + 0.1 * (x * 0.3 + y * 0.9).sin();
                    [v, v * 0.5, 1.0 - v]
                })
                .collect()
        };
        let (a, b) = (img(0.0), img(1.5));
        let init = Field {
            width: w,
            height: h,
            u: (0..w * h).map(|i| 0.3 + 0.05 * (i % w) as f32).collect(),
            v: (0..w * h).map(|i| -0.2 + 0.03 * (i / w) as f32).collect(),
        };
        let mut x = align::refine_input(&a, &b, (w, h), &init, (0, 0));
        flip(&mut x, (w, h), true, false, Some(6), Some(7));
        mirror_costs(&mut x, w * h, true, false);
        let mirror_rgb = |v: &[f32]| -> Vec<f32> {
            let mut o = vec![0.0; v.len()];
            for y in 0..h {
                for xx in 0..w {
                    for c in 0..3 {
                        o[(y * w + xx) * 3 + c] = v[(y * w + (w - 1 - xx)) * 3 + c];
                    }
                }
            }
            o
        };
        let mirror_field = |f: &Field| -> Field {
            let mut o = Field::zeros(w, h);
            for y in 0..h {
                for xx in 0..w {
                    o.u[y * w + xx] = -f.u[y * w + (w - 1 - xx)];
                    o.v[y * w + xx] = f.v[y * w + (w - 1 - xx)];
                }
            }
            o
        };
        let y = align::refine_input(&mirror_rgb(&a), &mirror_rgb(&b), (w, h), &mirror_field(&init), (0, 0));
        let d = x.iter().zip(&y).map(|(p, q)| (p - q).abs()).fold(0.0f32, f32::max);
        assert!(d < 1e-4, "{d}");
    }

    /// The refinement is trainable: one batch of a known shift (initial flow zero), repeated,
    /// is fitted by the trainer's own steps (warm-up, clipped gradient) without diverging. Before
    /// the warm-up, the clipping and the correction's 1-pixel unit, such a batch diverged within
    /// 20 steps (docs/aligned.md).
    #[test]
    fn the_trainer_fits_one_batch_of_a_known_shift_without_diverging() {
        tch::manual_seed(0);
        let (w, h) = (32usize, 32usize);
        let img = |dx: f32, dy: f32| -> Vec<f32> {
            (0..w * h)
                .flat_map(|i| {
                    let (x, y) = ((i % w) as f32 - dx, (i / w) as f32 - dy);
                    let v = 0.5 + 0.25 * (x * 0.7).sin() * (y * 0.5).cos() + 0.15 * (x * 0.31 + y * 0.83).sin();
                    [v, v * 0.6, 1.0 - v]
                })
                .collect()
        };
        // B is A moved by (1.5, -0.75): the flow from A to B is that shift everywhere.
        let (a, b) = (img(0.0, 0.0), img(1.5, -0.75));
        let x = align::refine_input(&a, &b, (w, h), &Field::zeros(w, h), (0, 0));
        let (n, c) = ((w * h) as i64, align::REFINE_CHANNELS as i64);
        let target: Vec<f32> = std::iter::repeat_n(1.5f32, w * h)
            .chain(std::iter::repeat_n(-0.75f32, w * h))
            .collect();
        let batch = FlowBatch {
            input: Tensor::from_slice(&x).reshape([1, c, h as i64, w as i64]),
            target: Tensor::from_slice(&target).reshape([1, 2, h as i64, w as i64]),
            mask: Tensor::ones([1, 1, h as i64, w as i64], (Kind::Float, Device::Cpu)),
        };
        assert_eq!(batch.mask.numel() as i64, n);
        let vs = nn::VarStore::new(Device::Cpu);
        let model = FlowModel::new(&vs.root(), 8);
        let mut opt = nn::Adam::default().build(&vs, 1e-3).unwrap();
        let epe = |m: &FlowModel| tch::no_grad(|| masked_epe(&m.forward(&batch.input), &batch.target, &batch.mask).double_value(&[]));
        let start = epe(&model);
        assert!(
            (start - (1.5f64.powi(2) + 0.75f64.powi(2)).sqrt()).abs() < 1e-4,
            "untrained: the initial flow, {start}"
        );
        let dir = tempfile::tempdir().unwrap();
        let mut worst: f64 = 0.0;
        for step in 0..300 {
            let lr = rate(2e-4, (1, 2), step);
            let _ = train_step(&model, &mut opt, &batch, (lr, false), dir.path(), (1, step)).unwrap();
            worst = worst.max(epe(&model));
        }
        let end = epe(&model);
        assert!(end < 0.5 * start, "fitted: EPE {start:.3} -> {end:.3}");
        assert!(worst < 1.5 * start, "diverged on the way: EPE up to {worst:.3} from {start:.3}");
    }

    /// `--max-error`: a pixel whose initial flow is farther from the target than the reach is not
    /// trained on.
    #[test]
    fn pixels_out_of_reach_are_not_trained_on() {
        let n = 3;
        let mut input = vec![0.0f32; align::REFINE_CHANNELS * n];
        let f = crate::net::FlowRefine::FLOW as usize;
        // Initial flows (px): (0, 0), (8, 0), (3, 4).
        input[f * n + 1] = 8.0 / align::FLOW_SCALE;
        input[f * n + 2] = 3.0 / align::FLOW_SCALE;
        input[(f + 1) * n + 2] = 4.0 / align::FLOW_SCALE;
        let mut e = Example {
            input,
            target: vec![0.0; 2 * n],
            mask: vec![1.0; n],
        };
        within_reach(&mut e, n, 5.0);
        assert_eq!(e.mask, vec![1.0, 0.0, 1.0]);
        within_reach(&mut e, n, 4.9);
        assert_eq!(e.mask, vec![1.0, 0.0, 0.0]);
    }

    /// `--object-only`: the target is trusted only where the frame's mask says object, per frame
    /// (t's mask for every link from t), and a mask of another size is refused, naming the folder.
    #[test]
    fn object_only_keeps_the_target_on_the_object_of_each_frame() {
        use spade_core::image_io::{PngDepth, write_png};
        let d = tempfile::tempdir().unwrap();
        let (w, h) = (4usize, 2usize);
        std::fs::create_dir_all(d.path().join("mask")).unwrap();
        // Frame 0: the left half is object; frame 1: only the last pixel.
        let m0: Vec<f32> = (0..w * h).flat_map(|i| [((i % w) < 2) as u8 as f32; 3]).collect();
        let m1: Vec<f32> = (0..w * h).flat_map(|i| [(i == w * h - 1) as u8 as f32; 3]).collect();
        for (t, m) in [m0, m1].into_iter().enumerate() {
            let f = spade_core::Frame::from_vec(w, h, m).unwrap();
            write_png(d.path().join("mask").join(format!("{:04}.png", t + 1)), &f, PngDepth::Eight).unwrap();
        }
        let all = |n: usize| Link::new(&Field::zeros(w, h), vec![true; n]);
        let mut target = vec![vec![Some(all(w * h)), None], vec![Some(all(w * h)), Some(all(w * h))]];
        restrict_to_object(d.path(), &mut target).unwrap();
        let v0 = &target[0][0].as_ref().unwrap().valid;
        assert_eq!(v0, &[true, true, false, false, true, true, false, false]);
        assert!(target[0][1].is_none());
        for l in target[1].iter().flatten() {
            assert_eq!(l.valid.iter().filter(|&&v| v).count(), 1);
            assert!(l.valid[w * h - 1]);
        }
        let mut wrong = vec![vec![Some(all(3))]];
        let e = restrict_to_object(d.path(), &mut wrong)
            .expect_err("a mask of another size")
            .to_string();
        assert!(
            e.contains("not the frames' size") && e.contains(&d.path().display().to_string()),
            "{e}"
        );
    }

    #[test]
    fn the_rate_warms_up_then_decays_for_the_last_third() {
        assert!((rate(1e-3, (1, 6), 0) - 1e-3 / WARMUP_STEPS as f64).abs() < 1e-12);
        assert_eq!(rate(1e-3, (1, 6), WARMUP_STEPS), 1e-3);
        assert_eq!(rate(1e-3, (2, 6), 0), 1e-3);
        assert_eq!(rate(1e-3, (4, 6), 0), 1e-3);
        assert!((rate(1e-3, (5, 6), 0) - 2e-4).abs() < 1e-12);
        // A one-epoch run is all "last third", warmed up.
        assert!((rate(1e-3, (1, 1), WARMUP_STEPS) - 2e-4).abs() < 1e-12);
    }

    #[test]
    fn flipping_mirrors_the_planes_and_negates_the_flow_component() {
        // 2 planes of 3 x 2: plane 0 is u.
        let mut v: Vec<f32> = (0..12).map(|x| x as f32).collect();
        flip(&mut v, (3, 2), true, false, Some(0), None);
        assert_eq!(&v[..6], &[-2.0, -1.0, -0.0, -5.0, -4.0, -3.0]);
        assert_eq!(&v[6..], &[8.0, 7.0, 6.0, 11.0, 10.0, 9.0]);
        let mut w: Vec<f32> = (0..6).map(|x| x as f32).collect();
        flip(&mut w, (3, 2), false, true, None, Some(0));
        assert_eq!(w, vec![-3.0, -4.0, -5.0, -0.0, -1.0, -2.0]);
    }
}
