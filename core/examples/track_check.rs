//! The flow under the centre frame's glare tracked from the neighbour's side
//! ([`tracked_under_glare`]: each pixel a neighbour j shows unsaturated followed towards t
//! along `--flow tvl1-plane`'s single steps while it stays unsaturated, then carried on at its
//! last velocity) against `tvl1-plane`'s own chain (`motion::chain_planes`), scored on the
//! dataset's exact flow: end-point error at t -> t +- k (k = 1, 2, 4, 8) over t's saturated,
//! trusted object pixels, over those of them that j sees unsaturated (where the flow matters:
//! only there does j's pixel enter the fusion), and the share of those the tracks reach. t every
//! 2nd frame. Needs the frame model's cache (scripts/aligned_cache.sh). Usage:
//! `cargo run --release -p spade-core --example track_check -- DATA [SPLIT] [CACHE] [SEQUENCES]`
use spade_core::align::Field;
use spade_core::dataset::Manifest;
use spade_core::motion;
use spade_core::tvl1::TvL1Params;

mod common;

const OFFSETS: [usize; 4] = [1, 2, 4, 8];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (root, split, cache, max_seqs) = common::split_args("track_check")?;
    let m = Manifest::load(&root)?;
    let tp = TvL1Params::default();
    // Per offset: [chain, tracked] EPE sums over all saturated / seen-by-j; counts; tracked count.
    let mut all = [[0.0f64; 2]; OFFSETS.len()];
    let mut seen = [[0.0f64; 2]; OFFSETS.len()];
    let mut n = [[0usize; 3]; OFFSETS.len()];
    for (e, dir, cdir) in common::cached_sequences(&m, &root, split, &cache, max_seqs) {
        let s = common::Sequence::load(&dir, &cdir)?;
        let ps = s.plane_steps(&tp);
        let step = |a: usize, b: usize| -> &Field { if b > a { &ps[a].0.0 } else { &ps[b].1.0 } };
        let plane = |a: usize, b: usize| if b > a { ps[a].0.1 } else { ps[b].1.1 };
        let sat: Vec<Vec<bool>> = s.inputs.iter().map(common::saturated).collect();
        let (w, nf) = (s.width, s.frames);
        let mut seq = [[0.0f64; 2]; OFFSETS.len()];
        let mut seq_n = [0usize; OFFSETS.len()];
        for t in (0..nf).step_by(2) {
            let object = s.object(t)?;
            for (ki, &k) in OFFSETS.iter().enumerate() {
                for j in [t.checked_sub(k), Some(t + k).filter(|&j| j < nf)].into_iter().flatten() {
                    let (exact, trusted) = common::exact_on_object(&s.exact.0, &s.exact.1, t, j, &object);
                    let base = motion::chain_planes(t, j, step, plane, &s.blind[t]);
                    let (tracked, hit) = tracked_under_glare((t, j, nf), step, |m| &s.blind[m], &base);
                    for i in 0..w * s.height {
                        if !(sat[t][i] && trusted[i]) {
                            continue;
                        }
                        let err = |f: &Field| ((f.u[i] - exact.u[i]).powi(2) + (f.v[i] - exact.v[i]).powi(2)).sqrt() as f64;
                        let (eb, et) = (err(&base), err(&tracked));
                        all[ki][0] += eb;
                        all[ki][1] += et;
                        n[ki][0] += 1;
                        let (x, y) = ((i % w) as f32 + exact.u[i], (i / w) as f32 + exact.v[i]);
                        let (xi, yi) = (x.round(), y.round());
                        let in_view = xi >= 0.0 && yi >= 0.0 && (xi as usize) < w && (yi as usize) < s.height;
                        if in_view && !sat[j][yi as usize * w + xi as usize] {
                            seen[ki][0] += eb;
                            seen[ki][1] += et;
                            n[ki][1] += 1;
                            n[ki][2] += hit[i] as usize;
                            if k == 8 {
                                seq[ki][0] += eb;
                                seq[ki][1] += et;
                                seq_n[ki] += 1;
                            }
                        }
                    }
                }
            }
        }
        let ki = OFFSETS.len() - 1;
        let c = seq_n[ki].max(1) as f64;
        println!(
            "{}: +-8 seen by j: chain {:.2} px, tracked {:.2} px ({} px)",
            e.id,
            seq[ki][0] / c,
            seq[ki][1] / c,
            seq_n[ki]
        );
    }
    println!("| k | saturated px | chain | tracked | seen by j | chain | tracked | reached by tracks |");
    println!("|---|---|---|---|---|---|---|---|");
    for (ki, k) in OFFSETS.iter().enumerate() {
        let (a, b) = (n[ki][0].max(1) as f64, n[ki][1].max(1) as f64);
        println!(
            "| {k} | {} | {:.2} | {:.2} | {} | {:.2} | {:.2} | {:.0}% |",
            n[ki][0],
            all[ki][0] / a,
            all[ki][1] / a,
            n[ki][1],
            seen[ki][0] / b,
            seen[ki][1] / b,
            100.0 * n[ki][2] as f64 / b
        );
    }
    Ok(())
}

