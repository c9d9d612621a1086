//! Video through the `ffmpeg` and `ffprobe` programs over pipes: any format ffmpeg reads is
//! decoded to RGB frames one at a time (bounded memory), and frames are encoded to H.264 (or
//! lossless RGB H.264) with the source's frame rate and, on request, its audio.
//!
//! Rotation: ffmpeg rotates frames upright on decode, so `VideoInfo::{width, height}` are the
//! displayed size (stored size swapped for 90/270 degrees) and the output carries no rotation.
//! Variable frame rate: decoded with `-fps_mode passthrough`, so no frame is duplicated or
//! dropped; the output is written at the average frame rate.
//!
//! Signals: the decoder and encoder run in a process group of their own, so a terminal's Ctrl-C
//! (sent to the whole foreground group) reaches only the program, which stops in order and ends
//! them (dropping a reader or writer kills its ffmpeg); [`end_children`] ends them on a hard stop.

use crate::atomic::AtomicPath;
use crate::error::{Error, Result};
use crate::frame::Frame;
use std::io::{BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};

/// Process ids of the decoders and encoders running now (spawned, not yet waited for).
static RUNNING: Mutex<Vec<u32>> = Mutex::new(Vec::new());

fn running() -> std::sync::MutexGuard<'static, Vec<u32>> {
    RUNNING.lock().unwrap_or_else(|e| e.into_inner())
}

/// Spawn an ffmpeg decoder or encoder in a process group of its own, and track it.
fn spawn_tracked(cmd: &mut Command) -> Result<Child> {
    use std::os::unix::process::CommandExt;
    cmd.process_group(0);
    // Held across the spawn, so that `end_children` cannot miss a child being started.
    let mut ids = running();
    let child = cmd.spawn().map_err(|e| Error::MissingTool {
        tool: "ffmpeg".into(),
        why: e.to_string(),
    })?;
    ids.push(child.id());
    Ok(child)
}

/// Wait for a tracked child (killed first if `kill`) and stop tracking it. A waited-for process
/// id may be reused, so it leaves the list right after the wait.
fn reap(mut child: Child, kill: bool) -> Option<ExitStatus> {
    if kill {
        let _ = child.kill();
    }
    let status = child.wait().ok();
    let id = child.id();
    running().retain(|&p| p != id);
    status
}

/// Kill every ffmpeg decoder and encoder still running (for a program that stops at once, e.g. on
/// a second Ctrl-C, without dropping its readers and writers): their group does not get the
/// terminal's signals. Returns how many there were.
pub fn end_children() -> usize {
    let ids = running();
    for &p in ids.iter() {
        // SAFETY: kill(2) with a process id this program spawned and has not waited for.
        unsafe {
            libc::kill(p as libc::pid_t, libc::SIGKILL);
        }
    }
    ids.len()
}

/// A frame rate as ffmpeg states it, `num/den`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Rational {
    pub num: u32,
    pub den: u32,
}

impl Rational {
    pub const fn new(num: u32, den: u32) -> Self {
        Rational { num, den }
    }
    pub fn as_f64(self) -> f64 {
        self.num as f64 / self.den.max(1) as f64
    }
    fn parse(s: &str) -> Option<Rational> {
        let (a, b) = s.split_once('/').unwrap_or((s, "1"));
        let r = Rational {
            num: a.trim().parse().ok()?,
            den: b.trim().parse().ok()?,
        };
        (r.num > 0 && r.den > 0).then_some(r)
    }
}

impl std::fmt::Display for Rational {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.num, self.den)
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct VideoInfo {
    /// Displayed size, after rotation: the size of the decoded frames.
    pub width: usize,
    pub height: usize,
    /// Rotation in degrees as stored in the file (display matrix or `rotate` tag), 0 if none.
    pub rotation: i32,
    /// Average frame rate (falls back to the stream's base rate).
    pub fps: Rational,
    /// True when the stream's base rate and average rate differ (variable frame rate).
    pub variable_frame_rate: bool,
    /// Frame count announced by the container, if it announces one.
    pub frames: Option<u64>,
    pub has_audio: bool,
    pub codec: String,
    pub pix_fmt: String,
    /// More than 8 bits per sample: decoded through 16-bit RGB.
    pub high_bit_depth: bool,
}

