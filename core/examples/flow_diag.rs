//! Where the initial flow (`align::initial_flow`: Lucas-Kanade on the input's luma) goes wrong,
//! and what the learned refinement's cost volume could recover: on frame pairs t -> t+1 (every
//! 5th t) of the first 4 sequences of a split, over pixels where the exact flow is trusted
//! (`align::exact_valid`): the exact flow's mean length, the initial flow's EPE and its error
//! histogram, zero flow's EPE, the EPE of the best integer correction within `COST_RADIUS` (a
//! bound for a refinement that picks one offset) and of the cost volume's own argmin. Usage:
//! `cargo run --release -p spade-core --example flow_diag -- DATA [SPLIT]`
use spade_core::align;
use spade_core::dataset::{Manifest, Split};
use spade_core::folder::ImageFolder;
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let Some(root) = args.get(1).map(std::path::PathBuf::from) else {
        eprintln!("usage: flow_diag DATA [SPLIT]");
        std::process::exit(2);
    };
    let split: Split = args.get(2).map_or(Ok(Split::Val), |s| s.parse())?;
    let m = Manifest::load(&root)?;
    let mut hist = [0usize; 6];
    let (mut lk, mut zero, mut best, mut argmin, mut n) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0usize);
    let (mut mag, mut npx) = (0.0f64, 0usize);
    for e in m.split(split).take(4) {
        let dir = root.join(&e.path);
        let sp = ImageFolder::open(dir.join("specular"))?;
        let nf = sp.len();
        let (fwd, bwd) = align::exact_steps(&dir, nf)?;
        for t in (0..nf - 1).step_by(5) {
            let j = t + 1;
            let (a, b) = (sp.read(t)?, sp.read(j)?);
            let ex = align::chain(&fwd, &bwd, t, j);
            let back = align::chain(&fwd, &bwd, j, t);
            let mask = align::exact_valid(&ex, &back, &fwd[t], &bwd[t]);
            let init = align::initial_flow(&a, &b);
            let (w, h) = (init.width, init.height);
            let x = align::refine_input(a.data(), b.data(), (w, h), &init, (0, 0));
            let np = w * h;
            let r = align::COST_RADIUS as i64;
            for i in 0..np {
                if !mask[i] {
                    continue;
                }
                let (du, dv) = (init.u[i] - ex.u[i], init.v[i] - ex.v[i]);
                let e0 = ((du * du + dv * dv) as f64).sqrt();
                lk += e0;
                zero += ((ex.u[i] * ex.u[i] + ex.v[i] * ex.v[i]) as f64).sqrt();
                mag += ((ex.u[i] * ex.u[i] + ex.v[i] * ex.v[i]) as f64).sqrt();
                npx += 1;
                let k = [0.5, 1.0, 2.0, 4.0, 8.0].iter().take_while(|&&b| e0 >= b).count();
                hist[k] += 1;
                let (mut bb, mut am, mut amc) = (f64::MAX, 0.0, f32::MAX);
                for dy in -r..=r {
                    for dx in -r..=r {
                        let (u, v) = (init.u[i] + dx as f32, init.v[i] + dy as f32);
                        let e = (((u - ex.u[i]).powi(2) + (v - ex.v[i]).powi(2)) as f64).sqrt();
                        bb = bb.min(e);
                        let c = x[(9 + ((dy + r) * (2 * r + 1) + dx + r) as usize) * np + i];
                        if c < amc {
                            amc = c;
                            am = e;
                        }
                    }
                }
                best += bb;
                argmin += am;
                n += 1;
            }
        }
    }
    let n = n as f64;
    println!(
        "pixels {n}: mean |exact| {:.3}, LK EPE {:.3}, zero {:.3}, best integer offset within r {:.3}, cost argmin {:.3}",
        mag / npx as f64,
        lk / n,
        zero / n,
        best / n,
        argmin / n
    );
    println!(
        "LK error histogram <0.5 <1 <2 <4 <8 >=8: {:?}",
        hist.iter().map(|&c| format!("{:.1}%", 100.0 * c as f64 / n)).collect::<Vec<_>>()
    );
    Ok(())
}
