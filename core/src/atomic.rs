//! Output that appears under its final name only when complete.
//!
//! Writers write to a hidden temporary sibling (`.NAME.part-PID.EXT`, same folder so the rename is
//! atomic) and rename it at `commit`. Dropping an uncommitted `AtomicPath` removes the temporary,
//! so a failed run leaves nothing under the final name.
//!
//! Two ways to commit: [`AtomicPath::commit_new`] never replaces anything (what appeared under the
//! final name meanwhile is kept; this run's output is kept too, under a visible sibling name the
//! error gives), and [`AtomicPath::commit`] replaces a file, or a folder only if it carries the
//! [`OUTPUT_MARKER`] that spade's folder writers put in every folder they write: a folder
//! nobody here wrote (holding the input, say) is never removed.

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The temporaries of this process's uncommitted outputs, for [`remove_unfinished`].
static UNFINISHED: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

fn forget(p: &Path) {
    if let Ok(mut v) = UNFINISHED.lock() {
        v.retain(|q| q != p);
    }
}

fn remove_temporary(p: &Path) {
    let _ = if p.is_dir() {
        std::fs::remove_dir_all(p)
    } else {
        std::fs::remove_file(p)
    };
}

/// Remove the temporaries of every output this process has not committed, for a binary that must
/// exit at once (a second Ctrl-C while the engine is busy) without running the writers' drops:
/// nothing is left under the final names, nor beside them. Returns how many were removed.
pub fn remove_unfinished() -> usize {
    let Ok(mut v) = UNFINISHED.lock() else { return 0 };
    let n = v.len();
    for p in v.drain(..) {
        remove_temporary(&p);
    }
    n
}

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
        remove_stale_temporaries(dir, stem, ext);
        let temp_path = dir.join(format!(".{stem}.part-{}{ext}", std::process::id()));
        if let Ok(mut v) = UNFINISHED.lock() {
            v.push(temp_path.clone());
        }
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

    /// Move the finished temporary to the final name, replacing a file there, or a folder that
    /// spade wrote (one with the [`OUTPUT_MARKER`]); any other folder is refused and kept.
    pub fn commit(mut self) -> Result<PathBuf> {
        if self.final_path.is_dir() {
            replaceable_folder(&self.final_path)?;
            if self.temp_path.is_dir() {
                std::fs::remove_dir_all(&self.final_path).map_err(|e| Error::io(&self.final_path, e))?;
            }
        }
        std::fs::rename(&self.temp_path, &self.final_path).map_err(|e| Error::io(&self.final_path, e))?;
        self.committed = true;
        forget(&self.temp_path);
        Ok(self.final_path.clone())
    }

    /// Move the finished temporary to the final name only if nothing is there: an atomic
    /// no-replace rename, so an output that appeared meanwhile (another run's) is kept. Then this
    /// run's output is kept as well, renamed to a visible `NAME.spade-PID.EXT` beside it, and the
    /// error names both.
    pub fn commit_new(mut self) -> Result<PathBuf> {
        match rename_noreplace(&self.temp_path, &self.final_path) {
            Ok(()) => {
                self.committed = true;
                forget(&self.temp_path);
                Ok(self.final_path.clone())
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                let kept = self.visible_sibling();
                let kept_ok = rename_noreplace(&self.temp_path, &kept).is_ok();
                self.committed = kept_ok;
                if kept_ok {
                    forget(&self.temp_path);
                }
                Err(Error::format(
                    &self.final_path,
                    if kept_ok {
                        format!(
                            "appeared while this run was writing (another run?); it is kept, and this run's output is at {}",
                            kept.display()
                        )
                    } else {
                        "appeared while this run was writing (another run?); it is kept".to_string()
                    },
                ))
            }
            Err(e) => Err(Error::io(&self.final_path, e)),
        }
    }

    fn visible_sibling(&self) -> PathBuf {
        let name = self.final_path.file_name().unwrap_or_default().to_string_lossy().into_owned();
        let (stem, ext) = match name.rfind('.') {
            Some(i) if i > 0 => (&name[..i], &name[i..]),
            _ => (name.as_str(), ""),
        };
        self.final_path.with_file_name(format!("{stem}.spade-{}{ext}", std::process::id()))
    }
}