fn tool(name: &str) -> Result<PathBuf> {
    let var = format!("SPADE_{}", name.to_ascii_uppercase());
    if let Some(p) = std::env::var_os(&var) {
        return Ok(PathBuf::from(p));
    }
    let path = std::env::var_os("PATH").unwrap_or_default();
    for dir in std::env::split_paths(&path) {
        let p = dir.join(name);
        if p.is_file() {
            return Ok(p);
        }
    }
    Err(Error::MissingTool {
        tool: name.into(),
        why: format!("not on PATH and {var} not set"),
    })
}

pub fn ffmpeg() -> Result<PathBuf> {
    tool("ffmpeg")
}
pub fn ffprobe() -> Result<PathBuf> {
    tool("ffprobe")
}

fn last_line(s: &str) -> String {
    s.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("").trim().to_string()
}

/// Read a video's stream properties with ffprobe.
pub fn probe(path: impl AsRef<Path>) -> Result<VideoInfo> {
    let path = path.as_ref();
    if !path.exists() {
        return Err(Error::io(path, std::io::Error::new(std::io::ErrorKind::NotFound, "no such file")));
    }
    let out = Command::new(ffprobe()?)
        .args(["-v", "error", "-print_format", "json", "-show_streams", "-show_format"])
        .arg(path)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| Error::MissingTool {
            tool: "ffprobe".into(),
            why: e.to_string(),
        })?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        return Err(Error::format(path, format!("not a video ffmpeg can read: {}", last_line(&stderr))));
    }
    parse_probe(path, &out.stdout)
}

/// `VideoInfo` from ffprobe's JSON (`-show_streams -show_format`) for `path` (named in errors).
/// Any bytes give a value or an error, never a panic (fuzzed in core/tests/readers.rs).
pub fn parse_probe(path: &Path, json: &[u8]) -> Result<VideoInfo> {
    let v: serde_json::Value = serde_json::from_slice(json).map_err(|e| Error::format(path, format!("unreadable ffprobe output: {e}")))?;
    let streams = v["streams"].as_array().cloned().unwrap_or_default();
    let is_pic = |s: &serde_json::Value| s["disposition"]["attached_pic"].as_i64() == Some(1);
    let video = streams
        .iter()
        .find(|s| s["codec_type"] == "video" && !is_pic(s))
        .ok_or_else(|| Error::format(path, "no video stream"))?;
    let has_audio = streams.iter().any(|s| s["codec_type"] == "audio");
    let sw = video["width"].as_u64().unwrap_or(0) as usize;
    let sh = video["height"].as_u64().unwrap_or(0) as usize;
    if sw == 0 || sh == 0 {
        return Err(Error::format(path, "video stream has no size (damaged file?)"));
    }
    let mut rotation = 0i32;
    if let Some(list) = video["side_data_list"].as_array() {
        for sd in list {
            if let Some(r) = sd["rotation"].as_f64() {
                rotation = r.round() as i32;
            }
        }
    }
    if rotation == 0
        && let Some(r) = video["tags"]["rotate"].as_str().and_then(|s| s.parse::<i32>().ok())
    {
        rotation = r;
    }
    let (width, height) = if rotation.rem_euclid(180) == 90 { (sh, sw) } else { (sw, sh) };
    let base = video["r_frame_rate"].as_str().and_then(Rational::parse);
    let avg = video["avg_frame_rate"].as_str().and_then(Rational::parse);
    let fps = avg.or(base).ok_or_else(|| Error::format(path, "video stream has no frame rate"))?;
    let variable_frame_rate = matches!((base, avg), (Some(b), Some(a)) if (b.as_f64() - a.as_f64()).abs() > 1e-3 * a.as_f64());
    let frames = video["nb_frames"].as_str().and_then(|s| s.parse().ok()).filter(|&n: &u64| n > 0);
    let pix_fmt = video["pix_fmt"].as_str().unwrap_or("").to_string();
    let high_bit_depth = ["10", "12", "14", "16", "48", "64", "f32", "f16"]
        .iter()
        .any(|d| pix_fmt.contains(d));
    Ok(VideoInfo {
        width,
        height,
        rotation,
        fps,
        variable_frame_rate,
        frames,
        has_audio,
        codec: video["codec_name"].as_str().unwrap_or("").to_string(),
        pix_fmt,
        high_bit_depth,
    })
}

