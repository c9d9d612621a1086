//! The tch side of `make bench-peers` (scripts/bench_peers.sh): writes, for the frame and temporal
//! architectures, the initial weights, one fixed batch and the forward output, so that PyTorch in
//! Python (scripts/peers/torch_step.py) can check it builds the same network before timing the
//! same step; times that step here; and measures the machine's single-precision matrix-product
//! peak (libtorch's MKL sgemm, n = 2048).
//!
//! cargo bench -p spade-train --bench peers -- OUT_DIR [THREADS] [STEPS]
mod common;
use spade_train::fit::losses;
use spade_train::model::{Arch, Remover};
use std::time::Instant;
use tch::{Device, Kind, Tensor, nn, nn::OptimizerConfig};

fn write_f32(path: &std::path::Path, t: &Tensor) {
    let v: Vec<f32> = Vec::try_from(t.flatten(0, -1)).unwrap();
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    std::fs::write(path, bytes).unwrap();
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let Some(out) = args.first().map(std::path::PathBuf::from) else {
        // Without OUT_DIR (as under a plain `cargo bench`) there is nothing to compare against.
        eprintln!("peers: skipped (run by make bench-peers; usage: cargo bench -p spade-train --bench peers -- OUT_DIR [THREADS] [STEPS])");
        return;
    };
    let threads: i32 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let steps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(10);
    std::fs::create_dir_all(&out).unwrap();
    tch::set_num_threads(threads);
    let mut report = serde_json::Map::new();
    for arch in [Arch::Frame, Arch::Temporal] {
        let cfg = common::config(arch);
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let model = Remover::new(&vs.root(), &cfg.model);
        let saved: Vec<(String, Tensor)> = vs.variables().into_iter().map(|(k, v)| (k, v.detach().copy())).collect();
        let name = arch.name();
        vs.save(out.join(format!("{name}.init.safetensors"))).unwrap();
        let (sp, df, shape) = common::batch(&cfg);
        write_f32(&out.join(format!("{name}.specular.f32")), &sp);
        write_f32(&out.join(format!("{name}.diffuse.f32")), &df);
        let (y, loss0) = tch::no_grad(|| (model.forward(&sp).diffuse, losses(&model, &cfg, &sp, &df).total.double_value(&[])));
        write_f32(&out.join(format!("{name}.out.f32")), &y);
        let mut opt = nn::Adam {
            wd: cfg.weight_decay,
            ..Default::default()
        }
        .build(&vs, cfg.lr)
        .unwrap();
        // The whole step, and its phases (forward + loss, backward, Adam) to see where any gap is.
        let (mut ms, mut phases) = (Vec::new(), [Vec::new(), Vec::new(), Vec::new()]);
        for i in 0..steps + 2 {
            let t0 = Instant::now();
            let l = losses(&model, &cfg, &sp, &df);
            let t1 = Instant::now();
            opt.zero_grad();
            l.total.backward();
            let t2 = Instant::now();
            opt.step();
            let _ = l.total.double_value(&[]);
            let t3 = Instant::now();
            if i >= 2 {
                ms.push((t3 - t0).as_secs_f64() * 1e3);
                for (p, d) in phases.iter_mut().zip([t1 - t0, t2 - t1, t3 - t2]) {
                    p.push(d.as_secs_f64() * 1e3);
                }
            }
        }
        let [fwd, bwd, adam] = phases.map(median);
        // The same step with the convolutions channels-last (the initial weights again, fresh Adam
        // state): the loss must match the first one.
        let mut model = model;
        let restore = || {
            tch::no_grad(|| {
                let vars = vs.variables();
                for (k, v) in &saved {
                    vars[k].shallow_clone().copy_(v);
                }
            })
        };
        restore();
        model.set_channels_last(true);
        let loss_cl = tch::no_grad(|| losses(&model, &cfg, &sp, &df).total.double_value(&[]));
        let mut opt = nn::Adam {
            wd: cfg.weight_decay,
            ..Default::default()
        }
        .build(&vs, cfg.lr)
        .unwrap();
        let mut ms_cl = Vec::new();
        for i in 0..steps + 2 {
            let t0 = Instant::now();
            let l = losses(&model, &cfg, &sp, &df);
            opt.zero_grad();
            l.total.backward();
            opt.step();
            let _ = l.total.double_value(&[]);
            if i >= 2 {
                ms_cl.push(t0.elapsed().as_secs_f64() * 1e3);
            }
        }
        model.set_channels_last(false);
        eprintln!(
            "tch {name} channels-last: {:.1} ms per step (median of {steps}); loss {loss_cl:.6} vs {loss0:.6}",
            median(ms_cl.clone())
        );
        let (p, macs) = model.cost(cfg.crop as i64, cfg.crop as i64);
        report.insert(
            name.into(),
            serde_json::json!({
                "shape": shape, "loss0": loss0, "step_ms_median": median(ms.clone()),
                "step_ms_min": ms.iter().cloned().fold(f64::INFINITY, f64::min), "steps": steps,
                "parameters": p, "macs_per_64x64_frame": macs, "threads": threads,
                "forward_ms_median": fwd, "backward_ms_median": bwd, "adam_ms_median": adam,
                "channels_last_step_ms_median": median(ms_cl), "channels_last_loss0": loss_cl,
            }),
        );
        eprintln!(
            "tch {name}: {:.1} ms per step (median of {steps}, {threads} thread(s)); forward + loss {fwd:.1}, backward {bwd:.1}, Adam {adam:.1}",
            median(ms)
        );
    }
    // The matrix-product peak at 1 thread and at every core: in f32 (MKL sgemm), and in bfloat16
    // (oneDNN; AMX where the CPU has it), the ceiling for spade-infer --precision bf16.
    let n = 2048i64;
    let a = Tensor::randn([n, n], (Kind::Float, Device::Cpu));
    let b = Tensor::randn([n, n], (Kind::Float, Device::Cpu));
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1) as i32;
    for (kind, name, key) in [
        (Kind::Float, "sgemm", "sgemm_gflops"),
        (Kind::BFloat16, "bf16 gemm", "bf16_gemm_gflops"),
    ] {
        let (a, b) = (a.to_kind(kind), b.to_kind(kind));
        let mut peak = serde_json::Map::new();
        for t in [1, cores] {
            tch::set_num_threads(t);
            let _ = a.mm(&b);
            let best = (0..5)
                .map(|_| {
                    let t0 = Instant::now();
                    let _ = a.mm(&b).sum(Kind::Float).double_value(&[]);
                    t0.elapsed().as_secs_f64()
                })
                .fold(f64::INFINITY, f64::min);
            let gflops = 2.0 * (n as f64).powi(3) / best / 1e9;
            eprintln!("{name} {n}x{n}, {t} thread(s): {gflops:.1} GFLOP/s");
            peak.insert(format!("threads_{t}"), serde_json::json!(gflops));
        }
        report.insert(key.into(), serde_json::Value::Object(peak));
    }
    std::fs::write(out.join("tch.json"), serde_json::to_string_pretty(&report).unwrap()).unwrap();
}
