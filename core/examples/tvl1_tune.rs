//! TV-L1's inputs and settings against the exact flow, t -> t + 1 on the object (where the exact
//! flow is trusted, every 4th frame): end-point error and the least-squares scale of the estimate
//! against the truth (1 when unbiased in length), TV-L1 run on the clean targets, on the frame
//! model's estimates and on the inputs, each with and without the confidence 1 - highlight map,
//! at the default settings and with a wider pre-blur. Needs the frame model's cache
//! (scripts/aligned_cache.sh). Usage:
//! `cargo run --release -p spade-core --example tvl1_tune -- DATA [SPLIT] [CACHE] [SEQUENCES]`
use spade_core::align::{self, Grey};
use spade_core::dataset::Manifest;
use spade_core::folder::ImageFolder;
use spade_core::tvl1::{self, TvL1Params};

mod common;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (root, split, cache, max_seqs) = common::split_args("tvl1_tune")?;
    let cache = cache.as_str();
    let m = Manifest::load(&root)?;
    let d = TvL1Params::default();
    let settings: Vec<(&str, TvL1Params)> = vec![("default", d), ("smooth 2", TvL1Params { smooth: 2, ..d })];
    // Per setting, per source [targets, estimates with confidence, inputs with confidence, inputs,
    // estimates]: summed EPE and dot with the exact flow.
    let mut acc = vec![[0.0f64; 10]; settings.len()];
    let (mut n, mut ee) = (0usize, 0.0f64);
    for (e, dir, cdir) in common::cached_sequences(&m, &root, split, cache, max_seqs) {
        let sp = ImageFolder::open(dir.join("specular"))?;
        let df = ImageFolder::open(dir.join("diffuse"))?;
        let mk = ImageFolder::open(dir.join("mask"))?;
        let es = ImageFolder::open(cdir.join("estimate"))?;
        let hl = ImageFolder::open(cdir.join("highlight"))?;
        let nf = sp.len();
        let (xf, xb) = align::exact_steps(&dir, nf)?;
        let (_, conf) = common::maps_and_confidence(&hl, nf)?;
        let mut seq = vec![0.0f64; settings.len()];
        let mut ns = 0usize;
        for t in (0..nf - 1).step_by(4) {
            let object: Vec<bool> = mk.read(t)?.data().chunks_exact(3).map(|p| p[0] > 0.5).collect();
            let (exact, trusted) = common::exact_on_object(&xf, &xb, t, t + 1, &object);
            let exact = &exact;
            let tg = [Grey::luma(&df.read(t)?), Grey::luma(&df.read(t + 1)?)];
            let eg = [Grey::luma(&es.read(t)?), Grey::luma(&es.read(t + 1)?)];
            let ig = [Grey::luma(&sp.read(t)?), Grey::luma(&sp.read(t + 1)?)];
            let idx: Vec<usize> = (0..trusted.len()).filter(|&i| trusted[i]).collect();
            n += idx.len();
            ns += idx.len();
            ee += idx
                .iter()
                .map(|&i| (exact.u[i] * exact.u[i] + exact.v[i] * exact.v[i]) as f64)
                .sum::<f64>();
            for (s, (_, p)) in settings.iter().enumerate() {
                let ft = tvl1::estimate(&tg[0], &tg[1], (None, None), None, p);
                let fe = tvl1::estimate(&eg[0], &eg[1], (Some(&conf[t]), Some(&conf[t + 1])), None, p);
                let fi = tvl1::estimate(&ig[0], &ig[1], (Some(&conf[t]), Some(&conf[t + 1])), None, p);
                let fin = tvl1::estimate(&ig[0], &ig[1], (None, None), None, p);
                let fen = tvl1::estimate(&eg[0], &eg[1], (None, None), None, p);
                for (k, f) in [&ft, &fe, &fi, &fin, &fen].into_iter().enumerate() {
                    for &i in &idx {
                        let (du, dv) = (f.u[i] - exact.u[i], f.v[i] - exact.v[i]);
                        acc[s][2 * k] += ((du * du + dv * dv) as f64).sqrt();
                        acc[s][2 * k + 1] += (f.u[i] * exact.u[i] + f.v[i] * exact.v[i]) as f64;
                    }
                }
                if s == 0 {
                    seq[0] += idx
                        .iter()
                        .map(|&i| (((ft.u[i] - exact.u[i]).powi(2) + (ft.v[i] - exact.v[i]).powi(2)) as f64).sqrt())
                        .sum::<f64>();
                }
            }
        }
        eprintln!(
            "{} {}: default EPE on targets {:.3}",
            e.id,
            e.scene.as_deref().unwrap_or("-"),
            seq[0] / ns.max(1) as f64
        );
    }
    let nn = n.max(1) as f64;
    println!("{} object px, rms exact {:.2}", n, (ee / nn).sqrt());
    println!("EPE / least-squares scale against the exact flow");
    println!("| setting | targets | estimates, confidence | inputs, confidence | inputs | estimates |");
    println!("|---|---|---|---|---|---|");
    for (s, (name, _)) in settings.iter().enumerate() {
        let c: Vec<String> = (0..5)
            .map(|k| format!("{:.3} / {:.3}", acc[s][2 * k] / nn, acc[s][2 * k + 1] / ee))
            .collect();
        println!("| {name} | {} |", c.join(" | "));
    }
    Ok(())
}
