//! Numbered image folders: `0001.png`, `0002.png`, ... (any prefix, the trailing digits of the
//! stem are the frame number). Frames are ordered by number, not by name; a gap in the numbering,
//! two files with the same number, mixed extensions or mixed sizes are errors found at `open`
//! (from the headers alone), so a long job never fails half-way on them.

use crate::atomic::AtomicPath;
use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::image_io::{self, ExrPrecision, ImageKind, PngDepth};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone)]
pub struct ImageFolder {
    dir: PathBuf,
    files: Vec<PathBuf>,
    first_number: u64,
    width: usize,
    height: usize,
}

/// The frame number of a file name: trailing digits of its stem.
pub fn frame_number(path: &Path) -> Option<u64> {
    let stem = path.file_stem()?.to_str()?;
    let digits: String = stem.chars().rev().take_while(|c| c.is_ascii_digit()).collect();
    if digits.is_empty() {
        return None;
    }
    digits.chars().rev().collect::<String>().parse().ok()
}

impl ImageFolder {
    pub fn open(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
        let mut numbered = Vec::new();
        for e in entries {
            let e = e.map_err(|e| Error::io(dir, e))?;
            let p = e.path();
            let name = e.file_name();
            if name.to_string_lossy().starts_with('.') || !p.is_file() {
                continue; // hidden files (our own temporaries among them)
            }
            let Some(kind) = ImageKind::of(&p) else {
                continue;
            };
            let Some(n) = frame_number(&p) else {
                return Err(Error::format(&p, "image without a frame number in a frame folder"));
            };
            numbered.push((n, kind, p));
        }
        if numbered.is_empty() {
            return Err(Error::format(dir, "folder holds no numbered frames (.png, .jpg or .exr)"));
        }
        numbered.sort_by(|a, b| a.0.cmp(&b.0).then_with(|| a.2.cmp(&b.2)));
        let kind0 = numbered[0].1;
        for w in numbered.windows(2) {
            let ((a, _, pa), (b, kb, pb)) = (&w[0], &w[1]);
            if a == b {
                return Err(Error::format(
                    dir,
                    format!("two files for frame {a}: {} and {}", name(pa), name(pb)),
                ));
            }
            if b - a != 1 {
                let missing = if b - a == 2 {
                    format!("frame {} missing", a + 1)
                } else {
                    format!("frames {} to {} missing", a + 1, b - 1)
                };
                return Err(Error::format(
                    dir,
                    format!("gap in frame numbers: {} is followed by {} ({missing})", name(pa), name(pb)),
                ));
            }
            if *kb != kind0 {
                return Err(Error::format(
                    dir,
                    format!("mixed image types: {} and {}", name(&numbered[0].2), name(pb)),
                ));
            }
        }
        let (width, height) = image_io::image_dims(&numbered[0].2)?;
        for (_, _, p) in &numbered[1..] {
            let d = image_io::image_dims(p)?;
            if d != (width, height) {
                return Err(Error::format(
                    p,
                    format!(
                        "frame is {}x{} but {} is {width}x{height}: frames of a sequence must share one size",
                        d.0,
                        d.1,
                        name(&numbered[0].2)
                    ),
                ));
            }
        }
        let first_number = numbered[0].0;
        Ok(ImageFolder {
            dir: dir.to_path_buf(),
            files: numbered.into_iter().map(|t| t.2).collect(),
            first_number,
            width,
            height,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }
    pub fn len(&self) -> usize {
        self.files.len()
    }
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }
    pub fn dims(&self) -> (usize, usize) {
        (self.width, self.height)
    }
    pub fn first_number(&self) -> u64 {
        self.first_number
    }
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    /// Read frame `i` (0-based), checking its size against the folder's.
    pub fn read(&self, i: usize) -> Result<Frame> {
        let p = &self.files[i];
        let f = image_io::read_image(p)?;
        if f.dims() != (self.width, self.height) {
            return Err(Error::format(
                p,
                format!("frame is {}x{}, expected {}x{}", f.width(), f.height(), self.width, self.height),
            ));
        }
        Ok(f)
    }

    /// Stream the frames in order, one in memory at a time.
    pub fn frames(&self) -> impl Iterator<Item = Result<Frame>> + '_ {
        (0..self.len()).map(move |i| self.read(i))
    }
}

