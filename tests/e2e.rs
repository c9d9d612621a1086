//! The whole chain on a tiny scale, as a user runs it: render -> train -> export -> infer -> report.

use std::path::PathBuf;
use std::process::Command;

/// The workspace's binaries sit next to this test's `deps/` folder (cargo test --workspace builds them).
fn tool(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let p = exe.parent().unwrap().parent().unwrap().join(name);
    assert!(p.exists(), "{} not built: run `cargo test --workspace`", p.display());
    p
}

fn ok(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{cmd:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn render_train_export_infer_report() {
    let d = tempfile::tempdir().unwrap();
    let p = |s: &str| d.path().join(s);
    ok(Command::new(tool("spade-datagen"))
        .args([
            "render",
            "--sequences",
            "3",
            "--frames",
            "4",
            "--res",
            "32",
            "--samples",
            "4",
            "--seed",
            "9",
            "--flow",
            "-q",
            "--out",
        ])
        .arg(p("ds")));
    ok(Command::new(tool("spade-train"))
        .args([
            "fit", "--arch", "temporal", "--epochs", "1", "--steps", "2", "--window", "4", "--crop", "32", "--batch", "8", "--width", "8",
            "-q", "--data",
        ])
        .arg(p("ds"))
        .arg("--out")
        .arg(p("run")));
    ok(Command::new(tool("spade-train"))
        .arg("export")
        .arg(p("run"))
        .arg("--out")
        .arg(p("m.onnx")));
    let seq = std::fs::read_dir(p("ds"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|x| x.join("meta.json").exists())
        .unwrap();
    let json = ok(Command::new(tool("spade-infer"))
        .arg(seq.join("specular"))
        .arg("-o")
        .arg(p("out"))
        .args(["--method", "temporal", "--window", "4", "--overlap", "1", "--json", "--model"])
        .arg(p("m.onnx")));
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["frames"], 4);
    assert_eq!(spade::core::folder::ImageFolder::open(p("out")).unwrap().len(), 4);
    ok(Command::new(tool("spade-report"))
        .args(["eval", "--quiet", "--split", "test", "--methods"])
        .arg(format!("identity,temporal:4={}", p("m.onnx").display()))
        .arg("--data")
        .arg(p("ds"))
        .arg("--out")
        .arg(p("results")));
    let table = ok(Command::new(tool("spade-report"))
        .arg("--results")
        .arg(p("results"))
        .args(["--by", "material"]));
    assert!(
        table.contains("identity") && table.contains("temporal-w4") && table.contains("PSNR (dB)"),
        "{table}"
    );
}
