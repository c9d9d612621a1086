//! spade-infer: remove specular highlights from a video, a folder of frames or an image.

use clap::Parser;
use spade_core::Frame;
use spade_core::folder::FolderFormat;
use spade_core::image_io::{ExrPrecision, PngDepth};
use spade_core::sequence::{FrameSink, FrameSource, SinkKind, sink_kind};
use spade_core::video::{Rational, VideoCodec, VideoWriterOptions};
use spade_infer::methods::{MethodKind, MethodOptions, open_method_with};
use spade_infer::model::Backend;
use spade_infer::pipeline::{Emitted, RunError, RunOptions, run};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use spade_infer::onnx_method::MAX_PIXELS_PER_CALL;

#[derive(Parser, Debug)]
#[command(name = "spade-infer", version, about = "Remove specular highlights from video")]
struct Cli {
    /// A video ffmpeg can decode, a folder of numbered frames, or one image.
    input: PathBuf,
    /// Output: .mp4/.mkv/.mov, a folder (PNG or EXR frames) or an image. Default: INPUT_diffuse.EXT beside the input.
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// Use the temporal model (same as --method temporal).
    #[arg(long)]
    temporal: bool,
    /// frame | temporal | yang2010 | identity
    #[arg(long, default_value = "frame")]
    method: String,
    /// An ONNX model instead of the embedded default.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Frames per temporal window.
    #[arg(long, default_value_t = 16)]
    window: usize,
    /// Frames shared by consecutive windows (cross-faded); at most half the window.
    #[arg(long, default_value_t = 4)]
    overlap: usize,
    /// Run models on overlapping SIZE x SIZE tiles (for large frames).
    #[arg(long)]
    tile: Option<usize>,
    /// Also write the highlight maps (models only).
    #[arg(long)]
    mask_out: Option<PathBuf>,
    /// Also write input | output side by side.
    #[arg(long)]
    side_by_side: Option<PathBuf>,
    /// Pass frames (windows) whose brightest pixel is below THRESHOLD (0-1, channel mean) through untouched.
    #[arg(long)]
    skip_clean: Option<f32>,
    /// Threads the model runs on.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Engine for the models: ort (ONNX Runtime) | openvino (faster on Intel CPUs).
    #[arg(long, default_value = "ort")]
    backend: String,
    /// Arithmetic inside the model: f32 | bf16 (OpenVINO only; 3-5x faster on CPUs with AMX,
    /// outputs within about 0.01 of f32: see docs/performance.md).
    #[arg(long, default_value = "f32")]
    precision: String,
    /// Frames written into a folder output: png | exr.
    #[arg(long, default_value = "png")]
    format: String,
    /// Replace an existing output.
    #[arg(long)]
    force: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// No progress output.
    #[arg(long, short)]
    quiet: bool,
}

fn default_output(input: &Path) -> PathBuf {
    let stem = input
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "output".into());
    let parent = input.parent().unwrap_or(Path::new("."));
    if input.is_dir() {
        return parent.join(format!("{stem}_diffuse"));
    }
    match input.extension().and_then(|e| e.to_str()) {
        Some(ext) => parent.join(format!("{stem}_diffuse.{ext}")),
        None => parent.join(format!("{stem}_diffuse")),
    }
}

fn check_output(input: &Path, out: &Path, force: bool) -> anyhow::Result<()> {
    if let (Ok(a), Ok(b)) = (input.canonicalize(), out.canonicalize())
        && a == b
    {
        anyhow::bail!("{}: output would overwrite the input; choose another path", out.display());
    }
    if out.exists() && !force {
        anyhow::bail!("{}: output exists; pass --force to replace it", out.display());
    }
    Ok(())
}

enum Failure {
    Error(anyhow::Error),
    Interrupted,
}

impl<E: Into<anyhow::Error>> From<E> for Failure {
    fn from(e: E) -> Self {
        Failure::Error(e.into())
    }
}

