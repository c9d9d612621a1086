//! spade-train: fit the frame and temporal models, export them to ONNX.

use clap::{Parser, Subcommand};
use spade_train::fit::{FitConfig, HighlightRegion, MaskMode, fit, load_run};
use spade_train::model::{Arch, TemporalBlock};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "spade-train", version, about = "Train SPADE highlight-removal models")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

// Parsed once per process: the size of the Fit variant does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Cmd {
    /// Train a model on a dataset's train split (validation on its val split).
    Fit {
        #[arg(long, value_enum)]
        arch: Arch,
        #[arg(long)]
        data: PathBuf,
        /// More datasets mixed into the training and validation sets (comma-separated).
        #[arg(long, value_delimiter = ',')]
        mix: Vec<PathBuf>,
        /// With --mix: draw each window's dataset first, each equally often (then one of its
        /// sequences), and keep the checkpoint with the best mean of the datasets' validation PSNRs.
        #[arg(long)]
        balance: bool,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 40)]
        epochs: usize,
        /// Optimiser steps per epoch (default: one pass over the training frames).
        #[arg(long, default_value_t = 0)]
        steps: usize,
        #[arg(long, default_value_t = 8)]
        window: usize,
        #[arg(long, default_value_t = 96)]
        crop: usize,
        /// Frames per batch (temporal: batch / window windows).
        #[arg(long, default_value_t = 16)]
        batch: usize,
        #[arg(long, default_value_t = 1)]
        threads: i32,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 24)]
        width: i64,
        #[arg(long, default_value_t = 2e-4)]
        lr: f64,
        #[arg(long)]
        clip_grad_norm: Option<f64>,
        /// VGG16 weights (safetensors) for the perceptual loss; without it the term is off.
        #[arg(long)]
        vgg_weights: Option<PathBuf>,
        /// Warm start from a checkpoint (e.g. RUN/best.safetensors of a frame run, or an ONNX file
        /// this project exported, such as models/frame.onnx): variables of the same name are loaded; a temporal model's LSTM starts with a zero residual.
        #[arg(long)]
        init: Option<PathBuf>,
        /// Train only variables whose names start with one of these prefixes (comma-separated,
        /// e.g. `lstm.`); the rest stay as loaded by --init.
        #[arg(long, value_delimiter = ',')]
        train_only: Vec<String>,
        /// Weight of the highlight-attention L1 term.
        #[arg(long, default_value_t = 0.5)]
        highlight_weight: f64,
        /// Where the highlight-attention L1 looks: `map` (the network's own highlight map) or
        /// `union` (the map or the pair's highlight mask, whichever is larger: the highlights the
        /// map misses weigh too).
        #[arg(long, value_enum, default_value = "map")]
        highlight_region: HighlightRegion,
        /// Weight of the mask BCE term.
        #[arg(long, default_value_t = 0.2)]
        mask_weight: f64,
        /// Weight of the highlight pixels against the others inside the mask BCE (1: the plain
        /// mean, as before): highlights cover few pixels, so the plain mean pays an unsure map
        /// for staying low.
        #[arg(long, default_value_t = 1.0)]
        mask_pos_weight: f64,
        /// Weight of the L1 of the correction at full strength, x + delta, against the target over
        /// the pair's highlight mask (the output is x + h * delta; this keeps delta the whole
        /// correction whatever the map). 0: off.
        #[arg(long, default_value_t = 0.0)]
        correction_weight: f64,
        /// Which pixels the highlight map is taught to mark (and the output may change): `brighter`
        /// (only where the specular frame is brighter, so metals are left untouched), or `changed`
        /// (wherever the pair differs, metals included; measured worse, docs/results.md try 4).
        #[arg(long, value_enum, default_value = "brighter")]
        mask_mode: MaskMode,
        /// Lay the convolutions out channels-first (NCHW) instead of the default channels-last
        /// (NHWC; the same numbers to float rounding, 1.3-1.5x faster steps on this CPU:
        /// docs/performance.md).
        #[arg(long)]
        nchw: bool,
        /// Run the convolutions in bfloat16 while training (the weights stay f32): about 2.5x
        /// faster steps on CPUs with AMX; measured in docs/performance.md and docs/results.md.
        #[arg(long)]
        bf16: bool,
        /// `--arch temporal` only: what runs across frames at the bottleneck, `lstm` (per-location
        /// bidirectional LSTM, the thesis's) or `conv3d` (two depthwise-separable 3x3x3
        /// convolutions over time and space, which can match features that moved a few pixels).
        #[arg(long, value_enum, default_value = "lstm")]
        temporal_block: TemporalBlock,
        /// Add the context block at the bottleneck: three residual 3x3 convolutions dilated 2, 4
        /// and 8 (+112 pixels of receptive field; zero-initialised, so a warm start begins as its
        /// checkpoint).
        #[arg(long)]
        context: bool,
        /// Give the gates the surround-colour cue: the colour of the surface around each pixel (a
        /// normalised Gaussian convolution of the input, sigma 3 pixels, where the highlight map
        /// is under 0.5) and its support. Its input weights start at zero, so `--init` from a
        /// model without it begins as that model.
        #[arg(long)]
        surround: bool,
        /// Add a context block to the highlight extractor: three residual 3x3 convolutions dilated
        /// 2, 4 and 8 at its half resolution, so the map sees about 34 pixels either side instead
        /// of 6 (zero-initialised, so a warm start begins as its checkpoint).
        #[arg(long)]
        hfe_context: bool,
        /// Weight of the temporal-consistency term (temporal and temporal-nolstm).
        #[arg(long, default_value_t = 0.5)]
        temporal_weight: f64,
        /// Train and validate only on these material classes (comma-separated: metallic, plastic,
        /// wood_organic, ceramic_stone, other); default: all.
        #[arg(long, value_delimiter = ',')]
        materials: Vec<String>,
        /// Weight of a 1 - SSIM term (scikit-image's 7x7 uniform SSIM of the output against the
        /// target); 0: off.
        #[arg(long, default_value_t = 0.0)]
        ssim_weight: f64,
        /// Weight of an L1 term over the pixels where the specular input is clipped (darkest
        /// channel >= 0.95), where the surface's colour must come from around the glare; 0: off.
        #[arg(long, default_value_t = 0.0)]
        saturated_weight: f64,
        /// Train on stronger highlights than the renders have: each window's specular light above
        /// its target (linear light) scaled by a gain drawn in [1, BOUND], clipped at white as a
        /// camera would (the target unchanged). 1: off.
        #[arg(long, default_value_t = 1.0)]
        specular_boost: f32,
        /// Train on synthetic glints as well: with this probability a window's input gains one to
        /// three near-white spots of light, clipped at white, over whatever surface lies there
        /// (the target unchanged), so clipped glints over saturated colours are taught to go back
        /// to the colour around them. 0: off.
        #[arg(long, default_value_t = 0.0)]
        glints: f32,
        /// Train on coloured light as well: with this probability a window's highlights (and
        /// glints) take the colour of an illuminant of 2500 to 10000 K instead of the renders'
        /// white (the target unchanged), so a warm glint is taken off whole. 0: off.
        #[arg(long, default_value_t = 0.0)]
        light_tint: f32,
        /// Weight of an L1 term between the output's and the target's chromaticity under the
        /// pair's highlight mask (the colour's proportions, whatever the brightness); 0: off.
        #[arg(long, default_value_t = 0.0)]
        chroma_weight: f64,
        #[arg(long)]
        resume: bool,
        #[arg(long, short)]
        quiet: bool,
    },
    /// Train the aligned temporal model's fusion stage on a dataset with a frame-model cache
    /// (scripts/aligned_cache.sh): neighbours warped by estimated (or exact) flow, fused.
    Fuse {
        #[arg(long)]
        data: PathBuf,
        #[arg(long, value_delimiter = ',')]
        mix: Vec<PathBuf>,
        /// The frame-model cache's name under each dataset's cache/.
        #[arg(long)]
        cache: String,
        #[arg(long, value_enum, default_value = "estimated")]
        flow: spade_train::fuse::FlowSource,
        /// `--flow learned`: the flow run (spade-train flow) that refines the flow.
        #[arg(long)]
        flow_run: Option<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        /// Without the LSTM across the candidates (the ablation).
        #[arg(long)]
        no_lstm: bool,
        /// Draw training crops from each dataset (--data and every --mix) equally often, and keep
        /// the checkpoint with the best mean over the datasets of validation PSNR; without it
        /// every sequence is drawn equally often and validation pools the frames.
        #[arg(long)]
        balance: bool,
        /// With --balance: the share of training crops drawn from the --mix datasets together
        /// (split equally among them), --data taking the rest; the checkpoint criterion weights
        /// the datasets' validation PSNR alike (default: every dataset equally often).
        #[arg(long, requires = "balance")]
        mix_share: Option<f32>,
        /// The validity channel's value where a warped neighbour is in view but failed the flow's
        /// forward-backward or photometric check: 0 masks it out of the softmax; v in (0, 1)
        /// costs its score 30 (1 - v), a prior the fusion stage can learn to overrule.
        #[arg(long, default_value_t = 0.0)]
        unchecked: f32,
        /// Estimated flow: at the centre's saturated pixels a neighbour's pixel counts without the
        /// forward-backward test, whose backward flow lands in the centre's glare, where no step
        /// had data (`spade_core::motion::waive_under_glare`).
        #[arg(long)]
        waive_under_glare: bool,
        /// The masked lower median of the neighbours under the centre's glare as one more
        /// candidate, whose weight the stage learns (`spade_core::align::with_glare_median`).
        #[arg(long)]
        median_candidate: bool,
        /// With --median-candidate: added to the median's score where it is valid, so that the
        /// stage starts as the rule under the glare and learns where to overrule it (0: none).
        #[arg(long, default_value_t = 0.0, requires = "median_candidate")]
        median_prior: f32,
        /// The candidates' agreement as two more inputs of the stage (`net::Agreement`): per
        /// pixel, the share (and the number) of the other valid candidates, not themselves under
        /// a highlight, whose colour lies within about this distance of each one's (0-1 levels,
        /// Euclidean over rgb; 0: none). Where an alignment is right the neighbours that show a
        /// point agree; where it is wrong they do not.
        #[arg(long, default_value_t = 0.0)]
        agreement: f32,
        /// --flow tvl1-plane: each neighbour also aligned by the plain chain of the same TV-L1
        /// steps (no composed planes), as more candidates valid only under the centre's glare,
        /// where the two differ: the stage learns which alignment to trust there
        /// (`spade_core::align::with_alternatives`; cached beside the flow as flow-...-chain).
        #[arg(long)]
        alternatives: bool,
        /// Each warped neighbour checked against the centre's own unsaturated texture around
        /// every pixel and made invalid where their mean difference there exceeds this (0-1
        /// levels; 0: no check; `spade_core::align::TextureCheck`).
        #[arg(long, default_value_t = 0.0)]
        check_limit: f32,
        /// With --check-limit: the radius of the window the difference is averaged over.
        #[arg(long, default_value_t = 6)]
        check_radius: usize,
        /// Weight of a loss on what the output adds to the frame model's own error per pixel
        /// (the mean of max(0, |out - target| - |estimate - target|)): a pixel made worse than
        /// the frame model had it costs more than its L1 alone (0: no such term).
        #[arg(long, default_value_t = 0.0)]
        harm_weight: f64,
        /// The rules under the centre's glare (--waive-under-glare, --median-candidate,
        /// --alternatives) take only its white pixels (every channel saturated) as glare, not a
        /// bright coloured surface saturated in one channel.
        #[arg(long)]
        white_glare: bool,
        /// Train the stage behind a gate that opens only on the centre's glare (widened by GATE
        /// pixels, feathered over 2 GATE more; `spade_core::align::Gate` with `GLARE_ONLY`, on
        /// --white-glare's mask if given): the output is the frame model's estimate everywhere
        /// else, in the loss, in validation and in the exported file (0: no gate).
        #[arg(long, default_value_t = 0)]
        gate: usize,
        /// With --gate: only glare regions at least this many pixels deep open it (0: every
        /// region; counted on the glare mask widened by 4 px, so a single saturated pixel is 5
        /// deep; `spade_core::align::Gate::depth`).
        #[arg(long, default_value_t = 0, requires = "gate")]
        gate_depth: usize,
        /// With --gate: only glare regions that touch no edge of the frame open it (what is white
        /// up to the edge is as often the world behind the scene; `spade_core::align::Gate::enclosed`).
        #[arg(long, requires = "gate")]
        gate_enclosed: bool,
        /// `--flow tvl1-plane`: under the centre's glare, move the neighbours by the plane of the
        /// surface fitted photometrically between the two frames' estimates (started from the
        /// steps' planes composed, kept where the fit back undoes it;
        /// `spade_core::motion::refined_planes`); the file exported says so (metadata
        /// `plane_refine`), and spade-infer runs it so
        #[arg(long)]
        plane_refine: bool,
        /// Lower the learning rate along a half cosine from --lr at the first step to 0 at the
        /// last, instead of --lr throughout.
        #[arg(long)]
        cosine: bool,
        #[arg(long, default_value_t = 16)]
        width: i64,
        #[arg(long, default_value_t = 2)]
        radius: usize,
        #[arg(long, default_value_t = 4)]
        epochs: usize,
        #[arg(long, default_value_t = 300)]
        steps: usize,
        #[arg(long, default_value_t = 64)]
        crop: usize,
        #[arg(long, default_value_t = 8)]
        batch: usize,
        #[arg(long, default_value_t = 1)]
        threads: i32,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 5e-4)]
        lr: f64,
        #[arg(long, default_value_t = 3.0)]
        ssim_weight: f64,
        #[arg(long, default_value_t = 1.0)]
        highlight_weight: f64,
        #[arg(long, default_value_t = 0.15)]
        drop: f32,
        /// `--flow estimated`: waive the photometric validity test where a highlight map exceeds
        /// this (0: never).
        #[arg(long, default_value_t = 0.0)]
        highlight_waiver: f32,
        #[arg(long)]
        bf16: bool,
        #[arg(long)]
        resume: bool,
        #[arg(long, short)]
        quiet: bool,
    },
    /// Train the aligned model's flow estimator (a refinement of the initial Lucas-Kanade flow)
    /// on datasets with exact flow (SPADE-2): the end-point error against the exact flow.
    Flow {
        #[arg(long)]
        data: PathBuf,
        #[arg(long, value_delimiter = ',')]
        mix: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 16)]
        width: i64,
        /// Pairs up to this many frames apart (the fusion stage's --radius).
        #[arg(long, default_value_t = 2)]
        max_offset: usize,
        #[arg(long, default_value_t = 6)]
        epochs: usize,
        #[arg(long, default_value_t = 250)]
        steps: usize,
        #[arg(long, default_value_t = 96)]
        crop: usize,
        #[arg(long, default_value_t = 8)]
        batch: usize,
        #[arg(long, default_value_t = 1)]
        threads: i32,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Adam's rate after the 200-step warm-up (a fifth of it for the last third of the
        /// epochs); at 1e-3 one batch repeated still overshoots (flownet's tests).
        #[arg(long, default_value_t = 2e-4)]
        lr: f64,
        #[arg(long)]
        bf16: bool,
        /// Refine `--flow tvl1-plane`'s chained flow between the frame model's estimates of this
        /// cache (DATA/cache/CACHE, scripts/aligned_cache.sh), as the fusion stage computes it,
        /// instead of Lucas-Kanade on the input.
        #[arg(long)]
        chain_cache: Option<String>,
        /// Train and validate on the object's pixels only (the dataset's masks).
        #[arg(long)]
        object_only: bool,
        /// The loss: the mean end-point error instead of the robust (EPE + 0.01)^0.4.
        #[arg(long)]
        plain_epe: bool,
        /// Train only on pixels whose initial flow is within this many pixels of the exact flow.
        #[arg(long)]
        max_error: Option<f32>,
        #[arg(long)]
        resume: bool,
        #[arg(long, short)]
        quiet: bool,
    },
    /// Export a flow run (spade-train flow) to ONNX.
    ExportFlow {
        run: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// Export a fusion run (spade-train fuse) to ONNX.
    ExportFusion {
        run: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// At inference, under the centre's glare (its saturated pixels), the masked lower median
        /// of the valid warped neighbours replaces the stage's output (a rule after the trained
        /// stage: `spade_core::align::glare_median`).
        #[arg(long)]
        glare_median: bool,
        /// With --glare-median: the least share of the valid neighbours that must see a pixel
        /// unsaturated (0: no check; `spade_core::align::GlareRule::cover`).
        #[arg(long, default_value_t = 0.0, requires = "glare_median")]
        glare_cover: f32,
        /// With --glare-median: the most the fill may differ in luma from the estimate around a
        /// region's edge (inf: no check; `spade_core::align::GlareRule::edge`).
        #[arg(long, default_value_t = f32::INFINITY, requires = "glare_median")]
        glare_edge: f32,
        /// At inference the output may differ from the frame model's estimate only where that
        /// changed the input by --gate-change or more or the input is saturated, widened by
        /// GATE pixels and feathered over 2 GATE more (0: no gate; `spade_core::align::Gate`).
        #[arg(long, default_value_t = 0)]
        gate: usize,
        /// With --gate: the change (largest channel, 0-1) that opens the gate.
        #[arg(long, default_value_t = spade_core::align::Gate::CHANGE)]
        gate_change: f32,
        /// Only glare regions at least this many pixels deep open the gate (0: every region;
        /// counted on the glare mask widened by 4 px, so a single saturated pixel is 5 deep;
        /// `spade_core::align::Gate::depth`): with --gate a new gate, without it the run's own
        /// training gate with this depth.
        #[arg(long)]
        gate_depth: Option<usize>,
        /// Only glare regions that touch no edge of the frame open the gate
        /// (`spade_core::align::Gate::enclosed`): with --gate a new gate, without it the run's own
        /// training gate made so.
        #[arg(long)]
        gate_enclosed: bool,
        /// Run a stage trained on the exact flow on `tvl1-plane`'s estimated flow instead, the
        /// forward-backward test waived under the centre's glare (metadata `flow` = tvl1-plane,
        /// `trained_on_flow` = exact): what it does when its candidates are only as good as the
        /// video's own flow gives them.
        #[arg(long)]
        on_estimated_flow: bool,
        /// With the waiver under glare on `tvl1-plane`: waive only in the glare regions whose
        /// ring the composed plane explains within this many pixels of the chained dense flow
        /// (`spade_core::motion::explained_blind`; metadata `waive_fit`).
        #[arg(long)]
        waive_fit: Option<f32>,
        /// At inference each warped neighbour is checked against the centre's own unsaturated
        /// texture and made invalid where their mean difference around a pixel exceeds this
        /// (`spade_core::align::TextureCheck`; metadata `check_limit`): overrides the run's own
        /// (0: no check, even if the run was trained with one).
        #[arg(long)]
        check_limit: Option<f32>,
        /// With --check-limit: the window's radius (default: the run's, or 6).
        #[arg(long, requires = "check_limit")]
        check_radius: Option<usize>,
        /// At inference the rules under the centre's glare take only its white pixels (every
        /// channel saturated) as glare (metadata `glare_mask` = `white`), whether or not the run
        /// was trained so.
        #[arg(long)]
        white_glare: bool,
        /// `tvl1-plane`: at inference every neighbour is invalid in the centre's glare regions
        /// whose ring the composed plane does not explain within this many pixels of the chained
        /// dense flow (`spade_core::motion::explained_blind`; metadata `plane_check`).
        #[arg(long)]
        plane_check: Option<f32>,
        /// `tvl1-plane`: at inference a neighbour is invalid in each of the centre's enclosed
        /// glare regions whose own motion to it (its shape found again in the neighbour's glare)
        /// is more than this share of the frame's short side off the plane the neighbour is moved
        /// by there (`spade_core::motion::off_plane_regions`; metadata `region_check`): a white
        /// object's face, not a glare. 0.0625 in the shipped stage (docs/aligned.md).
        #[arg(long)]
        region_check: Option<f32>,
        /// Export the last epoch's weights (`last.safetensors`) instead of the best one's; the
        /// file's `training_epochs` says that epoch.
        #[arg(long)]
        last: bool,
    },
    /// Print a model card (markdown) for a run: data, every setting, epochs, wall time, size, cost.
    Card { run: PathBuf },
    /// Export a run's best checkpoint to ONNX.
    Export {
        run: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// The frame side spade-infer's working resolution aims at (default: the training data's
        /// own, e.g. 256 for SPADE-2); for a model trained on a mix of sizes.
        #[arg(long)]
        working_side: Option<usize>,
    },
}

