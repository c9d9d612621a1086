//! OpenVINO as a second engine for the same ONNX file (`--backend openvino`).
//!
//! On the Xeon of these machines (AVX-512 with AMX) OpenVINO's CPU plugin runs SPADE's
//! convolutions 1.4-1.6x faster than ONNX Runtime in f32 and 4-5x faster in bf16
//! (docs/performance.md). The library is loaded at run time like ONNX Runtime's; search order:
//! `SPADE_OPENVINO_LIB` (the `libopenvino_c` file); the path `scripts/bootstrap.sh` installed to,
//! recorded at build time; `libopenvino_c.so*` beside the executable; else an error naming the
//! bootstrap. Each input shape is compiled once (about 70-100 ms) and kept.

use crate::model::ModelOutput;
use openvino::{CompiledModel, Core, DeviceType, ElementType, InferRequest, Model, PartialShape, RwPropertyKey, Shape, Tensor};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

pub const OPENVINO_VERSION: &str = "2026.4.1";
pub const OPENVINO_LIB_NAME: &str = "libopenvino_c.so.2641";
pub const BUILD_TIME_PATH: &str = env!("SPADE_OPENVINO_BUILD_PATH");

/// Arithmetic OpenVINO may use inside the model. Inputs and outputs stay f32.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Precision {
    /// Single precision throughout: the same numbers as ONNX Runtime to ~1e-6.
    #[default]
    F32,
    /// bfloat16 matrix products (AMX / AVX512-BF16 where the CPU has them).
    Bf16,
}

impl Precision {
    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::Bf16 => "bf16",
        }
    }
}

impl std::str::FromStr for Precision {
    type Err = crate::model::BackendError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "f32" => Ok(Precision::F32),
            "bf16" => Ok(Precision::Bf16),
            o => Err(crate::model::BackendError::Precision(o.into())),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum OvError {
    #[error(
        "OpenVINO library not found (looked at {tried}); run `scripts/bootstrap.sh infer` or set SPADE_OPENVINO_LIB to {OPENVINO_LIB_NAME}"
    )]
    NotFound { tried: String },
    #[error("SPADE_OPENVINO_LIB={}: no such file; unset it or point it at {OPENVINO_LIB_NAME}", .0.display())]
    BadEnv(PathBuf),
    #[error("{what}: OpenVINO: {msg}")]
    Engine { what: String, msg: String },
    #[error("{0}")]
    Setup(String),
}

/// Resolve the library path. `env_value` is `SPADE_OPENVINO_LIB`, `exe_dir` the executable's
/// folder; the same search order as ONNX Runtime's ([`crate::runtime::locate_library`]).
pub fn locate(env_value: Option<&Path>, build_time: &Path, exe_dir: Option<&Path>) -> Result<PathBuf, OvError> {
    use crate::runtime::{Missing, locate_library};
    locate_library(env_value, build_time, exe_dir, &[OPENVINO_LIB_NAME, "libopenvino_c.so"]).map_err(|m| match m {
        Missing::BadEnv(p) => OvError::BadEnv(p),
        Missing::NotFound(tried) => OvError::NotFound { tried },
    })
}

static LOADED: OnceLock<Result<PathBuf, String>> = OnceLock::new();

/// Load the library once per process; the path in use.
pub fn load() -> Result<&'static Path, OvError> {
    let r = LOADED.get_or_init(|| {
        let env = std::env::var_os("SPADE_OPENVINO_LIB").filter(|v| !v.is_empty()).map(PathBuf::from);
        let exe = std::env::current_exe().ok();
        let path = locate(env.as_deref(), Path::new(BUILD_TIME_PATH), exe.as_deref().and_then(Path::parent)).map_err(|e| e.to_string())?;
        openvino_sys::library::load_from(path.clone()).map_err(|e| format!("{}: cannot load OpenVINO: {e}", path.display()))?;
        Ok(path)
    });
    match r {
        Ok(p) => Ok(p.as_path()),
        Err(msg) => Err(OvError::Setup(msg.clone())),
    }
}

struct Compiled {
    shape: Vec<i64>,
    // Kept alive for the request's sake.
    _model: CompiledModel,
    request: InferRequest,
}

/// One ONNX model compiled by OpenVINO for the CPU, one compiled instance per input shape.
pub struct OvModel {
    what: String,
    core: Core,
    model: Model,
    compiled: Vec<Compiled>,
    pub precision: Precision,
}

/// Shapes kept compiled at once (a video needs one, or two with a shorter last window).
const MAX_COMPILED: usize = 4;

