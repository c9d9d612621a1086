//! The exported ONNX graph is the trained graph: ONNX Runtime's outputs equal tch's, at two
//! resolutions (and two window lengths for the temporal models); and the temporal model uses time.

use spade_infer::model::OnnxModel;
use spade_train::export::{Metadata, export};
use spade_train::model::{Arch, ModelConfig, Remover, TemporalBlock};
use tch::{Device, Kind, Tensor, nn};

fn small(arch: Arch) -> (nn::VarStore, Remover) {
    small_with(arch, TemporalBlock::Lstm)
}

/// A small model; a conv3d block gets random weights in its last layer, a context block in all
/// of its (they start at zero, which would make them invisible to these tests).
fn small_with(arch: Arch, temporal_block: TemporalBlock) -> (nn::VarStore, Remover) {
    small_cfg(arch, temporal_block, false)
}

fn small_cfg(arch: Arch, temporal_block: TemporalBlock, context: bool) -> (nn::VarStore, Remover) {
    small_full(arch, temporal_block, context, false)
}

fn small_full(arch: Arch, temporal_block: TemporalBlock, context: bool, surround: bool) -> (nn::VarStore, Remover) {
    small_model(ModelConfig {
        arch,
        width: 8,
        hfe_width: 4,
        temporal_block,
        context,
        surround,
        hfe_context: false,
    })
}

/// A surround model's cue inputs get random weights too, and the map's context block (they start
/// at zero).
fn small_model(cfg: ModelConfig) -> (nn::VarStore, Remover) {
    let _rng = seeded(3);
    let vs = nn::VarStore::new(Device::Cpu);
    let surround = cfg.surround;
    let m = Remover::new(&vs.root(), &cfg);
    tch::no_grad(|| {
        if surround {
            for name in ["gate1_feat.weight", "gate1_gate.weight"] {
                let w = m.var(name).narrow(1, 7, 4);
                w.shallow_clone()
                    .copy_(&(Tensor::randn(w.size(), (Kind::Float, Device::Cpu)) * 0.5));
            }
            let w = m.var("fill.weight");
            w.shallow_clone()
                .copy_(&(Tensor::randn(w.size(), (Kind::Float, Device::Cpu)) * 0.3));
        }
        for c in m.net.enc.context.iter().chain(&m.net.hfe.context) {
            let w = m.var(&c.weight_name());
            w.shallow_clone()
                .copy_(&(Tensor::randn(w.size(), (Kind::Float, Device::Cpu)) * 0.2));
        }
        if let Some(w) = m.vars.get("tmix.pw2.weight") {
            w.shallow_clone()
                .copy_(&(Tensor::randn(w.size(), (Kind::Float, Device::Cpu)) * 0.3));
        }
    });
    (vs, m)
}

/// Every architecture, and the temporal one with each temporal block.
const VARIANTS: [(Arch, TemporalBlock); 4] = [
    (Arch::Frame, TemporalBlock::Lstm),
    (Arch::Temporal, TemporalBlock::Lstm),
    (Arch::Temporal, TemporalBlock::Conv3d),
    (Arch::TemporalNolstm, TemporalBlock::Lstm),
];

fn meta() -> Metadata {
    Metadata {
        training_data: "test".into(),
        epochs: 0,
        window: 4,
        commit: "test".into(),
        training_resolution: None,
    }
}

fn to_vec(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.flatten(0, -1)).unwrap()
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn onnx_runtime_matches_tch_for_every_architecture() {
    // Each architecture, the frame and temporal ones with the dilated context block, with the
    // surround cue, and with the map's context block.
    let with_context = [
        (Arch::Frame, TemporalBlock::Lstm, true, false, false),
        (Arch::Temporal, TemporalBlock::Lstm, true, false, false),
        (Arch::Frame, TemporalBlock::Lstm, false, true, false),
        (Arch::Temporal, TemporalBlock::Lstm, false, true, false),
        (Arch::Frame, TemporalBlock::Lstm, false, false, true),
        (Arch::Temporal, TemporalBlock::Conv3d, true, false, true),
    ];
    let plain = VARIANTS.map(|(a, b)| (a, b, false, false, false));
    for (arch, block, context, surround, hfe_context) in plain.into_iter().chain(with_context) {
        let (_vs, m) = small_model(ModelConfig {
            arch,
            width: 8,
            hfe_width: 4,
            temporal_block: block,
            context,
            surround,
            hfe_context,
        });
        assert_eq!(m.net.enc.context.len(), if context { 3 } else { 0 });
        assert_eq!(m.net.hfe.context.len(), if hfe_context { 3 } else { 0 });
        assert_eq!(m.net.surround.is_some(), surround);
        let bytes = export(&m, &meta());
        let mut onnx = OnnxModel::from_bytes(&bytes, arch.name(), 1).unwrap();
        assert_eq!(onnx.temporal, arch.is_temporal());
        assert_eq!(onnx.metadata["architecture"], arch.name());
        let want_block = match (arch, block) {
            (Arch::Temporal, TemporalBlock::Lstm) => "lstm",
            (Arch::Temporal, TemporalBlock::Conv3d) => "conv3d",
            _ => "none",
        };
        assert_eq!(onnx.metadata["temporal_block"], want_block);
        assert_eq!(onnx.metadata["context_block"], context.to_string());
        assert_eq!(onnx.metadata.get("surround").map(String::as_str), surround.then_some("true"));
        assert_eq!(onnx.metadata.get("hfe_context").map(String::as_str), hfe_context.then_some("true"));
        // Read back, it is the same network (the import takes the cue from the metadata).
        let vs2 = nn::VarStore::new(Device::Cpu);
        let (back, _) = spade_train::export::import(&vs2.root(), &bytes).unwrap();
        assert_eq!(back.config, m.config);
        assert_eq!(onnx.stride, 4);
        let shapes: Vec<Vec<i64>> = if arch.is_temporal() {
            vec![vec![1, 3, 3, 16, 16], vec![2, 5, 3, 8, 12]]
        } else {
            vec![vec![2, 3, 16, 24], vec![1, 3, 32, 32]]
        };
        for shape in shapes {
            let x = Tensor::rand(shape.as_slice(), (Kind::Float, Device::Cpu));
            let y = tch::no_grad(|| m.forward(&x));
            let o = onnx.run(&shape, &to_vec(&x)).unwrap();
            assert_eq!(o.shape, shape);
            let dd = max_diff(&o.diffuse, &to_vec(&y.diffuse));
            let dh = max_diff(&o.highlight, &to_vec(&y.highlight));
            assert!(
                dd < 1e-4 && dh < 1e-4,
                "{} ({block:?}, context {context}, surround {surround}, map context {hfe_context}): {shape:?}: diffuse {dd}, highlight {dh}",
                arch.name()
            );
        }
    }
}

#[test]
fn the_surround_cue_in_openvino_matches_tch() {
    // OpenVINO runs the cue's 1xk and kx1 convolutions and the division as tch does, f32 and
    // bf16 (the engine spade-infer picks by default), frame and temporal.
    use spade_infer::model::Backend;
    use spade_infer::openvino_backend::Precision;
    // bf16 on every CPU: OpenVINO 2026.4.1 never finished compiling the cue's horizontal pass as
    // a grouped 1xk Conv in bf16 on an AMD EPYC with avx512_bf16 and no AMX (twenty-third
    // session); the exporter writes it as a dense diagonal Conv since (twenty-fourth).
    let precisions = [(Precision::F32, 1e-4f32), (Precision::Bf16, 0.05)];
    for arch in [Arch::Frame, Arch::Temporal] {
        let (_vs, m) = small_full(arch, TemporalBlock::Lstm, false, true);
        let bytes = export(&m, &meta());
        let shape: Vec<i64> = if arch.is_temporal() {
            vec![1, 3, 3, 16, 24]
        } else {
            vec![2, 3, 24, 32]
        };
        let x = Tensor::rand(shape.as_slice(), (Kind::Float, Device::Cpu));
        // A clipped spot, so that the highlight map and the cue's support vary.
        let _ = x.narrow(-2, 6, 5).narrow(-1, 8, 6).shallow_clone().fill_(1.0);
        let y = tch::no_grad(|| m.forward(&x));
        for &(precision, tol) in &precisions {
            let mut ov = OnnxModel::from_bytes_on(&bytes, arch.name(), 1, Backend::OpenVino(precision)).unwrap();
            let o = ov.run(&shape, &to_vec(&x)).unwrap();
            let dd = max_diff(&o.diffuse, &to_vec(&y.diffuse));
            eprintln!(
                "OpenVINO {precision:?} vs tch, {} with the surround cue: diffuse {dd:e}",
                arch.name()
            );
            assert!(dd < tol, "OpenVINO {precision:?}, {}: diffuse {dd}", arch.name());
        }
        // The cue is in the computation: without its weights the output moves by more than the
        // engines differ.
        tch::no_grad(|| {
            for name in ["gate1_feat.weight", "gate1_gate.weight"] {
                let _ = m.var(name).narrow(1, 7, 4).shallow_clone().zero_();
            }
            let _ = m.var("fill.weight").shallow_clone().zero_();
        });
        let without = tch::no_grad(|| m.forward(&x));
        let moved = max_diff(&to_vec(&without.diffuse), &to_vec(&y.diffuse));
        assert!(moved > 1e-4, "{}: the cue changes the output by {moved} only", arch.name());
    }
}

#[test]
fn the_temporal_model_uses_time_and_the_others_do_not() {
    let (n, t, h, w) = (1, 6, 16, 16);
    let x = Tensor::rand([n, t, 3, h, w], (Kind::Float, Device::Cpu));
    let x2 = x.copy();
    // Change only frame t+2 = 3; look at frame t = 1.
    let _ = x2.narrow(1, 3, 1).fill_(0.9);
    for (arch, block) in VARIANTS.into_iter().filter(|v| v.0.is_temporal()) {
        let (_vs, m) = small_with(arch, block);
        let (a, b) = tch::no_grad(|| (m.forward(&x).diffuse, m.forward(&x2).diffuse));
        let d = (a.narrow(1, 1, 1) - b.narrow(1, 1, 1)).abs().max().double_value(&[]);
        if arch == Arch::Temporal {
            // The conv3d block reaches two frames either way (two 3x3x3 layers): frame 1 sees frame 3.
            // Near-identity init makes the effect small at the output, but it is there (nolstm: exactly 0).
            assert!(d > 1e-6, "the temporal model ({block:?})'s frame 1 must depend on frame 3: {d}");
        } else {
            assert_eq!(d, 0.0, "temporal-nolstm must not mix frames");
        }
    }
    let (_vs, f) = small(Arch::Frame);
    let (a, b) = tch::no_grad(|| (f.forward(&x.select(0, 0)).diffuse, f.forward(&x2.select(0, 0)).diffuse));
    assert_eq!(
        (a.get(1) - b.get(1)).abs().max().double_value(&[]),
        0.0,
        "the frame model sees one frame"
    );
}

