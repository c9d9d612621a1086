//! Training data: sequences of a SPADE dataset held as 8-bit frames in memory, and batches of
//! frames (frame model) or windows of frames (temporal models) with random crop, horizontal flip
//! and colour jitter applied identically to every frame of a window and to its target.

use spade_core::dataset::{Manifest, MaterialClass, Split};
use spade_core::folder::ImageFolder;
use std::ops::Range;
use std::path::Path;

#[derive(Clone)]
pub struct Sequence {
    pub id: String,
    pub frames: usize,
    pub width: usize,
    pub height: usize,
    /// frames * height * width * 3, interleaved RGB
    pub specular: Vec<u8>,
    pub diffuse: Vec<u8>,
}

pub struct Data {
    pub dataset_id: String,
    pub train: Vec<Sequence>,
    pub val: Vec<Sequence>,
    /// Where each dataset's sequences lie in `train` and `val` (one range per dataset, `root`
    /// first, then each `mix` in order).
    pub train_groups: Vec<Range<usize>>,
    pub val_groups: Vec<Range<usize>>,
}

fn load_split(root: &Path, m: &Manifest, split: Split, only: &[MaterialClass]) -> anyhow::Result<Vec<Sequence>> {
    let mut out = Vec::new();
    for e in m.split(split).filter(|e| only.is_empty() || only.contains(&e.material)) {
        let dir = root.join(&e.path);
        let (sp, df) = (ImageFolder::open(dir.join("specular"))?, ImageFolder::open(dir.join("diffuse"))?);
        let mut specular = Vec::with_capacity(e.frames * e.width * e.height * 3);
        let mut diffuse = Vec::with_capacity(specular.capacity());
        for i in 0..sp.len() {
            specular.extend(sp.read(i)?.to_rgb8());
            diffuse.extend(df.read(i)?.to_rgb8());
        }
        out.push(Sequence {
            id: e.id.clone(),
            frames: sp.len(),
            width: e.width,
            height: e.height,
            specular,
            diffuse,
        });
    }
    Ok(out)
}

impl Data {
    pub fn load(root: &Path) -> anyhow::Result<Data> {
        Data::load_only(root, &[])
    }

    /// `root`'s train and val splits joined by those of `mix` (the dataset id `a+b+...`).
    pub fn load_mixed(root: &Path, mix: &[std::path::PathBuf], only: &[MaterialClass]) -> anyhow::Result<Data> {
        let mut d = Data::load_only(root, only)?;
        for m in mix {
            let e = Data::load_only(m, only)?;
            d.dataset_id = format!("{}+{}", d.dataset_id, e.dataset_id);
            d.train_groups.push(d.train.len()..d.train.len() + e.train.len());
            d.val_groups.push(d.val.len()..d.val.len() + e.val.len());
            d.train.extend(e.train);
            d.val.extend(e.val);
        }
        Ok(d)
    }

    /// The train and val splits restricted to sequences of the given material classes (empty: all).
    pub fn load_only(root: &Path, only: &[MaterialClass]) -> anyhow::Result<Data> {
        let m = Manifest::load(root)?;
        m.check_files(root)?;
        let train = load_split(root, &m, Split::Train, only)?;
        let val = load_split(root, &m, Split::Val, only)?;
        let which = if only.is_empty() {
            String::new()
        } else {
            format!(" of material {}", only.iter().map(|c| c.label()).collect::<Vec<_>>().join(", "))
        };
        anyhow::ensure!(!train.is_empty(), "{}: no training sequences{which}", root.display());
        Ok(Data {
            dataset_id: m.dataset_id,
            train_groups: std::iter::once(0..train.len()).collect(),
            val_groups: std::iter::once(0..val.len()).collect(),
            train,
            val,
        })
    }
}

/// spade-core's SplitMix64 on the training stream, seeded per epoch so that a resumed run samples
/// what the uninterrupted one would.
pub struct Rng(spade_core::rng::Rng);
impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(spade_core::rng::Rng::new(seed ^ 0xdead_beef_cafe_f00d))
    }
    pub fn below(&mut self, n: usize) -> usize {
        self.0.below(n.max(1))
    }
    pub fn f32(&mut self) -> f32 {
        self.0.f32()
    }
}

