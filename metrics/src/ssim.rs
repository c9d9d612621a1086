//! SSIM in the two forms the field uses, both evaluated only where the whole window fits (the
//! scikit-image border crop), with separable window sums in f64.

use crate::{MetricError, Result, check_pair};
use rayon::prelude::*;
use spade_core::Frame;

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum SsimKind {
    /// scikit-image's default, as the thesis used it: 7x7 uniform window, sample covariance.
    Uniform7,
    /// Wang et al. 2004: 11x11 Gaussian window, sigma 1.5, population covariance.
    Gaussian11,
}

const K1: f64 = 0.01;
const K2: f64 = 0.03;

impl SsimKind {
    pub fn window(self) -> usize {
        match self {
            SsimKind::Uniform7 => 7,
            SsimKind::Gaussian11 => 11,
        }
    }

    /// 1-D weights of the separable window, summing to 1.
    fn weights(self) -> Vec<f64> {
        match self {
            SsimKind::Uniform7 => vec![1.0 / 7.0; 7],
            SsimKind::Gaussian11 => {
                // scipy's gaussian_filter, sigma 1.5, truncate 3.5 -> radius 5.
                let sigma = 1.5f64;
                let w: Vec<f64> = (-5..=5).map(|i| (-0.5 * (i as f64 / sigma).powi(2)).exp()).collect();
                let s: f64 = w.iter().sum();
                w.into_iter().map(|v| v / s).collect()
            }
        }
    }

    fn covariance_norm(self) -> f64 {
        match self {
            SsimKind::Uniform7 => 49.0 / 48.0,
            SsimKind::Gaussian11 => 1.0,
        }
    }
}

/// Mean SSIM over channels (data range 1). Constant images are well defined (C1, C2 > 0):
/// two equal constant images give exactly 1.
pub fn ssim(pred: &Frame, target: &Frame, kind: SsimKind) -> Result<f64> {
    check_pair(pred, target)?;
    let (w, h) = pred.dims();
    let win = kind.window();
    if w < win || h < win {
        return Err(MetricError::TooSmall { w, h, win });
    }
    let weights = kind.weights();
    let s: f64 = (0..3)
        .into_par_iter()
        .map(|c| channel_ssim(pred, target, c, &weights, kind.covariance_norm()))
        .sum();
    Ok(s / 3.0)
}

fn channel_ssim(pred: &Frame, target: &Frame, c: usize, wts: &[f64], cov_norm: f64) -> f64 {
    let (w, h) = pred.dims();
    let win = wts.len();
    let (ow, oh) = (w - win + 1, h - win + 1);
    let x: Vec<f64> = pred.data().iter().skip(c).step_by(3).map(|&v| v as f64).collect();
    let y: Vec<f64> = target.data().iter().skip(c).step_by(3).map(|&v| v as f64).collect();
    // Horizontal pass: for each row, window sums of x, y, xx, yy, xy at the ow valid positions.
    let rows: Vec<[Vec<f64>; 5]> = (0..h)
        .into_par_iter()
        .map(|r| {
            let xr = &x[r * w..(r + 1) * w];
            let yr = &y[r * w..(r + 1) * w];
            let mut out: [Vec<f64>; 5] = std::array::from_fn(|_| vec![0.0; ow]);
            for i in 0..ow {
                let (mut sx, mut sy, mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
                for (k, &wk) in wts.iter().enumerate() {
                    let (a, b) = (xr[i + k], yr[i + k]);
                    sx += wk * a;
                    sy += wk * b;
                    sxx += wk * a * a;
                    syy += wk * b * b;
                    sxy += wk * a * b;
                }
                out[0][i] = sx;
                out[1][i] = sy;
                out[2][i] = sxx;
                out[3][i] = syy;
                out[4][i] = sxy;
            }
            out
        })
        .collect();
    let c1 = K1 * K1;
    let c2 = K2 * K2;
    // Vertical pass and the SSIM map, summed per output row.
    let total: f64 = (0..oh)
        .into_par_iter()
        .map(|r| {
            let mut acc = 0.0;
            for i in 0..ow {
                let mut m = [0.0f64; 5];
                for (k, &wk) in wts.iter().enumerate() {
                    let row = &rows[r + k];
                    for q in 0..5 {
                        m[q] += wk * row[q][i];
                    }
                }
                let [ux, uy, uxx, uyy, uxy] = m;
                let vx = cov_norm * (uxx - ux * ux);
                let vy = cov_norm * (uyy - uy * uy);
                let vxy = cov_norm * (uxy - ux * uy);
                let a1 = 2.0 * ux * uy + c1;
                let a2 = 2.0 * vxy + c2;
                let b1 = ux * ux + uy * uy + c1;
                let b2 = vx + vy + c2;
                acc += (a1 * a2) / (b1 * b2);
            }
            acc
        })
        .sum();
    total / (ow * oh) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identical_frames_give_one() {
        let mut f = Frame::new(16, 16);
        for (i, v) in f.data_mut().iter_mut().enumerate() {
            *v = ((i * 37) % 101) as f32 / 100.0;
        }
        for k in [SsimKind::Uniform7, SsimKind::Gaussian11] {
            assert!((ssim(&f, &f, k).unwrap() - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn constant_images_use_the_stabilising_constants() {
        // Both constant: variances 0, SSIM reduces to the luminance term (2ab + C1)/(a^2 + b^2 + C1).
        let a = Frame::filled(8, 8, [0.0; 3]);
        let b = Frame::filled(8, 8, [1.0; 3]);
        let expect = (0.0 + 1e-4) / (1.0 + 1e-4);
        let s = ssim(&a, &b, SsimKind::Uniform7).unwrap();
        assert!((s - expect).abs() < 1e-12, "{s}");
        assert!(s.is_finite());
        let black = Frame::new(8, 8);
        assert_eq!(ssim(&black, &black, SsimKind::Uniform7).unwrap(), 1.0);
    }

    #[test]
    fn frames_smaller_than_the_window_are_a_clear_error() {
        let f = Frame::new(6, 20);
        let e = ssim(&f, &f, SsimKind::Uniform7).unwrap_err().to_string();
        assert!(e.contains("6x20") && e.contains("7x7"), "{e}");
        assert!(ssim(&Frame::new(7, 7), &Frame::new(7, 7), SsimKind::Uniform7).is_ok());
        assert!(ssim(&Frame::new(10, 10), &Frame::new(10, 10), SsimKind::Gaussian11).is_err());
    }
}