#[test]
fn exported_files_pass_the_onnx_full_checker() {
    let deps = std::env::var("SPADE_DEPS")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|_| std::path::PathBuf::from(std::env::var("HOME").unwrap()).join(".cache/spade"));
    let py = deps.join("pyonnx/bin/python");
    assert!(py.exists(), "{} missing: run scripts/bootstrap.sh full", py.display());
    let d = tempfile::tempdir().unwrap();
    for (arch, block) in VARIANTS {
        let (_vs, m) = small_with(arch, block);
        let p = d.path().join(format!("{}-{block:?}.onnx", arch.name()));
        std::fs::write(&p, export(&m, &meta())).unwrap();
        let out = std::process::Command::new(&py)
            .arg("-c")
            .arg("import onnx, sys; m = onnx.load(sys.argv[1]); onnx.checker.check_model(m, full_check=True); print(m.opset_import[0].version)")
            .arg(&p)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}: {}", arch.name(), String::from_utf8_lossy(&out.stderr));
        assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "17");
    }
}

/// Frames [T, 3, H, W] as one f32 vector: the fixture's first sequence and the demo clip's
/// first 8 frames.
fn real_inputs() -> Vec<(String, usize, usize, usize, Vec<f32>)> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let planar = |frames: Vec<spade_core::frame::Frame>| -> (usize, usize, usize, Vec<f32>) {
        let (w, h) = frames[0].dims();
        let mut v = Vec::with_capacity(frames.len() * 3 * h * w);
        for f in &frames {
            for c in 0..3 {
                v.extend(f.data().iter().skip(c).step_by(3));
            }
        }
        (frames.len(), h, w, v)
    };
    let mut out = Vec::new();
    for seq in ["seq_00000", "seq_00003"] {
        let dir = root.join("fixtures/tiny").join(seq).join("specular");
        let folder = spade_core::folder::ImageFolder::open(&dir).unwrap();
        let frames: Vec<_> = folder.frames().map(|f| f.unwrap()).collect();
        let (t, h, w, v) = planar(frames);
        out.push((format!("fixture {seq}"), t, h, w, v));
    }
    let clip = root.join("assets/demo/input.mp4");
    // The first 8 frames by default; SPADE_DEMO_FRAMES=60 checks the whole clip.
    let n: usize = std::env::var("SPADE_DEMO_FRAMES").ok().and_then(|v| v.parse().ok()).unwrap_or(8);
    // In windows of 8, as spade-infer runs the temporal model (60 frames of 256x256 in one
    // call take more than this machine's 24 GB in tch).
    let frames: Vec<_> = spade_core::video::VideoReader::open(&clip)
        .unwrap()
        .take(n)
        .map(|f| f.unwrap())
        .collect();
    for (k, chunk) in frames.chunks(8).enumerate() {
        let (t, h, w, v) = planar(chunk.to_vec());
        out.push((format!("demo clip, frames {}-{}", 8 * k + 1, 8 * k + t), t, h, w, v));
    }
    out
}

#[test]
fn the_shipped_models_imported_and_exported_again_are_the_same_models() {
    // The shipped checkpoints are not in the repository: their weights are the ONNX files'
    // initializers. Read back, exported again by the one network definition, run by ONNX
    // Runtime on real frames: the outputs equal the shipped files' (<= 1e-6), and tch computes
    // the same within the parity tolerance.
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    let inputs = real_inputs();
    for name in ["frame", "temporal"] {
        let shipped = std::fs::read(models.join(format!("{name}.onnx"))).unwrap();
        let vs = nn::VarStore::new(Device::Cpu);
        let (m, meta) = spade_train::export::import(&vs.root(), &shipped).unwrap();
        assert_eq!(m.config.arch.name(), name);
        assert_eq!(m.config.width, 48);
        let again = export(&m, &meta);
        // The same weights, byte for byte, and the same metadata.
        let (a, b) = (spade_onnx::read(&shipped).unwrap(), spade_onnx::read(&again).unwrap());
        // The shipped files predate the `context_block` key (they have none).
        let mut b_meta = b.metadata.clone();
        assert_eq!(b_meta.remove("context_block").as_deref(), Some("false"));
        assert_eq!(a.metadata, b_meta, "{name}: metadata");
        // Parameters by name; the generated constants (Resize scales, named by a counter) by value.
        let named = |f: &spade_onnx::OnnxFile| -> std::collections::BTreeMap<String, spade_onnx::Initializer> {
            f.initializers
                .iter()
                .filter(|(k, _)| k.contains('.'))
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect()
        };
        let constants = |f: &spade_onnx::OnnxFile| -> Vec<Vec<f32>> {
            let mut v: Vec<Vec<f32>> = f
                .initializers
                .iter()
                .filter(|(k, _)| !k.contains('.'))
                .map(|(_, v)| v.data.clone())
                .collect();
            v.sort_by(|x, y| x.partial_cmp(y).unwrap());
            v
        };
        assert_eq!(named(&a).keys().collect::<Vec<_>>(), named(&b).keys().collect::<Vec<_>>(), "{name}");
        assert!(named(&a) == named(&b), "{name}: parameters differ");
        assert_eq!(constants(&a), constants(&b), "{name}: constants");
        let mut old = OnnxModel::from_bytes(&shipped, name, 2).unwrap();
        let mut new = OnnxModel::from_bytes(&again, name, 2).unwrap();
        for (what, t, h, w, data) in &inputs {
            let (t, h, w) = (*t as i64, *h as i64, *w as i64);
            let shape = if m.config.arch.is_temporal() {
                vec![1, t, 3, h, w]
            } else {
                vec![t, 3, h, w]
            };
            let (o, n) = (old.run(&shape, data).unwrap(), new.run(&shape, data).unwrap());
            let (dd, dh) = (max_diff(&o.diffuse, &n.diffuse), max_diff(&o.highlight, &n.highlight));
            eprintln!("{name} on {what}: shipped vs re-exported, max abs difference diffuse {dd:e}, highlight {dh:e}");
            assert!(dd <= 1e-6 && dh <= 1e-6, "{name} on {what}: diffuse {dd}, highlight {dh}");
            // The model does something on these frames (not a pass-through comparison).
            let changed = max_diff(&o.diffuse, data);
            assert!(changed > 0.05, "{name} on {what}: output within {changed} of the input");
            let x = Tensor::from_slice(data).reshape(shape.as_slice());
            let y = tch::no_grad(|| m.forward(&x));
            let dt = max_diff(&to_vec(&y.diffuse), &o.diffuse);
            assert!(dt < 1e-4, "{name} on {what}: tch vs ONNX Runtime {dt}");
        }
    }
}

#[test]
fn import_refuses_files_that_are_not_this_network() {
    let vs = nn::VarStore::new(Device::Cpu);
    let e = spade_train::export::import(&vs.root(), &spade_onnx::passthrough_model(false, "specular")).unwrap_err();
    assert!(e.to_string().contains("architecture"), "{e}");
    // A width that disagrees with the weights.
    let (_vs, m) = small(Arch::Frame);
    let bytes = export(&m, &meta());
    let mut f = <spade_onnx::proto::ModelProto as prost::Message>::decode(bytes.as_slice()).unwrap();
    for p in &mut f.metadata_props {
        if p.key == "width" {
            p.value = "9".into();
        }
    }
    let e = spade_train::export::import(&vs.root(), &prost::Message::encode_to_vec(&f))
        .unwrap_err()
        .to_string();
    assert!(e.contains("shape") && e.contains("enc1.weight"), "{e}");
}

/// The aligned model's fusion stage (Slice, Softmax over the candidates, ReduceSum, the LSTM
/// across candidates, the candidates' agreement) runs in ONNX Runtime as in tch, for two
/// candidate counts and sizes, and its weights are a softmax: positive, summing to 1, invalid
/// candidates near 0.
#[test]
fn the_fusion_stage_in_onnx_runtime_matches_tch() {
    for (lstm, agreement) in [(true, 0.0), (false, 0.0), (true, 0.1)] {
        let _rng = seeded(5);
        let (_vs, m) = random_fusion_with(8, lstm, agreement);
        let bytes = spade_train::export::export_fusion(&m, &meta(), &spade_train::export::CandidateRecipe::new("estimated", 0.0, 0.0));
        let mut ort = OnnxModel::from_bytes(&bytes, "fusion", 1).unwrap();
        assert_eq!(ort.names, spade_infer::model::Names::FUSION);
        for (k, h, w) in [(4i64, 16i64, 24i64), (7, 32, 20)] {
            let x = Tensor::rand([1, k, 9, h, w], (Kind::Float, Device::Cpu));
            // Every candidate valid but candidate 1, invalid everywhere.
            let _ = x.narrow(2, 4, 1).shallow_clone().fill_(1.0);
            let _ = x.narrow(1, 1, 1).narrow(2, 4, 1).shallow_clone().fill_(0.0);
            let (d, wt) = tch::no_grad(|| m.forward(&x));
            let out = ort.run(&[1, k, 9, h, w], &to_vec(&x)).unwrap();
            assert_eq!(out.shape, vec![1, 3, h, w]);
            let dd = max_diff(&out.diffuse, &to_vec(&d));
            let dw = max_diff(&out.highlight, &to_vec(&wt));
            assert!(
                dd < 1e-5 && dw < 1e-5,
                "lstm {lstm} agreement {agreement} k {k}: diffuse {dd}, weights {dw}"
            );
            let sums = wt.sum_dim_intlist(1, false, Kind::Float);
            assert!(max_diff(&to_vec(&sums), &vec![1.0; (h * w) as usize]) < 1e-5);
            assert!(wt.narrow(1, 1, 1).max().double_value(&[]) < 1e-9);
        }
        // A fusion stage is not a highlight remover.
        let e = spade_infer::methods::MethodKind::Frame;
        let r = spade_infer::onnx_method::OnnxMethod::new(ort, e, "f".into(), None);
        assert!(r.err().unwrap().to_string().contains("fusion stage"));
    }
}

/// The fusion stage through OpenVINO's CPU plugin (f32) as through tch, LSTM and not, for two
/// candidate counts (each shape is compiled on first use): the second engine runs it too.
#[test]
fn the_fusion_stage_in_openvino_matches_tch() {
    use spade_infer::model::Backend;
    use spade_infer::openvino_backend::Precision;
    for (lstm, agreement) in [(true, 0.0), (false, 0.0), (false, 0.1)] {
        let _rng = seeded(6);
        let (_vs, m) = random_fusion_with(8, lstm, agreement);
        let bytes = spade_train::export::export_fusion(&m, &meta(), &spade_train::export::CandidateRecipe::new("model", 0.0, 0.0));
        let mut ov = OnnxModel::from_bytes_on(&bytes, "fusion", 1, Backend::OpenVino(Precision::F32)).unwrap();
        for (k, h, w) in [(6i64, 16i64, 24i64), (9, 32, 20)] {
            let x = Tensor::rand([1, k, 9, h, w], (Kind::Float, Device::Cpu));
            let _ = x.narrow(2, 4, 1).shallow_clone().fill_(1.0);
            let _ = x.narrow(1, 2, 1).narrow(2, 4, 1).shallow_clone().fill_(0.0);
            let (d, wt) = tch::no_grad(|| m.forward(&x));
            let out = ov.run(&[1, k, 9, h, w], &to_vec(&x)).unwrap();
            assert_eq!(out.shape, vec![1, 3, h, w]);
            let dd = max_diff(&out.diffuse, &to_vec(&d));
            let dw = max_diff(&out.highlight, &to_vec(&wt));
            eprintln!("OpenVINO f32 vs tch, lstm {lstm}, agreement {agreement}, {k} candidates: diffuse {dd:e}, weights {dw:e}");
            assert!(
                dd < 1e-4 && dw < 1e-4,
                "OpenVINO, lstm {lstm} agreement {agreement} k {k}: diffuse {dd}, weights {dw}"
            );
        }
    }
}