/// A batch in planar f32: `shape` is [B, 3, R, R] (frame) or [B, T, 3, R, R] (temporal).
pub struct Batch {
    pub shape: Vec<i64>,
    pub specular: Vec<f32>,
    pub diffuse: Vec<f32>,
}

#[derive(Clone, Copy, Debug)]
pub struct Augment {
    pub crop: usize,
    pub flip: bool,
    pub jitter: bool,
    /// Stronger highlights than the renders have: with a bound above 1, each window's specular
    /// light above its target (in linear light) is scaled by a gain drawn uniformly in
    /// [1, bound], and the frame clipped at white as a camera would; the target is unchanged.
    /// 1: off (no random number drawn, so runs without it sample exactly as before).
    pub specular_boost: f32,
    /// Synthetic glints: with this probability a window's input gains one to three near-white
    /// spots of light (`Glint`), added in linear light and clipped at white, over whatever the
    /// surface's colour is; the target is unchanged, so the model learns to take a clipped glint
    /// back to the colour around it (the renders rarely put strong white light over saturated
    /// colours). The same spots lie at the same place in every frame of a window. 0: off (no
    /// random number drawn).
    pub glints: f32,
    /// Coloured light: with this probability a window's specular light above its target (and its
    /// glints' light) takes the colour of an illuminant whose colour temperature is drawn
    /// log-uniformly in [`LightTint::KELVIN`] (`LightTint`), relative to the renders' white:
    /// real lamps and windows are rarely the camera's white, and a warm glint taken off as white
    /// light leaves a beige residue. The target is unchanged. 0: off (no random number drawn).
    pub light_tint: f32,
}

impl Augment {
    /// Crops of `crop` pixels, flipped and jittered, none of the optional augmentations.
    pub fn new(crop: usize) -> Augment {
        Augment {
            crop,
            flip: true,
            jitter: true,
            specular_boost: 1.0,
            glints: 0.0,
            light_tint: 0.0,
        }
    }
}

/// An illuminant's colour relative to white, linear sRGB, its largest channel 1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LightTint(pub [f32; 3]);

impl LightTint {
    /// The colour temperatures drawn (kelvin): candlelight-warm tungsten to blue sky.
    pub const KELVIN: (f32, f32) = spade_core::frame::LAMP_KELVIN;
    pub const WHITE: LightTint = LightTint([1.0; 3]);

    /// A black body's colour at `kelvin` (`spade_core::frame::black_body_linear`).
    pub fn at(kelvin: f32) -> LightTint {
        LightTint(spade_core::frame::black_body_linear(kelvin))
    }

    pub fn draw(rng: &mut Rng) -> LightTint {
        let (lo, hi) = Self::KELVIN;
        LightTint::at(lo * (hi / lo).powf(rng.f32()))
    }
}

/// A synthetic glint: an anisotropic Gaussian spot of near-white light, in crop pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Glint {
    pub cx: f32,
    pub cy: f32,
    /// Standard deviations along the spot's long and short axes (pixels).
    pub sigma_long: f32,
    pub sigma_short: f32,
    /// The long axis's angle (radians).
    pub angle: f32,
    /// Linear light added at the centre, per channel (peak times a near-white colour).
    pub light: [f32; 3],
}

impl Glint {
    /// A glint anywhere in a crop of `crop` pixels: long axis log-uniform in [1, crop / 8]
    /// pixels, 1 to 4 times the short one (never below 0.7), any angle, peak log-uniform in
    /// [0.3, 3] (from a faint sheen to a spot clipped over a plateau), each channel 0.9-1.0 of it.
    pub fn draw(rng: &mut Rng, crop: usize) -> Glint {
        let log_uniform = |rng: &mut Rng, lo: f32, hi: f32| lo * (hi / lo).powf(rng.f32());
        let cx = rng.f32() * crop as f32;
        let cy = rng.f32() * crop as f32;
        let sigma_long = log_uniform(rng, 1.0, (crop as f32 / 8.0).max(1.0));
        let sigma_short = (sigma_long / (1.0 + 3.0 * rng.f32())).max(0.7);
        let angle = std::f32::consts::PI * rng.f32();
        let peak = log_uniform(rng, 0.3, 3.0);
        let light = std::array::from_fn(|_| peak * (0.9 + 0.1 * rng.f32()));
        Glint {
            cx,
            cy,
            sigma_long,
            sigma_short,
            angle,
            light,
        }
    }

