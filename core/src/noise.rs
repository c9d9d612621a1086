//! How noisy a picture is: Immerkaer's fast estimate of the standard deviation of additive
//! white noise (J. Immerkaer, "Fast noise variance estimation", CVIU 64(2), 1996): the mean
//! absolute response to the 3x3 difference of two Laplacians, which cancels a picture's own
//! structure up to second order, scaled to sigma. Edges still leak into it (a clean render with
//! sharp texture reads above zero), so compare levels between sources, not against zero.

use crate::align::Grey;

/// The noise level (sigma, in the picture's units) of `g`; 0 for a picture smaller than 3x3.
pub fn level(g: &Grey) -> f32 {
    let (w, h) = (g.width, g.height);
    if w < 3 || h < 3 {
        return 0.0;
    }
    let at = |x: usize, y: usize| g.data[y * w + x] as f64;
    let mut sum = 0.0f64;
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let r = at(x - 1, y - 1) - 2.0 * at(x, y - 1) + at(x + 1, y - 1) - 2.0 * at(x - 1, y) + 4.0 * at(x, y) - 2.0 * at(x + 1, y)
                + at(x - 1, y + 1)
                - 2.0 * at(x, y + 1)
                + at(x + 1, y + 1);
            sum += r.abs();
        }
    }
    let n = ((w - 2) * (h - 2)) as f64;
    ((std::f64::consts::PI / 2.0).sqrt() * sum / (6.0 * n)) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grey(w: usize, h: usize, mut f: impl FnMut(usize, usize) -> f32) -> Grey {
        Grey {
            width: w,
            height: h,
            data: (0..w * h).map(|i| f(i % w, i / w)).collect(),
        }
    }

    /// A smooth ramp (and a plane, and a quadratic) reads as noiseless; Gaussian noise of sigma
    /// 0.02 and 0.05 reads within 5% of it; a picture too small to filter reads 0.
    #[test]
    fn level_ignores_smooth_structure_and_recovers_a_known_sigma() {
        let ramp = grey(64, 48, |x, y| 0.2 + 0.004 * x as f32 + 0.002 * y as f32);
        assert!(level(&ramp) < 1e-5, "{}", level(&ramp));
        let quad = grey(64, 48, |x, _| 0.1 + 1e-4 * (x * x) as f32);
        assert!(level(&quad) < 1e-5, "{}", level(&quad));
        let mut rng = crate::rng::Rng::new(3);
        for sigma in [0.02f32, 0.05] {
            let noisy = grey(256, 256, |x, _| {
                // Box-Muller from two uniforms.
                let (a, b) = (rng.f32().max(1e-7), rng.f32());
                0.5 + 0.001 * x as f32 + sigma * (-2.0 * a.ln()).sqrt() * (2.0 * std::f32::consts::PI * b).cos()
            });
            let got = level(&noisy);
            assert!((got / sigma - 1.0).abs() < 0.05, "sigma {sigma}: read {got}");
        }
        assert_eq!(level(&grey(2, 5, |_, _| 1.0)), 0.0);
    }
}
