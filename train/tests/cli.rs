//! spade-train's command line: errors name the file; fit -> card -> export works on the fixture.

use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_spade-train"))
}

#[test]
fn export_of_a_missing_run_is_a_clear_error() {
    let d = tempfile::tempdir().unwrap();
    let out = bin()
        .arg("export")
        .arg(d.path().join("nope"))
        .arg("--out")
        .arg(d.path().join("m.onnx"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("nope") && err.contains("config.json"), "{err}");
    assert!(!d.path().join("m.onnx").exists());
}

#[test]
fn fit_card_export_on_the_fixture() {
    let d = tempfile::tempdir().unwrap();
    let fixture = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/tiny");
    let run = d.path().join("run");
    let st = bin()
        .args([
            "fit", "--arch", "frame", "--epochs", "1", "--steps", "1", "--crop", "32", "--batch", "4", "--width", "8", "-q", "--data",
        ])
        .arg(&fixture)
        .arg("--out")
        .arg(&run)
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let card = bin().arg("card").arg(&run).output().unwrap();
    let text = String::from_utf8_lossy(&card.stdout);
    assert!(
        text.contains("# frame model card") && text.contains("parameters") && text.contains("epochs.csv"),
        "{text}"
    );
    let st = bin()
        .arg("export")
        .arg(&run)
        .arg("--out")
        .arg(d.path().join("m.onnx"))
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    assert!(std::fs::metadata(d.path().join("m.onnx")).unwrap().len() > 10_000);
}

#[test]
fn fit_on_some_materials_records_them_and_bad_or_absent_classes_are_named() {
    let d = tempfile::tempdir().unwrap();
    let fixture = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/tiny");
    let fit = |run: &str, materials: &str| {
        bin()
            .args([
                "fit", "--arch", "frame", "--epochs", "1", "--steps", "1", "--crop", "32", "--batch", "4", "--width", "8", "-q",
            ])
            .args(["--materials", materials, "--data"])
            .arg(&fixture)
            .arg("--out")
            .arg(d.path().join(run))
            .output()
            .unwrap()
    };
    // The fixture trains on one wood/organic and one metallic object.
    let st = fit("metal", "metallic");
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let cfg = std::fs::read_to_string(d.path().join("metal/config.json")).unwrap();
    assert!(cfg.contains("\"materials\": [\n    \"metallic\"\n  ]"), "{cfg}");
    // No training sequence of that class: an error naming it, and no run left behind.
    let st = fit("stone", "ceramic_stone");
    let err = String::from_utf8_lossy(&st.stderr);
    assert_eq!(st.status.code(), Some(2), "{err}");
    assert!(err.contains("no training sequences of material ceramic/stone"), "{err}");
    assert!(!d.path().join("stone/config.json").exists());
    let st = fit("gold", "gold");
    let err = String::from_utf8_lossy(&st.stderr);
    assert_eq!(st.status.code(), Some(2), "{err}");
    assert!(err.contains("--materials gold: not a material class"), "{err}");
}

#[test]
fn vgg_weights_reach_the_trainer_and_a_bad_file_is_named() {
    // The perceptual term is implemented (spade_train::vgg); the CLI passes the file on: a file
    // that is not VGG16 safetensors is refused by the loader, naming the file, and no run is left.
    let d = tempfile::tempdir().unwrap();
    let fixture = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/tiny");
    let bad = d.path().join("vgg16.safetensors");
    std::fs::write(&bad, b"not safetensors").unwrap();
    for (file, want) in [
        (bad.clone(), "not a readable safetensors file"),
        (d.path().join("absent.safetensors"), "no such file"),
    ] {
        let out = bin()
            .args([
                "fit", "--arch", "frame", "--epochs", "1", "--steps", "1", "--crop", "32", "--batch", "4", "--width", "8", "-q", "--data",
            ])
            .arg(&fixture)
            .arg("--out")
            .arg(d.path().join("run"))
            .arg("--vgg-weights")
            .arg(&file)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(&*file.to_string_lossy()) && err.contains(want), "{err}");
        assert!(!err.contains("not implemented"), "{err}");
        assert!(!d.path().join("run/config.json").exists(), "a refused run left its config behind");
    }
}
