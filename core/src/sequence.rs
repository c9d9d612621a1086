//! One entry point for "frames from somewhere" and "frames to somewhere": a video file, a
//! numbered image folder, or a single image, chosen from the path.

use crate::atomic::AtomicPath;
use crate::error::{Error, Result};
use crate::folder::{FolderFormat, FolderWriter, ImageFolder};
use crate::frame::Frame;
use crate::image_io::{self, ExrPrecision, ImageKind, PngDepth};
use crate::video::{Rational, VideoReader, VideoWriter, VideoWriterOptions};
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SourceKind {
    Video,
    Folder,
    Image,
}

#[derive(Clone, Debug, PartialEq)]
pub struct SourceInfo {
    pub kind: SourceKind,
    pub width: usize,
    pub height: usize,
    /// Frame rate for videos; None for folders and images.
    pub fps: Option<Rational>,
    /// Number of frames when known in advance.
    pub frames: Option<u64>,
    pub has_audio: bool,
}

/// A stream of frames, read one at a time.
pub struct FrameSource {
    info: SourceInfo,
    iter: Box<dyn Iterator<Item = Result<Frame>> + Send>,
}

impl FrameSource {
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        if path.is_dir() {
            let folder = ImageFolder::open(path)?;
            let (width, height) = folder.dims();
            let n = folder.len();
            let info = SourceInfo {
                kind: SourceKind::Folder,
                width,
                height,
                fps: None,
                frames: Some(n as u64),
                has_audio: false,
            };
            return Ok(FrameSource {
                info,
                iter: Box::new((0..n).map(move |i| folder.read(i))),
            });
        }
        if !path.exists() {
            return Err(Error::io(
                path,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder"),
            ));
        }
        if ImageKind::of(path).is_some() {
            let (width, height) = image_io::image_dims(path)?;
            let info = SourceInfo {
                kind: SourceKind::Image,
                width,
                height,
                fps: None,
                frames: Some(1),
                has_audio: false,
            };
            let p = path.to_path_buf();
            return Ok(FrameSource {
                info,
                iter: Box::new(std::iter::once_with(move || image_io::read_image(&p))),
            });
        }
        let reader = VideoReader::open(path)?;
        let v = reader.info().clone();
        let info = SourceInfo {
            kind: SourceKind::Video,
            width: v.width,
            height: v.height,
            fps: Some(v.fps),
            frames: v.frames,
            has_audio: v.has_audio,
        };
        Ok(FrameSource {
            info,
            iter: Box::new(reader),
        })
    }

    pub fn info(&self) -> &SourceInfo {
        &self.info
    }
}

impl Iterator for FrameSource {
    type Item = Result<Frame>;
    fn next(&mut self) -> Option<Result<Frame>> {
        self.iter.next()
    }
}

/// Frames decoded ahead on another thread, at most `depth` waiting: decoding (and the 8-bit to f32
/// conversion) overlaps with whatever the caller does with the previous frame. Dropping it stops
/// the thread at its next frame.
pub struct Prefetch {
    rx: std::sync::mpsc::Receiver<Result<Frame>>,
}

impl Prefetch {
    pub fn new(mut source: impl Iterator<Item = Result<Frame>> + Send + 'static, depth: usize) -> Prefetch {
        let (tx, rx) = std::sync::mpsc::sync_channel(depth.max(1));
        std::thread::spawn(move || {
            for item in source.by_ref() {
                let failed = item.is_err();
                if tx.send(item).is_err() || failed {
                    break;
                }
            }
        });
        Prefetch { rx }
    }
}

