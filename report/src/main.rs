//! spade-report: score predictions against ground truth and report the thesis tables.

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
}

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
    } = a;
    let backend = Backend::parse(&backend, &precision).map_err(|e| anyhow::anyhow!(e))?;
    for spec in methods.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (head, model) = match spec.split_once('=') {
            Some((h, m)) => (h, Some(PathBuf::from(m))),
            None => (spec, None),
        };
        let (label, win) = match head.split_once(':') {
            Some((l, w)) => (
                l,
                Some(
                    w.parse::<usize>()
                        .map_err(|_| anyhow::anyhow!("--methods {spec}: `{w}` is not a window length"))?,
                ),
            ),
            None => (head, None),
        };
        // The label picks the method kind: temporal-nolstm is a temporal-kind model, frame-w48 a
        // frame-kind one.
        let kind: MethodKind = if label.starts_with("temporal") {
            MethodKind::Temporal
        } else if label.starts_with("frame-") {
            MethodKind::Frame
        } else {
            label.parse()?
        };
        let mut file_label = match win {
            Some(w) => format!("{label}-w{w}"),
            None => label.to_string(),
        };
        let is_model = matches!(kind, MethodKind::Frame | MethodKind::Temporal);
        if is_model && backend != Backend::Ort {
            file_label = format!("{file_label}-{}", backend.name());
        }
        let opts = MethodOptions {
            model,
            threads: 1,
            tile: None,
            label: Some(file_label.clone()),
            backend,
        };
        let mut m = open_method_with(kind, &opts)?;
        let w = win.unwrap_or(window);
        let ev = EvalOptions {
            split: split.parse()?,
            ssim: SsimKind::Uniform7,
            quiet,
            window: w,
            overlap: overlap.min(w / 2),
        };
        let file = eval_method(&data, &out, m.as_mut(), &ev)?;
        if !quiet {
            eprintln!("eval {file_label}: results in {}", file.display());
        }
    }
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
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("spade-report: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
