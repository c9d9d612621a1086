//! An ONNX highlight-removal model in ONNX Runtime, checked against the model contract of docs/architecture.md:
//! input `specular` [N,3,H,W] (frame) or [N,T,3,H,W] (temporal); outputs `diffuse` and
//! `highlight` of the same layout with 3 and 1 channels. ONNX Runtime always loads and checks the
//! file; `Backend::OpenVino` then runs it with OpenVINO instead.

use crate::openvino_backend::{OvError, OvModel, Precision};
use crate::runtime;
use ort::session::Session;
use ort::value::TensorRef;
use std::collections::HashMap;

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error(transparent)]
    Runtime(#[from] runtime::RuntimeError),
    #[error("{what}: not a usable ONNX model: {msg}")]
    Load { what: String, msg: String },
    #[error(
        "{what}: does not fit the SPADE model contract: {msg} (expected input `specular` [N,3,H,W] or [N,T,3,H,W], outputs `diffuse` and `highlight`)"
    )]
    Contract { what: String, msg: String },
    #[error("{what}: inference failed: {msg}")]
    Run { what: String, msg: String },
    #[error(transparent)]
    OpenVino(#[from] OvError),
}

/// Which engine runs the model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Backend {
    /// ONNX Runtime's CPU provider (the default; bit-identical to Python onnxruntime).
    #[default]
    Ort,
    /// OpenVINO's CPU plugin at the given precision.
    OpenVino(Precision),
}

/// A `--backend` / `--precision` pair that does not name an engine.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BackendError {
    #[error("--backend {0}: expected auto, ort or openvino")]
    Unknown(String),
    #[error("--precision {0}: expected f32 or bf16")]
    Precision(String),
    #[error("--precision bf16 needs --backend openvino (ONNX Runtime runs f32 here)")]
    Bf16NeedsOpenVino,
}

impl Backend {
    /// From the CLI's `--backend` and `--precision`; bf16 needs OpenVINO.
    pub fn parse(backend: &str, precision: &str) -> Result<Backend, BackendError> {
        let p: Precision = precision.parse()?;
        match (backend, p) {
            ("ort", Precision::F32) => Ok(Backend::Ort),
            ("ort", Precision::Bf16) => Err(BackendError::Bf16NeedsOpenVino),
            ("openvino", p) => Ok(Backend::OpenVino(p)),
            (o, _) => Err(BackendError::Unknown(o.into())),
        }
    }

    /// `--backend` / `--precision` with `auto` allowed in either: the engine, and why it was
    /// chosen (what `--verbose` prints). `auto` is the fastest engine measured equivalent
    /// (docs/realworld.md): OpenVINO where its library loads, in bf16 where the CPU has bf16 units
    /// (AMX or AVX512-BF16) and in f32 elsewhere (within 1e-6 of ONNX Runtime, as fast or faster
    /// on every CPU measured, and with less memory for the temporal model); ONNX Runtime f32 when
    /// OpenVINO does not load.
    pub fn choose(backend: &str, precision: &str) -> Result<(Backend, Vec<String>), BackendError> {
        let bf16 = cpu_bf16();
        let bf16_why = match &bf16 {
            Some(flags) => format!("the CPU has bf16 units ({flags})"),
            None => "the CPU has no bf16 units (no amx_bf16 or avx512_bf16 flag)".to_string(),
        };
        match (backend, precision) {
            ("auto", p) => {
                let precision_asked: Option<Precision> = if p == "auto" { None } else { Some(p.parse()?) };
                let mut why = vec![
                    "--backend auto: the order tried is OpenVINO (bf16 where the CPU has bf16 units, else f32), then ONNX Runtime f32"
                        .to_string(),
                ];
                if precision_asked == Some(Precision::F32) {
                    why.push("--precision f32 asked: ONNX Runtime f32 (bit-identical to Python onnxruntime)".into());
                    return Ok((Backend::Ort, why));
                }
                match crate::openvino_backend::load() {
                    Ok(path) if bf16.is_some() => {
                        why.push(format!(
                            "{bf16_why} and OpenVINO loads ({}): OpenVINO bf16 (outputs within about 0.01 of f32, docs/performance.md)",
                            path.display()
                        ));
                        Ok((Backend::OpenVino(Precision::Bf16), why))
                    }
                    Ok(path) => {
                        why.push(format!(
                            "{bf16_why}; OpenVINO loads ({}): OpenVINO f32 (outputs within 1e-6 of ONNX Runtime's; as fast or faster, and less memory for the temporal model, docs/realworld.md)",
                            path.display()
                        ));
                        Ok((Backend::OpenVino(Precision::F32), why))
                    }
                    Err(e) => {
                        why.push(format!("{bf16_why}; OpenVINO does not load ({e}): ONNX Runtime f32"));
                        Ok((Backend::Ort, why))
                    }
                }
            }
            ("openvino", "auto") => {
                let p = if bf16.is_some() { Precision::Bf16 } else { Precision::F32 };
                Ok((Backend::OpenVino(p), vec![format!("--backend openvino: {bf16_why}: {}", p.name())]))
            }
            ("ort", "auto") => Ok((Backend::Ort, vec!["--backend ort: ONNX Runtime f32".into()])),
            (b, p) => {
                let p = if p == "auto" { "f32" } else { p };
                Ok((Backend::parse(b, p)?, vec![format!("--backend {b} --precision {p}")]))
            }
        }
    }

