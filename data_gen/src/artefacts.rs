//! Camera artefacts on the input (SPADE-2): motion blur along the exact flow, slight defocus,
//! sensor noise and an H.264 round trip. Only the input (specular) frames get them; the target,
//! masks and flow stay clean. Every choice is in the plan ([`ArtefactPlan`]), so meta.json says
//! exactly what was applied, and `--artefacts off` renders without.

use serde::{Deserialize, Serialize};
use spade_core::Frame;
use spade_core::flow::Flow;
use spade_core::rng::Rng;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArtefactPlan {
    /// Shutter as a fraction of the frame interval: the blur follows the exact flow for that
    /// share of the way to the neighbouring frames (half each side). None: no motion blur.
    pub motion_blur_shutter: Option<f64>,
    /// Gaussian defocus, standard deviation in pixels at this resolution. None: sharp.
    pub defocus_sigma_px: Option<f64>,
    /// Sensor noise on display values: standard deviation sqrt(read^2 + shot * v), in 8-bit levels
    /// for `read`, levels^2 per level for `shot`.
    pub noise_read: f64,
    pub noise_shot: f64,
    /// x264 constant rate factor of the round trip (4:2:0). None: no compression.
    pub h264_crf: Option<u32>,
    /// Seed of the noise.
    pub seed: u64,
}

impl ArtefactPlan {
    /// The SPADE-2 mix: noise always, each other artefact in a share of the sequences.
    pub fn random(rng: &mut Rng) -> ArtefactPlan {
        ArtefactPlan {
            motion_blur_shutter: (rng.f64() < 0.35).then(|| rng.range(0.25, 0.6)),
            defocus_sigma_px: (rng.f64() < 0.3).then(|| rng.range(0.35, 0.9)),
            noise_read: rng.range(0.5, 2.5),
            noise_shot: rng.range(0.0, 0.08),
            h264_crf: (rng.f64() < 0.6).then(|| 18 + rng.below(13) as u32),
            seed: rng.next_u64(),
        }
    }
}

fn bilinear(f: &Frame, x: f32, y: f32) -> [f32; 3] {
    let (w, h) = f.dims();
    let x = x.clamp(0.0, (w - 1) as f32);
    let y = y.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let (a, b, c, d) = (f.pixel(x0, y0), f.pixel(x1, y0), f.pixel(x0, y1), f.pixel(x1, y1));
    std::array::from_fn(|i| (a[i] * (1.0 - fx) + b[i] * fx) * (1.0 - fy) + (c[i] * (1.0 - fx) + d[i] * fx) * fy)
}

/// Blur each pixel along its own motion: the mean of 9 samples from -shutter/2 to +shutter/2
/// of the way along its backward and forward flow (the frame's own content, so an object's edge
/// smears over the background as a real exposure would, to first order).
pub fn motion_blur(f: &Frame, flow: &Flow, shutter: f64) -> Frame {
    let (w, h) = f.dims();
    let mut out = Frame::new(w, h);
    const N: usize = 9;
    for y in 0..h {
        for x in 0..w {
            let d = flow.at(x, y);
            let mut acc = [0.0f32; 3];
            for s in 0..N {
                // s in [-1, 1]: negative follows the backward flow, positive the forward flow.
                let t = (s as f32 / (N - 1) as f32) * 2.0 - 1.0;
                let k = (shutter as f32) * 0.5 * t.abs();
                let (u, v) = if t < 0.0 { (d[0], d[1]) } else { (d[2], d[3]) };
                let p = bilinear(f, x as f32 + u * k, y as f32 + v * k);
                for c in 0..3 {
                    acc[c] += p[c] / N as f32;
                }
            }
            out.set_pixel(x, y, acc);
        }
    }
    out
}

/// Separable Gaussian blur, edges clamped.
pub fn gaussian_blur(f: &Frame, sigma: f64) -> Frame {
    let r = (3.0 * sigma).ceil().max(1.0) as isize;
    let k: Vec<f32> = (-r..=r).map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32).collect();
    let sum: f32 = k.iter().sum();
    let k: Vec<f32> = k.iter().map(|v| v / sum).collect();
    let (w, h) = f.dims();
    let pass = |src: &Frame, horizontal: bool| {
        let mut out = Frame::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let mut acc = [0.0f32; 3];
                for (j, kv) in k.iter().enumerate() {
                    let o = j as isize - r;
                    let (sx, sy) = if horizontal {
                        ((x as isize + o).clamp(0, w as isize - 1) as usize, y)
                    } else {
                        (x, (y as isize + o).clamp(0, h as isize - 1) as usize)
                    };
                    let p = src.pixel(sx, sy);
                    for c in 0..3 {
                        acc[c] += kv * p[c];
                    }
                }
                out.set_pixel(x, y, acc);
            }
        }
        out
    };
    pass(&pass(f, true), false)
}