    /// The spot's weight at pixel (x, y) (its centre), in (0, 1].
    pub fn weight(&self, x: f32, y: f32) -> f32 {
        let (dx, dy) = (x + 0.5 - self.cx, y + 0.5 - self.cy);
        let (s, c) = self.angle.sin_cos();
        let (u, v) = (c * dx + s * dy, -s * dx + c * dy);
        (-0.5 * ((u / self.sigma_long).powi(2) + (v / self.sigma_short).powi(2))).exp()
    }
}

/// A pixel in 8-bit sRGB units (not rounded) with the glints' light added in linear light,
/// clipped at white.
pub fn with_glints(px: [f32; 3], glints: &[Glint], x: f32, y: f32) -> [f32; 3] {
    // One pass over the glints, no allocation (this runs for every pixel of a glinted crop).
    let (mut add, mut reach) = ([0.0f32; 3], 0.0f32);
    for g in glints {
        let w = g.weight(x, y);
        reach = reach.max(w);
        for (a, l) in add.iter_mut().zip(g.light) {
            *a += l * w;
        }
    }
    if reach < 1e-4 {
        return px;
    }
    std::array::from_fn(|c| linear_to_srgb255(spade_core::frame::srgb_to_linear(px[c] / 255.0) + add[c]))
}

/// 8-bit sRGB to linear light.
fn srgb_to_linear_table() -> [f32; 256] {
    std::array::from_fn(|i| spade_core::frame::srgb_to_linear(i as f32 / 255.0))
}

/// Linear light in [0, 1] to sRGB in [0, 255] (white exactly 255).
fn linear_to_srgb255(v: f32) -> f32 {
    if v >= 1.0 {
        return 255.0;
    }
    255.0 * spade_core::frame::linear_to_srgb(v.max(0.0))
}

/// Where the boost applies: the pair's highlight, as the model is taught to mark it (luminance of
/// specular - diffuse above 0.1, `FitConfig::mask_threshold`'s default), ramped in from 0.05 to
/// 0.15 so that the highlight's rim has no step and render noise (a few levels either way) is not
/// amplified.
const BOOST_FROM: f32 = 0.05;
const BOOST_FULL: f32 = 0.15;

/// A specular pixel with its light above the diffuse one scaled (linear light, clipped at white):
/// `s + (g_c - 1) max(s - d, 0)` per channel, `g_c` ramping from 1 to `k * tint_c` with the
/// pixel's highlight strength; in 8-bit sRGB units (not rounded). `lin` is `srgb_to_linear_table()`.
fn boosted(s: &[u8], d: &[u8], k: f32, tint: LightTint, lin: &[f32; 256]) -> [f32; 3] {
    let lum = (0.2126 * (s[0] as f32 - d[0] as f32) + 0.7152 * (s[1] as f32 - d[1] as f32) + 0.0722 * (s[2] as f32 - d[2] as f32)) / 255.0;
    let t = ((lum - BOOST_FROM) / (BOOST_FULL - BOOST_FROM)).clamp(0.0, 1.0);
    let ramp = t * t * (3.0 - 2.0 * t);
    std::array::from_fn(|c| {
        let g = 1.0 + (k * tint.0[c] - 1.0) * ramp;
        let (ls, ld) = (lin[s[c] as usize], lin[d[c] as usize]);
        if g == 1.0 || ls <= ld {
            s[c] as f32
        } else {
            linear_to_srgb255(ld + g * (ls - ld))
        }
    })
}

