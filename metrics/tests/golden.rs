//! PSNR and SSIM against scikit-image 0.26 (golden values made by tests/golden/make_golden.py).

use spade_core::image_io::read_image;
use spade_metrics::{SsimKind, psnr, ssim};
use std::path::PathBuf;

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

#[test]
fn psnr_and_ssim_match_scikit_image() {
    let g: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir().join("golden.json")).unwrap()).unwrap();
    let cases = g["cases"].as_array().unwrap();
    assert!(cases.len() >= 10);
    let mut gaussian_checked = 0;
    for c in cases {
        let name = c["name"].as_str().unwrap();
        let a = read_image(dir().join(format!("{name}_a.png"))).unwrap();
        let b = read_image(dir().join(format!("{name}_b.png"))).unwrap();
        let p = psnr(&b, &a).unwrap();
        match &c["psnr"] {
            serde_json::Value::String(s) if s == "inf" => assert_eq!(p, f64::INFINITY, "{name}"),
            v => {
                let want = v.as_f64().unwrap();
                assert!((p - want).abs() < 1e-6, "{name}: psnr {p} vs scikit-image {want}");
            }
        }
        let s = ssim(&b, &a, SsimKind::Uniform7).unwrap();
        let want = c["ssim_uniform7"].as_f64().unwrap();
        assert!((s - want).abs() < 1e-5, "{name}: ssim {s} vs scikit-image {want}");
        if let Some(want) = c["ssim_gaussian11"].as_f64() {
            let s = ssim(&b, &a, SsimKind::Gaussian11).unwrap();
            assert!((s - want).abs() < 1e-5, "{name}: gaussian ssim {s} vs scikit-image {want}");
            gaussian_checked += 1;
        }
    }
    assert!(gaussian_checked >= 6);
}