impl OvModel {
    pub fn from_bytes(bytes: &[u8], what: &str, threads: usize, precision: Precision) -> Result<OvModel, OvError> {
        load()?;
        let err = |e: openvino::InferenceError| OvError::Engine {
            what: what.into(),
            msg: e.to_string(),
        };
        let mut core = Core::new().map_err(|e| OvError::Engine {
            what: what.into(),
            msg: e.to_string(),
        })?;
        let cpu = DeviceType::CPU;
        core.set_property(&cpu, &RwPropertyKey::HintInferencePrecision, precision.name())
            .map_err(err)?;
        core.set_property(&cpu, &RwPropertyKey::InferenceNumThreads, &threads.max(1).to_string())
            .map_err(err)?;
        core.set_property(&cpu, &RwPropertyKey::HintPerformanceMode, "LATENCY")
            .map_err(err)?;
        let model = core.read_model_from_buffer(bytes, None).map_err(err)?;
        Ok(OvModel {
            what: what.into(),
            core,
            model,
            compiled: Vec::new(),
            precision,
        })
    }

    fn request(&mut self, shape: &[i64]) -> Result<&mut InferRequest, OvError> {
        let what = self.what.clone();
        let err = |e: openvino::InferenceError| OvError::Engine {
            what: what.clone(),
            msg: e.to_string(),
        };
        if let Some(i) = self.compiled.iter().position(|c| c.shape == shape) {
            return Ok(&mut self.compiled[i].request);
        }
        let ps = PartialShape::new_static(shape.len() as i64, shape).map_err(err)?;
        self.model.reshape_single_input(&ps).map_err(err)?;
        let mut compiled = self.core.compile_model(&self.model, DeviceType::CPU).map_err(err)?;
        let request = compiled.create_infer_request().map_err(err)?;
        if self.compiled.len() == MAX_COMPILED {
            self.compiled.remove(0);
        }
        self.compiled.push(Compiled {
            shape: shape.to_vec(),
            _model: compiled,
            request,
        });
        Ok(&mut self.compiled.last_mut().expect("just pushed").request)
    }

    /// Run on a planar f32 tensor of the given shape.
    pub fn run(&mut self, shape: &[i64], data: &[f32], names: crate::model::Names) -> Result<ModelOutput, OvError> {
        let what = self.what.clone();
        let err = |e: openvino::InferenceError| OvError::Engine {
            what: what.clone(),
            msg: e.to_string(),
        };
        let dims = Shape::new(shape).map_err(err)?;
        let mut input = Tensor::new(ElementType::F32, &dims).map_err(err)?;
        let dst = input.get_data_mut::<f32>().map_err(err)?;
        if dst.len() != data.len() {
            return Err(OvError::Engine {
                what,
                msg: format!("input of {} values for shape {shape:?}", data.len()),
            });
        }
        dst.copy_from_slice(data);
        let request = self.request(shape)?;
        request.set_tensor(names.input, &input).map_err(err)?;
        request.infer().map_err(err)?;
        let d = request.get_tensor(names.first).map_err(err)?;
        let highlight = match names.second {
            Some(second) => request.get_tensor(second).map_err(err)?.get_data::<f32>().map_err(err)?.to_vec(),
            None => Vec::new(),
        };
        Ok(ModelOutput {
            shape: d.get_shape().map_err(err)?.get_dimensions().to_vec(),
            diffuse: d.get_data::<f32>().map_err(err)?.to_vec(),
            highlight,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_var_wins_then_build_time_then_beside_the_executable() {
        let d = tempfile::tempdir().unwrap();
        let lib = d.path().join("libopenvino_c.so");
        std::fs::write(&lib, b"x").unwrap();
        assert_eq!(locate(Some(&lib), Path::new("/nonexistent"), None).unwrap(), lib);
        let err = locate(Some(Path::new("/no/such/lib.so")), &lib, None).unwrap_err().to_string();
        assert!(err.contains("SPADE_OPENVINO_LIB=/no/such/lib.so"), "{err}");
        let exe_dir = d.path().join("bin");
        std::fs::create_dir(&exe_dir).unwrap();
        std::fs::write(exe_dir.join(OPENVINO_LIB_NAME), b"x").unwrap();
        let build = d.path().join("build.so");
        assert_eq!(locate(None, &build, Some(&exe_dir)).unwrap(), exe_dir.join(OPENVINO_LIB_NAME));
        std::fs::write(&build, b"x").unwrap();
        assert_eq!(locate(None, &build, Some(&exe_dir)).unwrap(), build);
        let err = locate(None, Path::new("/nonexistent/ov.so"), Some(Path::new("/nonexistent")))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("scripts/bootstrap.sh infer") && err.contains("/nonexistent/ov.so"),
            "{err}"
        );
    }

    #[test]
    fn precision_names_round_trip_and_a_bad_one_is_named() {
        for p in [Precision::F32, Precision::Bf16] {
            assert_eq!(p.name().parse::<Precision>().unwrap(), p);
        }
        assert!("fp16".parse::<Precision>().unwrap_err().to_string().contains("--precision fp16"));
    }

    #[test]
    fn the_bootstrapped_library_loads() {
        // The test tier bootstraps OpenVINO; this pins that the build finds it unaided.
        assert!(load().expect("OpenVINO loads").to_string_lossy().contains("libopenvino_c"));
    }
}
