//! The Rust side of `make bench-peers` for model inference, session only (scripts/bench_peers.sh):
//! runs models/frame.onnx on [1,3,N,N] and models/temporal.onnx on [1,8,3,N,N] through spade-infer's
//! ONNX Runtime session, writes the inputs and outputs as raw little-endian f32 so Python
//! onnxruntime (scripts/peers/ort_session.py) runs the same file on the same input and checks the
//! same output, and times the calls; then the same file and input in OpenVINO (f32 and bf16), its
//! difference from ONNX Runtime's output and its time. Writes OUT_DIR/ort_rust.json.
//!
//! cargo bench -p spade-infer --bench peers -- OUT_DIR [THREADS] [REPS]
use spade_infer::model::{Backend, OnnxModel};
use spade_infer::openvino_backend::Precision;
use std::time::Instant;

/// Milliseconds of `reps` calls of the model on the input, sorted.
fn time_calls(reps: usize, m: &mut OnnxModel, shape: &[i64], input: &[f32]) -> Vec<f64> {
    let mut ms: Vec<f64> = (0..reps)
        .map(|_| {
            let t0 = Instant::now();
            std::hint::black_box(m.run(shape, input).unwrap());
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    ms
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let Some(out) = args.first().map(std::path::PathBuf::from) else {
        // Without OUT_DIR (as under a plain `cargo bench`) there is nothing to compare against.
        eprintln!("peers: skipped (run by make bench-peers; usage: cargo bench -p spade-infer --bench peers -- OUT_DIR [THREADS] [REPS])");
        return;
    };
    let threads: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(2);
    let reps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(10);
    std::fs::create_dir_all(&out).unwrap();
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    let mut report = Vec::new();
    for (name, t, n) in [("frame", 1usize, 256usize), ("frame", 1, 512), ("temporal", 8, 256)] {
        let file = models.join(format!("{name}.onnx"));
        let bytes = std::fs::read(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        let t0 = Instant::now();
        let mut m = OnnxModel::from_bytes(&bytes, &file.display().to_string(), threads).unwrap();
        let load_ms = t0.elapsed().as_secs_f64() * 1e3;
        let shape: Vec<i64> = if name == "temporal" {
            vec![1, t as i64, 3, n as i64, n as i64]
        } else {
            vec![1, 3, n as i64, n as i64]
        };
        let len = t * 3 * n * n;
        let mut rng = spade_core::rng::Rng::new(n as u64);
        let input: Vec<f32> = (0..len).map(|_| rng.f32()).collect();
        let first = m.run(&shape, &input).unwrap();
        let tag = format!("{name}_{n}");
        let raw = |v: &[f32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
        std::fs::write(out.join(format!("{tag}.in.f32")), raw(&input)).unwrap();
        std::fs::write(out.join(format!("{tag}.out.f32")), raw(&first.diffuse)).unwrap();
        let ms = time_calls(reps, &mut m, &shape, &input);
        let med = ms[ms.len() / 2];
        eprintln!("spade-infer session {tag}: {med:.1} ms per call ({t} frame(s), median of {reps}, {threads} thread(s))");
        let mut entry = serde_json::json!({
            "model": name, "file": file.display().to_string(), "size": n, "frames": t, "shape": shape,
            "threads": threads, "reps": reps, "ms_median": med, "ms_min": ms[0], "load_ms": load_ms,
            "metadata": m.metadata,
        });
        drop(m);
        for p in [Precision::F32, Precision::Bf16] {
            let t0 = Instant::now();
            let mut ov = OnnxModel::from_bytes_on(&bytes, &file.display().to_string(), threads, Backend::OpenVino(p)).unwrap();
            let got = ov.run(&shape, &input).unwrap();
            let load_ms = t0.elapsed().as_secs_f64() * 1e3;
            let worst = got
                .diffuse
                .iter()
                .zip(&first.diffuse)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            let mean = got
                .diffuse
                .iter()
                .zip(&first.diffuse)
                .map(|(a, b)| (a - b).abs() as f64)
                .sum::<f64>()
                / len as f64;
            let ms = time_calls(reps, &mut ov, &shape, &input);
            let med = ms[ms.len() / 2];
            let key = format!("openvino_{}", p.name());
            eprintln!("spade-infer {key} {tag}: {med:.1} ms per call, max |difference| to ONNX Runtime {worst:.2e}, mean {mean:.2e}");
            entry[key] = serde_json::json!({"ms_median": med, "ms_min": ms[0], "load_and_compile_ms": load_ms,
                "max_abs_diff_vs_ort": worst, "mean_abs_diff_vs_ort": mean});
        }
        report.push(entry);
    }
    std::fs::write(out.join("ort_rust.json"), serde_json::to_string_pretty(&report).unwrap()).unwrap();
}
