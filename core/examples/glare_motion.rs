//! The motion model under glare: as `glare_candidates` (the pixels of frame t whose input is
//! saturated and whose exact flow is trusted, neighbours j = t + o warped into t), for flows
//! whose pixels under glare come from planar models fitted around it (`motion::fill`), direct
//! or chained through single steps (`align::chain`), with the forward-backward check alone or with
//! the photometric test too. Also the EPE over every trusted pixel, to see what the fill costs
//! elsewhere. Needs the frame model's cache (scripts/aligned_cache.sh). Usage:
//! `cargo run --release -p spade-core --example glare_motion -- DATA [SPLIT] [CACHE] [OFFSETS, e.g. 1,2,4] [SEQUENCES]`
use spade_core::Frame;
use spade_core::align::{self, Field, FlowParams, Grey};
use spade_core::dataset::{Manifest, Split};
use spade_core::folder::ImageFolder;
use spade_core::motion::{self, FillParams};

mod common;

// Per-pixel arithmetic over parallel planes reads clearest indexed.
#[allow(clippy::needless_range_loop)]
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let Some(root) = args.get(1).map(std::path::PathBuf::from) else {
        eprintln!("usage: glare_motion DATA [SPLIT] [CACHE] [OFFSETS] [SEQUENCES]");
        std::process::exit(2);
    };
    let split: Split = args.get(2).map_or(Ok(Split::Val), |s| s.parse())?;
    let cache = args.get(3).map_or("frame-mini", |s| s.as_str());
    let offsets: Vec<i64> = match args.get(4) {
        Some(s) => s
            .split(',')
            .map(|o| o.trim().parse::<i64>())
            .collect::<Result<Vec<_>, _>>()?
            .into_iter()
            .flat_map(|o| [-o, o])
            .collect(),
        None => vec![-2, -1, 1, 2],
    };
    let max_seqs: usize = args.get(5).map_or(Ok(6), |s| s.parse())?;
    let m = Manifest::load(&root)?;
    let names = [
        "exact flow, exact validity (oracle)",
        "LK direct, FB + photometric (today)",
        "LK direct, glare filled, FB + photo",
        "LK direct, glare filled, FB only",
        "filled steps chained, FB + photo",
        "filled steps chained, FB only",
        "filled steps chained, photo waived where unsure",
        "model beyond glare (flat or within 1 px), chained, waived",
        "exact flow, LK direct's validity",
        "TV-L1 steps chained, waived (--flow tvl1)",
        "TV-L1 steps, model beyond glare, chained, waived",
        "TV-L1 steps, glare regions by their ring's plane, chained, waived (--flow tvl1-ring)",
    ];
    let k = names.len();
    let (mut valid, mut cand, mut err, mut best) = (vec![0.0f64; k], 0usize, vec![0.0f64; k], vec![0.0f64; k]);
    let (mut fallback, mut npx) = (0.0f64, 0usize);
    // EPE of LK direct, LK direct filled, filled steps chained, LK steps chained, under glare and over every trusted pixel.
    let (mut epe_g, mut epe_a, mut ng, mut na) = ([0.0f64; 5], [0.0f64; 5], 0usize, 0usize);
    // Over every trusted pixel: valid candidates and their summed error, per flow.
    let (mut all_valid, mut all_err, mut all_cand) = (vec![0.0f64; k], vec![0.0f64; k], 0usize);
    let p = FlowParams::default();
    // Filled under glare only; `fp2` below also beyond it (the default).
    let fp = FillParams {
        beyond: None,
        ..FillParams::default()
    };
    let sequences = common::cached_sequences(&m, &root, split, cache, max_seqs);
    let seqs = sequences.len();
    for (e, dir, cdir) in sequences {
        let sp = ImageFolder::open(dir.join("specular"))?;
        let df = ImageFolder::open(dir.join("diffuse"))?;
        let es = ImageFolder::open(cdir.join("estimate"))?;
        let hl = ImageFolder::open(cdir.join("highlight"))?;
        let nf = sp.len();
        let (xf, xb) = align::exact_steps(&dir, nf)?;
        let input: Vec<Frame> = (0..nf).map(|t| sp.read(t)).collect::<Result<_, _>>()?;
        let est: Vec<Frame> = (0..nf).map(|t| es.read(t)).collect::<Result<_, _>>()?;
        let grey: Vec<Grey> = est.iter().map(Grey::luma).collect();
        let (hmap, conf) = common::maps_and_confidence(&hl, nf)?;
        let (w, h) = input[0].dims();
        let unsure: Vec<Vec<bool>> = (0..nf).map(|t| motion::unsure(input[t].data(), &hmap[t].data, w, h)).collect();
        let lk = |a: usize, b: usize| align::estimate(&grey[a], &grey[b], Some(&conf[a]), Some(&conf[b]), &p);
        // Single steps: LK, LK filled under glare, the model everywhere.
        let lf: Vec<Field> = (0..nf)
            .map(|t| if t + 1 < nf { lk(t, t + 1) } else { Field::zeros(w, h) })
            .collect();
        let lb: Vec<Field> = (0..nf).map(|t| if t > 0 { lk(t, t - 1) } else { Field::zeros(w, h) }).collect();
        let (mut ff, mut fb) = (Vec::new(), Vec::new());
        let (mut gf, mut gb) = (Vec::new(), Vec::new());
        let fp2 = FillParams { beyond: Some(1.0), ..fp };
        for t in 0..nf {
            let (fwd, bwd) = (t + 1 < nf, t > 0);
            let z = || Field::zeros(w, h);
            ff.push(if fwd {
                motion::fill(&grey[t], &lf[t], &lb[t + 1], &unsure[t], &fp)
            } else {
                z()
            });
            fb.push(if bwd {
                motion::fill(&grey[t], &lb[t], &lf[t - 1], &unsure[t], &fp)
            } else {
                z()
            });
            gf.push(if fwd {
                motion::fill(&grey[t], &lf[t], &lb[t + 1], &unsure[t], &fp2)
            } else {
                z()
            });
            gb.push(if bwd {
                motion::fill(&grey[t], &lb[t], &lf[t - 1], &unsure[t], &fp2)
            } else {
                z()
            });
        }
        // TV-L1's single steps, as they are and filled by the model as `gf` / `gb` are.
        let tp = spade_core::tvl1::TvL1Params::default();
        let z = || Field::zeros(w, h);
        let (mut tf, mut tb, mut uf, mut ub) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut rf, mut rb) = (Vec::new(), Vec::new());
        let rp = motion::RingParams::default();
        for t in 0..nf {
            let view = |t: usize| motion::StepFrame {
                grey: &grey[t],
                conf: &conf[t],
                unsure: &unsure[t],
            };
            if t + 1 < nf {
                let (ab, ba) = spade_core::tvl1::step(&view(t), &view(t + 1), &tp, &spade_core::tvl1::StepFill::Plain);
                uf.push(motion::fill(&grey[t], &ab, &ba, &unsure[t], &fp2));
                ub.push(motion::fill(&grey[t + 1], &ba, &ab, &unsure[t + 1], &fp2));
                rf.push(motion::fill_rings(&ab, &ba, &unsure[t], &rp));
                rb.push(motion::fill_rings(&ba, &ab, &unsure[t + 1], &rp));
                tf.push(ab);
                tb.push(ba);
            } else {
                for v in [&mut tf, &mut tb, &mut uf, &mut ub, &mut rf, &mut rb] {
                    v.push(z());
                }
            }
        }
        // Backward steps indexed by their start frame (t -> t-1), as `lb`.
        tb.rotate_right(1);
        ub.rotate_right(1);
        rb.rotate_right(1);
        for t in (0..nf).step_by(3) {
            let d = df.read(t)?;
            let sat: Vec<bool> = input[t]
                .data()
                .chunks_exact(3)
                .map(|p| p.iter().any(|&v| v >= 250.0 / 255.0))
                .collect();
            let mut best_px: Vec<Vec<f32>> = vec![vec![f32::MAX; w * h]; k];
            let fbk: Vec<f32> = est[t]
                .data()
                .chunks_exact(3)
                .zip(d.data().chunks_exact(3))
                .map(|(p, q)| (0..3).map(|c| (p[c] - q[c]).abs()).sum::<f32>() / 3.0)
                .collect();
            let mut any_trusted = vec![false; w * h];
            for &o in &offsets {
                let j = t as i64 + o;
                if j < 0 || j >= nf as i64 {
                    continue;
                }
                let j = j as usize;
                let ex = align::chain(&xf, &xb, t, j);
                let exb = align::chain(&xf, &xb, j, t);
                let ev = align::exact_valid(&ex, &exb, &xf[t], &xb[t]);
                let (dl, dlb) = (lk(t, j), lk(j, t));
                let (dfl, dflb) = (
                    motion::fill(&grey[t], &dl, &dlb, &unsure[t], &fp),
                    motion::fill(&grey[j], &dlb, &dl, &unsure[j], &fp),
                );
                let (cf, cfb) = (align::chain(&ff, &fb, t, j), align::chain(&ff, &fb, j, t));
                let cm = align::chain(&lf, &lb, t, j);
                let (cg, cgb) = (align::chain(&gf, &gb, t, j), align::chain(&gf, &gb, j, t));
                let wcg = align::warp(&input[j], &cg).0;
                let (ct, ctb) = (align::chain(&tf, &tb, t, j), align::chain(&tf, &tb, j, t));
                let (cu, cub) = (align::chain(&uf, &ub, t, j), align::chain(&uf, &ub, j, t));
                let (wct, wcu) = (align::warp(&input[j], &ct).0, align::warp(&input[j], &cu).0);
                let (cr, crb) = (align::chain(&rf, &rb, t, j), align::chain(&rf, &rb, j, t));
                let wcr = align::warp(&input[j], &cr).0;
                let photo = |a: &Field, b: &Field| align::valid(&grey[t], &grey[j], a, b);
                let fbo = |a: &Field, b: &Field| align::consistent(a, b);
                let lv = photo(&dl, &dlb);
                let b = &input[j];
                let wp = |f: &Field| align::warp(b, f).0;
                let (wex, wdl, wdf, wcf) = (wp(&ex), wp(&dl), wp(&dfl), wp(&cf));
                let vms = [
                    ev.clone(),
                    lv.clone(),
                    photo(&dfl, &dflb),
                    fbo(&dfl, &dflb),
                    photo(&cf, &cfb),
                    fbo(&cf, &cfb),
                    motion::valid(&grey[t], &grey[j], &cf, &cfb, &unsure[t], &unsure[j]),
                    motion::valid(&grey[t], &grey[j], &cg, &cgb, &unsure[t], &unsure[j]),
                    lv,
                    motion::valid(&grey[t], &grey[j], &ct, &ctb, &unsure[t], &unsure[j]),
                    motion::valid(&grey[t], &grey[j], &cu, &cub, &unsure[t], &unsure[j]),
                    motion::valid(&grey[t], &grey[j], &cr, &crb, &unsure[t], &unsure[j]),
                ];
                let imgs = [&wex, &wdl, &wdf, &wdf, &wcf, &wcf, &wcf, &wcg, &wex, &wct, &wcu, &wcr];
                let flows = [&dl, &dfl, &cf, &cm, &cg];
                for i in 0..w * h {
                    if !ev[i] {
                        continue;
                    }
                    let dist = |f: &Field| (((f.u[i] - ex.u[i]).powi(2) + (f.v[i] - ex.v[i]).powi(2)) as f64).sqrt();
                    na += 1;
                    for (s, f) in flows.iter().enumerate() {
                        epe_a[s] += dist(f);
                    }
                    all_cand += 1;
                    let r = &d.data()[i * 3..i * 3 + 3];
                    for s in 0..k {
                        if vms[s][i] {
                            all_valid[s] += 1.0;
                            let q = &imgs[s].data()[i * 3..i * 3 + 3];
                            all_err[s] += ((0..3).map(|c| (q[c] - r[c]).abs()).sum::<f32>() / 3.0) as f64;
                        }
                    }
                    if !sat[i] {
                        continue;
                    }
                    ng += 1;
                    for (s, f) in flows.iter().enumerate() {
                        epe_g[s] += dist(f);
                    }
                    any_trusted[i] = true;
                    cand += 1;
                    let r = &d.data()[i * 3..i * 3 + 3];
                    for s in 0..k {
                        if vms[s][i] {
                            valid[s] += 1.0;
                            let q = &imgs[s].data()[i * 3..i * 3 + 3];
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
                    fallback += fbk[i] as f64;
                    for s in 0..k {
                        best[s] += best_px[s][i].min(fbk[i]) as f64;
                    }
                }
            }
        }
        eprintln!("{}: done", e.id);
    }
    println!(
        "{seqs} sequences, offsets {offsets:?}, {npx} saturated trusted pixels, {cand} candidates; E there: {:.4}",
        fallback / npx as f64
    );
    println!(
        "EPE under glare / over all trusted pixels (px): LK direct {:.3} / {:.3}, LK direct filled {:.3} / {:.3}, filled steps chained {:.3} / {:.3}, LK steps chained {:.3} / {:.3}, model beyond glare chained {:.3} / {:.3}",
        epe_g[0] / ng as f64,
        epe_a[0] / na as f64,
        epe_g[1] / ng as f64,
        epe_a[1] / na as f64,
        epe_g[2] / ng as f64,
        epe_a[2] / na as f64,
        epe_g[3] / ng as f64,
        epe_a[3] / na as f64,
        epe_g[4] / ng as f64,
        epe_a[4] / na as f64
    );
    println!("| flow / validity | valid | mean \\|valid - D\\| | best pick (or E) | all trusted pixels: valid | mean \\|valid - D\\| |");
    println!("|---|---|---|---|---|---|");
    for s in 0..k {
        println!(
            "| {} | {:.1}% | {:.4} | {:.4} | {:.1}% | {:.4} |",
            names[s],
            100.0 * valid[s] / cand as f64,
            err[s] / valid[s].max(1.0),
            best[s] / npx as f64,
            100.0 * all_valid[s] / all_cand as f64,
            all_err[s] / all_valid[s].max(1.0)
        );
    }
    Ok(())
}
