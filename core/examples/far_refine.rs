//! Flow to far neighbours, the chain corrected: `--flow tvl1-plane`'s flow from t to t + k (TV-L1
//! steps on the frame model's estimates, ring planes where the input is saturated, the steps'
//! dominant planes composed under t's saturated pixels: `tvl1::plane_step`, `motion::chain_planes`)
//! against
//! - the chain as the prior of one direct TV-L1 estimate t -> t + k (`tvl1::estimate` with
//!   `prior`: the total variation of the difference from the chain; 3 levels, 3 warps), with the
//!   data term silent where either frame's input is saturated, and as is;
//! - per pixel the one of the chain and the direct estimate whose warp of t + k's estimate agrees
//!   better with t's (box-blurred, radius 3), the chain where t is saturated;
//! - two oracles that read the exact flow: the same choice made by the targets, and the chain plus
//!   the affine field that best fits its error on the object (how much of the error is global).
//!
//! End-point error against the dataset's exact flow on the object where that is trusted and on its
//! pixels saturated in t's input, the blurred luma error of t + k's target warped into t over the
//! same two sets (what a fusion stage sees of a misalignment), and milliseconds per estimate.
//! `FAR_SOURCE=input|target`: the flows on the input frames or on the clean targets instead of
//! the estimates (the data term still weighed by 1 - the frame model's map); `FAR_CONF=unsure|map0.05`:
//! the data term silent wherever t is unsure (`motion::unsure`) or its map exceeds 0.05 (widened).
//! Needs the frame model's cache (scripts/aligned_cache.sh). Usage:
//! `cargo run --release -p spade-core --example far_refine -- DATA [SPLIT] [CACHE] [SEQUENCES]`
use spade_core::align::{self, Field, Grey};
use spade_core::dataset::Manifest;
use spade_core::folder::ImageFolder;
use spade_core::motion::{self, Homography};
use spade_core::tvl1::{self, TvL1Params};
use std::time::Instant;

mod common;

const OFFSETS: [usize; 4] = [1, 2, 4, 8];
const NAMES: [&str; 7] = [
    "plane chain",
    "chain + direct (3 levels, 3 warps), data term silent where saturated",
    "chain + direct (3 levels, 3 warps)",
    "per pixel the one of chain and chain + direct whose warped estimate agrees with t's (box r 3), the chain where saturated",
    "the chain + an affine correction fitted photometrically to the estimates within 32 px of t's saturated pixels (Gauss-Newton, Tukey weights), applied there",
    "oracle: per pixel the one whose warped target agrees with t's (box r 3)",
    "oracle: the chain + its least-squares affine correction",
];

