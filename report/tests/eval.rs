//! eval -> results JSONL -> report, on a small synthetic dataset written by the test: a
//! coloured textured surface under a moving white highlight, with exact flow.

use spade_core::Frame;
use spade_core::dataset::{Manifest, MaterialClass, SequenceEntry, Split};
use spade_core::flow::Flow;
use spade_core::image_io::{PngDepth, write_png};
use spade_infer::methods::{MethodKind, open_method};
use spade_metrics::SsimKind;
use spade_metrics::records::{Record, read_records};
use spade_metrics::report::{Format, GroupBy, bootstrap_mean, build, load_results};
use spade_report::eval::{EvalOptions, eval_method};
use std::path::Path;

const W: usize = 32;
const H: usize = 24;

fn frames(seq: usize, t: usize, colour: [f32; 3]) -> (Frame, Frame) {
    let mut diffuse = Frame::new(W, H);
    let mut spec = Frame::new(W, H);
    for y in 0..H {
        for x in 0..W {
            // texture moves left 1 px per frame, the highlight moves right
            let k = ((x + t) / 4 + y / 4) % 2;
            let d = [colour[0] * (0.8 + 0.2 * k as f32), colour[1], colour[2] * (1.0 - 0.2 * k as f32)];
            let cx = 8.0 + 3.0 * t as f32 + seq as f32;
            let s = 0.6 * (-((x as f32 - cx).powi(2) + (y as f32 - 12.0).powi(2)) / 12.0).exp();
            diffuse.set_pixel(x, y, d);
            spec.set_pixel(x, y, [d[0] + s, d[1] + s, d[2] + s]);
        }
    }
    (spec, diffuse)
}

pub fn make_dataset(root: &Path) {
    let mut seqs = Vec::new();
    let specs = [
        ("seq_a", "obj_a", MaterialClass::Plastic, 10.0, [0.7, 0.2, 0.1]),
        ("seq_b", "obj_b", MaterialClass::Plastic, 20.0, [0.1, 0.5, 0.2]),
        ("seq_c", "obj_c", MaterialClass::CeramicStone, 50.0, [0.2, 0.2, 0.6]),
    ];
    for (i, (id, obj, mat, motion, colour)) in specs.iter().enumerate() {
        let dir = root.join(id);
        for sub in ["specular", "diffuse", "flow"] {
            std::fs::create_dir_all(dir.join(sub)).unwrap();
        }
        for t in 0..4 {
            let (s, d) = frames(i, t, *colour);
            write_png(dir.join(format!("specular/{:04}.png", t + 1)), &s, PngDepth::Eight).unwrap();
            write_png(dir.join(format!("diffuse/{:04}.png", t + 1)), &d, PngDepth::Eight).unwrap();
            let mut f = Flow::zeros(W, H);
            for p in f.data.iter_mut() {
                *p = [1.0, 0.0, -1.0, 0.0];
            }
            f.write(dir.join(format!("flow/{:04}.exr", t + 1))).unwrap();
        }
        seqs.push(SequenceEntry {
            id: id.to_string(),
            path: id.to_string(),
            split: Split::Test,
            frames: 4,
            width: W,
            height: H,
            object_id: obj.to_string(),
            material: *mat,
            motion_deg: *motion,
            scene: None,
            glare: None,
        });
    }
    let m = Manifest {
        version: 1,
        dataset_id: "synthetic-3".into(),
        blender_version: None,
        generator: serde_json::json!({"by": "metrics/tests/eval.rs"}),
        sequences: seqs,
        failures: vec![],
    };
    m.save(root).unwrap();
    m.check_files(root).unwrap();
}

/// The test split, scikit-image's SSIM, quiet, windows of 8 overlapping by 2.
fn test_opts() -> EvalOptions {
    EvalOptions {
        split: Split::Test,
        ssim: SsimKind::Uniform7,
        quiet: true,
        window: 8,
        overlap: 2,
        frames_out: None,
    }
}

