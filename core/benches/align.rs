//! The aligned model's Rust stage: flow estimation (one direction) and candidate assembly for one
//! centre frame, at 256x256 (SPADE-2) and 640x360; a step between neighbours both ways by
//! Lucas-Kanade with the motion model's fill (`--flow model`), by TV-L1 plain and with the ring
//! planes' fill (`tvl1`, `tvl1-ring`) and with the ring fill and dominant planes where saturated
//! (`tvl1-plane`), under a disc of glare; one TV-L1 flow at 1920x1080.
//! `cargo bench -p spade-core --bench align`.
use criterion::{Criterion, criterion_group, criterion_main};
use spade_core::Frame;
use spade_core::align::{self, FlowParams, Grey, Neighbour, View};
use spade_core::motion::{self, FillParams, RingParams, StepFrame};
use spade_core::tvl1::{self, StepFill, TvL1Params};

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
    for (w, h) in [(256, 256), (640, 360)] {
        let (a, b) = (Grey::luma(&texture(w, h, 0.0)), Grey::luma(&texture(w, h, 3.0)));
        // A disc of glare a fifth of the short side wide, zero confidence under it.
        let r = (w.min(h) / 10) as f32;
        let unsure: Vec<bool> = (0..w * h)
            .map(|i| ((i % w) as f32 - w as f32 / 2.0).hypot((i / w) as f32 - h as f32 / 2.0) < r)
            .collect();
        let conf = Grey {
            width: w,
            height: h,
            data: unsure.iter().map(|&u| if u { 0.0 } else { 1.0 }).collect(),
        };
        let (fa, fb) = (
            StepFrame {
                grey: &a,
                conf: &conf,
                unsure: &unsure,
            },
            StepFrame {
                grey: &b,
                conf: &conf,
                unsure: &unsure,
            },
        );
        g.bench_function(format!("step_lk_model_{w}x{h}"), |bn| {
            bn.iter(|| motion::step(&fa, &fb, &FlowParams::default(), &FillParams::default()))
        });
        let tp = TvL1Params::default();
        g.bench_function(format!("step_tvl1_{w}x{h}"), |bn| {
            bn.iter(|| tvl1::step(&fa, &fb, &tp, &StepFill::Plain))
        });
        let rings = StepFill::Rings(RingParams::default());
        g.bench_function(format!("step_tvl1_ring_{w}x{h}"), |bn| {
            bn.iter(|| tvl1::step(&fa, &fb, &tp, &rings))
        });
        // `tvl1-plane`: the disc saturated, ring planes there, and both directions' dominant planes.
        g.bench_function(format!("step_tvl1_plane_{w}x{h}"), |bn| {
            bn.iter(|| tvl1::plane_step(&fa, &fb, (&unsure, &unsure), &tp))
        });
    }
    let (w, h) = (1920, 1080);
    let (a, b) = (Grey::luma(&texture(w, h, 0.0)), Grey::luma(&texture(w, h, 3.0)));
    g.bench_function(format!("estimate_{w}x{h}"), |bn| {
        bn.iter(|| align::estimate(&a, &b, None, None, &FlowParams::default()))
    });
    g.bench_function(format!("estimate_tvl1_{w}x{h}"), |bn| {
        bn.iter(|| tvl1::estimate(&a, &b, (None, None), None, &TvL1Params::default()))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
