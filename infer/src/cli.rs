//! The `spade-infer` command as a library: [`Args`] (what the command line parses into), [`run`]
//! (open the input, the method and the output sinks, run the pipeline, finish the outputs) and
//! [`RunReport`] (the run summary the CLI prints as text or JSON). `main.rs` only parses, installs
//! the Ctrl-C handler and prints.

use crate::methods::{MethodKind, MethodOptions, open_method_with};
use crate::model::Backend;
use crate::pipeline::{self, Emitted, RunError, RunOptions};
use spade_core::Frame;
use spade_core::folder::FolderFormat;
use spade_core::image_io::{ExrPrecision, PngDepth};
use spade_core::sequence::{FrameSink, FrameSource, SinkKind, SourceKind, sink_kind};
use spade_core::video::{Rational, VideoCodec, VideoWriterOptions, X264Preset};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use crate::onnx_method::MAX_PIXELS_PER_CALL;

#[derive(clap::Parser, Debug, Clone)]
#[command(name = "spade-infer", version, about = "Remove specular highlights from video")]
pub struct Args {
    /// A video ffmpeg can decode, a folder of numbered frames, or one image.
    pub input: PathBuf,
    /// Output: .mp4/.mkv/.mov, a folder (PNG or EXR frames) or an image. Default: INPUT_diffuse.EXT beside the input.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Use the shipped temporal model: the aligned one (same as --method aligned): each frame's
    /// neighbours warped into it by flow estimated from the video, then fused.
    #[arg(long)]
    pub temporal: bool,
    /// frame | aligned (the temporal model --temporal runs) | temporal (the unaligned LSTM model,
    /// kept for the ablation) | yang2010 | identity
    #[arg(long, default_value = "frame")]
    pub method: String,
    /// An ONNX model instead of the embedded default (`--method aligned`: its fusion stage, from
    /// spade-train export-fusion).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// `--method aligned`: the frame model it starts from (default: the embedded frame model).
    #[arg(long)]
    pub frame_model: Option<PathBuf>,
    /// `--method aligned`: the learned flow refinement its fusion stage was trained on
    /// (spade-train export-flow).
    #[arg(long)]
    pub flow_model: Option<PathBuf>,
    /// `--method aligned`: frames fused per output frame (default: the fusion file's).
    #[arg(long, default_value_t = 0)]
    pub fuse_window: usize,
    /// `--method aligned`: only glare at least PX pixels deep at working resolution is filled
    /// from the neighbouring frames; smaller glints keep the frame model's output, and frames
    /// with no deeper glare skip the flow (default: the fusion file's, 0: every glare region).
    /// 7 leaves out glints up to about 3 px across: 2.8x faster on the 1080p coffee pan, -0.005
    /// dB on SPADE-2's held-out renders (docs/realworld.md)
    #[arg(long, value_name = "PX")]
    pub gate_depth: Option<usize>,
    /// `--method aligned` on a tvl1-plane fusion stage: under the centre's glare, move the
    /// neighbours by the plane of the surface fitted photometrically between the two frames
    /// instead of the frames' steps composed (kept where the fit back undoes it; docs/aligned.md,
    /// thirty-sixth session). Slower; off unless the fusion file asks for it
    #[arg(long)]
    pub plane_refine: bool,
    /// Leave the model's output as it is under the highlights: without this, pixels under a
    /// highlight the model dimmed but left pale take the colour of the surface around them
    /// (small regions only, where that surface is more saturated and not far darker: a white rim
    /// beside a dark glaze is left white; docs/realworld.md, "The surface colour under the glint").
    #[arg(long)]
    pub no_recolour: bool,
    /// Frames per temporal window.
    #[arg(long, default_value_t = 16)]
    pub window: usize,
    /// Frames shared by consecutive windows (cross-faded); at most half the window.
    #[arg(long, default_value_t = 4)]
    pub overlap: usize,
    /// Run models on overlapping SIZE x SIZE tiles of the working frame.
    #[arg(long)]
    pub tile: Option<usize>,
    /// Working resolution: auto (frames reduced until their short side is the model's training
    /// side, so highlights look as they did in training; the correction comes back to full
    /// resolution guided by the input) or a factor in (0, 1] (1: run on full-resolution frames).
    #[arg(long, default_value = "auto")]
    pub scale: String,
    /// Highlight candidates: pixels whose largest channel reaches THRESHOLD (0-1) and whose grey
    /// level stands 0.03 above their surroundings (or that are saturated); tiles of the working
    /// frame with none within the network's reach skip the model.
    #[arg(long, default_value_t = crate::working::CANDIDATE_THRESHOLD)]
    pub candidates: f32,
    /// Run the model on every tile (no sparse tiles).
    #[arg(long)]
    pub dense: bool,
    /// Also write the highlight maps (models only).
    #[arg(long)]
    pub mask_out: Option<PathBuf>,
    /// Also write input | output side by side.
    #[arg(long)]
    pub side_by_side: Option<PathBuf>,
    /// Pass frames (windows) whose brightest pixel is below THRESHOLD (0-1, channel mean) through untouched.
    #[arg(long)]
    pub skip_clean: Option<f32>,
    /// Threads the model runs on.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Engine for the models: auto (the fastest measured equivalent here: OpenVINO bf16 where the
    /// CPU has bf16 units, else ONNX Runtime f32; --verbose says which and why) | ort | openvino.
    #[arg(long, default_value = "auto")]
    pub backend: String,
    /// Arithmetic inside the model: auto | f32 | bf16 (OpenVINO only; 3-5x faster on CPUs with
    /// AMX, outputs within about 0.01 of f32: see docs/performance.md).
    #[arg(long, default_value = "auto")]
    pub precision: String,
    /// Say which engine runs and why, the working size, and the tiles left out.
    #[arg(long, short)]
    pub verbose: bool,
    /// x264 speed preset of a video output (ultrafast ... veryslow). veryfast: at 1080p, CRF 18,
    /// half of medium's encoding time for 0.6 dB lower PSNR against the frames it encodes, files
    /// about as large (docs/performance.md).
    #[arg(long, default_value = "veryfast")]
    pub encoder_preset: String,
    /// Frames written into a folder output: png | exr.
    #[arg(long, default_value = "png")]
    pub format: String,
    /// Frames held in memory at once and the model's working memory for a temporal window are
    /// kept within this many GB (the window shrinks for large frames, with a note); the
    /// libraries and the model itself come on top (about 0.4 GB).
    #[arg(long, default_value_t = 1.5)]
    pub max_memory: f64,
    /// Replace an existing output.
    #[arg(long)]
    pub force: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// No progress output.
    #[arg(long, short)]
    pub quiet: bool,
}

