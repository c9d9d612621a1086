//! spade-report: score predictions against ground truth and report the thesis tables.

use anyhow::Context;
use clap::{Parser, Subcommand};
use spade_core::FrameSource;
use spade_core::flow::Flow;
use spade_core::folder::ImageFolder;
use spade_metrics::SsimKind;
use spade_metrics::report::{Format, GroupBy, build, load_all};
use spade_metrics::score::SequenceScorer;
use spade_report::eval::{EvalOptions, eval_method};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "spade-report",
    version,
    about = "SPADE metrics and reports",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
    #[command(flatten)]
    report: ReportArgs,
}

/// `spade-report [--results R] [--data D] --by ...`: tables from cached results.
#[derive(clap::Args)]
struct ReportArgs {
    /// Results folder written by `spade-report eval`.
    #[arg(long, default_value = "results")]
    results: PathBuf,
    /// Only the results of this dataset (its manifest's dataset_id).
    #[arg(long)]
    data: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "none")]
    by: GroupBy,
    #[arg(long, value_enum, default_value = "table")]
    format: Format,
    /// Also write PNG charts into this folder.
    #[arg(long)]
    plots: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run methods over a dataset split and cache per-frame results (resumes if interrupted).
    Eval(EvalArgs),
    /// Score one sequence: per-frame and per-sequence metrics.
    Score {
        /// Predicted frames: a folder of numbered frames or a video.
        #[arg(long)]
        pred: PathBuf,
        /// Ground-truth (diffuse) frames.
        #[arg(long)]
        target: PathBuf,
        /// Input (specular) frames: enables the highlight error.
        #[arg(long)]
        input: Option<PathBuf>,
        /// Folder of flow EXRs (spade-core flow convention): enables the warping error.
        #[arg(long)]
        flow: Option<PathBuf>,
        /// Use the Gaussian 11x11 SSIM of Wang et al. instead of scikit-image's default.
        #[arg(long)]
        gaussian_ssim: bool,
        #[arg(long)]
        json: bool,
    },
    /// Paired differences A - B over the sequences both methods scored (95% interval of the mean
    /// difference, the tables' bootstrap; how many sequences A is better on), as markdown.
    Paired {
        #[arg(long, default_value = "results")]
        results: PathBuf,
        /// Only the results of this dataset.
        #[arg(long)]
        data: Option<PathBuf>,
        /// Pairs A:B added to the default ones (the shipped models, try and engine variants).
        pairs: Vec<String>,
        /// Only the pairs given, not the default ones as well.
        #[arg(long, requires = "pairs")]
        only: bool,
        /// One table per group (material, metal, motion, object, scene, glare), as the tables'.
        #[arg(long, value_enum, default_value = "none")]
        by: GroupBy,
    },
    /// What one class would have to reach for METHOD's unpaired interval to clear BASELINE's
    /// (a what-if on the results, not a result), for PSNR and SSIM, as markdown.
    Separation {
        #[arg(long, default_value = "results")]
        results: PathBuf,
        #[arg(long)]
        data: Option<PathBuf>,
        #[arg(long, default_value = "frame")]
        method: String,
        #[arg(long, default_value = "identity")]
        baseline: String,
        #[arg(long, default_value = "metallic")]
        class: String,
    },
    /// Methods on real footage, where there is no ground truth: the share of saturated pixels
    /// removed, the change away from highlight candidates (PSNR against the input), flicker along
    /// the input's own estimated flow, and ms per frame (spade_report::realworld).
    Realworld(RealworldArgs),
    /// The working-resolution check (docs/resolution.md): the same scenes rendered at several
    /// sizes, scored by `eval` with and without `--scale auto`; the first DATA is the training
    /// size every other render is paired with, scene by scene.
    Resolution {
        #[arg(long, default_value = "results")]
        results: PathBuf,
        /// The renders' dataset folders, the training size first.
        #[arg(required = true, num_args = 2..)]
        data: Vec<PathBuf>,
    },
    /// An ORACLE bound, not a method: METAL's records on metallic sequences, OTHER's on the rest,
    /// chosen by the ground-truth label, written as OUT/DATASET_ID/LABEL.jsonl.
    OracleRoute {
        #[arg(long, default_value = "results")]
        results: PathBuf,
        #[arg(long)]
        metal: String,
        #[arg(long)]
        other: String,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        label: String,
    },
}