/// The flow from frame `t` to frame `j` under `t`'s glare taken from the neighbour's side: every
/// pixel q of `j` that `j` shows unsaturated (`blind(j)` false) is tracked towards `t` along the
/// single steps (`step(a, b)`, a -> b = a +- 1) while each landing is unsaturated, and from the
/// last such frame m carried on to `t` at its last velocity (the point's image motion over one
/// step, linear in time: the glare covers the same surface points in t +- 1 and t +- 2, where a
/// step's data term has nothing to match). Where the track lands on a pixel of `t` that is
/// `blind(t)`, q - P is splatted there (bilinear weights; `frames` in the video); a blind pixel of `t` that gathers a
/// weight of at least [`TRACK_MIN_WEIGHT`] takes the weighted mean, every other pixel keeps
/// `base` (the chain's flow t -> j). Returns the field and where it was tracked.
fn tracked_under_glare<'a>(
    (t, j, frames): (usize, usize, usize),
    step: impl Fn(usize, usize) -> &'a Field,
    blind: impl Fn(usize) -> &'a [bool],
    base: &Field,
) -> (Field, Vec<bool>) {
    assert_ne!(t, j, "tracked_under_glare: a frame to itself");
    let (w, h) = (base.width, base.height);
    let bt = blind(t);
    let mut out = base.clone();
    let mut hit = vec![false; w * h];
    if !bt.iter().any(|&b| b) {
        return (out, hit);
    }
    let toward = |m: usize| if t > m { m + 1 } else { m - 1 };
    let away = |m: usize| {
        if t > m {
            m.checked_sub(1)
        } else {
            Some(m + 1).filter(|&a| a < frames)
        }
    };
    let inside = |x: f32, y: f32| x >= -0.5 && y >= -0.5 && x <= w as f32 - 0.5 && y <= h as f32 - 0.5;
    let at = |m: &[bool], x: f32, y: f32| {
        let (xi, yi) = (
            x.round().clamp(0.0, (w - 1) as f32) as usize,
            y.round().clamp(0.0, (h - 1) as f32) as usize,
        );
        m[yi * w + xi]
    };
    let (mut sw, mut su, mut sv) = (vec![0.0f32; w * h], vec![0.0f32; w * h], vec![0.0f32; w * h]);
    let bj = blind(j);
    let steps_to_t = t.abs_diff(j);
    for (q, _) in bj.iter().enumerate().filter(|(_, b)| !**b) {
        let (qx, qy) = ((q % w) as f32, (q / w) as f32);
        let (mut x, mut y, mut m) = (qx, qy, j);
        // The velocity towards t: the last step taken, or before any the step from j away from
        // t reversed (both ends of it seen), or failing that the first step itself.
        let mut vel: Option<(f32, f32)> = None;
        if let Some(a) = away(j) {
            let (u, v) = step(j, a).sample(x, y);
            if inside(x + u, y + v) && !at(blind(a), x + u, y + v) {
                vel = Some((-u, -v));
            }
        }
        let mut left = steps_to_t;
        while left > 0 {
            let n = toward(m);
            let (u, v) = step(m, n).sample(x, y);
            let (nx, ny) = (x + u, y + v);
            if !inside(nx, ny) {
                break;
            }
            if n == t || at(blind(n), nx, ny) {
                if vel.is_none() {
                    vel = Some((u, v));
                }
                break;
            }
            (x, y, m, vel) = (nx, ny, n, Some((u, v)));
            left -= 1;
        }
        let Some((vu, vv)) = vel else { continue };
        let (px, py) = (x + left as f32 * vu, y + left as f32 * vv);
        if !inside(px, py) {
            continue;
        }
        // Bilinear splat of q - P onto t's blind pixels around P.
        let (x0, y0) = (px.floor(), py.floor());
        let (fx, fy) = (px - x0, py - y0);
        for (dx, dy, wt) in [
            (0, 0, (1.0 - fx) * (1.0 - fy)),
            (1, 0, fx * (1.0 - fy)),
            (0, 1, (1.0 - fx) * fy),
            (1, 1, fx * fy),
        ] {
            let (xi, yi) = (x0 as i64 + dx, y0 as i64 + dy);
            if xi < 0 || yi < 0 || xi >= w as i64 || yi >= h as i64 || wt <= 0.0 {
                continue;
            }
            let i = yi as usize * w + xi as usize;
            if !bt[i] {
                continue;
            }
            sw[i] += wt;
            su[i] += wt * (qx - px);
            sv[i] += wt * (qy - py);
        }
    }
    for i in 0..w * h {
        if bt[i] && sw[i] >= TRACK_MIN_WEIGHT {
            out.u[i] = su[i] / sw[i];
            out.v[i] = sv[i] / sw[i];
            hit[i] = true;
        }
    }
    (out, hit)
}

/// The least splatted weight at which [`tracked_under_glare`] replaces the chain's flow (a
/// quarter of one track's).
const TRACK_MIN_WEIGHT: f32 = 0.25;
