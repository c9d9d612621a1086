//! Where an aligned model's gain and loss against the frame model lie, and what a gate
//! (`spade_core::align::Gate`) would keep of it: for each sequence folder, the frame model and
//! the aligned model (an ungated fusion file) run on the input; per gate setting, the share of
//! pixels the gate opens and the PSNR of the gated output against the target, beside the frame
//! model's and the ungated output's (all pooled over the frames of a sequence, then averaged over
//! sequences). Usage:
//!
//! cargo run --release -p spade-infer --example gate_check -- FUSION.onnx WINDOW SEQ_DIR...
//!
//! Gates tried: radius 2, 4, 8 at change 0.04, 0.08, 0.16.
use spade_core::Frame;
use spade_core::align::Gate;
use spade_core::folder::ImageFolder;
use spade_infer::methods::{MethodKind, MethodOptions, open_method_with};
use std::path::PathBuf;

fn mse(a: &Frame, b: &Frame) -> f64 {
    let s: f64 = a.data().iter().zip(b.data()).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    s / a.data().len() as f64
}

fn psnr(mse: f64) -> f64 {
    10.0 * (1.0 / mse.max(1e-12)).log10()
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(args.len() >= 3, "usage: gate_check FUSION.onnx WINDOW SEQ_DIR...");
    let fusion = PathBuf::from(&args[0]);
    let window: usize = args[1].parse()?;
    let frame_model = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/frame.onnx");
    let gates: Vec<Gate> = [2usize, 4, 8]
        .iter()
        .flat_map(|&radius| {
            [0.04f32, 0.08, 0.16].map(|change| Gate {
                radius,
                change,
                depth: 0,
                enclosed: false,
            })
        })
        .collect();
    let mut rows = vec![(0.0f64, 0.0f64); gates.len()];
    let (mut frame_sum, mut plain_sum, mut n) = (0.0f64, 0.0f64, 0usize);
    println!(
        "| sequence | frame | aligned | {} |",
        gates
            .iter()
            .map(|g| format!("r{} c{}", g.radius, g.change))
            .collect::<Vec<_>>()
            .join(" | ")
    );
    for dir in &args[2..] {
        let dir = PathBuf::from(dir);
        let sp = ImageFolder::open(dir.join("specular"))?;
        let di = ImageFolder::open(dir.join("diffuse"))?;
        let inputs: Vec<Frame> = (0..sp.len()).map(|t| sp.read(t)).collect::<Result<_, _>>()?;
        let targets: Vec<Frame> = (0..di.len()).map(|t| di.read(t)).collect::<Result<_, _>>()?;
        let mut frame = open_method_with(
            MethodKind::Frame,
            &MethodOptions {
                model: Some(frame_model.clone()),
                threads: 1,
                ..Default::default()
            },
        )?;
        let est = frame.process(&inputs)?;
        let mut aligned = open_method_with(
            MethodKind::Aligned,
            &MethodOptions {
                model: Some(fusion.clone()),
                frame_model: Some(frame_model.clone()),
                fusion_window: window,
                threads: 1,
                ..Default::default()
            },
        )?;
        let out = aligned.process(&inputs)?;
        let (w, h) = inputs[0].dims();
        let pooled = |fs: &[Frame]| psnr(fs.iter().zip(&targets).map(|(a, b)| mse(a, b)).sum::<f64>() / fs.len() as f64);
        let (pf, pa) = (pooled(&est), pooled(&out));
        let mut cells = Vec::new();
        for (gi, g) in gates.iter().enumerate() {
            let mut open = 0.0f64;
            let gated: Vec<Frame> = (0..inputs.len())
                .map(|t| {
                    let sat = spade_core::motion::saturated(inputs[t].data(), w, h);
                    let wts = g.weights(inputs[t].data(), est[t].data(), &sat, (w, h));
                    open += wts.iter().filter(|&&v| v > 0.0).count() as f64 / (w * h) as f64;
                    let mut d = out[t].clone();
                    g.apply(d.data_mut(), inputs[t].data(), est[t].data(), &sat, (w, h));
                    d
                })
                .collect();
            let pg = pooled(&gated);
            let share = open / inputs.len() as f64;
            rows[gi].0 += pg - pf;
            rows[gi].1 += share;
            cells.push(format!("{:+.2} ({:.0}%)", pg - pf, 100.0 * share));
        }
        frame_sum += pf;
        plain_sum += pa - pf;
        n += 1;
        println!(
            "| {} | {pf:.2} | {:+.2} | {} |",
            dir.file_name().unwrap().to_string_lossy(),
            pa - pf,
            cells.join(" | ")
        );
    }
    let nf = n as f64;
    println!(
        "| mean of {n} | {:.2} | {:+.2} | {} |",
        frame_sum / nf,
        plain_sum / nf,
        rows.iter()
            .map(|(d, s)| format!("{:+.2} ({:.0}%)", d / nf, 100.0 * s / nf))
            .collect::<Vec<_>>()
            .join(" | ")
    );
    Ok(())
}