fn dataset_id(data: Option<&PathBuf>) -> anyhow::Result<Option<String>> {
    Ok(data.map(spade_core::dataset::Manifest::load).transpose()?.map(|m| m.dataset_id))
}

fn paired(results: PathBuf, data: Option<PathBuf>, pairs: Vec<String>, only: bool, by: GroupBy) -> anyhow::Result<()> {
    use spade_metrics::analysis::{default_pairs, paired_markdown};
    let records = spade_metrics::report::load_results(&results, dataset_id(data.as_ref())?.as_deref())?;
    let mut methods: Vec<String> = records.iter().map(|r| r.method.clone()).collect();
    methods.sort();
    methods.dedup();
    let mut extra = Vec::new();
    for p in &pairs {
        let (a, b) = p
            .split_once(':')
            .filter(|(a, b)| methods.iter().any(|m| m == a) && methods.iter().any(|m| m == b))
            .with_context(|| {
                format!(
                    "{p}: expected A:B, two methods with results in {} (have: {})",
                    results.display(),
                    methods.join(", ")
                )
            })?;
        extra.push((a.to_string(), b.to_string()));
    }
    let pairs = if only { extra } else { default_pairs(&methods, &extra) };
    if by == GroupBy::None {
        print!("{}", paired_markdown(&records, &pairs));
        return Ok(());
    }
    let mut groups: Vec<String> = records.iter().map(|r| spade_metrics::report::group_key(r, by)).collect();
    groups.sort();
    groups.dedup();
    for g in groups {
        let sub: Vec<_> = records
            .iter()
            .filter(|r| spade_metrics::report::group_key(r, by) == g)
            .cloned()
            .collect();
        let n: std::collections::BTreeSet<&str> = sub.iter().map(|r| r.sequence.as_str()).collect();
        println!("\n{g} ({} sequences)\n", n.len());
        print!("{}", paired_markdown(&sub, &pairs));
    }
    Ok(())
}

fn separation(results: PathBuf, data: Option<PathBuf>, method: String, baseline: String, class: String) -> anyhow::Result<()> {
    use spade_metrics::analysis::{separation, separation_markdown};
    let class: spade_core::dataset::MaterialClass = class.parse().map_err(|e| anyhow::anyhow!("--class {class}: {e}"))?;
    let records = spade_metrics::report::load_results(&results, dataset_id(data.as_ref())?.as_deref())?;
    let table = separation(&records, &method, &baseline, class).with_context(|| results.display().to_string())?;
    print!(
        "{}",
        separation_markdown(&results.display().to_string(), &method, &baseline, class, &table)
    );
    Ok(())
}

fn oracle_route(results: PathBuf, metal: String, other: String, out: PathBuf, label: String) -> anyhow::Result<()> {
    use spade_metrics::records::{Record, read_records};
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(&results)
        .with_context(|| results.display().to_string())?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    anyhow::ensure!(!dirs.is_empty(), "{}: no dataset folders of results", results.display());
    for d in dirs {
        let file = |m: &str| d.join(format!("{m}.jsonl"));
        for m in [&metal, &other] {
            anyhow::ensure!(file(m).exists(), "{}: need {metal}.jsonl and {other}.jsonl", d.display());
        }
        let routed =
            spade_metrics::analysis::oracle_route(&read_records(&file(&metal))?, &read_records(&file(&other))?, &label, &metal, &other);
        let ds = d.file_name().context("a dataset folder")?;
        let dst = out.join(ds).join(format!("{label}.jsonl"));
        std::fs::create_dir_all(dst.parent().unwrap()).with_context(|| dst.display().to_string())?;
        let mut text = String::new();
        for r in &routed {
            text.push_str(&serde_json::to_string(r)?);
            text.push('\n');
        }
        // Written whole under a temporary name, then renamed: never a torn results file.
        let tmp = dst.with_extension(format!("jsonl.part-{}", std::process::id()));
        std::fs::write(&tmp, text)
            .and_then(|_| std::fs::rename(&tmp, &dst))
            .with_context(|| dst.display().to_string())?;
        let n = routed.iter().filter(|r| matches!(r, Record::Sequence(_))).count();
        println!("{}: {n} sequences", dst.display());
    }
    Ok(())
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map(|v| format!("{v:.4}")).unwrap_or_else(|| "-".into())
}

