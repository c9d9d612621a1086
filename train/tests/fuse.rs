//! The fusion stage's trainer (spade-train fuse) on two small synthetic datasets written by the
//! test, each with a frame-model cache: a tiny run trains, validates per dataset and resumes;
//! bad settings and a dataset without training sequences are refused with the folder named.

use spade_core::Frame;
use spade_core::dataset::{Manifest, MaterialClass, SequenceEntry, Split};
use spade_core::image_io::{PngDepth, write_png};
use spade_train::fuse::{FlowSource, FuseConfig, fit_fusion};
use spade_train::model::FusionConfig;
use std::path::Path;

const W: usize = 32;
const H: usize = 24;
const FRAMES: usize = 5;

/// A textured surface moving 1 px a frame under a white highlight moving the other way; the
/// "frame model's estimate" in the cache is the target blurred by a small offset (imperfect), the
/// highlight map the highlight itself.
fn make_dataset(root: &Path, splits: &[Split], colour: [f32; 3]) {
    let mut seqs = Vec::new();
    for (i, split) in splits.iter().enumerate() {
        let id = format!("seq_{i:02}");
        let dir = root.join(&id);
        let cache = root.join("cache/test").join(&id);
        for sub in [
            dir.join("specular"),
            dir.join("diffuse"),
            cache.join("estimate"),
            cache.join("highlight"),
        ] {
            std::fs::create_dir_all(sub).unwrap();
        }
        for t in 0..FRAMES {
            let (mut s, mut d, mut e, mut h) = (Frame::new(W, H), Frame::new(W, H), Frame::new(W, H), Frame::new(W, H));
            for y in 0..H {
                for x in 0..W {
                    let k = ((x + t + i) / 3 + y / 3) % 2;
                    let c = [colour[0] * (0.6 + 0.4 * k as f32), colour[1], colour[2] * (1.0 - 0.3 * k as f32)];
                    let cx = 20.0 - 2.0 * t as f32;
                    let g = 0.7 * (-((x as f32 - cx).powi(2) + (y as f32 - 11.0).powi(2)) / 10.0).exp();
                    d.set_pixel(x, y, c);
                    s.set_pixel(x, y, [c[0] + g, c[1] + g, c[2] + g]);
                    e.set_pixel(x, y, [c[0] + 0.3 * g, c[1] + 0.3 * g, c[2] + 0.3 * g]);
                    h.set_pixel(x, y, [g.min(1.0); 3]);
                }
            }
            let name = format!("{:04}.png", t + 1);
            write_png(dir.join("specular").join(&name), &s, PngDepth::Eight).unwrap();
            write_png(dir.join("diffuse").join(&name), &d, PngDepth::Eight).unwrap();
            write_png(cache.join("estimate").join(&name), &e, PngDepth::Eight).unwrap();
            write_png(cache.join("highlight").join(&name), &h, PngDepth::Eight).unwrap();
        }
        seqs.push(SequenceEntry {
            id: id.clone(),
            path: id,
            split: *split,
            frames: FRAMES,
            width: W,
            height: H,
            object_id: format!("obj_{i}"),
            material: MaterialClass::Plastic,
            motion_deg: 10.0,
            scene: None,
            glare: None,
        });
    }
    let m = Manifest {
        version: 1,
        dataset_id: root.file_name().unwrap().to_string_lossy().into_owned(),
        blender_version: None,
        generator: serde_json::json!({"by": "train/tests/fuse.rs"}),
        sequences: seqs,
        failures: vec![],
    };
    m.save(root).unwrap();
}

/// Two one-sequence-per-split datasets under `root` ("big" reddish, "small" bluish), each with
/// a train and a val sequence.
fn two_datasets(root: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let (a, b) = (root.join("big"), root.join("small"));
    make_dataset(&a, &[Split::Train, Split::Val], [0.7, 0.3, 0.2]);
    make_dataset(&b, &[Split::Train, Split::Val], [0.2, 0.3, 0.7]);
    (a, b)
}