/// [`boosted`] over interleaved RGB frames (for tests and tools).
pub fn boost_specular(spec: &[u8], diff: &[u8], k: f32) -> Vec<f32> {
    tint_specular(spec, diff, k, LightTint::WHITE)
}

/// [`boosted`] with a light colour, over interleaved RGB frames (for tests and tools).
pub fn tint_specular(spec: &[u8], diff: &[u8], k: f32, tint: LightTint) -> Vec<f32> {
    let lin = srgb_to_linear_table();
    spec.chunks_exact(3)
        .zip(diff.chunks_exact(3))
        .flat_map(|(s, d)| boosted(s, d, k, tint, &lin))
        .collect()
}

/// How each window's sequence is drawn.
#[derive(Clone, Copy, Debug)]
pub enum Draw<'a> {
    /// Uniformly over all sequences.
    Uniform,
    /// A dataset first, each equally often, then a sequence of it uniformly (the ranges of
    /// [`Data::train_groups`]; empty ones are never drawn).
    Balanced(&'a [Range<usize>]),
}

impl Draw<'_> {
    /// The index of the next sequence among `n`.
    pub fn next(&self, rng: &mut Rng, n: usize) -> usize {
        match self {
            Draw::Uniform => rng.below(n),
            Draw::Balanced(groups) => {
                let nonempty: Vec<&Range<usize>> = groups.iter().filter(|g| !g.is_empty()).collect();
                let g = nonempty[rng.below(nonempty.len())];
                g.start + rng.below(g.len())
            }
        }
    }
}

/// `count` windows of `window` frames (window 1 and `temporal` false: a frame batch), each from a
/// sequence drawn uniformly.
pub fn sample(seqs: &[Sequence], rng: &mut Rng, count: usize, window: usize, temporal: bool, aug: Augment) -> Batch {
    sample_with(seqs, Draw::Uniform, rng, count, window, temporal, aug)
}

