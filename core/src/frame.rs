//! `Frame`: one RGB image in f32.
//!
//! Layout: interleaved RGB, row-major, top row first: the sample of channel `c` at column `x`,
//! row `y` is `data[(y * width + x) * 3 + c]`. Values are nominally in [0, 1]; whether they are
//! sRGB-encoded or linear light is the caller's convention (8/16-bit PNG and video are sRGB,
//! EXR is linear). Values outside [0, 1] are kept as they are (HDR); conversions to integers clamp.

use crate::error::{Error, Result};

#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    width: usize,
    height: usize,
    data: Vec<f32>,
}

impl Frame {
    /// A black frame.
    pub fn new(width: usize, height: usize) -> Self {
        Frame {
            width,
            height,
            data: vec![0.0; width * height * 3],
        }
    }

    pub fn filled(width: usize, height: usize, rgb: [f32; 3]) -> Self {
        let mut data = Vec::with_capacity(width * height * 3);
        for _ in 0..width * height {
            data.extend_from_slice(&rgb);
        }
        Frame { width, height, data }
    }

    pub fn from_vec(width: usize, height: usize, data: Vec<f32>) -> Result<Self> {
        if data.len() != width * height * 3 {
            return Err(Error::Invalid(format!(
                "frame of {width}x{height} needs {} samples, got {}",
                width * height * 3,
                data.len()
            )));
        }
        Ok(Frame { width, height, data })
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn dims(&self) -> (usize, usize) {
        (self.width, self.height)
    }
    pub fn data(&self) -> &[f32] {
        &self.data
    }
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }
    pub fn into_vec(self) -> Vec<f32> {
        self.data
    }

    pub fn pixel(&self, x: usize, y: usize) -> [f32; 3] {
        let i = (y * self.width + x) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    pub fn set_pixel(&mut self, x: usize, y: usize, rgb: [f32; 3]) {
        let i = (y * self.width + x) * 3;
        self.data[i..i + 3].copy_from_slice(&rgb);
    }

    /// From 8-bit interleaved RGB: v / 255.
    pub fn from_rgb8(width: usize, height: usize, bytes: &[u8]) -> Result<Self> {
        Self::from_vec(width, height, bytes.iter().map(|&b| b as f32 / 255.0).collect())
    }

    /// To 8-bit: clamp to [0, 1], round to nearest; NaN becomes 0. Exact inverse of `from_rgb8`.
    pub fn to_rgb8(&self) -> Vec<u8> {
        let mut out = Vec::new();
        self.to_rgb8_into(&mut out);
        out
    }

    /// [`Frame::to_rgb8`] into a buffer the caller keeps (the video writer reuses one per frame
    /// instead of allocating 6 MB at 1080p). Same values as [`quantize`], written so the compiler
    /// vectorises it: round half away from zero as the truncation plus one where the remainder
    /// is at least a half (exact: below 2^23, the remainder of a float is representable).
    pub fn to_rgb8_into(&self, out: &mut Vec<u8>) {
        out.clear();
        out.resize(self.data.len(), 0);
        for (o, &v) in out.iter_mut().zip(&self.data) {
            // NaN fails the comparison and becomes 0, as in `quantize`.
            let x = if v >= 0.0 { v.min(1.0) * 255.0 } else { 0.0 };
            // SAFETY: x is in [0, 255] (NaN excluded above), so the truncation is in range.
            let t: i32 = unsafe { x.to_int_unchecked() };
            *o = (t + ((x - t as f32) >= 0.5) as i32) as u8;
        }
    }

    /// From 16-bit interleaved RGB: v / 65535.
    pub fn from_rgb16(width: usize, height: usize, words: &[u16]) -> Result<Self> {
        Self::from_vec(width, height, words.iter().map(|&w| w as f32 / 65535.0).collect())
    }

    /// To 16-bit: clamp, round to nearest; NaN becomes 0. Exact inverse of `from_rgb16`.
    pub fn to_rgb16(&self) -> Vec<u16> {
        self.data.iter().map(|&v| quantize(v, 65535.0) as u16).collect()
    }

    /// sRGB-encoded to linear light, per sample (IEC 61966-2-1). Values above 1 follow the power
    /// segment, negative values are mirrored, so the conversion is monotonic and invertible.
    pub fn srgb_to_linear(&self) -> Frame {
        self.map(srgb_to_linear)
    }

    /// Linear light to sRGB-encoded, per sample; inverse of `srgb_to_linear`.
    pub fn linear_to_srgb(&self) -> Frame {
        self.map(linear_to_srgb)
    }

    pub fn map(&self, f: impl Fn(f32) -> f32) -> Frame {
        Frame {
            width: self.width,
            height: self.height,
            data: self.data.iter().map(|&v| f(v)).collect(),
        }
    }

    /// The first NaN or infinite sample as (x, y, channel, value), if any.
    pub fn first_non_finite(&self) -> Option<(usize, usize, usize, f32)> {
        // Blocks without a NaN or infinity are passed over in one branch-free (vectorised) pass;
        // the first block with one is searched value by value.
        const BLOCK: usize = 1024;
        let block = self
            .data
            .chunks(BLOCK)
            .position(|b| b.iter().fold(false, |bad, v| bad | !v.is_finite()))?;
        let start = block * BLOCK;
        self.data[start..].iter().position(|v| !v.is_finite()).map(|i| {
            let i = start + i;
            let p = i / 3;
            (p % self.width, p / self.width, i % 3, self.data[i])
        })
    }

    /// Planar copy (CHW), the layout ONNX models and tch take.
    pub fn to_planar(&self) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.data.len());
        self.write_planar(&mut out);
        out
    }

    /// Append the three planes (R, G, B) to `out`.
    pub fn write_planar(&self, out: &mut Vec<f32>) {
        for c in 0..3 {
            out.extend(self.data.iter().skip(c).step_by(3));
        }
    }

    pub fn from_planar(width: usize, height: usize, planar: &[f32]) -> Result<Self> {
        let n = width * height;
        if planar.len() != n * 3 {
            return Err(Error::Invalid(format!(
                "planar frame of {width}x{height} needs {} samples, got {}",
                n * 3,
                planar.len()
            )));
        }
        let mut data = Vec::with_capacity(n * 3);
        for p in 0..n {
            data.extend_from_slice(&[planar[p], planar[n + p], planar[2 * n + p]]);
        }
        Ok(Frame { width, height, data })
    }
}

