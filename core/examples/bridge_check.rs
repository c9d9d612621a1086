//! Flow under the centre's glare bridged across time instead of filled across space: a pixel
//! that frame t's glare hides is often seen by t - k and t + k; TV-L1 between the frame model's
//! estimates of those two frames (where both see it, the data term holds), and the point's
//! position at t taken halfway along (the camera moves smoothly: linear over 2k frames), gives
//! the flow t -> t + k there with no texture of t at all (what frame interpolation does for a
//! missing middle frame). Per pixel the smallest k (1..4) whose two ends are not saturated.
//! Scored against the dataset's exact flow on t's saturated, trusted object pixels: the bridge
//! at each k, the bound of linear motion itself (the exact flow's own (t->t+k - t->t-k) / 2),
//! `tvl1-plane`'s chain and the plain chain; then the bridge composed with the chain from t + k
//! to t + 8 against `tvl1-plane` at t + 8. t every 2nd frame with t - 4 and t + 8 in the video.
//! Needs the frame model's cache (scripts/aligned_cache.sh). Usage:
//! `cargo run --release -p spade-core --example bridge_check -- DATA [SPLIT] [CACHE] [SEQUENCES]`
use spade_core::align::{self, Field};
use spade_core::dataset::Manifest;
use spade_core::motion;
use spade_core::tvl1::{self, TvL1Params};
use std::collections::BTreeMap;

mod common;

/// Bilinear sample of a field at (x, y), clamped to the border.
fn sample(f: &Field, x: f32, y: f32) -> (f32, f32) {
    let (w, h) = (f.width, f.height);
    let x = x.clamp(0.0, (w - 1) as f32);
    let y = y.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (ax, ay) = (x - x0 as f32, y - y0 as f32);
    let at = |c: &[f32]| {
        let top = c[y0 * w + x0] * (1.0 - ax) + c[y0 * w + x1] * ax;
        let bot = c[y1 * w + x0] * (1.0 - ax) + c[y1 * w + x1] * ax;
        top * (1.0 - ay) + bot * ay
    };
    (at(&f.u), at(&f.v))
}

/// The bridge: from `ab` (frame t - k to t + k) the flow t -> t + k, the point of t at p being
/// the q of t - k with q + ab(q) / 2 = p (fixed-point iterations), and where its two ends are
/// seen: q not `blind_a`, q + ab(q) not `blind_b`.
fn bridge(ab: &Field, blind_a: &[bool], blind_b: &[bool]) -> (Field, Vec<bool>) {
    let (w, h) = (ab.width, ab.height);
    let mut out = Field::zeros(w, h);
    let mut seen = vec![false; w * h];
    let at = |m: &[bool], x: f32, y: f32| {
        let (xi, yi) = (x.round(), y.round());
        if xi < 0.0 || yi < 0.0 || xi > (w - 1) as f32 || yi > (h - 1) as f32 {
            return None;
        }
        Some(m[yi as usize * w + xi as usize])
    };
    for y in 0..h {
        for x in 0..w {
            let (px, py) = (x as f32, y as f32);
            let (mut qx, mut qy) = (px, py);
            let mut d = (0.0, 0.0);
            for _ in 0..12 {
                d = sample(ab, qx, qy);
                qx = px - d.0 / 2.0;
                qy = py - d.1 / 2.0;
            }
            let i = y * w + x;
            out.u[i] = d.0 / 2.0;
            out.v[i] = d.1 / 2.0;
            seen[i] = at(blind_a, qx, qy) == Some(false) && at(blind_b, qx + d.0, qy + d.1) == Some(false);
        }
    }
    (out, seen)
}

