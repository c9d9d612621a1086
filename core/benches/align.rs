//! The aligned model's Rust stage: flow estimation (one direction) and candidate assembly for one
//! centre frame, at 256x256 (SPADE-2) and 640x360. `cargo bench -p spade-core --bench align`.
use criterion::{Criterion, criterion_group, criterion_main};
use spade_core::Frame;
use spade_core::align::{self, FlowParams, Grey, Neighbour, View};

fn texture(w: usize, h: usize, dx: f32) -> Frame {
    let mut f = Frame::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let (xf, yf) = (x as f32 - dx, y as f32);
            let v = 0.5 + 0.2 * (xf * 0.21).sin() * (yf * 0.17).cos() + 0.1 * ((xf + 2.0 * yf) * 0.07).sin();
            f.set_pixel(x, y, [v, v * 0.9, v * 0.8]);
        }
    }
    f
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("align");
    g.sample_size(10);
    for (w, h) in [(256, 256), (640, 360)] {
        let (a, b) = (texture(w, h, 0.0), texture(w, h, 3.0));
        let (ga, gb) = (Grey::luma(&a), Grey::luma(&b));
        g.bench_function(format!("estimate_{w}x{h}"), |bn| {
            bn.iter(|| align::estimate(&ga, &gb, None, None, &FlowParams::default()))
        });
        let f = align::estimate(&ga, &gb, None, None, &FlowParams::default());
        let valid = vec![true; w * h];
        let hl = vec![0.0; w * h];
        g.bench_function(format!("candidates_window5_{w}x{h}"), |bn| {
            bn.iter(|| {
                let nb = || {
                    Some(Some(Neighbour {
                        view: View {
                            input: b.data(),
                            highlight: &hl,
                        },
                        field: &f,
                        valid: &valid,
                    }))
                };
                let slots = vec![nb(), nb(), None, nb(), nb()];
                align::candidates(
                    (w, h),
                    View {
                        input: a.data(),
                        highlight: &hl,
                    },
                    a.data(),
                    &slots,
                    (0, 0, w, h),
                    0.0,
                )
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