/// `--method aligned` end to end on a still shot (one fixture frame repeated): the flow between
/// identical frames is zero and valid, so every candidate is the frame itself but the last (the
/// frame model's estimate), and the output, a per-pixel convex combination of the candidates,
/// lies between the input and the frame model's output, pixel by pixel. At the ends of a
/// 2-frame clip a window of 5 has missing neighbours: the output is still finite and sized.
#[test]
fn the_aligned_method_on_a_still_shot_blends_the_frame_and_its_estimate() {
    // The estimated flows: direct Lucas-Kanade, the motion model's chained steps, TV-L1's chained
    // steps (plain, ring-filled, and ring planes where saturated with the dominant planes composed
    // there), TV-L1 to each neighbour directly; and pixels failing the checks kept as a soft prior (`unchecked`).
    for (flow, waiver, unchecked) in [
        ("estimated", 0.0, 0.0),
        ("model", 0.2, 0.0),
        ("model", 0.0, 0.9),
        ("tvl1", 0.0, 0.0),
        ("tvl1-ring", 0.0, 0.0),
        ("tvl1-plane", 0.0, 0.0),
        ("tvl1-direct", 0.0, 0.0),
    ] {
        still_shot(flow, waiver, unchecked);
    }
}

/// A fusion stage trained on the dataset's exact flow is the oracle whatever its label: opened
/// without `exact_flow` it still asks for the dataset's flow (and says where it runs) instead of
/// aligning by another flow than the one it learned to trust (the ninth session's eval ran such a
/// file, labelled `aligned-s9-g-exact-r8`, on Lucas-Kanade: -0.04 dB where its validation said
/// +2.9); given the exact flow of a still shot (zero motion) it runs like the other flows there.
#[test]
fn a_fusion_file_trained_on_the_exact_flow_is_an_oracle_whatever_its_label() {
    use spade_infer::methods::{MethodKind, MethodOptions, open_method_with};
    let _rng = seeded(12);
    let (_vs, m) = random_fusion(4, true);
    let d = tempfile::tempdir().unwrap();
    let fusion = d.path().join("oracle.onnx");
    std::fs::write(
        &fusion,
        spade_train::export::export_fusion(&m, &meta(), &spade_train::export::CandidateRecipe::new("exact", 0.0, 0.0)),
    )
    .unwrap();
    let opts = MethodOptions {
        model: Some(fusion.clone()),
        frame_model: Some(frame_model()),
        fusion_window: 3,
        threads: 1,
        label: Some("aligned-s9-g-exact-r8".into()),
        ..Default::default()
    };
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/tiny/seq_00000/specular");
    let x = spade_core::folder::ImageFolder::open(&dir).unwrap().read(3).unwrap();
    let still = vec![x.clone(); 3];
    let mut oracle = open_method_with(MethodKind::Aligned, &opts).unwrap();
    assert!(oracle.id().contains("exact-flow"), "{}", oracle.id());
    let e = oracle.process(&still).expect_err("refused without the exact flow").to_string();
    assert!(e.contains("exact-flow oracle") && e.contains("spade-report eval"), "{e}");
    let (w, h) = x.dims();
    oracle.set_exact_flow(Some(vec![spade_core::flow::Flow::zeros(w, h); 3]));
    let out = oracle.process(&still).unwrap();
    assert_eq!(out.len(), 3);
    assert!(out.iter().all(|f| f.dims() == (w, h) && f.data().iter().all(|v| v.is_finite())));
}

/// A fusion file whose `unchecked` validity is not in [0, 1) is refused, naming the file.
#[test]
fn a_fusion_file_with_an_impossible_unchecked_validity_is_refused() {
    let e = refusal("odd-fusion.onnx", "model", 1.5);
    assert!(e.contains("odd-fusion.onnx") && e.contains("unchecked"), "{e}");
}

/// A fusion file trained on a flow this spade-infer does not know is refused, naming the file and
/// the flow (it would otherwise be aligned by another flow than the one it learned to trust).
#[test]
fn a_fusion_file_trained_on_an_unknown_flow_is_refused() {
    let e = refusal("newer-fusion.onnx", "raft", 0.0);
    assert!(e.contains("newer-fusion.onnx") && e.contains("`raft`"), "{e}");
}

/// The error `--method aligned` gives for a fusion file exported with `recipe` (it must refuse it).
fn refusal_with(recipe: &spade_train::export::CandidateRecipe) -> String {
    // Drawn under the lock, so a test comparing two draws of the same seed is not disturbed.
    let _rng = seeded(18);
    let (_vs, m) = random_fusion(4, false);
    let d = tempfile::tempdir().unwrap();
    open_aligned(&m, recipe, &d.path().join("fusion.onnx"))
        .err()
        .expect("refused")
        .to_string()
}

/// The error `--method aligned` gives for a fusion file `name` exported with this `flow` and
/// `unchecked` metadata (it must refuse it).
fn refusal(name: &str, flow: &str, unchecked: f32) -> String {
    // Drawn under the lock, so a test comparing two draws of the same seed is not disturbed.
    let _rng = seeded(18);
    let (_vs, m) = random_fusion(4, false);
    let d = tempfile::tempdir().unwrap();
    let recipe = spade_train::export::CandidateRecipe::new(flow, 0.0, unchecked);
    open_aligned(&m, &recipe, &d.path().join(name)).err().expect("refused").to_string()
}

/// A fusion stage of `width` with random weights, with or without its LSTM (the store holds them).
fn random_fusion(width: i64, lstm: bool) -> (nn::VarStore, spade_train::model::FusionModel) {
    random_fusion_with(width, lstm, 0.0)
}

/// [`random_fusion`] with the candidates' agreement at `agreement` (0: none) as input.
fn random_fusion_with(width: i64, lstm: bool, agreement: f32) -> (nn::VarStore, spade_train::model::FusionModel) {
    use spade_train::model::{FusionConfig, FusionModel};
    let vs = nn::VarStore::new(Device::Cpu);
    let m = FusionModel::new(
        &vs.root(),
        &FusionConfig {
            width,
            lstm,
            median_prior: 0.0,
            agreement,
        },
    );
    (vs, m)
}

/// The shipped frame model, which every aligned method here runs first.
fn frame_model() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/frame.onnx")
}

/// `--method aligned` at window 5 on `m` exported with `recipe` to `file`, or the error that
/// opening it gives.
fn open_aligned(
    m: &spade_train::model::FusionModel,
    recipe: &spade_train::export::CandidateRecipe,
    file: &std::path::Path,
) -> Result<Box<dyn spade_infer::methods::Method>, spade_infer::methods::MethodError> {
    open_aligned_fusing(m, recipe, file, false)
}

/// As [`open_aligned`], with the flow and the stage run also where the gate is shut if asked.
fn open_aligned_fusing(
    m: &spade_train::model::FusionModel,
    recipe: &spade_train::export::CandidateRecipe,
    file: &std::path::Path,
    fuse_everywhere: bool,
) -> Result<Box<dyn spade_infer::methods::Method>, spade_infer::methods::MethodError> {
    use spade_infer::methods::{MethodKind, MethodOptions, open_method_with};
    std::fs::write(file, spade_train::export::export_fusion(m, &meta(), recipe)).unwrap();
    let opts = MethodOptions {
        model: Some(file.to_path_buf()),
        frame_model: Some(frame_model()),
        fusion_window: 5,
        threads: 1,
        fuse_everywhere,
        ..Default::default()
    };
    open_method_with(MethodKind::Aligned, &opts)
}

fn still_shot(flow: &str, waiver: f32, unchecked: f32) {
    use spade_infer::methods::{MethodKind, MethodOptions, open_method_with};
    let _rng = seeded(9);
    let (_vs, m) = random_fusion(8, true);
    let d = tempfile::tempdir().unwrap();
    let fusion = d.path().join("fusion.onnx");
    std::fs::write(
        &fusion,
        spade_train::export::export_fusion(&m, &meta(), &spade_train::export::CandidateRecipe::new(flow, waiver, unchecked)),
    )
    .unwrap();
    let frame_model = frame_model();
    let opts = |w: usize| MethodOptions {
        model: Some(fusion.clone()),
        frame_model: Some(frame_model.clone()),
        fusion_window: w,
        threads: 1,
        ..Default::default()
    };
    let mut aligned = open_method_with(MethodKind::Aligned, &opts(5)).unwrap();
    assert!(aligned.is_temporal());
    let mut frame = open_method_with(
        MethodKind::Frame,
        &MethodOptions {
            model: Some(frame_model.clone()),
            threads: 1,
            ..Default::default()
        },
    )
    .unwrap();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/tiny/seq_00000/specular");
    let folder = spade_core::folder::ImageFolder::open(&dir).unwrap();
    let x = folder.read(3).unwrap();
    let still = vec![x.clone(); 4];
    let out = aligned.process(&still).unwrap();
    let est = frame.process(&still[..1]).unwrap().remove(0);
    assert_eq!(out.len(), 4);
    for o in &out {
        assert_eq!(o.dims(), x.dims());
        for ((v, a), b) in o.data().iter().zip(x.data()).zip(est.data()) {
            assert!(v.is_finite());
            assert!(*v >= a.min(*b) - 1e-4 && *v <= a.max(*b) + 1e-4, "{v} outside [{a}, {b}]");
        }
    }
    // Ends of the video: two frames, a window of 5 (two neighbours missing on each side).
    let short = open_method_with(MethodKind::Aligned, &opts(5))
        .unwrap()
        .process(&still[..2])
        .unwrap();
    assert_eq!(short.len(), 2);
    assert!(short.iter().all(|f| f.data().iter().all(|v| v.is_finite())));
}

/// The learned flow refinement runs in ONNX Runtime as in tch (two sizes), and, untrained (its
/// last layer starts at zero), it returns the initial flow it was given, to the last bit of
/// `u / FLOW_SCALE * FLOW_SCALE`.
#[test]
fn the_flow_refinement_in_onnx_runtime_matches_tch_and_starts_as_the_initial_flow() {
    use spade_train::model::FlowModel;
    let _rng = seeded(11);
    let vs = nn::VarStore::new(Device::Cpu);
    let m = FlowModel::new(&vs.root(), 4);
    let zero_start = spade_train::export::export_flow(&m, &meta(), 2);
    let mut ort = OnnxModel::from_bytes(&zero_start, "flow", 1).unwrap();
    assert_eq!(ort.names, spade_infer::model::Names::FLOW);
    let c = spade_core::align::REFINE_CHANNELS as i64;
    let x = Tensor::rand([1, c, 16, 24], (Kind::Float, Device::Cpu)) - 0.5;
    let out = ort.run(&[1, c, 16, 24], &to_vec(&x)).unwrap();
    let init = x.narrow(1, 6, 2) * spade_core::align::FLOW_SCALE as f64;
    assert!(max_diff(&out.diffuse, &to_vec(&init)) < 1e-6);
    // Random last layer: the network's correction shows, and both engines agree.
    tch::no_grad(|| {
        let w = &m.vars["flow_out.weight"];
        w.shallow_clone()
            .copy_(&(Tensor::randn(w.size(), (Kind::Float, Device::Cpu)) * 0.3));
    });
    let bytes = spade_train::export::export_flow(&m, &meta(), 2);
    let mut ort = OnnxModel::from_bytes(&bytes, "flow", 1).unwrap();
    for (n, h, w) in [(1i64, 16i64, 24i64), (2, 32, 40)] {
        let x = Tensor::rand([n, c, h, w], (Kind::Float, Device::Cpu));
        let f = tch::no_grad(|| m.forward(&x));
        let out = ort.run(&[n, c, h, w], &to_vec(&x)).unwrap();
        assert_eq!(out.shape, vec![n, 2, h, w]);
        assert!(out.highlight.is_empty());
        // Relative: He-initialised, twelve layers deep, on inputs in [0, 1] the outputs are large.
        let d = max_diff(&out.diffuse, &to_vec(&f));
        let scale = to_vec(&f).iter().fold(1.0f32, |m, v| m.max(v.abs()));
        assert!(d < 1e-5 * scale, "{n}x{h}x{w}: {d} (outputs up to {scale})");
        let init = x.narrow(1, 6, 2) * spade_core::align::FLOW_SCALE as f64;
        assert!(max_diff(&out.diffuse, &to_vec(&init)) > 1e-3, "the correction is visible");
    }
    // A flow network is not a highlight remover, nor a fusion stage.
    let r = spade_infer::onnx_method::OnnxMethod::new(ort, spade_infer::methods::MethodKind::Frame, "f".into(), None);
    assert!(r.is_err());
}