fn run_cli(cli: Cli, interrupted: Arc<AtomicBool>) -> Result<(), Failure> {
    let kind: MethodKind = if cli.temporal { MethodKind::Temporal } else { cli.method.parse()? };
    let backend = Backend::parse(&cli.backend, &cli.precision).map_err(|e| anyhow::anyhow!(e))?;
    if cli.overlap * 2 > cli.window {
        return Err(anyhow::anyhow!("--overlap {} is more than half of --window {}", cli.overlap, cli.window).into());
    }
    let folder_format = match cli.format.as_str() {
        "png" => FolderFormat::Png(PngDepth::Eight),
        "exr" => FolderFormat::Exr(ExrPrecision::Half),
        f => return Err(anyhow::anyhow!("--format {f}: expected png or exr").into()),
    };
    let output = cli.output.clone().unwrap_or_else(|| default_output(&cli.input));
    check_output(&cli.input, &output, cli.force)?;
    for extra in [&cli.mask_out, &cli.side_by_side].into_iter().flatten() {
        check_output(&cli.input, extra, cli.force)?;
    }
    let t0 = Instant::now();
    let source = FrameSource::open(&cli.input)?;
    let info = source.info().clone();
    let is_model = matches!(kind, MethodKind::Frame | MethodKind::Temporal);
    let per_call = |side_w: usize, side_h: usize| side_w * side_h * if kind == MethodKind::Temporal { cli.window } else { 1 };
    if is_model {
        let (tw, th) = match cli.tile {
            Some(t) => (t.min(info.width), t.min(info.height)),
            None => (info.width, info.height),
        };
        if per_call(tw, th) > MAX_PIXELS_PER_CALL {
            let what = if cli.tile.is_some() { "tiles" } else { "frames" };
            return Err(anyhow::anyhow!(
                "{}: {what} of {tw}x{th}{} are too large for one pass of the model (more than {} pixels); {}",
                cli.input.display(),
                if kind == MethodKind::Temporal {
                    format!(" x a window of {}", cli.window)
                } else {
                    String::new()
                },
                MAX_PIXELS_PER_CALL,
                if cli.tile.is_some() {
                    "use a smaller --tile or --window"
                } else {
                    "add --tile 512 (overlapping tiles)"
                }
            )
            .into());
        }
    }
    let mut method = open_method_with(
        kind,
        &MethodOptions {
            model: cli.model.clone(),
            threads: cli.threads,
            tile: cli.tile,
            label: None,
            backend,
        },
    )?;
    method.set_highlights(cli.mask_out.is_some());
    if cli.mask_out.is_some() && !is_model {
        return Err(anyhow::anyhow!("--mask-out: the {} method makes no highlight map (models do)", kind.name()).into());
    }
    let vopts = |audio: bool| VideoWriterOptions {
        fps: info.fps.unwrap_or(Rational::new(30, 1)),
        codec: VideoCodec::H264 { crf: 18 },
        audio_from: (audio && info.has_audio).then(|| cli.input.clone()),
    };
    let sink = FrameSink::create(
        &output,
        info.width,
        info.height,
        &vopts(sink_kind(&output) == SinkKind::Video),
        folder_format,
    )?;
    // Encode the previous frame while the model computes the next.
    let mut sink = spade_core::sequence::WriteBehind::new(sink, 2);
    let mut mask_sink = cli
        .mask_out
        .as_ref()
        .map(|p| FrameSink::create(p, info.width, info.height, &vopts(false), folder_format))
        .transpose()?;
    let mut sbs_sink = cli
        .side_by_side
        .as_ref()
        .map(|p| FrameSink::create(p, info.width * 2, info.height, &vopts(true), folder_format))
        .transpose()?;
    let show = !cli.quiet && !cli.json && std::io::IsTerminal::is_terminal(&std::io::stderr());
    let bar = if show {
        let b = info
            .frames
            .map(indicatif::ProgressBar::new)
            .unwrap_or_else(indicatif::ProgressBar::no_length);
        b.set_style(indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} frames, {per_sec}, ETA {eta}").unwrap());
        Some(b)
    } else {
        None
    };
    let opts = RunOptions {
        window: cli.window,
        overlap: cli.overlap,
        skip_clean: cli.skip_clean,
    };
    // Decode two frames ahead while the model runs.
    let mut source = spade_core::sequence::Prefetch::new(source, 2);
    let result = run(&mut source, method.as_mut(), &opts, &interrupted, &mut |e: Emitted| {
        let io = |r: spade_core::Result<()>| r.map_err(|e| RunError::Io(e.to_string()));
        io(sink.write(e.output.clone()))?;
        if let (Some(m), Some(h)) = (mask_sink.as_mut(), e.highlight) {
            io(m.write(h))?;
        }
        if let Some(s) = sbs_sink.as_mut() {
            let (w, h) = e.input.dims();
            let mut f = Frame::new(2 * w, h);
            for y in 0..h {
                for x in 0..w {
                    f.set_pixel(x, y, e.input.pixel(x, y));
                    f.set_pixel(w + x, y, e.output.pixel(x, y));
                }
            }
            io(s.write(&f))?;
        }
        if let Some(b) = &bar {
            b.set_position(e.index + 1);
        }
        Ok(())
    });
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let summary = match result {
        Ok(s) => s,
        Err(RunError::Interrupted) => return Err(Failure::Interrupted),
        Err(RunError::Io(msg)) => return Err(anyhow::anyhow!("{}: {msg}", cli.input.display()).into()),
        Err(e) => return Err(anyhow::anyhow!("{}: {e}", cli.input.display()).into()),
    };
    if summary.frames == 0 {
        return Err(anyhow::anyhow!("{}: zero frames", cli.input.display()).into());
    }
    let out = sink.finish()?;
    if let Some(m) = mask_sink {
        m.finish()?;
    }
    if let Some(s) = sbs_sink {
        s.finish()?;
    }
    let secs = t0.elapsed().as_secs_f64();
    let n = summary.frames as f64;
    if cli.json {
        println!(
            "{}",
            serde_json::json!({
                "input": cli.input, "output": out, "method": method.id(), "backend": backend.name(),
                "frames": summary.frames,
                "ms_per_frame": secs * 1e3 / n, "model_ms_per_frame": summary.method_ms / n,
                "windows": summary.windows, "skipped": summary.skipped, "seconds": secs,
                "max_frames_held": summary.max_frames_held
            })
        );
    } else if !cli.quiet {
        eprintln!(
            "spade-infer: {} frames, {:.1} ms/frame ({:.1} in the method), {} windows, {} skipped; {} -> {}",
            summary.frames,
            secs * 1e3 / n,
            summary.method_ms / n,
            summary.windows,
            summary.skipped,
            method.id(),
            out.display()
        );
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let interrupted = Arc::new(AtomicBool::new(false));
    let flag = interrupted.clone();
    // Ctrl-C: stop at the next window; unfinished outputs are removed on the way out.
    let _ = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed));
    match run_cli(cli, interrupted) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Interrupted) => {
            eprintln!("spade-infer: interrupted; no output written");
            ExitCode::from(130)
        }
        Err(Failure::Error(e)) => {
            eprintln!("spade-infer: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
