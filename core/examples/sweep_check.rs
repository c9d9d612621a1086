//! A data term under the centre's glare that needs no texture of the centre: the neighbours
//! themselves. Where frame t is saturated, `tvl1-plane`'s chain t -> j is corrected by a velocity
//! d per pixel, F_j + (j - t) d (the chain's error grows linearly with the offset, and the
//! exact motion is linear over +-4 frames within 0.6 px: bridge_check), with d the one of a grid
//! that makes the neighbours' estimates, sampled along the corrected trajectories where each
//! is not saturated itself, agree best with each other (their variance, summed over a box, plus
//! the centre's own pixels where it is not saturated). Scored against the dataset's exact flow on
//! t's saturated, trusted object pixels at t +- 1, 2, 4, 8. t every 2nd frame, the window +-8
//! (cut at the video's ends). `SWEEP=range,step,box,lambda` sets the search; `SWEEP_MISS=tau`
//! counts each neighbour sample that is saturated or out of view as a squared difference of tau
//! (without it a velocity that leaves few samples looks consistent); `SWEEP_UNSURE=1` leaves out
//! the neighbours' unsure pixels (`motion::unsure`), not only their saturated ones;
//! `SWEEP_EXACT=1` starts from the exact flow instead of the chain (the search must then keep it).
//! Needs the frame model's cache (scripts/aligned_cache.sh). Usage:
//! `cargo run --release -p spade-core --example sweep_check -- DATA [SPLIT] [CACHE] [SEQUENCES]`
use spade_core::align::{Field, Grey};
use spade_core::dataset::Manifest;
use spade_core::motion;
use spade_core::tvl1::TvL1Params;
use std::collections::BTreeMap;

mod common;

#[derive(Clone, Copy, Debug)]
struct Sweep {
    /// The velocity grid: -range..=range px per frame in both axes, at `step`.
    range: f32,
    step: f32,
    /// The box (radius) the agreement is summed over.
    radius: usize,
    /// Cost of a velocity: the box's variance + lambda |d|^2.
    lambda: f32,
}

/// The corrections d (u, v per pixel; zero outside `region`) for the centre `t`'s pixels in
/// `region`, given the chains `fields[k]` to frames `js[k]`.
fn sweep(t: usize, js: &[usize], fields: &[Field], grey: &[Grey], blind: &[Vec<bool>], region: &[bool], p: &Sweep) -> (Vec<f32>, Vec<f32>) {
    let (w, h) = (grey[t].width, grey[t].height);
    let wide = motion::dilate(region, w, h, p.radius);
    let pix: Vec<usize> = (0..w * h).filter(|&i| wide[i]).collect();
    let n_grid = (2.0 * p.range / p.step).round() as i32;
    let mut best = vec![(f32::INFINITY, 0.0f32, 0.0f32); w * h];
    let (mut s1, mut s2, mut cnt) = (vec![0.0f32; w * h], vec![0.0f32; w * h], vec![0.0f32; w * h]);
    let mut miss = vec![0.0f32; w * h];
    let tau: f32 = std::env::var("SWEEP_MISS").map_or(0.0, |v| v.parse().expect("SWEEP_MISS"));
    for gy in 0..=n_grid {
        for gx in 0..=n_grid {
            let (du, dv) = (-p.range + gx as f32 * p.step, -p.range + gy as f32 * p.step);
            for &i in &pix {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                let (mut a, mut b, mut n) = (0.0f32, 0.0f32, 0.0f32);
                if !blind[t][i] {
                    let g = grey[t].data[i];
                    a += g;
                    b += g * g;
                    n += 1.0;
                }
                for (k, &j) in js.iter().enumerate() {
                    let o = j as f32 - t as f32;
                    let (px, py) = (x + fields[k].u[i] + o * du, y + fields[k].v[i] + o * dv);
                    let (xi, yi) = (px.round(), py.round());
                    if xi < 0.0 || yi < 0.0 || xi > (w - 1) as f32 || yi > (h - 1) as f32 {
                        continue;
                    }
                    if blind[j][yi as usize * w + xi as usize] {
                        continue;
                    }
                    let g = grey[j].sample(px, py);
                    a += g;
                    b += g * g;
                    n += 1.0;
                }
                s1[i] = a;
                s2[i] = b;
                cnt[i] = n;
                miss[i] = (js.len() + 1) as f32 - n;
            }
            let r = p.radius as i64;
            for i in (0..w * h).filter(|&i| region[i]) {
                let (x, y) = ((i % w) as i64, (i / w) as i64);
                let (mut ssd, mut dof) = (0.0f32, 0.0f32);
                for yy in (y - r).max(0)..=(y + r).min(h as i64 - 1) {
                    for xx in (x - r).max(0)..=(x + r).min(w as i64 - 1) {
                        let q = yy as usize * w + xx as usize;
                        if cnt[q] >= 2.0 {
                            ssd += s2[q] - s1[q] * s1[q] / cnt[q];
                            dof += cnt[q] - 1.0;
                        }
                        if tau > 0.0 {
                            ssd += tau * miss[q];
                            dof += miss[q];
                        }
                    }
                }
                if dof < 8.0 {
                    continue;
                }
                let c = ssd / dof + p.lambda * (du * du + dv * dv);
                if c < best[i].0 {
                    best[i] = (c, du, dv);
                }
            }
        }
    }
    (best.iter().map(|b| b.1).collect(), best.iter().map(|b| b.2).collect())
}

