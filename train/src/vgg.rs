//! VGG16 features up to relu3_3 for the perceptual loss, from a torchvision-layout safetensors
//! file (`features.{0,2,5,7,10,12,14}.{weight,bias}`). No weights are downloadable here, so the
//! user provides the file; the network is frozen.

use std::path::Path;
use tch::{Kind, Tensor};

/// (index in torchvision's `features`, input channels, output channels)
const LAYERS: [(usize, i64, i64); 7] = [
    (0, 3, 64),
    (2, 64, 64),
    (5, 64, 128),
    (7, 128, 128),
    (10, 128, 256),
    (12, 256, 256),
    (14, 256, 256),
];
/// Max-pool after these layers.
const POOL_AFTER: [usize; 2] = [2, 7];

pub struct Vgg16 {
    convs: Vec<(usize, Tensor, Tensor)>,
}

impl Vgg16 {
    pub fn load(path: &Path) -> anyhow::Result<Vgg16> {
        let tensors =
            Tensor::read_safetensors(path).map_err(|e| anyhow::anyhow!("{}: not a readable safetensors file: {e}", path.display()))?;
        let get = |name: &str| {
            tensors
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, t)| t.to_kind(Kind::Float).set_requires_grad(false))
        };
        let mut convs = Vec::new();
        for (i, cin, cout) in LAYERS {
            let w = get(&format!("features.{i}.weight"))
                .ok_or_else(|| anyhow::anyhow!("{}: no features.{i}.weight (expected torchvision VGG16 names)", path.display()))?;
            let b = get(&format!("features.{i}.bias")).ok_or_else(|| anyhow::anyhow!("{}: no features.{i}.bias", path.display()))?;
            anyhow::ensure!(
                w.size() == [cout, cin, 3, 3],
                "{}: features.{i}.weight is {:?}, expected [{cout}, {cin}, 3, 3]",
                path.display(),
                w.size()
            );
            convs.push((i, w, b));
        }
        Ok(Vgg16 { convs })
    }

    /// relu3_3 features of NCHW sRGB images in [0, 1] (ImageNet normalisation inside).
    pub fn features(&self, x: &Tensor) -> Tensor {
        let mean = Tensor::from_slice(&[0.485f32, 0.456, 0.406]).reshape([1, 3, 1, 1]);
        let std = Tensor::from_slice(&[0.229f32, 0.224, 0.225]).reshape([1, 3, 1, 1]);
        let mut h = (x - mean) / std;
        for (i, w, b) in &self.convs {
            h = h.conv2d(w, Some(b), [1, 1], [1, 1], [1, 1], 1).relu();
            if POOL_AFTER.contains(i) {
                h = h.max_pool2d([2, 2], [2, 2], [0, 0], [1, 1], false);
            }
        }
        h
    }

    /// Mean absolute difference of the features of `pred` and `target`.
    pub fn loss(&self, pred: &Tensor, target: &Tensor) -> Tensor {
        (self.features(pred) - self.features(target).detach()).abs().mean(Kind::Float)
    }
}