/// `frames_out`: every output frame of the sequences evaluated in this run, as 16-bit PNG under
/// DIR/SEQUENCE/NNNN.png (identity: the input itself, to a 16-bit step); a rerun that finds every
/// sequence cached writes none.
#[test]
fn eval_writes_the_output_frames_it_scores_when_asked() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    std::fs::create_dir(&data).unwrap();
    make_dataset(&data);
    let frames_dir = d.path().join("frames");
    let opts = EvalOptions {
        frames_out: Some(frames_dir.clone()),
        ..test_opts()
    };
    let mut m = open_method(MethodKind::Identity).unwrap();
    eval_method(&data, &d.path().join("results"), m.as_mut(), &opts).unwrap();
    let manifest = Manifest::load(&data).unwrap();
    let seqs: Vec<_> = manifest.split(Split::Test).collect();
    assert_eq!(seqs.len(), 3);
    for s in &seqs {
        let input = spade_core::folder::ImageFolder::open(data.join(&s.path).join("specular")).unwrap();
        let out = spade_core::folder::ImageFolder::open(frames_dir.join(&s.id)).unwrap();
        assert_eq!(out.len(), input.len(), "{}", s.id);
        for i in 0..input.len() {
            let (a, b) = (input.read(i).unwrap(), out.read(i).unwrap());
            let diff = a.data().iter().zip(b.data()).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
            assert!(diff <= 1.0 / 65535.0 + 1e-6, "{} frame {i}: {diff}", s.id);
        }
    }
    // Cached: nothing evaluated, nothing written.
    std::fs::remove_dir_all(&frames_dir).unwrap();
    eval_method(&data, &d.path().join("results"), m.as_mut(), &opts).unwrap();
    assert!(!frames_dir.exists() || std::fs::read_dir(&frames_dir).unwrap().next().is_none());
}

