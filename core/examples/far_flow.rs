//! Flow to far neighbours, chained against direct: the end-point error of the flow from frame t to
//! t + k (k = 1, 2, 4, 8), TV-L1 on the frame model's estimates (`spade_core::tvl1`, its default
//! settings) either chained through single steps (`align::chain_by`, what `--flow tvl1` does) or
//! estimated directly between t and t + k, against the dataset's exact flow chained the same way,
//! where that is trusted (`align::exact_valid`) and on the object (its index mask), over all those pixels and over those saturated
//! in t's input. Needs the frame model's cache (scripts/aligned_cache.sh). Usage:
//! `cargo run --release -p spade-core --example far_flow -- DATA [SPLIT] [CACHE] [SEQUENCES]`
use spade_core::align::{self, Field, Grey};
use spade_core::dataset::Manifest;
use spade_core::folder::ImageFolder;
use spade_core::tvl1::{self, TvL1Params};

mod common;

const OFFSETS: [usize; 4] = [1, 2, 4, 8];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (root, split, cache, max_seqs) = common::split_args("far_flow")?;
    let cache = cache.as_str();
    let m = Manifest::load(&root)?;
    let tp = TvL1Params::default();
    // Per offset: [chained, direct] summed EPE and counts, over trusted and saturated pixels.
    let mut all = [[0.0f64; 2]; OFFSETS.len()];
    let mut sat = [[0.0f64; 2]; OFFSETS.len()];
    let (mut n_all, mut n_sat) = ([0usize; OFFSETS.len()], [0usize; OFFSETS.len()]);
    // Per offset: sum of chained . exact, exact . exact (the least-squares scale of the estimate
    // against the truth: 1 when unbiased in length).
    let mut dot = [[0.0f64; 2]; OFFSETS.len()];
    let sequences = common::cached_sequences(&m, &root, split, cache, max_seqs);
    let seqs = sequences.len();
    for (e, dir, cdir) in sequences {
        let sp = ImageFolder::open(dir.join("specular"))?;
        let mk = ImageFolder::open(dir.join("mask"))?;
        let es = ImageFolder::open(cdir.join("estimate"))?;
        let hl = ImageFolder::open(cdir.join("highlight"))?;
        let nf = sp.len();
        let (xf, xb) = align::exact_steps(&dir, nf)?;
        let grey: Vec<Grey> = (0..nf).map(|t| es.read(t).map(|f| Grey::luma(&f))).collect::<Result<_, _>>()?;
        let (_, conf) = common::maps_and_confidence(&hl, nf)?;
        let est = |a: usize, b: usize| tvl1::estimate(&grey[a], &grey[b], (Some(&conf[a]), Some(&conf[b])), None, &tp);
        let steps: Vec<Field> = (0..nf - 1).map(|t| est(t, t + 1)).collect();
        let mut sequence = [[0.0f64; 2]; OFFSETS.len()];
        for t in (0..nf).step_by(4) {
            let input = sp.read(t)?;
            let object: Vec<bool> = mk.read(t)?.data().chunks_exact(3).map(|p| p[0] > 0.5).collect();
            let saturated = common::saturated(&input);
            for (o, &k) in OFFSETS.iter().enumerate() {
                let j = t + k;
                if j >= nf {
                    continue;
                }
                let (exact, trusted) = common::exact_on_object(&xf, &xb, t, j, &object);
                let chained = align::chain_by(t, j, |a, _| &steps[a]);
                let direct = if k == 1 { steps[t].clone() } else { est(t, j) };
                for i in (0..trusted.len()).filter(|&i| trusted[i]) {
                    dot[o][0] += (chained.u[i] * exact.u[i] + chained.v[i] * exact.v[i]) as f64;
                    dot[o][1] += (exact.u[i] * exact.u[i] + exact.v[i] * exact.v[i]) as f64;
                }
                for (f, field) in [&chained, &direct].into_iter().enumerate() {
                    for i in (0..trusted.len()).filter(|&i| trusted[i]) {
                        let d = (((field.u[i] - exact.u[i]).powi(2) + (field.v[i] - exact.v[i]).powi(2)) as f64).sqrt();
                        all[o][f] += d;
                        sequence[o][f] += d;
                        if saturated[i] {
                            sat[o][f] += d;
                        }
                    }
                }
                n_all[o] += trusted.iter().filter(|&&b| b).count();
                n_sat[o] += (0..trusted.len()).filter(|&i| trusted[i] && saturated[i]).count();
            }
        }
        eprintln!(
            "{} {}: sums chained / direct per offset {:?}",
            e.id,
            e.scene.as_deref().unwrap_or("-"),
            sequence.iter().map(|s| format!("{:.0}/{:.0}", s[0], s[1])).collect::<Vec<_>>()
        );
    }
    println!("{seqs} sequences, every 4th frame as t; TV-L1 {tp:?}");
    println!("| t -> t + k | chained, trusted px | direct, trusted px | chained, saturated px | direct, saturated px |");
    println!("|---|---|---|---|---|");
    for (o, k) in OFFSETS.iter().enumerate() {
        let (na, ns) = (n_all[o].max(1) as f64, n_sat[o].max(1) as f64);
        println!(
            "| {k} | {:.3} | {:.3} | {:.3} | {:.3} |",
            all[o][0] / na,
            all[o][1] / na,
            sat[o][0] / ns,
            sat[o][1] / ns
        );
    }
    println!("saturated trusted pixels per offset: {n_sat:?}");
    println!(
        "mean |exact| per offset (px, rms): {:?}; least-squares scale of the chained flow against it: {:?}",
        (0..OFFSETS.len())
            .map(|o| format!("{:.2}", (dot[o][1] / n_all[o].max(1) as f64).sqrt()))
            .collect::<Vec<_>>(),
        (0..OFFSETS.len())
            .map(|o| format!("{:.3}", dot[o][0] / dot[o][1].max(1e-9)))
            .collect::<Vec<_>>()
    );
    Ok(())
}
