//! What the neighbours hold under the centre's glare, with no learning: on frame t's saturated
//! object pixels, the error against the clean target of the frame model's estimate, and of the
//! lower median of the neighbours' input colours within +-8 frames warped into t (where the warp
//! is forward-backward consistent, in view and not saturated in the neighbour), with
//! `tvl1-plane`'s flow and with the dataset's exact flow; the pixels no neighbour sees keep the
//! estimate. Also the share of those pixels some neighbour sees. t every 2nd frame.
//! `MEDIAN_MASK=unsure` scores instead the pixels the frame model's map raises that are not
//! saturated, with the waiver wherever t is unsure.
//! Needs the frame model's cache (scripts/aligned_cache.sh). Usage:
//! `cargo run --release -p spade-core --example median_check -- DATA [SPLIT] [CACHE] [SEQUENCES]`
use spade_core::align::{self, Field};
use spade_core::dataset::Manifest;
use spade_core::folder::ImageFolder;
use spade_core::motion;
use spade_core::tvl1::TvL1Params;
use std::collections::BTreeMap;

mod common;

/// The rules of `align::glare_median` scored: (spread, cover, edge).
const RULES: [(f32, f32, f32); 8] = [
    (f32::INFINITY, 0.0, f32::INFINITY),
    (0.12, 0.0, f32::INFINITY),
    (0.12, 0.25, f32::INFINITY),
    (0.12, 0.5, f32::INFINITY),
    (0.12, 0.0, 0.2),
    (0.12, 0.0, 0.1),
    (0.12, 0.0, 0.05),
    (0.12, 0.25, 0.1),
];