/// Remove `.STEM.part-PID.EXT` temporaries beside the output whose process is gone (a writer
/// killed with SIGKILL cannot remove its own). Linux only (`/proc/PID`); a live PID is left alone.
fn remove_stale_temporaries(dir: &Path, stem: &str, ext: &str) {
    if !Path::new("/proc/self").exists() {
        return;
    }
    let prefix = format!(".{stem}.part-");
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = name
            .strip_prefix(&prefix)
            .and_then(|r| r.strip_suffix(ext))
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        if pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
            remove_temporary(&e.path());
        }
    }
}

/// The file spade's folder writers put in every output folder: a folder with it may be replaced
/// by `--force`; a folder without it never is.
pub const OUTPUT_MARKER: &str = ".spade-output";

/// Ok if `dir` is a folder spade wrote (it holds the [`OUTPUT_MARKER`]); an error naming it
/// otherwise.
pub fn replaceable_folder(dir: &Path) -> Result<()> {
    if dir.join(OUTPUT_MARKER).is_file() {
        Ok(())
    } else {
        Err(Error::format(
            dir,
            format!(
                "is a folder spade did not write (no {OUTPUT_MARKER} in it): not replaced, even with --force; remove it yourself or choose another output"
            ),
        ))
    }
}

/// rename(2) that fails with `AlreadyExists` instead of replacing: renameat2(RENAME_NOREPLACE)
/// on Linux; elsewhere a check before the rename (not atomic).
fn rename_noreplace(from: &Path, to: &Path) -> std::io::Result<()> {
    #[cfg(target_os = "linux")]
    {
        use std::ffi::CString;
        use std::os::unix::ffi::OsStrExt;
        let c = |p: &Path| CString::new(p.as_os_str().as_bytes()).map_err(|_| std::io::Error::from(std::io::ErrorKind::InvalidInput));
        let (a, b) = (c(from)?, c(to)?);
        // SAFETY: both are valid NUL-terminated paths; AT_FDCWD resolves them like rename(2).
        let r = unsafe { libc::renameat2(libc::AT_FDCWD, a.as_ptr(), libc::AT_FDCWD, b.as_ptr(), libc::RENAME_NOREPLACE) };
        if r == 0 { Ok(()) } else { Err(std::io::Error::last_os_error()) }
    }
    #[cfg(not(target_os = "linux"))]
    {
        if to.symlink_metadata().is_ok() {
            return Err(std::io::Error::from(std::io::ErrorKind::AlreadyExists));
        }
        std::fs::rename(from, to)
    }
}

impl Drop for AtomicPath {
    fn drop(&mut self) {
        if !self.committed {
            remove_temporary(&self.temp_path);
            forget(&self.temp_path);
        }
    }
}

