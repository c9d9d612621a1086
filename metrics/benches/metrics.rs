//! Each metric at 256x256 and 512x512 (cargo bench -p spade-metrics).
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use spade_core::Frame;
use spade_core::flow::Flow;
use spade_metrics::temporal::{diff_vs_target, warping_error};
use spade_metrics::{SsimKind, highlight_error, psnr, ssim};

fn frame(n: usize, seed: u32) -> Frame {
    let mut f = Frame::new(n, n);
    let mut s = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
    for v in f.data_mut() {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        *v = (s % 1000) as f32 / 999.0;
    }
    f
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("metrics");
    g.sample_size(20);
    for n in [256usize, 512] {
        let (a, b, i) = (frame(n, 1), frame(n, 2), frame(n, 3));
        let flow = Flow::zeros(n, n);
        g.bench_with_input(BenchmarkId::new("psnr", n), &n, |bn, _| bn.iter(|| psnr(&a, &b).unwrap()));
        g.bench_with_input(BenchmarkId::new("ssim_uniform7", n), &n, |bn, _| {
            bn.iter(|| ssim(&a, &b, SsimKind::Uniform7).unwrap())
        });
        g.bench_with_input(BenchmarkId::new("ssim_gaussian11", n), &n, |bn, _| {
            bn.iter(|| ssim(&a, &b, SsimKind::Gaussian11).unwrap())
        });
        g.bench_with_input(BenchmarkId::new("highlight_error", n), &n, |bn, _| {
            bn.iter(|| highlight_error(&a, &b, &i).unwrap())
        });
        g.bench_with_input(BenchmarkId::new("tc_vs_target", n), &n, |bn, _| {
            bn.iter(|| diff_vs_target(&a, &b, &i, &a).unwrap())
        });
        g.bench_with_input(BenchmarkId::new("warping_error", n), &n, |bn, _| {
            bn.iter(|| warping_error(&a, &b, &flow, &flow).unwrap())
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