fn score(pred: PathBuf, target: PathBuf, input: Option<PathBuf>, flow: Option<PathBuf>, gaussian: bool, json: bool) -> anyhow::Result<()> {
    let mut preds = FrameSource::open(&pred)?;
    let mut targets = FrameSource::open(&target)?;
    let mut inputs = input.as_ref().map(FrameSource::open).transpose()?;
    let flows = flow.as_ref().map(ImageFolder::open).transpose()?;
    let kind = if gaussian { SsimKind::Gaussian11 } else { SsimKind::Uniform7 };
    let mut scorer = SequenceScorer::new(kind);
    let mut i = 0usize;
    loop {
        let (p, g) = match (preds.next(), targets.next()) {
            (None, None) => break,
            (Some(p), Some(g)) => (p?, g?),
            (p, _) => anyhow::bail!(
                "{} has {} frames, {} has more",
                if p.is_none() { pred.display() } else { target.display() },
                i,
                if p.is_none() { target.display() } else { pred.display() }
            ),
        };
        let inp = match inputs.as_mut() {
            Some(s) => Some(
                s.next()
                    .ok_or_else(|| anyhow::anyhow!("{}: ends at frame {i}", input.as_ref().unwrap().display()))??,
            ),
            None => None,
        };
        let fl = match &flows {
            Some(f) => {
                let path = f
                    .files()
                    .get(i)
                    .ok_or_else(|| anyhow::anyhow!("{}: no flow for frame {i}", f.dir().display()))?;
                Some(Flow::read(path)?)
            }
            None => None,
        };
        scorer
            .push(p, g, inp.as_ref(), fl)
            .map_err(|e| anyhow::anyhow!("{}: {e}", pred.display()))?;
        i += 1;
    }
    anyhow::ensure!(i > 0, "{}: no frames", pred.display());
    let seq = scorer.finish();
    if json {
        println!("{}", serde_json::json!({"frames": scorer.frames(), "sequence": seq}));
    } else {
        println!("{:>6} {:>9} {:>7} {:>9}", "frame", "PSNR", "SSIM", "HL err");
        for f in scorer.frames() {
            println!("{:>6} {:>9.3} {:>7.4} {:>9}", f.index, f.psnr, f.ssim, fmt_opt(f.highlight_error));
        }
        println!(
            "sequence: {} frames, PSNR {:.3} dB{}, SSIM {:.4} ({:?}), TC {}, TC vs target {}, warping {}, highlight {}",
            seq.frames,
            seq.psnr,
            if seq.psnr_infinite_frames > 0 {
                format!(" ({} identical frames left out)", seq.psnr_infinite_frames)
            } else {
                String::new()
            },
            seq.ssim,
            seq.ssim_kind,
            fmt_opt(seq.temporal_consistency),
            fmt_opt(seq.temporal_consistency_vs_target),
            fmt_opt(seq.warping_error),
            fmt_opt(seq.highlight_error),
        );
    }
    Ok(())
}

#[derive(clap::Args)]
struct EvalArgs {
    #[arg(long)]
    data: PathBuf,
    #[arg(long, default_value = "test")]
    split: String,
    /// Comma-separated: identity, yang2010, frame, temporal (embedded models), or
    /// LABEL[:WINDOW]=MODEL.onnx, e.g. temporal-nolstm=runs/nolstm.onnx or temporal:4=models/temporal.onnx.
    #[arg(long, default_value = "identity,yang2010")]
    methods: String,
    /// Window and overlap for temporal models.
    #[arg(long, default_value_t = 8)]
    window: usize,
    #[arg(long, default_value_t = 2)]
    overlap: usize,
    #[arg(long, default_value = "results")]
    out: PathBuf,
    #[arg(long)]
    quiet: bool,
    /// Engine for the models: ort | openvino. Results of another engine than ort are filed
    /// under LABEL-openvino-PRECISION.
    #[arg(long, default_value = "ort")]
    backend: String,
    /// f32 | bf16 (OpenVINO only).
    #[arg(long, default_value = "f32")]
    precision: String,
    /// The frame model aligned methods (labels starting with `aligned`, MODEL their fusion stage)
    /// start from (default: the embedded frame model).
    #[arg(long)]
    frame_model: Option<PathBuf>,
    /// The learned flow refinement (spade-train export-flow) for aligned methods whose fusion
    /// stage was trained on it (others ignore it).
    #[arg(long)]
    flow_model: Option<PathBuf>,
    /// Run the models at a working resolution: auto (from the frame size and the model's training
    /// resolution) or a factor in (0, 1]; results are filed under LABEL-scale-S.
    #[arg(long)]
    scale: Option<String>,
    /// Leave out tiles with no pixel reaching THRESHOLD (spade-infer's sparse tiles); results
    /// are filed under LABEL-sparse-T.
    #[arg(long)]
    sparse: Option<f32>,
    /// Aligned methods: only glare regions at least PX pixels deep open the gate, instead of the
    /// fusion file's depth (spade-infer --gate-depth); results are filed under LABEL-gate-depth-PX.
    #[arg(long, value_name = "PX")]
    gate_depth: Option<usize>,
    /// Aligned methods on tvl1-plane: the composed plane under the glare refined photometrically
    /// (spade-infer --plane-refine); results are filed under LABEL-plane-refine.
    #[arg(long)]
    plane_refine: bool,
    /// Models: the pixels under the highlights the model dimmed take the surrounding surface's
    /// colour (spade-infer's default, `--no-recolour` there); results are filed under
    /// LABEL-recolour.
    #[arg(long)]
    recolour: bool,
    /// Also write every output frame as PNG to DIR/LABEL/SEQUENCE/NNNN.png (the sequences
    /// evaluated in this run: those already cached in --out are skipped), e.g. for a contact sheet
    /// of a method spade-infer cannot run, such as the exact-flow oracle.
    #[arg(long)]
    frames_out: Option<PathBuf>,
}

