//! Temporal metrics between consecutive frames.

use crate::{Result, check_finite, check_pair, same_size};
use spade_core::Frame;
use spade_core::flow::Flow;

/// The thesis's temporal consistency term for one pair: mean |P_t - P_{t-1}|. Lower is
/// "smoother" — and a frozen output scores 0, so read it beside [`diff_vs_target`].
pub fn frame_difference(prev: &Frame, cur: &Frame) -> Result<f64> {
    check_pair(cur, prev)?;
    let n = cur.data().len() as f64;
    Ok(cur
        .data()
        .iter()
        .zip(prev.data())
        .map(|(&a, &b)| (a as f64 - b as f64).abs())
        .sum::<f64>()
        / n)
}

/// Temporal consistency against the target: mean |(P_t - P_{t-1}) - (G_t - G_{t-1})|. Zero when
/// the prediction changes exactly as the target does (in particular when it equals the target).
pub fn diff_vs_target(pred_prev: &Frame, pred: &Frame, target_prev: &Frame, target: &Frame) -> Result<f64> {
    check_pair(pred, target)?;
    check_pair(pred_prev, target_prev)?;
    same_size("prediction", pred, "previous prediction", pred_prev)?;
    let n = pred.data().len() as f64;
    let mut s = 0.0;
    for i in 0..pred.data().len() {
        let dp = pred.data()[i] as f64 - pred_prev.data()[i] as f64;
        let dg = target.data()[i] as f64 - target_prev.data()[i] as f64;
        s += (dp - dg).abs();
    }
    Ok(s / n)
}

fn bilinear_rgb(f: &Frame, x: f32, y: f32) -> [f64; 3] {
    let (w, h) = f.dims();
    let x0 = (x.floor() as isize).clamp(0, w as isize - 1) as usize;
    let y0 = (y.floor() as isize).clamp(0, h as isize - 1) as usize;
    let x1 = (x0 + 1).min(w - 1);
    let y1 = (y0 + 1).min(h - 1);
    let fx = (x - x0 as f32).clamp(0.0, 1.0) as f64;
    let fy = (y - y0 as f32).clamp(0.0, 1.0) as f64;
    let (a, b, c, d) = (f.pixel(x0, y0), f.pixel(x1, y0), f.pixel(x0, y1), f.pixel(x1, y1));
    std::array::from_fn(|k| {
        let top = a[k] as f64 * (1.0 - fx) + b[k] as f64 * fx;
        let bot = c[k] as f64 * (1.0 - fx) + d[k] as f64 * fx;
        top * (1.0 - fy) + bot * fy
    })
}

fn bilinear_forward(f: &Flow, x: f32, y: f32) -> [f32; 2] {
    let (w, h) = (f.width, f.height);
    let x0 = (x.floor() as isize).clamp(0, w as isize - 1) as usize;
    let y0 = (y.floor() as isize).clamp(0, h as isize - 1) as usize;
    let x1 = (x0 + 1).min(w - 1);
    let y1 = (y0 + 1).min(h - 1);
    let fx = (x - x0 as f32).clamp(0.0, 1.0);
    let fy = (y - y0 as f32).clamp(0.0, 1.0);
    let g = |xx, yy| {
        let p = f.at(xx, yy);
        [p[2], p[3]]
    };
    let (a, b, c, d) = (g(x0, y0), g(x1, y0), g(x0, y1), g(x1, y1));
    std::array::from_fn(|k| (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + d[k] * fx) * fy)
}

/// Result of one warping-error pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WarpPair {
    /// Sum over visible pixels of the squared RGB distance, divided by the visible pixel count.
    pub error: f64,
    /// Pixels that survived the occlusion test.
    pub visible: usize,
}