#[test]
fn eval_caches_resumes_and_reports() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    let results = d.path().join("results");
    std::fs::create_dir(&data).unwrap();
    make_dataset(&data);
    let opts = test_opts();
    for kind in [MethodKind::Identity, MethodKind::Yang2010] {
        let mut m = open_method(kind).unwrap();
        let file = eval_method(&data, &results, m.as_mut(), &opts).unwrap();
        let recs = read_records(&file).unwrap();
        assert_eq!(recs.iter().filter(|r| matches!(r, Record::Frame(_))).count(), 12);
        assert_eq!(recs.iter().filter(|r| matches!(r, Record::Sequence(_))).count(), 3);
        // A second run finds every sequence done and appends nothing.
        let before = std::fs::read_to_string(&file).unwrap();
        eval_method(&data, &results, m.as_mut(), &opts).unwrap();
        assert_eq!(std::fs::read_to_string(&file).unwrap(), before);
    }
    // Regenerate the committed fixture: SPADE_WRITE_FIXTURE=1 cargo test -p spade-report --test eval
    if std::env::var_os("SPADE_WRITE_FIXTURE").is_some() {
        let fx = Path::new(env!("CARGO_MANIFEST_DIR")).join("../metrics/tests/fixtures/results/synthetic-3");
        std::fs::create_dir_all(&fx).unwrap();
        for m in ["identity", "yang2010"] {
            std::fs::copy(results.join(format!("synthetic-3/{m}.jsonl")), fx.join(format!("{m}.jsonl"))).unwrap();
        }
    }
    let recs = load_results(&results, Some("synthetic-3")).unwrap();
    assert_eq!(recs.len(), 6);
    for r in &recs {
        assert!(r.warping_error.is_some() && r.temporal_consistency_vs_target.is_some() && r.highlight_error.is_some());
        // Each record names its split (the manifest's); older files without it still read.
        assert_eq!(r.split, Some(Split::Test), "{}", r.sequence);
    }
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("../metrics/tests/fixtures/results");
    if !std::fs::read_to_string(committed.join("synthetic-3/identity.jsonl"))
        .unwrap()
        .contains("\"split\"")
    {
        let old = load_results(&committed, Some("synthetic-3")).unwrap();
        assert!(!old.is_empty() && old.iter().all(|r| r.split.is_none()));
    }
    let mean = |m: &str, f: fn(&spade_metrics::records::SequenceRecord) -> f64| {
        let v: Vec<f64> = recs.iter().filter(|r| r.method == m).map(f).collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    // On white highlights over coloured surfaces the classical method must beat doing nothing.
    assert!(mean("yang2010", |r| r.psnr) > mean("identity", |r| r.psnr) + 1.0);
    assert!(mean("yang2010", |r| r.highlight_error.unwrap()) < mean("identity", |r| r.highlight_error.unwrap()));
    let by_mat = build(&recs, GroupBy::Material);
    assert_eq!(by_mat.groups, vec![("ceramic/stone".to_string(), 1), ("plastic".to_string(), 2)]);
    // --by metal: metallic against every other class pooled; here one sequence made metallic.
    let mut mixed = recs.clone();
    let metal_seq = mixed[0].sequence.clone();
    for r in mixed.iter_mut().filter(|r| r.sequence == metal_seq) {
        r.material = MaterialClass::Metallic;
    }
    let by_metal = build(&mixed, GroupBy::Metal);
    assert_eq!(by_metal.groups, vec![("dielectric".to_string(), 2), ("metallic".to_string(), 1)]);
    let want = mixed
        .iter()
        .find(|r| r.sequence == metal_seq && r.method == "yang2010")
        .unwrap()
        .psnr;
    let got = by_metal
        .cells
        .iter()
        .find(|c| c.group == "metallic" && c.method == "yang2010" && c.metric == "psnr")
        .unwrap();
    assert_eq!((got.stat.n, got.stat.mean), (1, want));
    let text = build(&recs, GroupBy::None).render(Format::Table);
    assert!(
        text.contains("All sequences (3)") && text.contains("thesis temporal") && text.contains("27.08"),
        "{text}"
    );
    let by_motion = build(&recs, GroupBy::Motion);
    assert_eq!(
        by_motion.groups.iter().map(|g| g.0.as_str()).collect::<Vec<_>>(),
        ["<15", "15-30", ">=45"]
    );
}

#[test]
fn a_results_file_of_another_method_version_is_not_mixed_in() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    std::fs::create_dir(&data).unwrap();
    make_dataset(&data);
    let results = d.path().join("results");
    let opts = test_opts();
    let mut y = spade_infer::baselines::Yang2010::default();
    eval_method(&data, &results, &mut y, &opts).unwrap();
    let mut other = spade_infer::baselines::Yang2010 {
        sigma_range: 0.2,
        ..Default::default()
    };
    let err = eval_method(&data, &results, &mut other, &opts).unwrap_err().to_string();
    assert!(err.contains("yang2010.jsonl") && err.contains("move it away"), "{err}");
}

#[test]
fn score_json_follows_the_contract() {
    let d = tempfile::tempdir().unwrap();
    make_dataset(d.path());
    let seq = d.path().join("seq_a");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_spade-report"))
        .args(["score", "--json", "--pred"])
        .arg(seq.join("specular"))
        .arg("--target")
        .arg(seq.join("diffuse"))
        .arg("--input")
        .arg(seq.join("specular"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["frames"].as_array().unwrap().len(), 4);
    for k in ["index", "psnr", "ssim", "highlight_error"] {
        assert!(!v["frames"][0][k].is_null(), "{k}");
    }
    let s = &v["sequence"];
    assert!(s["psnr"].as_f64().unwrap() > 10.0);
    assert!(s["temporal_consistency"].is_number() && s["temporal_consistency_vs_target"].is_number());
    assert!(s["warping_error"].is_null(), "no --flow given");
    // Scoring the target against itself: infinite PSNR, reported as "inf".
    let same = std::process::Command::new(env!("CARGO_BIN_EXE_spade-report"))
        .args(["score", "--json", "--pred"])
        .arg(seq.join("diffuse"))
        .arg("--target")
        .arg(seq.join("diffuse"))
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&same.stdout).unwrap();
    assert_eq!(v["sequence"]["psnr"], "inf");
    assert_eq!(v["sequence"]["psnr_infinite_frames"], 4);
    assert_eq!(v["sequence"]["temporal_consistency_vs_target"], 0.0);
}

