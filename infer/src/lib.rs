//! spade-infer: remove specular highlights from video with ONNX Runtime or OpenVINO (library half; the CLI
//! in `main.rs` is a thin layer over it).
pub mod aligned;
pub mod baselines;

/// A process-wide stop request (Ctrl-C, SIGTERM), checked between model calls, including
/// between the tiles of one frame, so that a signal ends a run within one call.
pub mod interrupt {
    use std::sync::atomic::{AtomicBool, Ordering};
    static REQUESTED: AtomicBool = AtomicBool::new(false);
    pub fn request() {
        REQUESTED.store(true, Ordering::Relaxed);
    }
    pub fn requested() -> bool {
        REQUESTED.load(Ordering::Relaxed)
    }
}
pub mod cli;
pub mod methods;
pub mod model;
pub mod onnx_method;
pub mod openvino_backend;
pub mod pipeline;
pub mod runtime;
pub mod working;
