//! Why TV-L1 comes out short against the exact flow (docs/aligned.md: 12% on the clean targets,
//! 17% on the video): t -> t + 1 on the object where the exact flow is trusted, every 4th frame,
//! on the clean targets. For each flow, the end-point error, the least-squares scale against the
//! exact flow (1: unbiased in length) and the photometric residual |A - B(x + flow)| (grey, 0-1):
//! the exact flow, TV-L1 on the real pair, TV-L1 on a synthetic pair made from B and the exact
//! flow (A' = B(x + exact): the images agree with the exact flow by construction), and TV-L1
//! stretched by the inverse of its scale. If TV-L1 is unbiased on the synthetic pair and short on
//! the real one, what shortens it is in the images, not in the estimator. Usage:
//! `cargo run --release -p spade-core --example flow_bias -- DATA [SPLIT] [-] [SEQUENCES]`
use spade_core::align::{self, Field, Grey};
use spade_core::dataset::Manifest;
use spade_core::folder::ImageFolder;
use spade_core::tvl1::{self, TvL1Params};

mod common;

/// The scales of the exact flow the photometric line search tries.
const SCALES: [f32; 7] = [0.7, 0.8, 0.85, 0.9, 0.95, 1.0, 1.1];

#[derive(Default, Clone, Copy)]
struct Acc {
    epe: f64,
    dot: f64,
    resid: f64,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (root, split, _, max_seqs) = common::split_args("flow_bias")?;
    let m = Manifest::load(&root)?;
    let d = TvL1Params::default();
    let settings: Vec<(&str, TvL1Params)> = vec![
        ("default 5 x 30, lambda 0.15", d),
        ("lambda 0.5", TvL1Params { lambda: 0.5, ..d }),
        ("min side 32", TvL1Params { min_side: 32, ..d }),
        ("min side 64", TvL1Params { min_side: 64, ..d }),
        (
            "min side 64, lambda 0.3",
            TvL1Params {
                min_side: 64,
                lambda: 0.3,
                ..d
            },
        ),
    ];
    // Rows: exact, then per setting real and synthetic.
    let rows = 1 + 2 * settings.len();
    let mut acc = vec![Acc::default(); rows];
    let (mut n, mut ee) = (0usize, 0.0f64);
    let mut line_search = [0.0f64; SCALES.len()];
    // The default's [EPE sum, dot, |exact|^2, pixels] on textured and flat pixels.
    let mut tex = [[0.0f64; 4]; 2];
    for e in m.split(split).take(max_seqs) {
        let dir = root.join(&e.path);
        let df = ImageFolder::open(dir.join("diffuse"))?;
        let mk = ImageFolder::open(dir.join("mask"))?;
        let nf = df.len();
        let (xf, xb) = align::exact_steps(&dir, nf)?;
        let mut seq = [0.0f64; 4];
        let mut per_seq = vec![0.0f64; settings.len()];
        for t in (0..nf - 1).step_by(4) {
            let object: Vec<bool> = mk.read(t)?.data().chunks_exact(3).map(|p| p[0] > 0.5).collect();
            let (exact, trusted) = common::exact_on_object(&xf, &xb, t, t + 1, &object);
            let (a, b) = (Grey::luma(&df.read(t)?), Grey::luma(&df.read(t + 1)?));
            let synth = align::warp_grey(&b, &exact);
            let idx: Vec<usize> = (0..trusted.len()).filter(|&i| trusted[i]).collect();
            n += idx.len();
            ee += idx
                .iter()
                .map(|&i| (exact.u[i] * exact.u[i] + exact.v[i] * exact.v[i]) as f64)
                .sum::<f64>();
            let mut score = |row: usize, f: &Field, a: &Grey| {
                let wb = align::warp_grey(&b, f);
                for &i in &idx {
                    acc[row].epe += end_point(f, &exact, i);
                    acc[row].dot += (f.u[i] * exact.u[i] + f.v[i] * exact.v[i]) as f64;
                    acc[row].resid += (a.data[i] - wb.data[i]).abs() as f64;
                }
            };
            score(0, &exact, &a);
            // The photometric line search: the residual of the exact flow scaled by k, on both
            // frames blurred (box radius 2) so that the renders' grain weighs less.
            let (ab, bb) = (align::box_blur(&a, 2), align::box_blur(&b, 2));
            for (q, k) in SCALES.iter().enumerate() {
                let f = Field {
                    u: exact.u.iter().map(|v| v * k).collect(),
                    v: exact.v.iter().map(|v| v * k).collect(),
                    ..exact.clone()
                };
                let wb = align::warp_grey(&bb, &f);
                line_search[q] += idx.iter().map(|&i| (ab.data[i] - wb.data[i]).abs() as f64).sum::<f64>();
            }
            for (s, (_, p)) in settings.iter().enumerate() {
                let fr = tvl1::estimate(&a, &b, (None, None), None, p);
                score(1 + 2 * s, &fr, &a);
                per_seq[s] += idx.iter().map(|&i| end_point(&fr, &exact, i)).sum::<f64>();
                if s == 0 {
                    // The default's error by texture: the blurred target's gradient above or
                    // below 0.01 grey per pixel (flat: nothing for the data term to hold on to).
                    for &i in &idx {
                        let (x, y) = (i % ab.width, i / ab.width);
                        let gx = ab.data[y * ab.width + (x + 1).min(ab.width - 1)] - ab.data[y * ab.width + x.saturating_sub(1)];
                        let gy = ab.data[(y + 1).min(ab.height - 1) * ab.width + x] - ab.data[y.saturating_sub(1) * ab.width + x];
                        let k = usize::from((gx * gx + gy * gy).sqrt() / 2.0 < 0.01);
                        let d = end_point(&fr, &exact, i);
                        let dot = (fr.u[i] * exact.u[i] + fr.v[i] * exact.v[i]) as f64;
                        let e2 = (exact.u[i] * exact.u[i] + exact.v[i] * exact.v[i]) as f64;
                        for t in [&mut tex[k], &mut seq] {
                            t[0] += d;
                            t[1] += dot;
                            t[2] += e2;
                            t[3] += 1.0;
                        }
                    }
                }
                let fs = tvl1::estimate(&synth, &b, (None, None), None, p);
                score(2 + 2 * s, &fs, &synth);
            }
        }
        let each: Vec<String> = per_seq.iter().map(|v| format!("{:.3}", v / seq[3].max(1.0))).collect();
        eprintln!(
            "{} {}: default on the real pair EPE {:.3}, scale {:.3}; EPE per setting {}",
            e.id,
            e.scene.as_deref().unwrap_or("-"),
            seq[0] / seq[3].max(1.0),
            seq[1] / seq[2].max(1e-9),
            each.join(" ")
        );
    }
    let nn = n.max(1) as f64;
    println!("{n} object px, rms exact {:.2} px", (ee / nn).sqrt());
    println!("| flow on the targets, t -> t + 1 | EPE (px) | scale | residual (grey) |");
    println!("|---|---|---|---|");
    let line = |name: String, a: &Acc| {
        println!("| {name} | {:.3} | {:.3} | {:.4} |", a.epe / nn, a.dot / ee, a.resid / nn);
    };
    line("exact".into(), &acc[0]);
    for (s, (name, _)) in settings.iter().enumerate() {
        line(format!("TV-L1 {name}, real pair"), &acc[1 + 2 * s]);
        line(format!("TV-L1 {name}, synthetic pair (A = B(x + exact))"), &acc[2 + 2 * s]);
    }
    println!();
    println!("| default, real pair | share of pixels | EPE (px) | scale |");
    println!("|---|---|---|---|");
    for (k, name) in ["textured", "flat (gradient < 0.01)"].iter().enumerate() {
        let t = &tex[k];
        println!(
            "| {name} | {:.2} | {:.3} | {:.3} |",
            t[3] / nn,
            t[0] / t[3].max(1.0),
            t[1] / t[2].max(1e-9)
        );
    }
    println!();
    println!("| exact flow x k, both frames blurred (box r 2) | residual (grey) |");
    println!("|---|---|");
    for (q, k) in SCALES.iter().enumerate() {
        println!("| {k} | {:.5} |", line_search[q] / nn);
    }
    Ok(())
}

/// The end-point error of `f` against `g` at pixel `i`.
fn end_point(f: &Field, g: &Field, i: usize) -> f64 {
    let (du, dv) = (f.u[i] - g.u[i], f.v[i] - g.v[i]);
    ((du * du + dv * dv) as f64).sqrt()
}