#[test]
fn eval_runs_model_files_under_their_label_and_window() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    std::fs::create_dir(&data).unwrap();
    make_dataset(&data);
    let model = d.path().join("m.onnx");
    std::fs::write(&model, spade_onnx::passthrough_model(true, "specular")).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_spade-report"))
        .args(["eval", "--quiet", "--data"])
        .arg(&data)
        .arg("--out")
        .arg(d.path().join("results"))
        .arg("--methods")
        .arg(format!(
            "identity,temporal-nolstm:2={},temporal-b-w2:2={}",
            model.display(),
            model.display()
        ))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let recs = load_results(&d.path().join("results"), None).unwrap();
    let ids: std::collections::BTreeSet<&str> = recs.iter().map(|r| r.method.as_str()).collect();
    // The window goes into the name once: a label that already ends with it keeps it.
    assert_eq!(ids, ["identity", "temporal-b-w2", "temporal-nolstm-w2"].into_iter().collect());
    // The pass-through model scores exactly like identity, through windows of 2.
    for r in recs.iter().filter(|r| r.method == "temporal-nolstm-w2") {
        let id = recs.iter().find(|x| x.method == "identity" && x.sequence == r.sequence).unwrap();
        assert!((r.psnr - id.psnr).abs() < 1e-9 && (r.ssim - id.ssim).abs() < 1e-12);
        assert!(r.method_id.starts_with("temporal@"));
    }
}

/// `spade-report eval --quiet EXTRA --methods METHODS` on `make_dataset`'s sequences; the records.
fn eval_on_a_small_dataset(extra: &[&str], methods: &str) -> Vec<spade_metrics::records::SequenceRecord> {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    std::fs::create_dir(&data).unwrap();
    make_dataset(&data);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_spade-report"))
        .args(["eval", "--quiet"])
        .args(extra)
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(d.path().join("results"))
        .args(["--methods", methods])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    load_results(&d.path().join("results"), None).unwrap()
}

/// `--gate-depth` reaches the aligned methods only, and files their results apart: the shipped
/// fusion stage at depth 7 under `aligned-w5-gate-depth-7` (its method id saying so), identity
/// under its own name.
#[test]
fn eval_gate_depth_goes_to_the_aligned_methods_under_a_label_of_its_own() {
    let fusion = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/aligned.onnx");
    if !fusion.exists() {
        return;
    }
    let recs = eval_on_a_small_dataset(&["--gate-depth", "7"], &format!("identity,aligned:5={}", fusion.display()));
    let ids: std::collections::BTreeSet<&str> = recs.iter().map(|r| r.method.as_str()).collect();
    assert_eq!(ids, ["aligned-w5-gate-depth-7", "identity"].into_iter().collect());
    for r in &recs {
        assert_eq!(r.method_id.contains("+gate-depth7"), r.method != "identity", "{}", r.method_id);
    }
}