/// The checkout's short commit (empty outside git).
fn commit() -> String {
    std::process::Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .output()
        .ok()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default()
}

fn main() -> ExitCode {
    let r = match Cli::parse().cmd {
        Cmd::Fit {
            arch,
            data,
            mix,
            balance,
            out,
            epochs,
            steps,
            window,
            crop,
            batch,
            threads,
            seed,
            width,
            lr,
            clip_grad_norm,
            vgg_weights,
            init,
            train_only,
            highlight_weight,
            highlight_region,
            mask_weight,
            mask_pos_weight,
            correction_weight,
            mask_mode,
            nchw,
            bf16,
            temporal_block,
            context,
            surround,
            hfe_context,
            temporal_weight,
            ssim_weight,
            saturated_weight,
            specular_boost,
            glints,
            light_tint,
            chroma_weight,
            materials,
            resume,
            quiet,
        } => (|| {
            let mut cfg = FitConfig::new(arch, &data);
            cfg.epochs = epochs;
            cfg.steps_per_epoch = steps;
            cfg.window = window;
            cfg.crop = crop;
            cfg.batch = batch;
            cfg.threads = threads;
            cfg.seed = seed;
            cfg.model.width = width;
            cfg.model.hfe_width = (width / 2).max(2);
            anyhow::ensure!(
                arch == Arch::Temporal || temporal_block == TemporalBlock::Lstm,
                "--temporal-block conv3d: only --arch temporal has a temporal block"
            );
            cfg.model.temporal_block = temporal_block;
            cfg.model.context = context;
            cfg.model.surround = surround;
            cfg.model.hfe_context = hfe_context;
            cfg.lr = lr;
            cfg.clip_grad_norm = clip_grad_norm;
            for (name, w) in [
                ("--highlight-weight", highlight_weight),
                ("--mask-weight", mask_weight),
                ("--temporal-weight", temporal_weight),
                ("--ssim-weight", ssim_weight),
                ("--saturated-weight", saturated_weight),
                ("--chroma-weight", chroma_weight),
                ("--mask-pos-weight", mask_pos_weight),
                ("--correction-weight", correction_weight),
            ] {
                anyhow::ensure!(w.is_finite() && w >= 0.0, "{name} {w}: a loss weight must be finite and >= 0");
            }
            cfg.loss.highlight_l1 = highlight_weight;
            cfg.loss.highlight_region = highlight_region;
            cfg.loss.mask_bce = mask_weight;
            cfg.loss.mask_pos_weight = mask_pos_weight;
            cfg.loss.correction = correction_weight;
            cfg.loss.temporal = temporal_weight;
            cfg.loss.ssim = ssim_weight;
            cfg.loss.saturated = saturated_weight;
            cfg.loss.chroma = chroma_weight;
            anyhow::ensure!(
                specular_boost.is_finite() && (1.0..=16.0).contains(&specular_boost),
                "--specular-boost {specular_boost}: the gain's bound must be between 1 (off) and 16"
            );
            cfg.specular_boost = (specular_boost > 1.0).then_some(specular_boost);
            anyhow::ensure!(
                glints.is_finite() && (0.0..=1.0).contains(&glints),
                "--glints {glints}: a probability, between 0 (off) and 1"
            );
            cfg.glints = (glints > 0.0).then_some(glints);
            anyhow::ensure!(
                light_tint.is_finite() && (0.0..=1.0).contains(&light_tint),
                "--light-tint {light_tint}: a probability, between 0 (off) and 1"
            );
            cfg.light_tint = (light_tint > 0.0).then_some(light_tint);
            cfg.materials = materials
                .iter()
                .map(|m| m.parse().map_err(|e| anyhow::anyhow!("--materials {m}: {e}")))
                .collect::<anyhow::Result<_>>()?;
            cfg.mask_mode = mask_mode;
            cfg.channels_last = !nchw;
            cfg.bf16 = bf16;
            if let Some(i) = &init {
                anyhow::ensure!(i.is_file(), "--init {}: no such checkpoint file", i.display());
            }
            cfg.init = init;
            anyhow::ensure!(
                !balance || !mix.is_empty(),
                "--balance draws from --data and every --mix equally often: give --mix"
            );
            cfg.mix = mix;
            cfg.balance = balance;
            cfg.train_only = train_only;
            if let Some(v) = &vgg_weights {
                anyhow::ensure!(v.is_file(), "--vgg-weights {}: no such file", v.display());
            }
            cfg.vgg_weights = vgg_weights;
            let s = fit(&out, cfg, resume, quiet)?;
            eprintln!(
                "spade-train: {} epochs in {:.0} s, best epoch {} (val {:.2}){}; checkpoints in {}",
                s.epoch,
                s.seconds,
                s.best_epoch,
                s.best_val_psnr,
                if s.stopped_early { ", stopped early" } else { "" },
                out.display()
            );
            Ok(())
        })(),
        Cmd::Fuse {
            data,
            mix,
            cache,
            flow,
            out,
            no_lstm,
            balance,
            mix_share,
            unchecked,
            waive_under_glare,
            median_candidate,
            median_prior,
            agreement,
            alternatives,
            check_limit,
            check_radius,
            harm_weight,
            white_glare,
            gate,
            gate_depth,
            gate_enclosed,
            plane_refine,
            cosine,
            width,
            radius,
            epochs,
            steps,
            crop,
            batch,
            threads,
            seed,
            lr,
            ssim_weight,
            highlight_weight,
            drop,
            highlight_waiver,
            flow_run,
            bf16,
            resume,
            quiet,
        } => (|| {
            anyhow::ensure!(
                flow.learned() == flow_run.is_some(),
                "--flow-run goes with --flow learned or tvl1-plane-learned, and only with them"
            );
            anyhow::ensure!(
                highlight_waiver == 0.0 || flow == spade_train::fuse::FlowSource::Estimated,
                "--highlight-waiver goes with --flow estimated (--flow model waives the photometric test where a frame is unsure, by itself)"
            );
            anyhow::ensure!(
                !(waive_under_glare && flow == spade_train::fuse::FlowSource::Exact),
                "--waive-under-glare goes with an estimated flow (the exact flow is trusted where Blender wrote a vector)"
            );
            anyhow::ensure!(
                !alternatives || flow == spade_train::fuse::FlowSource::Tvl1Plane,
                "--alternatives goes with --flow tvl1-plane (its plain chain is the second alignment)"
            );
            anyhow::ensure!(
                !plane_refine || flow == spade_train::fuse::FlowSource::Tvl1Plane,
                "--plane-refine goes with --flow tvl1-plane (it refines that flow's composed planes)"
            );
            anyhow::ensure!(radius >= 1, "--radius {radius}: at least one neighbour each side");
            anyhow::ensure!(
                check_limit.is_finite() && check_limit >= 0.0,
                "--check-limit {check_limit}: a mean colour difference (0-1 levels), 0 or more"
            );
            anyhow::ensure!(
                harm_weight.is_finite() && harm_weight >= 0.0,
                "--harm-weight {harm_weight}: a loss weight, 0 or more"
            );
            anyhow::ensure!(
                check_limit == 0.0 || check_radius >= 1,
                "--check-radius {check_radius}: a window of at least one pixel's radius"
            );
            anyhow::ensure!(median_prior.is_finite(), "--median-prior {median_prior}: a finite score");
            anyhow::ensure!(
                agreement == 0.0 || (agreement.is_finite() && agreement >= 0.01),
                "--agreement {agreement}: a colour distance of 0.01 or more (0-1 levels), or 0 for none"
            );
            anyhow::ensure!((0.0..1.0).contains(&drop), "--drop {drop}: a probability below 1");
            if let Some(m) = mix_share {
                anyhow::ensure!(
                    m > 0.0 && m < 1.0,
                    "--mix-share {m}: the --mix datasets' share of the crops, above 0 and below 1"
                );
                anyhow::ensure!(!mix.is_empty(), "--mix-share {m}: give --mix");
            }
            anyhow::ensure!(
                (0.0..1.0).contains(&unchecked),
                "--unchecked {unchecked}: from 0 (masked) to below 1 (as valid)"
            );
            let cfg = spade_train::fuse::FuseConfig {
                fusion: spade_train::model::FusionConfig {
                    width,
                    lstm: !no_lstm,
                    median_prior,
                    agreement,
                },
                data,
                mix,
                cache,
                flow,
                radius,
                epochs,
                steps_per_epoch: steps,
                crop,
                batch,
                threads,
                seed,
                lr,
                ssim_weight,
                highlight_weight,
                drop,
                bf16,
                dataset_id: String::new(),
                highlight_waiver,
                flow_run,
                balance,
                mix_share: mix_share.unwrap_or(0.0),
                unchecked,
                waive_under_glare,
                median_candidate,
                alternatives,
                check_limit,
                check_radius: if check_limit > 0.0 { check_radius } else { 0 },
                harm_weight,
                white_glare,
                gate,
                gate_depth,
                gate_enclosed,
                plane_refine,
                cosine,
            };
            let s = spade_train::fuse::fit_fusion(&out, cfg, resume, quiet)?;
            eprintln!(
                "spade-train: {} epochs in {:.0} s, best epoch {} (val {:.2}); checkpoints in {}",
                s.epoch,
                s.seconds,
                s.best_epoch,
                s.best_val_psnr,
                out.display()
            );
            Ok(())
        })(),
        Cmd::Flow {
            data,
            mix,
            out,
            width,
            max_offset,
            epochs,
            steps,
            crop,
            batch,
            threads,
            seed,
            lr,
            bf16,
            chain_cache,
            object_only,
            plain_epe,
            max_error,
            resume,
            quiet,
        } => (|| {
            anyhow::ensure!(max_offset >= 1, "--max-offset {max_offset}: at least 1");
            let cfg = spade_train::flownet::FlowFitConfig {
                width,
                data,
                mix,
                max_offset,
                epochs,
                steps_per_epoch: steps,
                crop,
                batch,
                threads,
                seed,
                lr,
                bf16,
                dataset_id: String::new(),
                chain_cache,
                object_only,
                plain_epe,
                max_error,
            };
            let s = spade_train::flownet::fit_flow(&out, cfg, resume, quiet)?;
            eprintln!(
                "spade-train: {} epochs in {:.0} s, best epoch {} (val EPE {:.3} px, initial flow {:.3}); checkpoints in {}",
                s.epoch,
                s.seconds,
                s.best_epoch,
                s.best_val_epe,
                s.init_val_epe,
                out.display()
            );
            Ok(())
        })(),
        Cmd::ExportFlow { run, out } => (|| {
            let (_vs, model, cfg, state, _) = spade_train::flownet::load_flow_run(&run)?;
            let meta = spade_train::export::Metadata {
                training_data: cfg.dataset_id.clone(),
                epochs: state.best_epoch,
                window: (2 * cfg.max_offset + 1) as i64,
                commit: commit(),
                training_resolution: None,
            };
            let bytes = spade_train::export::export_flow(&model, &meta, cfg.max_offset);
            spade_core::atomic::write_atomic(&out, &bytes)?;
            eprintln!("spade-train: exported the flow refinement to {}", out.display());
            Ok(())
        })(),
        Cmd::ExportFusion {
            run,
            out,
            glare_median,
            glare_cover,
            glare_edge,
            gate,
            gate_change,
            gate_depth,
            gate_enclosed,
            on_estimated_flow,
            waive_fit,
            check_limit,
            check_radius,
            white_glare,
            plane_check,
            region_check,
            last,
        } => (|| {
            anyhow::ensure!(
                gate_change.is_finite() && gate_change >= 0.0,
                "--gate-change {gate_change}: a change in 0-1 levels, 0 or more"
            );
            anyhow::ensure!(
                (0.0..=1.0).contains(&glare_cover),
                "--glare-cover {glare_cover}: a share from 0 to 1"
            );
            anyhow::ensure!(
                glare_edge >= 0.0,
                "--glare-edge {glare_edge}: a luma difference, 0 or more (inf: no check)"
            );
            let glare_median = glare_median.then_some(spade_core::align::GlareRule {
                cover: glare_cover,
                edge: glare_edge,
                ..spade_core::align::GlareRule::SPREAD_ONLY
            });
            let (_vs, model, cfg, state) = spade_train::fuse::load_fusion_checkpoint(&run, last)?;
            let meta = spade_train::export::Metadata {
                training_data: cfg.dataset_id.clone(),
                epochs: state.exported_epoch(),
                window: (2 * cfg.radius + 1) as i64,
                commit: commit(),
                training_resolution: None,
            };
            let mut recipe = spade_train::export::CandidateRecipe {
                glare_median,
                // A stage trained behind a gate keeps it unless --gate gives another.
                gate: (gate > 0)
                    .then_some(spade_core::align::Gate {
                        radius: gate,
                        change: gate_change,
                        depth: 0,
                        enclosed: false,
                    })
                    .or(cfg.training_gate())
                    .map(|g| spade_core::align::Gate {
                        depth: gate_depth.unwrap_or(g.depth),
                        enclosed: g.enclosed || gate_enclosed,
                        ..g
                    }),
                waive_fit,
                ..spade_train::export::CandidateRecipe::of(&cfg)
            };
            anyhow::ensure!(
                !gate_enclosed || recipe.gate.is_some(),
                "--gate-enclosed: no gate to make so (give --gate, or export a run trained behind one)"
            );
            recipe.white_glare |= white_glare;
            // The flow the file will run on, before the checks that depend on it.
            if on_estimated_flow {
                anyhow::ensure!(
                    cfg.flow == spade_train::fuse::FlowSource::Exact,
                    "{}: --on-estimated-flow is for a stage trained on the exact flow; this one was trained on `{}`",
                    run.display(),
                    cfg.flow.name()
                );
                recipe.trained_on = Some(recipe.flow);
                recipe.flow = spade_train::fuse::FlowSource::Tvl1Plane.name();
                recipe.waive_under_glare = true;
            }
            if let Some(tol) = plane_check {
                anyhow::ensure!(
                    tol.is_finite() && tol >= 0.0,
                    "--plane-check {tol}: a distance in pixels, 0 or more"
                );
                anyhow::ensure!(
                    recipe.flow == "tvl1-plane",
                    "--plane-check tests tvl1-plane's composed planes; {} has flow `{}`",
                    run.display(),
                    recipe.flow
                );
                recipe.plane_check = Some(tol);
            }
            if let Some(share) = region_check {
                anyhow::ensure!(
                    share > 0.0 && share <= 1.0,
                    "--region-check {share}: a share of the frame's short side, more than 0 and at most 1"
                );
                anyhow::ensure!(
                    recipe.flow == "tvl1-plane",
                    "--region-check tests tvl1-plane's planes; {} has flow `{}`",
                    run.display(),
                    recipe.flow
                );
                recipe.region_check = Some(share);
            }
            if let Some(limit) = check_limit {
                anyhow::ensure!(
                    limit.is_finite() && limit >= 0.0,
                    "--check-limit {limit}: a mean colour difference (0-1 levels), 0 or more"
                );
                let radius = check_radius.or(recipe.texture_check.map(|c| c.radius)).unwrap_or(6);
                anyhow::ensure!(radius >= 1, "--check-radius {radius}: a window of at least one pixel's radius");
                recipe.texture_check = (limit > 0.0).then_some(spade_core::align::TextureCheck { radius, limit });
            }
            anyhow::ensure!(
                !(recipe.alternatives && recipe.waive_fit.is_some()),
                "{}: --waive-fit limits one alignment's waiver; this run has two (alternatives)",
                run.display()
            );
            if let Some(tol) = waive_fit {
                anyhow::ensure!(tol.is_finite() && tol >= 0.0, "--waive-fit {tol}: a distance in pixels, 0 or more");
                anyhow::ensure!(
                    recipe.waive_under_glare && recipe.flow == "tvl1-plane",
                    "--waive-fit limits the waiver under glare of `tvl1-plane`; {} has flow `{}`{}",
                    run.display(),
                    recipe.flow,
                    if recipe.waive_under_glare { "" } else { " and no waiver" }
                );
            }
            let bytes = spade_train::export::export_fusion(&model, &meta, &recipe);
            spade_core::atomic::write_atomic(&out, &bytes)?;
            eprintln!(
                "spade-train: exported {} ({} flow{}) to {}",
                cfg.fusion.arch_name(),
                recipe.flow,
                recipe.trained_on.map(|f| format!(", trained on {f}")).unwrap_or_default(),
                out.display()
            );
            Ok(())
        })(),
        Cmd::Card { run } => spade_train::card::card(&run).map(|c| print!("{c}")),
        Cmd::Export { run, out, working_side } => (|| {
            let (_vs, model, cfg, state) = load_run(&run)?;
            if let Some(w) = working_side {
                anyhow::ensure!(
                    (16..=4096).contains(&w),
                    "--working-side {w}: expected a frame side of 16 to 4096 pixels"
                );
            }
            let commit = commit();
            let meta = spade_train::export::Metadata {
                training_data: cfg.dataset_id.clone(),
                epochs: state.exported_epoch(),
                window: cfg.window as i64,
                commit,
                training_resolution: working_side,
            };
            let bytes = spade_train::export::export(&model, &meta);
            spade_core::atomic::write_atomic(&out, &bytes)?;
            let (p, m) = model.cost(128, 128);
            eprintln!(
                "spade-train: exported {} ({} parameters, {:.3} GMAC per 128x128 frame) to {}",
                cfg.model.arch.name(),
                p,
                m as f64 / 1e9,
                out.display()
            );
            Ok(())
        })(),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("spade-train: error: {}", spade_core::error::describe(e.as_ref()));
            ExitCode::from(2)
        }
    }
}
