//! End-point error and speed of the estimated flow (`spade_core::align::estimate`) against a SPADE
//! dataset's exact flow, frames t -> t+1 of the test split, estimated three ways: on the input
//! (glare included), on the frame model's highlight-free estimate with the highlight map
//! down-weighting (what `--method aligned` does; needs DATA/cache/NAME from
//! scripts/aligned_cache.sh), the same filled under glare by the motion model
//! (`spade_core::motion::step`, what `--method aligned` does with a fusion stage trained on it; the
//! ms are per flow, half a step's two), and on the glare-free target (a bound). Scored where Blender wrote a
//! vector (geometry; the world behind the scene has none), overall and on pixels saturated in the
//! input (every channel >= 250/255). Usage:
//! `cargo run --release -p spade-core --example flow_epe -- DATA CACHE_NAME [SEQUENCES]`
//! (SPLIT=heldout: another split than test; PER_SEQUENCE=1: a line per sequence, rows numbered
//! as in the table from 0). The TV-L1 rows
//! (`spade_core::tvl1`): on the target (a bound), on the estimate with the data term weighted as
//! Lucas-Kanade's, silent where the motion model calls the flow unsure, and the same with the
//! motion model's flow as the prior.
use spade_core::align::{Field, FlowParams, Grey, estimate};
use spade_core::dataset::{Manifest, Split};
use spade_core::flow::Flow;
use spade_core::folder::ImageFolder;
use spade_core::motion;
use std::time::Instant;

