//! The glare regions' composed plane checked against the chain on their ring
//! (`chain_planes_checked` below) against `--flow tvl1-plane`'s chain as it is
//! (`motion::chain_planes`: the plane wherever t is saturated) and the chain without planes
//! (`align::chain_by`): end-point error against the dataset's exact flow on the object where that
//! is trusted and on its pixels saturated in t's input, t every 4th frame, t -> t + 1, 2, 4, 8;
//! per scene family at t + 8. `PLANE_TOL=px,rel` sets the check's tolerance.
//! Needs the frame model's cache (scripts/aligned_cache.sh). Usage:
//! `cargo run --release -p spade-core --example plane_check -- DATA [SPLIT] [CACHE] [SEQUENCES]`
use spade_core::align::Field;
use spade_core::align::{self, Grey};
use spade_core::dataset::Manifest;
use spade_core::motion::{self, Homography};
use spade_core::tvl1::{self, TvL1Params};
use std::collections::BTreeMap;

mod common;

/// How [`chain_planes_checked`] decides whether a glare region moves with the composed plane.
#[derive(Clone, Copy, Debug, PartialEq)]
struct PlaneCheck {
    /// The ring around a region: its pixels within this many of it, not blind themselves.
    ring: usize,
    /// The plane is kept where the median distance between its displacement and the chained
    /// field's on the ring is at most `tol_px` + `tol_rel` x the median length of the field there.
    tol_px: f32,
    tol_rel: f32,
}

impl Default for PlaneCheck {
    fn default() -> Self {
        PlaneCheck {
            ring: 6,
            tol_px: 1.0,
            tol_rel: 0.15,
        }
    }
}

