//! How well the sparse-tile candidate map covers a dataset's highlights: for each candidate level
//! and contrast, the share of highlight pixels (specular input brighter than the diffuse target
//! by 0.05 or more, grey) that fall inside the widened candidate map, the share of highlight
//! energy covered, and the share of the map (of the frame area) it asks the model to run on.
//! Usage: `cargo run --release -p spade-infer --example candidates -- DATA [SEQUENCES]`
use spade_core::dataset::{Manifest, Split};
use spade_core::folder::ImageFolder;
use spade_infer::onnx_method::TileRect;
use spade_infer::working::{Candidates, Sparse};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let root = std::path::PathBuf::from(&args[1]);
    let limit: usize = args.get(2).map_or(usize::MAX, |s| s.parse().unwrap());
    let m = Manifest::load(&root)?;
    let variants: Vec<Sparse> = [(0.5, 0.0), (0.4, 0.03), (0.4, 0.05), (0.5, 0.03), (0.5, 0.05), (0.6, 0.05)]
        .iter()
        .map(|&(t, c)| Sparse {
            threshold: t,
            contrast: c,
            ..Default::default()
        })
        .collect();
    // Per variant: highlight pixels covered, energy covered, pixels in map; totals.
    let mut acc = vec![(0f64, 0f64, 0f64); variants.len()];
    let (mut n_hl, mut e_hl, mut n_px) = (0f64, 0f64, 0f64);
    for e in m.split(Split::Test).take(limit) {
        let dir = root.join(&e.path);
        let sp = ImageFolder::open(dir.join("specular"))?;
        let df = ImageFolder::open(dir.join("diffuse"))?;
        for i in (0..sp.len()).step_by(3) {
            let (s, d) = (sp.read(i)?, df.read(i)?);
            let (w, h) = s.dims();
            let maps: Vec<Candidates> = variants.iter().map(|v| Candidates::new(std::slice::from_ref(&s), v)).collect();
            for y in 0..h {
                for x in 0..w {
                    let (a, b) = (s.pixel(x, y), d.pixel(x, y));
                    let excess = (a[0] + a[1] + a[2] - b[0] - b[1] - b[2]) / 3.0;
                    let r = TileRect { x0: x, y0: y, w: 1, h: 1 };
                    for (k, c) in maps.iter().enumerate() {
                        let inside = c.count(r) > 0;
                        if inside {
                            acc[k].2 += 1.0;
                        }
                        if excess >= 0.05 && inside {
                            acc[k].0 += 1.0;
                            acc[k].1 += excess as f64;
                        }
                    }
                    if excess >= 0.05 {
                        n_hl += 1.0;
                        e_hl += excess as f64;
                    }
                    n_px += 1.0;
                }
            }
        }
    }
    println!(
        "{}: {} highlight pixels of {} ({:.2}%)",
        root.display(),
        n_hl,
        n_px,
        100.0 * n_hl / n_px
    );
    println!("| level | contrast | highlight pixels covered | highlight energy covered | frame area in the map |");
    println!("|---|---|---|---|---|");
    for (v, a) in variants.iter().zip(&acc) {
        println!(
            "| {} | {} | {:.1}% | {:.1}% | {:.1}% |",
            v.threshold,
            v.contrast,
            100.0 * a.0 / n_hl,
            100.0 * a.1 / e_hl,
            100.0 * a.2 / n_px
        );
    }
    Ok(())
}
