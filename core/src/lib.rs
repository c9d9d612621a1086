//! spade-core: the types and I/O every SPADE tool shares.
//!
//! - [`Frame`]: one RGB f32 image (layout in [`frame`]);
//! - [`image_io`]: PNG 8/16-bit, JPEG, OpenEXR half/float;
//! - [`flow`]: optical flow between frames (convention documented there);
//! - [`align`]: flow estimated from the frames themselves, warping, composition, validity;
//! - [`tvl1`]: dense variational (TV-L1) flow, confidence-weighted, with an optional prior;
//! - [`motion`]: planar homographies fitted robustly to a flow, to stand in where it fails;
//! - [`folder`]: numbered image folders, read in order with gaps and mixed sizes refused;
//! - [`video`]: any video through the `ffmpeg` program, streamed;
//! - [`sequence`]: one entry point choosing among them by path;
//! - [`dataset`]: `manifest.json` / `meta.json` of a SPADE dataset, validated on load;
//! - [`rng`]: the shared, stable SplitMix64 generator;
//! - [`atomic`]: outputs that appear under their final name only when complete.
pub mod align;
pub mod atomic;
pub mod dataset;
pub mod error;
pub mod flow;
pub mod folder;
pub mod frame;
pub mod image_io;
pub mod interrupt;
pub mod motion;
pub mod noise;
pub mod rng;
pub mod sequence;
pub mod tvl1;
pub mod video;

pub use error::{Error, Result};
pub use frame::Frame;
pub use sequence::{FrameSink, FrameSource};
