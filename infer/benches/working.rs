//! The working-resolution path at real sizes (cargo bench -p spade-infer --bench working): the
//! area reduction, the guided upsampling back to full size, and a whole frame through the
//! embedded frame model at working resolution (dense, and sparse on a frame with one highlight
//! and on a frame with none; ONNX Runtime f32, OpenVINO f32 and OpenVINO bf16), at 720p, 1080p and 4K, beside the same model on the full frame
//! tiled (the baseline it replaces; 720p only: seconds per frame).
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use spade_core::Frame;
use spade_infer::methods::{MethodKind, MethodOptions, open_method_with};
use spade_infer::model::Backend;
use spade_infer::working::{Scale, Sparse, auto_factor, guided_upsample, resize_area, working_dims};

/// A textured frame with a few bright spots (`spots`: how many).
fn scene(w: usize, h: usize, spots: usize) -> Frame {
    let mut f = Frame::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let t = ((x * 31 + y * 17) % 97) as f32 / 97.0;
            f.set_pixel(x, y, [0.3 + 0.2 * t, 0.2 + 0.1 * t, 0.1]);
        }
    }
    for k in 0..spots {
        let (cx, cy, r) = (w / 3 + k * w / 5, h / 2, (h / 20).max(2));
        for y in cy.saturating_sub(r)..(cy + r).min(h) {
            for x in cx.saturating_sub(r)..(cx + r).min(w) {
                f.set_pixel(x, y, [1.0, 1.0, 1.0]);
            }
        }
    }
    f
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("working");
    g.sample_size(10);
    for (name, w, h) in [("720p", 1280usize, 720usize), ("1080p", 1920, 1080), ("4k", 3840, 2160)] {
        let f = scene(w, h, 2);
        let (lw, lh) = working_dims(w, h, auto_factor(w, h, 128));
        let low = resize_area(&f, lw, lh);
        let low_out = low.map(|v| v.min(0.6));
        g.bench_function(BenchmarkId::new("resize_area", name), |b| b.iter(|| resize_area(&f, lw, lh)));
        g.bench_function(BenchmarkId::new("guided_upsample", name), |b| {
            b.iter(|| guided_upsample(&f, &low, &low_out))
        });
        for (label, backend) in [
            ("ort", Backend::Ort),
            ("openvino-f32", Backend::OpenVino(spade_infer::openvino_backend::Precision::F32)),
            ("openvino-bf16", Backend::OpenVino(spade_infer::openvino_backend::Precision::Bf16)),
        ] {
            for (mode, sparse, spots) in [
                ("dense", None, 2),
                ("sparse", Some(Sparse::default()), 2),
                ("sparse-clean", Some(Sparse::default()), 0),
            ] {
                let opts = MethodOptions {
                    threads: 2,
                    backend,
                    scale: Some(Scale::Auto),
                    sparse,
                    ..Default::default()
                };
                let Ok(mut m) = open_method_with(MethodKind::Frame, &opts) else {
                    continue;
                };
                let input = scene(w, h, spots);
                g.bench_function(BenchmarkId::new(format!("frame_{label}_{mode}"), name), |b| {
                    b.iter(|| m.process(std::slice::from_ref(&input)).unwrap())
                });
            }
        }
        if name == "720p" {
            let opts = MethodOptions {
                threads: 2,
                tile: Some(512),
                ..Default::default()
            };
            if let Ok(mut m) = open_method_with(MethodKind::Frame, &opts) {
                g.bench_function(BenchmarkId::new("frame_ort_full_resolution_tiled", name), |b| {
                    b.iter(|| m.process(std::slice::from_ref(&f)).unwrap())
                });
            }
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