/// Collects the tail of a child's stderr on a thread, so the pipe never fills up.
fn drain_stderr(child: &mut Child) -> Arc<Mutex<String>> {
    let buf = Arc::new(Mutex::new(String::new()));
    if let Some(mut err) = child.stderr.take() {
        let b = buf.clone();
        std::thread::spawn(move || {
            let mut chunk = [0u8; 4096];
            while let Ok(n) = err.read(&mut chunk) {
                if n == 0 {
                    break;
                }
                let mut s = b.lock().unwrap();
                s.push_str(&String::from_utf8_lossy(&chunk[..n]));
                if s.len() > 16_384 {
                    let cut = s.len() - 8192;
                    let cut = (cut..s.len()).find(|&i| s.is_char_boundary(i)).unwrap_or(s.len());
                    s.drain(..cut);
                }
            }
        });
    }
    buf
}

/// Streams decoded frames of a video; one frame in memory at a time.
pub struct VideoReader {
    path: PathBuf,
    info: VideoInfo,
    child: Option<Child>,
    stdout: Option<BufReader<ChildStdout>>,
    stderr: Arc<Mutex<String>>,
    buf: Vec<u8>,
    decoded: u64,
    done: bool,
}

impl VideoReader {
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let info = probe(&path)?;
        let pix = if info.high_bit_depth { "rgb48le" } else { "rgb24" };
        let mut cmd = Command::new(ffmpeg()?);
        cmd.args(["-v", "error", "-nostdin", "-xerror", "-i"])
            .arg(&path)
            .args([
                "-map",
                "0:v:0",
                "-fps_mode",
                "passthrough",
                "-f",
                "rawvideo",
                "-pix_fmt",
                pix,
                "pipe:1",
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = spawn_tracked(&mut cmd)?;
        let stderr = drain_stderr(&mut child);
        let stdout = child.stdout.take().map(|s| BufReader::with_capacity(1 << 20, s));
        let bytes = info.width * info.height * 3 * if info.high_bit_depth { 2 } else { 1 };
        Ok(VideoReader {
            path,
            info,
            child: Some(child),
            stdout,
            stderr,
            buf: vec![0; bytes],
            decoded: 0,
            done: false,
        })
    }

    pub fn info(&self) -> &VideoInfo {
        &self.info
    }

    /// Frames decoded so far.
    pub fn decoded(&self) -> u64 {
        self.decoded
    }

    fn fail(&mut self, msg: String) -> Option<Result<Frame>> {
        self.done = true;
        if let Some(c) = self.child.take() {
            reap(c, true);
        }
        Some(Err(Error::format(&self.path, msg)))
    }

    /// Called at the end of the stream: did ffmpeg end cleanly, and did we get every frame?
    fn finish(&mut self) -> Option<Result<Frame>> {
        self.done = true;
        self.stdout = None;
        let status = self.child.take().and_then(|c| reap(c, false));
        let err = self.stderr.lock().unwrap().clone();
        let n = self.decoded;
        if !status.is_some_and(|s| s.success()) {
            let of = self.info.frames.map(|m| format!(" of {m}")).unwrap_or_default();
            return Some(Err(Error::format(
                &self.path,
                format!("stream breaks after frame {n}{of} (truncated or damaged): {}", last_line(&err)),
            )));
        }
        if n == 0 {
            return Some(Err(Error::format(&self.path, "video has zero frames")));
        }
        if let Some(expected) = self.info.frames
            && n < expected
            && !err.trim().is_empty()
        {
            return Some(Err(Error::format(
                &self.path,
                format!(
                    "stream breaks after frame {n} of {expected} (truncated or damaged): {}",
                    last_line(&err)
                ),
            )));
        }
        None
    }
}

impl Iterator for VideoReader {
    type Item = Result<Frame>;

