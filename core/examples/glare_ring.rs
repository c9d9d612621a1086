//! The flow under the centre's glare fitted as one plane, t to t + k directly, against
//! `--flow tvl1-plane`'s chain (the steps' dominant planes composed under t's saturated pixels):
//! - oracle: per 4-connected region of t's saturated pixels (`motion::saturated`, widened), the
//!   homography ([`motion::ransac`]) of the dataset's exact flow on the ring between `RING_IN`
//!   (2) and `RING_OUT` (20) px outside it (trusted, on the object): is the surface under the
//!   glare the ring's plane at all?
//! - the same homography of the chain's flow on the ring, and of one direct TV-L1 t -> t + k
//!   started from the chain with the data term silent where either frame is saturated;
//! - oracle: the least-squares affine field of the exact flow on the ring;
//! - the composed plane refined photometrically between the two estimates
//!   (`motion::photometric_plane`) over the whole frame, as is and kept only where the fit back
//!   undoes it (`motion::refined_planes`, what `--plane-refine` runs), and fitted within 48 px of
//!   each region only.
//!
//! End-point error against the exact flow over t's saturated object pixels where the exact flow
//! is trusted, and t + k's clean target warped into t there (blurred luma error: what a fusion
//! stage sees of a misalignment). Needs the frame model's cache (scripts/aligned_cache.sh). Usage:
//! `cargo run --release -p spade-core --example glare_ring -- DATA [SPLIT] [CACHE] [SEQUENCES]`
use spade_core::align::{self, Field};
use spade_core::dataset::Manifest;
use spade_core::motion::{self, Homography, RansacParams, Sample};
use spade_core::tvl1::{self, TvL1Params};

mod common;

const OFFSETS: [usize; 4] = [1, 2, 4, 8];
const NAMES: [&str; 8] = [
    "plane chain",
    "oracle: exact flow's ring homography",
    "chain's ring homography",
    "direct (silent) ring homography",
    "oracle: exact flow's ring affine (least squares)",
    "composed plane refined photometrically over the frame",
    "the same, kept where the fit back undoes it (--plane-refine)",
    "composed plane refined photometrically within 48 px of the region",
];