/// `--method aligned` with the learned flow: a fusion file trained on it (`flow` = `learned`)
/// refuses to run without its flow model and names the flag; with it, on a still shot, the
/// output stays between the input and the frame model's estimate (the flow between identical
/// frames is zero, refined or not), on a frame size that is not a multiple of the network's
/// stride (reflected out and cropped back).
#[test]
fn the_aligned_method_with_the_learned_flow_needs_its_flow_model_and_keeps_a_still_shot() {
    use spade_infer::methods::{MethodKind, MethodOptions, open_method_with};
    use spade_train::model::FlowModel;
    let _rng = seeded(13);
    let (_vs, fusion_net) = random_fusion(8, false);
    let fvs = nn::VarStore::new(Device::Cpu);
    // Untrained (the correction starts at zero): the refined flow is Lucas-Kanade's.
    let flow_net = FlowModel::new(&fvs.root(), 4);
    let d = tempfile::tempdir().unwrap();
    let fusion = d.path().join("fusion.onnx");
    std::fs::write(
        &fusion,
        spade_train::export::export_fusion(
            &fusion_net,
            &meta(),
            &spade_train::export::CandidateRecipe::new("learned", 0.0, 0.0),
        ),
    )
    .unwrap();
    let flow = d.path().join("flow.onnx");
    std::fs::write(&flow, spade_train::export::export_flow(&flow_net, &meta(), 2)).unwrap();
    let frame_model = frame_model();
    let opts = |flow_model: Option<std::path::PathBuf>| MethodOptions {
        model: Some(fusion.clone()),
        frame_model: Some(frame_model.clone()),
        flow_model,
        fusion_window: 3,
        threads: 1,
        ..Default::default()
    };
    let e = open_method_with(MethodKind::Aligned, &opts(None)).err().unwrap().to_string();
    assert!(e.contains("--flow-model") && e.contains("fusion.onnx"), "{e}");
    let mut aligned = open_method_with(MethodKind::Aligned, &opts(Some(flow.clone()))).unwrap();
    assert!(aligned.id().contains("+flow@"), "{}", aligned.id());
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/tiny/seq_00000/specular");
    let x = spade_core::folder::ImageFolder::open(&dir).unwrap().read(3).unwrap();
    // 30 x 30: neither side a multiple of 8.
    let x = spade_infer::onnx_method::crop(&x, 1, 1, 30, 30);
    let est = open_method_with(
        MethodKind::Frame,
        &MethodOptions {
            model: Some(frame_model.clone()),
            threads: 1,
            ..Default::default()
        },
    )
    .unwrap()
    .process(std::slice::from_ref(&x))
    .unwrap()
    .remove(0);
    let out = aligned.process(&vec![x.clone(); 3]).unwrap();
    assert_eq!(out.len(), 3);
    for o in &out {
        assert_eq!(o.dims(), (30, 30));
        for ((v, a), b) in o.data().iter().zip(x.data()).zip(est.data()) {
            assert!(*v >= a.min(*b) - 1e-3 && *v <= a.max(*b) + 1e-3, "{v} outside [{a}, {b}]");
        }
    }
    // The flow between two identical frames is zero.
    let mut fm = OnnxModel::from_bytes(&std::fs::read(&flow).unwrap(), "flow", 1).unwrap();
    let f = spade_infer::aligned::learned_flow(&mut fm, &x, &x).unwrap();
    assert_eq!((f.width, f.height), (30, 30));
    assert!(f.max_len() < 1e-4, "{}", f.max_len());
}

/// `tvl1-plane-learned`: a fusion file trained on `tvl1-plane`'s chain refined by the learned
/// correction refuses to run without its flow model, and with an untrained one (its correction
/// starts at zero) aligns exactly as the same weights trained on `tvl1-plane` do: the correction
/// refines that chain (not Lucas-Kanade, the `learned` flow's start), on a moving clip whose size
/// is not a multiple of the network's stride.
#[test]
fn the_learned_correction_of_the_plane_chain_starts_as_the_chain() {
    use spade_infer::methods::{MethodKind, MethodOptions, open_method_with};
    use spade_train::model::FlowModel;
    let _rng = seeded(17);
    let (_vs, fusion_net) = random_fusion(8, false);
    let fvs = nn::VarStore::new(Device::Cpu);
    let flow_net = FlowModel::new(&fvs.root(), 4);
    let d = tempfile::tempdir().unwrap();
    let write = |name: &str, flow: &str| {
        let p = d.path().join(name);
        std::fs::write(
            &p,
            spade_train::export::export_fusion(&fusion_net, &meta(), &spade_train::export::CandidateRecipe::new(flow, 0.0, 0.0)),
        )
        .unwrap();
        p
    };
    let (learned, plain) = (write("learned.onnx", "tvl1-plane-learned"), write("plain.onnx", "tvl1-plane"));
    let flow = d.path().join("flow.onnx");
    std::fs::write(&flow, spade_train::export::export_flow(&flow_net, &meta(), 2)).unwrap();
    let frame_model = frame_model();
    let opts = |model: &std::path::Path, flow_model: Option<std::path::PathBuf>| MethodOptions {
        model: Some(model.to_path_buf()),
        frame_model: Some(frame_model.clone()),
        flow_model,
        fusion_window: 3,
        threads: 1,
        ..Default::default()
    };
    let e = open_method_with(MethodKind::Aligned, &opts(&learned, None))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("--flow-model") && e.contains("learned.onnx"), "{e}");
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/tiny/seq_00000/specular");
    let folder = spade_core::folder::ImageFolder::open(&dir).unwrap();
    // 30 x 30 crops of frames that move: neither side a multiple of 8.
    let clip: Vec<_> = (0..3)
        .map(|t| spade_infer::onnx_method::crop(&folder.read(t * 2).unwrap(), 1, 1, 30, 30))
        .collect();
    assert!(max_diff(clip[0].data(), clip[2].data()) > 0.05, "the fixture's frames move");
    let mut a = open_method_with(MethodKind::Aligned, &opts(&learned, Some(flow.clone()))).unwrap();
    let mut b = open_method_with(MethodKind::Aligned, &opts(&plain, None)).unwrap();
    assert!(a.id().contains("+flow@") && !b.id().contains("+flow@"), "{} / {}", a.id(), b.id());
    let (oa, ob) = (a.process(&clip).unwrap(), b.process(&clip).unwrap());
    assert_eq!(oa.len(), 3);
    for (x, y) in oa.iter().zip(&ob) {
        assert_eq!(x.dims(), (30, 30));
        let dmax = max_diff(x.data(), y.data());
        assert!(dmax < 1e-5, "untrained correction changed the output by {dmax}");
    }
    // And on its own: the untrained correction returns the field it is given, padded and cropped.
    let mut fm = OnnxModel::from_bytes(&std::fs::read(&flow).unwrap(), "flow", 1).unwrap();
    let mut init = spade_core::align::Field::zeros(30, 30);
    for i in 0..900 {
        init.u[i] = 1.5 + (i % 30) as f32 * 0.1;
        init.v[i] = -0.5 - (i / 30) as f32 * 0.05;
    }
    let f = spade_infer::aligned::refined_chain(&mut fm, &clip[0], &clip[1], &init).unwrap();
    assert_eq!((f.width, f.height), (30, 30));
    assert!(f.epe(&init, None) < 1e-4, "{}", f.epe(&init, None));
}

/// A pan over a textured surface (2 px right, 0.5 px down per frame), `n` frames of 64 x 48, with
/// a saturated disc of radius `r` at (`cx`, `cy`) in the middle frame only; and the middle frame
/// without the disc.
fn pan_with_disc(n: usize, disc: (f32, f32, f32)) -> (Vec<spade_core::Frame>, spade_core::Frame) {
    pan_with_disc_sized((64, 48), n, disc)
}

/// [`pan_with_disc`] at `w` x `h`.
fn pan_with_disc_sized((w, h): (usize, usize), n: usize, (cx, cy, r): (f32, f32, f32)) -> (Vec<spade_core::Frame>, spade_core::Frame) {
    let mid = n / 2;
    let frame = |t: usize, disc: bool| {
        let mut data = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            for x in 0..w {
                let (xf, yf) = (x as f32 - 2.0 * t as f32, y as f32 - 0.5 * t as f32);
                let v = 0.45 + 0.2 * (0.31 * xf).sin() * (0.23 * yf).cos() + 0.12 * (0.17 * xf + 0.29 * yf).sin();
                let inside = disc && ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)).sqrt() < r;
                let p = if inside { [1.0, 1.0, 1.0] } else { [v, 0.9 * v, 0.8 * v] };
                data.extend_from_slice(&p);
            }
        }
        spade_core::Frame::from_vec(w, h, data).unwrap()
    };
    ((0..n).map(|t| frame(t, t == mid)).collect(), frame(mid, false))
}

/// The aligned method's output on `frames` at window 5 for a random fusion stage (seed 5) exported
/// for `tvl1-plane` with this recipe's waiver and glare median.
fn aligned_on(frames: &[spade_core::Frame], waive: bool, median: bool) -> Vec<spade_core::Frame> {
    let recipe = spade_train::export::CandidateRecipe {
        waive_under_glare: waive,
        glare_median: median.then_some(spade_core::align::GlareRule::SPREAD_ONLY),
        ..spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0)
    };
    aligned_with(frames, &recipe, true)
}

/// The aligned method's output on `frames` at window 5 for a random fusion stage (seed 5; with
/// or without its LSTM) exported with `recipe`. The stage is built once per test (each test runs
/// on its own thread) and kept: the tests compare two recipes on the same weights, and a second
/// build could differ, since the tests that draw from libtorch's one generator without the
/// [`seeded`] guard (a model's import, a random input) may draw between the seed and the build.
fn aligned_with(frames: &[spade_core::Frame], recipe: &spade_train::export::CandidateRecipe, lstm: bool) -> Vec<spade_core::Frame> {
    aligned_counted(frames, recipe, lstm, false).0
}