#[derive(clap::Args)]
struct RealworldArgs {
    /// Clips: videos ffmpeg can decode, frame folders or images.
    #[arg(required = true)]
    clips: Vec<PathBuf>,
    /// Methods as in `eval` (LABEL or LABEL=MODEL.onnx; LABEL:W a temporal window).
    #[arg(long, default_value = "identity,frame,temporal")]
    methods: String,
    /// Working resolution, as spade-infer's --scale (auto, or a factor in (0, 1]).
    #[arg(long, default_value = "auto")]
    scale: String,
    /// Run every tile (no sparse tiles).
    #[arg(long)]
    dense: bool,
    /// Models: the pixels under the highlights the model dimmed take the surrounding surface's
    /// colour (spade-infer's default); filed as LABEL@SCALE recolour.
    #[arg(long)]
    recolour: bool,
    /// Highlight-candidate level of the sparse tiles, as spade-infer's --candidates.
    #[arg(long, default_value_t = spade_infer::working::CANDIDATE_THRESHOLD)]
    candidates: f32,
    /// At most this many frames per clip.
    #[arg(long, default_value_t = 30)]
    frames: usize,
    /// Engine, as spade-infer's --backend (auto: the fastest measured equivalent here).
    #[arg(long, default_value = "auto")]
    backend: String,
    #[arg(long, default_value = "auto")]
    precision: String,
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Also write the rows as JSON lines here (appended).
    #[arg(long)]
    json: Option<PathBuf>,
}

/// One `--methods` entry: `LABEL[:W][=MODEL.onnx]` -> (label, window, model file).
fn parse_spec(spec: &str) -> anyhow::Result<(&str, Option<usize>, Option<PathBuf>)> {
    let (head, model) = match spec.split_once('=') {
        Some((h, m)) => (h, Some(PathBuf::from(m))),
        None => (spec, None),
    };
    match head.split_once(':') {
        Some((l, w)) => {
            let w = w
                .parse::<usize>()
                .map_err(|_| anyhow::anyhow!("--methods {spec}: `{w}` is not a window length"))?;
            Ok((l, Some(w), model))
        }
        None => Ok((head, None, model)),
    }
}

/// The method kind a results label names: temporal-nolstm is a temporal-kind model, frame-w48 a
/// frame-kind one.
fn label_kind(label: &str) -> anyhow::Result<spade_infer::methods::MethodKind> {
    use spade_infer::methods::MethodKind;
    Ok(if label.starts_with("temporal") {
        MethodKind::Temporal
    } else if label.starts_with("aligned") {
        MethodKind::Aligned
    } else if label.starts_with("frame-") {
        MethodKind::Frame
    } else {
        label.parse()?
    })
}