fn config(data: &Path, mix: &Path, balance: bool) -> FuseConfig {
    FuseConfig {
        fusion: FusionConfig {
            width: 4,
            lstm: true,
            median_prior: 0.0,
            agreement: 0.0,
        },
        data: data.into(),
        mix: vec![mix.into()],
        cache: "test".into(),
        flow: FlowSource::Estimated,
        radius: 1,
        epochs: 1,
        steps_per_epoch: 3,
        crop: 16,
        batch: 2,
        threads: 1,
        seed: 1,
        lr: 5e-4,
        ssim_weight: 3.0,
        highlight_weight: 1.0,
        drop: 0.15,
        bf16: false,
        dataset_id: String::new(),
        highlight_waiver: 0.0,
        flow_run: None,
        balance,
        mix_share: 0.0,
        unchecked: 0.9,
        waive_under_glare: false,
        median_candidate: false,
        alternatives: false,
        check_limit: 0.0,
        check_radius: 0,
        harm_weight: 0.0,
        gate: 0,
        gate_depth: 0,
        plane_refine: false,
        gate_enclosed: false,
        white_glare: false,
        cosine: false,
    }
}

#[test]
fn a_balanced_run_over_two_datasets_trains_validates_and_resumes() {
    let d = tempfile::tempdir().unwrap();
    let (a, b) = (d.path().join("big"), d.path().join("small"));
    make_dataset(&a, &[Split::Train, Split::Train, Split::Train, Split::Val], [0.7, 0.3, 0.2]);
    make_dataset(&b, &[Split::Train, Split::Val], [0.2, 0.3, 0.7]);
    let run = d.path().join("run");
    let s = fit_fusion(&run, config(&a, &b, true), false, true).unwrap();
    assert_eq!((s.epoch, s.best_epoch), (1, 1));
    assert!(s.best_val_psnr.is_finite() && s.best_val_psnr > 5.0, "val PSNR {}", s.best_val_psnr);
    let csv = std::fs::read_to_string(run.join("epochs.csv")).unwrap();
    assert_eq!(csv.lines().count(), 2, "header and one epoch:\n{csv}");
    let cfg: FuseConfig = serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    assert!(cfg.balance);
    assert_eq!(cfg.unchecked, 0.9);
    assert_eq!(cfg.dataset_id, "big+small");
    // Flows were cached per sequence and dataset.
    assert!(a.join("cache/test/seq_00/flow-estimated-r1.bin").is_file());
    assert!(b.join("cache/test/seq_01/flow-estimated-r1.bin").is_file());

    // Resuming with more epochs continues; resuming with another sampling is refused.
    let mut more = config(&a, &b, true);
    more.epochs = 2;
    let s2 = fit_fusion(&run, more, true, true).unwrap();
    assert_eq!(s2.epoch, 2);
    // The last epoch's weights export as that epoch, whichever the best one was.
    let (_, _, _, last) = spade_train::fuse::load_fusion_checkpoint(&run, true).unwrap();
    assert_eq!(last.exported_epoch(), 2);
    let (_, _, _, best) = spade_train::fuse::load_fusion_checkpoint(&run, false).unwrap();
    assert_eq!(best.exported_epoch(), s2.best_epoch);
    let mut other = config(&a, &b, false);
    other.epochs = 3;
    let e = fit_fusion(&run, other, true, true)
        .expect_err("another sampling is refused")
        .to_string();
    assert!(e.contains("config.json") && e.contains("--resume"), "{e}");
}

/// `--cosine` reaches the optimiser (the same seed and data end on other weights than at a
/// constant rate), and a cosine run cannot be resumed to more epochs than its schedule spans.
#[test]
fn a_cosine_run_lowers_the_rate_and_is_not_stretched_on_resume() {
    let d = tempfile::tempdir().unwrap();
    let (a, b) = (d.path().join("big"), d.path().join("small"));
    make_dataset(&a, &[Split::Train, Split::Val], [0.7, 0.3, 0.2]);
    make_dataset(&b, &[Split::Train, Split::Val], [0.2, 0.3, 0.7]);
    let (flat, cos) = (d.path().join("flat"), d.path().join("cos"));
    fit_fusion(&flat, config(&a, &b, true), false, true).unwrap();
    let cosine = FuseConfig {
        cosine: true,
        ..config(&a, &b, true)
    };
    let s = fit_fusion(&cos, cosine.clone(), false, true).unwrap();
    assert_eq!(s.epoch, 1);
    assert!(s.best_val_psnr.is_finite(), "val PSNR {}", s.best_val_psnr);
    let w = |dir: &Path| std::fs::read(dir.join("last.safetensors")).unwrap();
    assert_ne!(w(&flat), w(&cos), "the schedule changed nothing");
    let saved: FuseConfig = serde_json::from_str(&std::fs::read_to_string(cos.join("config.json")).unwrap()).unwrap();
    assert!(saved.cosine);
    let e = fit_fusion(&cos, FuseConfig { epochs: 2, ..cosine }, true, true)
        .expect_err("a longer schedule is refused")
        .to_string();
    assert!(
        e.contains("config.json") && e.contains("--cosine") && e.contains("--epochs (1"),
        "{e}"
    );
}