/// Warping error of Lai et al. 2018 for the pair (t-1, t): frame t-1 of the prediction is warped
/// to t along `flow_cur`'s backward flow; pixels whose backward flow is not undone by the forward
/// flow of t-1 (`flow_prev`), within `0.01 (|b|^2 + |f|^2) + 0.5` (Sundaram et al. 2010), or that
/// leave the frame, are occluded and excluded. `None` when no pixel is visible.
pub fn warping_error(pred_prev: &Frame, pred: &Frame, flow_prev: &Flow, flow_cur: &Flow) -> Result<Option<WarpPair>> {
    check_finite("prediction", pred)?;
    check_finite("previous prediction", pred_prev)?;
    same_size("prediction", pred, "previous prediction", pred_prev)?;
    let (w, h) = pred.dims();
    for f in [flow_prev, flow_cur] {
        if (f.width, f.height) != (w, h) {
            return Err(crate::MetricError::SizeMismatch {
                what: "flow",
                other: "prediction",
                a_w: f.width,
                a_h: f.height,
                b_w: w,
                b_h: h,
            });
        }
    }
    let mut sum = 0.0;
    let mut visible = 0usize;
    for y in 0..h {
        for x in 0..w {
            let [bu, bv, _, _] = flow_cur.at(x, y);
            let (qx, qy) = (x as f32 + bu, y as f32 + bv);
            if qx < 0.0 || qy < 0.0 || qx > (w - 1) as f32 || qy > (h - 1) as f32 {
                continue;
            }
            let [fu, fv] = bilinear_forward(flow_prev, qx, qy);
            let round_trip = (bu + fu).powi(2) + (bv + fv).powi(2);
            if round_trip >= 0.01 * (bu * bu + bv * bv + fu * fu + fv * fv) + 0.5 {
                continue;
            }
            let warped = bilinear_rgb(pred_prev, qx, qy);
            let p = pred.pixel(x, y);
            sum += (0..3).map(|k| (p[k] as f64 - warped[k]).powi(2)).sum::<f64>();
            visible += 1;
        }
    }
    Ok((visible > 0).then(|| WarpPair {
        error: sum / visible as f64,
        visible,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn textured(w: usize, h: usize, shift: usize) -> Frame {
        let mut f = Frame::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let xs = x + shift;
                f.set_pixel(
                    x,
                    y,
                    [
                        ((xs * 13 + y * 7) % 29) as f32 / 28.0,
                        ((xs * 3) % 11) as f32 / 10.0,
                        (y % 5) as f32 / 4.0,
                    ],
                );
            }
        }
        f
    }

    /// Content moving left by one pixel per frame: the point at x in frame t was at x+1 in t-1.
    fn shift_flow(w: usize, h: usize) -> Flow {
        let mut f = Flow::zeros(w, h);
        for p in f.data.iter_mut() {
            *p = [1.0, 0.0, -1.0, 0.0];
        }
        f
    }

    #[test]
    fn warping_error_is_zero_for_motion_that_follows_the_flow() {
        let (a, b) = (textured(20, 12, 0), textured(20, 12, 1));
        let fl = shift_flow(20, 12);
        let r = warping_error(&a, &b, &fl, &fl).unwrap().unwrap();
        assert!(r.error < 1e-12, "{}", r.error);
        // The last column maps outside frame t-1: occluded.
        assert_eq!(r.visible, 19 * 12);
    }

    #[test]
    fn warping_error_grows_with_injected_flicker() {
        let (a, b) = (textured(20, 12, 0), textured(20, 12, 1));
        let fl = shift_flow(20, 12);
        let mut last = 0.0;
        for amp in [0.01f32, 0.05, 0.2] {
            let flick = b.map(|v| v + amp);
            let e = warping_error(&a, &flick, &fl, &fl).unwrap().unwrap().error;
            assert!((e - 3.0 * (amp as f64).powi(2)).abs() < 1e-6, "{amp}: {e}");
            assert!(e > last);
            last = e;
        }
    }

    #[test]
    fn inconsistent_flow_is_masked_as_occlusion() {
        let (a, b) = (textured(8, 8, 0), textured(8, 8, 1));
        let back = shift_flow(8, 8);
        let mut fwd = shift_flow(8, 8);
        for p in fwd.data.iter_mut() {
            p[2] = 3.0; // forward flow does not undo the backward flow
        }
        assert_eq!(warping_error(&a, &b, &fwd, &back).unwrap(), None);
    }

    #[test]
    fn temporal_consistency_vs_target_is_zero_when_prediction_is_target() {
        let (g0, g1) = (textured(9, 9, 0), textured(9, 9, 2));
        assert_eq!(diff_vs_target(&g0, &g1, &g0, &g1).unwrap(), 0.0);
        // A frozen prediction scores 0 on the thesis metric, but not against the target.
        assert_eq!(frame_difference(&g0, &g0).unwrap(), 0.0);
        assert!(diff_vs_target(&g0, &g0, &g0, &g1).unwrap() > 0.0);
    }
}