fn realworld(a: RealworldArgs) -> anyhow::Result<()> {
    use spade_infer::methods::{MethodOptions, open_method_with};
    use spade_report::realworld::{RealworldOptions, markdown, score_clip};
    let (backend, _) = spade_infer::model::Backend::choose(&a.backend, &a.precision)?;
    let scale: spade_infer::working::Scale = a.scale.parse()?;
    let mut rows = Vec::new();
    for clip in &a.clips {
        for spec in a.methods.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let (label, win, model) = parse_spec(spec)?;
            let kind = label_kind(label)?;
            let is_model = kind.is_model();
            // Models are filed with the scale they ran at: frame@auto, frame@1.
            let label = match (is_model, a.dense) {
                (false, _) => label.to_string(),
                (true, true) => format!("{label}@{} dense", a.scale),
                (true, false) if a.candidates != spade_infer::working::CANDIDATE_THRESHOLD => {
                    format!("{label}@{} candidates {}", a.scale, a.candidates)
                }
                (true, false) => format!("{label}@{}", a.scale),
            };
            let label = if is_model && a.recolour {
                format!("{label} recolour")
            } else {
                label
            };
            let mut m = open_method_with(
                kind,
                &MethodOptions {
                    model,
                    threads: a.threads,
                    label: Some(label),
                    backend,
                    fusion_window: if kind == spade_infer::methods::MethodKind::Aligned {
                        win.unwrap_or(0)
                    } else {
                        0
                    },
                    scale: Some(scale),
                    sparse: (!a.dense).then_some(spade_infer::working::Sparse {
                        threshold: a.candidates,
                        ..Default::default()
                    }),
                    recolour: a.recolour && is_model,
                    ..Default::default()
                },
            )?;
            let opts = RealworldOptions {
                frames: a.frames,
                // An aligned method's :W is its fusion window; it runs as spade-infer runs it,
                // up to 2 x its radius output a call.
                window: if kind == spade_infer::methods::MethodKind::Aligned {
                    (4 * m.context()).max(1)
                } else {
                    win.unwrap_or(16)
                },
                ..Default::default()
            };
            let row = score_clip(clip, m.as_mut(), &opts).with_context(|| format!("{}: {spec}", clip.display()))?;
            eprintln!("realworld: {} {}: {:.0} ms/frame", row.clip, row.method, row.ms_per_frame);
            if let Some(j) = &a.json {
                use std::io::Write;
                let mut f = std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(j)
                    .with_context(|| format!("{}: cannot open", j.display()))?;
                writeln!(f, "{}", serde_json::to_string(&row)?).with_context(|| format!("{}: cannot write", j.display()))?;
            }
            rows.push(row);
        }
    }
    print!("{}", markdown(&rows));
    Ok(())
}

/// Frames an aligned method gets per call in evaluation: longer than every dataset's sequences.
const ALIGNED_CHUNK: usize = 64;

fn eval(a: EvalArgs) -> anyhow::Result<()> {
    use spade_infer::methods::{MethodKind, MethodOptions, open_method_with};
    use spade_infer::model::Backend;
    let EvalArgs {
        data,
        split,
        methods,
        out,
        quiet,
        window,
        overlap,
        backend,
        precision,
        frame_model,
        flow_model,
        scale: scale_arg,
        sparse: sparse_arg,
        gate_depth: gate_depth_arg,
        plane_refine: plane_refine_arg,
        recolour,
        frames_out,
    } = a;
    let backend = Backend::parse(&backend, &precision)?;
    let scale: Option<spade_infer::working::Scale> = scale_arg.as_deref().map(str::parse).transpose()?;
    let sparse = sparse_arg.map(|t| spade_infer::working::Sparse {
        threshold: t,
        ..Default::default()
    });
    for spec in methods.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (label, win, model) = parse_spec(spec)?;
        // The label picks the method kind: temporal-nolstm is a temporal-kind model, frame-w48 a
        // frame-kind one.
        let kind: MethodKind = label_kind(label)?;
        // The window in the results' name, once (a label that already ends with it keeps it).
        let mut file_label = match win {
            Some(w) if !label.ends_with(&format!("-w{w}")) => format!("{label}-w{w}"),
            _ => label.to_string(),
        };
        let is_model = kind.is_model();
        if is_model && backend != Backend::Ort {
            file_label = format!("{file_label}-{}", backend.name());
        }
        if let Some(s) = &scale_arg {
            file_label = format!("{file_label}-scale-{s}");
        }
        if let Some(t) = sparse_arg {
            file_label = format!("{file_label}-sparse-{t}");
        }
        // The depth reaches aligned methods only (the others have no gate).
        let gate_depth = gate_depth_arg.filter(|_| kind == MethodKind::Aligned);
        if let Some(d) = gate_depth {
            file_label = format!("{file_label}-gate-depth-{d}");
        }
        let plane_refine = plane_refine_arg && kind == MethodKind::Aligned;
        if plane_refine {
            file_label = format!("{file_label}-plane-refine");
        }
        let recolour = recolour && is_model;
        if recolour {
            file_label = format!("{file_label}-recolour");
        }
        let opts = MethodOptions {
            model,
            threads: 1,
            tile: None,
            label: Some(file_label.clone()),
            backend,
            frame_model: frame_model.clone(),
            // An aligned method's :W is its fusion window.
            fusion_window: if kind == MethodKind::Aligned { win.unwrap_or(0) } else { 0 },
            // `aligned-exact...`: the oracle, aligned by the dataset's exact flow.
            exact_flow: kind == MethodKind::Aligned && label.starts_with("aligned-exact"),
            flow_model: flow_model.clone(),
            scale,
            sparse,
            // Frames the aligned model's gate is shut on are its estimate either way.
            fuse_everywhere: false,
            gate_depth,
            plane_refine,
            recolour,
        };
        let mut m = open_method_with(kind, &opts)?;
        let w = win.unwrap_or(window);
        // An aligned method sees each sequence whole (every frame's window centred on it);
        // unaligned temporal models run on windows of w frames.
        let (w, o) = if kind == MethodKind::Aligned {
            (ALIGNED_CHUNK, 0)
        } else {
            (w, overlap.min(w / 2))
        };
        let ev = EvalOptions {
            split: split.parse()?,
            ssim: SsimKind::Uniform7,
            quiet,
            window: w,
            overlap: o,
            frames_out: frames_out.as_ref().map(|d| d.join(&file_label)),
        };
        let file = eval_method(&data, &out, m.as_mut(), &ev)?;
        if !quiet {
            eprintln!("eval {file_label}: results in {}", file.display());
        }
        // Sparse tiles: how many this run left out (sequences evaluated now, not cached ones).
        if let Some(t) = m.tile_stats()
            && t.run + t.skipped > 0
        {
            eprintln!(
                "eval {file_label}: tiles run {}, left out {} ({:.1}%)",
                t.run,
                t.skipped,
                100.0 * t.skipped as f64 / (t.run + t.skipped) as f64
            );
        }
    }
    Ok(())
}