/// INPUT_diffuse.EXT beside the input (a folder: INPUT_diffuse beside it). Works on the raw
/// file name, so a name that is not UTF-8 is kept as it is.
pub fn default_output(input: &Path) -> PathBuf {
    use std::ffi::OsString;
    let parent = input.parent().unwrap_or(Path::new("."));
    let suffixed = |stem: &std::ffi::OsStr| {
        let mut name = OsString::from(stem);
        name.push("_diffuse");
        name
    };
    if input.is_dir() {
        return parent.join(suffixed(input.file_name().unwrap_or("output".as_ref())));
    }
    let mut name = suffixed(input.file_stem().unwrap_or("output".as_ref()));
    if let Some(ext) = input.extension() {
        name.push(".");
        name.push(ext);
    }
    parent.join(name)
}

/// Refuse, before any work, an output that would reach the input: the input itself, or a
/// folder that holds it; an existing output without `force`; and with `force`, a folder that spade
/// did not write (`--force` replaces only spade's own outputs).
pub fn check_output(input: &Path, out: &Path, force: bool) -> anyhow::Result<()> {
    if let (Ok(a), Ok(b)) = (input.canonicalize(), out.canonicalize()) {
        if a == b {
            anyhow::bail!("{}: output would overwrite the input; choose another path", out.display());
        }
        if a.starts_with(&b) {
            anyhow::bail!(
                "{}: the output folder holds the input {}; writing it would replace the input (--force never does); choose another path",
                out.display(),
                input.display()
            );
        }
    }
    if out.symlink_metadata().is_ok() {
        if !force {
            anyhow::bail!("{}: output exists; pass --force to replace it", out.display());
        }
        if out.is_dir() {
            spade_core::atomic::replaceable_folder(out)?;
        }
    }
    Ok(())
}

/// Windows and chunks that keep the frames a run holds within a memory budget.
#[derive(Clone, Debug, PartialEq)]
pub struct MemoryFit {
    pub window: usize,
    pub overlap: usize,
    /// Frames per call of a frame method.
    pub chunk: usize,
    /// What was reduced, for the user.
    pub note: Option<String>,
}

/// Full-resolution frames a run holds at once for a window (or chunk) of `w`: the window's
/// inputs and outputs, the overlap carried over, two decoded ahead and two being encoded.
pub fn frames_held(w: usize, overlap: usize) -> usize {
    2 * w + overlap + 4
}

/// The engine's working memory for one frame of a temporal window, per working-resolution pixel
/// (the whole window goes through the model in one call). Measured on the 1080p coffee clip
/// (192x128 working frames) as the peak RSS added per window frame, windows of 4 and 16, less the
/// two full-resolution frames each holds: ONNX Runtime f32 about 3.5 KB, OpenVINO f32 about 1.4
/// KB (docs/realworld.md); rounded up, and bf16 counted as f32.
pub fn model_bytes_per_pixel(backend: Backend) -> f64 {
    match backend {
        Backend::Ort => 4096.0,
        Backend::OpenVino(_) => 2048.0,
    }
}

