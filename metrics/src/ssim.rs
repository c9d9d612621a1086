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
    let oh = h - win + 1;
    let (x, y) = (pred.data(), target.data());
    let (wts, cn) = (kind.weights(), kind.covariance_norm());
    // Rows of the SSIM map in bands: in parallel, unless the map is small enough that handing
    // bands to other threads costs more than it saves (docs/performance.md, item 12).
    let min_values = match kind {
        SsimKind::Uniform7 => PARALLEL_MIN_VALUES_BOX,
        SsimKind::Gaussian11 => PARALLEL_MIN_VALUES_WEIGHTED,
    };
    let parallel = oh * (w - win + 1) >= min_values;
    let threads = if parallel { rayon::current_num_threads().max(1) } else { 1 };
    let band = BAND_ROWS.min(oh.div_ceil(threads));
    let one = |b: usize| {
        let rows = b * band..((b + 1) * band).min(oh);
        match kind {
            SsimKind::Uniform7 => band_sum_box7(x, y, w, wts.as_slice().try_into().unwrap(), cn, rows),
            SsimKind::Gaussian11 => band_sum::<11>(x, y, w, wts.as_slice().try_into().unwrap(), cn, rows),
        }
    };
    let bands = 0..oh.div_ceil(band);
    let total: f64 = if parallel {
        bands.into_par_iter().map(one).sum()
    } else {
        bands.map(one).sum()
    };
    Ok(total / (3 * (w - win + 1) * oh) as f64)
}

/// Output values (per channel) below which one thread computes the whole map: 300x300 for the
/// box kernel (at 256x256 two threads were 0.45-1.0 ms against a steady 0.69-0.71 on one), 100x100
/// for the weighted one (about three times the work per value: 0.93 ms on two, 1.62 on one).
const PARALLEL_MIN_VALUES_BOX: usize = 300 * 300;
const PARALLEL_MIN_VALUES_WEIGHTED: usize = 100 * 100;

/// Output rows per parallel task.
const BAND_ROWS: usize = 32;

/// The SSIM map summed over output rows `rows`, all three channels at once. The interleaved rows
/// are filtered as they are (a horizontal tap is an offset of 3 values), so every inner loop runs
/// over contiguous memory with the taps unrolled (WIN is a constant) and vectorises. Per output
/// row: the weighted vertical sums of the five moments (x, y, xx, yy, xy) straight from the f32
/// input, then, fused, the weighted horizontal sums and the SSIM formula. All in f64.
fn band_sum<const WIN: usize>(x: &[f32], y: &[f32], w: usize, wts: &[f64; WIN], cn: f64, rows: std::ops::Range<usize>) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has the features the function is compiled for (checked above).
            return unsafe { band_sum_avx2::<WIN>(x, y, w, wts, cn, rows) };
        }
    }
    band_sum_generic::<WIN>(x, y, w, wts, cn, rows)
}

/// The SSIM formula on four lanes of the five local means (x, y, xx, yy, xy).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn ssim_lanes(m: [std::arch::x86_64::__m256d; 5], cn: f64) -> std::arch::x86_64::__m256d {
    use std::arch::x86_64::*;
    let [mx, my, mxx, myy, mxy] = m;
    let (c1v, c2v, cnv, two) = (
        _mm256_set1_pd(K1 * K1),
        _mm256_set1_pd(K2 * K2),
        _mm256_set1_pd(cn),
        _mm256_set1_pd(2.0),
    );
    let sx = _mm256_mul_pd(cnv, _mm256_sub_pd(mxx, _mm256_mul_pd(mx, mx)));
    let sy = _mm256_mul_pd(cnv, _mm256_sub_pd(myy, _mm256_mul_pd(my, my)));
    let sxy = _mm256_mul_pd(cnv, _mm256_sub_pd(mxy, _mm256_mul_pd(mx, my)));
    let num = _mm256_mul_pd(
        _mm256_add_pd(_mm256_mul_pd(two, _mm256_mul_pd(mx, my)), c1v),
        _mm256_add_pd(_mm256_mul_pd(two, sxy), c2v),
    );
    let den = _mm256_mul_pd(
        _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(mx, mx), _mm256_mul_pd(my, my)), c1v),
        _mm256_add_pd(_mm256_add_pd(sx, sy), c2v),
    );
    _mm256_div_pd(num, den)
}

