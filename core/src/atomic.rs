//! Output that appears under its final name only when complete.
//!
//! Writers write to a hidden temporary sibling (`.NAME.part-PID.EXT`, same folder so the rename is
//! atomic) and rename it at `commit`. Dropping an uncommitted `AtomicPath` removes the temporary,
//! so a failed run leaves nothing under the final name.

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

#[derive(Debug)]
pub struct AtomicPath {
    final_path: PathBuf,
    temp_path: PathBuf,
    committed: bool,
}

impl AtomicPath {
    pub fn new(final_path: impl AsRef<Path>) -> Result<Self> {
        let final_path = final_path.as_ref().to_path_buf();
        let name = final_path
            .file_name()
            .ok_or_else(|| Error::format(&final_path, "output path has no file name"))?
            .to_string_lossy()
            .into_owned();
        let dir = final_path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        if !dir.is_dir() {
            return Err(Error::format(
                &final_path,
                format!("output folder {} does not exist", dir.display()),
            ));
        }
        // Keep the extension last: ffmpeg picks the container from it.
        let (stem, ext) = match name.rfind('.') {
            Some(i) if i > 0 => (&name[..i], &name[i..]),
            _ => (name.as_str(), ""),
        };
        let temp_path = dir.join(format!(".{stem}.part-{}{ext}", std::process::id()));
        Ok(AtomicPath {
            final_path,
            temp_path,
            committed: false,
        })
    }

    /// Where to write.
    pub fn temp(&self) -> &Path {
        &self.temp_path
    }

    pub fn final_path(&self) -> &Path {
        &self.final_path
    }

    /// Move the finished temporary to the final name (replacing a folder too).
    pub fn commit(mut self) -> Result<PathBuf> {
        if self.temp_path.is_dir() && self.final_path.is_dir() {
            std::fs::remove_dir_all(&self.final_path).map_err(|e| Error::io(&self.final_path, e))?;
        }
        std::fs::rename(&self.temp_path, &self.final_path).map_err(|e| Error::io(&self.final_path, e))?;
        self.committed = true;
        Ok(self.final_path.clone())
    }
}

impl Drop for AtomicPath {
    fn drop(&mut self) {
        if !self.committed {
            if self.temp_path.is_dir() {
                let _ = std::fs::remove_dir_all(&self.temp_path);
            } else {
                let _ = std::fs::remove_file(&self.temp_path);
            }
        }
    }
}

/// Write bytes atomically.
pub fn write_atomic(path: impl AsRef<Path>, bytes: &[u8]) -> Result<()> {
    let a = AtomicPath::new(path)?;
    std::fs::write(a.temp(), bytes).map_err(|e| Error::io(a.temp(), e))?;
    a.commit()?;
    Ok(())
}