    /// Short name for results and summaries: `ort`, `openvino-f32`, `openvino-bf16`.
    pub fn name(self) -> String {
        match self {
            Backend::Ort => "ort".into(),
            Backend::OpenVino(p) => format!("openvino-{}", p.name()),
        }
    }
}

/// The CPU's bf16 flags (`amx_bf16`, `avx512_bf16`) from /proc/cpuinfo, or `None` when it has
/// neither (or the file cannot be read). `SPADE_NO_BF16=1` hides them (to try the fallback).
pub fn cpu_bf16() -> Option<String> {
    if std::env::var("SPADE_NO_BF16").is_ok_and(|v| v.trim() == "1") {
        return None;
    }
    let info = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    let flags = info.lines().find(|l| l.starts_with("flags"))?;
    let found: Vec<&str> = flags
        .split_whitespace()
        .filter(|f| *f == "amx_bf16" || *f == "avx512_bf16")
        .collect();
    (!found.is_empty()).then(|| found.join(", "))
}

/// Whether ONNX Runtime's intra-op threads spin between calls: `SPADE_ORT_SPINNING=0|1`, default
/// ONNX Runtime's own (on). Spinning threads burn the cores ffmpeg's decoder and encoder need
/// between model calls (docs/performance.md measures both).
pub fn spinning() -> bool {
    std::env::var("SPADE_ORT_SPINNING").map(|v| v.trim() != "0").unwrap_or(true)
}

/// The tensor names of a model contract: a highlight remover (`specular` -> `diffuse`,
/// `highlight`), the aligned model's fusion stage (`candidates` -> `diffuse`, `weights`) or its
/// learned flow refinement (`pair` -> `flow`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Names {
    pub input: &'static str,
    pub first: &'static str,
    pub second: Option<&'static str>,
}

impl Names {
    pub const REMOVER: Names = Names {
        input: "specular",
        first: "diffuse",
        second: Some("highlight"),
    };
    pub const FUSION: Names = Names {
        input: "candidates",
        first: "diffuse",
        second: Some("weights"),
    };
    pub const FLOW: Names = Names {
        input: "pair",
        first: "flow",
        second: None,
    };
}

pub struct OnnxModel {
    what: String,
    /// Which contract the file follows.
    pub names: Names,
    session: Session,
    openvino: Option<OvModel>,
    /// True when the input has a time axis (rank 5).
    pub temporal: bool,
    pub metadata: HashMap<String, String>,
    pub stride: usize,
}

pub struct ModelOutput {
    /// The first output's shape.
    pub shape: Vec<i64>,
    /// The first output: the diffuse image (a remover, a fusion stage) or the flow (a flow
    /// refinement).
    pub diffuse: Vec<f32>,
    /// The highlight map (a remover) or the candidates' weights (a fusion stage); empty for a
    /// flow refinement.
    pub highlight: Vec<f32>,
}

impl OnnxModel {
    /// Load from bytes; `what` names the model in errors (a path, or "embedded frame model").
    pub fn from_bytes(bytes: &[u8], what: &str, threads: usize) -> Result<OnnxModel, ModelError> {
        Self::from_bytes_on(bytes, what, threads, Backend::Ort)
    }