/// The SSIM map summed over one output row of `on` values, four at a time: `means(j)` gives the
/// five local means of values j .. j + 4 (lanes past `on` are computed and dropped).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn row_total(on: usize, cn: f64, mut means: impl FnMut(usize) -> [std::arch::x86_64::__m256d; 5]) -> f64 {
    use std::arch::x86_64::*;
    let (mut acc, mut total) = (_mm256_setzero_pd(), 0.0);
    let mut lanes = [0.0f64; 4];
    let mut j = 0;
    while j < on {
        let r = ssim_lanes(means(j), cn);
        if j + 4 <= on {
            acc = _mm256_add_pd(acc, r);
        } else {
            // SAFETY: `lanes` holds four f64.
            unsafe { _mm256_storeu_pd(lanes.as_mut_ptr(), r) };
            total += lanes[..on - j].iter().sum::<f64>();
        }
        j += 4;
    }
    // SAFETY: as above.
    unsafe { _mm256_storeu_pd(lanes.as_mut_ptr(), acc) };
    total + lanes.iter().sum::<f64>()
}

/// The 7x7 uniform window: with AVX2, running box sums ([`band_box7_avx2`]); otherwise the
/// weighted kernel with weights 1/7.
fn band_sum_box7(x: &[f32], y: &[f32], w: usize, wts: &[f64; 7], cn: f64, rows: std::ops::Range<usize>) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has the features the function is compiled for (checked above).
            return unsafe { band_box7_avx2(x, y, w, cn, rows) };
        }
    }
    band_sum_generic::<7>(x, y, w, wts, cn, rows)
}

