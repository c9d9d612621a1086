//! spade-infer: remove specular highlights from video with ONNX Runtime or OpenVINO (library half; the CLI
//! in `main.rs` is a thin layer over it).
pub mod aligned;
pub mod baselines;

pub use spade_core::interrupt;
pub mod cli;
pub mod methods;
pub mod model;
pub mod onnx_method;
pub mod openvino_backend;
pub mod pipeline;
pub mod recolour;
pub mod runtime;
pub mod working;
