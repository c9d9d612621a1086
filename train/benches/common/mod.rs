//! Shared by the training benches: one fixed batch per architecture, from the committed fixture.
use spade_train::data::{Augment, Data, Rng, sample};
use spade_train::fit::FitConfig;
use spade_train::model::Arch;
use std::path::Path;
use tch::Tensor;

pub const CROP: usize = 64;
pub const BATCH: usize = 16;
pub const WINDOW: usize = 4;

/// The settings `make train` uses (crop 64, 16 frames per batch; temporal: 4 windows of 4).
pub fn config(arch: Arch) -> FitConfig {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/tiny");
    let mut c = FitConfig::new(arch, &root);
    c.crop = CROP;
    c.batch = BATCH;
    c.window = WINDOW;
    c
}

/// (specular, diffuse, shape) of one batch: [16,3,64,64] or [4,4,3,64,64].
pub fn batch(cfg: &FitConfig) -> (Tensor, Tensor, Vec<i64>) {
    let data = Data::load(&cfg.data).expect("fixtures/tiny");
    let temporal = cfg.model.arch.is_temporal();
    let (count, window) = if temporal { (BATCH / WINDOW, WINDOW) } else { (BATCH, 1) };
    let b = sample(&data.train, &mut Rng::new(7), count, window, temporal, Augment::new(CROP));
    (
        Tensor::from_slice(&b.specular).reshape(b.shape.as_slice()),
        Tensor::from_slice(&b.diffuse).reshape(b.shape.as_slice()),
        b.shape.clone(),
    )
}