/// `--recolour` reaches the models only, and files their results apart (`frame-recolour`, the
/// method id ending `+recolour-` and the step's fingerprint), identity under its own name.
#[test]
fn eval_recolour_goes_to_the_models_under_a_label_of_its_own() {
    let frame = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/frame.onnx");
    if !frame.exists() {
        return;
    }
    let recs = eval_on_a_small_dataset(&["--recolour"], &format!("identity,frame={}", frame.display()));
    let ids: std::collections::BTreeSet<&str> = recs.iter().map(|r| r.method.as_str()).collect();
    assert_eq!(ids, ["frame-recolour", "identity"].into_iter().collect());
    for r in &recs {
        assert_eq!(r.method_id.contains("+recolour-"), r.method != "identity", "{}", r.method_id);
    }
}

#[test]
fn separation_draws_the_tables_bootstrap() {
    // `spade-report separation` prints the tables' intervals (bootstrap_mean) and a threshold that
    // suffices and is the smallest at its resolution. Pinned on 40 spread-out synthetic
    // sequences, where the interval ends depend on every draw.
    let d = tempfile::tempdir().unwrap();
    let ds = d.path().join("synthetic-40");
    std::fs::create_dir(&ds).unwrap();
    let mut rng = spade_core::rng::Rng::new(7);
    for (method, gain) in [("identity", 0.0), ("model", 3.0)] {
        let mut text = String::new();
        for i in 0..40 {
            let material = if i % 5 == 0 { "metallic" } else { "plastic" };
            let (psnr, ssim) = (12.0 + 25.0 * rng.f64() + gain, 0.6 + 0.35 * rng.f64() + gain / 100.0);
            text += &format!(
                "{{\"kind\":\"sequence\",\"dataset_id\":\"synthetic-40\",\"method\":\"{method}\",\"method_id\":\"{method}\",\
                 \"sequence\":\"seq_{i:02}\",\"object_id\":\"o{i}\",\"material\":\"{material}\",\"motion_deg\":10.0,\"frames\":4,\
                 \"psnr\":{psnr},\"psnr_infinite_frames\":0,\"ssim\":{ssim},\"temporal_consistency\":null,\
                 \"temporal_consistency_vs_target\":null,\"warping_error\":null,\"highlight_error\":null,\"ms_per_frame\":1.0}}\n"
            );
        }
        std::fs::write(ds.join(format!("{method}.jsonl")), text).unwrap();
    }
    let run = |args: &[&str]| {
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_spade-report"));
        c.arg("separation").arg("--results").arg(d.path());
        for (flag, v) in ["--method", "--baseline", "--class"].iter().zip(args) {
            c.arg(flag).arg(v);
        }
        c.output().unwrap()
    };
    let out = run(&["model", "identity", "metallic"]);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    let recs = load_results(d.path(), None).unwrap();
    assert_eq!(recs.len(), 80);
    for method in ["identity", "model"] {
        let stat = |f: fn(&spade_metrics::records::SequenceRecord) -> f64| {
            bootstrap_mean(&recs.iter().filter(|r| r.method == method).map(f).collect::<Vec<_>>()).unwrap()
        };
        let (p, s) = (stat(|r| r.psnr), stat(|r| r.ssim));
        for want in [
            format!("{:.2} [{:.2}, {:.2}]", p.mean, p.lo, p.hi),
            format!("{:.4} [{:.4}, {:.4}]", s.mean, s.lo, s.hi),
        ] {
            assert!(text.contains(&want), "{method}: {want} not in\n{text}");
        }
    }
    // The what-if: the printed value lifts the lower end above the baseline's upper end, one
    // step less does not (checked with bootstrap_mean itself).
    let id: Vec<_> = recs.iter().filter(|r| r.method == "identity").collect();
    let model: Vec<_> = recs.iter().filter(|r| r.method == "model").collect();
    let bar = bootstrap_mean(&id.iter().map(|r| r.psnr).collect::<Vec<_>>()).unwrap().hi;
    let row = text.lines().find(|l| l.starts_with("| PSNR")).unwrap();
    let need: f64 = row.trim_end_matches(" |").rsplit("| ").next().unwrap().parse().expect(row);
    let lower = |v: f64| {
        let raised: Vec<f64> = model
            .iter()
            .map(|r| {
                if r.material == MaterialClass::Metallic {
                    r.psnr.max(v)
                } else {
                    r.psnr
                }
            })
            .collect();
        bootstrap_mean(&raised).unwrap().lo
    };
    assert!(
        lower(need) > bar && lower(need - 0.02) <= bar,
        "{row}: {} {} vs {bar}",
        lower(need),
        lower(need - 0.02)
    );
    // Bad input names what is missing and fails.
    let out = run(&["frame", "identity"]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("no sequence records of frame"));
    let out = run(&["model", "identity", "wood_organic"]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("no sequence of class wood/organic"));
}

