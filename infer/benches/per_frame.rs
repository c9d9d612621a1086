//! The per-frame path of spade-infer (cargo bench -p spade-infer): the classical baselines, and
//! a model's padding/tiling/window machinery around ONNX Runtime, at 128, 256 and 512; temporal
//! windows of 4, 8 and 16.
//! Model timings use whatever models/*.onnx this build embeds; without them only the baselines run.
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use spade_core::Frame;
use spade_infer::methods::{Method, MethodKind, open_method};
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
        for kind in [MethodKind::Identity, MethodKind::Yang2010, MethodKind::Frame, MethodKind::Temporal] {
            let Ok(mut m) = open_method(kind) else { continue };
            let windows: &[usize] = if kind == MethodKind::Temporal { &[4, 8, 16] } else { &[1] };
            for &w in windows {
                let id = if kind == MethodKind::Temporal {
                    format!("{}_w{w}", kind.name())
                } else {
                    kind.name().to_string()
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
