//! The surface's colour under a highlight the model dimmed but did not take off whole.
//!
//! The frame model takes a white amount of light off a glint on a coloured surface and leaves a
//! pale residue of the light's colour: the real espresso cup's red handle goes beige, not red
//! (docs/realworld.md). This step, run on the model's output at working resolution, gives such
//! pixels the chromaticity of the surface around them and keeps the brightness the model gave
//! them (its largest channel), where all of these hold:
//!
//! - the model's highlight map marks the pixel (ramp from [`Recolour::map_lo`] to `map_hi`);
//! - the input is bright there (largest channel from `bright_lo` to `bright_lo` + 0.1);
//! - the model already took light off it (mean over channels of input - output, from a third of
//!   `took` to `took`): the step finishes the model's own corrections, it starts none, and where
//!   the model took little off (a white rim it barely dimmed) it does little;
//! - the surround (a normalised Gaussian of the output where the map is under `surround_below`,
//!   sigma a 64th of the short side) is there (support) and **more saturated** than the output
//!   (chromaticity max - min, by `saturation_gain` or more): a residue paler than the surface
//!   around it, not a coloured edge beside a grey background;
//! - the output is not far brighter than the surround (its largest channel over the surround's,
//!   weight falling from [`Recolour::brighter_lo`] to `brighter_hi`): what the model leaves much
//!   brighter than the surface around it is another surface (a white rim between a dark glaze and
//!   a pale inside), not a residue on that surface;
//! - the connected region of such pixels covers at most `max_area` of the frame: a white cup's
//!   rim or a white object is large, a glint is not.
//!
//! Measured (docs/realworld.md, "The surface colour under the glint"): the handle's glint goes
//! from `[0.756, 0.562, 0.336]` to about the handle's red; on the renders a few hundredths of a dB
//! either way. The brightness condition and `took` at 0.2 (0.12 before, thirty-fifth session) keep
//! the white and pastel rims of a real photograph of glazed mugs from taking the glaze's purple or
//! blue (the pixels the step changes by more than 0.05 there: 3.0% -> 0.8%).

use crate::working::box_mean;
use spade_core::frame::Frame;

/// The step's settings (see the module documentation); [`Default`] is what ships.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Recolour {
    pub surround_below: f32,
    pub map_lo: f32,
    pub map_hi: f32,
    pub bright_lo: f32,
    pub took: f32,
    pub saturation_gain: f32,
    pub max_area: f32,
    /// The surround's Gaussian sigma as a share of the frame's short side.
    pub sigma: f32,
    pub brighter_lo: f32,
    pub brighter_hi: f32,
}

impl Default for Recolour {
    fn default() -> Self {
        Recolour {
            surround_below: 0.05,
            map_lo: 0.02,
            map_hi: 0.15,
            bright_lo: 0.75,
            took: 0.2,
            saturation_gain: 0.1,
            max_area: 0.01,
            sigma: 1.0 / 64.0,
            brighter_lo: 1.3,
            brighter_hi: 2.0,
        }
    }
}

fn ramp(v: f32, lo: f32, hi: f32) -> f32 {
    ((v - lo) / (hi - lo)).clamp(0.0, 1.0)
}

/// Three box passes: about a Gaussian of `sigma`.
fn blur(v: &[f32], w: usize, h: usize, sigma: f32) -> Vec<f32> {
    let r = (((4.0 * sigma * sigma + 1.0).sqrt() / 2.0).round() as usize).max(1);
    let mut a = box_mean(v, w, h, r);
    for _ in 0..2 {
        a = box_mean(&a, w, h, r);
    }
    a
}

