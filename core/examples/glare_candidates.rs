//! What each flow gives the fusion where it matters: at the pixels of frame t whose input is
//! saturated (any channel >= 250/255) and whose exact flow is trusted, for neighbours j = t +- 1,
//! +- 2 warped into t, the share marked valid, how far the valid ones are from the glare-free
//! target D_t (mean absolute difference, RGB in [0, 1]) and the best a per-pixel pick among them
//! could do (the candidate nearest D_t; the centre's own estimate as the fallback). Flows: the
//! exact one (validity `align::exact_valid`, the oracle's), Lucas-Kanade on the frame model's
//! estimates with 1 - h as confidence and `align::valid` (what inference does), the same flow
//! with the forward-backward check only, the exact flow with the estimated flow's validity, and
//! Lucas-Kanade with the +-2 flows chained through +-1 (`align::compose`) rather than direct.
//! Needs the frame model's cache (scripts/aligned_cache.sh). Usage:
//! `cargo run --release -p spade-core --example glare_candidates -- DATA [SPLIT] [CACHE]`
use spade_core::align::{self, Field, FlowParams, Grey};
use spade_core::dataset::{Manifest, Split};
use spade_core::folder::ImageFolder;
// Per-pixel arithmetic over parallel planes reads clearest indexed.
#[allow(clippy::needless_range_loop)]
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let Some(root) = args.get(1).map(std::path::PathBuf::from) else {
        eprintln!("usage: glare_candidates DATA [SPLIT] [CACHE]");
        std::process::exit(2);
    };
    let split: Split = args.get(2).map_or(Ok(Split::Val), |s| s.parse())?;
    let cache = args.get(3).map_or("frame-mini", |s| s.as_str());
    let m = Manifest::load(&root)?;
    let names = [
        "exact flow, exact validity",
        "LK on estimates, FB + photometric",
        "LK on estimates, FB only",
        "exact flow, LK's validity",
        "LK, +-2 chained through +-1",
    ];
    let k = names.len();
    let (mut valid, mut cand, mut err, mut best, mut fallback) = (vec![0.0f64; k], 0usize, vec![0.0f64; k], vec![0.0f64; k], 0.0f64);
    let mut npx = 0usize;
    let (mut epe_lk, mut epe_ch, mut nepe) = (0.0f64, 0.0f64, 0usize);
    let mut seqs = 0;
    for e in m.split(split) {
        let dir = root.join(&e.path);
        let cdir = root.join("cache").join(cache).join(&e.id);
        if !cdir.join("estimate").is_dir() || seqs == 6 {
            continue;
        }
        seqs += 1;
        let sp = ImageFolder::open(dir.join("specular"))?;
        let df = ImageFolder::open(dir.join("diffuse"))?;
        let es = ImageFolder::open(cdir.join("estimate"))?;
        let hl = ImageFolder::open(cdir.join("highlight"))?;
        let nf = sp.len();
        let (fwd, bwd) = align::exact_steps(&dir, nf)?;
        let est: Vec<_> = (0..nf).map(|t| es.read(t)).collect::<Result<_, _>>()?;
        let grey: Vec<Grey> = est.iter().map(Grey::luma).collect();
        let conf: Vec<Grey> = (0..nf)
            .map(|t| {
                let h = hl.read(t)?;
                let (w, hh) = h.dims();
                Ok(Grey {
                    width: w,
                    height: hh,
                    data: h.data().chunks_exact(3).map(|p| 1.0 - p[0]).collect(),
                })
            })
            .collect::<Result<_, spade_core::error::Error>>()?;
        let p = FlowParams::default();
        for t in (0..nf).step_by(3) {
            let (a, d) = (sp.read(t)?, df.read(t)?);
            let (w, h) = a.dims();
            let sat: Vec<bool> = a.data().chunks_exact(3).map(|p| p.iter().any(|&v| v >= 250.0 / 255.0)).collect();
            let mut best_px: Vec<Vec<f32>> = vec![vec![f32::MAX; w * h]; k];
            let fb: Vec<f32> = est[t]
                .data()
                .chunks_exact(3)
                .zip(d.data().chunks_exact(3))
                .map(|(p, q)| (0..3).map(|c| (p[c] - q[c]).abs()).sum::<f32>() / 3.0)
                .collect();
            let mut any_trusted = vec![false; w * h];
            for o in [-2i64, -1, 1, 2] {
                let j = t as i64 + o;
                if j < 0 || j >= nf as i64 {
                    continue;
                }
                let j = j as usize;
                let ex = align::chain(&fwd, &bwd, t, j);
                let exb = align::chain(&fwd, &bwd, j, t);
                let ev = align::exact_valid(&ex, &exb, &fwd[t], &bwd[t]);
                let lk = align::estimate(&grey[t], &grey[j], Some(&conf[t]), Some(&conf[j]), &p);
                let lkb = align::estimate(&grey[j], &grey[t], Some(&conf[j]), Some(&conf[t]), &p);
                let lv = align::valid(&grey[t], &grey[j], &lk, &lkb);
                let lfb = align::consistent(&lk, &lkb);
                let b = sp.read(j)?;
                let (wex, _) = align::warp(&b, &ex);
                let (wlk, _) = align::warp(&b, &lk);
                // +-2 as two steps of +-1 composed (one step: the direct flow).
                let (ch, chb) = if o.abs() == 2 {
                    let m = (t as i64 + o / 2) as usize;
                    let lk1 = |x: usize, y: usize| align::estimate(&grey[x], &grey[y], Some(&conf[x]), Some(&conf[y]), &p);
                    (align::compose(&lk1(t, m), &lk1(m, j)), align::compose(&lk1(j, m), &lk1(m, t)))
                } else {
                    (lk.clone(), lkb.clone())
                };
                let chv = align::valid(&grey[t], &grey[j], &ch, &chb);
                let (wch, _) = align::warp(&b, &ch);
                for i in 0..w * h {
                    if sat[i] && ev[i] {
                        let d = |f: &Field| (((f.u[i] - ex.u[i]).powi(2) + (f.v[i] - ex.v[i]).powi(2)) as f64).sqrt();
                        epe_lk += d(&lk);
                        epe_ch += d(&ch);
                        nepe += 1;
                    }
                }
                let sets: [(&spade_core::Frame, &Vec<bool>); 5] = [(&wex, &ev), (&wlk, &lv), (&wlk, &lfb), (&wex, &lv), (&wch, &chv)];
                for i in 0..w * h {
                    if !(sat[i] && ev[i]) {
                        continue;
                    }
                    any_trusted[i] = true;
                    cand += 1;
                    for (s, (img, vm)) in sets.iter().enumerate() {
                        if vm[i] {
                            valid[s] += 1.0;
                            let q = &img.data()[i * 3..i * 3 + 3];
                            let r = &d.data()[i * 3..i * 3 + 3];
                            let e = (0..3).map(|c| (q[c] - r[c]).abs()).sum::<f32>() / 3.0;
                            err[s] += e as f64;
                            best_px[s][i] = best_px[s][i].min(e);
                        }
                    }
                }
            }
            for i in 0..w * h {
                if any_trusted[i] {
                    npx += 1;
                    fallback += fb[i] as f64;
                    for s in 0..k {
                        best[s] += best_px[s][i].min(fb[i]) as f64;
                    }
                }
            }
        }
    }
    println!(
        "{seqs} sequences, {npx} saturated trusted pixels, {cand} neighbour candidates; the frame model's estimate there: mean |E - D| {:.4}",
        fallback / npx as f64
    );
    println!(
        "{:<36} {:>8} {:>16} {:>22}",
        "flow / validity", "valid", "|valid - D|", "best pick (or E) |.-D|"
    );
    println!(
        "EPE against the exact flow there, all offsets: LK direct {:.3} px, +-2 chained through +-1 {:.3} px",
        epe_lk / nepe as f64,
        epe_ch / nepe as f64
    );
    for s in 0..k {
        println!(
            "{:<36} {:>7.1}% {:>16.4} {:>22.4}",
            names[s],
            100.0 * valid[s] / cand as f64,
            err[s] / valid[s].max(1.0),
            best[s] / npx as f64
        );
    }
    Ok(())
}
