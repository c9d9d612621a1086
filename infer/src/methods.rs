//! Every highlight-removal method behind one interface, so the CLI and `spade-report eval` run,
//! time and score them the same way.

use crate::baselines::Yang2010;
use spade_core::Frame;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MethodKind {
    Identity,
    Yang2010,
    Frame,
    Temporal,
    /// The aligned temporal model: frame model, estimated flow, warping, fusion.
    Aligned,
}

impl std::str::FromStr for MethodKind {
    type Err = MethodError;
    fn from_str(s: &str) -> Result<Self, MethodError> {
        match s {
            "identity" => Ok(MethodKind::Identity),
            "yang2010" => Ok(MethodKind::Yang2010),
            "frame" => Ok(MethodKind::Frame),
            "temporal" => Ok(MethodKind::Temporal),
            "aligned" => Ok(MethodKind::Aligned),
            other => Err(MethodError::Unknown(other.to_string())),
        }
    }
}

impl MethodKind {
    /// A trained model (frame, temporal, aligned), as opposed to a classical method.
    pub fn is_model(self) -> bool {
        matches!(self, MethodKind::Frame | MethodKind::Temporal | MethodKind::Aligned)
    }

    pub fn name(self) -> &'static str {
        match self {
            MethodKind::Identity => "identity",
            MethodKind::Yang2010 => "yang2010",
            MethodKind::Frame => "frame",
            MethodKind::Temporal => "temporal",
            MethodKind::Aligned => "aligned",
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum MethodError {
    /// A signal asked the run to stop (checked between model calls: windows and tiles).
    #[error("interrupted")]
    Interrupted,
    #[error("unknown method `{0}` (expected frame, temporal, aligned, yang2010 or identity)")]
    Unknown(String),
    #[error(
        "no trained {0} model is embedded in this build (models/{0}.onnx did not exist when it was built); pass --model FILE.onnx, or use --method yang2010 or identity"
    )]
    NoModel(&'static str),
    #[error("frame {index}: non-finite input value {value} at x={x}, y={y}, channel {c}")]
    NonFinite {
        index: u64,
        x: usize,
        y: usize,
        c: usize,
        value: f32,
    },
    #[error("{0}")]
    Model(String),
}

/// A highlight remover. Frame methods see one frame at a time; the chunk interface leaves room
/// for methods that need a window of frames.
pub trait Method: Send {
    fn kind(&self) -> MethodKind;
    /// The name results are filed under (a model may carry its own label, e.g. temporal-nolstm).
    fn name(&self) -> String {
        self.kind().name().to_string()
    }
    /// Identifies the exact method (and model file, for models) in cached results.
    fn id(&self) -> String {
        self.kind().name().to_string()
    }
    fn process(&mut self, frames: &[Frame]) -> Result<Vec<Frame>, MethodError>;
    /// Highlight maps (gray, in RGB frames) of the last `process` call, moved out, for methods
    /// that make them (and were not told to skip them).
    fn take_highlight(&mut self) -> Option<Vec<Frame>> {
        None
    }
    /// Whether `process` should keep highlight maps (on by default; the CLI turns them off unless
    /// `--mask-out` asks for them: at 512x512 they are a 3 MB frame per frame to build).
    fn set_highlights(&mut self, _on: bool) {}
    /// Whether the method looks across frames (then it is run on windows).
    fn is_temporal(&self) -> bool {
        false
    }
    /// The dataset's exact flow of the sequence about to be processed (one per frame, whole
    /// sequence in one call), for oracle methods; others ignore it.
    fn set_exact_flow(&mut self, _flows: Option<Vec<spade_core::flow::Flow>>) {}
    /// The frame side the method's model was trained at (its working resolution's reference);
    /// `None` for methods without one.
    fn training_side(&self) -> Option<usize> {
        None
    }
    /// Tiles run and left out so far, for methods that leave tiles out.
    fn tile_stats(&self) -> Option<crate::working::TileStats> {
        None
    }
    /// Frames the aligned model fused so far, and frames its gate was shut on (passed as the
    /// frame model's estimate, without flow); `None` for methods without a gate.
    fn gate_counts(&self) -> Option<crate::aligned::GateCounts> {
        None
    }
    /// Frames each side of an output frame the method looks at (the aligned model's fusion
    /// radius; 0 for the others). The pipeline then overlaps windows by twice this and takes each
    /// frame's output from a window where it has this many neighbours each side (except at the
    /// video's ends), as when the method sees the whole sequence at once.
    fn context(&self) -> usize {
        0
    }
    /// The frames of the next `process` call whose outputs will be used; the others may be
    /// returned as placeholders (a method with context skips their fusion). Default: all.
    fn set_emit(&mut self, _range: std::ops::Range<usize>) {}
    /// The first `n` frames of the next `process` call are the last `n` of the previous one
    /// (windows overlapping by `n`), so what was computed for them can be kept.
    fn carried(&mut self, _n: usize) {}
    /// Whether the method keeps what it needs of the frames of its last call, so that the
    /// pipeline may hand the carried ones again as empty placeholders (frames already output):
    /// the working-resolution wrapper of a method with context does (it keeps their reduced
    /// copies).
    fn holds_carried(&self) -> bool {
        false
    }
}

pub struct Identity;

impl Method for Identity {
    fn kind(&self) -> MethodKind {
        MethodKind::Identity
    }
    fn process(&mut self, frames: &[Frame]) -> Result<Vec<Frame>, MethodError> {
        Ok(frames.to_vec())
    }
}

impl Method for Yang2010 {
    fn kind(&self) -> MethodKind {
        MethodKind::Yang2010
    }
    fn id(&self) -> String {
        format!("yang2010(t={},ss={},sr={})", self.threshold, self.sigma_spatial, self.sigma_range)
    }
    fn process(&mut self, frames: &[Frame]) -> Result<Vec<Frame>, MethodError> {
        Ok(frames.iter().map(|f| self.apply(f)).collect())
    }
}

#[derive(Clone, Debug, Default)]
pub struct MethodOptions {
    /// An ONNX file instead of the embedded default.
    pub model: Option<std::path::PathBuf>,
    /// ONNX Runtime intra-op threads.
    pub threads: usize,
    pub tile: Option<usize>,
    /// Label for results (default: the method name).
    pub label: Option<String>,
    /// The engine that runs models.
    pub backend: crate::model::Backend,
    /// The aligned model's frame model (default: the embedded frame model); `model` is then its
    /// fusion stage.
    pub frame_model: Option<std::path::PathBuf>,
    /// The aligned model's window (frames fused per output frame); 0: the fusion file's own.
    pub fusion_window: usize,
    /// The aligned model aligns by the dataset's exact flow (an oracle; evaluation only). A fusion
    /// file trained on the exact flow (metadata `flow` = `exact`) is an oracle without it.
    pub exact_flow: bool,
    /// The aligned model's learned flow refinement (spade-train export-flow): needed by a fusion
    /// stage trained on it (metadata `flow` = `learned`), not used by others.
    pub flow_model: Option<std::path::PathBuf>,
    /// Run at a working resolution (`None`: at the frames' own, no wrapper).
    pub scale: Option<crate::working::Scale>,
    /// Leave out tiles without highlight candidates (`None`: run every tile).
    pub sparse: Option<crate::working::Sparse>,
    /// The aligned model: run the flow and the fusion stage also on frames its gate is shut on
    /// (their output is the frame model's estimate either way; a check, slower).
    pub fuse_everywhere: bool,
    /// The aligned model: only glare regions at least this many pixels deep (at working
    /// resolution) open its gate, instead of the fusion file's `gate_depth` (`align::Gate::depth`):
    /// smaller glints keep the frame model's output. Refused for a fusion stage without a gate.
    pub gate_depth: Option<usize>,
    /// The aligned model on `tvl1-plane`: refine the composed plane under the centre's glare
    /// photometrically (`motion::refined_planes`), whatever the fusion file says (`plane_refine`).
    pub plane_refine: bool,
    /// Give the pixels under the highlights the model dimmed the surface's colour around them
    /// (`crate::recolour`, at working resolution); models only.
    pub recolour: bool,
}

/// FNV-1a of the model bytes: identifies a model in cached results.
pub fn model_hash(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

pub fn open_method(kind: MethodKind) -> Result<Box<dyn Method>, MethodError> {
    open_method_with(
        kind,
        &MethodOptions {
            threads: 1,
            ..Default::default()
        },
    )
}

fn read_model(p: &std::path::Path) -> Result<Vec<u8>, MethodError> {
    std::fs::read(p).map_err(|e| MethodError::Model(format!("{}: cannot read model: {e}", p.display())))
}

pub fn open_method_with(kind: MethodKind, opts: &MethodOptions) -> Result<Box<dyn Method>, MethodError> {
    let m = open_bare(kind, opts)?;
    // Working resolution and sparse tiles are for the models; identity and yang2010 run as they are.
    if !kind.is_model() || (opts.scale.is_none() && opts.sparse.is_none() && !opts.recolour) {
        return Ok(m);
    }
    let side = m.training_side();
    Ok(Box::new(
        crate::working::Working::new(m, opts.scale.unwrap_or(crate::working::Scale::Factor(1.0)), side, opts.sparse)
            .with_recolour(opts.recolour.then(crate::recolour::Recolour::default)),
    ))
}

fn open_bare(kind: MethodKind, opts: &MethodOptions) -> Result<Box<dyn Method>, MethodError> {
    match kind {
        MethodKind::Aligned => {
            // The embedded fusion stage (models/aligned.onnx) unless a file is given.
            let (fusion_bytes, fusion_path): (std::borrow::Cow<[u8]>, std::path::PathBuf) = match &opts.model {
                Some(p) => (read_model(p)?.into(), p.clone()),
                None => (
                    crate::onnx_method::embedded::ALIGNED.ok_or(MethodError::NoModel("aligned"))?.into(),
                    "embedded aligned model".into(),
                ),
            };
            let fusion_path = &fusion_path;
            let frame = open_onnx(
                MethodKind::Frame,
                &MethodOptions {
                    model: opts.frame_model.clone(),
                    label: None,
                    scale: None,
                    sparse: None,
                    ..opts.clone()
                },
            )?;
            let fusion = crate::model::OnnxModel::from_bytes_on(
                &fusion_bytes,
                &fusion_path.display().to_string(),
                opts.threads.max(1),
                opts.backend,
            )
            .map_err(|e| MethodError::Model(e.to_string()))?;
            let window = match opts.fusion_window {
                0 => fusion.metadata.get("window").and_then(|w| w.parse().ok()).unwrap_or(5),
                w => w,
            };
            let frame_id = frame.id();
            // A fusion stage trained on the dataset's exact flow is the oracle whatever it is
            // called: run on any other flow it would be scored as something it is not.
            let exact = opts.exact_flow || fusion.metadata.get("flow").is_some_and(|f| f == "exact");
            let id = format!("aligned@{}+{frame_id}+w{window}", model_hash(&fusion_bytes));
            let id = if exact { format!("{id}+exact-flow") } else { id };
            let id = match opts.gate_depth {
                Some(d) => format!("{id}+gate-depth{d}"),
                None => id,
            };
            let id = if opts.plane_refine { format!("{id}+plane-refine") } else { id };
            let mut m = crate::aligned::AlignedMethod::new(frame, fusion, window, id).map_err(|e| match e {
                MethodError::Model(m) => MethodError::Model(format!("{}: {m}", fusion_path.display())),
                other => other,
            })?;
            m.oracle = exact;
            m.fuse_everywhere = opts.fuse_everywhere;
            if let Some(d) = opts.gate_depth {
                m.set_gate_depth(d)
                    .map_err(|e| MethodError::Model(format!("{}: {e}", fusion_path.display())))?;
            }
            if opts.plane_refine {
                m.set_plane_refine(true)
                    .map_err(|e| MethodError::Model(format!("{}: {e}", fusion_path.display())))?;
            }
            // The learned flow goes only to a fusion stage trained on it (others align by
            // Lucas-Kanade on the frame model's estimates, as they were trained).
            if m.wants_learned_flow() && !exact {
                let p = opts.flow_model.as_ref().ok_or_else(|| {
                    MethodError::Model(format!(
                        "{}: this fusion stage was trained on the learned flow: give its flow model (--flow-model)",
                        fusion_path.display()
                    ))
                })?;
                let bytes = read_model(p)?;
                let flow = crate::model::OnnxModel::from_bytes_on(&bytes, &p.display().to_string(), opts.threads.max(1), opts.backend)
                    .map_err(|e| MethodError::Model(e.to_string()))?;
                m.set_flow_model(flow, &model_hash(&bytes))?;
            }
            if let Some(l) = &opts.label {
                m.set_label(l);
            }
            Ok(Box::new(m))
        }
        MethodKind::Identity => Ok(Box::new(Identity)),
        MethodKind::Yang2010 => Ok(Box::new(Yang2010::default())),
        MethodKind::Frame | MethodKind::Temporal => Ok(Box::new(open_onnx(kind, opts)?)),
    }
}

/// The frame or temporal model (`opts.model`, else the embedded one) as an ONNX method.
fn open_onnx(kind: MethodKind, opts: &MethodOptions) -> Result<crate::onnx_method::OnnxMethod, MethodError> {
    use crate::onnx_method::{OnnxMethod, embedded};
    let (bytes, what): (std::borrow::Cow<[u8]>, String) = match &opts.model {
        Some(p) => (read_model(p)?.into(), p.display().to_string()),
        None => {
            let e = if kind == MethodKind::Frame {
                embedded::FRAME
            } else {
                embedded::TEMPORAL
            };
            let name = kind.name();
            (e.ok_or(MethodError::NoModel(name))?.into(), format!("embedded {name} model"))
        }
    };
    let model = crate::model::OnnxModel::from_bytes_on(&bytes, &what, opts.threads.max(1), opts.backend)
        .map_err(|e| MethodError::Model(e.to_string()))?;
    // ONNX Runtime keeps the id results were cached under; another engine gets its own.
    let id = match opts.backend {
        crate::model::Backend::Ort => format!("{}@{}", kind.name(), model_hash(&bytes)),
        b => format!("{}@{}+{}", kind.name(), model_hash(&bytes), b.name()),
    };
    let mut m = OnnxMethod::new(model, kind, id, opts.tile)?;
    if let Some(l) = &opts.label {
        m.set_label(l);
    }
    Ok(m)
}

/// Refuse NaN/Inf input before any method sees it.
pub fn check_input(index: u64, frame: &Frame) -> Result<(), MethodError> {
    match frame.first_non_finite() {
        Some((x, y, c, value)) => Err(MethodError::NonFinite { index, x, y, c, value }),
        None => Ok(()),
    }
}
