//! Finding and loading the ONNX Runtime library (loaded at run time, `ort`'s `load-dynamic`).
//!
//! Search order: `ORT_DYLIB_PATH`; the path `scripts/bootstrap.sh` installed to, recorded at
//! build time; `libonnxruntime.so*` beside the executable; else an error naming the bootstrap.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

pub const ORT_VERSION: &str = "1.31.1";
pub const ORT_LIB_NAME: &str = "libonnxruntime.so.1.31.1";
/// Where the build expected the library (from `SPADE_DEPS` or `~/.cache/spade`).
pub const BUILD_TIME_PATH: &str = env!("SPADE_ORT_BUILD_PATH");

#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error("ONNX Runtime library not found (looked at {tried}); run `scripts/bootstrap.sh infer` or set ORT_DYLIB_PATH")]
    NotFound { tried: String },
    #[error("ORT_DYLIB_PATH={}: no such file; unset it or point it at libonnxruntime.so.{ORT_VERSION}", .0.display())]
    BadEnv(PathBuf),
    #[error("{}: cannot load ONNX Runtime: {msg}", path.display())]
    Load { path: PathBuf, msg: String },
}

/// Why a run-time-loaded library was not found (each engine words its own error).
pub(crate) enum Missing {
    /// The override variable names no file.
    BadEnv(PathBuf),
    /// Nothing at any of these places (comma-separated).
    NotFound(String),
}

/// The search order both engines' libraries follow: the override variable's path (which must
/// exist), else the path the bootstrap installed to (recorded at build time), else one of `names`
/// beside the executable.
pub(crate) fn locate_library(
    env_value: Option<&Path>,
    build_time: &Path,
    exe_dir: Option<&Path>,
    names: &[&str],
) -> Result<PathBuf, Missing> {
    if let Some(p) = env_value {
        return if p.is_file() {
            Ok(p.to_path_buf())
        } else {
            Err(Missing::BadEnv(p.to_path_buf()))
        };
    }
    let mut tried = vec![build_time.display().to_string()];
    if build_time.is_file() {
        return Ok(build_time.to_path_buf());
    }
    if let Some(dir) = exe_dir {
        for name in names {
            let p = dir.join(name);
            tried.push(p.display().to_string());
            if p.is_file() {
                return Ok(p);
            }
        }
    }
    Err(Missing::NotFound(tried.join(", ")))
}

/// Resolve the library path. `env_value` is `ORT_DYLIB_PATH`, `exe_dir` the executable's folder.
pub fn locate(env_value: Option<&Path>, build_time: &Path, exe_dir: Option<&Path>) -> Result<PathBuf, RuntimeError> {
    locate_library(env_value, build_time, exe_dir, &[ORT_LIB_NAME, "libonnxruntime.so"]).map_err(|m| match m {
        Missing::BadEnv(p) => RuntimeError::BadEnv(p),
        Missing::NotFound(tried) => RuntimeError::NotFound { tried },
    })
}

pub fn locate_from_environment() -> Result<PathBuf, RuntimeError> {
    let env = std::env::var_os("ORT_DYLIB_PATH").filter(|v| !v.is_empty()).map(PathBuf::from);
    let exe = std::env::current_exe().ok();
    locate(env.as_deref(), Path::new(BUILD_TIME_PATH), exe.as_deref().and_then(Path::parent))
}

static ENV: OnceLock<Result<(PathBuf, ort::environment::Environment), String>> = OnceLock::new();

/// The process's ONNX Runtime environment, loaded on first use.
pub fn environment() -> Result<&'static ort::environment::Environment, RuntimeError> {
    let r = ENV.get_or_init(|| {
        let path = locate_from_environment().map_err(|e| e.to_string())?;
        let builder = ort::init_from(&path).map_err(|e| format!("{}: cannot load ONNX Runtime: {e}", path.display()))?;
        let env = builder
            .with_name("spade")
            .build()
            .map_err(|e| format!("{}: cannot start ONNX Runtime: {e}", path.display()))?;
        Ok((path, env))
    });
    match r {
        Ok((_, env)) => Ok(env),
        Err(msg) => Err(RuntimeError::Load {
            path: PathBuf::from(BUILD_TIME_PATH),
            msg: msg.clone(),
        }),
    }
}

/// The library path in use, once `environment()` succeeded.
pub fn loaded_library() -> Option<&'static Path> {
    ENV.get().and_then(|r| r.as_ref().ok()).map(|(p, _)| p.as_path())
}

/// Keep freed frame buffers for the next frame instead of handing them back to the kernel.
///
/// A 1080p frame in f32 RGB is 21 MB, a 4K one 100 MB; glibc's malloc serves blocks that large
/// from fresh mappings (or trims them off the heap once freed), so every frame's buffers were new
/// pages the kernel had to zero: about 8,000 page faults a frame at 1080p (`perf stat`, identity
/// method). With the mapping threshold at 256 MiB and the trim threshold at 1 GiB, frame buffers
/// come from the heap and are reused (docs/realworld.md measures the page faults, the time and
/// the peak memory). A no-op on other C libraries. Returns whether both settings took.
pub fn keep_freed_frames() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only changes the allocator's thresholds; it is called once, at start.
        unsafe { libc::mallopt(libc::M_MMAP_THRESHOLD, 256 << 20) == 1 && libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30) == 1 }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// glibc accepts both thresholds.
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    #[test]
    fn the_allocator_keeps_freed_frames_on_glibc() {
        assert!(keep_freed_frames());
    }

    #[test]
    fn env_var_wins_and_a_bad_one_is_a_clear_error() {
        let d = tempfile::tempdir().unwrap();
        let lib = d.path().join("libonnxruntime.so");
        std::fs::write(&lib, b"x").unwrap();
        assert_eq!(locate(Some(&lib), Path::new("/nonexistent"), None).unwrap(), lib);
        let err = locate(Some(Path::new("/no/such/lib.so")), &lib, None).unwrap_err().to_string();
        assert!(err.contains("ORT_DYLIB_PATH=/no/such/lib.so"), "{err}");
    }

    #[test]
    fn build_time_path_then_beside_the_executable() {
        let d = tempfile::tempdir().unwrap();
        let build = d.path().join("build.so");
        let exe_dir = d.path().join("bin");
        std::fs::create_dir(&exe_dir).unwrap();
        std::fs::write(exe_dir.join(ORT_LIB_NAME), b"x").unwrap();
        assert_eq!(locate(None, &build, Some(&exe_dir)).unwrap(), exe_dir.join(ORT_LIB_NAME));
        std::fs::write(&build, b"x").unwrap();
        assert_eq!(locate(None, &build, Some(&exe_dir)).unwrap(), build);
    }

    #[test]
    fn nothing_found_names_the_bootstrap_command() {
        let err = locate(None, Path::new("/nonexistent/lib.so"), Some(Path::new("/nonexistent")))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("scripts/bootstrap.sh infer") && err.contains("/nonexistent/lib.so"),
            "{err}"
        );
    }

    #[test]
    fn the_bootstrapped_library_loads() {
        // The test tier bootstraps ONNX Runtime; this pins that the build finds it unaided.
        let env = environment().expect("ONNX Runtime loads");
        let _ = env;
        assert!(loaded_library().unwrap().to_string_lossy().contains("libonnxruntime"));
    }
}