/// `f` plus the affine field (du = p0 + p1 x + p2 y, dv = p3 + p4 x + p5 y, x and y centred and
/// divided by the width) that minimises the Tukey-weighted photometric residual |b(x + f + d) -
/// a(x)| over `use_`: Gauss-Newton, 8 iterations on both frames box-blurred with radius 6, then 8
/// with radius 2 (the wider blur first, for the capture range).
fn photometric_affine(a: &Grey, b: &Grey, f: &Field, use_: &[bool]) -> Field {
    let (w, h) = (a.width, a.height);
    let (cx, cy, sc) = (w as f32 / 2.0, h as f32 / 2.0, w as f32);
    let mut p = [0.0f64; 6];
    let field = |p: &[f64; 6]| {
        let mut g = f.clone();
        for i in 0..w * h {
            let (x, y) = (((i % w) as f32 - cx) / sc, ((i / w) as f32 - cy) / sc);
            g.u[i] += p[0] as f32 + p[1] as f32 * x + p[2] as f32 * y;
            g.v[i] += p[3] as f32 + p[4] as f32 * x + p[5] as f32 * y;
        }
        g
    };
    for r in [6usize, 2] {
        let (ba, bb) = (align::box_blur(a, r), align::box_blur(b, r));
        let (gx, gy) = tvl1::gradient(&bb.data, w, h);
        let (gx, gy) = (Grey { data: gx, ..bb.clone() }, Grey { data: gy, ..bb.clone() });
        for _ in 0..8 {
            let g = field(&p);
            let (wb, wx, wy) = (align::warp_grey(&bb, &g), align::warp_grey(&gx, &g), align::warp_grey(&gy, &g));
            let inside = |i: usize| {
                let (x, y) = ((i % w) as f32 + g.u[i], (i / w) as f32 + g.v[i]);
                x >= 0.0 && y >= 0.0 && x <= (w - 1) as f32 && y <= (h - 1) as f32
            };
            let idx: Vec<usize> = (0..w * h).filter(|&i| use_[i] && inside(i)).collect();
            if idx.len() < 100 {
                return f.clone();
            }
            let res: Vec<f32> = idx.iter().map(|&i| wb.data[i] - ba.data[i]).collect();
            let mut absr: Vec<f32> = res.iter().map(|r| r.abs()).collect();
            absr.sort_by(f32::total_cmp);
            let c = (4.685 * 1.4826 * absr[absr.len() / 2]).max(1e-4);
            let (mut jtj, mut jtr) = (vec![0.0f64; 36], vec![0.0f64; 6]);
            for (&i, &r) in idx.iter().zip(&res) {
                let q = r / c;
                if q.abs() >= 1.0 {
                    continue;
                }
                let wt = ((1.0 - q * q) * (1.0 - q * q)) as f64;
                let (x, y) = (((i % w) as f32 - cx) / sc, ((i / w) as f32 - cy) / sc);
                let (ix, iy) = (wx.data[i], wy.data[i]);
                let jr = [ix, ix * x, ix * y, iy, iy * x, iy * y].map(|v| v as f64);
                for m in 0..6 {
                    for n in 0..6 {
                        jtj[m * 6 + n] += wt * jr[m] * jr[n];
                    }
                    jtr[m] += wt * jr[m] * r as f64;
                }
            }
            let Some(d) = motion::solve(&mut jtj, &mut jtr, 6) else { break };
            for (pm, dm) in p.iter_mut().zip(&d) {
                *pm -= dm;
            }
            if d[0].abs() + d[3].abs() < 1e-3 {
                break;
            }
        }
    }
    field(&p)
}

/// One direction of `tvl1::plane_step`: the field and its dominant plane.
type PlaneStep = (Field, Option<Homography>);

/// Per pixel the field of `a` or `b` whose warp of `src` into `dst` has the smaller absolute
/// difference from `dst`, box-blurred with radius `r`; `a` where `keep`.
fn choose(a: &Field, b: &Field, src: &Grey, dst: &Grey, r: usize, keep: &[bool]) -> Field {
    let diff = |f: &Field| {
        let wp = align::warp_grey(src, f);
        let d = Grey {
            data: wp.data.iter().zip(&dst.data).map(|(x, y)| (x - y).abs()).collect(),
            ..dst.clone()
        };
        align::box_blur(&d, r)
    };
    let (da, db) = (diff(a), diff(b));
    let mut out = a.clone();
    for (i, &k) in keep.iter().enumerate() {
        if !k && db.data[i] < da.data[i] {
            out.u[i] = b.u[i];
            out.v[i] = b.v[i];
        }
    }
    out
}

