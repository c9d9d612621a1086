//! OpenVINO runs the same ONNX file as ONNX Runtime: f32 to float rounding, bf16 within a stated
//! bound, on a real frame and on the stiff inputs (black, white, a hard checkerboard, values next to
//! zero), for both embedded models, at shapes that are not the training crop.

use spade_core::Frame;
use spade_core::sequence::FrameSource;
use spade_infer::model::{Backend, OnnxModel};
use spade_infer::onnx_method::embedded;
use spade_infer::openvino_backend::Precision;
use std::path::Path;

fn demo_frames(n: usize, w: usize, h: usize) -> Vec<Frame> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/demo/input.mp4");
    let mut src = FrameSource::open(&path).expect("demo clip");
    (0..n)
        .map(|_| {
            let f = src.next().expect("enough frames").expect("decodes");
            // The top-left corner of the object's frame: real texture and highlights.
            let mut c = Frame::new(w, h);
            for y in 0..h {
                for x in 0..w {
                    c.set_pixel(x, y, f.pixel(64 + x, 64 + y));
                }
            }
            c
        })
        .collect()
}

fn stiff(w: usize, h: usize) -> Vec<(&'static str, Frame)> {
    let mut checker = Frame::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let v = ((x / 2 + y / 2) % 2) as f32;
            checker.set_pixel(x, y, [v, v, v]);
        }
    }
    vec![
        ("black", Frame::filled(w, h, [0.0; 3])),
        ("white", Frame::filled(w, h, [1.0; 3])),
        ("checkerboard", checker),
        ("next to zero", Frame::filled(w, h, [1e-7, 0.0, 3e-8])),
    ]
}

/// Largest and mean absolute difference.
fn diff(a: &[f32], b: &[f32]) -> (f32, f32) {
    assert_eq!(a.len(), b.len());
    let mut worst = 0.0f32;
    let mut sum = 0.0f64;
    for (x, y) in a.iter().zip(b) {
        assert!(x.is_finite() && y.is_finite(), "non-finite output {x} / {y}");
        let d = (x - y).abs();
        worst = worst.max(d);
        sum += d as f64;
    }
    (worst, (sum / a.len() as f64) as f32)
}

fn planar(frames: &[Frame]) -> Vec<f32> {
    frames.iter().flat_map(|f| f.to_planar()).collect()
}

/// Run `frames` through ONNX Runtime and through OpenVINO at both precisions; return the f32 and
/// the bf16 (worst, mean) differences of `diffuse` and `highlight` against ONNX Runtime.
fn compare(bytes: &[u8], temporal: bool, frames: &[Frame]) -> [((f32, f32), (f32, f32)); 2] {
    let (w, h) = frames[0].dims();
    let n = frames.len() as i64;
    let shape: Vec<i64> = if temporal {
        vec![1, n, 3, h as i64, w as i64]
    } else {
        vec![n, 3, h as i64, w as i64]
    };
    let data = planar(frames);
    let mut reference = OnnxModel::from_bytes(bytes, "test model", 2).unwrap();
    assert_eq!(reference.backend(), Backend::Ort);
    let want = reference.run(&shape, &data).unwrap();
    [Precision::F32, Precision::Bf16].map(|p| {
        let mut m = OnnxModel::from_bytes_on(bytes, "test model", 2, Backend::OpenVino(p)).unwrap();
        assert_eq!(m.backend(), Backend::OpenVino(p));
        let got = m.run(&shape, &data).unwrap();
        assert_eq!(got.shape, want.shape);
        // Twice: the second call reuses the compiled shape and must give the same numbers.
        let again = m.run(&shape, &data).unwrap();
        assert_eq!(again.diffuse, got.diffuse);
        (diff(&got.diffuse, &want.diffuse), diff(&got.highlight, &want.highlight))
    })
}

fn check(name: &str, bytes: &[u8], temporal: bool, frames: &[Frame]) {
    let [(f32_d, f32_h), (bf_d, bf_h)] = compare(bytes, temporal, frames);
    eprintln!("{name}: f32 diffuse {f32_d:?} highlight {f32_h:?}; bf16 diffuse {bf_d:?} highlight {bf_h:?}");
    assert!(
        f32_d.0 < 1e-5 && f32_h.0 < 1e-5,
        "{name}: OpenVINO f32 differs from ONNX Runtime: {f32_d:?} {f32_h:?}"
    );
    // bf16 keeps 8 bits of mantissa: about two 8-bit levels at worst, a tenth of one on average.
    assert!(bf_d.0 < 0.03 && bf_d.1 < 1e-3, "{name}: bf16 diffuse off by {bf_d:?}");
    assert!(bf_h.0 < 0.05 && bf_h.1 < 2e-3, "{name}: bf16 highlight off by {bf_h:?}");
}

#[test]
fn openvino_matches_onnx_runtime_on_the_frame_model() {
    let Some(bytes) = embedded::FRAME else {
        eprintln!("no embedded frame model in this build; nothing to compare");
        return;
    };
    check("frame, demo crop 80x48", bytes, false, &demo_frames(2, 80, 48));
    for (name, f) in stiff(64, 32) {
        check(&format!("frame, {name}"), bytes, false, &[f]);
    }
}

#[test]
fn openvino_matches_onnx_runtime_on_the_temporal_model() {
    let Some(bytes) = embedded::TEMPORAL else {
        eprintln!("no embedded temporal model in this build; nothing to compare");
        return;
    };
    check("temporal, demo crop 3 x 80x48", bytes, true, &demo_frames(3, 80, 48));
    for (name, f) in stiff(48, 32) {
        check(&format!("temporal, {name}"), bytes, true, &[f.clone(), f]);
    }
}

#[test]
fn a_model_that_breaks_the_contract_is_refused_before_openvino_sees_it() {
    let bytes = spade_onnx::passthrough_model(false, "image");
    let err = OnnxModel::from_bytes_on(&bytes, "odd.onnx", 1, Backend::OpenVino(Precision::F32))
        .err()
        .expect("refused")
        .to_string();
    assert!(err.contains("odd.onnx") && err.contains("specular"), "{err}");
}
