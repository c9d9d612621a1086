//! How much of `--flow tvl1-plane`'s error to far frames a gain on the chain takes away: the chain
//! t -> t + k cached by `spade-train fuse` (DATA/cache/CACHE/SEQ/flow-tvl1-plane-...-rR.bin)
//! against the dataset's exact flow, on the object where that is trusted and on its pixels
//! saturated in t's input, for the chain as is, the chain times fixed gains, and two oracles that
//! read the exact flow (the least-squares gain per pair and per sequence).
//! Usage: `cargo run --release -p spade-train --example chain_gain -- DATA SPLIT [CACHE] [RADIUS]`
use spade_core::dataset::{Manifest, Split};
use spade_core::folder::ImageFolder;
use spade_train::fuse::{exact_links, offsets, read_links};

const GAINS: [f32; 7] = [1.0, 1.05, 1.1, 1.15, 1.2, 1.3, 1.4];
const KS: [i64; 4] = [1, 2, 4, 8];

/// One pair over its scored pixels: (index into KS, chain u, chain v, exact u, exact v, saturated).
type Pair = (usize, Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>, Vec<bool>);

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    anyhow::ensure!(a.len() >= 3, "usage: chain_gain DATA SPLIT [CACHE] [RADIUS]");
    let root = std::path::PathBuf::from(&a[1]);
    let split: Split = a[2].parse()?;
    let cache = a.get(3).map_or("frame-mini", |s| s.as_str());
    let radius: usize = a.get(4).map_or(Ok(8), |s| s.parse())?;
    let m = Manifest::load(&root)?;
    let tag = spade_core::tvl1::TvL1Params::default().tag();
    let offs = offsets(radius);
    // Per k: sums over [object, saturated] of EPE per gain, the per-pair oracle; pair counts.
    let nk = KS.len();
    let mut sums = vec![[[0.0f64; GAINS.len() + 2]; 2]; nk];
    let mut counts = vec![[0usize; 2]; nk];
    let mut per_seq_gain = Vec::new();
    for e in m.split(split) {
        let dir = root.join(&e.path);
        let lp = root
            .join("cache")
            .join(cache)
            .join(&e.id)
            .join(format!("flow-tvl1-plane-{tag}-r{radius}.bin"));
        let (w, h) = (e.width, e.height);
        let n = w * h;
        let Ok(chain) = read_links(&lp, e.frames, offs.len(), n) else {
            eprintln!("{}: no cached chain, skipped", lp.display());
            continue;
        };
        let exact = exact_links(&dir, e.frames, radius)?;
        let mk = ImageFolder::open(dir.join("mask"))?;
        let sp = ImageFolder::open(dir.join("specular"))?;
        // The sequence's pairs, kept to fit its oracle gain: (k index, chain, exact, in, sat).
        let mut pairs: Vec<Pair> = Vec::new();
        for t in (0..e.frames).step_by(2) {
            let object: Vec<bool> = mk.read(t)?.data().chunks_exact(3).map(|p| p[0] > 0.5).collect();
            let sat = spade_core::motion::saturated(sp.read(t)?.data(), w, h);
            for (ki, &k) in KS.iter().enumerate() {
                if k as usize > radius {
                    continue;
                }
                let slot = offs.iter().position(|&o| o == k).unwrap();
                let (Some(c), Some(x)) = (&chain[t][slot], &exact[t][slot]) else {
                    continue;
                };
                let idx: Vec<usize> = (0..n).filter(|&i| x.valid[i] && object[i]).collect();
                if idx.len() < 100 {
                    continue;
                }
                let cu: Vec<f32> = idx.iter().map(|&i| c.u[i].to_f32()).collect();
                let cv: Vec<f32> = idx.iter().map(|&i| c.v[i].to_f32()).collect();
                let xu: Vec<f32> = idx.iter().map(|&i| x.u[i].to_f32()).collect();
                let xv: Vec<f32> = idx.iter().map(|&i| x.v[i].to_f32()).collect();
                let s: Vec<bool> = idx.iter().map(|&i| sat[i]).collect();
                pairs.push((ki, cu, cv, xu, xv, s));
            }
        }
        let epe = |g: f32, p: &Pair, sat_only: bool| -> Option<f64> {
            let (mut s, mut c) = (0.0f64, 0usize);
            for i in 0..p.1.len() {
                if sat_only && !p.5[i] {
                    continue;
                }
                s += ((g * p.1[i] - p.3[i]).powi(2) + (g * p.2[i] - p.4[i]).powi(2)).sqrt() as f64;
                c += 1;
            }
            (c >= 16).then(|| s / c as f64)
        };
        let ls = |ps: &[&Pair]| -> f32 {
            let (mut fe, mut ff) = (0.0f64, 0.0f64);
            for p in ps {
                for i in 0..p.1.len() {
                    fe += (p.1[i] * p.3[i] + p.2[i] * p.4[i]) as f64;
                    ff += (p.1[i] * p.1[i] + p.2[i] * p.2[i]) as f64;
                }
            }
            if ff > 0.0 { (fe / ff) as f32 } else { 1.0 }
        };
        let all: Vec<_> = pairs.iter().collect();
        let g_seq = ls(&all);
        // The chain's mean EPE at the farthest k on the object and on its saturated pixels.
        let far = KS.iter().rposition(|&k| k as usize <= radius).unwrap_or(0);
        let mean = |sat_only: bool| {
            let v: Vec<f64> = pairs.iter().filter(|p| p.0 == far).filter_map(|p| epe(1.0, p, sat_only)).collect();
            (v.iter().sum::<f64>() / v.len().max(1) as f64, v.len())
        };
        per_seq_gain.push((e.id.clone(), e.scene.clone().unwrap_or_default(), g_seq, mean(false), mean(true)));
        for p in &pairs {
            let g_pair = ls(&[p]);
            for (si, sat_only) in [false, true].into_iter().enumerate() {
                let Some(base) = epe(1.0, p, sat_only) else { continue };
                let _ = base;
                for (gi, &g) in GAINS.iter().enumerate() {
                    sums[p.0][si][gi] += epe(g, p, sat_only).unwrap();
                }
                sums[p.0][si][GAINS.len()] += epe(g_pair, p, sat_only).unwrap();
                sums[p.0][si][GAINS.len() + 1] += epe(g_seq, p, sat_only).unwrap();
                counts[p.0][si] += 1;
            }
        }
    }
    println!(
        "| t -> t + k | set | pairs | {} | oracle gain per pair | oracle gain per sequence |",
        GAINS.map(|g| format!("x {g}")).join(" | ")
    );
    println!("|---|---|---|{}---|---|", "---|".repeat(GAINS.len()));
    for (ki, k) in KS.iter().enumerate() {
        for (si, set) in ["object", "saturated"].iter().enumerate() {
            let c = counts[ki][si].max(1) as f64;
            let cells: Vec<String> = sums[ki][si].iter().map(|s| format!("{:.2}", s / c)).collect();
            println!("| {k} | {set} | {} | {} |", counts[ki][si], cells.join(" | "));
        }
    }
    println!();
    for (id, scene, g, (eo, no), (es, ns)) in &per_seq_gain {
        println!(
            "{id} {scene}: least-squares gain {g:.3}; at t + {}: EPE {eo:.2} px on the object ({no} pairs), {es:.2} on its saturated pixels ({ns})",
            KS.iter().rev().find(|&&k| k as usize <= radius).unwrap()
        );
    }
    Ok(())
}