const OFFSETS: [i64; 8] = [1, 2, 4, 8, -1, -2, -4, -8];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (root, split, cache, max_seqs) = common::split_args("sweep_check")?;
    let m = Manifest::load(&root)?;
    let tp = TvL1Params::default();
    let mut p = Sweep {
        range: 2.0,
        step: 0.25,
        radius: 3,
        lambda: 0.0,
    };
    if let Ok(v) = std::env::var("SWEEP") {
        let f: Vec<&str> = v.split(',').collect();
        p.range = f[0].parse()?;
        p.step = f[1].parse()?;
        p.radius = f[2].parse()?;
        p.lambda = f[3].parse()?;
    }
    // Per offset: [chain, swept] EPE sums, pairs.
    let mut acc = [([0.0f64; 2], 0usize); OFFSETS.len()];
    let mut fam: BTreeMap<String, ([f64; 2], usize)> = BTreeMap::new();
    for (e, dir, cdir) in common::cached_sequences(&m, &root, split, &cache, max_seqs) {
        let s = common::Sequence::load(&dir, &cdir)?;
        let (nf, w, h) = (s.frames, s.width, s.height);
        let steps = s.plane_steps(&tp);
        let step = |a: usize, b: usize| if b > a { &steps[a].0.0 } else { &steps[b].1.0 };
        let plane = |a: usize, b: usize| if b > a { steps[a].0.1 } else { steps[b].1.1 };
        let (xf, xb) = &s.exact;
        let mut seq = [0.0f64; 2];
        let mut seq_n = 0usize;
        for t in (0..nf).step_by(2) {
            if !s.blind[t].iter().any(|&b| b) {
                continue;
            }
            let object = s.object(t)?;
            let saturated = common::saturated(&s.inputs[t]);
            let js: Vec<usize> = (t.saturating_sub(8)..=(t + 8).min(nf - 1)).filter(|&j| j != t).collect();
            let fields: Vec<Field> = if std::env::var("SWEEP_EXACT").is_ok() {
                js.iter().map(|&j| spade_core::align::chain(xf, xb, t, j)).collect()
            } else {
                js.iter().map(|&j| motion::chain_planes(t, j, step, plane, &s.blind[t])).collect()
            };
            let mask = if std::env::var("SWEEP_UNSURE").is_ok() {
                &s.unsure
            } else {
                &s.blind
            };
            let (du, dv) = sweep(t, &js, &fields, &s.grey, mask, &s.blind[t], &p);
            for (o, &off) in OFFSETS.iter().enumerate() {
                let j = t as i64 + off;
                if j < 0 || j >= nf as i64 {
                    continue;
                }
                let j = j as usize;
                let k = js.iter().position(|&x| x == j).expect("in the window");
                let f0 = &fields[k];
                let f1 = Field {
                    u: f0.u.iter().zip(&du).map(|(a, d)| a + off as f32 * d).collect(),
                    v: f0.v.iter().zip(&dv).map(|(a, d)| a + off as f32 * d).collect(),
                    ..f0.clone()
                };
                let (exact, trusted) = common::exact_on_object(xf, xb, t, j, &object);
                let sat: Vec<bool> = (0..w * h).map(|i| trusted[i] && saturated[i]).collect();
                if sat.iter().filter(|&&v| v).count() < 16 {
                    continue;
                }
                let sc = [f0.epe(&exact, Some(&sat)), f1.epe(&exact, Some(&sat))];
                acc[o].0[0] += sc[0];
                acc[o].0[1] += sc[1];
                acc[o].1 += 1;
                if off == 8 {
                    seq[0] += sc[0];
                    seq[1] += sc[1];
                    seq_n += 1;
                }
            }
        }
        let family = e.scene.clone().unwrap_or_else(|| "-".into());
        if seq_n > 0 {
            eprintln!(
                "{} {family}: t + 8 saturated EPE chain {:.2} swept {:.2}",
                e.id,
                seq[0] / seq_n as f64,
                seq[1] / seq_n as f64
            );
        }
        let fe = fam.entry(family).or_default();
        fe.0[0] += seq[0];
        fe.0[1] += seq[1];
        fe.1 += seq_n;
    }
    println!("sweep: {p:?}");
    println!("| t -> t + o, saturated (px) | pairs | tvl1-plane chain | swept |");
    println!("|---|---|---|---|");
    for (o, off) in OFFSETS.iter().enumerate() {
        let (s, n) = acc[o];
        println!("| {off:+} | {n} | {:.2} | {:.2} |", s[0] / n.max(1) as f64, s[1] / n.max(1) as f64);
    }
    println!();
    println!("| family, t + 8, saturated (px) | pairs | tvl1-plane chain | swept |");
    println!("|---|---|---|---|");
    for (f, (s, c)) in &fam {
        println!(
            "| {f} | {c} | {:.2} | {:.2} |",
            s[0] / (*c).max(1) as f64,
            s[1] / (*c).max(1) as f64
        );
    }
    Ok(())
}
