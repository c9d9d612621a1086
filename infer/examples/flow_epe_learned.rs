//! End-point error and speed of the aligned model's flow estimators against a SPADE dataset's
//! exact flow, on a split's frame pairs t -> t + d (d = 1 and 2, the neighbours of a window of
//! 5), through the product's code: Lucas-Kanade on the input frames (`align::initial_flow`), the
//! same refined by the learned network (`aligned::learned_flow`, ONNX Runtime, one thread), and
//! zero flow. Scored where the exact flow is trusted (`align::exact_valid`: Blender wrote a vector,
//! forward-backward consistent), overall and on pixels saturated in the input (every channel at
//! 250/255 or above). Usage:
//! `cargo run --release -p spade-infer --example flow_epe_learned -- DATA FLOW.onnx [SPLIT] [SEQUENCES]`
use spade_core::align::{self, Field};
use spade_core::dataset::{Manifest, Split};
use spade_core::folder::ImageFolder;
use std::time::Instant;

#[derive(Default, Clone)]
struct Acc {
    /// Sum of per-pair mean EPE over trusted pixels, pairs counted.
    all: f64,
    n: usize,
    /// Per-pixel EPE summed over saturated trusted pixels, and their count.
    sat: f64,
    nsat: usize,
    /// Pixels off by more than 1 px and 3 px (fractions summed per pair).
    over1: f64,
    over3: f64,
    ms: f64,
}

impl Acc {
    fn add(&mut self, f: &Field, exact: &Field, mask: &[bool], sat: &[bool]) {
        let (mut sum, mut n, mut o1, mut o3) = (0.0f64, 0usize, 0usize, 0usize);
        for i in 0..mask.len() {
            if !mask[i] {
                continue;
            }
            let (du, dv) = (f.u[i] - exact.u[i], f.v[i] - exact.v[i]);
            let e = ((du * du + dv * dv) as f64).sqrt();
            sum += e;
            n += 1;
            o1 += (e > 1.0) as usize;
            o3 += (e > 3.0) as usize;
            if sat[i] {
                self.sat += e;
                self.nsat += 1;
            }
        }
        if n > 0 {
            self.all += sum / n as f64;
            self.over1 += o1 as f64 / n as f64;
            self.over3 += o3 as f64 / n as f64;
            self.n += 1;
        }
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        eprintln!("usage: flow_epe_learned DATA FLOW.onnx [SPLIT] [SEQUENCES]");
        std::process::exit(2);
    }
    let root = std::path::PathBuf::from(&args[1]);
    let bytes = std::fs::read(&args[2])?;
    let split: Split = args.get(3).map_or(Ok(Split::Test), |s| s.parse())?;
    let limit: usize = args.get(4).map_or(usize::MAX, |s| s.parse().unwrap());
    let mut model = spade_infer::model::OnnxModel::from_bytes(&bytes, &args[2], 1)?;
    let m = Manifest::load(&root)?;
    let names = ["Lucas-Kanade on the input", "Lucas-Kanade + learned refinement", "zero flow"];
    let mut acc: Vec<Vec<Acc>> = vec![vec![Acc::default(); 3]; 2];
    let (mut sat_px, mut px) = (0usize, 0usize);
    for e in m.split(split).take(limit) {
        let dir = root.join(&e.path);
        let sp = ImageFolder::open(dir.join("specular"))?;
        let n = sp.len();
        let (fwd, bwd) = align::exact_steps(&dir, n)?;
        let frames: Vec<spade_core::Frame> = (0..n).map(|t| sp.read(t)).collect::<Result<_, _>>()?;
        for t in 0..n {
            for d in 1..=2usize {
                let j = t + d;
                if j >= n {
                    continue;
                }
                let exact = align::chain(&fwd, &bwd, t, j);
                let back = align::chain(&fwd, &bwd, j, t);
                let mask = align::exact_valid(&exact, &back, &fwd[t], &bwd[t]);
                let sat: Vec<bool> = frames[t]
                    .data()
                    .chunks_exact(3)
                    .zip(&mask)
                    .map(|(p, m)| *m && p.iter().all(|&c| c >= 250.0 / 255.0))
                    .collect();
                if d == 1 {
                    sat_px += sat.iter().filter(|&&s| s).count();
                    px += mask.iter().filter(|&&s| s).count();
                }
                let a = &mut acc[d - 1];
                let t0 = Instant::now();
                let lk = align::initial_flow(&frames[t], &frames[j]);
                a[0].ms += t0.elapsed().as_secs_f64() * 1e3;
                a[0].add(&lk, &exact, &mask, &sat);
                let t1 = Instant::now();
                let learned = spade_infer::aligned::learned_flow(&mut model, &frames[t], &frames[j])?;
                a[1].ms += t1.elapsed().as_secs_f64() * 1e3;
                a[1].add(&learned, &exact, &mask, &sat);
                a[2].add(&Field::zeros(exact.width, exact.height), &exact, &mask, &sat);
            }
        }
    }
    println!(
        "split {split:?}, {} ({} trusted pixels of pairs t -> t+1, {:.2}% saturated in the input)",
        root.display(),
        px,
        100.0 * sat_px as f64 / px.max(1) as f64
    );
    println!();
    println!("| pairs | flow | EPE (px) | EPE on saturated input pixels (px) | > 1 px | > 3 px | ms per flow (incl. Lucas-Kanade) |");
    println!("|---|---|---|---|---|---|---|");
    for (d, row) in acc.iter().enumerate() {
        for (k, a) in row.iter().enumerate() {
            let ms = if k < 2 {
                format!("{:.1}", a.ms / a.n.max(1) as f64)
            } else {
                "-".into()
            };
            println!(
                "| t -> t+{} ({} pairs) | {} | {:.3} | {:.3} | {:.1}% | {:.1}% | {ms} |",
                d + 1,
                a.n,
                names[k],
                a.all / a.n.max(1) as f64,
                a.sat / a.nsat.max(1) as f64,
                100.0 * a.over1 / a.n.max(1) as f64,
                100.0 * a.over3 / a.n.max(1) as f64,
            );
        }
    }
    Ok(())
}
