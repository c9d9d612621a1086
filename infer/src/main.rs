//! spade-infer: remove specular highlights from a video, a folder of frames or an image.
//!
//! This build runs the classical baselines (`yang2010`, `identity`) through the full
//! decode/encode path. The trained `frame` and `temporal` models are not shipped yet (models/
//! holds no ONNX files): asking for them is a clear error, never a silent stand-in.

use clap::Parser;
use spade_core::folder::FolderFormat;
use spade_core::image_io::PngDepth;
use spade_core::sequence::{FrameSink, FrameSource, SinkKind, sink_kind};
use spade_core::video::{Rational, VideoCodec, VideoWriterOptions};
use spade_infer::methods::{MethodKind, check_input, open_method};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser, Debug)]
#[command(name = "spade-infer", version, about = "Remove specular highlights from video")]
struct Cli {
    /// A video ffmpeg can decode, a folder of numbered frames, or one image.
    input: PathBuf,
    /// Output: .mp4/.mkv/.mov, a folder (PNG frames) or an image. Default: INPUT_diffuse.EXT beside the input.
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// Use the temporal model (same as --method temporal).
    #[arg(long)]
    temporal: bool,
    /// frame | temporal | yang2010 | identity
    #[arg(long, default_value = "frame")]
    method: String,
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

fn run(cli: Cli) -> anyhow::Result<()> {
    let kind: MethodKind = if cli.temporal { MethodKind::Temporal } else { cli.method.parse()? };
    let mut remover = open_method(kind)?;
    let method = kind.name();
    let output = cli.output.clone().unwrap_or_else(|| default_output(&cli.input));
    if let (Ok(a), Ok(b)) = (cli.input.canonicalize(), output.canonicalize())
        && a == b
    {
        anyhow::bail!("{}: output would overwrite the input; choose another -o", output.display());
    }
    if output.exists() && !cli.force {
        anyhow::bail!("{}: output exists; pass --force to replace it", output.display());
    }
    let t0 = Instant::now();
    let mut source = FrameSource::open(&cli.input)?;
    let info = source.info().clone();
    let vopts = VideoWriterOptions {
        fps: info.fps.unwrap_or(Rational::new(30, 1)),
        codec: VideoCodec::H264 { crf: 18 },
        audio_from: (info.has_audio && sink_kind(&output) == SinkKind::Video).then(|| cli.input.clone()),
    };
    let mut sink = FrameSink::create(&output, info.width, info.height, &vopts, FolderFormat::Png(PngDepth::Eight))?;
    let mut n = 0u64;
    for frame in source.by_ref() {
        let frame = frame?;
        check_input(n, &frame).map_err(|e| anyhow::anyhow!("{}: {e}", cli.input.display()))?;
        for out in remover.process(std::slice::from_ref(&frame))? {
            sink.write(&out)?;
        }
        n += 1;
        if !cli.quiet && !cli.json && n.is_multiple_of(30) {
            eprint!("\rspade-infer: {n} frames");
        }
    }
    let out = sink.finish()?;
    let secs = t0.elapsed().as_secs_f64();
    let ms = secs * 1000.0 / n.max(1) as f64;
    if cli.json {
        println!(
            "{}",
            serde_json::json!({"input": cli.input, "output": out, "method": method, "frames": n, "ms_per_frame": ms, "seconds": secs})
        );
    } else if !cli.quiet {
        eprintln!("\rspade-infer: {n} frames, {ms:.1} ms/frame, method {method} -> {}", out.display());
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("spade-infer: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