#[test]
fn a_results_file_cut_mid_write_is_refused_by_the_report_and_repaired_by_eval() {
    // Issue 20, case 4: a cut last line was dropped without a word, and the tables averaged a
    // different set of sequences under the same title.
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    let results = d.path().join("results");
    std::fs::create_dir(&data).unwrap();
    make_dataset(&data);
    let opts = test_opts();
    let mut m = open_method(MethodKind::Identity).unwrap();
    let file = eval_method(&data, &results, m.as_mut(), &opts).unwrap();
    let whole = std::fs::read_to_string(&file).unwrap();
    let lines: Vec<&str> = whole.lines().collect();
    // Cut at several points: inside the last sequence line, after the last frame line of a block
    // (its sequence line never came), inside a frame line.
    let last_block_start = whole.len() - lines.iter().rev().take(5).map(|l| l.len() + 1).sum::<usize>();
    for cut in [
        whole.len() - 10,
        whole.len() - lines.last().unwrap().len() - 1,
        last_block_start + 7,
    ] {
        std::fs::write(&file, &whole[..cut]).unwrap();
        let e = load_results(&results, None).unwrap_err().to_string();
        assert!(
            e.contains("incomplete block") && e.contains("identity.jsonl") && e.contains("rerun"),
            "cut {cut}: {e}"
        );
        // Rerunning eval removes the incomplete block, evaluates that sequence again and leaves
        // the file as an uninterrupted run writes it (times aside).
        eval_method(&data, &results, m.as_mut(), &opts).unwrap();
        let repaired = read_records(&file).unwrap();
        let want = read_records(&{
            let p = d.path().join("whole.jsonl");
            std::fs::write(&p, &whole).unwrap();
            p
        })
        .unwrap();
        assert_eq!(repaired.len(), want.len(), "cut {cut}");
        let seqs = |r: &[Record]| -> Vec<(String, f64)> {
            r.iter()
                .filter_map(|x| match x {
                    Record::Sequence(s) => Some((s.sequence.clone(), s.psnr)),
                    _ => None,
                })
                .collect()
        };
        assert_eq!(seqs(&repaired), seqs(&want), "cut {cut}");
        assert_eq!(load_results(&results, None).unwrap().len(), 3);
    }
    // A malformed line that is not the tail is an error naming the line.
    std::fs::write(&file, format!("{{oops\n{whole}")).unwrap();
    let e = load_results(&results, None).unwrap_err().to_string();
    assert!(e.contains("line 1"), "{e}");
}

