//! Whether a surface point hidden by the centre frame's glare is seen, unsaturated, in a frame
//! on *each* side of it (t - k and t + k, k <= K), not only in some frame: the premise of
//! aligning under the glare by interpolating the point's track between two neighbours that see
//! it (its position at t from where t - k and t + k show it) instead of extrapolating the
//! flow around the glare. Along the dataset's exact flow, over the object pixels saturated in
//! every channel in the centre frame (`common::saturated`) where the exact flow is trusted; a
//! neighbour "sees" the point where its input at the warped position (nearest pixel) is not
//! saturated. Prints, per K, the share seen by some frame within +-K and the share seen on both
//! sides at the same k (and at any pair of k's). Usage:
//!
//! cargo run --release -p spade-core --example glare_pairs -- DATA [SPLIT] [CACHE] [SEQUENCES]
mod common;
use spade_core::dataset::Manifest;

const KS: [usize; 4] = [1, 2, 4, 8];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (root, split, cache, max_seqs) = common::split_args("glare_pairs")?;
    let m = Manifest::load(&root)?;
    // Per K: (pixels, seen by some frame, seen on both sides at one k, seen on both sides).
    let mut tot = [[0u64; 4]; KS.len()];
    for (e, dir, cdir) in common::cached_sequences(&m, &root, split, &cache, max_seqs) {
        let s = common::Sequence::load(&dir, &cdir)?;
        let (fwd, bwd) = (&s.exact.0, &s.exact.1);
        let sat: Vec<Vec<bool>> = s.inputs.iter().map(common::saturated).collect();
        let (w, h) = (s.width, s.height);
        let mut seq = [[0u64; 4]; KS.len()];
        for t in 0..s.frames {
            let object = s.object(t)?;
            let kmax = *KS.last().unwrap();
            // seen[k-1] = (before, after) per pixel: t - k / t + k shows it unsaturated.
            let mut seen: Vec<(Vec<bool>, Vec<bool>)> = Vec::with_capacity(kmax);
            let mut trusted_all = vec![true; w * h];
            for k in 1..=kmax {
                let mut side = |j: Option<usize>| -> Vec<bool> {
                    let Some(j) = j.filter(|&j| j < s.frames) else {
                        return vec![false; w * h];
                    };
                    let (f, trusted) = common::exact_on_object(fwd, bwd, t, j, &object);
                    (0..w * h)
                        .map(|i| {
                            let (x, y) = ((i % w) as f32 + f.u[i], (i / w) as f32 + f.v[i]);
                            let (xi, yi) = (x.round(), y.round());
                            let inside = xi >= 0.0 && yi >= 0.0 && (xi as usize) < w && (yi as usize) < h;
                            if k == 1 && !trusted[i] {
                                trusted_all[i] = false;
                            }
                            trusted[i] && inside && !sat[j][yi as usize * w + xi as usize]
                        })
                        .collect()
                };
                let before = side(t.checked_sub(k));
                let after = side(Some(t + k));
                seen.push((before, after));
            }
            for i in 0..w * h {
                if !(sat[t][i] && object[i] && trusted_all[i]) {
                    continue;
                }
                for (ki, &kk) in KS.iter().enumerate() {
                    let some = (0..kk).any(|k| seen[k].0[i] || seen[k].1[i]);
                    let same = (0..kk).any(|k| seen[k].0[i] && seen[k].1[i]);
                    let both = (0..kk).any(|k| seen[k].0[i]) && (0..kk).any(|k| seen[k].1[i]);
                    for (c, v) in [true, some, same, both].into_iter().enumerate() {
                        seq[ki][c] += v as u64;
                    }
                }
            }
        }
        let share = |r: &[u64; 4], c: usize| 100.0 * r[c] as f64 / r[0].max(1) as f64;
        println!(
            "{} ({} px): {}",
            e.id,
            seq[0][0],
            KS.iter()
                .enumerate()
                .map(|(ki, k)| format!(
                    "K{k} some {:.0}% same-k {:.0}% both {:.0}%",
                    share(&seq[ki], 1),
                    share(&seq[ki], 2),
                    share(&seq[ki], 3)
                ))
                .collect::<Vec<_>>()
                .join(" | ")
        );
        for ki in 0..KS.len() {
            for c in 0..4 {
                tot[ki][c] += seq[ki][c];
            }
        }
    }
    println!("| K | saturated object px | seen by some frame within +-K | on both sides at one k | on both sides |");
    println!("|---|---|---|---|---|");
    for (ki, k) in KS.iter().enumerate() {
        let r = &tot[ki];
        let p = |c: usize| 100.0 * r[c] as f64 / r[0].max(1) as f64;
        println!("| {k} | {} | {:.1}% | {:.1}% | {:.1}% |", r[0], p(1), p(2), p(3));
    }
    Ok(())
}
