//! Which way does the dataset's exact flow point? For frames t -> t+1 of a split, the glare-free
//! target of t+1 warped into t (`align::warp`) by the exact flow as read (`align::exact_steps`),
//! by the same with its vertical (or horizontal) component negated or scaled, by TV-L1 on the
//! targets, and by no flow; the mean absolute error against the target of t over the geometry.
//! The right convention warps best. Also the least-squares scale of TV-L1's u and v against the
//! exact flow's, separately. The rest of the geometry is also scored beyond 8 px of the object
//! (where nothing is occluded or uncovered), and after a box blur; and the renders' grain is
//! checked: its correlation between t and t + 1, unwarped and warped, and with the input's
//! (with `--grain fixed` it stays put on the screen, which a textureless table shows as a
//! "wrong" exact flow). `DUMP=DIR` writes, for the first pair of each sequence, a strip of
//! target t, target t + 1, t + 1 warped by the exact flow, its error x 5, the exact flow's and
//! TV-L1's lengths / 10 px. Usage: `cargo run --release -p spade-core --example flow_convention -- DATA [SPLIT] [SEQUENCES]`
use spade_core::align::{self, Field, Grey};
use spade_core::dataset::{Manifest, Split};
use spade_core::folder::ImageFolder;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let root = std::path::PathBuf::from(args.get(1).ok_or("usage: flow_convention DATA [SPLIT] [SEQUENCES]")?);
    let split: Split = args.get(2).map_or(Ok(Split::Heldout), |s| s.parse())?;
    let max: usize = args.get(3).map_or(Ok(4), |s| s.parse())?;
    let m = Manifest::load(&root)?;
    let names = [
        "exact as read",
        "exact, v negated",
        "exact, u negated",
        "exact x 0.5",
        "TV-L1 on the targets",
        "zero",
        "the step read for t - 1",
        "the step read for t + 1",
        "minus the backward step read for t + 1",
        "exact, both negated",
    ];
    let mut err = vec![0.0f64; names.len()];
    let mut n = 0usize;
    // The same on the object's pixels (its index mask) and on the rest of the geometry.
    let (mut err_obj, mut err_rest) = (vec![0.0f64; names.len()], vec![0.0f64; names.len()]);
    let (mut n_obj, mut n_rest) = (0usize, 0usize);
    // The rest split by distance to the object: within NEAR px (where the object occludes and
    // uncovers the table between frames) and beyond it.
    const NEAR: usize = 8;
    let (mut err_far, mut n_far) = (vec![0.0f64; names.len()], 0usize);
    // The same errors on luma box-blurred (radius BLUR) after the warp: the renders' Monte-Carlo
    // grain is drawn with the same seed every frame, so it stays put on the screen while the
    // scene moves, and on a textureless surface it is all there is to align; blurred, the
    // shading and shadows are what count.
    const BLUR: usize = 3;
    // Correlation of the grain (luma minus its blur) of t with that of t + 1, unwarped and
    // warped by the exact flow, on the rest beyond NEAR px: [sum ab, sum aa, sum bb] for each.
    let (mut grain_zero, mut grain_exact) = ([0.0f64; 3], [0.0f64; 3]);
    // ... and of the target of t with the input of t (rendered with the same seed), and its rms.
    let (mut grain_input, mut grain_n) = ([0.0f64; 3], 0usize);
    let (mut blur_obj, mut blur_far) = (vec![0.0f64; names.len()], vec![0.0f64; names.len()]);
    // Mean flow length, exact and TV-L1, on the object and on the rest beyond NEAR px.
    let (mut len_obj, mut len_far) = ([0.0f64; 2], [0.0f64; 2]);
    let (mut uu, mut ue, mut vv, mut ve) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for e in m.split(split).take(max) {
        let dir = root.join(&e.path);
        let df = ImageFolder::open(dir.join("diffuse"))?;
        let mk = ImageFolder::open(dir.join("mask"))?;
        let sp = ImageFolder::open(dir.join("specular"))?;
        let nf = df.len();
        let (xf, xb) = align::exact_steps(&dir, nf)?;
        let (far0, nfar0) = (err_far.clone(), n_far);
        for t in (1..nf - 2).step_by(3) {
            let (a, b) = (df.read(t)?, df.read(t + 1)?);
            let ex = &xf[t];
            let geo: Vec<bool> = ex.u.iter().zip(&ex.v).map(|(u, v)| *u != 0.0 || *v != 0.0).collect();
            let obj: Vec<bool> = mk.read(t)?.data().chunks_exact(3).map(|p| p[0] > 0.5).collect();
            let near = spade_core::motion::dilate(&obj, ex.width, ex.height, NEAR);
            let neg = |su: f32, sv: f32| Field {
                u: ex.u.iter().map(|u| u * su).collect(),
                v: ex.v.iter().map(|v| v * sv).collect(),
                ..ex.clone()
            };
            let est = spade_core::tvl1::estimate(&Grey::luma(&a), &Grey::luma(&b), (None, None), None, &Default::default());
            for i in (0..geo.len()).filter(|&i| geo[i]) {
                let (le, lt) = (ex.u[i].hypot(ex.v[i]) as f64, est.u[i].hypot(est.v[i]) as f64);
                if obj[i] {
                    len_obj[0] += le;
                    len_obj[1] += lt;
                } else if !near[i] {
                    len_far[0] += le;
                    len_far[1] += lt;
                }
                uu += (est.u[i] * ex.u[i]) as f64;
                ue += (ex.u[i] * ex.u[i]) as f64;
                vv += (est.v[i] * ex.v[i]) as f64;
                ve += (ex.v[i] * ex.v[i]) as f64;
            }
            let minus = |f: &Field| Field {
                u: f.u.iter().map(|u| -u).collect(),
                v: f.v.iter().map(|v| -v).collect(),
                ..f.clone()
            };
            let fields = [
                neg(1.0, 1.0),
                neg(1.0, -1.0),
                neg(-1.0, 1.0),
                neg(0.5, 0.5),
                est,
                Field::zeros(ex.width, ex.height),
                xf[t - 1].clone(),
                xf[t + 1].clone(),
                minus(&xb[t + 1]),
                neg(-1.0, -1.0),
            ];
            if let (Ok(dump), true) = (std::env::var("DUMP"), t == 1) {
                // A strip for the eye: target t, target t + 1, t + 1 warped by the exact flow, its
                // error x 5, the exact flow's length / 10 px, TV-L1's length / 10 px.
                let (w, h) = (ex.width, ex.height);
                let (wb, _) = align::warp(&b, &fields[0]);
                let mut strip = vec![0.0f32; 6 * w * h * 3];
                for y in 0..h {
                    for x in 0..w {
                        let i = y * w + x;
                        let grey = |f: &Field| (f.u[i].hypot(f.v[i]) / 10.0).min(1.0);
                        let err = (0..3).map(|c| (wb.data()[i * 3 + c] - a.data()[i * 3 + c]).abs()).sum::<f32>() / 3.0;
                        let px: [[f32; 3]; 6] = [
                            [a.data()[i * 3], a.data()[i * 3 + 1], a.data()[i * 3 + 2]],
                            [b.data()[i * 3], b.data()[i * 3 + 1], b.data()[i * 3 + 2]],
                            [wb.data()[i * 3], wb.data()[i * 3 + 1], wb.data()[i * 3 + 2]],
                            [(err * 5.0).min(1.0); 3],
                            [grey(ex); 3],
                            [grey(&fields[4]); 3],
                        ];
                        for (k, p) in px.iter().enumerate() {
                            let o = (y * 6 * w + k * w + x) * 3;
                            strip[o..o + 3].copy_from_slice(p);
                        }
                    }
                }
                let f = spade_core::frame::Frame::from_vec(6 * w, h, strip)?;
                let path = std::path::Path::new(&dump).join(format!("{}.png", e.id));
                spade_core::image_io::write_png(&path, &f, spade_core::image_io::PngDepth::Eight)?;
            }
            {
                let hp = |g: Grey| {
                    let bl = align::box_blur(&g, 1);
                    g.data.iter().zip(&bl.data).map(|(x, y)| x - y).collect::<Vec<f32>>()
                };
                let (ha, hb) = (hp(Grey::luma(&a)), hp(Grey::luma(&b)));
                let hi = hp(Grey::luma(&sp.read(t)?));
                for i in (0..geo.len()).filter(|&i| geo[i] && !obj[i] && !near[i]) {
                    grain_input[0] += (ha[i] * hi[i]) as f64;
                    grain_input[1] += (ha[i] * ha[i]) as f64;
                    grain_input[2] += (hi[i] * hi[i]) as f64;
                    grain_n += 1;
                }
                let (wb, inside) = align::warp(&b, &fields[0]);
                let hw = hp(Grey::luma(&wb));
                for i in (0..geo.len()).filter(|&i| geo[i] && inside[i] && !obj[i] && !near[i]) {
                    for (acc, q) in [(&mut grain_zero, hb[i]), (&mut grain_exact, hw[i])] {
                        acc[0] += (ha[i] * q) as f64;
                        acc[1] += (ha[i] * ha[i]) as f64;
                        acc[2] += (q * q) as f64;
                    }
                }
            }
            for (k, f) in fields.iter().enumerate() {
                let (wb, inside) = align::warp(&b, f);
                let (bw, ba) = (align::box_blur(&Grey::luma(&wb), BLUR), align::box_blur(&Grey::luma(&a), BLUR));
                for i in (0..geo.len()).filter(|&i| geo[i] && inside[i]) {
                    let d = (bw.data[i] - ba.data[i]).abs() as f64;
                    if obj[i] {
                        blur_obj[k] += d;
                    } else if !near[i] {
                        blur_far[k] += d;
                    }
                }
                for i in (0..geo.len()).filter(|&i| geo[i] && inside[i]) {
                    let (p, q) = (&wb.data()[i * 3..i * 3 + 3], &a.data()[i * 3..i * 3 + 3]);
                    let d = ((0..3).map(|c| (p[c] - q[c]).abs()).sum::<f32>() / 3.0) as f64;
                    err[k] += d;
                    if obj[i] {
                        err_obj[k] += d;
                    } else {
                        err_rest[k] += d;
                        if !near[i] {
                            err_far[k] += d;
                        }
                    }
                }
            }
            n += geo.iter().filter(|&&g| g).count();
            n_obj += (0..geo.len()).filter(|&i| geo[i] && obj[i]).count();
            n_rest += (0..geo.len()).filter(|&i| geo[i] && !obj[i]).count();
            n_far += (0..geo.len()).filter(|&i| geo[i] && !near[i]).count();
        }
        let nf_seq = (n_far - nfar0).max(1) as f64;
        eprintln!(
            "{}: the rest beyond {NEAR} px, exact {:.4}, TV-L1 {:.4}, zero {:.4} ({} px)",
            e.id,
            (err_far[0] - far0[0]) / nf_seq,
            (err_far[4] - far0[4]) / nf_seq,
            (err_far[5] - far0[5]) / nf_seq,
            n_far - nfar0
        );
    }
    println!("| warp by | geometry | the object | the rest | the rest beyond {NEAR} px of the object |\n|---|---|---|---|---|");
    for (k, name) in names.iter().enumerate() {
        println!(
            "| {name} | {:.4} | {:.4} | {:.4} | {:.4} |",
            err[k] / n.max(1) as f64,
            err_obj[k] / n_obj.max(1) as f64,
            err_rest[k] / n_rest.max(1) as f64,
            err_far[k] / n_far.max(1) as f64
        );
    }
    println!("\nluma box-blurred (radius {BLUR}) after the warp:\n\n| warp by | the object | the rest beyond {NEAR} px |\n|---|---|---|");
    for (k, name) in names.iter().enumerate() {
        println!(
            "| {name} | {:.4} | {:.4} |",
            blur_obj[k] / n_obj.max(1) as f64,
            blur_far[k] / n_far.max(1) as f64
        );
    }
    let corr = |c: [f64; 3]| c[0] / (c[1] * c[2]).sqrt().max(1e-12);
    println!(
        "grain of t against t + 1 on the rest beyond {NEAR} px: correlation {:.3} unwarped, {:.3} warped by the exact flow",
        corr(grain_zero),
        corr(grain_exact)
    );
    println!(
        "grain of the target of t against the input of t there: correlation {:.3}; rms of the target's grain {:.4}, of the input's {:.4}",
        corr(grain_input),
        (grain_input[1] / grain_n.max(1) as f64).sqrt(),
        (grain_input[2] / grain_n.max(1) as f64).sqrt()
    );
    println!("pixels: object {n_obj}, rest {n_rest}, rest beyond {NEAR} px {n_far}");
    println!(
        "mean flow length, exact / TV-L1 on the targets: object {:.2} / {:.2} px, rest beyond {NEAR} px {:.2} / {:.2} px",
        len_obj[0] / n_obj.max(1) as f64,
        len_obj[1] / n_obj.max(1) as f64,
        len_far[0] / n_far.max(1) as f64,
        len_far[1] / n_far.max(1) as f64
    );
    println!(
        "least-squares scale of TV-L1 against the exact flow: u {:.3}, v {:.3}",
        uu / ue.max(1e-9),
        vv / ve.max(1e-9)
    );
    Ok(())
}