/// Oracle diagnostics of how much of the chain's error is global: `f` scaled by its
/// least-squares scale against `exact` over `idx`, and `f` plus the affine field
/// (a0 + a1 x + a2 y per component) that best fits `exact - f` there.
fn oracle_fits(f: &Field, exact: &Field, idx: &[usize]) -> (Field, Field) {
    let w = f.width;
    let (mut fe, mut ff) = (0.0f64, 0.0f64);
    // Normal equations of [1, x, y] (x, y centred and scaled for conditioning).
    let (cx, cy, sc) = (w as f64 / 2.0, f.height as f64 / 2.0, w as f64);
    let mut ata = [[0.0f64; 3]; 3];
    let (mut atu, mut atv) = ([0.0f64; 3], [0.0f64; 3]);
    for &i in idx {
        let (u, v, eu, ev) = (f.u[i] as f64, f.v[i] as f64, exact.u[i] as f64, exact.v[i] as f64);
        fe += u * eu + v * ev;
        ff += u * u + v * v;
        let r = [1.0, ((i % w) as f64 - cx) / sc, ((i / w) as f64 - cy) / sc];
        for a in 0..3 {
            for b in 0..3 {
                ata[a][b] += r[a] * r[b];
            }
            atu[a] += r[a] * (eu - u);
            atv[a] += r[a] * (ev - v);
        }
    }
    let s = if ff > 0.0 { (fe / ff) as f32 } else { 1.0 };
    let scaled = Field {
        u: f.u.iter().map(|u| u * s).collect(),
        v: f.v.iter().map(|v| v * s).collect(),
        ..f.clone()
    };
    let solve3 = |b: [f64; 3]| -> [f64; 3] {
        let m = ata;
        let det = |m: [[f64; 3]; 3]| {
            m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
        };
        let d = det(m);
        if d.abs() < 1e-12 {
            return [0.0; 3];
        }
        let mut out = [0.0; 3];
        for (c, o) in out.iter_mut().enumerate() {
            let mut mc = m;
            for r in 0..3 {
                mc[r][c] = b[r];
            }
            *o = det(mc) / d;
        }
        out
    };
    let (pu, pv) = (solve3(atu), solve3(atv));
    let mut affine = f.clone();
    for i in 0..f.u.len() {
        let (x, y) = (((i % w) as f64 - cx) / sc, ((i / w) as f64 - cy) / sc);
        affine.u[i] += (pu[0] + pu[1] * x + pu[2] * y) as f32;
        affine.v[i] += (pv[0] + pv[1] * x + pv[2] * y) as f32;
    }
    (scaled, affine)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (root, split, cache, max_seqs) = common::split_args("far_refine")?;
    let m = Manifest::load(&root)?;
    let tp = TvL1Params::default();
    let cheap = TvL1Params {
        min_side: 64,
        warps: 3,
        ..tp
    };
    // Per offset, per field: EPE sums over [object, saturated], the targets' warping error over
    // [object, saturated]; counts.
    let mut acc = [[[0.0f64; 4]; NAMES.len()]; OFFSETS.len()];
    let mut n = [[0usize; 2]; OFFSETS.len()];
    let mut ms = [0.0f64; NAMES.len()];
    let mut runs = [0usize; NAMES.len()];
    for (e, dir, cdir) in common::cached_sequences(&m, &root, split, &cache, max_seqs) {
        let seq = common::Sequence::load(&dir, &cdir)?;
        let (nf, w, h) = (seq.frames, seq.width, seq.height);
        let (xf, xb) = &seq.exact;
        let target = common::blurred_targets(&dir, nf)?;
        let df = ImageFolder::open(dir.join("diffuse"))?;
        // FAR_SOURCE=input: the flows on the input frames' luma instead of the frame model's
        // estimates (the data term still weighed by 1 - the frame model's map).
        // FAR_SOURCE=target: on the clean targets (what the flow would be without highlights and
        // camera artefacts).
        let grey: Vec<Grey> = match std::env::var("FAR_SOURCE").as_deref() {
            Ok("input") => seq.inputs.iter().map(Grey::luma).collect(),
            Ok("target") => (0..nf).map(|t| df.read(t).map(|f| Grey::luma(&f))).collect::<Result<_, _>>()?,
            _ => seq.grey.clone(),
        };
        let (maps, conf) = (&seq.maps, &seq.conf);
        let inputs = &seq.inputs;
        let unsure = &seq.unsure;
        // FAR_CONF=unsure: the data term silent wherever t is unsure (saturated or the map above
        // 0.2, widened); FAR_CONF=map0.05: wherever the map exceeds 0.05, widened the same.
        let silence = |t: usize, m: &[bool]| Grey {
            data: conf[t].data.iter().zip(m).map(|(&c, &b)| if b { 0.0 } else { c }).collect(),
            ..conf[t].clone()
        };
        let conf: Vec<Grey> = match std::env::var("FAR_CONF").as_deref() {
            Ok("unsure") => (0..nf).map(|t| silence(t, &unsure[t])).collect(),
            Ok("map0.05") => (0..nf)
                .map(|t| {
                    let raw: Vec<bool> = maps[t].data.iter().map(|&v| v > 0.05).collect();
                    silence(t, &motion::dilate(&raw, w, h, motion::UNSURE_WIDEN))
                })
                .collect(),
            _ => conf.clone(),
        };
        let blind = &seq.blind;
        // The confidence with the saturated pixels (widened) silent.
        let silent = common::silent_where(&conf, blind);
        let view = |t: usize| motion::StepFrame {
            grey: &grey[t],
            conf: &conf[t],
            unsure: &unsure[t],
        };
        let steps: Vec<(PlaneStep, PlaneStep)> = (0..nf - 1)
            .map(|t| tvl1::plane_step(&view(t), &view(t + 1), (&blind[t], &blind[t + 1]), &tp))
            .collect();
        let mut seq_sum = [[0.0f64; NAMES.len()]; OFFSETS.len()];
        for t in (0..nf).step_by(4) {
            let object = seq.object(t)?;
            let saturated = common::saturated(&inputs[t]);
            for (o, &k) in OFFSETS.iter().enumerate() {
                let j = t + k;
                if j >= nf {
                    continue;
                }
                let (exact, trusted) = common::exact_on_object(xf, xb, t, j, &object);
                let chain = motion::chain_planes(t, j, |a, _| &steps[a].0.0, |a, _| steps[a].0.1, &blind[t]);
                let mut timed = |f: usize, p: &TvL1Params, prior: Option<&Field>, (ca, cb): (&Grey, &Grey)| {
                    let s = Instant::now();
                    let r = tvl1::estimate(&grey[t], &grey[j], (Some(ca), Some(cb)), prior, p);
                    ms[f] += s.elapsed().as_secs_f64() * 1e3;
                    runs[f] += 1;
                    r
                };
                let refined_silent = timed(1, &cheap, Some(&chain), (&silent[t], &silent[j]));
                let idx: Vec<usize> = (0..w * h).filter(|&i| trusted[i]).collect();
                let (_, affine) = oracle_fits(&chain, &exact, &idx);
                let refined = timed(2, &cheap, Some(&chain), (&conf[t], &conf[j]));
                let chosen = choose(&chain, &refined, &grey[j], &grey[t], 3, &blind[t]);
                let oracle_choice = choose(&chain, &refined, &target[j], &target[t], 3, &vec![false; w * h]);
                let near = motion::dilate(&blind[t], w, h, 32);
                let usable: Vec<bool> = (0..w * h).map(|i| near[i] && !blind[t][i] && conf[t].data[i] > 0.5).collect();
                let s = Instant::now();
                let mut photo = photometric_affine(&grey[t], &grey[j], &chain, &usable);
                for i in (0..w * h).filter(|&i| !near[i]) {
                    photo.u[i] = chain.u[i];
                    photo.v[i] = chain.v[i];
                }
                ms[4] += s.elapsed().as_secs_f64() * 1e3;
                runs[4] += 1;
                let fields = [&chain, &refined_silent, &refined, &chosen, &photo, &oracle_choice, &affine];
                for (f, field) in fields.into_iter().enumerate() {
                    let wp = align::warp_grey(&target[j], field);
                    for &i in &idx {
                        let d = (((field.u[i] - exact.u[i]).powi(2) + (field.v[i] - exact.v[i]).powi(2)) as f64).sqrt();
                        acc[o][f][0] += d;
                        seq_sum[o][f] += d;
                        let e = (wp.data[i] - target[t].data[i]).abs() as f64;
                        if saturated[i] {
                            acc[o][f][1] += d;
                            acc[o][f][3] += e;
                        }
                        acc[o][f][2] += e;
                    }
                }
                n[o][0] += idx.len();
                n[o][1] += idx.iter().filter(|&&i| saturated[i]).count();
            }
        }
        eprintln!(
            "{} {}: EPE sums per offset (NAMES in order) {:?}",
            e.id,
            e.scene.as_deref().unwrap_or("-"),
            seq_sum
                .iter()
                .map(|s| s.iter().map(|v| format!("{v:.0}")).collect::<Vec<_>>().join("/"))
                .collect::<Vec<_>>()
        );
    }
    let what = [
        "EPE on the object (px)",
        "EPE where t's input is saturated (px)",
        "t + k's target warped into t, blurred luma error",
        "the same where t's input is saturated",
    ];
    for (q, title) in what.iter().enumerate() {
        println!("\n{title}, t -> t + k");
        println!("| k | px | {} |", NAMES.join(" | "));
        println!("|---|---|{}", "---|".repeat(NAMES.len()));
        for (o, k) in OFFSETS.iter().enumerate() {
            let c = n[o][q % 2].max(1) as f64;
            let cells: Vec<String> = (0..NAMES.len()).map(|f| format!("{:.4}", acc[o][f][q] / c)).collect();
            println!("| {k} | {} | {} |", n[o][q % 2], cells.join(" | "));
        }
    }
    println!(
        "\nms per estimate: {}",
        (1..NAMES.len())
            .filter(|&f| runs[f] > 0)
            .map(|f| format!("{} {:.0}", NAMES[f], ms[f] / runs[f].max(1) as f64))
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}
