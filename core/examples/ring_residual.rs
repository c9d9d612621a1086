//! Whether the plane `--plane-refine` moves a glare region by also explains the region's ring
//! photometrically, and whether that tells the neighbours whose content under the region helps
//! from those whose content hurts (SPADE-mini's white objects, where a stage pastes another part
//! of a turning object, against SPADE-2's glare over prints).
//!
//! Per enclosed white-glare region of frame t (every channel saturated, widened, touching no edge:
//! what the shipped stage's gate opens on) and neighbour j = t +- 1, 2, 4, 8, with H the plane
//! `--plane-refine` uses there (the composed plane refined, kept where the fit back undoes it):
//! - ring residual: mean |e_j(H x) - e_t(x)| over the ring 2-12 px outside the region where both
//!   estimates are usable for the fit (`motion::photo_usable`), e the frame model's estimates as
//!   luma, box-blurred with radius 1;
//! - ring contrast: the least ring residual of H shifted 3 px along either axis, less the ring
//!   residual of H (a ring without texture fits every shift alike);
//! - the region's own motion: the whole-pixel shift that best lays the region on frame j's white
//!   glare (its pixels landing on white, less those of its 2 px outside ring; searched within
//!   6 px beyond zero and H's displacement at its centroid), how far it is from H's displacement
//!   there, and its component along H's as a share of it (a glare that slides over the surface
//!   lags it; a white object moves with its outline); beside it, whether the region's motion or
//!   H's is the nearer to the exact flow's at the centroid (which of the two is the surface's);
//! - content error: mean |d_j(H x) - d_t(x)| under the region, d the clean targets (what the
//!   stage gets if it takes neighbour j there), against the estimate's own error |e_t - d_t|
//!   there: the neighbour *helps* where its content error is the smaller.
//!
//! Prints, over the pairs (region, neighbour) weighted by the region's pixels (and again by what
//! the neighbour's content gains or costs there: pixels times the difference of the two errors),
//! the share of the helping and of the hurting pairs whose ring residual exceeds each threshold,
//! whose ring contrast falls below each, and whose region's motion is off H's by more than each,
//! or along it by less than each share (pairs where H moves the centroid 1 px or less count as
//! not; their share is printed). Usage:
//! `cargo run --release -p spade-core --example ring_residual -- DATA [SPLIT] [CACHE] [SEQUENCES]`
use spade_core::align::{self, Grey};
use spade_core::dataset::Manifest;
use spade_core::motion;
use spade_core::tvl1::TvL1Params;

mod common;

const OFFSETS: [isize; 8] = [-8, -4, -2, -1, 1, 2, 4, 8];
const THRESHOLDS: [f64; 6] = [0.005, 0.01, 0.02, 0.03, 0.05, 0.08];
const CONTRASTS: [f64; 6] = [0.0, 0.002, 0.005, 0.01, 0.02, 0.04];

const DEVIATIONS: [f64; 6] = [0.5, 1.0, 2.0, 4.0, 8.0, 16.0];
const ALONG: [f64; 8] = [-0.5, 0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5];

/// One (region, neighbour) pair: its ring residual and ring contrast, how far the region's own
/// motion is from the plane's (pixels, and its component along the plane's displacement as a
/// share of it), whether the region's motion is the nearer of the two to the exact flow's, its
/// region's pixels (the weight) and whether the neighbour's content helps there.
struct Pair {
    residual: f64,
    contrast: f64,
    deviation: f64,
    along: f64,
    mask_is_truth: bool,
    weight: f64,
    /// The region's pixels times how much nearer (or farther) the neighbour's content is than the
    /// estimate: what taking it there gains (or costs).
    stake: f64,
    helps: bool,
}

