//! The spade-infer command line as a user meets it: exit codes, messages, nothing lost.

use std::path::Path;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_spade-infer"))
}

fn make_clip(p: &Path, frames: u32) {
    let out = Command::new("ffmpeg")
        .args([
            "-v",
            "error",
            "-y",
            "-nostdin",
            "-f",
            "lavfi",
            "-i",
            "testsrc=size=64x48:rate=25",
            "-frames:v",
        ])
        .arg(frames.to_string())
        .args(["-c:v", "libx264", "-pix_fmt", "yuv420p"])
        .arg(p)
        .output()
        .unwrap();
    assert!(out.status.success());
}

#[test]
fn identity_runs_end_to_end_with_default_output_name() {
    let d = tempfile::tempdir().unwrap();
    let clip = d.path().join("clip.mp4");
    make_clip(&clip, 12);
    let out = bin().arg(&clip).args(["--method", "identity", "--json"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["frames"], 12);
    let produced = d.path().join("clip_diffuse.mp4");
    let info = spade_core::video::probe(&produced).unwrap();
    assert_eq!(info.frames, Some(12));
    assert_eq!(info.fps, spade_core::video::Rational::new(25, 1));
    // An existing output is kept unless --force.
    let again = bin().arg(&clip).args(["--method", "identity"]).output().unwrap();
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("pass --force"));
}

#[test]
fn temporal_without_a_trained_model_says_so_and_writes_nothing() {
    let d = tempfile::tempdir().unwrap();
    let clip = d.path().join("clip.mp4");
    make_clip(&clip, 3);
    let out = bin().arg(&clip).arg("--temporal").output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no trained temporal model"), "{err}");
    assert!(!d.path().join("clip_diffuse.mp4").exists());
}

#[test]
fn missing_input_and_non_video_exit_2_naming_the_file() {
    let d = tempfile::tempdir().unwrap();
    let out = bin()
        .arg(d.path().join("nope.mp4"))
        .args(["--method", "identity"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("nope.mp4"));
    let txt = d.path().join("text.mov");
    std::fs::write(&txt, "hello").unwrap();
    let out = bin().arg(&txt).args(["--method", "identity"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("text.mov") && err.contains("not a video"), "{err}");
    let names: Vec<_> = std::fs::read_dir(d.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names.len(), 1, "nothing written: {names:?}");
}

#[test]
fn a_frame_folder_goes_to_a_frame_folder() {
    let d = tempfile::tempdir().unwrap();
    let frames = d.path().join("frames");
    std::fs::create_dir(&frames).unwrap();
    for i in 1..=3 {
        spade_core::image_io::write_png(
            frames.join(format!("{i:04}.png")),
            &spade_core::Frame::filled(8, 6, [0.1, 0.5, 0.9]),
            spade_core::image_io::PngDepth::Eight,
        )
        .unwrap();
    }
    let out = bin().arg(&frames).args(["--method", "identity", "-q"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let f = spade_core::folder::ImageFolder::open(d.path().join("frames_diffuse")).unwrap();
    assert_eq!(f.len(), 3);
    assert_eq!(
        f.read(0).unwrap().to_rgb8(),
        spade_core::Frame::filled(8, 6, [0.1, 0.5, 0.9]).to_rgb8()
    );
}

#[test]
fn the_product_binary_does_not_link_libtorch() {
    let out = Command::new("readelf")
        .arg("-d")
        .arg(env!("CARGO_BIN_EXE_spade-infer"))
        .output()
        .unwrap();
    assert!(out.status.success());
    let dynamic = String::from_utf8_lossy(&out.stdout);
    assert!(dynamic.contains("NEEDED"), "readelf printed the dynamic section");
    assert!(!dynamic.contains("torch") && !dynamic.contains("c10"), "{dynamic}");
    // ONNX Runtime is loaded at run time, not linked.
    assert!(!dynamic.contains("onnxruntime"), "{dynamic}");
}