impl Iterator for Prefetch {
    type Item = Result<Frame>;
    fn next(&mut self) -> Option<Result<Frame>> {
        self.rx.recv().ok()
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SinkKind {
    Video,
    Folder,
    Image,
}

/// The outputs spade writes, for messages.
pub const SUPPORTED_OUTPUTS: &str =
    "a video (.mp4, .mkv, .mov, .avi: H.264), an image (.png, .exr), or a folder (a path without an extension, or an existing folder)";

/// What a path names as an output: by extension, a video or an image; no extension (or an
/// existing folder), a folder. Anything else is refused here, before any work, naming what is
/// supported.
pub fn sink_kind(path: &Path) -> Result<SinkKind> {
    if path.is_dir() {
        return Ok(SinkKind::Folder);
    }
    let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
    match ext.as_deref() {
        None => Ok(SinkKind::Folder),
        Some("mp4" | "mkv" | "mov" | "avi") => Ok(SinkKind::Video),
        Some("png" | "exr") => Ok(SinkKind::Image),
        Some("webm") => Err(Error::format(
            path,
            format!("WebM cannot hold the H.264 spade writes; write {SUPPORTED_OUTPUTS}"),
        )),
        Some("jpg" | "jpeg") => Err(Error::format(
            path,
            format!("JPEG output is not written (lossy, 8-bit, no alpha); write {SUPPORTED_OUTPUTS}"),
        )),
        Some(e) => Err(Error::format(
            path,
            format!("unknown output format `.{e}`; write {SUPPORTED_OUTPUTS}"),
        )),
    }
}

/// Where frames go. Everything is written under a temporary name and appears at `finish`.
pub enum FrameSink {
    Video(VideoWriter),
    Folder(FolderWriter),
    /// One frame, written under a temporary name (the `AtomicPath`) once it is given.
    Image {
        path: PathBuf,
        written: Option<AtomicPath>,
        /// Sample depth of a PNG image.
        depth: PngDepth,
    },
}

impl FrameSink {
    pub fn create(
        path: impl AsRef<Path>,
        width: usize,
        height: usize,
        video: &VideoWriterOptions,
        folder_format: FolderFormat,
    ) -> Result<Self> {
        let path = path.as_ref();
        Ok(match sink_kind(path)? {
            SinkKind::Video => FrameSink::Video(VideoWriter::create(path, width, height, video)?),
            SinkKind::Folder => FrameSink::Folder(FolderWriter::create(path, folder_format)?),
            SinkKind::Image => FrameSink::Image {
                path: path.to_path_buf(),
                written: None,
                depth: match folder_format {
                    FolderFormat::Png(d) => d,
                    FolderFormat::Exr(_) => PngDepth::Eight,
                },
            },
        })
    }

    pub fn write(&mut self, frame: &Frame) -> Result<()> {
        self.write_alpha(frame, None)
    }

    /// The next frame with its alpha channel where the output keeps one (PNG images and PNG
    /// frame folders); videos and EXR are RGB.
    pub fn write_alpha(&mut self, frame: &Frame, alpha: Option<&[f32]>) -> Result<()> {
        match self {
            FrameSink::Video(v) => v.write(frame),
            FrameSink::Folder(f) => f.write_alpha(frame, alpha),
            FrameSink::Image { path, written, depth } => {
                if written.is_some() {
                    return Err(Error::format(
                        &*path,
                        "an image output holds one frame; name a folder or a video for more",
                    ));
                }
                let a = AtomicPath::new(&*path)?;
                match ImageKind::of(path) {
                    Some(ImageKind::Exr) => image_io::write_exr(a.temp(), frame, ExrPrecision::Float)?,
                    Some(ImageKind::Png) => image_io::write_png_alpha(a.temp(), frame, alpha, *depth)?,
                    _ => return Err(Error::format(&*path, "images are written as .png or .exr")),
                }
                *written = Some(a);
                Ok(())
            }
        }
    }

    /// Put the output in place, replacing what spade may replace (`--force`: a file, or a folder
    /// spade wrote).
    pub fn finish(self) -> Result<PathBuf> {
        self.finish_as(true)
    }

    /// Put the output in place only if nothing appeared under its name meanwhile.
    pub fn finish_new(self) -> Result<PathBuf> {
        self.finish_as(false)
    }

    pub fn finish_as(self, replace: bool) -> Result<PathBuf> {
        match self {
            FrameSink::Video(v) => {
                if replace {
                    v.finish()
                } else {
                    v.finish_new()
                }
            }
            FrameSink::Folder(f) => {
                if replace {
                    f.finish()
                } else {
                    f.finish_new()
                }
            }
            FrameSink::Image { written: Some(a), .. } => {
                if replace {
                    a.commit()
                } else {
                    a.commit_new()
                }
            }
            FrameSink::Image { path, written: None, .. } => Err(Error::format(path, "no frame written")),
        }
    }
}

/// A sink written on another thread, at most `depth` frames queued: encoding (the f32 to 8-bit
/// conversion and the pipe to ffmpeg) overlaps with computing the next frame. The first write
/// error comes back from the next `write` or from `finish`; dropping it unfinished drops the sink
/// (which removes its partial output).
pub struct WriteBehind {
    tx: Option<std::sync::mpsc::SyncSender<(Frame, Option<Vec<f32>>)>>,
    worker: Option<std::thread::JoinHandle<(FrameSink, Result<()>)>>,
}

impl WriteBehind {
    pub fn new(mut sink: FrameSink, depth: usize) -> WriteBehind {
        let (tx, rx) = std::sync::mpsc::sync_channel::<(Frame, Option<Vec<f32>>)>(depth.max(1));
        let worker = std::thread::spawn(move || {
            for (f, a) in rx {
                if let Err(e) = sink.write_alpha(&f, a.as_deref()) {
                    return (sink, Err(e));
                }
            }
            (sink, Ok(()))
        });
        WriteBehind {
            tx: Some(tx),
            worker: Some(worker),
        }
    }

    fn join(&mut self) -> (FrameSink, Result<()>) {
        self.tx = None;
        self.worker
            .take()
            .expect("joined once")
            .join()
            .unwrap_or_else(|_| panic!("the sink's writer thread panicked"))
    }

    pub fn write(&mut self, frame: Frame) -> Result<()> {
        self.write_alpha(frame, None)
    }

    pub fn write_alpha(&mut self, frame: Frame, alpha: Option<Vec<f32>>) -> Result<()> {
        let tx = self.tx.as_ref().expect("not finished");
        if tx.send((frame, alpha)).is_err() {
            // The writer stopped: it failed.
            let (_, r) = self.join();
            return Err(r.err().unwrap_or_else(|| Error::Invalid("the sink's writer stopped".into())));
        }
        Ok(())
    }

    pub fn finish(self) -> Result<PathBuf> {
        self.finish_as(true)
    }

    /// `finish` (replace: `--force`) or `finish_new` of the sink, after the queue drains.
    pub fn finish_as(mut self, replace: bool) -> Result<PathBuf> {
        let (sink, r) = self.join();
        r?;
        sink.finish_as(replace)
    }
}

impl Drop for WriteBehind {
    fn drop(&mut self) {
        if self.worker.is_some() {
            let _ = self.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prefetch_keeps_order_and_stops_at_the_first_error() {
        let items: Vec<Result<Frame>> = (0..5)
            .map(|i| {
                if i == 3 {
                    Err(crate::Error::Invalid("frame 3 is broken".into()))
                } else {
                    Ok(Frame::filled(2, 2, [i as f32; 3]))
                }
            })
            .collect();
        let got: Vec<Result<Frame>> = Prefetch::new(items.into_iter(), 2).collect();
        assert_eq!(got.len(), 4, "nothing after the error");
        for (i, f) in got[..3].iter().enumerate() {
            assert_eq!(f.as_ref().unwrap().pixel(1, 1), [i as f32; 3]);
        }
        assert!(got[3].as_ref().unwrap_err().to_string().contains("frame 3 is broken"));
    }

    #[test]
    fn write_behind_keeps_order_reports_the_first_error_and_leaves_nothing_when_dropped() {
        let d = tempfile::tempdir().unwrap();
        let opts = VideoWriterOptions {
            fps: Rational::new(25, 1),
            codec: crate::video::VideoCodec::H264 {
                crf: 18,
                preset: crate::video::X264Preset::Medium,
            },
            audio_from: None,
        };
        let png = FolderFormat::Png(PngDepth::Eight);
        let out = d.path().join("frames");
        let mut w = WriteBehind::new(FrameSink::create(&out, 2, 2, &opts, png).unwrap(), 2);
        for i in 0..5 {
            w.write(Frame::filled(2, 2, [i as f32 / 8.0; 3])).unwrap();
        }
        assert_eq!(w.finish().unwrap(), out);
        let back: Vec<f32> = ImageFolder::open(&out)
            .unwrap()
            .frames()
            .map(|f| f.unwrap().pixel(0, 0)[0])
            .collect();
        assert_eq!(back.len(), 5);
        for (i, v) in back.iter().enumerate() {
            assert!((v - i as f32 / 8.0).abs() < 1.0 / 255.0, "frame {i} out of order: {v}");
        }
        // An image holds one frame: the second write fails on the writer thread, and the error
        // comes back from a later write or from finish.
        let img = d.path().join("one.png");
        let mut w = WriteBehind::new(FrameSink::create(&img, 2, 2, &opts, png).unwrap(), 1);
        let mut err = None;
        for _ in 0..4 {
            if let Err(e) = w.write(Frame::new(2, 2)) {
                err = Some(e);
                break;
            }
        }
        let err = match err {
            Some(e) => e,
            None => w.finish().unwrap_err(),
        };
        assert!(err.to_string().contains("an image output holds one frame"), "{err}");
        // Dropped unfinished: no folder under the final name.
        let gone = d.path().join("unfinished");
        let mut w = WriteBehind::new(FrameSink::create(&gone, 2, 2, &opts, png).unwrap(), 2);
        w.write(Frame::new(2, 2)).unwrap();
        drop(w);
        assert!(!gone.exists());
    }

    #[test]
    fn dropping_a_prefetch_early_ends_its_thread() {
        let (tx, rx) = std::sync::mpsc::channel();
        struct Counted(std::sync::mpsc::Sender<()>, u32);
        impl Iterator for Counted {
            type Item = Result<Frame>;
            fn next(&mut self) -> Option<Result<Frame>> {
                self.1 += 1;
                Some(Ok(Frame::new(1, 1)))
            }
        }
        impl Drop for Counted {
            fn drop(&mut self) {
                let _ = self.0.send(());
            }
        }
        let mut p = Prefetch::new(Counted(tx, 0), 1);
        assert!(p.next().is_some());
        drop(p);
        // The endless source is dropped (its thread ended) once nobody reads.
        rx.recv_timeout(std::time::Duration::from_secs(10)).expect("source dropped");
    }
}
