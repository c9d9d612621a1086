//! spade-metrics: the thesis's metrics, defined exactly as its evaluation code (scikit-image for
//! PSNR and SSIM), plus the video metrics the field uses, on spade-core frames.
//!
//! All frames are [0, 1]-nominal RGB (the values the models see). Every metric accumulates in f64.
//! Values outside [0, 1] are used as they are, with `data_range` 1 (no clamping): a prediction
//! that overshoots is penalised for it. NaN or infinite samples are an error naming the frame.
//!
//! - [`psnr`]: `peak_signal_noise_ratio(G, P, data_range=1)`; identical frames give `+inf`.
//! - [`ssim`]: `structural_similarity(G, P, channel_axis=2, data_range=1)` (7x7 uniform window,
//!   sample covariance, border crop, mean over channels), or the Gaussian 11x11, sigma 1.5 form
//!   of Wang et al. 2004 (`gaussian_weights=True, use_sample_covariance=False`).
//! - [`temporal`]: temporal consistency as the thesis computed it, against the target, and the
//!   warping error of Lai et al. 2018 with exact flow and a forward-backward occlusion mask.
//! - [`highlight_error`]: the thesis's highlight-region error (sum over mask pixels *and channels*).
//! - [`score`]: a streaming scorer for whole sequences.
pub mod analysis;
pub mod plots;
pub mod records;
pub mod report;
pub mod score;
pub mod ssim;
pub mod temporal;

use spade_core::Frame;

pub use ssim::{SsimKind, ssim};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricError {
    #[error("frame sizes differ: {what} is {a_w}x{a_h}, {other} is {b_w}x{b_h}")]
    SizeMismatch {
        what: &'static str,
        other: &'static str,
        a_w: usize,
        a_h: usize,
        b_w: usize,
        b_h: usize,
    },
    #[error("frame is {w}x{h}, smaller than the {win}x{win} SSIM window")]
    TooSmall { w: usize, h: usize, win: usize },
    #[error("{what} holds a non-finite value {value} at x={x}, y={y}, channel {c}")]
    NonFinite {
        what: &'static str,
        x: usize,
        y: usize,
        c: usize,
        value: f32,
    },
}

pub type Result<T> = std::result::Result<T, MetricError>;

pub(crate) fn check_pair(pred: &Frame, target: &Frame) -> Result<()> {
    check_finite("prediction", pred)?;
    check_finite("target", target)?;
    same_size("prediction", pred, "target", target)
}

pub(crate) fn same_size(what: &'static str, a: &Frame, other: &'static str, b: &Frame) -> Result<()> {
    if a.dims() != b.dims() {
        return Err(MetricError::SizeMismatch {
            what,
            other,
            a_w: a.width(),
            a_h: a.height(),
            b_w: b.width(),
            b_h: b.height(),
        });
    }
    Ok(())
}

pub(crate) fn check_finite(what: &'static str, f: &Frame) -> Result<()> {
    match f.first_non_finite() {
        Some((x, y, c, value)) => Err(MetricError::NonFinite { what, x, y, c, value }),
        None => Ok(()),
    }
}

/// Mean squared error over all samples, in f64.
pub fn mse(pred: &Frame, target: &Frame) -> Result<f64> {
    check_pair(pred, target)?;
    let n = pred.data().len() as f64;
    Ok(pred
        .data()
        .iter()
        .zip(target.data())
        .map(|(&p, &g)| (p as f64 - g as f64).powi(2))
        .sum::<f64>()
        / n)
}

/// PSNR in dB with data range 1: `10 log10(1 / mse)`. Identical frames give `f64::INFINITY`
/// (never NaN).
pub fn psnr(pred: &Frame, target: &Frame) -> Result<f64> {
    let m = mse(pred, target)?;
    Ok(if m == 0.0 { f64::INFINITY } else { 10.0 * (1.0 / m).log10() })
}

/// Threshold on the input's channel mean above which a pixel counts as highlight.
pub const HIGHLIGHT_THRESHOLD: f32 = 0.8;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HighlightError {
    /// Sum of |P - G| over highlight pixels and channels, divided by (pixels + 1e-8): three times a
    /// per-channel mean, as the thesis code computes it. 0 when there is no highlight pixel.
    pub value: f64,
    /// Number of highlight pixels (input gray > 0.8).
    pub pixels: usize,
}

/// The thesis's highlight error: mask = mean over channels of the *input* > 0.8.
pub fn highlight_error(pred: &Frame, target: &Frame, input: &Frame) -> Result<HighlightError> {
    check_pair(pred, target)?;
    check_finite("input", input)?;
    same_size("input", input, "target", target)?;
    let mut sum = 0.0f64;
    let mut pixels = 0usize;
    for ((p, g), i) in pred
        .data()
        .chunks_exact(3)
        .zip(target.data().chunks_exact(3))
        .zip(input.data().chunks_exact(3))
    {
        let gray = (i[0] + i[1] + i[2]) / 3.0;
        if gray > HIGHLIGHT_THRESHOLD {
            pixels += 1;
            for c in 0..3 {
                sum += (p[c] as f64 - g[c] as f64).abs();
            }
        }
    }
    Ok(HighlightError {
        value: sum / (pixels as f64 + 1e-8),
        pixels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn psnr_of_identical_frames_is_infinite_not_nan() {
        let f = Frame::filled(8, 8, [0.3, 0.3, 0.3]);
        assert_eq!(psnr(&f, &f).unwrap(), f64::INFINITY);
        let black = Frame::new(8, 8);
        assert_eq!(psnr(&black, &black).unwrap(), f64::INFINITY);
    }

    #[test]
    fn psnr_known_value() {
        let a = Frame::filled(4, 4, [0.5; 3]);
        let b = Frame::filled(4, 4, [0.6; 3]);
        // mse = 0.01 -> 20 dB (f32 inputs: 0.1 is not exact, hence the tolerance).
        assert!((psnr(&a, &b).unwrap() - 20.0).abs() < 1e-5);
    }

    #[test]
    fn nan_in_prediction_is_an_error_with_position() {
        let a = Frame::new(4, 4);
        let mut b = Frame::new(4, 4);
        b.set_pixel(2, 1, [0.0, f32::INFINITY, 0.0]);
        let e = psnr(&b, &a).unwrap_err().to_string();
        assert!(e.contains("prediction") && e.contains("x=2, y=1, channel 1"), "{e}");
    }

    #[test]
    fn values_outside_unit_range_are_used_unclamped() {
        let a = Frame::filled(4, 4, [2.0; 3]);
        let b = Frame::filled(4, 4, [1.0; 3]);
        assert!((psnr(&a, &b).unwrap() - 0.0).abs() < 1e-12, "mse 1 -> 0 dB, no clamping");
    }

    #[test]
    fn highlight_error_sums_over_channels_like_the_thesis() {
        let mut input = Frame::filled(2, 1, [0.5; 3]);
        input.set_pixel(1, 0, [0.9, 0.9, 0.9]);
        let target = Frame::filled(2, 1, [0.2; 3]);
        let pred = Frame::filled(2, 1, [0.3; 3]);
        let h = highlight_error(&pred, &target, &input).unwrap();
        assert_eq!(h.pixels, 1);
        assert!((h.value - 0.3).abs() < 1e-6, "3 channels x 0.1 over 1 pixel: {}", h.value);
        let none = highlight_error(&pred, &target, &Frame::new(2, 1)).unwrap();
        assert_eq!((none.value, none.pixels), (0.0, 0));
    }
}