/// Standard normal by Box-Muller.
fn normal(rng: &mut Rng) -> f64 {
    let u1 = rng.f64().max(1e-12);
    let u2 = rng.f64();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// Signal-dependent Gaussian noise on display values in [0, 1], clipped back into [0, 1].
pub fn add_noise(f: &Frame, read: f64, shot: f64, rng: &mut Rng) -> Frame {
    let mut out = f.clone();
    for v in out.data_mut() {
        let level = *v as f64 * 255.0;
        let sd = (read * read + shot * level).sqrt();
        *v = ((level + sd * normal(rng)) / 255.0).clamp(0.0, 1.0) as f32;
    }
    out
}

/// Encode the frames with x264 at `crf` and decode them again (a temporary file in `work`).
pub fn h264_round_trip(frames: &[Frame], crf: u32, fps: u32, work: &std::path::Path) -> spade_core::Result<Vec<Frame>> {
    use spade_core::video::{Rational, VideoCodec, VideoReader, VideoWriter, VideoWriterOptions};
    let (w, h) = frames[0].dims();
    let path = work.join("h264-round-trip.mp4");
    let opts = VideoWriterOptions {
        fps: Rational::new(fps.max(1), 1),
        codec: VideoCodec::H264 {
            crf: crf.min(51) as u8,
            preset: spade_core::video::X264Preset::Medium,
        },
        audio_from: None,
    };
    let mut wr = VideoWriter::create(&path, w, h, &opts)?;
    for f in frames {
        wr.write(f)?;
    }
    wr.finish()?;
    let out: spade_core::Result<Vec<Frame>> = VideoReader::open(&path)?.collect();
    let _ = std::fs::remove_file(&path);
    let out = out?;
    if out.len() != frames.len() {
        return Err(spade_core::Error::format(
            &path,
            format!("the H.264 round trip gave {} frames for {}", out.len(), frames.len()),
        ));
    }
    Ok(out)
}

/// Apply the plan to the input frames, in the order a camera does: motion blur and defocus in the
/// optics, then sensor noise, then compression.
pub fn apply(
    plan: &ArtefactPlan,
    frames: &[Frame],
    flows: Option<&[Flow]>,
    fps: u32,
    work: &std::path::Path,
) -> spade_core::Result<Vec<Frame>> {
    let mut rng = Rng::new(plan.seed);
    let mut out: Vec<Frame> = frames
        .iter()
        .enumerate()
        .map(|(t, f)| {
            let mut g = match (plan.motion_blur_shutter, flows) {
                (Some(s), Some(fl)) => motion_blur(f, &fl[t], s),
                _ => f.clone(),
            };
            if let Some(s) = plan.defocus_sigma_px {
                g = gaussian_blur(&g, s);
            }
            add_noise(&g, plan.noise_read, plan.noise_shot, &mut rng)
        })
        .collect();
    if let Some(crf) = plan.h264_crf {
        out = h264_round_trip(&out, crf, fps, work)?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(w: usize, h: usize) -> Frame {
        let mut f = Frame::new(w, h);
        for y in 0..h {
            for x in 0..w {
                f.set_pixel(x, y, [x as f32 / w as f32, y as f32 / h as f32, 0.5]);
            }
        }
        f
    }

    #[test]
    fn motion_blur_is_the_identity_without_motion_and_smears_along_it() {
        let f = ramp(16, 8);
        let still = motion_blur(&f, &Flow::zeros(16, 8), 0.5);
        assert!(still.data().iter().zip(f.data()).all(|(a, b)| (a - b).abs() < 1e-6));
        // A single bright column moving 4 px/frame horizontally spreads over about 2 px (shutter 0.5).
        let mut g = Frame::new(16, 8);
        for y in 0..8 {
            g.set_pixel(8, y, [1.0; 3]);
        }
        let mut fl = Flow::zeros(16, 8);
        for d in &mut fl.data {
            *d = [-4.0, 0.0, 4.0, 0.0];
        }
        let b = motion_blur(&g, &fl, 0.5);
        let row: Vec<f32> = (0..16).map(|x| b.pixel(x, 4)[0]).collect();
        assert!(row[8] < 1.0 && row[8] > 0.0 && row[7] > 0.0 && row[9] > 0.0, "{row:?}");
        assert_eq!(row[3], 0.0, "nothing beyond the shutter's reach");
        assert_eq!(b.pixel(8, 4)[1], b.pixel(8, 2)[1], "rows alike: the blur is horizontal");
    }

    #[test]
    fn gaussian_blur_keeps_constants_and_the_mean() {
        let c = Frame::filled(9, 7, [0.3, 0.6, 0.9]);
        assert!(
            gaussian_blur(&c, 0.8)
                .data()
                .iter()
                .zip(c.data())
                .all(|(a, b)| (a - b).abs() < 1e-6)
        );
        let mut d = Frame::new(21, 21);
        d.set_pixel(10, 10, [1.0; 3]);
        let b = gaussian_blur(&d, 0.7);
        let sum: f32 = b.data().iter().step_by(3).sum();
        assert!((sum - 1.0).abs() < 1e-5 && b.pixel(10, 10)[0] < 0.5);
    }

    #[test]
    fn noise_has_the_planned_strength_stays_in_range_and_is_seeded() {
        let f = Frame::filled(64, 64, [0.5; 3]);
        let n = add_noise(&f, 2.0, 0.0, &mut Rng::new(3));
        let sd = (n.data().iter().map(|v| ((v - 0.5) as f64 * 255.0).powi(2)).sum::<f64>() / n.data().len() as f64).sqrt();
        assert!((sd - 2.0).abs() < 0.15, "sd {sd}");
        assert_eq!(n, add_noise(&f, 2.0, 0.0, &mut Rng::new(3)));
        let white = add_noise(&Frame::filled(8, 8, [1.0; 3]), 50.0, 1.0, &mut Rng::new(1));
        assert!(white.data().iter().all(|v| (0.0..=1.0).contains(v)));
    }
}