/// Memory bounded by design: the temporal window (and a frame method's chunk) shrinks until the
/// frames held plus the model's working memory for the window (`model_bytes_per_frame` per
/// window frame; a frame method runs one frame per call, so 0 there) fit `budget_gb` (f32 RGB),
/// down to 2 frames (1 for a chunk); a note says so.
pub fn fit_memory(
    width: usize,
    height: usize,
    window: usize,
    overlap: usize,
    temporal: bool,
    budget_gb: f64,
    model_bytes_per_frame: f64,
) -> MemoryFit {
    let frame = (width * height * 3 * 4) as f64;
    let model = if temporal { model_bytes_per_frame } else { 0.0 };
    let need = |w: usize, o: usize| frames_held(w, o) as f64 * frame + w as f64 * model;
    let fits = |w: usize, o: usize| need(w, o) <= budget_gb * 1e9;
    if temporal {
        let (mut w, mut o) = (window.max(1), overlap);
        while w > 2 && !fits(w, o.min(w / 2)) {
            w -= 1;
        }
        o = o.min(w / 2);
        let note = (w < window).then(|| {
            format!(
                "windows of {window} frames of {width}x{height} would hold about {:.1} GB of frames and model memory; using windows of {w} (overlap {o}) to stay within --max-memory {budget_gb} GB",
                need(window, overlap) / 1e9
            )
        });
        MemoryFit {
            window: w,
            overlap: o,
            chunk: 4,
            note,
        }
    } else {
        let chunk = (1..=4).rev().find(|&c| fits(c, 0)).unwrap_or(1);
        MemoryFit {
            window,
            overlap,
            chunk,
            note: None,
        }
    }
}

/// Windows for a method that looks `context` frames each side of an output (the aligned model,
/// `pipeline::run_context`): each call outputs `window - 2 * context` frames (by default as many
/// as the context's two sides, `window` at least `4 * context`) with their context around them.
/// A run holds the frames not yet output (`hollow`: the working-resolution wrapper keeps the
/// reduced copies of those output, so the pipeline drops their pixels) or the whole window, the
/// outputs of one call, two frames decoded ahead and two being encoded, and the engine's memory
/// for a batch of 4 frames (the frame model's; the fusion runs one centre at a time). The
/// outputs per call shrink to fit `budget_gb`, down to one; below that the context shrinks too,
/// with a note. `MemoryFit::overlap` is the context.
pub fn fit_context(
    width: usize,
    height: usize,
    window: usize,
    context: usize,
    budget_gb: f64,
    model_bytes_per_frame: f64,
    hollow: bool,
) -> MemoryFit {
    let frame = (width * height * 3 * 4) as f64;
    let want = window.max(4 * context).max(1);
    let need = |per_call: usize, c: usize| {
        let held = per_call + c + if hollow { 0 } else { c };
        (held + per_call + 4) as f64 * frame + 4.0 * model_bytes_per_frame
    };
    let fits = |p: usize, c: usize| need(p, c) <= budget_gb * 1e9;
    let mut c = context;
    let mut per_call = want.saturating_sub(2 * context).max(1);
    while per_call > 1 && !fits(per_call, c) {
        per_call -= 1;
    }
    while c > 0 && !fits(per_call, c) {
        c -= 1;
    }
    // Shorter calls only cost time; a shorter context changes the output, and that is said.
    let note = (c < context).then(|| {
        format!(
            "frames of {width}x{height} with {context} neighbours each side would hold about {:.1} GB; each frame is fused with {c} neighbours each side instead, to stay within --max-memory {budget_gb} GB",
            need(1, context) / 1e9
        )
    });
    MemoryFit {
        window: per_call + 2 * c,
        overlap: c,
        chunk: 4,
        note,
    }
}

/// Seconds between progress lines when stderr is not a terminal.
pub const PROGRESS_EVERY_S: f64 = 10.0;

/// `done/total frames, F fps, T left` (total and time left when the frame count is known).
pub fn progress_line(done: u64, total: Option<u64>, seconds: f64) -> String {
    let fps = if seconds > 0.0 { done as f64 / seconds } else { 0.0 };
    match total {
        Some(t) if t >= done && fps > 0.0 => {
            let left = (t - done) as f64 / fps;
            let (m, s) = ((left / 60.0).floor(), left % 60.0);
            format!("{done}/{t} frames, {fps:.1} fps, {m:.0} min {s:02.0} s left")
        }
        _ => format!("{done} frames, {fps:.1} fps"),
    }
}

/// Why a run did not finish.
#[derive(Debug)]
pub enum Failure {
    Error(anyhow::Error),
    Interrupted,
}