/// The uniform 7x7 window as running sums, all in f64 (f32 products are exact in f64): the
/// vertical sums of the five moments are carried from one output row to the next (add the row
/// entering the window, subtract the row leaving it; restarted at every band, so at most
/// BAND_ROWS - 1 updates accumulate rounding), the horizontal 7-tap sum is read straight from
/// the vertical sums (seven loads at offsets of 3 values, as a tree of adds: no intermediate row
/// to store, so the five moment rows stay in L1), and the means are the sums / 49.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn band_box7_avx2(x: &[f32], y: &[f32], w: usize, cn: f64, rows: std::ops::Range<usize>) -> f64 {
    use std::arch::x86_64::*;
    const WIN: usize = 7;
    let n = 3 * w;
    let on = 3 * (w - WIN + 1);
    // Padded so that every 4-lane read below stays inside (reads past n see zeros).
    let np = n.div_ceil(4) * 4 + 3 * WIN + 8;
    let mut v = vec![0.0f64; 5 * np];
    let n4 = n / 4 * 4;
    // v += moments of row `add` (and -= those of row `sub`).
    let update = |v: &mut [f64], add: usize, sub: Option<usize>| {
        let (xa, ya) = (&x[add * n..][..n], &y[add * n..][..n]);
        let vp = v.as_mut_ptr();
        let mut j = 0;
        // SAFETY: j + 4 <= n4 <= n for the row slices; indices q * np + j + 4 <= 5 * np.
        unsafe {
            while j < n4 {
                let a = _mm256_cvtps_pd(_mm_loadu_ps(xa.as_ptr().add(j)));
                let b = _mm256_cvtps_pd(_mm_loadu_ps(ya.as_ptr().add(j)));
                let mut d = [a, b, _mm256_mul_pd(a, a), _mm256_mul_pd(b, b), _mm256_mul_pd(a, b)];
                if let Some(r) = sub {
                    let a = _mm256_cvtps_pd(_mm_loadu_ps(x.as_ptr().add(r * n + j)));
                    let b = _mm256_cvtps_pd(_mm_loadu_ps(y.as_ptr().add(r * n + j)));
                    let e = [a, b, _mm256_mul_pd(a, a), _mm256_mul_pd(b, b), _mm256_mul_pd(a, b)];
                    for q in 0..5 {
                        d[q] = _mm256_sub_pd(d[q], e[q]);
                    }
                }
                for (q, dq) in d.into_iter().enumerate() {
                    let p = vp.add(q * np + j);
                    _mm256_storeu_pd(p, _mm256_add_pd(_mm256_loadu_pd(p), dq));
                }
                j += 4;
            }
        }
        for j in n4..n {
            let moments = |a: f64, b: f64| [a, b, a * a, b * b, a * b];
            let mut d = moments(xa[j] as f64, ya[j] as f64);
            if let Some(r) = sub {
                let e = moments(x[r * n + j] as f64, y[r * n + j] as f64);
                for q in 0..5 {
                    d[q] -= e[q];
                }
            }
            for q in 0..5 {
                v[q * np + j] += d[q];
            }
        }
    };
    let first = rows.start;
    for k in 0..WIN {
        update(&mut v, first + k, None);
    }
    let mut total = 0.0;
    let inv = 1.0 / 49.0;
    for o in rows {
        if o > first {
            update(&mut v, o + WIN - 1, Some(o - 1));
        }
        let vp = v.as_ptr();
        // SAFETY: j + 18 + 4 <= on + 3 + 22 <= np for every read below.
        unsafe {
            let invv = _mm256_set1_pd(inv);
            total += row_total(on, cn, |j| {
                std::array::from_fn(|q| {
                    let i = q * np + j;
                    let t = |k: usize| _mm256_loadu_pd(vp.add(i + 3 * k));
                    let s = _mm256_add_pd(
                        _mm256_add_pd(_mm256_add_pd(t(0), t(1)), _mm256_add_pd(t(2), t(3))),
                        _mm256_add_pd(_mm256_add_pd(t(4), t(5)), t(6)),
                    );
                    _mm256_mul_pd(s, invv)
                })
            });
        }
    }
    total
}

