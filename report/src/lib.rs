//! spade-report: where inference meets the metrics. [`eval`] runs methods (spade-infer's) over a
//! dataset split and writes results files; the `spade-report` binary evaluates, scores and
//! tables them. The numerics (PSNR, SSIM, temporal metrics, the bootstrap, the tables) live in
//! spade-metrics, which links no inference engine.
pub mod eval;
pub mod realworld;