/// A stage given the candidates' agreement (`--agreement`) trains, records the sigma in its
/// config, loads back with the two extra inputs, and its exported file computes the same
/// agreement in ONNX Runtime as tch does.
#[test]
fn a_stage_with_the_candidates_agreement_trains_loads_and_exports() {
    let d = tempfile::tempdir().unwrap();
    let (a, b) = two_datasets(d.path());
    let run = d.path().join("run");
    let mut cfg = config(&a, &b, true);
    cfg.fusion.agreement = 0.1;
    let s = fit_fusion(&run, cfg, false, true).unwrap();
    assert!(s.best_val_psnr.is_finite() && s.best_val_psnr > 5.0, "val PSNR {}", s.best_val_psnr);
    let (_vs, m, cfg, _) = spade_train::fuse::load_fusion_checkpoint(&run, false).unwrap();
    assert_eq!(cfg.fusion.agreement, 0.1);
    assert_eq!(m.net.agreement, Some(spade_train::net::Agreement { sigma: 0.1 }));
    assert_eq!(m.net.fus1.cin, 11);
    let meta = spade_train::export::Metadata {
        training_data: "big+small".into(),
        epochs: 1,
        window: 3,
        commit: "test".into(),
        training_resolution: None,
    };
    let bytes = spade_train::export::export_fusion(&m, &meta, &spade_train::export::CandidateRecipe::of(&cfg));
    let mut ort = spade_infer::model::OnnxModel::from_bytes(&bytes, "fusion", 1).unwrap();
    let x = tch::Tensor::rand([1, 4, 9, 12, 10], (tch::Kind::Float, tch::Device::Cpu));
    let (want, _) = tch::no_grad(|| m.forward(&x));
    let flat = |t: &tch::Tensor| Vec::<f32>::try_from(t.flatten(0, -1)).unwrap();
    let got = ort.run(&[1, 4, 9, 12, 10], &flat(&x)).unwrap();
    let diff = got.diffuse.iter().zip(flat(&want)).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    assert!(diff < 1e-5, "ONNX Runtime against tch: {diff}");
}

/// A stage trained behind the glare gate (`--gate`): where no pixel is white glare (these
/// datasets' highlights saturate one or two channels) the gate stays shut, so validation scores
/// the frame model's estimate itself; with glare taken as any saturated channel it opens on the
/// highlight and the output differs. The exported recipe carries the gate.
#[test]
fn a_stage_trained_behind_the_glare_gate_is_the_estimate_where_nothing_is_glare() {
    let d = tempfile::tempdir().unwrap();
    let (a, b) = two_datasets(d.path());
    let val = |white: bool| -> (f64, f64) {
        let run = d.path().join(format!("run-{white}"));
        let cfg = FuseConfig {
            gate: 2,
            white_glare: white,
            ..config(&a, &b, true)
        };
        let recipe = spade_train::export::CandidateRecipe::of(&cfg);
        assert_eq!(
            recipe.gate,
            Some(spade_core::align::Gate {
                radius: 2,
                change: spade_core::align::Gate::GLARE_ONLY,
                depth: 0,
                enclosed: false,
            })
        );
        fit_fusion(&run, cfg, false, true).unwrap();
        let csv = std::fs::read_to_string(run.join("epochs.csv")).unwrap();
        let row: Vec<f64> = csv.lines().nth(1).unwrap().split(',').map(|v| v.parse().unwrap()).collect();
        (row[5], row[6])
    };
    let (out, est) = val(true);
    assert!(
        (out - est).abs() < 1e-9,
        "no white glare: the gate is shut, val {out} against the estimate's {est}"
    );
    let (out, est) = val(false);
    assert!(
        (out - est).abs() > 1e-3,
        "glare in any channel opens the gate: val {out} against {est}"
    );
}

