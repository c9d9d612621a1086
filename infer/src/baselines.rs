//! Classical single-image baselines, run through the same path as the models so that every
//! method is timed and scored the same way.

use rayon::prelude::*;
use spade_core::Frame;

/// Parameters of Yang et al. 2010 ("Real-time specular highlight removal using bilateral
/// filtering", ECCV), with the values the thesis used.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Yang2010 {
    /// Stop iterating when no pixel's maximum chromaticity changes by more than this.
    pub threshold: f32,
    pub sigma_spatial: f32,
    pub sigma_range: f32,
    /// Safety cap on iterations (the paper converges in a few).
    pub max_iterations: usize,
}

impl Default for Yang2010 {
    fn default() -> Self {
        Yang2010 {
            threshold: 0.03,
            sigma_spatial: 3.0,
            sigma_range: 0.1,
            max_iterations: 10,
        }
    }
}

/// Sums below this are treated as black: no chromaticity, nothing removed.
const DARK: f32 = 1e-6;

impl Yang2010 {
    /// Remove the specular component assuming white illumination (dichromatic model).
    ///
    /// Stiff cases, by construction: black pixels stay black; achromatic pixels (maximum
    /// chromaticity 1/3, where the separation is undefined) are left unchanged; the removed
    /// specular amount is clamped to [0, min channel], so the output is never negative and never
    /// brighter than the input. Values above 1 (HDR) are processed as they are. NaN or infinite
    /// input samples are left to the caller to refuse (the CLI checks frames before this).
    pub fn apply(&self, frame: &Frame) -> Frame {
        let (w, h) = frame.dims();
        let px: Vec<[f32; 3]> = frame.data().chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
        // Maximum chromaticity sigma_max and the approximate diffuse chromaticity lambda_max.
        let mut sigma = vec![1.0 / 3.0f32; w * h];
        let mut lambda = vec![1.0 / 3.0f32; w * h];
        for (i, p) in px.iter().enumerate() {
            let sum = p[0] + p[1] + p[2];
            if sum <= DARK {
                continue;
            }
            let mx = p[0].max(p[1]).max(p[2]) / sum;
            let mn = p[0].min(p[1]).min(p[2]) / sum;
            sigma[i] = mx;
            let d = 1.0 - 3.0 * mn;
            lambda[i] = if d > 1e-6 {
                ((mx - mn) / d).clamp(1.0 / 3.0, 1.0)
            } else {
                1.0 / 3.0
            };
        }
        let r = (2.0 * self.sigma_spatial).ceil() as isize;
        let spatial: Vec<f32> = (-r..=r)
            .map(|d| (-(d * d) as f32 / (2.0 * self.sigma_spatial.powi(2))).exp())
            .collect();
        let inv2r = 1.0 / (2.0 * self.sigma_range.powi(2));
        for _ in 0..self.max_iterations {
            // Joint bilateral filter of sigma_max guided by lambda_max.
            let filtered: Vec<f32> = (0..h)
                .into_par_iter()
                .flat_map_iter(|y| {
                    let (sigma, lambda, spatial) = (&sigma, &lambda, &spatial);
                    (0..w).map(move |x| {
                        let c = lambda[y * w + x];
                        let (mut acc, mut norm) = (0.0f32, 0.0f32);
                        for dy in -r..=r {
                            let yy = y as isize + dy;
                            if yy < 0 || yy >= h as isize {
                                continue;
                            }
                            let wy = spatial[(dy + r) as usize];
                            for dx in -r..=r {
                                let xx = x as isize + dx;
                                if xx < 0 || xx >= w as isize {
                                    continue;
                                }
                                let j = yy as usize * w + xx as usize;
                                let dl = lambda[j] - c;
                                let wt = wy * spatial[(dx + r) as usize] * (-dl * dl * inv2r).exp();
                                acc += wt * sigma[j];
                                norm += wt;
                            }
                        }
                        acc / norm
                    })
                })
                .collect();
            let mut changed = 0.0f32;
            for (s, f) in sigma.iter_mut().zip(&filtered) {
                if *f > *s {
                    changed = changed.max(*f - *s);
                    *s = *f;
                }
            }
            if changed < self.threshold {
                break;
            }
        }
        let mut out = Frame::new(w, h);
        for (i, p) in px.iter().enumerate() {
            let sum = p[0] + p[1] + p[2];
            let s = sigma[i];
            let d = 1.0 - 3.0 * s;
            let mx = p[0].max(p[1]).max(p[2]);
            let mn = p[0].min(p[1]).min(p[2]);
            let spec = if sum <= DARK || d > -1e-4 {
                0.0
            } else {
                ((mx - s * sum) / d).clamp(0.0, mn)
            };
            out.set_pixel(i % w, i / w, [p[0] - spec, p[1] - spec, p[2] - spec]);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A coloured, textured diffuse surface and the same with a white highlight added.
    fn scene() -> (Frame, Frame) {
        let (w, h) = (48, 40);
        let mut diffuse = Frame::new(w, h);
        let mut spec = Frame::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let t = ((x / 6 + y / 6) % 2) as f32;
                let d = [0.55 + 0.1 * t, 0.2 + 0.05 * t, 0.1];
                let r2 = ((x as f32 - 20.0).powi(2) + (y as f32 - 18.0).powi(2)) / 30.0;
                let s = 0.4 * (-r2).exp();
                diffuse.set_pixel(x, y, d);
                spec.set_pixel(x, y, [d[0] + s, d[1] + s, d[2] + s]);
            }
        }
        (spec, diffuse)
    }

    fn mse(a: &Frame, b: &Frame) -> f32 {
        a.data().iter().zip(b.data()).map(|(x, y)| (x - y).powi(2)).sum::<f32>() / a.data().len() as f32
    }

    #[test]
    fn removes_a_white_highlight_from_a_coloured_surface() {
        let (input, diffuse) = scene();
        let out = Yang2010::default().apply(&input);
        let before = mse(&input, &diffuse);
        let after = mse(&out, &diffuse);
        // Measured: 0.00393 -> 0.00114 (3.4x less); the two checker chromaticities blur a little.
        assert!(after < 0.4 * before, "mse {before} -> {after}");
        // Output never brighter than input, never negative.
        for (o, i) in out.data().iter().zip(input.data()) {
            assert!(*o >= 0.0 && *o <= *i + 1e-6);
        }
    }

    #[test]
    fn black_gray_and_saturated_frames_are_left_finite_and_unchanged() {
        let y = Yang2010::default();
        for rgb in [[0.0; 3], [0.5; 3], [1.0; 3]] {
            let f = Frame::filled(16, 16, rgb);
            assert_eq!(y.apply(&f), f, "{rgb:?}");
        }
    }

    #[test]
    fn hdr_values_stay_finite() {
        let (input, _) = scene();
        let hdr = input.map(|v| v * 50.0);
        let out = Yang2010::default().apply(&hdr);
        assert!(out.first_non_finite().is_none());
        assert!(out.data().iter().zip(hdr.data()).all(|(o, i)| *o >= 0.0 && *o <= *i + 1e-3));
    }
}