#[derive(Default)]
struct Acc {
    all: f64,
    sat: f64,
    n: usize,
    nsat: usize,
    ms: f64,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let root = std::path::PathBuf::from(&args[1]);
    let cache = root.join("cache").join(&args[2]);
    let limit: usize = args.get(3).map_or(usize::MAX, |s| s.parse().unwrap());
    let m = Manifest::load(&root)?;
    // FLOW="radius,iterations,lambda,smooth,robust,min_side" overrides the defaults (a sweep).
    let mut p = FlowParams::default();
    if let Ok(v) = std::env::var("FLOW") {
        let f: Vec<f64> = v.split(',').map(|x| x.parse().unwrap()).collect();
        p = FlowParams {
            radius: f[0] as usize,
            iterations: f[1] as usize,
            lambda: f[2] as f32,
            smooth: f[3] as usize,
            robust: f[4] as f32,
            min_side: f[5] as usize,
        };
    }
    let only_estimate = std::env::var("ONLY_ESTIMATE").is_ok();
    let names = [
        "input",
        "frame-model estimate, direct",
        "target (bound)",
        "zero flow",
        "frame-model estimate, filled under glare by the motion model",
        "TV-L1, target (bound)",
        "TV-L1, frame-model estimate, data weighted by 1 - highlight map",
        "TV-L1, frame-model estimate, data silent where unsure",
        "TV-L1, frame-model estimate, data silent where unsure, motion model as prior",
        "TV-L1, frame-model estimate, filled under glare by the motion model",
        "TV-L1, frame-model estimate, filled by the motion model only where unsure",
        "TV-L1, frame-model estimate, each glare region filled by its ring's plane",
        "frame-model estimate, direct, each glare region filled by its ring's plane",
    ];
    // RING="share,min_width,max_width,step,min_inliers,min_octants" overrides fill_rings' defaults.
    let mut rp = motion::RingParams::default();
    if let Ok(v) = std::env::var("RING") {
        let f: Vec<f64> = v.split(',').map(|x| x.parse().unwrap()).collect();
        rp = motion::RingParams {
            share: f[0],
            min_width: f[1] as usize,
            max_width: f[2] as usize,
            step: f[3] as usize,
            min_inliers: f[4] as usize,
            min_octants: f[5] as usize,
            ..rp
        };
    }
    // TVL1="lambda,theta,warps,iterations,min_side,smooth,edge" overrides its defaults (a sweep);
    // NO_TVL1=1 skips its rows.
    let mut tp = spade_core::tvl1::TvL1Params::default();
    if let Ok(v) = std::env::var("TVL1") {
        let f: Vec<f64> = v.split(',').map(|x| x.parse().unwrap()).collect();
        tp = spade_core::tvl1::TvL1Params {
            lambda: f[0] as f32,
            theta: f[1] as f32,
            warps: f[2] as usize,
            iterations: f[3] as usize,
            min_side: f[4] as usize,
            smooth: f[5] as usize,
            edge: f.get(6).map_or(tp.edge, |&e| e as f32),
            ..tp
        };
    }
    let no_tvl1 = std::env::var("NO_TVL1").is_ok();
    // ROWS="1,6": only these rows (a sweep; the zero flow always).
    let rows: Option<Vec<usize>> = std::env::var("ROWS")
        .ok()
        .map(|v| v.split(',').map(|x| x.parse().unwrap()).collect());
    let want = |k: usize| k == 3 || rows.as_ref().is_none_or(|r| r.contains(&k));
    let mut acc: Vec<Acc> = (0..names.len()).map(|_| Acc::default()).collect();
    let (mut sat_frac, mut frames) = (0.0, 0usize);
    // Saturated pixels whose neighbour t+1 is trusted: forward-backward only, and with the
    // photometric test (align::valid), and the EPE of the trusted ones.
    let (mut n_sat, mut n_fb, mut n_valid, mut epe_valid) = (0usize, 0usize, 0usize, 0.0f64);
    let split: Split = std::env::var("SPLIT").map_or(Ok(Split::Test), |s| s.parse())?;
    // ONLY="seq_00026,seq_00080": only these sequences.
    let only: Option<Vec<String>> = std::env::var("ONLY").ok().map(|v| v.split(',').map(String::from).collect());
    for e in m
        .split(split)
        .filter(|e| only.as_ref().is_none_or(|o| o.contains(&e.id)))
        .take(limit)
    {
        let before: Vec<(f64, usize, f64, usize)> = acc.iter().map(|a| (a.all, a.n, a.sat, a.nsat)).collect();
        let dir = root.join(&e.path);
        let sp = ImageFolder::open(dir.join("specular"))?;
        let df = ImageFolder::open(dir.join("diffuse"))?;
        let es = ImageFolder::open(cache.join(&e.id).join("estimate"))?;
        let hl = ImageFolder::open(cache.join(&e.id).join("highlight"))?;
        let conf = |i: usize| -> Result<Grey, Box<dyn std::error::Error>> {
            let g = Grey::luma(&hl.read(i)?);
            Ok(Grey {
                data: g.data.iter().map(|v| 1.0 - v).collect(),
                ..g
            })
        };
        for t in 0..sp.len() - 1 {
            let exact = Field::from_flow(&Flow::read(dir.join("flow").join(format!("{:04}.exr", t + 1)))?, true);
            let geo: Vec<bool> = exact.u.iter().zip(&exact.v).map(|(u, v)| *u != 0.0 || *v != 0.0).collect();
            let input = sp.read(t)?;
            let sat: Vec<bool> = input
                .data()
                .chunks_exact(3)
                .zip(&geo)
                .map(|(px, g)| *g && px.iter().all(|&c| c >= 250.0 / 255.0))
                .collect();
            sat_frac += sat.iter().filter(|&&s| s).count() as f64 / geo.iter().filter(|&&g| g).count().max(1) as f64;
            frames += 1;
            let pairs = [
                (Grey::luma(&input), Grey::luma(&sp.read(t + 1)?), None),
                (
                    Grey::luma(&es.read(t)?),
                    Grey::luma(&es.read(t + 1)?),
                    Some((conf(t)?, conf(t + 1)?)),
                ),
                (Grey::luma(&df.read(t)?), Grey::luma(&df.read(t + 1)?), None),
            ];
            for (k, (a, b, c)) in pairs.iter().enumerate() {
                if (only_estimate && k != 1) || !want(k) {
                    continue;
                }
                let t0 = Instant::now();
                let f = estimate(a, b, c.as_ref().map(|c| &c.0), c.as_ref().map(|c| &c.1), &p);
                let fwd_ms = t0.elapsed().as_secs_f64() * 1e3;
                acc[k].ms += fwd_ms;
                score(&mut acc[k], &f, &exact, &geo, &sat);
                if k == 1 {
                    let t1 = Instant::now();
                    let back = estimate(b, a, c.as_ref().map(|c| &c.1), c.as_ref().map(|c| &c.0), &p);
                    let back_ms = t1.elapsed().as_secs_f64() * 1e3;
                    if want(12) {
                        let (w, h) = input.dims();
                        let hm: Vec<f32> = hl.read(t)?.data().chunks_exact(3).map(|p| p[0]).collect();
                        let ua = motion::unsure(input.data(), &hm, w, h);
                        let t2 = Instant::now();
                        let g = motion::fill_rings(&f, &back, &ua, &rp);
                        acc[12].ms += 0.5 * (fwd_ms + back_ms) + t2.elapsed().as_secs_f64() * 1e3;
                        score(&mut acc[12], &g, &exact, &geo, &sat);
                    }
                    let fb = spade_core::align::consistent(&f, &back);
                    let ok = spade_core::align::valid(a, b, &f, &back);
                    for i in (0..sat.len()).filter(|&i| sat[i]) {
                        n_sat += 1;
                        n_fb += fb[i] as usize;
                        if ok[i] {
                            n_valid += 1;
                            let (du, dv) = (f.u[i] - exact.u[i], f.v[i] - exact.v[i]);
                            epe_valid += ((du * du + dv * dv) as f64).sqrt();
                        }
                    }
                }
            }
            score(&mut acc[3], &Field::zeros(exact.width, exact.height), &exact, &geo, &sat);
            {
                let (w, h) = input.dims();
                let (ma, mb) = (hl.read(t)?, hl.read(t + 1)?);
                let plane = |f: &spade_core::Frame| f.data().chunks_exact(3).map(|p| p[0]).collect::<Vec<f32>>();
                let ua = motion::unsure(input.data(), &plane(&ma), w, h);
                let ub = motion::unsure(sp.read(t + 1)?.data(), &plane(&mb), w, h);
                let (ga, gb) = (Grey::luma(&es.read(t)?), Grey::luma(&es.read(t + 1)?));
                let (ca, cb) = (conf(t)?, conf(t + 1)?);
                let t0 = Instant::now();
                let f = want(4).then(|| {
                    motion::step(
                        &motion::StepFrame {
                            grey: &ga,
                            conf: &ca,
                            unsure: &ua,
                        },
                        &motion::StepFrame {
                            grey: &gb,
                            conf: &cb,
                            unsure: &ub,
                        },
                        &p,
                        &motion::FillParams::default(),
                    )
                    .0
                });
                if let Some(f) = &f {
                    acc[4].ms += 0.5 * t0.elapsed().as_secs_f64() * 1e3;
                    score(&mut acc[4], f, &exact, &geo, &sat);
                }
                if !no_tvl1 {
                    let silent = Grey {
                        data: ca.data.iter().zip(&ua).map(|(c, u)| if *u { 0.0 } else { *c }).collect(),
                        ..ca.clone()
                    };
                    let silent_b = Grey {
                        data: cb.data.iter().zip(&ub).map(|(c, u)| if *u { 0.0 } else { *c }).collect(),
                        ..cb.clone()
                    };
                    type Run<'a> = (usize, &'a Grey, &'a Grey, (Option<&'a Grey>, Option<&'a Grey>), Option<&'a Field>);
                    let (ta, tb) = (Grey::luma(&df.read(t)?), Grey::luma(&df.read(t + 1)?));
                    let runs: [Run; 4] = [
                        (5, &ta, &tb, (None, None), None),
                        (6, &ga, &gb, (Some(&ca), Some(&cb)), None),
                        (7, &ga, &gb, (Some(&silent), Some(&silent_b)), None),
                        (8, &ga, &gb, (Some(&silent), Some(&silent_b)), f.as_ref()),
                    ];
                    let mut weighted = None;
                    for (k, a, b, c, prior) in runs {
                        if (only_estimate && k == 5) || !want(k) || (k == 8 && !want(4)) {
                            continue;
                        }
                        let t0 = Instant::now();
                        let g = spade_core::tvl1::estimate(a, b, c, prior, &tp);
                        let ms = t0.elapsed().as_secs_f64() * 1e3;
                        acc[k].ms += ms;
                        score(&mut acc[k], &g, &exact, &geo, &sat);
                        if k == 6 {
                            weighted = Some((g, ms));
                        }
                    }
                    let Some((ab, ms_ab)) = weighted.filter(|_| want(9) || want(10) || want(11)) else {
                        continue;
                    };
                    let t0 = Instant::now();
                    let ba = spade_core::tvl1::estimate(&gb, &ga, (Some(&cb), Some(&ca)), None, &tp);
                    let t1 = Instant::now();
                    let g = want(9).then(|| motion::fill(&ga, &ab, &ba, &ua, &motion::FillParams::default()));
                    let fill_ms = t1.elapsed().as_secs_f64() * 1e3;
                    // Per flow, as a step gives two: one estimate (the mean of the two directions')
                    // and one fill.
                    if let Some(g) = g {
                        acc[9].ms += 0.5 * (ms_ab + (t1 - t0).as_secs_f64() * 1e3) + fill_ms;
                        score(&mut acc[9], &g, &exact, &geo, &sat);
                    }
                    if want(11) {
                        let t1 = Instant::now();
                        let g = motion::fill_rings(&ab, &ba, &ua, &rp);
                        acc[11].ms += 0.5 * (ms_ab + (t1 - t0).as_secs_f64() * 1e3 - fill_ms) + t1.elapsed().as_secs_f64() * 1e3;
                        score(&mut acc[11], &g, &exact, &geo, &sat);
                    }
                    if want(10) {
                        let t1 = Instant::now();
                        let fp = motion::FillParams {
                            beyond: None,
                            ..Default::default()
                        };
                        let g = motion::fill(&ga, &ab, &ba, &ua, &fp);
                        acc[10].ms += 0.5 * (ms_ab + (t1 - t0).as_secs_f64() * 1e3 - fill_ms) + t1.elapsed().as_secs_f64() * 1e3;
                        score(&mut acc[10], &g, &exact, &geo, &sat);
                    }
                }
            }
        }
        if std::env::var("PER_SEQUENCE").is_ok() {
            let d = |k: usize| {
                (
                    (acc[k].all - before[k].0) / (acc[k].n - before[k].1).max(1) as f64,
                    (acc[k].sat - before[k].2) / (acc[k].nsat - before[k].3).max(1) as f64,
                )
            };
            let rows: Vec<String> = (0..acc.len())
                .filter(|&k| acc[k].n > before[k].1)
                .map(|k| {
                    let (all, sat) = d(k);
                    format!("[{k}] {all:.3} / {sat:.3}")
                })
                .collect();
            eprintln!(
                "{} {}: {} px (row: geometry / saturated)",
                e.id,
                e.scene.as_deref().unwrap_or("-"),
                rows.join(", ")
            );
        }
    }
    println!("| flow estimated on | EPE (px), geometry | EPE (px), saturated input pixels | ms per flow |");
    println!("|---|---|---|---|");
    for (k, a) in acc.iter().enumerate() {
        if a.n == 0 {
            continue;
        }
        let ms = if k != 3 { format!("{:.1}", a.ms / a.n as f64) } else { "-".into() };
        println!(
            "| {} | {:.3} | {:.3} | {ms} |",
            names[k],
            a.all / a.n as f64,
            a.sat / a.nsat.max(1) as f64
        );
    }
    println!(
        "\n{frames} frame pairs; saturated pixels are {:.2}% of the geometry on average",
        100.0 * sat_frac / frames.max(1) as f64
    );
    if n_sat > 0 {
        println!(
            "saturated pixels with a trusted t+1 (flow on the estimate): forward-backward {:.1}%, with the photometric test {:.1}% (EPE of those {:.3} px)",
            100.0 * n_fb as f64 / n_sat as f64,
            100.0 * n_valid as f64 / n_sat as f64,
            epe_valid / n_valid.max(1) as f64
        );
    }
    Ok(())
}

/// Mean EPE over a frame's geometry (one value per frame), and the per-pixel EPE summed over
/// saturated pixels.
fn score(a: &mut Acc, f: &Field, exact: &Field, geo: &[bool], sat: &[bool]) {
    a.all += f.epe(exact, Some(geo));
    a.n += 1;
    for (i, _) in sat.iter().enumerate().filter(|(_, s)| **s) {
        {
            let (du, dv) = (f.u[i] - exact.u[i], f.v[i] - exact.v[i]);
            a.sat += ((du * du + dv * dv) as f64).sqrt();
            a.nsat += 1;
        }
    }
}
