//! What the neighbours hold under the centre's glare, with no learning: on frame t's saturated
//! object pixels, the error against the clean target of the frame model's estimate, and of the
//! lower median of the neighbours' input colours within +-8 frames warped into t (where the warp
//! is forward-backward consistent, in view and not saturated in the neighbour), with
//! `tvl1-plane`'s flow and with the dataset's exact flow; the pixels no neighbour sees keep the
//! estimate. Also the share of those pixels some neighbour sees. t every 2nd frame.
//! Needs the frame model's cache (scripts/aligned_cache.sh). Usage:
//! `cargo run --release -p spade-core --example median_check -- DATA [SPLIT] [CACHE] [SEQUENCES]`
use spade_core::align::{self, Field};
use spade_core::dataset::Manifest;
use spade_core::folder::ImageFolder;
use spade_core::motion;
use spade_core::tvl1::{self, TvL1Params};
use std::collections::BTreeMap;

mod common;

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
    // [estimate, median tvl1-plane, median exact] abs error sums; pixels; seen counts [tvl1-plane, exact].
    let mut fam: BTreeMap<String, ([f64; 4], f64, [f64; 3])> = BTreeMap::new();
    for (e, dir, cdir) in common::cached_sequences(&m, &root, split, &cache, max_seqs) {
        let s = common::Sequence::load(&dir, &cdir)?;
        let (nf, w, h) = (s.frames, s.width, s.height);
        let es = ImageFolder::open(cdir.join("estimate"))?;
        let df = ImageFolder::open(dir.join("diffuse"))?;
        let view = |t: usize| motion::StepFrame {
            grey: &s.grey[t],
            conf: &s.conf[t],
            unsure: &s.unsure[t],
        };
        let steps: Vec<_> = (0..nf - 1)
            .map(|t| tvl1::plane_step(&view(t), &view(t + 1), (&s.blind[t], &s.blind[t + 1]), &tp))
            .collect();
        let step = |a: usize, b: usize| if b > a { &steps[a].0.0 } else { &steps[b].1.0 };
        let plane = |a: usize, b: usize| if b > a { steps[a].0.1 } else { steps[b].1.1 };
        let (xf, xb) = &s.exact;
        let mut acc = ([0.0f64; 4], 0.0f64, [0.0f64; 3]);
        for t in (0..nf).step_by(2) {
            let object = s.object(t)?;
            let saturated = common::saturated(&s.inputs[t]);
            let mask: Vec<bool> = (0..w * h).map(|i| object[i] && saturated[i]).collect();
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
            let waived_c: Vec<_> = js
                .iter()
                .map(|&j| {
                    let tj = motion::chain_planes(t, j, step, plane, &s.blind[t]);
                    let jt = motion::chain_planes(j, t, step, plane, &s.blind[j]);
                    let ok = align::consistent(&tj, &jt)
                        .into_iter()
                        .zip(&s.blind[t])
                        .map(|(c, &b)| c || b)
                        .collect();
                    warp(j, &tj, ok)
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