#[test]
fn eval_killed_at_any_point_resumes_to_what_an_uninterrupted_run_writes() {
    // SIGKILL (no clean-up possible) at several moments of `spade-report eval`, each followed by
    // the same command again: wherever it landed, the results are those of an uninterrupted run
    // and the report reads them.
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    std::fs::create_dir(&data).unwrap();
    make_dataset(&data);
    let eval = |out: &Path| {
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_spade-report"));
        c.args(["eval", "--split", "test", "--methods", "identity,yang2010", "--quiet", "--data"])
            .arg(&data)
            .arg("--out")
            .arg(out);
        c
    };
    let clean = d.path().join("clean");
    assert!(eval(&clean).status().unwrap().success());
    let want = load_results(&clean, None).unwrap();
    let key = |r: &spade_metrics::records::SequenceRecord| (r.method.clone(), r.sequence.clone(), r.psnr, r.ssim, r.highlight_error);
    for (k, delay_ms) in [0u64, 5, 15, 30, 60, 120].into_iter().enumerate() {
        let out = d.path().join(format!("killed-{k}"));
        let mut child = eval(&out).spawn().unwrap();
        std::thread::sleep(std::time::Duration::from_millis(delay_ms));
        let _ = child.kill();
        let _ = child.wait();
        assert!(eval(&out).status().unwrap().success(), "resume after a kill at {delay_ms} ms");
        let got = load_results(&out, None).unwrap();
        assert_eq!(
            got.iter().map(key).collect::<Vec<_>>(),
            want.iter().map(key).collect::<Vec<_>>(),
            "kill at {delay_ms} ms"
        );
    }
}

#[test]
fn paired_by_a_group_gives_one_table_per_group_over_its_own_sequences() {
    let fx = Path::new(env!("CARGO_MANIFEST_DIR")).join("../metrics/tests/fixtures/results");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_spade-report"))
        .arg("paired")
        .arg("--results")
        .arg(&fx)
        .args(["--by", "material", "yang2010:identity"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let (ceramic, plastic) = text.split_once("plastic (2 sequences)").expect("a plastic table");
    assert!(ceramic.contains("ceramic/stone (1 sequences)"), "{text}");
    let row = |t: &str| t.lines().find(|l| l.starts_with("| yang2010 - identity |")).map(str::to_string);
    assert!(row(ceramic).unwrap().contains("A better on 1/1") || row(ceramic).unwrap().contains("A better on 0/1"));
    assert!(row(plastic).unwrap().contains("/2"), "{text}");
    // Without --by, one table over all three.
    let all = std::process::Command::new(env!("CARGO_BIN_EXE_spade-report"))
        .arg("paired")
        .arg("--results")
        .arg(&fx)
        .arg("yang2010:identity")
        .output()
        .unwrap();
    let all = String::from_utf8(all.stdout).unwrap();
    assert!(row(&all).unwrap().contains("/3") && !all.contains("sequences)"), "{all}");
    // --only: that pair's row and no default pair's (a "frame" beside them: frame - identity is one).
    let d = tempfile::tempdir().unwrap();
    let three = d.path().join("synthetic-3");
    std::fs::create_dir(&three).unwrap();
    for (from, to) in [("identity", "identity"), ("yang2010", "yang2010"), ("yang2010", "frame")] {
        let text = std::fs::read_to_string(fx.join(format!("synthetic-3/{from}.jsonl"))).unwrap();
        let text = text.replace(&format!("\"method\":\"{from}\""), &format!("\"method\":\"{to}\""));
        std::fs::write(three.join(format!("{to}.jsonl")), text).unwrap();
    }
    let run = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_spade-report"))
            .arg("paired")
            .arg("--results")
            .arg(d.path())
            .args(args)
            .output()
            .unwrap()
    };
    let rows = |t: &str| {
        t.lines()
            .filter(|l| l.starts_with("| ") && l.contains(" - ") && !l.starts_with("| A - B"))
            .count()
    };
    let both = String::from_utf8(run(&["yang2010:identity"]).stdout).unwrap();
    assert!(both.contains("| frame - identity |") && rows(&both) == 2, "{both}");
    let only = run(&["--only", "yang2010:identity"]);
    assert!(only.status.success(), "{}", String::from_utf8_lossy(&only.stderr));
    let only = String::from_utf8(only.stdout).unwrap();
    assert_eq!(row(&only), row(&all));
    assert_eq!(rows(&only), 1, "{only}");
    // --only without a pair is refused, not an empty table.
    let none = run(&["--only"]);
    assert_eq!(none.status.code(), Some(2), "{}", String::from_utf8_lossy(&none.stderr));
}
