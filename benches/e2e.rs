//! End-to-end benchmarks (plain `cargo bench` at the root runs these and every crate's own):
//! - `clip`: decode -> method -> encode, the first 16 frames of the demo clip (256x256) through
//!   ffmpeg, spade-infer's pipeline and an H.264 writer, per method (identity is the floor: what
//!   decoding and encoding alone cost);
//! - `render`: one sequence rendered by Blender (4 frames, 32x32, with flow) through
//!   spade-datagen's library, Blender's start-up included (skipped where Blender is absent);
//! - `report`: `spade-report eval` of identity and yang2010 over the fixture's test split, then
//!   the tables by material;
//! - `encode`: 8 frames of 1620x1080 (the demo clip's first frames enlarged) through the H.264
//!   writer at x264's medium and veryfast presets (spade-infer's default since the seventeenth
//!   session), CRF 18: what the preset costs at 1080p.
use criterion::{Criterion, criterion_group, criterion_main};
use spade_core::video::{VideoReader, VideoWriter, VideoWriterOptions};
use spade_infer::methods::{MethodKind, MethodOptions, open_method_with};
use spade_infer::pipeline::{RunOptions, run};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn clip(c: &mut Criterion) {
    let mut g = c.benchmark_group("clip");
    g.sample_size(10);
    let input = root().join("assets/demo/input.mp4");
    let d = tempfile::tempdir().unwrap();
    for (kind, window) in [
        (MethodKind::Identity, 1),
        (MethodKind::Yang2010, 1),
        (MethodKind::Frame, 1),
        (MethodKind::Temporal, 8),
    ] {
        let opts = MethodOptions {
            threads: 2,
            ..Default::default()
        };
        let Ok(mut m) = open_method_with(kind, &opts) else {
            eprintln!("clip/{kind:?}: skipped (no embedded model in this build)");
            continue;
        };
        let out = d.path().join(format!("{kind:?}.mp4"));
        g.bench_function(format!("{kind:?}_demo16_256").to_lowercase(), |b| {
            b.iter(|| {
                let reader = VideoReader::open(&input).unwrap();
                let (w, h) = (reader.info().width, reader.info().height);
                let mut writer = VideoWriter::create(&out, w, h, &VideoWriterOptions::default()).unwrap();
                let mut src = reader.take(16);
                let run_opts = RunOptions {
                    window,
                    overlap: window / 4,
                    skip_clean: None,
                    ..Default::default()
                };
                run(&mut src, m.as_mut(), &run_opts, &AtomicBool::new(false), &mut |e| {
                    writer
                        .write(&e.output)
                        .map_err(|err| spade_infer::pipeline::RunError::Io(err.to_string()))
                })
                .unwrap();
                writer.finish().unwrap()
            })
        });
    }
    g.finish();
}

fn render(c: &mut Criterion) {
    let blender = PathBuf::from("blender");
    if std::process::Command::new(&blender).arg("--version").output().is_err() {
        eprintln!("render: skipped (no blender on PATH: scripts/bootstrap.sh full installs it)");
        return;
    }
    let mut g = c.benchmark_group("render");
    g.sample_size(10);
    g.bench_function("one_sequence_4x32x32_flow", |b| {
        b.iter_with_setup(
            || tempfile::tempdir().unwrap(),
            |d| {
                let job = spade_datagen::render::RenderJob {
                    out: d.path().join("data"),
                    settings: spade_datagen::plan::Settings {
                        sequences: 1,
                        frames: 4,
                        res: 32,
                        samples: 4,
                        seed: 5,
                        gt: spade_core::dataset::GtMode::SameRoughness,
                        engine: spade_datagen::plan::Engine::Cycles,
                        flow: true,
                        exr: false,
                        fps: 30,
                        keyframes: 16,
                        assets: Vec::new(),
                        hdris: Vec::new(),
                        recipe: spade_datagen::plan::Recipe::Mini,
                        artefacts: false,
                        worlds: Vec::new(),
                        photos: Vec::new(),
                        fonts: Vec::new(),
                        sources: Vec::new(),
                        grain: spade_datagen::plan::Grain::Fixed,
                        glint_lights: 0.0,
                        window_lights: 0.0,
                        white_glaze: 0.0,
                    },
                    shard: (0, 1),
                    only: None,
                    blender: blender.clone(),
                    timeout: std::time::Duration::from_secs(300),
                    quiet: true,
                };
                let s = spade_datagen::render::render(&job).unwrap();
                assert_eq!(s.rendered, 1);
                d
            },
        )
    });
    g.finish();
}

fn report(c: &mut Criterion) {
    let mut g = c.benchmark_group("report");
    g.sample_size(10);
    let data: &Path = &root().join("fixtures/tiny");
    g.bench_function("eval_identity_yang2010_fixture_test_by_material", |b| {
        b.iter_with_setup(
            || tempfile::tempdir().unwrap(),
            |d| {
                let opts = spade_report::eval::EvalOptions {
                    split: spade_core::dataset::Split::Test,
                    ssim: spade_metrics::SsimKind::Uniform7,
                    quiet: true,
                    window: 8,
                    overlap: 2,
                    frames_out: None,
                };
                for kind in [MethodKind::Identity, MethodKind::Yang2010] {
                    let mut m = open_method_with(kind, &MethodOptions::default()).unwrap();
                    spade_report::eval::eval_method(data, d.path(), m.as_mut(), &opts).unwrap();
                }
                let records = spade_metrics::report::load_results(d.path(), None).unwrap();
                let table = spade_metrics::report::build(&records, spade_metrics::report::GroupBy::Material);
                (d, table)
            },
        )
    });
    g.finish();
}

fn encode(c: &mut Criterion) {
    use spade_core::video::{VideoCodec, X264Preset};
    let mut g = c.benchmark_group("encode");
    g.sample_size(10);
    let frames: Vec<spade_core::Frame> = VideoReader::open(root().join("assets/demo/input.mp4"))
        .unwrap()
        .take(8)
        .map(|f| spade_infer::working::upsample_bilinear(&f.unwrap(), 1620, 1080))
        .collect();
    let d = tempfile::tempdir().unwrap();
    for preset in [X264Preset::Medium, X264Preset::Veryfast] {
        let out = d.path().join(format!("{}.mp4", preset.as_str()));
        let opts = VideoWriterOptions {
            codec: VideoCodec::H264 { crf: 18, preset },
            ..Default::default()
        };
        g.bench_function(format!("{}_1080x8", preset.as_str()), |b| {
            b.iter(|| {
                let mut writer = VideoWriter::create(&out, 1620, 1080, &opts).unwrap();
                for f in &frames {
                    writer.write(f).unwrap();
                }
                writer.finish().unwrap()
            })
        });
    }
    g.finish();
}

criterion_group!(benches, clip, render, report, encode);
criterion_main!(benches);