fn resolution(results: PathBuf, data: Vec<PathBuf>) -> anyhow::Result<()> {
    use spade_metrics::analysis::{ResolutionSet, resolution_markdown};
    let mut sets = Vec::new();
    for d in &data {
        let m = spade_core::dataset::Manifest::load(d)?;
        let size = m
            .sequences
            .first()
            .with_context(|| format!("{}: the manifest lists no sequence", d.display()))?
            .width;
        let scenes = m
            .sequences
            .iter()
            .map(|e| (e.id.clone(), e.scene.clone().unwrap_or_else(|| "-".to_string())))
            .collect();
        sets.push(ResolutionSet {
            dataset_id: m.dataset_id,
            size,
            scenes,
        });
    }
    let records = spade_metrics::report::load_results(&results, None)?;
    print!("{}", resolution_markdown(&sets, &records));
    Ok(())
}

fn report(args: ReportArgs) -> anyhow::Result<()> {
    let id = args
        .data
        .as_ref()
        .map(spade_core::dataset::Manifest::load)
        .transpose()?
        .map(|m| m.dataset_id);
    let (records, frames) = load_all(&args.results, id.as_deref())?;
    print!("{}", build(&records, args.by).render(args.format));
    if let Some(dir) = &args.plots {
        for p in spade_metrics::plots::write_plots(dir, &records, &frames)? {
            eprintln!("plot: {}", p.display());
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let r = match cli.cmd {
        None => report(cli.report),
        Some(Cmd::Eval(a)) => eval(a),
        Some(Cmd::Score {
            pred,
            target,
            input,
            flow,
            gaussian_ssim,
            json,
        }) => score(pred, target, input, flow, gaussian_ssim, json),
        Some(Cmd::Paired {
            results,
            data,
            pairs,
            only,
            by,
        }) => paired(results, data, pairs, only, by),
        Some(Cmd::Realworld(a)) => realworld(a),
        Some(Cmd::Separation {
            results,
            data,
            method,
            baseline,
            class,
        }) => separation(results, data, method, baseline, class),
        Some(Cmd::Resolution { results, data }) => resolution(results, data),
        Some(Cmd::OracleRoute {
            results,
            metal,
            other,
            out,
            label,
        }) => oracle_route(results, metal, other, out, label),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("spade-report: error: {}", spade_core::error::describe(e.as_ref()));
            ExitCode::from(2)
        }
    }
}
