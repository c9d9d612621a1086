//! The Rust side of `make bench-peers` for the metrics (scripts/bench_peers.sh): writes the frame
//! pairs as raw little-endian f32 (H x W x 3) so scikit-image (scripts/peers/metrics.py) reads the
//! very same values,
//! and times PSNR and both SSIM forms on them here. Writes OUT_DIR/metrics_rust.json.
//!
//! cargo bench -p spade-metrics --bench peers -- OUT_DIR [REPS]
use spade_core::Frame;
use spade_metrics::{SsimKind, psnr, ssim};
use std::time::Instant;

/// A textured frame and a perturbed copy (both in [0, 1]): smooth gradients, edges and noise.
fn pair(n: usize) -> (Frame, Frame) {
    let mut rng = spade_core::rng::Rng::new(n as u64);
    let (mut a, mut b) = (Frame::new(n, n), Frame::new(n, n));
    for y in 0..n {
        for x in 0..n {
            for c in 0..3 {
                let (u, v) = (x as f32 / n as f32, y as f32 / n as f32);
                let base = 0.5 + 0.3 * ((u * 9.0 + c as f32).sin() * (v * 7.0).cos()) + if (x / 32 + y / 32) % 2 == 0 { 0.1 } else { -0.1 };
                let p = (base + 0.05 * (rng.f32() - 0.5)).clamp(0.0, 1.0);
                a.data_mut()[(y * n + x) * 3 + c] = p;
                b.data_mut()[(y * n + x) * 3 + c] = (p + 0.1 * (rng.f32() - 0.5)).clamp(0.0, 1.0);
            }
        }
    }
    (a, b)
}

fn time_ms(reps: usize, mut f: impl FnMut() -> f64) -> (f64, f64) {
    let value = f();
    let mut ms: Vec<f64> = (0..reps)
        .map(|_| {
            let t0 = Instant::now();
            std::hint::black_box(f());
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    (value, ms[ms.len() / 2])
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let Some(out) = args.first().map(std::path::PathBuf::from) else {
        // Without OUT_DIR (as under a plain `cargo bench`) there is nothing to compare against.
        eprintln!("peers: skipped (run by make bench-peers; usage: cargo bench -p spade-metrics --bench peers -- OUT_DIR [REPS])");
        return;
    };
    let reps: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(20);
    std::fs::create_dir_all(&out).unwrap();
    let mut report = serde_json::Map::new();
    for n in [256usize, 512] {
        let (a, b) = pair(n);
        for (name, f) in [("pred", &a), ("target", &b)] {
            let bytes: Vec<u8> = f.data().iter().flat_map(|v| v.to_le_bytes()).collect();
            std::fs::write(out.join(format!("{name}_{n}.f32")), bytes).unwrap();
        }
        let mut row = serde_json::Map::new();
        // Also on one thread: scikit-image uses one, so this is the per-core comparison.
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        type Metric<'a> = Box<dyn Fn() -> f64 + Sync + 'a>;
        let metrics: [(&str, Metric); 3] = [
            ("psnr", Box::new(|| psnr(&a, &b).unwrap())),
            ("ssim_uniform7", Box::new(|| ssim(&a, &b, SsimKind::Uniform7).unwrap())),
            ("ssim_gaussian11", Box::new(|| ssim(&a, &b, SsimKind::Gaussian11).unwrap())),
        ];
        for (name, f) in &metrics {
            let (v, ms) = time_ms(reps, f);
            let (_, ms1) = one.install(|| time_ms(reps, f));
            eprintln!("spade-metrics {name} {n}x{n}: {v:.8} in {ms:.3} ms ({ms1:.3} ms on one thread; median of {reps})");
            row.insert((*name).into(), serde_json::json!({"value": v, "ms": ms, "ms_one_thread": ms1}));
        }
        row.insert("threads".into(), serde_json::json!(rayon::current_num_threads()));
        report.insert(n.to_string(), serde_json::Value::Object(row));
    }
    std::fs::write(out.join("metrics_rust.json"), serde_json::to_string_pretty(&report).unwrap()).unwrap();
}
