//! Flow to far neighbours on SPADE-2, five ways against the dataset's exact flow: the exact flow
//! itself (its warping error is the floor), TV-L1 steps on the frame model's estimates chained
//! (`--flow tvl1`), the same with each glare region filled by its ring's plane (`--flow
//! tvl1-ring`: glare = `motion::unsure`, saturated input or the frame model's map above 0.2,
//! widened), the ring fill only where the input is saturated (widened the same), and that with the
//! saturated pixels of t taken by the dominant plane instead: per single step the homography RANSAC
//! finds in TV-L1's flow (forward-backward consistent, textured, not saturated), composed as
//! matrices to t + k. End-point error on the object (where the exact flow is trusted), on its
//! pixels unsure in t, on those saturated in t's input, and the blurred luma error of t + k's
//! target warped into t; per scene family and over all. Needs the frame model's cache
//! (scripts/aligned_cache.sh). Usage:
//! `cargo run --release -p spade-core --example plane_chain -- DATA [SPLIT] [CACHE] [SEQUENCES]`
use spade_core::align::{self, Field, Grey};
use spade_core::dataset::Manifest;
use spade_core::folder::ImageFolder;
use spade_core::motion::{self, Homography, RingParams};
use spade_core::tvl1::{self, StepFill, TvL1Params};
use std::collections::BTreeMap;

mod common;