fn env_px(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// The samples of `f` on `ring` (a grid of 2 px).
fn ring_samples(f: &Field, ring: &[bool]) -> Vec<Sample> {
    let w = f.width;
    (0..ring.len())
        .filter(|&i| ring[i] && (i % w).is_multiple_of(2) && (i / w).is_multiple_of(2))
        .map(|i| Sample {
            x: (i % w) as f64,
            y: (i / w) as f64,
            u: f.u[i] as f64,
            v: f.v[i] as f64,
            w: 1.0,
        })
        .collect()
}

/// `out` under `region` moved by `h` (left where `None`).
fn apply(out: &mut Field, h: Option<&Homography>, region: &[usize]) {
    let Some(h) = h else { return };
    let w = out.width;
    for &i in region {
        let fb = (out.u[i], out.v[i]);
        (out.u[i], out.v[i]) = h.displacement((i % w) as f64, (i / w) as f64, fb);
    }
}

/// Least-squares affine flow fitted to `f` on `ring`, applied under `region`.
fn affine_region(out: &mut Field, f: &Field, ring: &[bool], region: &[usize]) {
    let w = f.width;
    let idx: Vec<usize> = (0..ring.len()).filter(|&i| ring[i]).collect();
    if idx.len() < 6 {
        return;
    }
    let mut ata = vec![0.0f64; 9];
    let (mut bu, mut bv) = (vec![0.0f64; 3], vec![0.0f64; 3]);
    let row = |i: usize| [1.0, (i % w) as f64 / w as f64, (i / w) as f64 / w as f64];
    for &i in &idx {
        let r = row(i);
        for a in 0..3 {
            for b in 0..3 {
                ata[a * 3 + b] += r[a] * r[b];
            }
            bu[a] += r[a] * f.u[i] as f64;
            bv[a] += r[a] * f.v[i] as f64;
        }
    }
    let (Some(pu), Some(pv)) = (motion::solve(&mut ata.clone(), &mut bu, 3), motion::solve(&mut ata, &mut bv, 3)) else {
        return;
    };
    for &i in region {
        let r = row(i);
        out.u[i] = r.iter().zip(&pu).map(|(a, b)| a * b).sum::<f64>() as f32;
        out.v[i] = r.iter().zip(&pv).map(|(a, b)| a * b).sum::<f64>() as f32;
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (root, split, cache, max_seqs) = common::split_args("glare_ring")?;
    let m = Manifest::load(&root)?;
    let tp = TvL1Params::default();
    let cheap = TvL1Params {
        min_side: 64,
        warps: 3,
        ..tp
    };
    let rp = RansacParams::default();
    let (rin, rout) = (env_px("RING_IN", 2), env_px("RING_OUT", 20));
    let mut acc = [[[0.0f64; 2]; NAMES.len()]; OFFSETS.len()];
    let mut n = [0usize; OFFSETS.len()];
    for (e, dir, cdir) in common::cached_sequences(&m, &root, split, &cache, max_seqs) {
        let seq = common::Sequence::load(&dir, &cdir)?;
        let (nf, w, h) = (seq.frames, seq.width, seq.height);
        let (xf, xb) = &seq.exact;
        let target = common::blurred_targets(&dir, nf)?;
        let (grey, conf, blind, maps) = (&seq.grey, &seq.conf, &seq.blind, &seq.maps);
        let silent = common::silent_where(conf, blind);
        let usable: Vec<Vec<bool>> = (0..nf).map(|t| motion::photo_usable(&blind[t], &maps[t].data)).collect();
        let steps = seq.plane_steps(&tp);
        let plane = |a: usize, b: usize| if b > a { steps[a].0.1 } else { steps[b].1.1 };
        let mut seq_sum = [[0.0f64; NAMES.len()]; OFFSETS.len()];
        let mut seq_n = [0usize; OFFSETS.len()];
        for t in (0..nf).step_by(4) {
            let object = seq.object(t)?;
            let saturated = common::saturated(&seq.inputs[t]);
            let regions = motion::regions(&blind[t], w, h);
            if regions.is_empty() {
                continue;
            }
            for (o, &k) in OFFSETS.iter().enumerate() {
                let j = t + k;
                if j >= nf {
                    continue;
                }
                let (exact, trusted) = common::exact_on_object(xf, xb, t, j, &object);
                let chain = motion::chain_planes(t, j, |a, _| &steps[a].0.0, |a, _| steps[a].0.1, &blind[t]);
                let direct = tvl1::estimate(&grey[t], &grey[j], (Some(&silent[t]), Some(&silent[j])), Some(&chain), &cheap);
                let composed = motion::composed_plane(t, j, plane);
                let global = composed.and_then(|h0| motion::photometric_plane(&grey[t], &grey[j], &h0, &usable[t], &usable[j]));
                let (kept, _) = motion::refined_planes(
                    &grey[t],
                    &grey[j],
                    (composed, motion::composed_plane(j, t, plane)),
                    (&usable[t], &usable[j]),
                    (&blind[t], &blind[j]),
                );
                let mut fields = vec![chain.clone(); NAMES.len()];
                for region in &regions {
                    let mut mask = vec![false; w * h];
                    for &i in region {
                        mask[i] = true;
                    }
                    let (inner, outer) = (motion::dilate(&mask, w, h, rin), motion::dilate(&mask, w, h, rout));
                    let ring: Vec<bool> = (0..w * h).map(|i| outer[i] && !inner[i] && !blind[t][i]).collect();
                    let ring_exact: Vec<bool> = (0..w * h).map(|i| ring[i] && trusted[i]).collect();
                    let fit = |f: &Field, r: &[bool]| motion::ransac(&ring_samples(f, r), &rp).map(|x| x.0);
                    apply(&mut fields[1], fit(&exact, &ring_exact).as_ref(), region);
                    apply(&mut fields[2], fit(&chain, &ring).as_ref(), region);
                    apply(&mut fields[3], fit(&direct, &ring).as_ref(), region);
                    affine_region(&mut fields[4], &exact, &ring_exact, region);
                    apply(&mut fields[5], global.as_ref(), region);
                    apply(&mut fields[6], kept.as_ref(), region);
                    let near = motion::dilate(&mask, w, h, 48);
                    let local_use: Vec<bool> = (0..w * h).map(|i| usable[t][i] && near[i]).collect();
                    let local = composed.and_then(|h0| motion::photometric_plane(&grey[t], &grey[j], &h0, &local_use, &usable[j]));
                    apply(&mut fields[7], local.as_ref(), region);
                }
                let idx: Vec<usize> = (0..w * h).filter(|&i| trusted[i] && saturated[i]).collect();
                for (f, field) in fields.iter().enumerate() {
                    let wp = align::warp_grey(&target[j], field);
                    for &i in &idx {
                        let d = (((field.u[i] - exact.u[i]).powi(2) + (field.v[i] - exact.v[i]).powi(2)) as f64).sqrt();
                        acc[o][f][0] += d;
                        acc[o][f][1] += (wp.data[i] - target[t].data[i]).abs() as f64;
                        seq_sum[o][f] += d;
                    }
                }
                n[o] += idx.len();
                seq_n[o] += idx.len();
            }
        }
        eprintln!(
            "{} {}: EPE under glare at +1/+2/+4/+8 (NAMES in order) {:?}",
            e.id,
            e.scene.as_deref().unwrap_or("-"),
            seq_sum
                .iter()
                .zip(&seq_n)
                .map(|(s, &c)| s
                    .iter()
                    .map(|v| format!("{:.2}", v / c.max(1) as f64))
                    .collect::<Vec<_>>()
                    .join("/"))
                .collect::<Vec<_>>()
        );
    }
    for (q, title) in [
        "EPE where t's input is saturated (px)",
        "t + k's target warped into t there, blurred luma error",
    ]
    .iter()
    .enumerate()
    {
        println!("\n{title}, ring {rin}-{rout} px");
        println!("| k | px | {} |", NAMES.join(" | "));
        println!("|---|---|{}", "---|".repeat(NAMES.len()));
        for (o, k) in OFFSETS.iter().enumerate() {
            let c = n[o].max(1) as f64;
            let cells: Vec<String> = (0..NAMES.len()).map(|f| format!("{:.4}", acc[o][f][q] / c)).collect();
            println!("| {k} | {} | {} |", n[o], cells.join(" | "));
        }
    }
    Ok(())
}