    fn next(&mut self) -> Option<Result<Frame>> {
        if self.done {
            return None;
        }
        let stdout = self.stdout.as_mut()?;
        let mut filled = 0;
        while filled < self.buf.len() {
            match stdout.read(&mut self.buf[filled..]) {
                Ok(0) => break,
                Ok(k) => filled += k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => {
                    return self.fail(format!("reading decoded frame {}: {e}", self.decoded + 1));
                }
            }
        }
        if filled == 0 {
            return self.finish();
        }
        if filled < self.buf.len() {
            let n = self.decoded;
            return self.fail(format!("stream breaks inside frame {} (after {n} whole frames)", n + 1));
        }
        self.decoded += 1;
        let (w, h) = (self.info.width, self.info.height);
        let frame = if self.info.high_bit_depth {
            let words: Vec<u16> = self.buf.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
            Frame::from_rgb16(w, h, &words)
        } else {
            Frame::from_rgb8(w, h, &self.buf)
        };
        Some(frame)
    }
}

impl Drop for VideoReader {
    fn drop(&mut self) {
        if let Some(c) = self.child.take() {
            reap(c, true);
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VideoCodec {
    /// H.264 4:2:0, BT.709 tagged, at the given CRF (18 is visually lossless for most content),
    /// with an x264 speed preset.
    H264 { crf: u8, preset: X264Preset },
    /// Lossless: RGB H.264 at QP 0 (`libx264rgb`); decodes back to the exact 8-bit frames.
    Lossless,
}

/// x264's speed presets, fastest first: each trades encoding time for file size at a given CRF.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum X264Preset {
    Ultrafast,
    Superfast,
    Veryfast,
    Faster,
    Fast,
    Medium,
    Slow,
    Slower,
    Veryslow,
}

impl X264Preset {
    pub const ALL: [X264Preset; 9] = [
        X264Preset::Ultrafast,
        X264Preset::Superfast,
        X264Preset::Veryfast,
        X264Preset::Faster,
        X264Preset::Fast,
        X264Preset::Medium,
        X264Preset::Slow,
        X264Preset::Slower,
        X264Preset::Veryslow,
    ];

    /// The name x264 (and ffmpeg's `-preset`) knows it by.
    pub fn as_str(self) -> &'static str {
        match self {
            X264Preset::Ultrafast => "ultrafast",
            X264Preset::Superfast => "superfast",
            X264Preset::Veryfast => "veryfast",
            X264Preset::Faster => "faster",
            X264Preset::Fast => "fast",
            X264Preset::Medium => "medium",
            X264Preset::Slow => "slow",
            X264Preset::Slower => "slower",
            X264Preset::Veryslow => "veryslow",
        }
    }
}

impl std::str::FromStr for X264Preset {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        X264Preset::ALL.into_iter().find(|p| p.as_str() == s).ok_or_else(|| {
            let names: Vec<&str> = X264Preset::ALL.iter().map(|p| p.as_str()).collect();
            format!("unknown x264 preset `{s}` (one of {})", names.join(", "))
        })
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct VideoWriterOptions {
    pub fps: Rational,
    pub codec: VideoCodec,
    /// Copy the audio streams of this file into the output, if it has any.
    pub audio_from: Option<PathBuf>,
}

impl Default for VideoWriterOptions {
    fn default() -> Self {
        VideoWriterOptions {
            fps: Rational::new(30, 1),
            codec: VideoCodec::H264 {
                crf: 18,
                preset: X264Preset::Medium,
            },
            audio_from: None,
        }
    }
}

/// Encodes frames to a video file, atomically: the file appears under its name at `finish`.
pub struct VideoWriter {
    out: Option<AtomicPath>,
    child: Option<Child>,
    stdin: Option<ChildStdin>,
    stderr: Arc<Mutex<String>>,
    width: usize,
    height: usize,
    written: u64,
    /// The 8-bit copy of the frame being written, kept between frames.
    bytes: Vec<u8>,
}

impl VideoWriter {
    pub fn create(path: impl AsRef<Path>, width: usize, height: usize, opts: &VideoWriterOptions) -> Result<Self> {
        let path = path.as_ref();
        if width == 0 || height == 0 {
            return Err(Error::format(path, "cannot encode frames of zero size"));
        }
        let out = AtomicPath::new(path)?;
        let mut cmd = Command::new(ffmpeg()?);
        cmd.args(["-v", "error", "-nostdin", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s"])
            .arg(format!("{width}x{height}"))
            .arg("-framerate")
            .arg(opts.fps.to_string())
            .args(["-i", "pipe:0"]);
        let audio = opts.audio_from.as_ref().filter(|a| probe(a).map(|i| i.has_audio).unwrap_or(false));
        if let Some(a) = audio {
            cmd.arg("-i")
                .arg(a)
                .args(["-map", "0:v:0", "-map", "1:a?", "-c:a", "copy", "-shortest"]);
        }
        match opts.codec {
            VideoCodec::H264 { crf, preset } => {
                // 4:2:0 needs even sizes: pad by one edge pixel if needed (stated in the docs).
                let mut vf = String::new();
                if width % 2 == 1 || height % 2 == 1 {
                    vf.push_str("pad=ceil(iw/2)*2:ceil(ih/2)*2,");
                }
                vf.push_str("scale=out_color_matrix=bt709:out_range=tv,format=yuv420p");
                cmd.args(["-c:v", "libx264", "-preset", preset.as_str(), "-crf"])
                    .arg(crf.to_string())
                    .arg("-vf")
                    .arg(vf)
                    .args([
                        "-colorspace",
                        "bt709",
                        "-color_primaries",
                        "bt709",
                        "-color_trc",
                        "bt709",
                        "-color_range",
                        "tv",
                    ]);
            }
            VideoCodec::Lossless => {
                cmd.args(["-c:v", "libx264rgb", "-qp", "0", "-preset", "veryfast", "-pix_fmt", "rgb24"]);
            }
        }
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
        if ext == "mp4" || ext == "mov" {
            cmd.args(["-movflags", "+faststart"]);
        }
        cmd.arg(out.temp());
        cmd.stdin(Stdio::piped()).stdout(Stdio::null()).stderr(Stdio::piped());
        let mut child = spawn_tracked(&mut cmd)?;
        let stderr = drain_stderr(&mut child);
        let stdin = child.stdin.take();
        Ok(VideoWriter {
            out: Some(out),
            child: Some(child),
            stdin,
            stderr,
            width,
            height,
            written: 0,
            bytes: Vec::new(),
        })
    }

    fn path(&self) -> PathBuf {
        self.out.as_ref().map(|o| o.final_path().to_path_buf()).unwrap_or_default()
    }

    pub fn write(&mut self, frame: &Frame) -> Result<()> {
        if frame.dims() != (self.width, self.height) {
            return Err(Error::format(
                self.path(),
                format!(
                    "frame {} is {}x{}, the video is {}x{}",
                    self.written + 1,
                    frame.width(),
                    frame.height(),
                    self.width,
                    self.height
                ),
            ));
        }
        frame.to_rgb8_into(&mut self.bytes);
        let res = self.stdin.as_mut().map(|s| s.write_all(&self.bytes));
        if let Some(Err(e)) = res {
            let err = self.stderr.lock().unwrap().clone();
            return Err(Error::format(
                self.path(),
                format!("encoder stopped at frame {}: {e} {}", self.written + 1, last_line(&err)),
            ));
        }
        self.written += 1;
        Ok(())
    }

    pub fn written(&self) -> u64 {
        self.written
    }

    /// Finish encoding and rename into place, replacing a file there (`--force`).
    pub fn finish(self) -> Result<PathBuf> {
        self.finish_with(AtomicPath::commit)
    }

    /// Finish encoding and rename into place only if nothing is there (see
    /// `AtomicPath::commit_new`).
    pub fn finish_new(self) -> Result<PathBuf> {
        self.finish_with(AtomicPath::commit_new)
    }

    fn finish_with(mut self, commit: fn(AtomicPath) -> Result<PathBuf>) -> Result<PathBuf> {
        drop(self.stdin.take());
        let status = self.child.take().and_then(|c| reap(c, false));
        let err = self.stderr.lock().unwrap().clone();
        if self.written == 0 {
            return Err(Error::format(self.path(), "no frames to encode"));
        }
        if !status.is_some_and(|s| s.success()) {
            return Err(Error::format(self.path(), format!("encoding failed: {}", last_line(&err))));
        }
        commit(self.out.take().unwrap())
    }
}

impl Drop for VideoWriter {
    fn drop(&mut self) {
        drop(self.stdin.take());
        if let Some(c) = self.child.take() {
            reap(c, true);
        }
        // `out` drops after this and removes the temporary.
    }
}