const KS: [usize; 4] = [1, 2, 3, 4];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (root, split, cache, max_seqs) = common::split_args("bridge_check")?;
    let m = Manifest::load(&root)?;
    let tp = TvL1Params::default();
    // At t + k, per k: [bridge, linear bound, plane chain, plain chain] EPE sums, pairs.
    let mut at_k = [([0.0f64; 4], 0usize); KS.len()];
    // Per k over the saturated pixels whose bridge ends are seen: [bridge, plane chain] EPE
    // sums, pairs, share seen.
    let mut seen_k = [([0.0f64; 2], 0usize, 0.0f64); KS.len()];
    // At t + 8: [bridge-selected then chain, plane chain, plain chain, exact linear bridge then
    // exact chain] over the saturated pixels, plus the share bridged.
    let mut far = ([0.0f64; 4], 0usize, 0.0f64);
    let mut fam: BTreeMap<String, ([f64; 3], usize)> = BTreeMap::new();
    for (e, dir, cdir) in common::cached_sequences(&m, &root, split, &cache, max_seqs) {
        let s = common::Sequence::load(&dir, &cdir)?;
        let (nf, w, h) = (s.frames, s.width, s.height);
        let steps = s.plane_steps(&tp);
        let fwd = |a: usize, _b: usize| &steps[a].0.0;
        let (xf, xb) = &s.exact;
        let mut seq = [0.0f64; 3];
        let mut seq_n = 0usize;
        for t in (4..nf.saturating_sub(8)).step_by(2) {
            let object = s.object(t)?;
            let saturated = common::saturated(&s.inputs[t]);
            let (exact8, trusted8) = common::exact_on_object(xf, xb, t, t + 8, &object);
            let sat8: Vec<usize> = (0..w * h).filter(|&i| trusted8[i] && saturated[i]).collect();
            let mut bridged: Vec<(Field, Vec<bool>)> = Vec::new();
            for (ki, &k) in KS.iter().enumerate() {
                let ab = tvl1::estimate(
                    &s.grey[t - k],
                    &s.grey[t + k],
                    (Some(&s.conf[t - k]), Some(&s.conf[t + k])),
                    None,
                    &tp,
                );
                let (b, seen) = bridge(&ab, &s.blind[t - k], &s.blind[t + k]);
                let (exact, trusted) = common::exact_on_object(xf, xb, t, t + k, &object);
                let back = align::chain(xf, xb, t, t - k);
                let linear = Field {
                    u: exact.u.iter().zip(&back.u).map(|(a, b)| (a - b) / 2.0).collect(),
                    v: exact.v.iter().zip(&back.v).map(|(a, b)| (a - b) / 2.0).collect(),
                    ..exact.clone()
                };
                let plane = motion::chain_planes(t, t + k, fwd, |a, _| steps[a].0.1, &s.blind[t]);
                let plain = align::chain_by(t, t + k, fwd);
                let sat: Vec<bool> = (0..w * h).map(|i| trusted[i] && saturated[i]).collect();
                if sat.iter().filter(|&&v| v).count() >= 16 {
                    for (f, field) in [&b, &linear, &plane, &plain].into_iter().enumerate() {
                        at_k[ki].0[f] += field.epe(&exact, Some(&sat));
                    }
                    at_k[ki].1 += 1;
                    let both: Vec<bool> = (0..w * h).map(|i| sat[i] && seen[i]).collect();
                    let nb = both.iter().filter(|&&v| v).count();
                    seen_k[ki].2 += nb as f64 / sat.iter().filter(|&&v| v).count() as f64;
                    if nb >= 16 {
                        seen_k[ki].0[0] += b.epe(&exact, Some(&both));
                        seen_k[ki].0[1] += plane.epe(&exact, Some(&both));
                        seen_k[ki].1 += 1;
                    }
                }
                // To t + 8: the bridge, then the chain from t + k.
                let rest = align::chain_by(t + k, t + 8, fwd);
                bridged.push((align::compose(&b, &rest), seen));
            }
            if sat8.len() < 16 {
                continue;
            }
            let plane8 = motion::chain_planes(t, t + 8, fwd, |a, _| steps[a].0.1, &s.blind[t]);
            let plain8 = align::chain_by(t, t + 8, fwd);
            // Per pixel the smallest k whose ends are seen; else the plane chain.
            let mut chosen = plane8.clone();
            let mut n_bridged = 0usize;
            for &i in &sat8 {
                if let Some((f, _)) = bridged.iter().find(|(_, seen)| seen[i]) {
                    chosen.u[i] = f.u[i];
                    chosen.v[i] = f.v[i];
                    n_bridged += 1;
                }
            }
            let lin8 = {
                let k = 2;
                let e = align::chain(xf, xb, t, t + k);
                let b = align::chain(xf, xb, t, t - k);
                let lin = Field {
                    u: e.u.iter().zip(&b.u).map(|(a, b)| (a - b) / 2.0).collect(),
                    v: e.v.iter().zip(&b.v).map(|(a, b)| (a - b) / 2.0).collect(),
                    ..e.clone()
                };
                align::compose(&lin, &align::chain(xf, xb, t + k, t + 8))
            };
            let mask: Vec<bool> = {
                let mut v = vec![false; w * h];
                for &i in &sat8 {
                    v[i] = true;
                }
                v
            };
            let scores = [&chosen, &plane8, &plain8, &lin8].map(|f| f.epe(&exact8, Some(&mask)));
            for (a, b) in far.0.iter_mut().zip(&scores) {
                *a += b;
            }
            far.1 += 1;
            far.2 += n_bridged as f64 / sat8.len() as f64;
            for (a, b) in seq.iter_mut().zip(&scores) {
                *a += b;
            }
            seq_n += 1;
        }
        let family = e.scene.clone().unwrap_or_else(|| "-".into());
        if seq_n > 0 {
            eprintln!(
                "{} {family}: t + 8 saturated EPE bridged / plane chain / plain chain {}",
                e.id,
                seq.iter()
                    .map(|v| format!("{:.2}", v / seq_n as f64))
                    .collect::<Vec<_>>()
                    .join(" / ")
            );
        }
        let fe = fam.entry(family).or_default();
        for (a, b) in fe.0.iter_mut().zip(&seq) {
            *a += b;
        }
        fe.1 += seq_n;
    }
    println!(
        "| t -> t + k, saturated (px) | pairs | bridge t-k -> t+k (TV-L1 on the estimates) | linear motion, exact | tvl1-plane chain | plain chain |"
    );
    println!("|---|---|---|---|---|---|");
    for (ki, k) in KS.iter().enumerate() {
        let (s, n) = at_k[ki];
        let c: Vec<String> = s.iter().map(|v| format!("{:.2}", v / n.max(1) as f64)).collect();
        println!("| {k} | {n} | {} |", c.join(" | "));
    }
    println!();
    println!("| t -> t + k, saturated and seen at t - k and t + k (px) | share seen | pairs | bridge | tvl1-plane chain |");
    println!("|---|---|---|---|---|");
    for (ki, k) in KS.iter().enumerate() {
        let (s, n, share) = seen_k[ki];
        let pairs = at_k[ki].1.max(1) as f64;
        println!(
            "| {k} | {:.0}% | {n} | {:.2} | {:.2} |",
            100.0 * share / pairs,
            s[0] / n.max(1) as f64,
            s[1] / n.max(1) as f64
        );
    }
    println!();
    let n = far.1.max(1) as f64;
    println!(
        "t -> t + 8, saturated ({} pairs, {:.0}% of the pixels bridged): bridged then chained {:.2}, tvl1-plane {:.2}, plain chain {:.2}, exact linear bridge (k = 2) then exact chain {:.2} px",
        far.1,
        100.0 * far.2 / n,
        far.0[0] / n,
        far.0[1] / n,
        far.0[2] / n,
        far.0[3] / n
    );
    println!();
    println!("| family, t + 8, saturated (px) | pairs | bridged | tvl1-plane | plain chain |");
    println!("|---|---|---|---|---|");
    for (f, (s, c)) in &fam {
        let cells: Vec<String> = s.iter().map(|v| format!("{:.2}", v / (*c).max(1) as f64)).collect();
        println!("| {f} | {c} | {} |", cells.join(" | "));
    }
    Ok(())
}
