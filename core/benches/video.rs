//! Video decode and encode through the ffmpeg program, per frame, at 256x256 and 512x512: what
//! spade-infer pays outside the model (cargo bench -p spade-core --bench video). `convert`: a
//! 1080p frame's f32 -> 8-bit conversion and NaN check against the per-value code they replaced.
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use spade_core::Frame;
use spade_core::video::{VideoReader, VideoWriter, VideoWriterOptions, ffmpeg};

const FRAMES: u64 = 32;

fn bench(c: &mut Criterion) {
    let Ok(ff) = ffmpeg() else {
        eprintln!("no ffmpeg: skipping the video benches (scripts/bootstrap.sh infer installs it)");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let mut g = c.benchmark_group("video");
    g.sample_size(10);
    g.throughput(Throughput::Elements(FRAMES));
    for n in [256usize, 512] {
        let clip = dir.path().join(format!("clip{n}.mp4"));
        let ok = std::process::Command::new(&ff)
            .args(["-loglevel", "error", "-y", "-f", "lavfi", "-i"])
            .arg(format!("testsrc2=size={n}x{n}:rate=30:duration={}", FRAMES as f64 / 30.0))
            .args(["-c:v", "libx264", "-crf", "18", "-pix_fmt", "yuv420p"])
            .arg(&clip)
            .status()
            .unwrap()
            .success();
        assert!(ok, "ffmpeg could not make the test clip");
        let frames: Vec<Frame> = VideoReader::open(&clip).unwrap().map(|f| f.unwrap()).collect();
        assert_eq!(frames.len() as u64, FRAMES);
        g.bench_with_input(BenchmarkId::new("decode_h264", n), &n, |b, _| {
            b.iter(|| VideoReader::open(&clip).unwrap().map(|f| f.unwrap().width()).sum::<usize>())
        });
        let out = dir.path().join(format!("out{n}.mp4"));
        g.bench_with_input(BenchmarkId::new("encode_h264_crf18", n), &n, |b, _| {
            b.iter(|| {
                let mut w = VideoWriter::create(&out, n, n, &VideoWriterOptions::default()).unwrap();
                for f in &frames {
                    w.write(f).unwrap();
                }
                w.finish().unwrap()
            })
        });
    }
    g.finish();
}

/// The writer's f32 -> 8-bit conversion and the input's NaN check at 1620x1080, each beside the
/// value-by-value code it replaced (a `round` call per value; a short-circuit search).
fn convert(c: &mut Criterion) {
    let (w, h) = (1620usize, 1080usize);
    let data: Vec<f32> = (0..w * h * 3).map(|i| ((i * 7919) % 1000) as f32 / 999.0).collect();
    let f = Frame::from_vec(w, h, data).unwrap();
    let mut g = c.benchmark_group("convert");
    g.sample_size(20);
    g.bench_function("to_rgb8_round_1080p", |b| {
        b.iter(|| {
            f.data()
                .iter()
                .map(|&v| if v.is_nan() { 0 } else { (v.clamp(0.0, 1.0) * 255.0).round() as u8 })
                .collect::<Vec<u8>>()
        })
    });
    let mut buf = Vec::new();
    g.bench_function("to_rgb8_into_1080p", |b| {
        b.iter(|| {
            f.to_rgb8_into(&mut buf);
            buf.len()
        })
    });
    g.bench_function("non_finite_position_1080p", |b| {
        b.iter(|| f.data().iter().position(|v| !v.is_finite()))
    });
    g.bench_function("first_non_finite_1080p", |b| b.iter(|| f.first_non_finite()));
    g.finish();
}

criterion_group!(benches, bench, convert);
criterion_main!(benches);
