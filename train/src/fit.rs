//! The training loop: the thesis's recipe (Adam 2e-4, betas 0.9/0.999, weight decay 1e-6, cosine
//! annealing, early stopping with patience 10 on validation PSNR, best checkpoint kept), every
//! setting recorded in RUN_DIR/config.json, one CSV row per epoch, resumable.

use crate::data::{Augment, Batch, Data, Draw, Rng, sample_with};
use crate::model::{Arch, ModelConfig, Remover};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tch::{Device, Kind, Tensor, nn, nn::OptimizerConfig};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LossWeights {
    pub l1: f64,
    pub highlight_l1: f64,
    pub mask_bce: f64,
    /// Temporal models only (temporal and temporal-nolstm alike, so the LSTM is the only difference).
    pub temporal: f64,
    /// VGG16 perceptual term; 0 without --vgg-weights.
    pub perceptual: f64,
    /// 1 - SSIM (scikit-image's 7x7 uniform window, sample covariance) of the output against the
    /// target; 0 (off) unless --ssim-weight is given. Absent from older runs' config.json: 0.
    #[serde(default)]
    pub ssim: f64,
    /// L1 over the pixels where the specular input is clipped (every channel at or above
    /// `SATURATED`): there the input says nothing of the surface, and the output must take the
    /// surface's colour from around the glare. 0 (off) unless --saturated-weight is given; absent
    /// from older runs' config.json: 0.
    #[serde(default)]
    pub saturated: f64,
    /// L1 between the output's and the target's chromaticity (each channel over the pixel's sum
    /// plus `CHROMA_EPS`) over the pair's highlight mask: the colour's proportions under a
    /// highlight, whatever its brightness. 0 (off) unless --chroma-weight is given; absent from
    /// older runs' config.json: 0.
    #[serde(default)]
    pub chroma: f64,
    /// The pixels the highlight-attention L1 (`highlight_l1`) averages over; absent from older
    /// runs' config.json: `map` (the network's own highlight map, as before).
    #[serde(default)]
    pub highlight_region: HighlightRegion,
    /// The weight of the pair mask's pixels against the others inside the mask BCE, the mean over
    /// all pixels of `-(W m log h + (1 - m) log(1 - h))`: 1 is the plain mean. Absent from older
    /// runs' config.json: 1.
    #[serde(default = "one")]
    pub mask_pos_weight: f64,
    /// L1 of the correction at full strength, `x + delta` (the output is `x + h * delta`),
    /// against the target over the pair's mask: the loss on the output sees only the product
    /// `h * delta`, so a map raised by its own loss can shrink the correction to match (measured
    /// on the handle, docs/realworld.md); this pins `delta` to the whole correction and leaves
    /// the map to say how much of it goes in. 0 (off) unless --correction-weight is given; absent
    /// from older runs' config.json: 0.
    #[serde(default)]
    pub correction: f64,
}

fn one() -> f64 {
    1.0
}

/// Where the highlight-attention L1 looks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum HighlightRegion {
    /// The network's own highlight map (detached): a highlight the map misses weighs little, so
    /// an unsure map is not pushed towards what it missed.
    #[default]
    Map,
    /// The larger of the map and the pair's highlight mask at each pixel: also every pixel the
    /// pair marks, found or not.
    Union,
}

/// Keeps the chromaticity of dark pixels from blowing up (`LossWeights::chroma`).
pub const CHROMA_EPS: f64 = 0.05;

/// A specular pixel counts as clipped (for `LossWeights::saturated`) when its darkest channel is at
/// least this bright.
pub const SATURATED: f64 = 0.95;

impl Default for LossWeights {
    fn default() -> Self {
        LossWeights {
            l1: 1.0,
            highlight_l1: 0.5,
            mask_bce: 0.2,
            temporal: 0.5,
            perceptual: 0.0,
            ssim: 0.0,
            saturated: 0.0,
            chroma: 0.0,
            highlight_region: HighlightRegion::Map,
            mask_pos_weight: 1.0,
            correction: 0.0,
        }
    }
}