    /// Load from bytes to run on `backend`. ONNX Runtime checks the contract and reads the
    /// metadata either way (with one idle thread when OpenVINO runs the model).
    pub fn from_bytes_on(bytes: &[u8], what: &str, threads: usize, backend: Backend) -> Result<OnnxModel, ModelError> {
        let ort_threads = if backend == Backend::Ort { threads } else { 1 };
        let env = runtime::environment()?;
        let load = |e: ort::Error| ModelError::Load {
            what: what.into(),
            msg: e.to_string(),
        };
        let builder_err = |e: ort::Error<ort::session::builder::SessionBuilder>| ModelError::Load {
            what: what.into(),
            msg: e.to_string(),
        };
        let session = Session::builder(env)
            .map_err(load)?
            .with_intra_threads(ort_threads)
            .map_err(builder_err)?
            .with_intra_op_spinning(spinning())
            .map_err(builder_err)?
            .commit_from_memory(bytes)
            .map_err(load)?;
        let contract = |msg: String| ModelError::Contract { what: what.into(), msg };
        let inputs = session.inputs();
        let kind = match inputs.first().map(|i| i.name()) {
            Some("specular") if inputs.len() == 1 => Names::REMOVER,
            Some("candidates") if inputs.len() == 1 => Names::FUSION,
            Some("pair") if inputs.len() == 1 => Names::FLOW,
            _ => {
                return Err(contract(format!(
                    "inputs are {:?}",
                    inputs.iter().map(|i| i.name().to_string()).collect::<Vec<_>>()
                )));
            }
        };
        let rank = inputs[0].dtype().tensor_shape().map(|s| s.len()).unwrap_or(0);
        let temporal = match (rank, kind == Names::FUSION) {
            (4, false) => false,
            (5, _) => true,
            (r, _) => return Err(contract(format!("input `{}` has rank {r}", kind.input))),
        };
        let names: Vec<String> = session.outputs().iter().map(|o| o.name().to_string()).collect();
        for want in std::iter::once(kind.first).chain(kind.second) {
            if !names.iter().any(|n| n == want) {
                return Err(contract(format!("no output `{want}` (outputs: {names:?})")));
            }
        }
        let mut metadata = HashMap::new();
        if let Ok(m) = session.metadata()
            && let Ok(keys) = m.custom_keys()
        {
            for k in keys {
                if let Some(v) = m.custom(&k) {
                    metadata.insert(k, v);
                }
            }
        }
        let stride = metadata.get("stride").and_then(|s| s.parse().ok()).unwrap_or(1);
        let openvino = match backend {
            Backend::Ort => None,
            Backend::OpenVino(p) => Some(OvModel::from_bytes(bytes, what, threads, p)?),
        };
        Ok(OnnxModel {
            what: what.into(),
            names: kind,
            session,
            openvino,
            temporal,
            metadata,
            stride,
        })
    }

    pub fn backend(&self) -> Backend {
        self.openvino
            .as_ref()
            .map(|o| Backend::OpenVino(o.precision))
            .unwrap_or(Backend::Ort)
    }

    /// Run on a planar f32 tensor of the given shape.
    pub fn run(&mut self, shape: &[i64], data: &[f32]) -> Result<ModelOutput, ModelError> {
        if let Some(ov) = self.openvino.as_mut() {
            return Ok(ov.run(shape, data, self.names)?);
        }
        let err = |e: ort::Error| ModelError::Run {
            what: self.what.clone(),
            msg: e.to_string(),
        };
        let t = TensorRef::from_array_view((shape.to_vec(), data)).map_err(err)?;
        let what = self.what.clone();
        let outs = self.session.run(ort::inputs![self.names.input => t]).map_err(|e| ModelError::Run {
            what: what.clone(),
            msg: e.to_string(),
        })?;
        let (dshape, d) = outs[self.names.first].try_extract_tensor::<f32>().map_err(|e| ModelError::Run {
            what: what.clone(),
            msg: e.to_string(),
        })?;
        let h = match self.names.second {
            Some(second) => outs[second]
                .try_extract_tensor::<f32>()
                .map_err(|e| ModelError::Run {
                    what: what.clone(),
                    msg: e.to_string(),
                })?
                .1
                .to_vec(),
            None => Vec::new(),
        };
        Ok(ModelOutput {
            shape: dshape.to_vec(),
            diffuse: d.to_vec(),
            highlight: h,
        })
    }
}