/// Sizes of the 8-connected regions of `mask`, and each pixel's region (usize::MAX: none).
fn regions(mask: &[bool], w: usize, h: usize) -> (Vec<usize>, Vec<usize>) {
    let mut label = vec![usize::MAX; w * h];
    let mut sizes = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if !mask[start] || label[start] != usize::MAX {
            continue;
        }
        let k = sizes.len();
        let mut n = 0;
        label[start] = k;
        stack.push(start);
        while let Some(i) = stack.pop() {
            n += 1;
            let (x, y) = (i % w, i / w);
            for ny in y.saturating_sub(1)..(y + 2).min(h) {
                for nx in x.saturating_sub(1)..(x + 2).min(w) {
                    let j = ny * w + nx;
                    if mask[j] && label[j] == usize::MAX {
                        label[j] = k;
                        stack.push(j);
                    }
                }
            }
        }
        sizes.push(n);
    }
    (sizes, label)
}

fn chroma_spread(p: [f32; 3]) -> Option<f32> {
    let s = p[0] + p[1] + p[2];
    (s > 1e-4).then(|| (p[0].max(p[1]).max(p[2]) - p[0].min(p[1]).min(p[2])) / s)
}

impl Recolour {
    /// How this step is named in a method's id (`recolour-` and a fingerprint of its settings), so
    /// that results cached under other settings are not taken for its own.
    pub fn id(&self) -> String {
        let fp = crate::methods::model_hash(format!("{self:?}").as_bytes());
        format!("recolour-{}", &fp[..8])
    }