/// AVX2 + FMA form of [`band_sum_generic`]: the same sums, four f64 lanes per instruction (the
/// order of additions is the same per lane; FMA rounds once where the generic form rounds twice).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn band_sum_avx2<const WIN: usize>(x: &[f32], y: &[f32], w: usize, wts: &[f64; WIN], cn: f64, rows: std::ops::Range<usize>) -> f64 {
    use std::arch::x86_64::*;
    let n = 3 * w;
    let on = 3 * (w - WIN + 1);
    // Padded so that the last lane group of the horizontal pass reads zeros, not past the end.
    let np = n.div_ceil(4) * 4 + 3 * WIN + 4;
    let mut v = vec![0.0f64; 5 * np];
    let mut total = 0.0;
    for o in rows {
        let xs: [&[f32]; WIN] = std::array::from_fn(|k| &x[(o + k) * n..][..n]);
        let ys: [&[f32]; WIN] = std::array::from_fn(|k| &y[(o + k) * n..][..n]);
        let vp = v.as_mut_ptr();
        let n4 = n / 4 * 4;
        let mut j = 0;
        // SAFETY (all raw accesses below): j + 4 <= n4 <= n for the row slices; v has 5 * np
        // elements and every index is q * np + i with i + 4 <= np.
        unsafe {
            while j < n4 {
                let (mut sx, mut sy, mut sxx, mut syy, mut sxy) = (
                    _mm256_setzero_pd(),
                    _mm256_setzero_pd(),
                    _mm256_setzero_pd(),
                    _mm256_setzero_pd(),
                    _mm256_setzero_pd(),
                );
                for k in 0..WIN {
                    let wk = _mm256_set1_pd(wts[k]);
                    let a = _mm256_cvtps_pd(_mm_loadu_ps(xs[k].as_ptr().add(j)));
                    let b = _mm256_cvtps_pd(_mm_loadu_ps(ys[k].as_ptr().add(j)));
                    sx = _mm256_fmadd_pd(wk, a, sx);
                    sy = _mm256_fmadd_pd(wk, b, sy);
                    sxx = _mm256_fmadd_pd(wk, _mm256_mul_pd(a, a), sxx);
                    syy = _mm256_fmadd_pd(wk, _mm256_mul_pd(b, b), syy);
                    sxy = _mm256_fmadd_pd(wk, _mm256_mul_pd(a, b), sxy);
                }
                _mm256_storeu_pd(vp.add(j), sx);
                _mm256_storeu_pd(vp.add(np + j), sy);
                _mm256_storeu_pd(vp.add(2 * np + j), sxx);
                _mm256_storeu_pd(vp.add(3 * np + j), syy);
                _mm256_storeu_pd(vp.add(4 * np + j), sxy);
                j += 4;
            }
        }
        for j in n4..n {
            for (q, sq) in vertical_moments::<WIN>(x, y, n, o, j, wts).into_iter().enumerate() {
                v[q * np + j] = sq;
            }
        }
        let vp = v.as_ptr();
        // SAFETY: j < on, so j + 3 (WIN - 1) + 4 <= on + 3 WIN + 1 <= np.
        total += row_total(on, cn, |j| unsafe {
            let mut m = [_mm256_setzero_pd(); 5];
            for (k, &w) in wts.iter().enumerate() {
                let (i, wk) = (j + 3 * k, _mm256_set1_pd(w));
                for (q, mq) in m.iter_mut().enumerate() {
                    *mq = _mm256_fmadd_pd(wk, _mm256_loadu_pd(vp.add(q * np + i)), *mq);
                }
            }
            m
        });
    }
    total
}

/// The weighted vertical sums of (x, y, xx, yy, xy) at value `j` of rows o .. o + WIN (`n` values
/// per row): the scalar form, for the portable path and the AVX2 path's row tail.
#[inline(always)]
fn vertical_moments<const WIN: usize>(x: &[f32], y: &[f32], n: usize, o: usize, j: usize, wts: &[f64; WIN]) -> [f64; 5] {
    let mut s = [0.0f64; 5];
    for (k, &wk) in wts.iter().enumerate() {
        let (a, b) = (x[(o + k) * n + j] as f64, y[(o + k) * n + j] as f64);
        s[0] += wk * a;
        s[1] += wk * b;
        s[2] += wk * (a * a);
        s[3] += wk * (b * b);
        s[4] += wk * (a * b);
    }
    s
}

#[inline(always)]
fn band_sum_generic<const WIN: usize>(x: &[f32], y: &[f32], w: usize, wts: &[f64; WIN], cn: f64, rows: std::ops::Range<usize>) -> f64 {
    let n = 3 * w; // values per interleaved row
    let on = 3 * (w - WIN + 1); // valid outputs per row
    let mut v = vec![0.0f64; 5 * n];
    let (c1, c2) = (K1 * K1, K2 * K2);
    let mut total = 0.0;
    for o in rows {
        // Vertical: weighted sums of the five moments over input rows o .. o + WIN.
        for j in 0..n {
            for (q, sq) in vertical_moments::<WIN>(x, y, n, o, j, wts).into_iter().enumerate() {
                v[q * n + j] = sq;
            }
        }
        // Horizontal (tap k of pixel i is value 3 (i + k) + c) and the formula.
        for j in 0..on {
            let mut m = [0.0f64; 5];
            for k in 0..WIN {
                for (q, mq) in m.iter_mut().enumerate() {
                    *mq += wts[k] * v[q * n + j + 3 * k];
                }
            }
            let [mx, my, mxx, myy, mxy] = m;
            let sx = cn * (mxx - mx * mx);
            let sy = cn * (myy - my * my);
            let sxy = cn * (mxy - mx * my);
            total += ((2.0 * mx * my + c1) * (2.0 * sxy + c2)) / ((mx * mx + my * my + c1) * (sx + sy + c2));
        }
    }
    total
}

