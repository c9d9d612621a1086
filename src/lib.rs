//! The root package of the SPADE workspace: it holds the end-to-end tests (`tests/`) and the
//! benchmarks (`benches/`). The libraries live in `core/`, `data_gen/`, `train/`, `infer/` and
//! `metrics/`.
pub use spade_core as core;