/// TV-L1's chained steps as the flow, plain, with the glare regions filled by ring planes, and
/// with ring planes only where saturated and the dominant planes composed there:
/// tiny runs train and cache their own flow files (named by TV-L1's settings), beside (not over)
/// each other's or another flow's.
#[test]
fn a_run_on_tvl1_flow_trains_and_caches_its_own_links() {
    let d = tempfile::tempdir().unwrap();
    let (a, b) = (d.path().join("big"), d.path().join("small"));
    make_dataset(&a, &[Split::Train, Split::Train, Split::Val], [0.7, 0.3, 0.2]);
    make_dataset(&b, &[Split::Train, Split::Val], [0.2, 0.3, 0.7]);
    let tag = spade_core::tvl1::TvL1Params::default().tag();
    for (flow, name) in [
        (FlowSource::Tvl1, "tvl1"),
        (FlowSource::Tvl1Ring, "tvl1-ring"),
        (FlowSource::Tvl1Plane, "tvl1-plane"),
    ] {
        let mut cfg = config(&a, &b, false);
        cfg.flow = flow;
        let s = fit_fusion(&d.path().join(name), cfg, false, true).unwrap();
        assert!(
            s.best_val_psnr.is_finite() && s.best_val_psnr > 5.0,
            "{name}: val PSNR {}",
            s.best_val_psnr
        );
        let cache = a.join(format!("cache/test/seq_00/flow-{name}-{tag}-r1.bin"));
        assert!(cache.is_file(), "{}", cache.display());
    }
    assert!(!a.join("cache/test/seq_00/flow-estimated-r1.bin").exists());
    // With the planes refined photometrically (each frame's pyramid made once for its pairs): it
    // trains and caches its links under their own name.
    let mut cfg = config(&a, &b, false);
    cfg.flow = FlowSource::Tvl1Plane;
    cfg.plane_refine = true;
    let s = fit_fusion(&d.path().join("tvl1-plane-photo"), cfg, false, true).unwrap();
    assert!(
        s.best_val_psnr.is_finite() && s.best_val_psnr > 5.0,
        "plane refine: val PSNR {}",
        s.best_val_psnr
    );
    let photo = format!("-photo{}r{}", spade_core::motion::PHOTO_MAP, spade_core::motion::PHOTO_ROUND_TRIP);
    assert!(a.join(format!("cache/test/seq_00/flow-tvl1-plane-{tag}{photo}-r1.bin")).is_file());
    // With the masked lower median as one more candidate (K = 2 r + 3) and the waiver: it
    // trains on the cached links, and the run says so.
    let mut cfg = config(&a, &b, false);
    cfg.flow = FlowSource::Tvl1Plane;
    cfg.waive_under_glare = true;
    cfg.median_candidate = true;
    let run = d.path().join("tvl1-plane-median");
    let s = fit_fusion(&run, cfg, false, true).unwrap();
    assert!(
        s.best_val_psnr.is_finite() && s.best_val_psnr > 5.0,
        "median candidate: val PSNR {}",
        s.best_val_psnr
    );
    let saved: FuseConfig = serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    assert!(saved.median_candidate && saved.waive_under_glare);
}