/// The straightforward per-channel form (kept as the tests' reference for the banded kernel).
#[cfg(test)]
fn ssim_reference(pred: &Frame, target: &Frame, kind: SsimKind) -> f64 {
    let (w, h) = pred.dims();
    let wts = kind.weights();
    let win = wts.len();
    let (ow, oh) = (w - win + 1, h - win + 1);
    let (c1, c2, cn) = (K1 * K1, K2 * K2, kind.covariance_norm());
    let mut total = 0.0;
    for c in 0..3 {
        let px = |i: usize, j: usize| pred.data()[(j * w + i) * 3 + c] as f64;
        let py = |i: usize, j: usize| target.data()[(j * w + i) * 3 + c] as f64;
        for oy in 0..oh {
            for ox in 0..ow {
                let mut m = [0.0f64; 5];
                for (ky, &wy) in wts.iter().enumerate() {
                    for (kx, &wx) in wts.iter().enumerate() {
                        let (a, b) = (px(ox + kx, oy + ky), py(ox + kx, oy + ky));
                        let wk = wy * wx;
                        m[0] += wk * a;
                        m[1] += wk * b;
                        m[2] += wk * a * a;
                        m[3] += wk * b * b;
                        m[4] += wk * a * b;
                    }
                }
                let [ux, uy, uxx, uyy, uxy] = m;
                let (vx, vy, vxy) = (cn * (uxx - ux * ux), cn * (uyy - uy * uy), cn * (uxy - ux * uy));
                total += ((2.0 * ux * uy + c1) * (2.0 * vxy + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2));
            }
        }
    }
    total / (3 * ow * oh) as f64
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
    fn the_banded_kernel_matches_the_direct_double_sum() {
        // Sizes around the band height and the window, odd widths, one-row outputs.
        for (w, h) in [(7, 7), (11, 11), (13, 40), (40, 13), (37, 33), (64, 70), (9, 100)] {
            let mut a = Frame::new(w, h);
            let mut b = Frame::new(w, h);
            let mut rng = spade_core::rng::Rng::new((w * 1000 + h) as u64);
            for v in a.data_mut() {
                *v = rng.f32();
            }
            for (v, u) in b.data_mut().iter_mut().zip(a.data()) {
                *v = (u + 0.2 * rng.f32() - 0.1).clamp(0.0, 1.0);
            }
            for k in [SsimKind::Uniform7, SsimKind::Gaussian11] {
                if w < k.window() || h < k.window() {
                    continue;
                }
                let (fast, slow) = (ssim(&a, &b, k).unwrap(), ssim_reference(&a, &b, k));
                assert!((fast - slow).abs() < 1e-12, "{w}x{h} {k:?}: {fast} vs {slow}");
                // The portable path (taken on CPUs without AVX2/FMA) agrees too.
                let (wts, cn, oh) = (k.weights(), k.covariance_norm(), h - k.window() + 1);
                let generic = match k {
                    SsimKind::Uniform7 => band_sum_generic::<7>(a.data(), b.data(), w, wts.as_slice().try_into().unwrap(), cn, 0..oh),
                    SsimKind::Gaussian11 => band_sum_generic::<11>(a.data(), b.data(), w, wts.as_slice().try_into().unwrap(), cn, 0..oh),
                } / (3 * (w - k.window() + 1) * oh) as f64;
                assert!((generic - slow).abs() < 1e-12, "{w}x{h} {k:?} generic: {generic} vs {slow}");
            }
        }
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
