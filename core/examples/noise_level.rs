//! How noisy each dataset's inputs are ([`spade_core::noise::level`], on luma): per sequence of
//! a split, the mean level of the input frames and of the targets, then each dataset's median. A
//! cue the fusion stage lacks: averaging aligned frames pays on noisy input (SPADE-2) and costs
//! on clean renders (SPADE-mini), docs/aligned.md. Usage:
//! `cargo run --release -p spade-core --example noise_level -- SPLIT DATA...`
use spade_core::align::Grey;
use spade_core::dataset::{Manifest, Split};
use spade_core::folder::ImageFolder;
use spade_core::noise::level;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        eprintln!("usage: noise_level SPLIT DATA...");
        std::process::exit(2);
    }
    let split: Split = args[1].parse()?;
    println!("| dataset | sequences | input noise level, median (min - max) | target's |");
    println!("|---|---|---|---|");
    for root in &args[2..] {
        let root = std::path::PathBuf::from(root);
        let m = Manifest::load(&root)?;
        let (mut inp, mut tgt) = (Vec::new(), Vec::new());
        for e in m.split(split) {
            let dir = root.join(&e.path);
            let mean = |what: &str| -> Result<f32, Box<dyn std::error::Error>> {
                let f = ImageFolder::open(dir.join(what))?;
                let v: Vec<f32> = (0..f.len())
                    .step_by(4)
                    .map(|i| f.read(i).map(|fr| level(&Grey::luma(&fr))))
                    .collect::<Result<_, _>>()?;
                Ok(v.iter().sum::<f32>() / v.len().max(1) as f32)
            };
            inp.push(mean("specular")?);
            tgt.push(mean("diffuse")?);
        }
        let stats = |v: &mut Vec<f32>| {
            v.sort_by(f32::total_cmp);
            (v[v.len() / 2], v[0], v[v.len() - 1])
        };
        if inp.is_empty() {
            continue;
        }
        let (a, b) = (stats(&mut inp), stats(&mut tgt));
        println!(
            "| {} | {} | {:.4} ({:.4} - {:.4}) | {:.4} ({:.4} - {:.4}) |",
            m.dataset_id,
            inp.len(),
            a.0,
            a.1,
            a.2,
            b.0,
            b.1,
            b.2
        );
    }
    Ok(())
}