/// As [`aligned_with`], with the flow and the stage run also where the gate is shut if asked, and
/// the method's count of frames fused and passed by its shut gate.
fn aligned_counted(
    frames: &[spade_core::Frame],
    recipe: &spade_train::export::CandidateRecipe,
    lstm: bool,
    fuse_everywhere: bool,
) -> (Vec<spade_core::Frame>, Option<spade_infer::aligned::GateCounts>) {
    thread_local! {
        /// Without and with the LSTM.
        static STAGES: std::cell::RefCell<[Option<(nn::VarStore, spade_train::model::FusionModel)>; 2]> =
            const { std::cell::RefCell::new([None, None]) };
    }
    STAGES.with(|stages| {
        let mut stages = stages.borrow_mut();
        let (_, m) = stages[lstm as usize].get_or_insert_with(|| {
            let _rng = seeded(5);
            random_fusion(8, lstm)
        });
        let d = tempfile::tempdir().unwrap();
        let mut method = open_aligned_fusing(m, recipe, &d.path().join("fusion.onnx"), fuse_everywhere).unwrap();
        let out = method.process(frames).unwrap();
        (out, method.gate_counts())
    })
}

/// libtorch's one global generator seeded with `seed`, and no other test of this file drawing
/// from it while the guard lives (the tests run in parallel threads): tests that build the same
/// weights twice and compare the outputs get the same weights each time.
fn seeded(seed: i64) -> std::sync::MutexGuard<'static, ()> {
    static RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let g = RNG.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(seed);
    g
}

/// The largest difference between two runs' outputs, over every frame and channel.
/// The frame model's estimate of `frames` (what an aligned model's gate falls back to).
fn frame_estimate(frames: &[spade_core::Frame]) -> Vec<spade_core::Frame> {
    use spade_infer::methods::{MethodKind, MethodOptions, open_method_with};
    let opts = MethodOptions {
        model: Some(frame_model()),
        threads: 1,
        ..Default::default()
    };
    open_method_with(MethodKind::Frame, &opts).unwrap().process(frames).unwrap()
}

fn largest_difference(a: &[spade_core::Frame], b: &[spade_core::Frame]) -> f32 {
    a.iter()
        .zip(b)
        .flat_map(|(a, b)| a.data().iter().zip(b.data()).map(|(x, y)| (x - y).abs()))
        .fold(0.0f32, f32::max)
}

/// The largest difference between `a` and `b` under the disc (cx, cy, r), and beyond the fusion
/// stage's reach of it (the disc widened by 4 px of saturation and 16 px of receptive field).
fn disc_diffs(a: &spade_core::Frame, b: &spade_core::Frame, (cx, cy, r): (f32, f32, f32)) -> (f32, f32) {
    let (w, h) = a.dims();
    let (mut under, mut far) = (0.0f32, 0.0f32);
    for y in 0..h {
        for x in 0..w {
            let dist = ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)).sqrt();
            for c in 0..3 {
                let i = (y * w + x) * 3 + c;
                let diff = (a.data()[i] - b.data()[i]).abs();
                if dist < r {
                    under = under.max(diff);
                } else if dist > r + 4.0 + 16.0 {
                    far = far.max(diff);
                }
            }
        }
    }
    (under, far)
}

/// `glare_candidate` = `median` (spade-train fuse --median-candidate) reaches spade-infer: the
/// fusion stage gets one more candidate, the masked lower median, valid only under the centre's
/// enclosed glare. Without the LSTM (each candidate scored alone) the output then differs from
/// the same weights' without it under the middle frame's saturated disc, and nowhere beyond the
/// stage's reach of it (an invalid candidate's weight is e^-30 of the others').
#[test]
fn the_median_candidate_enters_the_fusion_only_under_the_glare() {
    let (n, (cx, cy, r)) = (5usize, (32.0f32, 24.0f32, 7.0f32));
    let mid = n / 2;
    let (frames, _) = pan_with_disc(n, (cx, cy, r));
    let base = spade_train::export::CandidateRecipe {
        waive_under_glare: true,
        ..spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0)
    };
    let with = spade_train::export::CandidateRecipe {
        median_candidate: true,
        ..base
    };
    let (plain, cand) = (aligned_with(&frames, &base, false), aligned_with(&frames, &with, false));
    let (under, mut far) = disc_diffs(&plain[mid], &cand[mid], (cx, cy, r));
    for t in (0..n).filter(|&t| t != mid) {
        let d = plain[t].data().iter().zip(cand[t].data()).map(|(a, b)| (a - b).abs());
        far = d.fold(far, f32::max);
    }
    assert!(under > 1e-3, "the median candidate changed nothing under the disc ({under})");
    assert!(far < 1e-6, "beyond the disc's reach the outputs differ by {far}");
}

/// `region_check` (spade-train export-fusion --region-check) reaches spade-infer: on a pan whose
/// white disc is in every frame and moves 3 px a frame against the texture's 2 (a white object
/// carried off by its own motion, not a glare sliding over its surface), the check makes the
/// neighbours invalid under the middle frame's disc, whose own motion is 5-10 px off the plane
/// (more than 0.0625 of the 48 px side), so the output differs there from the same weights'
/// without the check, and nowhere beyond the stage's reach of it; a limit of the whole side
/// changes nothing, to the bit; a file that asks for it with another flow is refused by name.
#[test]
fn the_region_check_drops_the_neighbours_where_the_white_region_moves_off_the_plane() {
    let (w, h, n) = (64usize, 48usize, 5usize);
    let mid = n / 2;
    let disc_at = |t: usize| (32.0 - 3.0 * (t as f32 - mid as f32), 24.0, 7.0);
    let frames: Vec<spade_core::Frame> = (0..n)
        .map(|t| {
            let (cx, cy, r) = disc_at(t);
            let mut data = Vec::with_capacity(w * h * 3);
            for y in 0..h {
                for x in 0..w {
                    let (xf, yf) = (x as f32 - 2.0 * t as f32, y as f32 - 0.5 * t as f32);
                    let v = 0.45 + 0.2 * (0.31 * xf).sin() * (0.23 * yf).cos() + 0.12 * (0.17 * xf + 0.29 * yf).sin();
                    let inside = ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)).sqrt() < r;
                    data.extend_from_slice(&if inside { [1.0, 1.0, 1.0] } else { [v, 0.9 * v, 0.8 * v] });
                }
            }
            spade_core::Frame::from_vec(w, h, data).unwrap()
        })
        .collect();
    let base = spade_train::export::CandidateRecipe {
        waive_under_glare: true,
        white_glare: true,
        ..spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0)
    };
    let checked = spade_train::export::CandidateRecipe {
        region_check: Some(0.0625),
        ..base
    };
    let loose = spade_train::export::CandidateRecipe {
        region_check: Some(1.0),
        ..base
    };
    let (plain, with) = (aligned_with(&frames, &base, false), aligned_with(&frames, &checked, false));
    let (under, far) = disc_diffs(&plain[mid], &with[mid], disc_at(mid));
    assert!(under > 1e-3, "the check changed nothing under the disc ({under})");
    assert!(far < 1e-6, "beyond the disc's reach the outputs differ by {far}");
    let same = aligned_with(&frames, &loose, false);
    for t in 0..n {
        assert_eq!(
            same[t].data(),
            plain[t].data(),
            "frame {t}: a limit of the whole side marks nothing"
        );
    }
    let e = refusal_with(&spade_train::export::CandidateRecipe {
        region_check: Some(0.0625),
        ..spade_train::export::CandidateRecipe::new("tvl1", 0.0, 0.0)
    });
    assert!(e.contains("region_check") && e.contains("tvl1-plane"), "{e}");
}

/// `alternatives` = `chain` (spade-train fuse --alternatives) reaches spade-infer: the fusion
/// stage gets each neighbour a second time, aligned by tvl1-plane's plain chain, valid only where
/// the centre is saturated. Without the LSTM (each candidate scored alone) the output then
/// differs from the same weights' without them under the middle frame's saturated disc, and
/// nowhere beyond the stage's reach of it, nor in any frame without glare; a file that names the
/// second alignment for another flow, or an unknown one, is refused by name.
#[test]
fn the_second_alignment_enters_the_fusion_only_under_the_glare() {
    let (n, (cx, cy, r)) = (5usize, (32.0f32, 24.0f32, 7.0f32));
    let mid = n / 2;
    let (frames, _) = pan_with_disc(n, (cx, cy, r));
    let base = spade_train::export::CandidateRecipe {
        waive_under_glare: true,
        ..spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0)
    };
    let with = spade_train::export::CandidateRecipe {
        alternatives: true,
        ..base
    };
    let (plain, alt) = (aligned_with(&frames, &base, false), aligned_with(&frames, &with, false));
    let (under, mut far) = disc_diffs(&plain[mid], &alt[mid], (cx, cy, r));
    for t in (0..n).filter(|&t| t != mid) {
        let d = plain[t].data().iter().zip(alt[t].data()).map(|(a, b)| (a - b).abs());
        far = d.fold(far, f32::max);
    }
    assert!(under > 1e-3, "the second alignment changed nothing under the disc ({under})");
    assert!(far < 1e-6, "beyond the disc's reach the outputs differ by {far}");
    // With the LSTM across the candidates it runs too (the window's K grows by 4).
    let lstm = aligned_with(&frames, &with, true);
    assert!(lstm.iter().all(|f| f.data().iter().all(|v| v.is_finite())));
    let e = refusal_with(&spade_train::export::CandidateRecipe {
        alternatives: true,
        ..spade_train::export::CandidateRecipe::new("tvl1", 0.0, 0.0)
    });
    assert!(e.contains("alternatives") && e.contains("tvl1-plane"), "{e}");
}

/// `gate_radius` (spade-train export-fusion --gate): on the pan with a saturated disc, every
/// pixel of every frame where the gate is closed (`align::Gate::weights` of the input and the frame
/// model's estimate) is the frame model's estimate to the bit, and every pixel where it is fully
/// open is the ungated output; the ungated output differs from the estimate where the gate
/// closes (so the gate is what keeps them apart), and the gate is closed on most of the frame.
#[test]
fn the_gate_keeps_the_frame_models_estimate_wherever_it_changed_nothing() {
    let (n, (cx, cy, r)) = (5usize, (32.0f32, 24.0f32, 7.0f32));
    let (frames, _) = pan_with_disc(n, (cx, cy, r));
    let (w, h) = frames[0].dims();
    let base = spade_train::export::CandidateRecipe {
        waive_under_glare: true,
        ..spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0)
    };
    // The frame model, trained on renders, changes this synthetic texture by 0.04 or more almost
    // everywhere; at 0.2 only the disc and its rim open the gate.
    let gate = spade_core::align::Gate {
        radius: 2,
        change: 0.2,
        depth: 0,
        enclosed: false,
    };
    let gated_recipe = spade_train::export::CandidateRecipe { gate: Some(gate), ..base };
    let (plain, gated) = (aligned_with(&frames, &base, true), aligned_with(&frames, &gated_recipe, true));
    let est = frame_estimate(&frames);
    let (mut closed, mut open, mut kept_apart) = (0usize, 0usize, 0.0f32);
    for t in 0..n {
        let sat = spade_core::motion::saturated(frames[t].data(), w, h);
        let g = gate.weights(frames[t].data(), est[t].data(), &sat, (w, h));
        for (i, &gi) in g.iter().enumerate() {
            let px = |f: &spade_core::Frame| f.data()[i * 3..i * 3 + 3].to_vec();
            if gi == 0.0 {
                closed += 1;
                assert_eq!(px(&gated[t]), px(&est[t]), "frame {t} pixel {i}: the gate is closed");
                let d = px(&plain[t])
                    .iter()
                    .zip(px(&est[t]))
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f32::max);
                kept_apart = kept_apart.max(d);
            } else if gi == 1.0 {
                open += 1;
                let d = px(&gated[t])
                    .iter()
                    .zip(px(&plain[t]))
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f32::max);
                assert!(d < 1e-6, "frame {t} pixel {i}: the gate is open, yet the output moved by {d}");
            }
        }
    }
    assert!(open > 0, "the gate never opened, not even on the saturated disc");
    assert!(
        closed > n * w * h / 2,
        "the gate is closed on only {closed} of {} pixels",
        n * w * h
    );
    assert!(
        kept_apart > 1e-3,
        "ungated, the output is the estimate wherever the gate closes ({kept_apart})"
    );
}