/// The table of the share of the helping and of the hurting pairs' pixels where `cue` holds at
/// each threshold.
fn share_table(pairs: &[Pair], title: &str, thresholds: &[f64], cue: impl Fn(&Pair, f64) -> bool) {
    let share = |helps: bool, c: f64, weight: &dyn Fn(&Pair) -> f64| {
        let of = |p: &&Pair| p.helps == helps;
        let all: f64 = pairs.iter().filter(of).map(weight).sum();
        let hit: f64 = pairs.iter().filter(of).filter(|p| cue(p, c)).map(weight).sum();
        100.0 * hit / all.max(1e-12)
    };
    let (px, stake) = (|p: &Pair| p.weight, |p: &Pair| p.stake);
    println!("| {title} | helping pairs' px | hurting pairs' px | helping pairs' gain | hurting pairs' cost |");
    println!("|---|---|---|---|---|");
    for &c in thresholds {
        println!(
            "| {c} | {:.1}% | {:.1}% | {:.1}% | {:.1}% |",
            share(true, c, &px),
            share(false, c, &px),
            share(true, c, &stake),
            share(false, c, &stake)
        );
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (root, split, cache, max_seqs) = common::split_args("ring_residual")?;
    let m = Manifest::load(&root)?;
    let tp = TvL1Params::default();
    let mut pairs: Vec<Pair> = Vec::new();
    for (e, dir, cdir) in common::cached_sequences(&m, &root, split, &cache, max_seqs) {
        let seq = common::Sequence::load(&dir, &cdir)?;
        let (nf, w, h) = (seq.frames, seq.width, seq.height);
        let target = common::blurred_targets(&dir, nf)?;
        let est: Vec<Grey> = seq.grey.iter().map(|g| align::box_blur(g, 1)).collect();
        let usable: Vec<Vec<bool>> = (0..nf).map(|t| motion::photo_usable(&seq.blind[t], &seq.maps[t].data)).collect();
        let white: Vec<Vec<bool>> = (0..nf).map(|t| motion::glare(seq.inputs[t].data(), w, h)).collect();
        let steps = seq.plane_steps(&tp);
        let plane = |a: usize, b: usize| if b > a { steps[a].0.1 } else { steps[b].1.1 };
        let (mut seq_help, mut seq_hurt) = ((0.0, 0.0), (0.0, 0.0));
        // Under the regions, summed over the pairs: content error, the estimate's error, the
        // target's luma, and the pixels.
        let mut under = [0.0f64; 4];
        for t in (0..nf).step_by(4) {
            let regions = motion::regions(&motion::enclosed(&white[t], w, h), w, h);
            if regions.is_empty() {
                continue;
            }
            for &k in &OFFSETS {
                let j = t as isize + k;
                if j < 0 || j as usize >= nf {
                    continue;
                }
                let j = j as usize;
                let composed = motion::composed_plane(t, j, plane);
                let (kept, _) = motion::refined_planes(
                    &seq.grey[t],
                    &seq.grey[j],
                    (composed, motion::composed_plane(j, t, plane)),
                    (&usable[t], &usable[j]),
                    (&seq.blind[t], &seq.blind[j]),
                );
                let Some(hm) = kept else { continue };
                let exact_tj = align::chain(&seq.exact.0, &seq.exact.1, t, j);
                let land = |i: usize| -> Option<(f32, f32)> {
                    let (u, v) = hm.displacement((i % w) as f64, (i / w) as f64, (f32::NAN, f32::NAN));
                    let (x, y) = ((i % w) as f32 + u, (i / w) as f32 + v);
                    (x.is_finite() && y.is_finite() && x >= 0.0 && y >= 0.0 && x <= (w - 1) as f32 && y <= (h - 1) as f32).then_some((x, y))
                };
                for region in &regions {
                    let mut mask = vec![false; w * h];
                    for &i in region {
                        mask[i] = true;
                    }
                    let (inner, outer) = (motion::dilate(&mask, w, h, 2), motion::dilate(&mask, w, h, 12));
                    // The ring's residual under the plane, and under the plane shifted 3 px along
                    // each axis: a ring without texture fits every shift alike.
                    let ring: Vec<usize> = (0..w * h).filter(|&i| outer[i] && !inner[i] && usable[t][i]).collect();
                    let resid = |dx: f32, dy: f32| -> Option<f64> {
                        let (mut rs, mut rn) = (0.0f64, 0usize);
                        for &i in &ring {
                            if let Some((x, y)) = land(i) {
                                let (x, y) = (x + dx, y + dy);
                                if x < 0.0 || y < 0.0 || x > (w - 1) as f32 || y > (h - 1) as f32 {
                                    continue;
                                }
                                if usable[j][y.round() as usize * w + x.round() as usize] {
                                    rs += (est[j].sample(x, y) - est[t].data[i]).abs() as f64;
                                    rn += 1;
                                }
                            }
                        }
                        (rn >= 20).then(|| rs / rn as f64)
                    };
                    let Some(r0) = resid(0.0, 0.0) else { continue };
                    let shifted = [(3.0, 0.0), (-3.0, 0.0), (0.0, 3.0), (0.0, -3.0)]
                        .iter()
                        .filter_map(|&(dx, dy)| resid(dx, dy))
                        .fold(f64::INFINITY, f64::min);
                    let contrast = if shifted.is_finite() { shifted - r0 } else { 0.0 };
                    // The region's own motion (its white shape found again in frame j) against
                    // the plane's and the exact flow's displacement at its centroid.
                    let n = region.len() as f64;
                    let (cx, cy) = region
                        .iter()
                        .fold((0.0, 0.0), |(x, y), &i| (x + (i % w) as f64 / n, y + (i / w) as f64 / n));
                    let (pu, pv) = hm.displacement(cx, cy, (0.0, 0.0));
                    let (pu, pv) = (pu as f64, pv as f64);
                    let ci = cy.round() as usize * w + cx.round() as usize;
                    let (eu, ev) = (exact_tj.u[ci] as f64, exact_tj.v[ci] as f64);
                    // Not found again in frame j (a glare gone there): taken as moving with H.
                    let (sx, sy) =
                        motion::region_motion(region, &white[j], (w, h), (pu, pv)).unwrap_or((pu.round() as i64, pv.round() as i64));
                    let (sx, sy) = (sx as f64, sy as f64);
                    let deviation = ((sx - pu).powi(2) + (sy - pv).powi(2)).sqrt();
                    let p2 = pu * pu + pv * pv;
                    let along = if p2 > 1.0 { (sx * pu + sy * pv) / p2 } else { f64::NAN };
                    let mask_is_truth = (sx - eu).hypot(sy - ev) < (pu - eu).hypot(pv - ev);
                    let (mut ce, mut ee, mut cn, mut lum) = (0.0f64, 0.0f64, 0usize, 0.0f64);
                    for &i in region {
                        if let Some((x, y)) = land(i) {
                            ce += (target[j].sample(x, y) - target[t].data[i]).abs() as f64;
                            ee += (est[t].data[i] - target[t].data[i]).abs() as f64;
                            lum += target[t].data[i] as f64;
                            cn += 1;
                        }
                    }
                    if cn == 0 {
                        continue;
                    }
                    let (helps, wt) = (ce < ee, cn as f64);
                    pairs.push(Pair {
                        residual: r0,
                        contrast,
                        deviation,
                        along,
                        mask_is_truth,
                        weight: wt,
                        stake: (ee - ce).abs(),
                        helps,
                    });
                    for (u, v) in under.iter_mut().zip([ce, ee, lum, wt]) {
                        *u += v;
                    }
                    let s = if helps { &mut seq_help } else { &mut seq_hurt };
                    s.0 += r0 * wt;
                    s.1 += wt;
                }
            }
        }
        eprintln!(
            "{} {}: ring residual helping {:.4} ({:.0} px), hurting {:.4} ({:.0} px); under the glare: content error {:.4}, estimate's error {:.4}, target luma {:.3}",
            e.id,
            e.scene.as_deref().unwrap_or("-"),
            seq_help.0 / seq_help.1.max(1.0),
            seq_help.1,
            seq_hurt.0 / seq_hurt.1.max(1.0),
            seq_hurt.1,
            under[0] / under[3].max(1.0),
            under[1] / under[3].max(1.0),
            under[2] / under[3].max(1.0)
        );
    }
    let total = |helps: bool| pairs.iter().filter(|p| p.helps == helps).map(|p| p.weight).sum::<f64>();
    println!(
        "pairs (region, neighbour): {} ({:.0} px helping, {:.0} px hurting)",
        pairs.len(),
        total(true),
        total(false)
    );
    share_table(&pairs, "ring residual above", &THRESHOLDS, |p, c| p.residual > c);
    share_table(&pairs, "ring contrast below", &CONTRASTS, |p, c| p.contrast < c);
    share_table(&pairs, "region's motion off the plane's by more than (px)", &DEVIATIONS, |p, c| {
        p.deviation > c
    });
    share_table(
        &pairs,
        "region's motion along the plane's below (share; plane moving > 1 px)",
        &ALONG,
        |p, c| p.along < c,
    );
    share_table(&pairs, "plane moving 1 px or less (no share along it)", &[0.0], |p, _| {
        p.along.is_nan()
    });
    share_table(
        &pairs,
        "region's motion nearer the exact flow's than the plane's",
        &[0.0],
        |p, _| p.mask_is_truth,
    );
    Ok(())
}