/// Write bytes atomically.
pub fn write_atomic(path: impl AsRef<Path>, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let a = AtomicPath::new(path)?;
    // Synced before the rename: after a crash the name holds the old bytes or the new, whole.
    std::fs::File::create(a.temp())
        .and_then(|mut f| f.write_all(bytes).and_then(|_| f.sync_all()))
        .map_err(|e| Error::io(a.temp(), e))?;
    a.commit()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn listed(p: &Path) -> bool {
        UNFINISHED.lock().unwrap().iter().any(|q| q == p)
    }

    #[test]
    fn an_uncommitted_temporary_is_listed_for_remove_unfinished_until_committed_or_dropped() {
        // Read only: other tests in this binary hold their own temporaries in the same list, so
        // remove_unfinished itself is checked from outside (infer/tests/cli.rs, a second Ctrl-C).
        let d = tempfile::tempdir().unwrap();
        let a = AtomicPath::new(d.path().join("a.txt")).unwrap();
        let b = AtomicPath::new(d.path().join("b.txt")).unwrap();
        let c = AtomicPath::new(d.path().join("c.txt")).unwrap();
        let (ta, tb, tc) = (a.temp().to_path_buf(), b.temp().to_path_buf(), c.temp().to_path_buf());
        for t in [&ta, &tb, &tc] {
            std::fs::write(t, b"x").unwrap();
            assert!(listed(t), "{} not listed", t.display());
        }
        a.commit().unwrap();
        b.commit_new().unwrap();
        drop(c);
        for t in [&ta, &tb, &tc] {
            assert!(!listed(t), "{} still listed", t.display());
            assert!(!t.exists());
        }
        assert!(d.path().join("a.txt").is_file() && d.path().join("b.txt").is_file());
        assert!(!d.path().join("c.txt").exists());
    }

    #[test]
    fn commit_new_keeps_what_appeared_and_this_runs_output_too() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("out.txt");
        let a = AtomicPath::new(&out).unwrap();
        std::fs::write(a.temp(), b"ours").unwrap();
        std::fs::write(&out, b"theirs").unwrap(); // another run finished first
        let e = a.commit_new().unwrap_err().to_string();
        assert_eq!(std::fs::read(&out).unwrap(), b"theirs");
        let kept = d.path().join(format!("out.spade-{}.txt", std::process::id()));
        assert_eq!(std::fs::read(&kept).unwrap(), b"ours", "{e}");
        assert!(
            e.contains("appeared while this run was writing") && e.contains(&*kept.to_string_lossy()),
            "{e}"
        );
        // Nothing there: it lands.
        let b = AtomicPath::new(d.path().join("new.txt")).unwrap();
        std::fs::write(b.temp(), b"x").unwrap();
        assert_eq!(b.commit_new().unwrap(), d.path().join("new.txt"));
        // A folder that appeared, even empty, is not replaced (rename(2) would replace an empty one).
        let f = d.path().join("frames");
        let c = AtomicPath::new(&f).unwrap();
        std::fs::create_dir(c.temp()).unwrap();
        std::fs::create_dir(&f).unwrap();
        assert!(c.commit_new().is_err());
        assert!(f.is_dir() && std::fs::read_dir(&f).unwrap().next().is_none());
    }

    #[test]
    fn temporaries_of_dead_writers_are_removed_and_live_ones_kept() {
        let d = tempfile::tempdir().unwrap();
        // PID 1 is alive; 4194304 is above Linux's pid_max, so never a live process.
        let (live, dead) = (d.path().join(".out.part-1.mp4"), d.path().join(".out.part-4194304.mp4"));
        let other = d.path().join(".other.part-4194304.mp4");
        for p in [&live, &dead, &other] {
            std::fs::write(p, b"x").unwrap();
        }
        let a = AtomicPath::new(d.path().join("out.mp4")).unwrap();
        assert!(live.exists() && !dead.exists() && other.exists());
        drop(a);
    }

    #[test]
    fn commit_replaces_files_and_only_folders_spade_wrote() {
        let d = tempfile::tempdir().unwrap();
        let user = d.path().join("holiday");
        std::fs::create_dir(&user).unwrap();
        std::fs::write(user.join("clip.mp4"), b"the input").unwrap();
        let a = AtomicPath::new(&user).unwrap();
        std::fs::create_dir(a.temp()).unwrap();
        let e = a.commit().unwrap_err().to_string();
        assert!(e.contains("holiday") && e.contains(OUTPUT_MARKER), "{e}");
        assert_eq!(std::fs::read(user.join("clip.mp4")).unwrap(), b"the input");
        // With the marker it is replaced.
        std::fs::write(user.join(OUTPUT_MARKER), b"").unwrap();
        let b = AtomicPath::new(&user).unwrap();
        std::fs::create_dir(b.temp()).unwrap();
        std::fs::write(b.temp().join("0001.png"), b"new").unwrap();
        b.commit().unwrap();
        assert!(user.join("0001.png").is_file() && !user.join("clip.mp4").exists());
        // A file is replaced.
        let f = d.path().join("out.txt");
        std::fs::write(&f, b"old").unwrap();
        write_atomic(&f, b"new").unwrap();
        assert_eq!(std::fs::read(&f).unwrap(), b"new");
    }
}