/// Per pixel of `mask`: the lower median (by luma) of the candidates' colours that are seen there,
/// else `fallback`'s; and whether any was.
fn lower_median(cands: &[(Vec<f32>, Vec<bool>)], fallback: &[f32], mask: &[bool]) -> (Vec<f32>, Vec<bool>) {
    let mut out = fallback.to_vec();
    let mut seen = vec![false; mask.len()];
    let mut v: Vec<(f32, usize)> = Vec::new();
    for i in (0..mask.len()).filter(|&i| mask[i]) {
        v.clear();
        for (k, (rgb, ok)) in cands.iter().enumerate() {
            if ok[i] {
                let p = &rgb[i * 3..i * 3 + 3];
                v.push((0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2], k));
            }
        }
        if v.is_empty() {
            continue;
        }
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
        let k = v[(v.len() - 1) / 2].1;
        out[i * 3..i * 3 + 3].copy_from_slice(&cands[k].0[i * 3..i * 3 + 3]);
        seen[i] = true;
    }
    (out, seen)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (root, split, cache, max_seqs) = common::split_args("median_check")?;
    let m = Manifest::load(&root)?;
    let tp = TvL1Params::default();
    // `MEDIAN_MAP=x`: the rule only where the frame model's highlight map also exceeds x (where
    // it sees a highlight, not a light or a bright background that is saturated in the target too).
    let photo_tol: Option<f32> = std::env::var("MEDIAN_PHOTO").ok().map(|v| v.parse().expect("MEDIAN_PHOTO"));
    let fit_tol: Option<f32> = std::env::var("MEDIAN_FIT").ok().map(|v| v.parse().expect("MEDIAN_FIT"));
    let map_gate: f32 = std::env::var("MEDIAN_MAP").map_or(-1.0, |v| v.parse().expect("MEDIAN_MAP"));
    // [estimate, median tvl1-plane, median exact] abs error sums; pixels; seen counts [tvl1-plane, exact].
    let mut fam: BTreeMap<String, ([f64; 4], f64, [f64; 3])> = BTreeMap::new();
    // Whole-frame PSNR gain over the estimate of the composites [kept, waived, exact], frames.
    let mut psnr_acc = [0.0f64; 4];
    // Per spread: the mean over sequences of align::lower_middle's whole-frame PSNR gain.
    let mut rule_all = [0.0f64; RULES.len()];
    let mut rule_seqs = 0.0f64;
    for (e, dir, cdir) in common::cached_sequences(&m, &root, split, &cache, max_seqs) {
        let s = common::Sequence::load(&dir, &cdir)?;
        let (nf, w, h) = (s.frames, s.width, s.height);
        let es = ImageFolder::open(cdir.join("estimate"))?;
        let df = ImageFolder::open(dir.join("diffuse"))?;
        let steps = s.plane_steps(&tp);
        let step = |a: usize, b: usize| if b > a { &steps[a].0.0 } else { &steps[b].1.0 };
        let plane = |a: usize, b: usize| if b > a { steps[a].0.1 } else { steps[b].1.1 };
        let (xf, xb) = &s.exact;
        let mut acc = ([0.0f64; 4], 0.0f64, [0.0f64; 3]);
        let mut rule = [0.0f64; RULES.len()];
        let mut rule_n = 0.0f64;
        for t in (0..nf).step_by(2) {
            let object = s.object(t)?;
            let saturated = common::saturated(&s.inputs[t]);
            // `MEDIAN_MASK=unsure`: the pixels the frame model's map raises (`motion::unsure`)
            // that are not saturated (`motion::saturated`), the waiver there too.
            let unsure_only = std::env::var("MEDIAN_MASK").is_ok_and(|v| v == "unsure");
            let mask: Vec<bool> = if unsure_only {
                (0..w * h).map(|i| object[i] && s.unsure[t][i] && !s.blind[t][i]).collect()
            } else {
                (0..w * h).map(|i| object[i] && saturated[i]).collect()
            };
            let waive_at: &[bool] = if unsure_only { &s.unsure[t] } else { &s.blind[t] };
            let npx = mask.iter().filter(|&&v| v).count();
            if npx < 16 {
                continue;
            }
            let est = es.read(t)?;
            let target = df.read(t)?;
            let js: Vec<usize> = (t.saturating_sub(8)..=(t + 8).min(nf - 1)).filter(|&j| j != t).collect();
            let warp = |j: usize, tj: &Field, ok: Vec<bool>| {
                let (rgb, inside) = align::warp(&s.inputs[j], tj);
                let blind_j = motion::saturated(rgb.data(), w, h);
                let ok: Vec<bool> = (0..w * h).map(|i| ok[i] && inside[i] && !blind_j[i]).collect();
                (rgb.data().to_vec(), ok)
            };
            let plane_c: Vec<_> = js
                .iter()
                .map(|&j| {
                    let tj = motion::chain_planes(t, j, step, plane, &s.blind[t]);
                    let jt = motion::chain_planes(j, t, step, plane, &s.blind[j]);
                    let ok = align::consistent(&tj, &jt);
                    warp(j, &tj, ok)
                })
                .collect();
            // The same flow, the forward-backward test waived where t is saturated: there the
            // backward flow j -> t lands in t's glare, where no step had data.
            // Per pixel: the neighbours in view through the waived checks, saturated or not.
            let mut waived_f: Vec<(Field, Vec<bool>)> = Vec::new();
            let waived_c: Vec<_> = js
                .iter()
                .map(|&j| {
                    let tj = motion::chain_planes(t, j, step, plane, &s.blind[t]);
                    let jt = motion::chain_planes(j, t, step, plane, &s.blind[j]);
                    // `MEDIAN_FIT=tol`: waived only in the regions whose ring the plane explains
                    // (`motion::plane_explained`).
                    let fitted: Option<Vec<bool>> = fit_tol.map(|tol| match motion::composed_plane(t, j, plane) {
                        Some(hm) => motion::plane_explained(&tj, &hm, waive_at, tol),
                        None => vec![false; w * h],
                    });
                    // `MEDIAN_PHOTO=tol`: waived only in the regions whose ring the plane carries
                    // onto j's estimate (`motion::plane_carries`).
                    let fitted = fitted.or_else(|| {
                        photo_tol.map(|tol| match motion::composed_plane(t, j, plane) {
                            Some(hm) => motion::plane_carries(&s.grey[t], &s.grey[j], &hm, waive_at, tol),
                            None => vec![false; w * h],
                        })
                    });
                    let ok: Vec<bool> = align::consistent(&tj, &jt)
                        .into_iter()
                        .zip(waive_at)
                        .enumerate()
                        .map(|(i, (c, &b))| c || (b && fitted.as_ref().is_none_or(|f| f[i])))
                        .collect();
                    let r = warp(j, &tj, ok.clone());
                    waived_f.push((tj, ok));
                    r
                })
                .collect();
            let exact_c: Vec<_> = js
                .iter()
                .map(|&j| {
                    let tj = align::chain(xf, xb, t, j);
                    let jt = align::chain(xf, xb, j, t);
                    let ok = align::exact_valid(&tj, &jt, &xf[t], &xb[t]);
                    warp(j, &tj, ok)
                })
                .collect();
            let (mp, sp) = lower_median(&plane_c, est.data(), &mask);
            let (mx, sx) = lower_median(&exact_c, est.data(), &mask);
            let (mw, sw) = lower_median(&waived_c, est.data(), &mask);
            let err = |img: &[f32]| -> f64 {
                (0..w * h)
                    .filter(|&i| mask[i])
                    .map(|i| {
                        (0..3)
                            .map(|c| (img[i * 3 + c] - target.data()[i * 3 + c]).abs() as f64)
                            .sum::<f64>()
                            / 3.0
                    })
                    .sum()
            };
            // As a method: the estimate with the lower median put in wherever t is saturated
            // (`motion::saturated`), whole-frame PSNR against the target.
            let psnr = |img: &[f32]| -> f64 {
                let mse = img.iter().zip(target.data()).map(|(a, b)| ((a - b) as f64).powi(2)).sum::<f64>() / img.len() as f64;
                10.0 * (1.0 / mse.max(1e-12)).log10()
            };
            let (cw, _) = lower_median(&waived_c, est.data(), &s.blind[t]);
            // `MEDIAN_ENCLOSED=1`: only in the saturated regions that touch no edge (`motion::enclosed`).
            // `MEDIAN_WHITE=1`: saturated in every channel (`motion::glare`), not in any.
            let sat_t = if std::env::var("MEDIAN_WHITE").is_ok() {
                motion::glare(s.inputs[t].data(), w, h)
            } else {
                s.blind[t].clone()
            };
            let under = if std::env::var("MEDIAN_ENCLOSED").is_ok() {
                motion::enclosed(&sat_t, w, h)
            } else {
                sat_t
            };
            // The rule as spade-infer runs it: `align::candidates` of the window +-8 (the
            // waived flow), then `align::glare_median` under `under`, put into the estimate.
            let view = |j: usize| align::View {
                input: s.inputs[j].data(),
                highlight: &s.maps[j].data,
            };
            let slots = align::window_slots(t, nf, 8, 8, |j, _| {
                let q = js.iter().position(|&x| x == j).expect("a neighbour in the window");
                Some(align::Neighbour {
                    view: view(j),
                    field: &waived_f[q].0,
                    valid: &waived_f[q].1,
                })
            });
            let cand = align::candidates((w, h), view(t), est.data(), &slots, (0, 0, w, h), 0.0);
            let under: Vec<bool> = (0..w * h)
                .map(|i| under[i] && (map_gate < 0.0 || s.maps[t].data[i] > map_gate))
                .collect();
            for (si, &(spread, cover, edge)) in RULES.iter().enumerate() {
                let gr = align::GlareRule { spread, cover, edge };
                let fill = align::glare_median(&cand, slots.len() + 1, (w, h), &under, &gr);
                let mut img = est.data().to_vec();
                for (i, c) in fill.iter().enumerate() {
                    if let Some(c) = c {
                        img[i * 3..i * 3 + 3].copy_from_slice(c);
                    }
                }
                rule[si] += psnr(&img) - psnr(est.data());
            }
            rule_n += 1.0;
            let (ck, _) = lower_median(&plane_c, est.data(), &s.blind[t]);
            let (cx, _) = lower_median(&exact_c, est.data(), &s.blind[t]);
            let pe = psnr(est.data());
            psnr_acc[0] += psnr(&ck) - pe;
            psnr_acc[1] += psnr(&cw) - pe;
            psnr_acc[2] += psnr(&cx) - pe;
            psnr_acc[3] += 1.0;
            acc.0[0] += err(est.data());
            acc.0[1] += err(&mp);
            acc.0[2] += err(&mx);
            acc.0[3] += err(&mw);
            acc.2[2] += (0..w * h).filter(|&i| mask[i] && sw[i]).count() as f64;
            acc.1 += npx as f64;
            acc.2[0] += (0..w * h).filter(|&i| mask[i] && sp[i]).count() as f64;
            acc.2[1] += (0..w * h).filter(|&i| mask[i] && sx[i]).count() as f64;
        }
        let family = e.scene.clone().unwrap_or_else(|| "-".into());
        if rule_n > 0.0 {
            println!(
                "{} {family}: whole-frame PSNR of align::glare_median over the estimate, rules (spread, cover, edge) {RULES:?}: {}",
                e.id,
                rule.iter().map(|r| format!("{:+.2}", r / rule_n)).collect::<Vec<_>>().join(" ")
            );
            for (a, r) in rule_all.iter_mut().zip(&rule) {
                *a += r / rule_n;
            }
            rule_seqs += 1.0;
        }
        if acc.1 > 0.0 {
            eprintln!(
                "{} {family}: saturated abs error estimate {:.4}, median tvl1-plane {:.4} (seen {:.0}%), median exact {:.4} (seen {:.0}%), median waived {:.4} (seen {:.0}%)",
                e.id,
                acc.0[0] / acc.1,
                acc.0[1] / acc.1,
                100.0 * acc.2[0] / acc.1,
                acc.0[2] / acc.1,
                100.0 * acc.2[1] / acc.1,
                acc.0[3] / acc.1,
                100.0 * acc.2[2] / acc.1
            );
        }
        let f = fam.entry(family).or_default();
        for k in 0..4 {
            f.0[k] += acc.0[k];
        }
        f.1 += acc.1;
        for k in 0..3 {
            f.2[k] += acc.2[k];
        }
    }
    println!(
        "| family, t's saturated object pixels | pixels | frame estimate | lower median, tvl1-plane | seen | lower median, exact flow | seen | lower median, tvl1-plane, no forward-backward test under t's glare | seen |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let mut all = ([0.0f64; 4], 0.0f64, [0.0f64; 3]);
    for (f, a) in &fam {
        println!(
            "| {f} | {} | {:.4} | {:.4} | {:.0}% | {:.4} | {:.0}% | {:.4} | {:.0}% |",
            a.1,
            a.0[0] / a.1,
            a.0[1] / a.1,
            100.0 * a.2[0] / a.1,
            a.0[2] / a.1,
            100.0 * a.2[1] / a.1,
            a.0[3] / a.1,
            100.0 * a.2[2] / a.1
        );
        for k in 0..4 {
            all.0[k] += a.0[k];
        }
        all.1 += a.1;
        for k in 0..3 {
            all.2[k] += a.2[k];
        }
    }
    println!(
        "align::glare_median under t's saturated pixels (motion::saturated; enclosed with MEDIAN_ENCLOSED), mean over {rule_seqs} sequences of the whole-frame PSNR gain over the estimate, rules (spread, cover, edge) {RULES:?}: {}",
        rule_all
            .iter()
            .map(|r| format!("{:+.2}", r / rule_seqs.max(1.0)))
            .collect::<Vec<_>>()
            .join(" ")
    );
    println!(
        "whole-frame PSNR over the frame estimate, the lower median put in wherever t is saturated (motion::saturated), {} frames: forward-backward test kept {:+.2} dB, waived under glare {:+.2} dB, exact flow {:+.2} dB",
        psnr_acc[3],
        psnr_acc[0] / psnr_acc[3].max(1.0),
        psnr_acc[1] / psnr_acc[3].max(1.0),
        psnr_acc[2] / psnr_acc[3].max(1.0)
    );
    println!(
        "| all | {} | {:.4} | {:.4} | {:.0}% | {:.4} | {:.0}% | {:.4} | {:.0}% |",
        all.1,
        all.0[0] / all.1,
        all.0[1] / all.1,
        100.0 * all.2[0] / all.1,
        all.0[2] / all.1,
        100.0 * all.2[1] / all.1,
        all.0[3] / all.1,
        100.0 * all.2[2] / all.1
    );
    Ok(())
}