/// The pixels the highlight map is taught to mark, i.e. where the output may leave the input
/// (the output is `x + map * delta`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum MaskMode {
    /// luminance(specular - diffuse) > threshold: only where the specular frame is brighter. A
    /// metal's target (its base colour as a dielectric) is often brighter than the metal, so the map
    /// learns to leave metals untouched. The default: it measures better (docs/results.md, try 4).
    #[default]
    Brighter,
    /// |luminance(specular - diffuse)| > threshold: wherever the pair differs, either way, so the
    /// network may also re-shade metals (on dielectrics the two masks differ on 0.1% of pixels).
    Changed,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitConfig {
    pub model: ModelConfig,
    pub data: PathBuf,
    pub dataset_id: String,
    pub epochs: usize,
    /// Optimiser steps per epoch; 0: one pass over the training frames.
    pub steps_per_epoch: usize,
    pub window: usize,
    pub crop: usize,
    /// Frames per batch: the frame model takes `batch` frames, temporal models batch / window windows.
    pub batch: usize,
    pub threads: i32,
    pub seed: u64,
    pub lr: f64,
    pub weight_decay: f64,
    pub patience: usize,
    pub clip_grad_norm: Option<f64>,
    pub loss: LossWeights,
    /// Luminance of (specular - diffuse) above which a pixel is highlight (mask supervision).
    pub mask_threshold: f64,
    /// Which pixels the mask marks: see [`MaskMode`]. Runs recorded before the field existed used
    /// `brighter`.
    #[serde(default)]
    pub mask_mode: MaskMode,
    /// VGG16 weights for the perceptual term (None: the term is off).
    #[serde(default)]
    pub vgg_weights: Option<PathBuf>,
    /// Warm start: a checkpoint (safetensors) whose variables of the same name and shape are
    /// loaded before training; variables it lacks (the LSTM, when starting a temporal model from a
    /// frame model) keep their initialisation, with the LSTM's cell input gate zeroed so that the
    /// network starts exactly as the checkpoint's.
    #[serde(default)]
    pub init: Option<PathBuf>,
    /// Train only the variables whose names start with one of these prefixes (e.g. `lstm.`);
    /// the others stay as loaded (frozen). Empty: train everything.
    #[serde(default)]
    pub train_only: Vec<String>,
    /// Convolutions channels-last during training (configs from before the setting read as on).
    #[serde(default = "channels_last_default")]
    pub channels_last: bool,
    /// The 2-D convolutions in bfloat16 during training (the weights stay f32).
    #[serde(default)]
    pub bf16: bool,
    /// Train and validate only on sequences of these material classes (empty: all). Absent from
    /// older runs' config.json: all.
    #[serde(default)]
    pub materials: Vec<spade_core::dataset::MaterialClass>,
    /// More datasets whose train and val splits join `data`'s (one sequence drawn uniformly from
    /// all of them per window). Absent from older runs: none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub mix: Vec<PathBuf>,
    /// Draw each window's dataset first (`data` and every `mix` equally often), then a sequence of
    /// it, and validate on the mean of the datasets' validation PSNRs (each dataset counts the
    /// same, whatever its size). Absent from older runs: off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub balance: bool,
    /// The bound of the training windows' specular gain (`data::Augment::specular_boost`): None
    /// or 1, off. Absent from older runs: off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub specular_boost: Option<f32>,
    /// The probability of synthetic glints in a training window (`data::Augment::glints`): None
    /// or 0, off. Absent from older runs: off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub glints: Option<f32>,
    /// The probability of a coloured illuminant's light in a training window
    /// (`data::Augment::light_tint`): None or 0, off. Absent from older runs: off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub light_tint: Option<f32>,
}

fn channels_last_default() -> bool {
    true
}