/// A glare-only gate's depth in a fusion file (`gate_depth`) reaches spade-infer: on a pan with
/// a saturated disc 14 px across in the middle frame, the gate opens on the disc when every region
/// counts (the output there differs from the frame model's estimate) and stays shut when only
/// regions deeper than the disc count (the output is the estimate in every frame, to the bit).
#[test]
fn the_gate_depth_reaches_spade_infer() {
    let (n, disc) = (5usize, (32.0f32, 24.0f32, 7.0f32));
    let (frames, _) = pan_with_disc(n, disc);
    let gate = |depth| glare_gate(depth, false);
    let est = frame_estimate(&frames);
    let (every, deep) = (aligned_with(&frames, &gate(0), true), aligned_with(&frames, &gate(40), true));
    assert!(
        largest_difference(&every[n / 2..n / 2 + 1], &est[n / 2..n / 2 + 1]) > 1e-3,
        "every region: the gate opens on the disc"
    );
    assert_eq!(largest_difference(&deep, &est), 0.0, "no region 40 deep: the estimate everywhere");
}

/// The gate's depth set at inference (`MethodOptions::gate_depth`, spade-infer and spade-report's
/// `--gate-depth`) acts as the same depth in the fusion file: a file of depth 0 run at 40 gives
/// the estimate everywhere, as the file of depth 40 does, and a file of depth 40 run at 0 gives
/// the depth-0 file's output, to the bit; the id says so (cached results stay apart); a stage
/// without a gate refuses it, naming the file.
#[test]
fn the_gate_depth_given_at_inference_acts_as_the_files_own() {
    use spade_infer::methods::{MethodKind, MethodOptions, open_method_with};
    let n = 5usize;
    let (frames, _) = pan_with_disc(n, (32.0, 24.0, 7.0));
    let (_vs, m) = {
        let _rng = seeded(5);
        random_fusion(8, true)
    };
    let d = tempfile::tempdir().unwrap();
    let file = |name: &str, recipe: &spade_train::export::CandidateRecipe| {
        let f = d.path().join(name);
        std::fs::write(&f, spade_train::export::export_fusion(&m, &meta(), recipe)).unwrap();
        f
    };
    let (every, deep) = (file("every.onnx", &glare_gate(0, false)), file("deep.onnx", &glare_gate(40, false)));
    let ungated = file("ungated.onnx", &spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0));
    let run = |f: &std::path::Path, gate_depth: Option<usize>| {
        let opts = MethodOptions {
            model: Some(f.to_path_buf()),
            frame_model: Some(frame_model()),
            fusion_window: 5,
            threads: 1,
            gate_depth,
            ..Default::default()
        };
        open_method_with(MethodKind::Aligned, &opts).map(|mut m| (m.process(&frames).unwrap(), m.id()))
    };
    let est = frame_estimate(&frames);
    let (plain, plain_id) = run(&every, None).unwrap();
    assert!(
        largest_difference(&plain[n / 2..n / 2 + 1], &est[n / 2..n / 2 + 1]) > 1e-3,
        "depth 0: the gate opens on the disc"
    );
    let (made_deep, deep_id) = run(&every, Some(40)).unwrap();
    assert_eq!(largest_difference(&made_deep, &est), 0.0, "depth 40 given: the estimate everywhere");
    assert_eq!(largest_difference(&made_deep, &run(&deep, None).unwrap().0), 0.0);
    assert_eq!(
        largest_difference(&run(&deep, Some(0)).unwrap().0, &plain),
        0.0,
        "depth 0 given to the deep file"
    );
    assert!(
        deep_id.ends_with("+gate-depth40") && !plain_id.contains("gate-depth"),
        "{deep_id} / {plain_id}"
    );
    let Err(err) = run(&ungated, Some(7)) else {
        panic!("a stage without a gate refuses a depth")
    };
    let err = err.to_string();
    assert!(err.contains("ungated.onnx") && err.contains("no gate"), "{err}");
}

/// Where the gate is shut on a whole frame (no glare it opens on), the aligned model outputs the
/// frame model's estimate without the flow or the stage: on the pan whose middle frame alone has
/// a saturated disc, the output is the one with the stage run on every frame, to the bit, with
/// one frame fused and four passed (every frame fused when asked, none passed); a file without a
/// gate fuses every frame and counts nothing.
#[test]
fn frames_the_gate_is_shut_on_skip_the_flow_and_the_stage_and_give_the_same_output() {
    let n = 5usize;
    let (frames, _) = pan_with_disc(n, (32.0, 24.0, 7.0));
    for enclosed in [false, true] {
        let gate = glare_gate(0, enclosed);
        let (skipped, counts) = aligned_counted(&frames, &gate, true, false);
        let (fused, all) = aligned_counted(&frames, &gate, true, true);
        assert_eq!(largest_difference(&skipped, &fused), 0.0, "enclosed {enclosed}: the same output");
        assert!(skipped.iter().zip(&fused).all(|(a, b)| a.data() == b.data()), "to the bit");
        use spade_infer::aligned::GateCounts;
        assert_eq!(counts, Some(GateCounts { fused: 1, shut: 4 }), "enclosed {enclosed}");
        assert_eq!(all, Some(GateCounts { fused: 5, shut: 0 }), "enclosed {enclosed}");
    }
    let ungated = spade_train::export::CandidateRecipe {
        waive_under_glare: true,
        ..spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0)
    };
    assert_eq!(aligned_counted(&frames, &ungated, true, false).1, None, "no gate, no count");
}

/// A glare-only gate on a fusion file's recipe, `depth` and `enclosed` as given.
fn glare_gate(depth: usize, enclosed: bool) -> spade_train::export::CandidateRecipe<'static> {
    spade_train::export::CandidateRecipe {
        waive_under_glare: true,
        gate: Some(spade_core::align::Gate {
            radius: 2,
            change: spade_core::align::Gate::GLARE_ONLY,
            depth,
            enclosed,
        }),
        ..spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0)
    }
}

/// An enclosed glare-only gate (`gate_enclosed`) reaches spade-infer: a saturated disc inside the
/// frame opens it as a plain gate does (the same output to the bit), and a disc cut by the frame's
/// left edge, which a plain gate opens on, leaves the output the frame model's estimate
/// everywhere.
#[test]
fn the_enclosed_gate_reaches_spade_infer_and_shuts_on_glare_at_the_edge() {
    let n = 5usize;
    let (inside, _) = pan_with_disc(n, (32.0, 24.0, 7.0));
    assert_eq!(
        largest_difference(
            &aligned_with(&inside, &glare_gate(0, true), true),
            &aligned_with(&inside, &glare_gate(0, false), true)
        ),
        0.0,
        "a disc inside the frame: enclosed or not, the same gate"
    );
    let (edge, _) = pan_with_disc(n, (3.0, 24.0, 7.0));
    let est = frame_estimate(&edge);
    let mid = n / 2..n / 2 + 1;
    let plain = aligned_with(&edge, &glare_gate(0, false), true);
    assert!(
        largest_difference(&plain[mid.clone()], &est[mid]) > 1e-3,
        "a plain gate opens on the cut disc"
    );
    let enclosed = aligned_with(&edge, &glare_gate(0, true), true);
    assert_eq!(largest_difference(&enclosed, &est), 0.0, "enclosed: the estimate everywhere");
}

/// `waive_under_glare` in a fusion file reaches spade-infer: on a pan with a saturated disc in the
/// middle frame only, the neighbours' pixels under the disc fail the forward-backward test of
/// `tvl1-plane` (the backward flow lands in the disc, where the middle frame has no data); a file
/// that waives it fuses them there, so its output under the disc differs from the same weights'
/// without the waiver, and is the same to the bit in every frame without glare and, in the middle
/// frame, beyond the fusion stage's reach of the disc.
#[test]
fn waiving_the_forward_backward_test_under_glare_changes_the_output_only_under_the_glare() {
    let (n, (cx, cy, r)) = (5usize, (32.0f32, 24.0f32, 7.0f32));
    let mid = n / 2;
    let (frames, _) = pan_with_disc(n, (cx, cy, r));
    let (kept, waived) = (aligned_on(&frames, false, false), aligned_on(&frames, true, false));
    for t in (0..n).filter(|&t| t != mid) {
        assert_eq!(kept[t].data(), waived[t].data(), "frame {t} has no glare");
    }
    let (under, far) = disc_diffs(&kept[mid], &waived[mid], (cx, cy, r));
    assert!(under > 1e-3, "the waiver changed nothing under the disc ({under})");
    assert_eq!(far, 0.0, "beyond the disc's reach the outputs differ by {far}");
}

/// `waive_fit` (export-fusion --waive-fit) limits the waiver to the glare regions whose ring the
/// composed plane explains: on a pan, where the whole picture moves as one plane, a generous
/// tolerance explains the disc and the output is the waived one to the bit; at 0 px nothing is
/// explained and it is the unwaived one to the bit. A file with `waive_fit` and no waiver is
/// refused, naming the key.
#[test]
fn the_waiver_limited_to_regions_the_plane_explains_is_the_waiver_or_none() {
    let (n, (cx, cy, r)) = (5usize, (32.0f32, 24.0f32, 7.0f32));
    let mid = n / 2;
    let (frames, _) = pan_with_disc(n, (cx, cy, r));
    let waived = spade_train::export::CandidateRecipe {
        waive_under_glare: true,
        ..spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0)
    };
    let fit = |tol: f32| spade_train::export::CandidateRecipe {
        waive_fit: Some(tol),
        ..waived
    };
    let (kept, all) = (aligned_on(&frames, false, false), aligned_on(&frames, true, false));
    let (loose, tight) = (aligned_with(&frames, &fit(1e6), true), aligned_with(&frames, &fit(0.0), true));
    assert!(
        disc_diffs(&kept[mid], &all[mid], (cx, cy, r)).0 > 1e-3,
        "the waiver itself changes nothing here"
    );
    for t in 0..n {
        assert!(
            loose[t].data() == all[t].data(),
            "frame {t}: explained everywhere, yet not the waived output"
        );
        assert!(
            tight[t].data() == kept[t].data(),
            "frame {t}: explained nowhere, yet not the unwaived output"
        );
    }
    // Drawn under the lock, so a test comparing two draws of the same seed is not disturbed.
    let _rng = seeded(19);
    let (_vs, m) = random_fusion(4, false);
    let d = tempfile::tempdir().unwrap();
    let unwaived = spade_train::export::CandidateRecipe {
        waive_fit: Some(1.0),
        ..spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0)
    };
    let e = open_aligned(&m, &unwaived, &d.path().join("fit.onnx"))
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("waive_fit") && e.contains("fit.onnx"), "{e}");
}