fn quantize(v: f32, max: f32) -> f32 {
    if v.is_nan() { 0.0 } else { (v.clamp(0.0, 1.0) * max).round() }
}

pub fn srgb_to_linear(v: f32) -> f32 {
    let a = v.abs();
    let l = if a <= 0.04045 { a / 12.92 } else { ((a + 0.055) / 1.055).powf(2.4) };
    l.copysign(v)
}

pub fn linear_to_srgb(v: f32) -> f32 {
    let a = v.abs();
    let s = if a <= 0.003_130_8 {
        a * 12.92
    } else {
        1.055 * a.powf(1.0 / 2.4) - 0.055
    };
    s.copysign(v)
}

/// The colour temperatures (kelvin) of the coloured lights drawn in training and in renders:
/// candlelight-warm tungsten to blue sky.
pub const LAMP_KELVIN: (f32, f32) = (2500.0, 10000.0);

/// A black body's colour at `kelvin` relative to white, in linear sRGB with its largest channel 1:
/// Tanner Helland's fit to Mitchell Charity's blackbody table (8-bit sRGB, about white at 6600 K),
/// linearised. Temperatures are clamped to [1000, 40000] K; the result is finite and in [0, 1].
pub fn black_body_linear(kelvin: f32) -> [f32; 3] {
    let t = if kelvin.is_nan() {
        66.0
    } else {
        (kelvin / 100.0).clamp(10.0, 400.0)
    };
    let r = if t <= 66.0 {
        255.0
    } else {
        329.698_73 * (t - 60.0).powf(-0.133_204_76)
    };
    let g = if t <= 66.0 {
        99.470_8 * t.ln() - 161.119_57
    } else {
        288.122_17 * (t - 60.0).powf(-0.075_514_85)
    };
    let b = if t >= 66.0 {
        255.0
    } else if t <= 19.0 {
        0.0
    } else {
        138.517_73 * (t - 10.0).ln() - 305.044_8
    };
    let lin = [r, g, b].map(|v: f32| srgb_to_linear((v / 255.0).clamp(0.0, 1.0)));
    let top = lin.iter().cloned().fold(f32::MIN, f32::max);
    lin.map(|v| v / top)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn u8_round_trip_is_exact() {
        let bytes: Vec<u8> = (0..=255u8).flat_map(|b| [b, 255 - b, b / 2]).collect();
        let f = Frame::from_rgb8(16, 16, &bytes).unwrap();
        assert_eq!(f.to_rgb8(), bytes);
    }

    #[test]
    fn u16_round_trip_is_exact() {
        let words: Vec<u16> = (0..3 * 64).map(|i| (i as u32 * 65535 / 191) as u16).collect();
        let f = Frame::from_rgb16(8, 8, &words).unwrap();
        assert_eq!(f.to_rgb16(), words);
    }

    #[test]
    fn integer_conversion_clamps_hdr_and_zeroes_nan() {
        let f = Frame::from_vec(2, 1, vec![20.0, -3.0, f32::NAN, 0.5, f32::INFINITY, f32::NEG_INFINITY]).unwrap();
        assert_eq!(f.to_rgb8(), vec![255, 0, 0, 128, 255, 0]);
    }

    #[test]
    fn srgb_linear_round_trip_and_known_points() {
        assert!((srgb_to_linear(0.5) - 0.214_041).abs() < 1e-5);
        assert!((linear_to_srgb(0.214_041) - 0.5).abs() < 1e-5);
        for i in 0..=1000 {
            let v = i as f32 / 1000.0 * 4.0 - 1.0; // includes negatives and HDR up to 3
            assert!((linear_to_srgb(srgb_to_linear(v)) - v).abs() < 1e-5, "{v}");
        }
        // Continuity at the segment boundary.
        assert!((srgb_to_linear(0.04045) - srgb_to_linear(0.040_450_1)).abs() < 1e-6);
    }

    #[test]
    fn planar_round_trip() {
        let f = Frame::from_vec(3, 2, (0..18).map(|i| i as f32).collect()).unwrap();
        let p = f.to_planar();
        assert_eq!(&p[..6], &[0.0, 3.0, 6.0, 9.0, 12.0, 15.0]);
        assert_eq!(Frame::from_planar(3, 2, &p).unwrap(), f);
    }

    #[test]
    fn wrong_sample_count_is_an_error() {
        assert!(Frame::from_vec(2, 2, vec![0.0; 11]).is_err());
    }

    /// The vectorised 8-bit conversion gives `quantize`'s value for every float tried: a stride
    /// over all bit patterns from 0 to 1, each level's half-way point and its neighbours one ulp
    /// either side (where a sloppier rounding would differ), out-of-range values and NaN.
    #[test]
    fn the_fast_8_bit_conversion_is_quantize_exactly() {
        let mut vals: Vec<f32> = (0..=1.0f32.to_bits()).step_by(997).map(f32::from_bits).collect();
        for k in 0..=255u32 {
            for x in [k as f32 / 255.0, (k as f32 + 0.5) / 255.0] {
                vals.extend([f32::from_bits(x.to_bits().saturating_sub(1)), x, f32::from_bits(x.to_bits() + 1)]);
            }
        }
        vals.extend([
            -0.0,
            -1e-30,
            -7.0,
            1.0000001,
            3.5,
            1e30,
            f32::NAN,
            -f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MIN_POSITIVE,
        ]);
        vals.truncate(vals.len() / 3 * 3);
        let n = vals.len() / 3;
        let f = Frame::from_vec(n, 1, vals.clone()).unwrap();
        let want: Vec<u8> = vals.iter().map(|&v| quantize(v, 255.0) as u8).collect();
        let got = f.to_rgb8();
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            assert_eq!(g, w, "value {:e} (bits {:#x})", vals[i], vals[i].to_bits());
        }
        // A buffer that held a larger frame is cleared first.
        let mut buf = vec![7u8; 10 * n];
        f.to_rgb8_into(&mut buf);
        assert_eq!(buf, want);
    }

    #[test]
    fn first_non_finite_locates_the_sample() {
        let mut f = Frame::new(4, 3);
        f.data_mut()[(2 * 4 + 1) * 3 + 2] = f32::NAN;
        let (x, y, c, v) = f.first_non_finite().unwrap();
        assert_eq!((x, y, c), (1, 2, 2));
        assert!(v.is_nan());
        // Past the first blocks, and the first of two: an infinity in a later block than a NaN
        // is not the one reported; a finite frame reports none.
        let mut g = Frame::new(700, 3);
        assert!(g.first_non_finite().is_none());
        let at = |x: usize, y: usize, c: usize| (y * 700 + x) * 3 + c;
        g.data_mut()[at(650, 2, 1)] = f32::INFINITY;
        g.data_mut()[at(20, 2, 0)] = f32::NAN;
        g.data_mut()[at(5, 1, 2)] = f32::NEG_INFINITY;
        let (x, y, c, v) = g.first_non_finite().unwrap();
        assert_eq!((x, y, c, v), (5, 1, 2, f32::NEG_INFINITY));
        g.data_mut()[at(5, 1, 2)] = 0.0;
        assert_eq!(g.first_non_finite().map(|(x, y, c, _)| (x, y, c)), Some((20, 2, 0)));
    }
}
