//! The per-frame path of spade-infer (cargo bench -p spade-infer): the classical baselines, and
//! a model's padding/tiling/window machinery around ONNX Runtime (and OpenVINO in f32 and bf16,
//! `_openvino-f32`, `_openvino-bf16`),
//! at 128, 256 and 512; temporal windows of 4, 8 and 16; one thread.
//! Model timings use whatever models/*.onnx this build embeds; without them only the baselines run.
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use spade_core::Frame;
use spade_infer::methods::{Method, MethodKind, MethodOptions, open_method_with};
use spade_infer::model::Backend;
use spade_infer::openvino_backend::Precision;
use spade_infer::pipeline::{RunOptions, run};
use std::sync::atomic::AtomicBool;

fn frame(n: usize, seed: usize) -> Frame {
    let mut f = Frame::new(n, n);
    for (i, v) in f.data_mut().iter_mut().enumerate() {
        *v = ((i * 7919 + seed * 104729) % 1000) as f32 / 999.0;
    }
    f
}

fn through_pipeline(m: &mut dyn Method, frames: &[Frame], window: usize) {
    let mut src = frames.iter().cloned().map(Ok);
    run(
        &mut src,
        m,
        &RunOptions {
            window,
            overlap: window / 4,
            skip_clean: None,
            ..Default::default()
        },
        &AtomicBool::new(false),
        &mut |_| Ok(()),
    )
    .unwrap();
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("per_frame");
    g.sample_size(10);
    for n in [128usize, 256, 512] {
        let frames: Vec<Frame> = (0..16).map(|i| frame(n, i)).collect();
        let ort = Backend::Ort;
        let f32 = Backend::OpenVino(Precision::F32);
        let bf16 = Backend::OpenVino(Precision::Bf16);
        for (kind, backend) in [
            (MethodKind::Identity, ort),
            (MethodKind::Yang2010, ort),
            (MethodKind::Frame, ort),
            (MethodKind::Temporal, ort),
            (MethodKind::Frame, f32),
            (MethodKind::Temporal, f32),
            (MethodKind::Frame, bf16),
            (MethodKind::Temporal, bf16),
        ] {
            let opts = MethodOptions {
                threads: 1,
                backend,
                ..Default::default()
            };
            let Ok(mut m) = open_method_with(kind, &opts) else { continue };
            let windows: &[usize] = if kind == MethodKind::Temporal { &[4, 8, 16] } else { &[1] };
            let suffix = if backend == ort {
                String::new()
            } else {
                format!("_{}", backend.name())
            };
            for &w in windows {
                let id = if kind == MethodKind::Temporal {
                    format!("{}_w{w}{suffix}", kind.name())
                } else {
                    format!("{}{suffix}", kind.name())
                };
                // 8 frames per iteration (16 for window 16, so that a whole window runs); criterion
                // reports frames per second (throughput), i.e. 1000 / ms per frame.
                let clip = &frames[..w.max(8)];
                g.throughput(Throughput::Elements(clip.len() as u64));
                g.bench_with_input(BenchmarkId::new(id, n), &n, |b, _| b.iter(|| through_pipeline(m.as_mut(), clip, w)));
            }
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