/// `glare_fill` = `median` (spade-train export-fusion --glare-median): under the middle frame's
/// saturated disc the output is the surface the neighbours see there (the middle frame without
/// the disc, within 0.03 mean), where the untrained stage alone is far off; outside the centre's
/// saturated pixels (`motion::saturated`, the disc widened by 4 px) it is the stage's output to
/// the bit. Without the waiver the neighbours fail the checks there, and the rule finds fewer.
#[test]
fn the_glare_median_puts_in_what_the_neighbours_see_under_the_glare() {
    let (n, (cx, cy, r)) = (5usize, (32.0f32, 24.0f32, 7.0f32));
    let mid = n / 2;
    let (frames, clean) = pan_with_disc(n, (cx, cy, r));
    let (w, h) = frames[0].dims();
    let (stage, median) = (aligned_on(&frames, true, false), aligned_on(&frames, true, true));
    let blind = spade_core::motion::saturated(frames[mid].data(), w, h);
    let err = |f: &spade_core::Frame| {
        let (mut s, mut k) = (0.0f32, 0usize);
        for y in 0..h {
            for x in 0..w {
                if ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)).sqrt() < r {
                    for c in 0..3 {
                        let i = (y * w + x) * 3 + c;
                        s += (f.data()[i] - clean.data()[i]).abs();
                        k += 1;
                    }
                }
            }
        }
        s / k as f32
    };
    let (e_stage, e_median) = (err(&stage[mid]), err(&median[mid]));
    assert!(
        e_median < 0.03,
        "under the disc the median is {e_median} off the surface (the stage {e_stage})"
    );
    assert!(e_median < 0.5 * e_stage, "median {e_median}, stage {e_stage}");
    for (i, (a, b)) in stage[mid].data().iter().zip(median[mid].data()).enumerate() {
        if !blind[i / 3] {
            assert_eq!(a, b, "pixel {} is not saturated", i / 3);
        }
    }
    for t in (0..n).filter(|&t| t != mid) {
        assert_eq!(stage[t].data(), median[t].data(), "frame {t} has no glare");
    }
}

/// The glare rule's checks travel in the fusion file (`glare_spread`, `glare_cover`,
/// `glare_edge`) and spade-infer refuses one that is not a number >= 0, naming the key; an
/// `inf` (no check) is read back as such.
#[test]
fn a_glare_rule_check_that_is_not_a_number_at_least_zero_is_refused_by_name() {
    // Drawn under the lock, so a test comparing two draws of the same seed is not disturbed.
    let _rng = seeded(20);
    let (_vs, m) = random_fusion(8, false);
    let d = tempfile::tempdir().unwrap();
    let open = |rule: spade_core::align::GlareRule| {
        let recipe = spade_train::export::CandidateRecipe {
            glare_median: Some(rule),
            ..spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0)
        };
        open_aligned(&m, &recipe, &d.path().join("fusion.onnx"))
            .map(|_| ())
            .map_err(|e| e.to_string())
    };
    let ok = spade_core::align::GlareRule::SPREAD_ONLY;
    assert!(ok.edge.is_infinite());
    open(ok).expect("the spread alone, edge inf");
    open(spade_core::align::GlareRule {
        cover: 0.5,
        edge: 0.1,
        ..ok
    })
    .expect("both checks");
    let e = open(spade_core::align::GlareRule { edge: -1.0, ..ok }).expect_err("a negative edge");
    assert!(e.contains("glare_edge") && e.contains("-1"), "{e}");
    let e = open(spade_core::align::GlareRule { cover: f32::NAN, ..ok }).expect_err("a NaN cover");
    assert!(e.contains("glare_cover"), "{e}");
}

/// The gate travels in the fusion file (`gate_radius`, `gate_change`) and spade-infer refuses a
/// change that is not a finite number >= 0, naming the key.
#[test]
fn a_gate_change_that_is_not_a_finite_number_at_least_zero_is_refused_by_name() {
    // Drawn under the lock, so a test comparing two draws of the same seed is not disturbed.
    let _rng = seeded(21);
    let (_vs, m) = random_fusion(4, false);
    let d = tempfile::tempdir().unwrap();
    let open = |change: f32| {
        let recipe = spade_train::export::CandidateRecipe {
            gate: Some(spade_core::align::Gate {
                radius: 4,
                change,
                depth: 0,
                enclosed: false,
            }),
            ..spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0)
        };
        open_aligned(&m, &recipe, &d.path().join("gated.onnx"))
            .map(|_| ())
            .map_err(|e| e.to_string())
    };
    open(spade_core::align::Gate::CHANGE).expect("the default change");
    open(0.0).expect("0: open wherever the estimate differs at all");
    for bad in [-0.1, f32::NAN, f32::INFINITY] {
        let e = open(bad).expect_err("refused");
        assert!(e.contains("gate_change") && e.contains("gated.onnx"), "{bad}: {e}");
    }
}

/// `median_prior` adds its value to the score of the masked lower median's candidate (flag 0.5)
/// where it is valid, and to no other: with the same weights, the median's weight against any
/// other candidate's grows by e^prior exactly, in tch and in ONNX Runtime alike; where the median
/// is invalid nothing changes.
#[test]
fn the_median_prior_raises_only_the_median_candidates_score_in_onnx_runtime_as_in_tch() {
    use spade_train::model::{FusionConfig, FusionModel};
    let (k, h, w) = (5i64, 16i64, 16i64);
    let x = Tensor::rand([1, k, 9, h, w], (Kind::Float, Device::Cpu));
    let _ = x.narrow(2, 4, 1).shallow_clone().fill_(1.0);
    let _ = x.narrow(2, 8, 1).shallow_clone().fill_(0.0);
    let _ = x.narrow(1, k - 1, 1).narrow(2, 8, 1).shallow_clone().fill_(1.0);
    let _ = x
        .narrow(1, k - 2, 1)
        .narrow(2, 8, 1)
        .shallow_clone()
        .fill_(spade_core::align::MEDIAN_FLAG as f64);
    // The median invalid on the left half.
    let _ = x.narrow(1, k - 2, 1).narrow(2, 4, 1).narrow(4, 0, w / 2).shallow_clone().fill_(0.0);
    let weights = |prior: f32| {
        let _rng = seeded(9);
        let vs = nn::VarStore::new(Device::Cpu);
        let m = FusionModel::new(
            &vs.root(),
            &FusionConfig {
                width: 8,
                lstm: false,
                median_prior: prior,
                agreement: 0.0,
            },
        );
        let (d, wt) = tch::no_grad(|| m.forward(&x));
        let bytes = spade_train::export::export_fusion(&m, &meta(), &spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0));
        let mut ort = OnnxModel::from_bytes(&bytes, "fusion", 1).unwrap();
        let out = ort.run(&[1, k, 9, h, w], &to_vec(&x)).unwrap();
        let (dd, dw) = (max_diff(&out.diffuse, &to_vec(&d)), max_diff(&out.highlight, &to_vec(&wt)));
        assert!(dd < 1e-5 && dw < 1e-5, "prior {prior}: diffuse {dd}, weights {dw}");
        wt
    };
    let (w0, w4) = (weights(0.0), weights(4.0));
    // ln(w_median / w_other) moves by the prior on the right half, by nothing on the left.
    let shift = |wt: &Tensor, o: i64| (wt.narrow(1, k - 2, 1) / wt.narrow(1, o, 1)).log();
    for o in [0, 1, k - 1] {
        let d = shift(&w4, o) - shift(&w0, o);
        let right = d.narrow(4, w / 2, w / 2);
        let left = d.narrow(4, 0, w / 2);
        assert!((right - 4.0).abs().max().double_value(&[]) < 1e-3, "against candidate {o}");
        assert!(left.abs().max().double_value(&[]) < 1e-3, "invalid: against candidate {o}");
    }
}

#[test]
fn a_working_side_given_at_export_is_what_spade_infer_aims_at_and_survives_a_round_trip() {
    let (_vs, m) = small(Arch::Frame);
    let mut md = meta();
    md.training_data = "spade-2-v1-r256-s7".into();
    // Without it, the side comes from the training data's name.
    let plain = spade_infer::model::OnnxModel::from_bytes(&export(&m, &md), "plain", 1).unwrap();
    assert_eq!(spade_infer::working::training_side(&plain.metadata), Some(256));
    md.training_resolution = Some(128);
    let bytes = export(&m, &md);
    let given = spade_infer::model::OnnxModel::from_bytes(&bytes, "given", 1).unwrap();
    assert_eq!(given.metadata.get("training_resolution").map(String::as_str), Some("128"));
    assert_eq!(spade_infer::working::training_side(&given.metadata), Some(128));
    let vs = nn::VarStore::new(Device::Cpu);
    let (_, back) = spade_train::export::import(&vs.root(), &bytes).unwrap();
    assert_eq!(back.training_resolution, Some(128));
    assert_eq!(back.training_data, md.training_data);
}

/// `check_limit` / `check_radius` (spade-train fuse --check-limit, or export-fusion's) reach
/// spade-infer: a limit no difference reaches changes nothing (the same weights' output exactly);
/// a limit every difference reaches takes the warped neighbours out wherever there is texture to
/// check them by, and the output changes.
#[test]
fn the_texture_check_reaches_spade_infer() {
    let (frames, _) = pan_with_disc(5, (32.0, 24.0, 7.0));
    let base = spade_train::export::CandidateRecipe {
        waive_under_glare: true,
        ..spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0)
    };
    let with = |limit: f32| spade_train::export::CandidateRecipe {
        texture_check: Some(spade_core::align::TextureCheck { radius: 4, limit }),
        ..base
    };
    let plain = aligned_with(&frames, &base, false);
    let loose = aligned_with(&frames, &with(10.0), false);
    let strict = aligned_with(&frames, &with(1e-6), false);
    for t in 0..frames.len() {
        assert_eq!(
            plain[t].data(),
            loose[t].data(),
            "frame {t}: a limit nothing reaches changed the output"
        );
    }
    let moved = largest_difference(&plain, &strict);
    assert!(moved > 1e-3, "a limit every difference reaches changed nothing ({moved})");
}

/// `glare_mask` = `white` (spade-train fuse --white-glare) reaches spade-infer: the rules under
/// the glare take only pixels saturated in every channel as glare. The masked lower median
/// candidate shows it (without the LSTM each candidate is scored alone): under a white disc it
/// changes the output either way; under a disc saturated in red only (a bright coloured surface)
/// it changes the output with any channel taken as glare, and nothing at all with white only
/// (it is valid nowhere: e^-30 of the others' weight).
#[test]
fn white_glare_leaves_a_surface_saturated_in_one_channel_to_the_flow() {
    let (n, (cx, cy, r)) = (5usize, (32.0f32, 24.0f32, 7.0f32));
    let mid = n / 2;
    let (white_disc, _) = pan_with_disc(n, (cx, cy, r));
    let mut red_disc = white_disc.clone();
    for p in red_disc[mid].data_mut().chunks_exact_mut(3) {
        if p.iter().all(|&v| v == 1.0) {
            p.copy_from_slice(&[1.0, 0.55, 0.45]);
        }
    }
    let recipe = |white: bool, median: bool| spade_train::export::CandidateRecipe {
        waive_under_glare: true,
        median_candidate: median,
        white_glare: white,
        ..spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0)
    };
    let change = |frames: &[spade_core::Frame], white: bool| -> (f32, f32) {
        let (plain, cand) = (
            aligned_with(frames, &recipe(white, false), false),
            aligned_with(frames, &recipe(white, true), false),
        );
        let all = largest_difference(&plain, &cand);
        (disc_diffs(&plain[mid], &cand[mid], (cx, cy, r)).0, all)
    };
    assert!(
        change(&white_disc, false).0 > 1e-3,
        "white disc, any channel: the median changed nothing"
    );
    assert!(
        change(&white_disc, true).0 > 1e-3,
        "white disc, white only: the median changed nothing"
    );
    assert!(
        change(&red_disc, false).0 > 1e-3,
        "red disc, any channel: the median changed nothing"
    );
    let (_, all) = change(&red_disc, true);
    assert!(all < 1e-6, "red disc, white only: the median candidate changed the output by {all}");
}

