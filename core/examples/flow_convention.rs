//! Which way does the dataset's exact flow point? For frames t -> t+1 of a split, the glare-free
//! target of t+1 warped into t (`align::warp`) by the exact flow as read (`align::exact_steps`),
//! by the same with its vertical (or horizontal) component negated or scaled, by TV-L1 on the
//! targets, and by no flow; the mean absolute error against the target of t over the geometry.
//! The right convention warps best. Also the least-squares scale of TV-L1's u and v against the
//! exact flow's, separately. Usage: `cargo run --release -p spade-core --example flow_convention -- DATA [SPLIT] [SEQUENCES]`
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
    let (mut uu, mut ue, mut vv, mut ve) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for e in m.split(split).take(max) {
        let dir = root.join(&e.path);
        let df = ImageFolder::open(dir.join("diffuse"))?;
        let mk = ImageFolder::open(dir.join("mask"))?;
        let nf = df.len();
        let (xf, xb) = align::exact_steps(&dir, nf)?;
        for t in (1..nf - 2).step_by(3) {
            let (a, b) = (df.read(t)?, df.read(t + 1)?);
            let ex = &xf[t];
            let geo: Vec<bool> = ex.u.iter().zip(&ex.v).map(|(u, v)| *u != 0.0 || *v != 0.0).collect();
            let obj: Vec<bool> = mk.read(t)?.data().chunks_exact(3).map(|p| p[0] > 0.5).collect();
            let neg = |su: f32, sv: f32| Field {
                u: ex.u.iter().map(|u| u * su).collect(),
                v: ex.v.iter().map(|v| v * sv).collect(),
                ..ex.clone()
            };
            let est = spade_core::tvl1::estimate(&Grey::luma(&a), &Grey::luma(&b), (None, None), None, &Default::default());
            for i in (0..geo.len()).filter(|&i| geo[i]) {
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
            for (k, f) in fields.iter().enumerate() {
                let (wb, inside) = align::warp(&b, f);
                for i in (0..geo.len()).filter(|&i| geo[i] && inside[i]) {
                    let (p, q) = (&wb.data()[i * 3..i * 3 + 3], &a.data()[i * 3..i * 3 + 3]);
                    let d = ((0..3).map(|c| (p[c] - q[c]).abs()).sum::<f32>() / 3.0) as f64;
                    err[k] += d;
                    if obj[i] {
                        err_obj[k] += d;
                    } else {
                        err_rest[k] += d;
                    }
                }
            }
            n += geo.iter().filter(|&&g| g).count();
            n_obj += (0..geo.len()).filter(|&i| geo[i] && obj[i]).count();
            n_rest += (0..geo.len()).filter(|&i| geo[i] && !obj[i]).count();
        }
        eprintln!("{} done", e.id);
    }
    println!("| warp by | geometry | the object | the rest |\n|---|---|---|---|");
    for (k, name) in names.iter().enumerate() {
        println!(
            "| {name} | {:.4} | {:.4} | {:.4} |",
            err[k] / n.max(1) as f64,
            err_obj[k] / n_obj.max(1) as f64,
            err_rest[k] / n_rest.max(1) as f64
        );
    }
    println!(
        "least-squares scale of TV-L1 against the exact flow: u {:.3}, v {:.3}",
        uu / ue.max(1e-9),
        vv / ve.max(1e-9)
    );
    Ok(())
}