const OFFSETS: [usize; 4] = [1, 2, 4, 8];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (root, split, cache, max_seqs) = common::split_args("plane_chain")?;
    let cache = cache.as_str();
    let m = Manifest::load(&root)?;
    let tp = TvL1Params::default();
    // family -> per offset, per field ([`NAMES`]): EPE sums over [object, unsure at t, saturated
    // at t] and their counts; the targets' warping error over the object.
    const NAMES: [&str; 5] = [
        "exact",
        "TV-L1 chained",
        "ring chained",
        "ring where saturated, chained",
        "the same, plane where saturated",
    ];
    type Acc = [[[f64; 4]; NAMES.len()]; OFFSETS.len()];
    let mut fam: BTreeMap<String, (Acc, [[usize; 3]; OFFSETS.len()])> = BTreeMap::new();
    for (e, dir, cdir) in common::cached_sequences(&m, &root, split, cache, max_seqs) {
        let sp = ImageFolder::open(dir.join("specular"))?;
        let mk = ImageFolder::open(dir.join("mask"))?;
        let es = ImageFolder::open(cdir.join("estimate"))?;
        let hl = ImageFolder::open(cdir.join("highlight"))?;
        let df = ImageFolder::open(dir.join("diffuse"))?;
        let nf = sp.len();
        let (xf, xb) = align::exact_steps(&dir, nf)?;
        let target: Vec<Grey> = (0..nf)
            .map(|t| df.read(t).map(|f| align::box_blur(&Grey::luma(&f), 1)))
            .collect::<Result<_, _>>()?;
        let grey: Vec<Grey> = (0..nf).map(|t| es.read(t).map(|f| Grey::luma(&f))).collect::<Result<_, _>>()?;
        let (maps, conf) = common::maps_and_confidence(&hl, nf)?;
        let (w, h) = (grey[0].width, grey[0].height);
        let inputs: Vec<_> = (0..nf).map(|t| sp.read(t)).collect::<Result<_, _>>()?;
        let unsure: Vec<Vec<bool>> = (0..nf).map(|t| motion::unsure(inputs[t].data(), &maps[t].data, w, h)).collect();
        // Unsure only where the input is saturated (widened as `motion::unsure` widens), not
        // where the frame model's map is merely raised.
        let sat_unsure: Vec<Vec<bool>> = (0..nf).map(|t| motion::saturated(inputs[t].data(), w, h)).collect();
        let view = |t: usize| motion::StepFrame {
            grey: &grey[t],
            conf: &conf[t],
            unsure: &unsure[t],
        };
        let sview = |t: usize| motion::StepFrame {
            grey: &grey[t],
            conf: &conf[t],
            unsure: &sat_unsure[t],
        };
        let plain: Vec<(Field, Field)> = (0..nf - 1)
            .map(|t| tvl1::step(&view(t), &view(t + 1), &tp, &StepFill::Plain))
            .collect();
        let ring: Vec<(Field, Field)> = (0..nf - 1)
            .map(|t| tvl1::step(&view(t), &view(t + 1), &tp, &StepFill::Rings(RingParams::default())))
            .collect();
        let sring: Vec<(Field, Field)> = (0..nf - 1)
            .map(|t| tvl1::step(&sview(t), &sview(t + 1), &tp, &StepFill::Rings(RingParams::default())))
            .collect();
        // Each step's dominant plane, fitted to plain TV-L1 outside the saturated pixels.
        let hom: Vec<Homography> = (0..nf - 1)
            .map(|t| motion::dominant_plane(&grey[t], &plain[t].0, &plain[t].1, &sat_unsure[t]).unwrap_or(Homography::IDENTITY))
            .collect();
        let family = e.scene.clone().unwrap_or_else(|| "-".into());
        let entry = fam
            .entry(family)
            .or_insert(([[[0.0; 4]; NAMES.len()]; OFFSETS.len()], [[0; 3]; OFFSETS.len()]));
        for t in (0..nf).step_by(4) {
            let object: Vec<bool> = mk.read(t)?.data().chunks_exact(3).map(|p| p[0] > 0.5).collect();
            let saturated = common::saturated(&inputs[t]);
            for (o, &k) in OFFSETS.iter().enumerate() {
                let j = t + k;
                if j >= nf {
                    continue;
                }
                let (exact, trusted) = common::exact_on_object(&xf, &xb, t, j, &object);
                let chained = align::chain_by(t, j, |a, _| &plain[a].0);
                let ringed = align::chain_by(t, j, |a, _| &ring[a].0);
                let sringed = align::chain_by(t, j, |a, _| &sring[a].0);
                let hybrid = motion::chain_planes(t, j, |a, _| &sring[a].0, |a, _| Some(hom[a]), &sat_unsure[t]);
                let idx: Vec<usize> = (0..w * h).filter(|&i| trusted[i]).collect();
                for (f, field) in [&exact, &chained, &ringed, &sringed, &hybrid].into_iter().enumerate() {
                    let wp = align::warp_grey(&target[j], field);
                    for &i in &idx {
                        let d = (((field.u[i] - exact.u[i]).powi(2) + (field.v[i] - exact.v[i]).powi(2)) as f64).sqrt();
                        entry.0[o][f][0] += d;
                        if unsure[t][i] {
                            entry.0[o][f][1] += d;
                        }
                        if saturated[i] {
                            entry.0[o][f][2] += d;
                        }
                        entry.0[o][f][3] += (wp.data[i] - target[t].data[i]).abs() as f64;
                    }
                }
                entry.1[o][0] += idx.len();
                entry.1[o][1] += idx.iter().filter(|&&i| unsure[t][i]).count();
                entry.1[o][2] += idx.iter().filter(|&&i| saturated[i]).count();
            }
        }
        eprintln!("{} {}", e.id, e.scene.as_deref().unwrap_or("-"));
    }
    // All families together too.
    let mut total: (Acc, [[usize; 3]; OFFSETS.len()]) = ([[[0.0; 4]; NAMES.len()]; OFFSETS.len()], [[0; 3]; OFFSETS.len()]);
    for (acc, n) in fam.values() {
        for (to, ao) in total.0.iter_mut().zip(acc) {
            for (tf, af) in to.iter_mut().zip(ao) {
                tf.iter_mut().zip(af).for_each(|(t, a)| *t += a);
            }
        }
        for (to, no) in total.1.iter_mut().zip(n) {
            to.iter_mut().zip(no).for_each(|(t, a)| *t += a);
        }
    }
    fam.insert("all".into(), total);
    let what = [
        "EPE on the object (px)",
        "EPE where t is unsure (glare, px)",
        "EPE where t's input is saturated (px)",
        "the targets of t + k warped into t, blurred luma error",
    ];
    for (q, title) in what.iter().enumerate() {
        println!("\n{title}, t -> t + k");
        println!("| family | k | px | {} |", NAMES.join(" | "));
        println!("|---|---|---|{}", "---|".repeat(NAMES.len()));
        for (f, (acc, n)) in &fam {
            for (o, k) in OFFSETS.iter().enumerate() {
                let c = n[o][if q == 3 { 0 } else { q }];
                let cells: Vec<String> = (0..NAMES.len()).map(|x| format!("{:.4}", acc[o][x][q] / c.max(1) as f64)).collect();
                println!("| {f} | {k} | {c} | {} |", cells.join(" | "));
            }
        }
    }
    Ok(())
}