/// `plane_check` (spade-train export-fusion --plane-check) reaches spade-infer. On a planar pan
/// the composed plane explains the glare's ring, and the check changes nothing; where the
/// surface around the glare moves against the frame's dominant plane (a patch panning the other
/// way), the neighbours are made invalid under the glare and the output there changes. A file
/// that asks for it with another flow than tvl1-plane is refused by name.
#[test]
fn the_plane_check_drops_the_neighbours_only_where_the_plane_misses_the_ring() {
    let (n, (cx, cy, r)) = (5usize, (32.0f32, 24.0f32, 5.0f32));
    let mid = n / 2;
    let (pan, _) = pan_with_disc(n, (cx, cy, r));
    let base = spade_train::export::CandidateRecipe {
        waive_under_glare: true,
        ..spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0)
    };
    let checked = spade_train::export::CandidateRecipe {
        plane_check: Some(1.0),
        ..base
    };
    let (plain, chk) = (aligned_with(&pan, &base, false), aligned_with(&pan, &checked, false));
    let same = largest_difference(&plain, &chk);
    assert!(
        same < 1e-6,
        "a planar pan: the plane explains the ring, yet the output changed by {same}"
    );
    // The same texture, but a 28 x 28 patch around the disc pans the other way.
    let (w, h) = (64usize, 48usize);
    let frames: Vec<spade_core::Frame> = (0..n)
        .map(|t| {
            let mut data = Vec::with_capacity(w * h * 3);
            for y in 0..h {
                for x in 0..w {
                    let patch = (x as f32 - cx).abs() <= 14.0 && (y as f32 - cy).abs() <= 14.0;
                    let s = if patch { -2.0 } else { 2.0 };
                    let (xf, yf) = (x as f32 - s * t as f32, y as f32 - 0.5 * t as f32);
                    let v = 0.45 + 0.2 * (0.31 * xf).sin() * (0.23 * yf).cos() + 0.12 * (0.17 * xf + 0.29 * yf).sin();
                    let inside = t == mid && ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)).sqrt() < r;
                    data.extend_from_slice(&if inside { [1.0, 1.0, 1.0] } else { [v, 0.9 * v, 0.8 * v] });
                }
            }
            spade_core::Frame::from_vec(w, h, data).unwrap()
        })
        .collect();
    let (plain, chk) = (aligned_with(&frames, &base, false), aligned_with(&frames, &checked, false));
    let (under, _) = disc_diffs(&plain[mid], &chk[mid], (cx, cy, r));
    assert!(
        under > 1e-3,
        "the plane misses the patch, yet the check changed nothing under the disc ({under})"
    );
    let e = refusal_with(&spade_train::export::CandidateRecipe {
        plane_check: Some(1.0),
        ..spade_train::export::CandidateRecipe::new("tvl1", 0.0, 0.0)
    });
    assert!(e.contains("plane_check") && e.contains("tvl1-plane"), "{e}");
}

/// `m` run through spade-infer's pipeline on `frames` in windows of `w`: the summary and the
/// outputs in order.
fn in_windows(
    m: &mut dyn spade_infer::methods::Method,
    frames: &[spade_core::Frame],
    w: usize,
) -> (spade_infer::pipeline::Summary, Vec<spade_core::Frame>) {
    use spade_infer::pipeline::{RunOptions, run};
    let mut got = Vec::new();
    let mut src = frames.iter().cloned().map(Ok);
    let s = run(
        &mut src,
        m,
        &RunOptions {
            window: w,
            overlap: 0,
            skip_clean: None,
            ..Default::default()
        },
        &std::sync::atomic::AtomicBool::new(false),
        &mut |e| {
            got.push(e.output);
            Ok(())
        },
    )
    .unwrap();
    (s, got)
}

/// spade-infer runs the aligned model on windows overlapping by twice its fusion radius, each
/// frame output from the window where it is centred, and keeps the frame model's outputs and
/// the flow steps of the frames two windows share: the output is the one it gives on the whole
/// sequence at once (as spade-report's evaluation runs it), bit for bit, with the frame model
/// run once per frame.
#[test]
fn the_aligned_model_in_windows_gives_what_it_gives_on_the_whole_sequence() {
    let (frames, _) = pan_with_disc(14, (30.0, 22.0, 6.0));
    let recipe = spade_train::export::CandidateRecipe {
        waive_under_glare: true,
        median_candidate: true,
        ..spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0)
    };
    let d = tempfile::tempdir().unwrap();
    let stage = {
        let _rng = seeded(11);
        random_fusion(8, true)
    };
    let whole = open_aligned(&stage.1, &recipe, &d.path().join("a.onnx"))
        .unwrap()
        .process(&frames)
        .unwrap();
    // Window 5: a radius of 2; windows of 6 output two frames each (the first three, the last
    // whatever is left).
    let mut m = open_aligned(&stage.1, &recipe, &d.path().join("b.onnx")).unwrap();
    assert_eq!(m.context(), 2);
    let (s, got) = in_windows(m.as_mut(), &frames, 6);
    assert_eq!(s.frames, 14);
    assert!(s.windows >= 5, "{s:?}");
    assert_eq!(got.len(), whole.len());
    assert_eq!(largest_difference(&got, &whole), 0.0);
    // The neighbours count: the centre frame alone gives another output (so equal outputs are
    // not equal for want of neighbours).
    let alone = open_aligned(&stage.1, &recipe, &d.path().join("c.onnx"))
        .unwrap()
        .process(&frames[6..7])
        .unwrap();
    assert!(largest_difference(&whole[6..7], &alone) > 1e-3);

    // At a working resolution the wrapper keeps the reduced copies of the frames output, so the
    // pipeline drops their pixels: the frames held are those not yet output (2 a call + the
    // radius), and the output is still the whole sequence's (no sparse tiles: those are chosen
    // per window).
    use spade_infer::methods::{MethodKind, MethodOptions, open_method_with};
    let reduced = |name: &str| {
        let file = d.path().join(name);
        std::fs::write(&file, spade_train::export::export_fusion(&stage.1, &meta(), &recipe)).unwrap();
        open_method_with(
            MethodKind::Aligned,
            &MethodOptions {
                model: Some(file),
                frame_model: Some(frame_model()),
                fusion_window: 5,
                threads: 1,
                scale: Some(spade_infer::working::Scale::Factor(0.5)),
                sparse: None,
                ..Default::default()
            },
        )
        .unwrap()
    };
    let whole = reduced("d.onnx").process(&frames).unwrap();
    let mut m = reduced("e.onnx");
    assert!(!m.holds_carried(), "nothing kept before a call");
    let (s, got) = in_windows(m.as_mut(), &frames, 6);
    assert!(m.holds_carried());
    assert_eq!((s.frames, got.len()), (14, 14));
    assert!(s.max_frames_held <= 4, "{s:?}");
    assert_eq!(largest_difference(&got, &whole), 0.0);
}

/// `plane_refine` (spade-train fuse --plane-refine, or spade-infer --plane-refine on any
/// tvl1-plane stage) reaches spade-infer: the fusion file that asks for it and the option give
/// the same output to the bit, which differs from the composed planes' only within the stage's
/// reach of the middle frame's glare (the refinement moves only the glare's pixels); the option
/// marks the method's id (cached results of the other are not reused); a file or an option that
/// asks for it with another flow than tvl1-plane is refused by name.
#[test]
fn the_plane_refinement_reaches_spade_infer_only_under_the_glare() {
    use spade_infer::methods::{MethodKind, MethodOptions, open_method_with};
    // A pan over a print at twice the size of `pan_with_disc`'s (the fit wants 200 pixels off
    // the highlights), a glare disc in the middle frame.
    let (n, (cx, cy, r)) = (5usize, (64.0f32, 48.0f32, 8.0f32));
    let mid = n / 2;
    let (pan, _) = pan_with_disc_sized((128, 96), n, (cx, cy, r));
    let base = spade_train::export::CandidateRecipe {
        waive_under_glare: true,
        ..spade_train::export::CandidateRecipe::new("tvl1-plane", 0.0, 0.0)
    };
    let refined = spade_train::export::CandidateRecipe {
        plane_refine: true,
        ..base
    };
    let (plain, by_file) = (aligned_with(&pan, &base, false), aligned_with(&pan, &refined, false));
    // Every frame the same beyond the stage's reach of where the middle frame's glare lands in
    // it (its neighbours' validity reads the flow back from the middle frame): the pan moves
    // 2.1 px a frame, so the disc widened by 5 px holds it in each.
    for t in 0..n {
        let (_, far) = disc_diffs(&plain[t], &by_file[t], (cx, cy, r + 5.0));
        assert_eq!(far, 0.0, "frame {t} changed beyond the stage's reach of the glare");
    }
    let (under, _) = disc_diffs(&plain[mid], &by_file[mid], (cx, cy, r));
    // The pan's steps are short by a little each (TV-L1), the fit between the frames is not.
    assert!(under > 1e-4, "the refinement changed nothing under the glare ({under})");
    // The option on the file without the metadata: the same output, another id (the same
    // stage: the same seed, the lock released before `refusal_with` takes it).
    let (_vs, m) = {
        let _rng = seeded(5);
        random_fusion(8, false)
    };
    let d = tempfile::tempdir().unwrap();
    let file = d.path().join("fusion.onnx");
    std::fs::write(&file, spade_train::export::export_fusion(&m, &meta(), &base)).unwrap();
    let opts = |on: bool| MethodOptions {
        model: Some(file.clone()),
        frame_model: Some(frame_model()),
        fusion_window: 5,
        threads: 1,
        plane_refine: on,
        ..Default::default()
    };
    let (mut off, mut on) = (
        open_method_with(MethodKind::Aligned, &opts(false)).unwrap(),
        open_method_with(MethodKind::Aligned, &opts(true)).unwrap(),
    );
    assert!(
        on.id().ends_with("+plane-refine") && !off.id().contains("plane-refine"),
        "{} / {}",
        on.id(),
        off.id()
    );
    let (a, b) = (off.process(&pan).unwrap(), on.process(&pan).unwrap());
    assert_eq!(largest_difference(&a, &plain), 0.0, "the same stage without the option");
    assert_eq!(largest_difference(&b, &by_file), 0.0, "the option and the file's metadata differ");
    // Another flow has no composed planes to refine.
    let e = refusal_with(&spade_train::export::CandidateRecipe {
        plane_refine: true,
        ..spade_train::export::CandidateRecipe::new("tvl1", 0.0, 0.0)
    });
    assert!(e.contains("plane_refine") && e.contains("tvl1-plane"), "{e}");
    std::fs::write(
        &file,
        spade_train::export::export_fusion(&m, &meta(), &spade_train::export::CandidateRecipe::new("tvl1", 0.0, 0.0)),
    )
    .unwrap();
    let e = open_method_with(MethodKind::Aligned, &opts(true))
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("--plane-refine") && e.contains("tvl1-plane"), "{e}");
}
