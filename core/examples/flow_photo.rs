//! Is the dataset's exact flow consistent with its own pictures? On frame pairs t -> t+1 (every
//! 5th t) of the first 4 sequences of a split, over pixels where the exact flow is trusted
//! (`align::exact_valid`): the mean absolute luma difference between the glare-free (diffuse)
//! frame t and frame t+1 warped back by a flow, for the exact flow, variants of it that a sign,
//! an axis or a scale convention would give, Lucas-Kanade on the diffuse frames and on the
//! input, and zero. A flow that matches the pictures gives the smallest difference. Usage:
//! `cargo run --release -p spade-core --example flow_photo -- DATA [SPLIT]`
use spade_core::align::{self, Field, Grey};
use spade_core::dataset::{Manifest, Split};
use spade_core::folder::ImageFolder;
// Per-pixel arithmetic over parallel planes reads clearest indexed.
#[allow(clippy::needless_range_loop)]
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let Some(root) = args.get(1).map(std::path::PathBuf::from) else {
        eprintln!("usage: flow_photo DATA [SPLIT]");
        std::process::exit(2);
    };
    let split: Split = args.get(2).map_or(Ok(Split::Val), |s| s.parse())?;
    let m = Manifest::load(&root)?;
    let names = [
        "exact",
        "exact, v negated",
        "exact, u negated",
        "exact x 0.5",
        "exact x 2",
        "exact + (0.5, 0.5)",
        "LK on diffuse",
        "LK on input",
        "zero",
    ];
    let mut sum = vec![0.0f64; names.len()];
    let mut epe = vec![0.0f64; names.len()];
    let mut n = 0usize;
    for e in m.split(split).take(4) {
        let dir = root.join(&e.path);
        let sp = ImageFolder::open(dir.join("specular"))?;
        let df = ImageFolder::open(dir.join("diffuse"))?;
        let nf = sp.len();
        let (fwd, bwd) = align::exact_steps(&dir, nf)?;
        for t in (0..nf - 1).step_by(5) {
            let j = t + 1;
            let ex = align::chain(&fwd, &bwd, t, j);
            let back = align::chain(&fwd, &bwd, j, t);
            let mask = align::exact_valid(&ex, &back, &fwd[t], &bwd[t]);
            let (da, db) = (df.read(t)?, df.read(j)?);
            let (ga, gb) = (Grey::luma(&da), Grey::luma(&db));
            let map = |f: &dyn Fn(f32, f32) -> (f32, f32)| {
                let mut o = ex.clone();
                for i in 0..o.u.len() {
                    let (u, v) = f(ex.u[i], ex.v[i]);
                    o.u[i] = u;
                    o.v[i] = v;
                }
                o
            };
            let fields = [
                ex.clone(),
                map(&|u, v| (u, -v)),
                map(&|u, v| (-u, v)),
                map(&|u, v| (0.5 * u, 0.5 * v)),
                map(&|u, v| (2.0 * u, 2.0 * v)),
                map(&|u, v| (u + 0.5, v + 0.5)),
                align::initial_flow(&da, &db),
                align::initial_flow(&sp.read(t)?, &sp.read(j)?),
                Field::zeros(ex.width, ex.height),
            ];
            for (k, f) in fields.iter().enumerate() {
                let wb = align::warp_grey(&gb, f);
                for i in 0..mask.len() {
                    if mask[i] {
                        sum[k] += (wb.data[i] - ga.data[i]).abs() as f64;
                        epe[k] += (((f.u[i] - ex.u[i]).powi(2) + (f.v[i] - ex.v[i]).powi(2)) as f64).sqrt();
                    }
                }
            }
            n += mask.iter().filter(|&&m| m).count();
        }
    }
    println!("{n} trusted pixels; mean |luma(D_t) - luma(D_t+1 warped)| and EPE against the exact flow:");
    for (k, name) in names.iter().enumerate() {
        println!("  {name:<22} {:.5}   EPE {:.3}", sum[k] / n as f64, epe[k] / n as f64);
    }
    Ok(())
}
