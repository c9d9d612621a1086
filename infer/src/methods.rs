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
}

impl std::str::FromStr for MethodKind {
    type Err = MethodError;
    fn from_str(s: &str) -> Result<Self, MethodError> {
        match s {
            "identity" => Ok(MethodKind::Identity),
            "yang2010" => Ok(MethodKind::Yang2010),
            "frame" => Ok(MethodKind::Frame),
            "temporal" => Ok(MethodKind::Temporal),
            other => Err(MethodError::Unknown(other.to_string())),
        }
    }
}

impl MethodKind {
    pub fn name(self) -> &'static str {
        match self {
            MethodKind::Identity => "identity",
            MethodKind::Yang2010 => "yang2010",
            MethodKind::Frame => "frame",
            MethodKind::Temporal => "temporal",
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum MethodError {
    #[error("unknown method `{0}` (expected frame, temporal, yang2010 or identity)")]
    Unknown(String),
    #[error(
        "no trained {0} model is embedded in this build yet (models/{0}.onnx does not exist; training lands with issues 5 and 7). Available now: --method yang2010 or identity"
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
}

/// A highlight remover. Frame methods see one frame at a time; the chunk interface leaves room
/// for methods that need a window of frames.
pub trait Method: Send {
    fn kind(&self) -> MethodKind;
    /// Identifies the exact method (and model file, for models) in cached results.
    fn id(&self) -> String {
        self.kind().name().to_string()
    }
    fn process(&mut self, frames: &[Frame]) -> Result<Vec<Frame>, MethodError>;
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

pub fn open_method(kind: MethodKind) -> Result<Box<dyn Method>, MethodError> {
    match kind {
        MethodKind::Identity => Ok(Box::new(Identity)),
        MethodKind::Yang2010 => Ok(Box::new(Yang2010::default())),
        MethodKind::Frame => Err(MethodError::NoModel("frame")),
        MethodKind::Temporal => Err(MethodError::NoModel("temporal")),
    }
}

/// Refuse NaN/Inf input before any method sees it.
pub fn check_input(index: u64, frame: &Frame) -> Result<(), MethodError> {
    match frame.first_non_finite() {
        Some((x, y, c, value)) => Err(MethodError::NonFinite { index, x, y, c, value }),
        None => Ok(()),
    }
}
