//! spade-train: trains the frame and temporal models with tch (libtorch) and exports them to ONNX.
//!
//! This crate is the only one in the workspace that links libtorch; `spade-infer` never does.
pub mod card;
pub mod data;
pub mod export;
pub mod fit;
pub mod flownet;
pub mod fuse;
pub mod model;
pub mod net;
pub mod runfile;
pub mod vgg;

/// Threads libtorch uses for intra-op work. On 2 shared cores one thread was faster than two and
/// bit-reproducible (see STACK.md).
pub fn set_threads(n: i32) {
    tch::set_num_threads(n);
}