impl FitConfig {
    pub fn new(arch: Arch, data: &Path) -> FitConfig {
        FitConfig {
            model: ModelConfig::new(arch),
            data: data.to_path_buf(),
            dataset_id: String::new(),
            epochs: 40,
            steps_per_epoch: 0,
            window: 8,
            crop: 96,
            batch: 16,
            threads: 1,
            seed: 0,
            lr: 2e-4,
            weight_decay: 1e-6,
            patience: 10,
            clip_grad_norm: None,
            loss: LossWeights::default(),
            mask_threshold: 0.1,
            mask_mode: MaskMode::Brighter,
            vgg_weights: None,
            init: None,
            train_only: Vec::new(),
            channels_last: true,
            bf16: false,
            materials: Vec::new(),
            mix: Vec::new(),
            balance: false,
            specular_boost: None,
            glints: None,
            light_tint: None,
        }
    }
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct State {
    pub epoch: usize,
    pub best_val_psnr: f64,
    pub best_epoch: usize,
    pub bad_epochs: usize,
    pub stopped_early: bool,
    pub seconds: f64,
}

impl State {
    /// The epoch whose weights an export takes: the best one where `best.safetensors` was kept
    /// (`best_epoch` > 0), else the last one run.
    pub fn exported_epoch(&self) -> usize {
        if self.best_epoch > 0 { self.best_epoch } else { self.epoch }
    }
}

pub struct Losses {
    pub total: Tensor,
    pub parts: [f64; 4],
}

fn to_tensor(shape: &[i64], data: &[f32]) -> Tensor {
    Tensor::from_slice(data).reshape(shape)
}

/// The pair's own highlight mask: luminance of (specular - diffuse) above the threshold, or its
/// absolute value (`MaskMode::Changed`).
pub fn pair_mask(spec: &Tensor, diff: &Tensor, threshold: f64, mode: MaskMode, channel_dim: i64) -> Tensor {
    let d = spec - diff;
    let ch = d.chunk(3, channel_dim);
    let lum = &ch[0] * 0.2126 + &ch[1] * 0.7152 + &ch[2] * 0.0722;
    let lum = match mode {
        MaskMode::Brighter => lum,
        MaskMode::Changed => lum.abs(),
    };
    lum.gt(threshold).to_kind(Kind::Float)
}

/// The mean of a 3-channel error over the pixels a one-channel weight marks: sum(err x w) over
/// 3 x sum(w) (0 where nothing is marked).
fn masked_mean(err: &Tensor, w: &Tensor) -> Tensor {
    (err * w).sum(Kind::Float) / (w.sum(Kind::Float) * 3.0 + 1e-6)
}

pub fn losses(model: &Remover, cfg: &FitConfig, spec: &Tensor, diff: &Tensor) -> Losses {
    losses_with(model, cfg, spec, diff, None)
}

pub fn losses_with(model: &Remover, cfg: &FitConfig, spec: &Tensor, diff: &Tensor, vgg: Option<&crate::vgg::Vgg16>) -> Losses {
    let out = model.forward(spec);
    let temporal = cfg.model.arch.is_temporal();
    let cdim = if temporal { 2 } else { 1 };
    let mask = pair_mask(spec, diff, cfg.mask_threshold, cfg.mask_mode, cdim);
    let err = (&out.diffuse - diff).abs();
    let l1 = err.mean(Kind::Float);
    let hw = match cfg.loss.highlight_region {
        HighlightRegion::Map => out.highlight.detach(),
        HighlightRegion::Union => out.highlight.detach().maximum(&mask),
    };
    let hl = masked_mean(&err, &hw);
    // BCE written out: libtorch's kernel aborts on NaN input, this propagates it to the loss check.
    let h = out.highlight.clamp(1e-6, 1.0 - 1e-6);
    let (pos, neg): (Tensor, Tensor) = (h.log(), (h.ones_like() - &h).log());
    let w = &cfg.loss;
    let bce: Tensor = -(&mask * pos * w.mask_pos_weight + (mask.ones_like() - &mask) * neg).mean(Kind::Float);
    let mut total = &l1 * w.l1 + &hl * w.highlight_l1 + &bce * w.mask_bce;
    let mut tc_v = 0.0;
    if temporal && w.temporal > 0.0 && out.diffuse.size()[1] > 1 {
        let t = out.diffuse.size()[1];
        let dp = out.diffuse.narrow(1, 1, t - 1) - out.diffuse.narrow(1, 0, t - 1);
        let dg = diff.narrow(1, 1, t - 1) - diff.narrow(1, 0, t - 1);
        let tc = (dp - dg).abs().mean(Kind::Float);
        tc_v = tc.double_value(&[]);
        total += tc * w.temporal;
    }
    if w.saturated > 0.0 {
        // The mean absolute error over clipped pixels (0 where the batch has none).
        let sat = spec.amin([cdim], true).ge(SATURATED).to_kind(Kind::Float);
        total += masked_mean(&err, &sat) * w.saturated;
    }
    if w.correction > 0.0 {
        let e = (spec + &out.correction - diff).abs();
        total += masked_mean(&e, &mask) * w.correction;
    }
    if w.chroma > 0.0 {
        let chroma = |t: &Tensor| t / (t.sum_dim_intlist(&[cdim][..], true, Kind::Float) + CHROMA_EPS);
        let e = (chroma(&out.diffuse) - chroma(diff)).abs();
        total += masked_mean(&e, &mask) * w.chroma;
    }
    if w.ssim > 0.0 {
        let s = out.diffuse.size();
        let (n, h, wd) = (s[..s.len() - 3].iter().product::<i64>(), s[s.len() - 2], s[s.len() - 1]);
        let d = out.diffuse.reshape([n, 3, h, wd]);
        total += (ssim_map(&d, &diff.reshape([n, 3, h, wd])).mean(Kind::Float).neg() + 1.0) * w.ssim;
    }
    if let Some(v) = vgg.filter(|_| w.perceptual > 0.0) {
        let s = out.diffuse.size();
        let flat = |t: &Tensor| {
            if temporal {
                t.reshape([s[0] * s[1], 3, s[3], s[4]])
            } else {
                t.shallow_clone()
            }
        };
        total += v.loss(&flat(&out.diffuse), &flat(diff)) * w.perceptual;
    }
    Losses {
        parts: [l1.double_value(&[]), hl.double_value(&[]), bce.double_value(&[]), tc_v],
        total,
    }
}

/// The SSIM map of scikit-image's default (7x7 uniform window, sample covariance, K1 0.01, K2 0.03,
/// data range 1) for [N, C, H, W] tensors, only where the whole window fits: [N, C, H-6, W-6]. Its
/// mean over a frame is `structural_similarity(..., channel_axis=2)`, and it is differentiable.
/// Constant windows are finite (the constants keep both denominators >= C1 C2).
pub fn ssim_map(p: &Tensor, g: &Tensor) -> Tensor {
    let (p, g) = (p.to_kind(Kind::Float), g.to_kind(Kind::Float));
    let pool = |t: &Tensor| t.avg_pool2d([7, 7], [1, 1], [0, 0], false, true, None::<i64>);
    let (mp, mg) = (pool(&p), pool(&g));
    let cov_norm = 49.0 / 48.0;
    let vp = (pool(&(&p * &p)) - &mp * &mp) * cov_norm;
    let vg = (pool(&(&g * &g)) - &mg * &mg) * cov_norm;
    let cpg = (pool(&(&p * &g)) - &mp * &mg) * cov_norm;
    let (c1, c2) = (0.01f64.powi(2), 0.03f64.powi(2));
    let num = (&mp * &mg * 2.0 + c1) * (cpg * 2.0 + c2);
    let den = (&mp * &mp + &mg * &mg + c1) * (vp + vg + c2);
    num / den
}

pub(crate) fn psnr(a: &Tensor, b: &Tensor) -> f64 {
    let mse = (a - b).square().mean(Kind::Float).double_value(&[]);
    if mse == 0.0 { f64::INFINITY } else { 10.0 * (1.0 / mse).log10() }
}

/// Mean PSNR over the validation frames (whole frames cropped to the stride; temporal models run
/// non-overlapping windows of `window` frames); with `balance`, the mean of each dataset's mean.
pub fn validate(model: &Remover, cfg: &FitConfig, data: &Data) -> Option<f64> {
    if !cfg.balance {
        return validate_on(model, cfg, &data.val);
    }
    // Balanced: each dataset's mean counts the same (datasets without a val split left out).
    let means: Vec<f64> = data
        .val_groups
        .iter()
        .filter_map(|g| validate_on(model, cfg, &data.val[g.clone()]))
        .collect();
    (!means.is_empty()).then(|| means.iter().sum::<f64>() / means.len() as f64)
}

/// The mean PSNR over every frame of `val`.
fn validate_on(model: &Remover, cfg: &FitConfig, val: &[crate::data::Sequence]) -> Option<f64> {
    if val.is_empty() {
        return None;
    }
    let mut psnrs = Vec::new();
    tch::no_grad(|| {
        for s in val {
            let (w, h) = (s.width / 4 * 4, s.height / 4 * 4);
            let frame = |buf: &[u8], f: usize| -> Vec<f32> {
                let mut v = Vec::with_capacity(3 * w * h);
                for c in 0..3 {
                    for y in 0..h {
                        for x in 0..w {
                            v.push(buf[((f * s.height + y) * s.width + x) * 3 + c] as f32 / 255.0);
                        }
                    }
                }
                v
            };
            let step = if cfg.model.arch.is_temporal() { cfg.window } else { 1 };
            let mut f0 = 0;
            while f0 < s.frames {
                let t = step.min(s.frames - f0);
                let (mut sp, mut df) = (Vec::new(), Vec::new());
                for f in f0..f0 + t {
                    sp.extend(frame(&s.specular, f));
                    df.extend(frame(&s.diffuse, f));
                }
                let shape: Vec<i64> = if cfg.model.arch.is_temporal() {
                    vec![1, t as i64, 3, h as i64, w as i64]
                } else {
                    vec![t as i64, 3, h as i64, w as i64]
                };
                let out = model
                    .forward(&to_tensor(&shape, &sp))
                    .diffuse
                    .reshape([t as i64, 3, h as i64, w as i64]);
                let tgt = to_tensor(&[t as i64, 3, h as i64, w as i64], &df);
                for k in 0..t as i64 {
                    let p = psnr(&out.get(k), &tgt.get(k));
                    if p.is_finite() {
                        psnrs.push(p);
                    }
                }
                f0 += t;
            }
        }
    });
    (!psnrs.is_empty()).then(|| psnrs.iter().sum::<f64>() / psnrs.len() as f64)
}

/// A NaN or infinite loss stops the run; the checkpoints of the last finished epoch stay intact.
pub fn check_loss(v: f64, epoch: usize, step: usize, dir: &Path) -> anyhow::Result<()> {
    anyhow::ensure!(
        v.is_finite(),
        "epoch {epoch} step {step}: the loss is {v}; stopping with the last good checkpoint ({}) intact",
        dir.join("last.safetensors").display()
    );
    Ok(())
}

/// A batch producer on its own thread, so that batch assembly overlaps the optimiser step.
fn prefetch(data: std::sync::Arc<Data>, cfg: &FitConfig, seed: u64, steps: usize) -> std::sync::mpsc::Receiver<(Batch, f64)> {
    let (tx, rx) = std::sync::mpsc::sync_channel(2);
    let temporal = cfg.model.arch.is_temporal();
    let (count, window) = if temporal {
        ((cfg.batch / cfg.window).max(1), cfg.window)
    } else {
        (cfg.batch, 1)
    };
    let aug = Augment {
        specular_boost: cfg.specular_boost.unwrap_or(1.0),
        glints: cfg.glints.unwrap_or(0.0),
        light_tint: cfg.light_tint.unwrap_or(0.0),
        ..Augment::new(cfg.crop)
    };
    let balance = cfg.balance;
    std::thread::spawn(move || {
        let mut rng = Rng::new(seed);
        for _ in 0..steps {
            let t0 = Instant::now();
            let draw = if balance {
                Draw::Balanced(&data.train_groups)
            } else {
                Draw::Uniform
            };
            let b = sample_with(&data.train, draw, &mut rng, count, window, temporal, aug);
            if tx.send((b, t0.elapsed().as_secs_f64() * 1e3)).is_err() {
                break;
            }
        }
    });
    rx
}

pub struct Run {
    pub dir: PathBuf,
    pub config: FitConfig,
}

pub(crate) fn write_json(path: &Path, v: &impl Serialize) -> anyhow::Result<()> {
    spade_core::atomic::write_atomic(path, serde_json::to_string_pretty(v)?.as_bytes())?;
    Ok(())
}

pub(crate) fn save_vs(vs: &nn::VarStore, path: &Path) -> anyhow::Result<()> {
    let tmp = path.with_extension("part.safetensors");
    // Channels-last weights are saved in the usual (contiguous NCHW) order.
    let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().map(|(k, v)| (k, v.contiguous())).collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    Tensor::write_safetensors(&named, &tmp)?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}

/// Train (or, with `resume`, continue) a run. Returns the final state.
pub fn fit(dir: &Path, mut cfg: FitConfig, resume: bool, quiet: bool) -> anyhow::Result<State> {
    tch::set_num_threads(cfg.threads);
    let data = std::sync::Arc::new(Data::load_mixed(&cfg.data, &cfg.mix, &cfg.materials)?);
    cfg.dataset_id = data.dataset_id.clone();
    std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
    let cfg_path = dir.join("config.json");
    // The perceptual term is on exactly when VGG16 weights are given (weight 0.1, recorded).
    cfg.loss.perceptual = if cfg.vgg_weights.is_some() { 0.1 } else { 0.0 };
    // Loaded before anything is written: a bad file leaves no run behind.
    let vgg = cfg.vgg_weights.as_deref().map(crate::vgg::Vgg16::load).transpose()?;
    let mut state = State::default();
    let mut vs = nn::VarStore::new(Device::Cpu);
    tch::manual_seed(cfg.seed as i64);
    let mut model = Remover::new(&vs.root(), &cfg.model);
    if resume {
        let saved: FitConfig = serde_json::from_str(
            &std::fs::read_to_string(&cfg_path).map_err(|e| anyhow::anyhow!("{}: {e} (nothing to resume)", cfg_path.display()))?,
        )?;
        let mut a = saved.clone();
        a.epochs = cfg.epochs;
        anyhow::ensure!(
            a == cfg,
            "{}: --resume needs the same settings as the run (only --epochs may change)",
            cfg_path.display()
        );
        state = crate::runfile::read_json(&dir.join("state.json"))?;
        crate::runfile::load_vars(&mut vs, &dir.join("last.safetensors"))?;
        state.stopped_early = false;
    } else {
        anyhow::ensure!(
            !cfg_path.exists(),
            "{}: a run already exists here; pass --resume to continue it or choose another RUN_DIR",
            dir.display()
        );
        if cfg.vgg_weights.is_none() {
            eprintln!("spade-train: no --vgg-weights given: the perceptual loss is off for this run");
        }
        if let Some(init) = &cfg.init {
            warm_start(&mut vs, &model, init)?;
        }
        write_json(&cfg_path, &cfg)?;
        let mut csv = std::fs::File::create(dir.join("epochs.csv"))?;
        writeln!(
            csv,
            "epoch,lr,train_loss,l1,highlight_l1,mask_bce,temporal,val_psnr,seconds,data_ms_per_step,step_ms"
        )?;
    }
    if !cfg.train_only.is_empty() {
        freeze_except(&vs, &cfg.train_only)?;
    }
    // After loading (checkpoints are NCHW) and before the optimiser sees the variables.
    model.set_channels_last(cfg.channels_last);
    model.bf16 = cfg.bf16;
    let mut opt = nn::Adam {
        beta1: 0.9,
        beta2: 0.999,
        wd: cfg.weight_decay,
        ..Default::default()
    }
    .build(&vs, cfg.lr)?;
    let train_frames: usize = data.train.iter().map(|s| s.frames).sum();
    let steps = if cfg.steps_per_epoch > 0 {
        cfg.steps_per_epoch
    } else {
        train_frames.div_ceil(cfg.batch)
    };
    let t_run = Instant::now();
    while state.epoch < cfg.epochs {
        let e = state.epoch; // 0-based epoch being trained
        let lr = cfg.lr * 0.5 * (1.0 + (std::f64::consts::PI * e as f64 / cfg.epochs as f64).cos());
        opt.set_lr(lr);
        let t0 = Instant::now();
        let rx = prefetch(data.clone(), &cfg, cfg.seed.wrapping_mul(1000).wrapping_add(e as u64), steps);
        let (mut sum, mut parts, mut data_ms, mut step_ms) = (0.0, [0.0f64; 4], 0.0, 0.0);
        for step in 0..steps {
            let tw = Instant::now();
            let (b, _) = rx.recv()?;
            data_ms += tw.elapsed().as_secs_f64() * 1e3; // time the optimiser waited for data
            let ts = Instant::now();
            let (sp, df) = (to_tensor(&b.shape, &b.specular), to_tensor(&b.shape, &b.diffuse));
            let l = losses_with(&model, &cfg, &sp, &df, vgg.as_ref());
            let v = l.total.double_value(&[]);
            check_loss(v, e + 1, step + 1, dir)?;
            match cfg.clip_grad_norm {
                Some(c) => opt.backward_step_clip_norm(&l.total, c),
                None => opt.backward_step(&l.total),
            }
            step_ms += ts.elapsed().as_secs_f64() * 1e3;
            sum += v;
            for (acc, p) in parts.iter_mut().zip(l.parts) {
                *acc += p;
            }
            if !quiet && std::io::IsTerminal::is_terminal(&std::io::stderr()) {
                eprint!(
                    "\r{} epoch {}/{} step {}/{} loss {:.4}   ",
                    cfg.model.arch.name(),
                    e + 1,
                    cfg.epochs,
                    step + 1,
                    steps,
                    sum / (step + 1) as f64
                );
            }
        }
        let val = validate(&model, &cfg, &data);
        let secs = t0.elapsed().as_secs_f64();
        let n = steps as f64;
        state.epoch = e + 1;
        state.seconds += secs;
        save_vs(&vs, &dir.join("last.safetensors"))?;
        let score = val.unwrap_or(-sum / n); // without a val split: lower training loss is better
        if state.best_epoch == 0 || score > state.best_val_psnr {
            state.best_val_psnr = score;
            state.best_epoch = e + 1;
            state.bad_epochs = 0;
            save_vs(&vs, &dir.join("best.safetensors"))?;
        } else {
            state.bad_epochs += 1;
        }
        let mut csv = std::fs::OpenOptions::new().append(true).open(dir.join("epochs.csv"))?;
        writeln!(
            csv,
            "{},{lr:.3e},{:.6},{:.6},{:.6},{:.6},{:.6},{},{secs:.2},{:.2},{:.2}",
            e + 1,
            sum / n,
            parts[0] / n,
            parts[1] / n,
            parts[2] / n,
            parts[3] / n,
            val.map(|v| format!("{v:.4}")).unwrap_or_default(),
            data_ms / n,
            step_ms / n
        )?;
        write_json(&dir.join("state.json"), &state)?;
        if !quiet {
            eprintln!(
                "\r{} epoch {}/{}: loss {:.4}, val PSNR {}, {secs:.1} s ({:.1} ms/step waiting for data, {:.1} ms/step computing)",
                cfg.model.arch.name(),
                e + 1,
                cfg.epochs,
                sum / n,
                val.map(|v| format!("{v:.2} dB")).unwrap_or("-".into()),
                data_ms / n,
                step_ms / n
            );
        }
        if state.bad_epochs >= cfg.patience {
            state.stopped_early = true;
            write_json(&dir.join("state.json"), &state)?;
            if !quiet {
                eprintln!(
                    "early stop: no validation gain for {} epochs; best epoch {}",
                    cfg.patience, state.best_epoch
                );
            }
            break;
        }
    }
    let _ = t_run;
    Ok(state)
}

/// Stop gradients for every variable whose name starts with none of `prefixes`; Adam then leaves
/// those untouched (no gradient, no step, no weight decay). An empty match is an error.
pub fn freeze_except(vs: &nn::VarStore, prefixes: &[String]) -> anyhow::Result<usize> {
    let mut trained = 0;
    for (name, v) in vs.variables() {
        if prefixes.iter().any(|p| name.starts_with(p.as_str())) {
            trained += v.numel();
        } else {
            let _ = v.set_requires_grad(false);
        }
    }
    anyhow::ensure!(
        trained > 0,
        "--train-only {}: no variable of this architecture has that prefix",
        prefixes.join(",")
    );
    Ok(trained)
}

/// Load the variables of `init` that exist in `vs` (same names, same shapes: a mismatch is an error
/// naming the file). Variables `init` lacks must all belong to blocks that start as identity
/// (`Network::identity_blocks`); if the LSTM is among them, its cell-input (g) gate rows are zeroed, so the cell state, and with it the LSTM's residual output, is exactly 0 and
/// the warm-started temporal network computes what the checkpoint's frame network computed. The g
/// rows still receive gradients (dL/dc = dL/dh * o), so the LSTM starts learning at the first step.
pub fn warm_start(vs: &mut nn::VarStore, model: &Remover, init: &Path) -> anyhow::Result<()> {
    // An ONNX file this project exported (a shipped model whose run is gone): its initializers,
    // read back by `export::import`, through a temporary checkpoint.
    let from_onnx = init.extension().is_some_and(|e| e == "onnx");
    let tmp = tempfile_checkpoint(init, from_onnx)?;
    let widened = widen_checkpoint(tmp.as_deref().unwrap_or(init), model, init)?;
    let loaded = vs
        .load_partial(widened.as_deref().or(tmp.as_deref()).unwrap_or(init))
        .map_err(|e| anyhow::anyhow!("--init {}: {e}", init.display()));
    for t in [&tmp, &widened].into_iter().flatten() {
        let _ = std::fs::remove_file(t);
    }
    let missing = loaded?;
    if missing.is_empty() {
        return Ok(());
    }
    // Only the blocks that start as identity may be missing (the temporal block when a temporal
    // model starts from a frame checkpoint, the context block): conv3d and context are identity by
    // construction, the LSTM's residual is zeroed below.
    let optional = model.net.identity_blocks();
    let stray: Vec<&String> = missing
        .iter()
        .filter(|n| !optional.iter().any(|p| n.starts_with(p.as_str())))
        .collect();
    anyhow::ensure!(
        stray.is_empty(),
        "--init {}: the checkpoint lacks {} variables of this architecture ({}): not a checkpoint of this network at this width",
        init.display(),
        stray.len(),
        stray.iter().take(3).map(|s| s.as_str()).collect::<Vec<_>>().join(", ")
    );
    // Only when the LSTM itself is what the checkpoint lacks (a checkpoint that has it and lacks
    // only the context block keeps its trained LSTM).
    if let Some((l, weights)) = model
        .lstm_weights()
        .filter(|(l, _)| missing.iter().any(|n| n.starts_with(&format!("{}.", l.name))))
    {
        let h = l.hidden;
        tch::no_grad(|| {
            for w in weights {
                let _ = w.narrow(0, 2 * h, h).shallow_clone().zero_();
            }
        });
    }
    Ok(())
}

/// Where the network has weights with more input channels than `src`'s (`Network::widened_inputs`:
/// the surround cue's on a checkpoint without it), `src`'s tensors with those zero-padded to the
/// network's shape, as a safetensors file in the system's temp folder; None where nothing needs it.
/// A weight of any other shape is left for the load to refuse.
fn widen_checkpoint(src: &Path, model: &Remover, init: &Path) -> anyhow::Result<Option<PathBuf>> {
    let widened = model.net.widened_inputs();
    if widened.is_empty() {
        return Ok(None);
    }
    let mut named = Tensor::read_safetensors(src).map_err(|e| anyhow::anyhow!("--init {}: {e}", init.display()))?;
    let mut changed = false;
    for (name, t) in named.iter_mut() {
        let Some((_, old)) = widened.iter().find(|(n, _)| n == name) else {
            continue;
        };
        let want = model.var(name).size();
        let have = t.size();
        if have.len() == 4 && have[1] == *old && want[1] > *old && [have[0], have[2], have[3]] == [want[0], want[2], want[3]] {
            let pad = Tensor::zeros([have[0], want[1] - old, have[2], have[3]], (t.kind(), t.device()));
            *t = Tensor::cat(&[&*t, &pad], 1);
            changed = true;
        }
    }
    if !changed {
        return Ok(None);
    }
    let path = std::env::temp_dir().join(format!("spade-init-{}-widened.safetensors", std::process::id()));
    Tensor::write_safetensors(&named, &path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(Some(path))
}

/// `init`'s weights as a safetensors file next to the system's temp folder (ONNX input only).
fn tempfile_checkpoint(init: &Path, from_onnx: bool) -> anyhow::Result<Option<PathBuf>> {
    if !from_onnx {
        return Ok(None);
    }
    let bytes = std::fs::read(init).map_err(|e| anyhow::anyhow!("--init {}: {e}", init.display()))?;
    let vs = nn::VarStore::new(Device::Cpu);
    let _ = crate::export::import(&vs.root(), &bytes).map_err(|e| anyhow::anyhow!("--init {}: {e}", init.display()))?;
    let path = std::env::temp_dir().join(format!("spade-init-{}.safetensors", std::process::id()));
    vs.save(&path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(Some(path))
}

/// A run's settings and state (config.json, state.json), without its weights.
pub fn read_run(dir: &Path) -> anyhow::Result<(FitConfig, State)> {
    let cfg: FitConfig = crate::runfile::read_json(&dir.join("config.json"))?;
    let state: State = crate::runfile::read_json(&dir.join("state.json"))?;
    Ok((cfg, state))
}

/// Load a run's model from its best (else last) checkpoint.
pub fn load_run(dir: &Path) -> anyhow::Result<(nn::VarStore, Remover, FitConfig, State)> {
    let (cfg, state) = read_run(dir)?;
    let mut vs = nn::VarStore::new(Device::Cpu);
    let model = Remover::new(&vs.root(), &cfg.model);
    let best = dir.join("best.safetensors");
    crate::runfile::load_vars(&mut vs, &if best.exists() { best } else { dir.join("last.safetensors") })?;
    Ok((vs, model, cfg, state))
}

#[cfg(test)]
mod tests {
    #[test]
    fn an_export_is_labelled_with_the_epoch_of_the_weights_it_takes() {
        let mut s = super::State {
            epoch: 6,
            best_val_psnr: 25.0,
            best_epoch: 5,
            bad_epochs: 1,
            stopped_early: false,
            seconds: 1.0,
        };
        assert_eq!(s.exported_epoch(), 5, "best.safetensors holds epoch 5, not the last one run");
        s.best_epoch = 0;
        assert_eq!(s.exported_epoch(), 6, "no best kept: the last epoch's weights");
    }
}