/// [`sample`] with the sequences drawn as `draw` says.
pub fn sample_with(seqs: &[Sequence], draw: Draw, rng: &mut Rng, count: usize, window: usize, temporal: bool, aug: Augment) -> Batch {
    let min_side = seqs.iter().map(|s| s.width.min(s.height)).min().unwrap();
    let crop = (aug.crop.min(min_side) / 4 * 4).max(4);
    let t = seqs.iter().map(|s| s.frames).min().unwrap().min(window).max(1);
    let n = crop * crop;
    let lin = srgb_to_linear_table();
    let mut specular = Vec::with_capacity(count * t * 3 * n);
    let mut diffuse = Vec::with_capacity(specular.capacity());
    for _ in 0..count {
        let s = &seqs[draw.next(rng, seqs.len())];
        let start = rng.below(s.frames - t + 1);
        let (x0, y0) = (rng.below(s.width - crop + 1), rng.below(s.height - crop + 1));
        let flip = aug.flip && rng.below(2) == 1;
        let (gain, tint) = if aug.jitter {
            (
                0.9 + 0.2 * rng.f32(),
                [0.95 + 0.1 * rng.f32(), 0.95 + 0.1 * rng.f32(), 0.95 + 0.1 * rng.f32()],
            )
        } else {
            (1.0, [1.0; 3])
        };
        let boost = if aug.specular_boost > 1.0 {
            1.0 + (aug.specular_boost - 1.0) * rng.f32()
        } else {
            1.0
        };
        let mut glints: Vec<Glint> = if aug.glints > 0.0 && rng.f32() < aug.glints {
            let n = 1 + rng.below(3);
            (0..n).map(|_| Glint::draw(rng, crop)).collect()
        } else {
            Vec::new()
        };
        let light = if aug.light_tint > 0.0 && rng.f32() < aug.light_tint {
            LightTint::draw(rng)
        } else {
            LightTint::WHITE
        };
        for g in &mut glints {
            g.light = std::array::from_fn(|c| g.light[c] * light.0[c]);
        }
        let recolour = light != LightTint::WHITE;
        let changed = boost > 1.0 || recolour || !glints.is_empty();
        for f in start..start + t {
            let base = f * s.width * s.height * 3;
            let px = |y: usize, x: usize| base + ((y0 + y) * s.width + x0 + x) * 3;
            // The boosted specular crop with its glints (unflipped), pixel by pixel.
            let crop_changed: Vec<[f32; 3]> = if changed {
                (0..crop * crop)
                    .map(|j| {
                        let i = px(j / crop, j % crop);
                        let v = if boost > 1.0 || recolour {
                            boosted(&s.specular[i..i + 3], &s.diffuse[i..i + 3], boost, light, &lin)
                        } else {
                            std::array::from_fn(|c| s.specular[i + c] as f32)
                        };
                        with_glints(v, &glints, (j % crop) as f32, (j / crop) as f32)
                    })
                    .collect()
            } else {
                Vec::new()
            };
            for (is_spec, dst) in [(true, &mut specular), (false, &mut diffuse)] {
                for (c, t) in tint.iter().enumerate() {
                    let k = gain * t / 255.0;
                    for y in 0..crop {
                        let row = base + ((y0 + y) * s.width + x0) * 3;
                        for x in 0..crop {
                            let xx = if flip { crop - 1 - x } else { x };
                            let i = row + xx * 3 + c;
                            let v = match (is_spec, changed) {
                                (false, _) => s.diffuse[i] as f32,
                                (true, false) => s.specular[i] as f32,
                                (true, true) => crop_changed[y * crop + xx][c],
                            };
                            dst.push(v * k);
                        }
                    }
                }
            }
        }
    }
    let shape = if temporal {
        vec![count as i64, t as i64, 3, crop as i64, crop as i64]
    } else {
        vec![(count * t) as i64, 3, crop as i64, crop as i64]
    };
    Batch { shape, specular, diffuse }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The specular gain: off at 1, only the highlights' light above the target is scaled (in
    /// linear light), ramped in (render noise and faint differences untouched), monotone in the
    /// gain, clipped at white, finite at the extremes.
    #[test]
    fn the_specular_boost_scales_only_the_light_above_the_target_and_clips_at_white() {
        // Pixels: a highlight, a tie, white over black, noise, darker than the target, the ramp.
        let spec: Vec<u8> = [[200; 3], [100; 3], [255; 3], [130; 3], [30; 3], [150; 3]].concat();
        let diff: Vec<u8> = [[100; 3], [100; 3], [0; 3], [128; 3], [60; 3], [125; 3]].concat();
        let as_f32 = |v: &[u8]| v.iter().map(|&x| x as f32).collect::<Vec<_>>();
        assert_eq!(boost_specular(&spec, &diff, 1.0), as_f32(&spec));
        let lin = srgb_to_linear_table();
        let mut last_ramp = 150.0;
        for k in [1.5f32, 2.0, 4.0, 16.0] {
            let b = boost_specular(&spec, &diff, k);
            assert!(b.iter().all(|v| v.is_finite() && (0.0..=255.0).contains(v)), "{b:?}");
            // A tie, noise, a darker pixel: unchanged.
            assert_eq!(&b[3..6], &as_f32(&spec[3..6])[..]);
            assert_eq!(&b[9..15], &as_f32(&spec[9..15])[..]);
            // 200 over 100 (a full highlight): linear 0.578 over 0.127, the excess times k, clipped.
            let want = (lin[200] + (k - 1.0) * (lin[200] - lin[100])).min(1.0);
            let got = spade_core::frame::srgb_to_linear(b[0] / 255.0);
            assert!((got - want).abs() < 1e-4, "k {k}: {got} vs {want}");
            // White stays white.
            assert_eq!(&b[6..9], &[255.0; 3]);
            // 150 over 125 (luminance 0.098, halfway up the ramp): brighter, less than the full
            // gain gives, and growing with k.
            let full = linear_to_srgb255(lin[150] + (k - 1.0) * (lin[150] - lin[125]));
            assert!(
                b[15] > last_ramp && (b[15] < full || full == 255.0),
                "k {k}: {} not in ({last_ramp}, {full})",
                b[15]
            );
            last_ramp = b[15];
        }
        assert_eq!(boost_specular(&[200; 3], &[100; 3], 16.0), vec![255.0; 3], "clipped at white");
    }

    /// A glint: weight 1 at its centre, symmetric about it, longer along its long axis, and nil
    /// far away; its light is added in linear light and clipped at white; black, white and the
    /// strongest peak stay finite and in range; a pixel out of its reach is returned untouched.
    #[test]
    fn a_glint_adds_light_in_linear_light_clipped_at_white() {
        let g = Glint {
            cx: 10.5,
            cy: 20.5,
            sigma_long: 4.0,
            sigma_short: 1.0,
            angle: 0.0,
            light: [0.5, 0.5, 0.5],
        };
        assert!((g.weight(10.0, 20.0) - 1.0).abs() < 1e-6);
        assert!((g.weight(13.0, 20.0) - g.weight(7.0, 20.0)).abs() < 1e-6);
        // Along the long axis (x at angle 0) it reaches further than across it.
        assert!(g.weight(14.0, 20.0) > 0.5 && g.weight(10.0, 24.0) < 1e-3);
        assert!(g.weight(60.0, 60.0) < 1e-12);
        // Turned a quarter: the long axis is y.
        let r = Glint {
            angle: std::f32::consts::FRAC_PI_2,
            ..g
        };
        assert!((r.weight(10.0, 24.0) - g.weight(14.0, 20.0)).abs() < 1e-5);
        // At the centre: linear 0.2159 (sRGB 128) + 0.5, back to sRGB.
        let v = with_glints([128.0, 0.0, 255.0], &[g], 10.0, 20.0);
        let want = 255.0 * spade_core::frame::linear_to_srgb(spade_core::frame::srgb_to_linear(128.0 / 255.0) + 0.5);
        assert!((v[0] - want).abs() < 1e-3, "{} vs {want}", v[0]);
        assert!((v[1] - 255.0 * spade_core::frame::linear_to_srgb(0.5)).abs() < 1e-3);
        assert_eq!(v[2], 255.0, "white stays white");
        let far = [17.25, 3.5, 250.0];
        assert_eq!(with_glints(far, &[g], 60.0, 60.0), far, "out of reach: untouched");
        // The strongest peak over a saturated red clips red and lifts green and blue.
        let hot = Glint { light: [3.0; 3], ..g };
        let red = with_glints([148.0, 35.0, 13.0], &[hot, hot], 10.0, 20.0);
        assert_eq!(red, [255.0; 3]);
        // Drawn glints: inside the crop, axes and peaks within their bounds.
        let mut rng = Rng::new(3);
        for _ in 0..500 {
            let g = Glint::draw(&mut rng, 64);
            assert!((0.0..=64.0).contains(&g.cx) && (0.0..=64.0).contains(&g.cy));
            assert!((1.0..=8.0 + 1e-4).contains(&g.sigma_long) && g.sigma_short >= 0.7 && g.sigma_short <= g.sigma_long.max(0.7));
            assert!(g.light.iter().all(|&l| (0.27..=3.0 + 1e-4).contains(&l)), "{g:?}");
            let v = with_glints([0.0; 3], &[g], g.cx, g.cy);
            assert!(v.iter().all(|v| v.is_finite() && (0.0..=255.0).contains(v)));
        }
    }

    /// One dataset of 1 sequence beside one of 9 (and an empty one): balanced, the small one is
    /// drawn about half the time and the empty one never; uniform, a tenth of the time.
    #[test]
    fn a_balanced_draw_takes_each_dataset_equally_often() {
        let groups = [0..1, 1..1, 1..10];
        for (draw, want) in [(Draw::Balanced(&groups), 0.5), (Draw::Uniform, 0.1)] {
            let mut rng = Rng::new(7);
            let n = 20_000;
            let draws: Vec<usize> = (0..n).map(|_| draw.next(&mut rng, 10)).collect();
            assert!(draws.iter().all(|&i| i < 10));
            let share = draws.iter().filter(|&&i| i == 0).count() as f64 / n as f64;
            assert!((share - want).abs() < 0.02, "{draw:?}: sequence 0 drawn {share}, want {want}");
        }
    }
}