impl<E: Into<anyhow::Error>> From<E> for Failure {
    fn from(e: E) -> Self {
        Failure::Error(e.into())
    }
}

/// Run the command; the caller prints the report. `interrupted` (set by a signal handler) stops
/// the run at the next window with nothing left under the output names.
pub fn run(cli: Args, interrupted: &AtomicBool) -> Result<RunReport, Failure> {
    let kind: MethodKind = if cli.temporal { MethodKind::Aligned } else { cli.method.parse()? };
    let (backend, why) = Backend::choose(&cli.backend, &cli.precision)?;
    let verbose = |msg: &str| {
        if cli.verbose {
            eprintln!("spade-infer: {msg}");
        }
    };
    for w in &why {
        verbose(w);
    }
    if cli.overlap * 2 > cli.window {
        return Err(anyhow::anyhow!("--overlap {} is more than half of --window {}", cli.overlap, cli.window).into());
    }
    if cli.plane_refine && kind != MethodKind::Aligned {
        return Err(anyhow::anyhow!(
            "--plane-refine is the aligned model's (--temporal or --method aligned); --method {} aligns no frames",
            cli.method
        )
        .into());
    }
    if cli.gate_depth.is_some() && kind != MethodKind::Aligned {
        return Err(anyhow::anyhow!(
            "--gate-depth is the aligned model's (--temporal or --method aligned); --method {} has no gate",
            cli.method
        )
        .into());
    }
    let mut folder_format = match cli.format.as_str() {
        "png" => FolderFormat::Png(PngDepth::Eight),
        "exr" => FolderFormat::Exr(ExrPrecision::Half),
        f => return Err(anyhow::anyhow!("--format {f}: expected png or exr").into()),
    };
    let preset: X264Preset = cli
        .encoder_preset
        .parse()
        .map_err(|e: String| anyhow::anyhow!("--encoder-preset: {e}"))?;
    let output = cli.output.clone().unwrap_or_else(|| default_output(&cli.input));
    // Every output checked before any work: its format, and that it reaches nothing it must not.
    let output_kind = sink_kind(&output)?;
    check_output(&cli.input, &output, cli.force)?;
    for extra in [&cli.mask_out, &cli.side_by_side].into_iter().flatten() {
        sink_kind(extra)?;
        check_output(&cli.input, extra, cli.force)?;
    }
    let t0 = Instant::now();
    let source = FrameSource::open(&cli.input)?;
    let info = source.info().clone();
    // What the input's frames hold beyond 8-bit RGB (frame folders and images, from the first
    // file): 16-bit samples are written 16-bit where the output can hold them, alpha is passed
    // through untouched; where the output cannot, the run says what is reduced.
    let input_files: Vec<PathBuf> = match info.kind {
        SourceKind::Folder => spade_core::folder::ImageFolder::open(&cli.input)?.files().to_vec(),
        SourceKind::Image => vec![cli.input.clone()],
        SourceKind::Video => Vec::new(),
    };
    let (sixteen, alpha) = match input_files.first() {
        Some(f) if spade_core::image_io::ImageKind::of(f) != Some(spade_core::image_io::ImageKind::Exr) => {
            spade_core::image_io::raster_format(f)?
        }
        _ => (false, false),
    };
    let png_out = output_kind != SinkKind::Video
        && matches!(folder_format, FolderFormat::Png(_))
        && !output.extension().is_some_and(|e| e.eq_ignore_ascii_case("exr"));
    if sixteen && png_out {
        folder_format = FolderFormat::Png(PngDepth::Sixteen);
    }
    let keep_alpha = alpha && png_out;
    let note = |msg: String| {
        if !cli.quiet {
            eprintln!("spade-infer: note: {msg}");
        }
    };
    if sixteen && !png_out {
        note(format!(
            "{} has 16-bit samples; {} holds 8 (write PNG frames or a .png to keep 16)",
            cli.input.display(),
            output.display()
        ));
    }
    if alpha && !keep_alpha {
        note(format!(
            "{} has an alpha channel; {} has none, so it is dropped (write PNG frames or a .png to keep it)",
            cli.input.display(),
            output.display()
        ));
    }
    // One frame (an image, a one-frame folder or video): a temporal method has no neighbours.
    if info.frames == Some(1) && matches!(kind, MethodKind::Aligned | MethodKind::Temporal) {
        note(format!(
            "{} is one frame: {} has no neighbouring frames to take what lies under the glare from, so it adds nothing to the frame model; it needs a video or a folder of frames",
            cli.input.display(),
            if kind == MethodKind::Aligned {
                "--temporal"
            } else {
                "--method temporal"
            }
        ));
    }
    let is_model = kind.is_model();
    let scale: crate::working::Scale = cli.scale.parse()?;
    // Sparse tiles are the working frame's tiles (--tile sets their size); --dense hands --tile
    // to the model itself.
    let sparse = (!cli.dense).then_some(crate::working::Sparse {
        threshold: cli.candidates,
        tile: cli.tile.unwrap_or(crate::working::SPARSE_TILE),
        whole_when_dense: cli.tile.is_none(),
        ..Default::default()
    });
    let method_opts = |backend: Backend| MethodOptions {
        model: cli.model.clone(),
        threads: cli.threads,
        tile: if cli.dense { cli.tile } else { None },
        label: None,
        backend,
        frame_model: cli.frame_model.clone(),
        fusion_window: cli.fuse_window,
        exact_flow: false,
        flow_model: cli.flow_model.clone(),
        scale: Some(scale),
        sparse,
        fuse_everywhere: false,
        gate_depth: cli.gate_depth,
        plane_refine: cli.plane_refine,
        recolour: !cli.no_recolour,
    };
    let (mut method, backend) = match open_method_with(kind, &method_opts(backend)) {
        Ok(m) => (m, backend),
        // The automatic choice falls back to ONNX Runtime when OpenVINO cannot take the model.
        Err(e) if cli.backend == "auto" && backend != Backend::Ort => {
            verbose(&format!("{} failed ({e}): falling back to ONNX Runtime f32", backend.name()));
            (open_method_with(kind, &method_opts(Backend::Ort))?, Backend::Ort)
        }
        Err(e) => return Err(e.into()),
    };
    let factor = crate::working::factor_for(scale, method.training_side(), info.width, info.height);
    let (ww, wh) = crate::working::working_dims(info.width, info.height, factor);
    if is_model {
        verbose(&format!(
            "{}x{} frames run at {ww}x{wh} (--scale {}; the model was trained at {}){}",
            info.width,
            info.height,
            cli.scale,
            method
                .training_side()
                .map_or("an unstated size".to_string(), |t| format!("{t}x{t}")),
            match sparse {
                Some(s) => format!(
                    "; tiles of {} without a candidate (a pixel at {} or more standing {} above its surroundings) are left out",
                    s.tile, s.threshold, s.contrast
                ),
                None => "; every tile runs (--dense)".into(),
            }
        ));
    }
    let per_call = |side_w: usize, side_h: usize| side_w * side_h * if kind == MethodKind::Temporal { cli.window } else { 1 };
    let call_tile = sparse.map(|s| s.tile).or(cli.tile);
    if is_model {
        let (tw, th) = match call_tile {
            Some(t) => (t.min(ww), t.min(wh)),
            None => (ww, wh),
        };
        if per_call(tw, th) > MAX_PIXELS_PER_CALL {
            let what = if call_tile.is_some() { "tiles" } else { "working frames" };
            return Err(anyhow::anyhow!(
                "{}: {what} of {tw}x{th}{} are too large for one pass of the model (more than {} pixels); {}",
                cli.input.display(),
                if kind == MethodKind::Temporal {
                    format!(" x a window of {}", cli.window)
                } else {
                    String::new()
                },
                MAX_PIXELS_PER_CALL,
                if call_tile.is_some() {
                    "use a smaller --tile or --window"
                } else {
                    "add --tile 512 (overlapping tiles) or leave out --dense"
                }
            )
            .into());
        }
    }
    method.set_highlights(cli.mask_out.is_some());
    if cli.mask_out.is_some() && !is_model {
        return Err(anyhow::anyhow!("--mask-out: the {} method makes no highlight map (models do)", kind.name()).into());
    }
    let vopts = |audio: bool| VideoWriterOptions {
        fps: info.fps.unwrap_or(Rational::new(30, 1)),
        codec: VideoCodec::H264 { crf: 18, preset },
        audio_from: (audio && info.has_audio).then(|| cli.input.clone()),
    };
    let sink = FrameSink::create(
        &output,
        info.width,
        info.height,
        &vopts(output_kind == SinkKind::Video),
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
    if output_kind == SinkKind::Video && (info.width % 2 == 1 || info.height % 2 == 1) && !cli.quiet {
        eprintln!(
            "spade-infer: note: {}x{} has an odd side; H.264 (4:2:0) needs even sizes, so {} is padded to {}x{} with a black row or column (a folder or .png output keeps the size)",
            info.width,
            info.height,
            output.display(),
            info.width.div_ceil(2) * 2,
            info.height.div_ceil(2) * 2
        );
    }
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
    let model_bytes = if is_model {
        (ww * wh) as f64 * model_bytes_per_pixel(backend)
    } else {
        0.0
    };
    let fit = if method.is_temporal() && method.context() > 0 {
        // Frames reduced to a working size are kept reduced once output (`holds_carried`).
        fit_context(
            info.width,
            info.height,
            cli.window,
            method.context(),
            cli.max_memory,
            model_bytes,
            (ww, wh) != (info.width, info.height),
        )
    } else {
        fit_memory(
            info.width,
            info.height,
            cli.window,
            cli.overlap,
            method.is_temporal(),
            cli.max_memory,
            model_bytes,
        )
    };
    if let Some(msg) = &fit.note {
        note(msg.clone());
    }
    let opts = RunOptions {
        window: fit.window,
        overlap: fit.overlap,
        skip_clean: cli.skip_clean,
        frame_chunk: fit.chunk,
    };
    let log_progress = !cli.quiet && !cli.json && bar.is_none();
    let mut last_log = Instant::now();
    let t_run = Instant::now();
    // Decode two frames ahead while the model runs.
    let mut source = spade_core::sequence::Prefetch::new(source, 2);
    let result = pipeline::run(&mut source, method.as_mut(), &opts, interrupted, &mut |e: Emitted| {
        let io = |r: spade_core::Result<()>| r.map_err(|e| RunError::Io(e.to_string()));
        let a = if keep_alpha {
            let f = input_files
                .get(e.index as usize)
                .ok_or_else(|| RunError::Io(format!("no input file for frame {}", e.index + 1)))?;
            spade_core::image_io::read_alpha(f).map_err(|err| RunError::Io(err.to_string()))?
        } else {
            None
        };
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
        io(sink.write_alpha(e.output, a))?;
        if let Some(b) = &bar {
            b.set_position(e.index + 1);
        } else if log_progress && last_log.elapsed().as_secs_f64() >= PROGRESS_EVERY_S {
            // Not a terminal (a log file, a pipe): a line now and then instead of a bar.
            last_log = Instant::now();
            eprintln!(
                "spade-infer: {}",
                progress_line(e.index + 1, info.frames, t_run.elapsed().as_secs_f64())
            );
        }
        Ok(())
    });
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let summary = match result {
        Ok(s) => s,
        Err(RunError::Interrupted | RunError::Method(crate::methods::MethodError::Interrupted)) => return Err(Failure::Interrupted),
        Err(RunError::Io(msg)) => return Err(anyhow::anyhow!("{}: {msg}", cli.input.display()).into()),
        Err(e) => return Err(anyhow::anyhow!("{}: {e}", cli.input.display()).into()),
    };
    if summary.frames == 0 {
        return Err(anyhow::anyhow!("{}: zero frames", cli.input.display()).into());
    }
    // Without --force, nothing that appeared under an output name meanwhile is replaced.
    let out = sink.finish_as(cli.force)?;
    if let Some(m) = mask_sink {
        m.finish_as(cli.force)?;
    }
    if let Some(s) = sbs_sink {
        s.finish_as(cli.force)?;
    }
    let secs = t0.elapsed().as_secs_f64();
    let n = summary.frames as f64;
    Ok(RunReport {
        input: cli.input.clone(),
        output: out,
        method: method.id(),
        backend: backend.name(),
        frames: summary.frames,
        ms_per_frame: secs * 1e3 / n,
        model_ms_per_frame: summary.method_ms / n,
        windows: summary.windows,
        skipped: summary.skipped,
        seconds: secs,
        max_frames_held: summary.max_frames_held,
        size: (info.width, info.height),
        working: (ww, wh),
        tiles: method.tile_stats(),
        gate: method.gate_counts(),
    })
}

/// What a finished run reports.
#[derive(Clone, Debug, PartialEq)]
pub struct RunReport {
    pub input: PathBuf,
    pub output: PathBuf,
    /// The method's id (model hash for models).
    pub method: String,
    pub backend: String,
    pub frames: u64,
    /// Wall time per frame, decode to encode.
    pub ms_per_frame: f64,
    /// Time inside the method per frame.
    pub model_ms_per_frame: f64,
    pub windows: u64,
    pub skipped: u64,
    pub seconds: f64,
    pub max_frames_held: usize,
    /// The frames' size, and the working size the model ran at.
    pub size: (usize, usize),
    pub working: (usize, usize),
    /// Tiles of the working frames the model ran on and left out (sparse tiles; `None`: dense).
    pub tiles: Option<crate::working::TileStats>,
    /// The aligned model's frames fused and passed by its shut gate (`None`: no gate).
    pub gate: Option<crate::aligned::GateCounts>,
}

impl RunReport {
    /// Frames per second, decode to encode.
    pub fn fps(&self) -> f64 {
        if self.seconds > 0.0 {
            self.frames as f64 / self.seconds
        } else {
            0.0
        }
    }

    /// Share of working-frame tiles left out (0 when dense).
    pub fn skipped_share(&self) -> f64 {
        match self.tiles {
            Some(t) if t.run + t.skipped > 0 => t.skipped as f64 / (t.run + t.skipped) as f64,
            _ => 0.0,
        }
    }
}

impl RunReport {
    /// The `--json` line. Paths that are not UTF-8 are written lossily (JSON strings are UTF-8);
    /// the files themselves keep their names.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "input": self.input.to_string_lossy(), "output": self.output.to_string_lossy(),
            "method": self.method, "backend": self.backend,
            "frames": self.frames,
            "ms_per_frame": self.ms_per_frame, "model_ms_per_frame": self.model_ms_per_frame,
            "windows": self.windows, "skipped": self.skipped, "seconds": self.seconds,
            "fps": self.fps(),
            "max_frames_held": self.max_frames_held,
            "size": [self.size.0, self.size.1], "working_size": [self.working.0, self.working.1],
            "tiles_run": self.tiles.map(|t| t.run), "tiles_skipped": self.tiles.map(|t| t.skipped),
            "frames_fused": self.gate.map(|g| g.fused), "frames_gate_shut": self.gate.map(|g| g.shut),
        })
    }

    /// The one-line summary printed without `--json`.
    pub fn to_text(&self) -> String {
        let tiles = match self.tiles {
            Some(t) => format!(
                ", {} of {} tiles left out ({:.0}%)",
                t.skipped,
                t.run + t.skipped,
                100.0 * self.skipped_share()
            ),
            None => String::new(),
        };
        let gate = match self.gate {
            Some(g) if g.shut > 0 => format!(
                ", {} of {} frames with no glare for the neighbours to fill (the frame model's output, no flow)",
                g.shut,
                g.fused + g.shut
            ),
            _ => String::new(),
        };
        let working = if self.working != self.size {
            format!(" at {}x{}", self.working.0, self.working.1)
        } else {
            String::new()
        };
        format!(
            "spade-infer: {} frames of {}x{}{working}, {:.2} fps, {:.1} ms/frame ({:.1} in the method), {} windows, {} skipped{tiles}{gate}; {} -> {}",
            self.frames,
            self.size.0,
            self.size.1,
            self.fps(),
            self.ms_per_frame,
            self.model_ms_per_frame,
            self.windows,
            self.skipped,
            self.method,
            self.output.display()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_output_keeps_the_raw_name() {
        assert_eq!(default_output(Path::new("/v/clip.mp4")), Path::new("/v/clip_diffuse.mp4"));
        assert_eq!(default_output(Path::new("photo")), Path::new("photo_diffuse"));
        let d = tempfile::tempdir().unwrap();
        assert_eq!(
            default_output(d.path()),
            d.path()
                .parent()
                .unwrap()
                .join(format!("{}_diffuse", d.path().file_name().unwrap().to_str().unwrap()))
        );
        #[cfg(unix)]
        {
            use std::os::unix::ffi::OsStrExt;
            let raw = std::ffi::OsStr::from_bytes(b"/v/caf\xe9.mp4");
            let out = default_output(Path::new(raw));
            assert_eq!(out.as_os_str().as_bytes(), b"/v/caf\xe9_diffuse.mp4");
        }
    }

    #[test]
    fn progress_lines_give_frames_fps_and_time_left() {
        assert_eq!(progress_line(50, Some(18000), 10.0), "50/18000 frames, 5.0 fps, 59 min 50 s left");
        assert_eq!(progress_line(7, None, 2.0), "7 frames, 3.5 fps");
        assert_eq!(progress_line(0, Some(10), 0.0), "0 frames, 0.0 fps");
    }

    #[test]
    fn the_aligned_models_windows_keep_its_context_until_the_frames_do_not_fit() {
        // 1080p, reduced frames kept: 16 outputs a call with the full radius of 8, no note.
        let hd = fit_context(1920, 1080, 16, 8, 1.5, 0.0, true);
        assert_eq!((hd.window, hd.overlap, hd.note.is_some()), (32, 8, false), "{hd:?}");
        // 4K: fewer outputs a call, still the radius of 8 (9 full frames held, 1 output, 4 in
        // flight: 1.4 GB).
        let uhd = fit_context(3840, 2160, 16, 8, 1.5, 0.0, true);
        assert_eq!((uhd.window, uhd.overlap, uhd.note.is_none()), (17, 8, true), "{uhd:?}");
        // Without the reduced copies the whole window is held: the radius shrinks, said.
        let full = fit_context(3840, 2160, 16, 8, 1.5, 0.0, false);
        assert!(full.overlap < 8 && full.window == 2 * full.overlap + 1, "{full:?}");
        let note = full.note.unwrap();
        assert!(note.contains("8 neighbours each side") && note.contains("instead"), "{note}");
        // A window given larger than 4 x the context is kept.
        assert_eq!(fit_context(640, 480, 48, 8, 1.5, 0.0, true).window, 48);
        // Nothing fits: one frame a call, no context, still a run.
        let tiny = fit_context(7680, 4320, 16, 8, 0.1, 0.0, true);
        assert_eq!((tiny.window, tiny.overlap), (1, 0));
    }

    #[test]
    fn memory_fit_shrinks_windows_only_for_large_frames() {
        let hd = fit_memory(1920, 1080, 16, 4, true, 1.5, 0.0);
        assert_eq!((hd.window, hd.overlap, hd.note), (16, 4, None));
        let uhd = fit_memory(3840, 2160, 16, 4, true, 1.5, 0.0);
        assert!(uhd.window < 16 && uhd.window >= 2 && uhd.overlap * 2 <= uhd.window, "{uhd:?}");
        assert!(frames_held(uhd.window, uhd.overlap) as f64 * 3840.0 * 2160.0 * 12.0 <= 1.5e9);
        assert!(uhd.note.unwrap().contains("windows of 16"));
        // 8K: down to the floor of 2 frames, never 0.
        assert_eq!(fit_memory(7680, 4320, 16, 4, true, 1.5, 0.0).window, 2);
        assert_eq!(fit_memory(1920, 1080, 16, 4, false, 1.5, 0.0).chunk, 4);
        assert_eq!(fit_memory(7680, 4320, 16, 4, false, 1.5, 0.0).chunk, 1);
    }

    /// The model's working memory counts: 1080p at a 192x128 working size with ONNX Runtime's
    /// 4 KB a pixel does not fit windows of 16 in 1.5 GB (0.84 GB of frames + 1.6 GB), so the
    /// window shrinks to the largest that fits (9: 0.55 + 0.91 GB), with a note; OpenVINO's
    /// smaller working memory keeps a larger window; a frame method is not limited by it.
    #[test]
    fn memory_fit_counts_the_models_working_memory() {
        use crate::openvino_backend::Precision;
        let px = (192 * 128) as f64;
        let ort = fit_memory(1620, 1080, 16, 4, true, 1.5, px * model_bytes_per_pixel(Backend::Ort));
        assert_eq!((ort.window, ort.overlap), (9, 4), "{ort:?}");
        let need = |w: usize, o: usize| frames_held(w, o) as f64 * 1620.0 * 1080.0 * 12.0 + w as f64 * px * 4096.0;
        assert!(need(9, 4) <= 1.5e9 && need(10, 4) > 1.5e9);
        assert!(ort.note.unwrap().contains("model memory"));
        let ov = fit_memory(
            1620,
            1080,
            16,
            4,
            true,
            1.5,
            px * model_bytes_per_pixel(Backend::OpenVino(Precision::F32)),
        );
        assert!(ov.window > ort.window && ov.window < 16, "{ov:?}");
        let frame = fit_memory(1620, 1080, 16, 4, false, 1.5, px * 4096.0);
        assert_eq!(frame.chunk, 4);
        // Enormous model memory: the floor of 2 frames still holds.
        assert_eq!(fit_memory(1620, 1080, 16, 4, true, 1.5, 1e12).window, 2);
    }

    #[test]
    fn the_report_json_takes_any_path() {
        #[cfg(unix)]
        let input = {
            use std::os::unix::ffi::OsStrExt;
            PathBuf::from(std::ffi::OsStr::from_bytes(b"/v/caf\xe9.mp4"))
        };
        #[cfg(not(unix))]
        let input = PathBuf::from("/v/clip.mp4");
        let r = RunReport {
            input,
            output: PathBuf::from("/v/out.mp4"),
            method: "frame@abc".into(),
            backend: "ort".into(),
            frames: 4,
            ms_per_frame: 2.5,
            model_ms_per_frame: 2.0,
            windows: 0,
            skipped: 1,
            seconds: 0.01,
            max_frames_held: 3,
            size: (64, 48),
            working: (64, 48),
            tiles: None,
            gate: None,
        };
        let j = r.to_json();
        assert_eq!(j["frames"], 4);
        assert_eq!(j["output"], "/v/out.mp4");
        assert!(j["input"].as_str().unwrap().starts_with("/v/caf"));
        assert!(j["frames_gate_shut"].is_null());
        assert!(
            r.to_text()
                .contains("4 frames of 64x48, 400.00 fps, 2.5 ms/frame (2.0 in the method), 0 windows, 1 skipped; frame@abc -> /v/out.mp4")
        );
        // The aligned model's gate: the frames it was shut on are said.
        let g = RunReport {
            gate: Some(crate::aligned::GateCounts { fused: 1, shut: 3 }),
            ..r
        };
        assert_eq!(
            (g.to_json()["frames_fused"].clone(), g.to_json()["frames_gate_shut"].clone()),
            (1.into(), 3.into())
        );
        assert!(
            g.to_text().contains(
                "1 skipped, 3 of 4 frames with no glare for the neighbours to fill (the frame model's output, no flow); frame@abc"
            ),
            "{}",
            g.to_text()
        );
    }
}