fn name(p: &Path) -> String {
    p.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FolderFormat {
    Png(PngDepth),
    Exr(ExrPrecision),
}

/// Writes `0001.png`, `0002.png`, ... into a temporary sibling folder that is renamed to the
/// final name by `finish`; dropped unfinished, it removes the temporary.
pub struct FolderWriter {
    out: AtomicPath,
    format: FolderFormat,
    count: usize,
}

impl FolderWriter {
    pub fn create(dir: impl AsRef<Path>, format: FolderFormat) -> Result<Self> {
        let out = AtomicPath::new(dir.as_ref())?;
        std::fs::create_dir_all(out.temp()).map_err(|e| Error::io(out.temp(), e))?;
        // Marks the folder as spade's own output: `--force` may replace it later, nothing else.
        let marker = out.temp().join(crate::atomic::OUTPUT_MARKER);
        std::fs::write(
            &marker,
            b"written by spade; a folder with this file may be replaced by spade-infer --force\n",
        )
        .map_err(|e| Error::io(&marker, e))?;
        Ok(FolderWriter { out, format, count: 0 })
    }

    pub fn write(&mut self, frame: &Frame) -> Result<()> {
        self.write_alpha(frame, None)
    }

    /// The next frame, with an alpha channel where given (PNG frames keep it; EXR frames are RGB).
    pub fn write_alpha(&mut self, frame: &Frame, alpha: Option<&[f32]>) -> Result<()> {
        self.count += 1;
        match self.format {
            FolderFormat::Png(d) => image_io::write_png_alpha(self.out.temp().join(format!("{:04}.png", self.count)), frame, alpha, d),
            FolderFormat::Exr(p) => image_io::write_exr(self.out.temp().join(format!("{:04}.exr", self.count)), frame, p),
        }
    }

    pub fn count(&self) -> usize {
        self.count
    }

    /// Rename into place, replacing a folder spade wrote (`--force`).
    pub fn finish(self) -> Result<PathBuf> {
        self.out.commit()
    }

    /// Rename into place only if nothing is there (see `AtomicPath::commit_new`).
    pub fn finish_new(self) -> Result<PathBuf> {
        self.out.commit_new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn put(dir: &Path, name: &str, w: usize, h: usize) {
        image_io::write_png(dir.join(name), &Frame::filled(w, h, [0.2, 0.4, 0.6]), PngDepth::Eight).unwrap();
    }

    #[test]
    fn frames_are_ordered_by_number_not_name() {
        let d = tempfile::tempdir().unwrap();
        for n in [9, 10, 11, 8] {
            put(d.path(), &format!("f{n}.png"), 4, 3);
        }
        let f = ImageFolder::open(d.path()).unwrap();
        let names: Vec<_> = f.files().iter().map(|p| name(p)).collect();
        assert_eq!(names, ["f8.png", "f9.png", "f10.png", "f11.png"]);
        assert_eq!(f.first_number(), 8);
        assert_eq!(f.frames().count(), 4);
    }

    #[test]
    fn empty_folder_is_an_error() {
        let d = tempfile::tempdir().unwrap();
        let err = ImageFolder::open(d.path()).unwrap_err().to_string();
        assert!(
            err.contains("no numbered frames") && err.contains(&*d.path().to_string_lossy()),
            "{err}"
        );
    }

    #[test]
    fn gap_is_an_error_that_names_the_missing_frames() {
        let d = tempfile::tempdir().unwrap();
        for n in [1, 2, 5] {
            put(d.path(), &format!("{n:04}.png"), 4, 3);
        }
        let err = ImageFolder::open(d.path()).unwrap_err().to_string();
        assert!(
            err.contains("gap") && err.contains("0002.png") && err.contains("0005.png") && err.contains("frames 3 to 4 missing"),
            "{err}"
        );
        // One frame missing is said as one.
        let d = tempfile::tempdir().unwrap();
        for n in [1, 3] {
            put(d.path(), &format!("{n:04}.png"), 4, 3);
        }
        let err = ImageFolder::open(d.path()).unwrap_err().to_string();
        assert!(err.contains("(frame 2 missing)"), "{err}");
    }

    #[test]
    fn mixed_sizes_are_an_error_that_names_the_odd_file() {
        let d = tempfile::tempdir().unwrap();
        put(d.path(), "0001.png", 4, 3);
        put(d.path(), "0002.png", 4, 3);
        put(d.path(), "0003.png", 5, 3);
        let err = ImageFolder::open(d.path()).unwrap_err().to_string();
        assert!(err.contains("0003.png") && err.contains("5x3") && err.contains("4x3"), "{err}");
    }

    #[test]
    fn duplicate_numbers_are_an_error() {
        let d = tempfile::tempdir().unwrap();
        put(d.path(), "0001.png", 4, 3);
        put(d.path(), "1.png", 4, 3);
        assert!(
            ImageFolder::open(d.path())
                .unwrap_err()
                .to_string()
                .contains("two files for frame 1")
        );
    }

    #[test]
    fn writer_appears_only_when_finished() {
        let d = tempfile::tempdir().unwrap();
        let target = d.path().join("out");
        {
            let mut w = FolderWriter::create(&target, FolderFormat::Png(PngDepth::Eight)).unwrap();
            w.write(&Frame::new(2, 2)).unwrap();
            assert!(!target.exists());
            // dropped without finish
        }
        assert!(!target.exists());
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 0, "temporary removed");
        let mut w = FolderWriter::create(&target, FolderFormat::Png(PngDepth::Eight)).unwrap();
        w.write(&Frame::new(2, 2)).unwrap();
        w.write(&Frame::new(2, 2)).unwrap();
        w.finish().unwrap();
        assert_eq!(ImageFolder::open(&target).unwrap().len(), 2);
    }
}