/// As [`chain_planes`], the composed plane given to a glare region of `blind` only where the
/// first step's plane agrees with the first step's field on the region's ring ([`PlaneCheck`]): a
/// frame's dominant plane is often the background's (a table, a wall), not the surface of the
/// object under the glare, and moved by it a glare region on a bottle or a box follows the
/// background (on SPADE-2g train and val the plane chain is 70-139 px off under glare at t + 8 on
/// four of 43 sequences). The first step, not the chain: a single step's field on the ring is
/// within a pixel where the chain's has drifted. A region whose ring has no pixel keeps the chain.
fn chain_planes_checked<'a>(
    t: usize,
    j: usize,
    step: impl Fn(usize, usize) -> &'a Field,
    plane: impl Fn(usize, usize) -> Option<Homography>,
    blind: &[bool],
    check: &PlaneCheck,
) -> Field {
    let mut f = align::chain_by(t, j, &step);
    let path = motion::step_path(t, j);
    let Some(h) = motion::composed_plane(t, j, &plane) else { return f };
    let (Some(&first), (w, ht)) = (path.first(), (f.width, f.height)) else {
        return f;
    };
    let (Some(h1), f1) = (plane(first.0, first.1), step(first.0, first.1)) else {
        return f;
    };
    let median = |v: &mut Vec<f32>| {
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    for region in motion::regions(blind, w, ht) {
        let mut mark = vec![false; w * ht];
        for &i in &region {
            mark[i] = true;
        }
        // The ring: within `ring` of the region (a box over its bounding box), not blind.
        let (mut x0, mut y0, mut x1, mut y1) = (w, ht, 0, 0);
        for &i in &region {
            x0 = x0.min(i % w);
            x1 = x1.max(i % w);
            y0 = y0.min(i / w);
            y1 = y1.max(i / w);
        }
        let r = check.ring;
        let (bx0, by0, bx1, by1) = (
            x0.saturating_sub(r),
            y0.saturating_sub(r),
            (x1 + r).min(w - 1),
            (y1 + r).min(ht - 1),
        );
        let sub_w = bx1 - bx0 + 1;
        let sub_h = by1 - by0 + 1;
        let sub: Vec<bool> = (0..sub_w * sub_h).map(|k| mark[(by0 + k / sub_w) * w + bx0 + k % sub_w]).collect();
        let near = motion::dilate(&sub, sub_w, sub_h, r);
        let (mut dist, mut len) = (Vec::new(), Vec::new());
        for k in (0..sub_w * sub_h).filter(|&k| near[k]) {
            let i = (by0 + k / sub_w) * w + bx0 + k % sub_w;
            if blind[i] {
                continue;
            }
            let (u, v) = h1.displacement((i % w) as f64, (i / w) as f64, (f32::NAN, f32::NAN));
            if u.is_nan() {
                continue;
            }
            dist.push(((u - f1.u[i]).powi(2) + (v - f1.v[i]).powi(2)).sqrt());
            len.push((f1.u[i].powi(2) + f1.v[i].powi(2)).sqrt());
        }
        if dist.is_empty() || median(&mut dist) > check.tol_px + check.tol_rel * median(&mut len) {
            continue;
        }
        for &i in &region {
            let (u, v) = h.displacement((i % w) as f64, (i / w) as f64, (f.u[i], f.v[i]));
            f.u[i] = u;
            f.v[i] = v;
        }
    }
    f
}

const OFFSETS: [usize; 4] = [1, 2, 4, 8];
const NAMES: [&str; 6] = [
    "chain, no planes",
    "plane chain (tvl1-plane)",
    "plane chain, checked on the ring",
    "per glare region the one of the two whose warped estimate agrees better with t's on the ring",
    "oracle: per glare region the one of the two nearer the exact flow",
    "plane chain, bounded: per glare region the plane only where its median distance from the chain is within max(8 px, 0.75 x the chain's length)",
];

/// Per 4-connected region of `blind`: `plane` where its median distance from `chain` over the
/// region is within max(8 px, 0.75 x the median length of `chain` there), else `chain`.
fn bounded(chain: &Field, plane: &Field, blind: &[bool]) -> Field {
    let (w, h) = (chain.width, chain.height);
    let mut out = chain.clone();
    let median = |mut v: Vec<f32>| {
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    for region in motion::regions(blind, w, h) {
        let d = median(
            region
                .iter()
                .map(|&i| ((plane.u[i] - chain.u[i]).powi(2) + (plane.v[i] - chain.v[i]).powi(2)).sqrt())
                .collect(),
        );
        let len = median(region.iter().map(|&i| (chain.u[i].powi(2) + chain.v[i].powi(2)).sqrt()).collect());
        if d <= 8.0f32.max(0.75 * len) {
            for &i in &region {
                out.u[i] = plane.u[i];
                out.v[i] = plane.v[i];
            }
        }
    }
    out
}

/// Per 4-connected region of `blind`, `a` or `b` (`b` where `a` has no ring): whichever warps
/// `src` into `dst` with the smaller mean absolute difference over the region's ring (within
/// `ring` px, not blind), or with `exact`, whichever is nearer it on the region.
fn choose_regions((a, b): (&Field, &Field), (src, dst): (&Grey, &Grey), blind: &[bool], ring: usize, exact: Option<&Field>) -> Field {
    let (w, h) = (dst.width, dst.height);
    let (wa, wb) = (align::warp_grey(src, a), align::warp_grey(src, b));
    let mut out = a.clone();
    for region in motion::regions(blind, w, h) {
        let mut mark = vec![false; w * h];
        for &i in &region {
            mark[i] = true;
        }
        let near = motion::dilate(&mark, w, h, ring);
        let (mut da, mut db) = (0.0f64, 0.0f64);
        match exact {
            Some(x) => {
                for &i in &region {
                    da += (((a.u[i] - x.u[i]).powi(2) + (a.v[i] - x.v[i]).powi(2)) as f64).sqrt();
                    db += (((b.u[i] - x.u[i]).powi(2) + (b.v[i] - x.v[i]).powi(2)) as f64).sqrt();
                }
            }
            None => {
                for i in (0..w * h).filter(|&i| near[i] && !blind[i]) {
                    da += (wa.data[i] - dst.data[i]).abs() as f64;
                    db += (wb.data[i] - dst.data[i]).abs() as f64;
                }
            }
        }
        if db < da {
            for &i in &region {
                out.u[i] = b.u[i];
                out.v[i] = b.v[i];
            }
        }
    }
    out
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (root, split, cache, max_seqs) = common::split_args("plane_check")?;
    let m = Manifest::load(&root)?;
    let tp = TvL1Params::default();
    let mut check = PlaneCheck::default();
    if let Ok(v) = std::env::var("PLANE_TOL") {
        let (a, b) = v.split_once(',').ok_or("PLANE_TOL=px,rel")?;
        check.tol_px = a.parse()?;
        check.tol_rel = b.parse()?;
    }
    // Per offset, per field: EPE sums over [object, saturated]; pair counts [object, saturated].
    let mut acc = [[[0.0f64; 2]; NAMES.len()]; OFFSETS.len()];
    let mut n = [[0usize; 2]; OFFSETS.len()];
    // Per family at t + 8: saturated EPE sums per field, pairs.
    let mut fam: BTreeMap<String, ([f64; NAMES.len()], usize)> = BTreeMap::new();
    for (e, dir, cdir) in common::cached_sequences(&m, &root, split, &cache, max_seqs) {
        let seq_data = common::Sequence::load(&dir, &cdir)?;
        let common::Sequence {
            frames: nf,
            width: w,
            height: h,
            inputs,
            grey,
            conf,
            unsure,
            blind,
            exact: (xf, xb),
            ..
        } = &seq_data;
        let (nf, w, h) = (*nf, *w, *h);
        let view = |t: usize| motion::StepFrame {
            grey: &grey[t],
            conf: &conf[t],
            unsure: &unsure[t],
        };
        let steps: Vec<_> = (0..nf - 1)
            .map(|t| tvl1::plane_step(&view(t), &view(t + 1), (&blind[t], &blind[t + 1]), &tp))
            .collect();
        let mut seq = [[0.0f64; NAMES.len()]; 1];
        let mut seq_n = 0usize;
        for t in (0..nf).step_by(4) {
            let object = seq_data.object(t)?;
            let saturated = common::saturated(&inputs[t]);
            for (o, &k) in OFFSETS.iter().enumerate() {
                let j = t + k;
                if j >= nf {
                    continue;
                }
                let (exact, trusted) = common::exact_on_object(xf, xb, t, j, &object);
                let plain = align::chain_by(t, j, |a, _| &steps[a].0.0);
                let plane = motion::chain_planes(t, j, |a, _| &steps[a].0.0, |a, _| steps[a].0.1, &blind[t]);
                let checked = chain_planes_checked(t, j, |a, _| &steps[a].0.0, |a, _| steps[a].0.1, &blind[t], &check);
                let chosen = choose_regions((&plain, &plane), (&grey[j], &grey[t]), &blind[t], 12, None);
                let oracle = choose_regions((&plain, &plane), (&grey[j], &grey[t]), &blind[t], 12, Some(&exact));
                let bound = bounded(&plain, &plane, &blind[t]);
                let idx: Vec<usize> = (0..w * h).filter(|&i| trusted[i]).collect();
                let sat: Vec<usize> = idx.iter().copied().filter(|&i| saturated[i]).collect();
                for (f, field) in [&plain, &plane, &checked, &chosen, &oracle, &bound].into_iter().enumerate() {
                    let epe = |set: &[usize]| {
                        set.iter()
                            .map(|&i| (((field.u[i] - exact.u[i]).powi(2) + (field.v[i] - exact.v[i]).powi(2)) as f64).sqrt())
                            .sum::<f64>()
                            / set.len().max(1) as f64
                    };
                    if idx.len() >= 100 {
                        acc[o][f][0] += epe(&idx);
                    }
                    if sat.len() >= 16 {
                        acc[o][f][1] += epe(&sat);
                        if k == 8 {
                            seq[0][f] += epe(&sat);
                        }
                    }
                }
                n[o][0] += (idx.len() >= 100) as usize;
                n[o][1] += (sat.len() >= 16) as usize;
                seq_n += (k == 8 && sat.len() >= 16) as usize;
            }
        }
        let family = e.scene.clone().unwrap_or_else(|| "-".into());
        if seq_n > 0 {
            eprintln!(
                "{} {family}: t + 8 saturated EPE {}",
                e.id,
                seq[0]
                    .iter()
                    .map(|s| format!("{:.2}", s / seq_n as f64))
                    .collect::<Vec<_>>()
                    .join(" / ")
            );
        }
        let fe = fam.entry(family).or_default();
        for (a, b) in fe.0.iter_mut().zip(&seq[0]) {
            *a += b;
        }
        fe.1 += seq_n;
    }
    println!(
        "check: ring {} px, tolerance {} px + {} x the field's length",
        check.ring, check.tol_px, check.tol_rel
    );
    println!(
        "| t -> t + k | {} |",
        NAMES.map(|s| format!("{s}: object / saturated (px)")).join(" | ")
    );
    println!("|---|{}", "---|".repeat(NAMES.len()));
    for (o, k) in OFFSETS.iter().enumerate() {
        let cells: Vec<String> = (0..NAMES.len())
            .map(|f| {
                format!(
                    "{:.2} / {:.2}",
                    acc[o][f][0] / n[o][0].max(1) as f64,
                    acc[o][f][1] / n[o][1].max(1) as f64
                )
            })
            .collect();
        println!("| {k} ({} / {} pairs) | {} |", n[o][0], n[o][1], cells.join(" | "));
    }
    println!();
    println!("| family, t + 8, saturated (px) | pairs | {} |", NAMES.join(" | "));
    println!("|---|---|{}", "---|".repeat(NAMES.len()));
    for (f, (s, c)) in &fam {
        let cells: Vec<String> = s.iter().map(|v| format!("{:.2}", v / (*c).max(1) as f64)).collect();
        println!("| {f} | {c} | {} |", cells.join(" | "));
    }
    Ok(())
}