    /// The output with the surface's colour under the highlights the step takes (see the module
    /// documentation), and how many pixels it changed. `input`, `output` and `map` (the model's
    /// highlight map; its first channel is read) are of one size.
    pub fn apply(&self, input: &Frame, output: &Frame, map: &Frame) -> (Frame, usize) {
        let (w, h) = output.dims();
        assert_eq!(input.dims(), (w, h), "recolour: input and output sizes differ");
        assert_eq!(map.dims(), (w, h), "recolour: map and output sizes differ");
        let n = w * h;
        if n == 0 {
            return (output.clone(), 0);
        }
        let (x, e) = (input.data(), output.data());
        let hm: Vec<f32> = map.data().iter().step_by(3).map(|v| if v.is_finite() { *v } else { 0.0 }).collect();
        // The weight before the surround: map, brightness, light the model took off.
        let mut a = vec![0.0f32; n];
        let mut any = false;
        for i in 0..n {
            let (xi, ei) = (&x[3 * i..3 * i + 3], &e[3 * i..3 * i + 3]);
            if !xi.iter().chain(ei).all(|v| v.is_finite()) {
                continue;
            }
            let took = (xi[0] + xi[1] + xi[2] - ei[0] - ei[1] - ei[2]) / 3.0;
            a[i] = ramp(hm[i], self.map_lo, self.map_hi)
                * ramp(xi[0].max(xi[1]).max(xi[2]), self.bright_lo, self.bright_lo + 0.1)
                * ramp(took, self.took / 3.0, self.took);
            any |= a[i] > 0.0;
        }
        if !any {
            return (output.clone(), 0);
        }
        let sigma = (w.min(h) as f32 * self.sigma).max(1.0);
        let sw: Vec<f32> = hm.iter().map(|&v| if v < self.surround_below { 1.0 } else { 0.0 }).collect();
        let den = blur(&sw, w, h, sigma);
        let num: Vec<Vec<f32>> = (0..3)
            .map(|c| {
                let v: Vec<f32> = (0..n)
                    .map(|i| if e[3 * i + c].is_finite() { e[3 * i + c] * sw[i] } else { 0.0 })
                    .collect();
                blur(&v, w, h, sigma)
            })
            .collect();
        let mut target = vec![[0.0f32; 3]; n];
        for i in 0..n {
            if a[i] <= 0.0 || den[i] < 1e-4 {
                a[i] = 0.0;
                continue;
            }
            let s = [num[0][i] / den[i], num[1][i] / den[i], num[2][i] / den[i]];
            let ei = [e[3 * i], e[3 * i + 1], e[3 * i + 2]];
            let (Some(ss), Some(se)) = (chroma_spread(s), chroma_spread(ei)) else {
                a[i] = 0.0;
                continue;
            };
            let smax = s[0].max(s[1]).max(s[2]);
            let emax = ei[0].max(ei[1]).max(ei[2]);
            let brighter = if smax > 1e-4 { emax / smax } else { f32::INFINITY };
            a[i] *= (den[i] / 0.5).min(1.0)
                * ramp(ss - se, 0.0, self.saturation_gain)
                * (1.0 - ramp(brighter, self.brighter_lo, self.brighter_hi));
            target[i] = [0, 1, 2].map(|c| (s[c] / smax * emax).clamp(0.0, 1.0));
        }
        let mask: Vec<bool> = a.iter().map(|&v| v > 0.0).collect();
        let (sizes, label) = regions(&mask, w, h);
        let limit = self.max_area * n as f32;
        let mut out = output.clone();
        let o = out.data_mut();
        let mut changed = 0;
        for i in 0..n {
            if a[i] <= 0.0 || sizes[label[i]] as f32 > limit {
                continue;
            }
            for c in 0..3 {
                o[3 * i + c] = e[3 * i + c] + a[i] * (target[i][c] - e[3 * i + c]);
            }
            changed += 1;
        }
        (out, changed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RED: [f32; 3] = [0.58, 0.14, 0.05];

    /// A `size` square frame of `surface` with a disc of radius `r` at the centre: the input white
    /// there, the output `residue`, the map 0.8 (0 elsewhere).
    fn glint(size: usize, r: f32, surface: [f32; 3], residue: [f32; 3]) -> (Frame, Frame, Frame) {
        let (mut x, mut e, mut m) = (
            Frame::filled(size, size, surface),
            Frame::filled(size, size, surface),
            Frame::new(size, size),
        );
        let c = size as f32 / 2.0;
        for yy in 0..size {
            for xx in 0..size {
                if (xx as f32 + 0.5 - c).hypot(yy as f32 + 0.5 - c) <= r {
                    x.set_pixel(xx, yy, [1.0, 1.0, 1.0]);
                    e.set_pixel(xx, yy, residue);
                    m.set_pixel(xx, yy, [0.8; 3]);
                }
            }
        }
        (x, e, m)
    }

    #[test]
    fn a_pale_residue_on_a_red_surface_takes_the_red_and_keeps_its_brightness() {
        let (x, e, m) = glint(128, 3.0, RED, [0.756, 0.562, 0.336]);
        let (out, changed) = Recolour::default().apply(&x, &e, &m);
        assert!(changed > 20, "changed {changed}");
        let p = out.pixel(64, 64);
        // The red's proportions (g/r 0.24, b/r 0.09), the residue's largest channel kept.
        assert!((p[0] - 0.756).abs() < 1e-4, "{p:?}");
        assert!(p[1] / p[0] < 0.3 && p[2] / p[0] < 0.12, "{p:?}");
        // Outside the disc nothing changes.
        assert_eq!(out.pixel(10, 10), e.pixel(10, 10));
    }

    #[test]
    fn a_large_white_region_is_left_as_the_model_had_it() {
        // A disc of radius 16 in a 128 square: 6% of the frame, over the 1% limit.
        let (x, e, m) = glint(128, 16.0, RED, [0.756, 0.562, 0.336]);
        let (out, changed) = Recolour::default().apply(&x, &e, &m);
        assert_eq!(changed, 0);
        assert_eq!(out.data(), e.data());
    }

    /// A white rim seen from above, as on the real cups of KDE's "Colorful Cups" photograph: a
    /// dark purple glaze on the left, a pale pink inside on the right (the map marks its first
    /// pixels a little), and between them a 2 px band, 40 tall, that the model dimmed a little
    /// and left pale. The glaze is far darker than the band.
    fn rim() -> (Frame, Frame, Frame) {
        let (glaze, inside) = ([0.16, 0.03, 0.18], [0.8, 0.67, 0.7]);
        let (mut x, mut e, mut m) = (Frame::new(128, 128), Frame::new(128, 128), Frame::new(128, 128));
        for yy in 0..128 {
            for xx in 0..128 {
                let band = (64..66).contains(&xx) && (44..84).contains(&yy);
                let (xi, ei, mi) = if band {
                    ([0.96, 0.87, 0.83], [0.85, 0.72, 0.66], 0.6)
                } else if xx < 65 {
                    (glaze, glaze, 0.0)
                } else {
                    (inside, inside, if xx < 70 { 0.15 } else { 0.0 })
                };
                x.set_pixel(xx, yy, xi);
                e.set_pixel(xx, yy, ei);
                m.set_pixel(xx, yy, [mi; 3]);
            }
        }
        (x, e, m)
    }

    #[test]
    fn a_pale_band_far_brighter_than_its_surround_is_another_surface_and_kept() {
        let (x, e, m) = rim();
        let (out, changed) = Recolour::default().apply(&x, &e, &m);
        assert_eq!(changed, 0);
        assert_eq!(out.data(), e.data());
        // The control: without the brightness condition the band would take the glaze's purple.
        let loose = Recolour {
            brighter_lo: 100.0,
            brighter_hi: 200.0,
            ..Recolour::default()
        };
        let (out, changed) = loose.apply(&x, &e, &m);
        assert!(changed >= 40, "changed {changed}");
        let p = out.pixel(64, 64);
        assert!(p[1] / p[0] < 0.6, "the band would turn purple: {p:?}");
    }

    #[test]
    fn what_the_model_did_not_dim_is_not_recoloured() {
        // A white spot the model left white (a white print detail): no light taken off.
        let (x, _, m) = glint(128, 3.0, RED, [1.0; 3]);
        let (out, changed) = Recolour::default().apply(&x, &x, &m);
        assert_eq!(changed, 0);
        assert_eq!(out.data(), x.data());
    }

    #[test]
    fn a_surround_paler_than_the_output_gives_nothing() {
        // A saturated yellow residue on a grey surface: the grey would only wash it out.
        let (x, e, m) = glint(128, 3.0, [0.5, 0.5, 0.5], [0.8, 0.75, 0.2]);
        let (out, changed) = Recolour::default().apply(&x, &e, &m);
        assert_eq!(changed, 0);
        assert_eq!(out.data(), e.data());
    }

    #[test]
    fn the_id_changes_with_the_settings() {
        let r = Recolour::default();
        assert!(r.id().starts_with("recolour-") && r.id().len() == 17, "{}", r.id());
        assert_eq!(r.id(), Recolour::default().id());
        assert_ne!(r.id(), Recolour { took: 0.12, ..r }.id());
    }

    #[test]
    fn stiff_frames_come_back_finite_and_unchanged_where_nothing_qualifies() {
        let r = Recolour::default();
        for (w, h) in [(1, 1), (1, 7), (3, 2)] {
            let f = Frame::filled(w, h, [1.0, 1.0, 1.0]);
            let (out, changed) = r.apply(&f, &f, &Frame::filled(w, h, [1.0; 3]));
            assert_eq!((changed, out.data()), (0, f.data()));
        }
        // No surround at all (the map marks every pixel): nothing to take the colour from.
        let (x, e, _) = glint(16, 2.0, RED, [0.756, 0.562, 0.336]);
        let (out, changed) = r.apply(&x, &e, &Frame::filled(16, 16, [0.9; 3]));
        assert_eq!((changed, out.data()), (0, e.data()));
        // A black surround: no colour to take.
        let (x, e, m) = glint(64, 2.0, [0.0; 3], [0.756, 0.562, 0.336]);
        let (out, changed) = r.apply(&x, &e, &m);
        assert_eq!((changed, out.data()), (0, e.data()));
        // NaN in the output and the map: left alone, the rest finite.
        let (x, mut e, mut m) = glint(64, 2.0, RED, [0.756, 0.562, 0.336]);
        e.set_pixel(32, 32, [f32::NAN, 0.5, 0.5]);
        m.set_pixel(0, 0, [f32::NAN; 3]);
        let (out, _) = r.apply(&x, &e, &m);
        assert!(out.data().iter().enumerate().all(|(i, v)| v.is_finite() || i / 3 == 32 * 64 + 32));
    }
}