/// `--alternatives`: tvl1-plane's plain chain cached beside its flow, 2 r more candidates before
/// the estimate, valid only where the centre is saturated (and there wherever it is in view: the
/// waiver); a run trains on them and says so; another flow is refused.
#[test]
fn the_second_alignment_is_a_candidate_only_under_the_glare() {
    let d = tempfile::tempdir().unwrap();
    let (a, b) = (d.path().join("white"), d.path().join("other"));
    // A light surface: the highlight saturates every channel at its centre.
    make_dataset(&a, &[Split::Train, Split::Val], [0.8, 0.8, 0.8]);
    make_dataset(&b, &[Split::Train, Split::Val], [0.2, 0.3, 0.7]);
    let mut cfg = config(&a, &b, false);
    cfg.flow = FlowSource::Tvl1Plane;
    cfg.waive_under_glare = true;
    cfg.alternatives = true;
    let (_, seqs) = spade_train::fuse::load(&a, Split::Train, &cfg, 1).unwrap();
    let tag = spade_core::tvl1::TvL1Params::default().tag();
    assert!(a.join(format!("cache/test/seq_00/flow-tvl1-plane-chain-{tag}-r1.bin")).is_file());
    let k = spade_train::fuse::candidate_count(&cfg);
    assert_eq!(k, 2 + 2 + 2, "3 window slots, 2 second alignments, the estimate");
    let t = 2;
    let (cand, input, _) = spade_train::fuse::region_input(&seqs[0], t, &cfg, (0, 0, W, H), &|_| false);
    let (n, c) = (W * H, spade_core::align::CANDIDATE_CHANNELS);
    assert_eq!(cand.len(), k * c * n);
    let interleaved: Vec<f32> = (0..n).flat_map(|i| [input[i], input[n + i], input[2 * n + i]]).collect();
    let blind = spade_core::motion::saturated(&interleaved, W, H);
    let saturated = blind.iter().filter(|&&b| b).count();
    assert!(saturated > 0 && saturated < n / 2, "{saturated} saturated pixels");
    let valid = |slot: usize, i: usize| cand[(slot * c + 4) * n + i];
    for slot in [3, 4] {
        assert!(
            (0..n).all(|i| blind[i] || valid(slot, i) == 0.0),
            "slot {slot}: valid only under the glare"
        );
        let under = (0..n).filter(|&i| blind[i] && valid(slot, i) > 0.0).count();
        assert!(
            under > saturated / 2,
            "slot {slot}: valid at {under} of {saturated} saturated pixels"
        );
    }
    assert!((0..n).all(|i| cand[(5 * c + 8) * n + i] == 1.0), "the estimate stays last");
    let run = d.path().join("alternatives");
    let s = fit_fusion(&run, cfg.clone(), false, true).unwrap();
    assert!(s.best_val_psnr.is_finite() && s.best_val_psnr > 5.0, "val PSNR {}", s.best_val_psnr);
    let saved: FuseConfig = serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    assert!(saved.alternatives);
    cfg.flow = FlowSource::Tvl1;
    let e = spade_train::fuse::load(&b, Split::Train, &cfg, 1)
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("tvl1-plane"), "{e}");
}

#[test]
fn a_mixed_dataset_without_training_sequences_is_refused_by_name() {
    let d = tempfile::tempdir().unwrap();
    let (a, b) = (d.path().join("big"), d.path().join("valonly"));
    make_dataset(&a, &[Split::Train, Split::Val], [0.7, 0.3, 0.2]);
    make_dataset(&b, &[Split::Val], [0.2, 0.3, 0.7]);
    let e = fit_fusion(&d.path().join("run"), config(&a, &b, true), false, true)
        .expect_err("refused")
        .to_string();
    assert!(e.contains("valonly") && e.contains("no training sequences"), "{e}");
}

/// `export-fusion --on-estimated-flow` makes the file run on `tvl1-plane`, so the checks that
/// need that flow (`--plane-check`) are allowed with it: a stage trained on the exact flow
/// (here a tiny run whose config is made to say so) exports with the plane check and the flow it
/// will run on in its metadata; without `--on-estimated-flow` the check is refused by name.
#[test]
fn an_exact_flow_stage_exported_on_the_estimated_flow_takes_the_plane_check() {
    let d = tempfile::tempdir().unwrap();
    let (a, b) = two_datasets(d.path());
    let run = d.path().join("run");
    fit_fusion(&run, config(&a, &b, true), false, true).unwrap();
    let cfg_path = run.join("config.json");
    let mut cfg: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&cfg_path).unwrap()).unwrap();
    cfg["flow"] = "exact".into();
    std::fs::write(&cfg_path, cfg.to_string()).unwrap();
    let export = |extra: &[&str], out: &Path| {
        std::process::Command::new(env!("CARGO_BIN_EXE_spade-train"))
            .arg("export-fusion")
            .arg(&run)
            .args(extra)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap()
    };
    let file = d.path().join("est.onnx");
    let o = export(&["--on-estimated-flow", "--plane-check", "1"], &file);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m = spade_infer::model::OnnxModel::from_bytes(&std::fs::read(&file).unwrap(), "fusion", 1).unwrap();
    assert_eq!(m.metadata.get("flow").map(String::as_str), Some("tvl1-plane"));
    assert_eq!(m.metadata.get("trained_on_flow").map(String::as_str), Some("exact"));
    assert_eq!(m.metadata.get("plane_check").map(String::as_str), Some("1"));
    let refused = d.path().join("exact.onnx");
    let o = export(&["--plane-check", "1"], &refused);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--plane-check") && err.contains("`exact`"), "{err}");
    assert!(!refused.exists());
}
