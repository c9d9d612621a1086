//! Training behaviour on the committed fixture dataset (fixtures/tiny).

use spade_train::data::{Augment, Data, Rng, Sequence, sample};
use spade_train::fit::{FitConfig, check_loss, fit, losses, validate};
use spade_train::model::{Arch, ModelConfig, Remover, TemporalBlock};
use std::path::{Path, PathBuf};
use tch::{Device, Kind, Tensor, nn, nn::OptimizerConfig};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/tiny")
}

fn cfg(arch: Arch) -> FitConfig {
    let mut c = FitConfig::new(arch, &fixture());
    c.model = ModelConfig {
        arch,
        width: 8,
        hfe_width: 4,
        temporal_block: TemporalBlock::Lstm,
        context: false,
        surround: false,
        hfe_context: false,
    };
    c.window = 4;
    c.crop = 32;
    c.batch = 8;
    c
}

fn batch(arch: Arch, seed: u64) -> (Tensor, Tensor) {
    let data = Data::load(&fixture()).unwrap();
    let (count, window) = if arch.is_temporal() { (2, 4) } else { (8, 1) };
    let b = sample(
        &data.train,
        &mut Rng::new(seed),
        count,
        window,
        arch.is_temporal(),
        Augment::new(32),
    );
    (
        Tensor::from_slice(&b.specular).reshape(b.shape.as_slice()),
        Tensor::from_slice(&b.diffuse).reshape(b.shape.as_slice()),
    )
}

#[test]
fn every_parameter_receives_a_gradient() {
    for arch in [Arch::Frame, Arch::Temporal, Arch::TemporalNolstm] {
        tch::manual_seed(1);
        let vs = nn::VarStore::new(Device::Cpu);
        let c = cfg(arch);
        let m = Remover::new(&vs.root(), &c.model);
        let (sp, df) = batch(arch, 1);
        losses(&m, &c, &sp, &df).total.backward();
        for (name, v) in vs.variables() {
            let g = v.grad();
            assert!(g.defined(), "{}: {name} has no gradient", arch.name());
            assert!(
                g.abs().sum(Kind::Float).double_value(&[]) > 0.0,
                "{}: {name} has a zero gradient",
                arch.name()
            );
        }
    }
}

#[test]
fn a_tiny_model_overfits_one_fixture_batch() {
    tch::manual_seed(2);
    let vs = nn::VarStore::new(Device::Cpu);
    let c = cfg(Arch::Frame);
    let m = Remover::new(&vs.root(), &c.model);
    let (sp, df) = batch(Arch::Frame, 2);
    let mut opt = nn::Adam::default().build(&vs, 3e-3).unwrap();
    let l0 = losses(&m, &c, &sp, &df);
    let first = (l0.total.double_value(&[]), l0.parts[0]);
    let mut last = first;
    for _ in 0..1000 {
        let l = losses(&m, &c, &sp, &df);
        last = (l.total.double_value(&[]), l.parts[0]);
        opt.backward_step(&l.total);
    }
    // Measured here: L1 0.167 -> 0.012 (-93%), total 0.265 -> 0.031 (-88%); the mask BCE on the
    // pair's noisy 16-spp mask is the slow part of the total.
    assert!(last.1 < 0.1 * first.1, "L1 {} -> {}: not a 90% drop", first.1, last.1);
    assert!(last.0 < 0.15 * first.0, "total loss {} -> {}: not an 85% drop", first.0, last.0);
}

#[test]
fn a_resumed_run_continues_where_it_stopped() {
    let d = tempfile::tempdir().unwrap();
    let run = d.path().join("run");
    let mut c = cfg(Arch::Temporal);
    c.epochs = 2;
    c.steps_per_epoch = 2;
    let s = fit(&run, c.clone(), false, true).unwrap();
    assert_eq!(s.epoch, 2);
    // A second fit into the same folder without --resume is refused, not overwritten.
    assert!(fit(&run, c.clone(), false, true).unwrap_err().to_string().contains("--resume"));
    c.epochs = 4;
    let s = fit(&run, c.clone(), true, true).unwrap();
    assert_eq!(s.epoch, 4);
    let csv = std::fs::read_to_string(run.join("epochs.csv")).unwrap();
    let epochs: Vec<&str> = csv.lines().skip(1).map(|l| l.split(',').next().unwrap()).collect();
    assert_eq!(epochs, ["1", "2", "3", "4"]);
    // Other settings cannot change on resume.
    c.crop = 16;
    assert!(fit(&run, c, true, true).unwrap_err().to_string().contains("same settings"));
}

#[test]
fn extreme_inputs_give_finite_outputs() {
    for arch in [Arch::Frame, Arch::Temporal, Arch::TemporalNolstm] {
        let vs = nn::VarStore::new(Device::Cpu);
        let m = Remover::new(
            &vs.root(),
            &ModelConfig {
                arch,
                width: 8,
                hfe_width: 4,
                temporal_block: TemporalBlock::Lstm,
                context: false,
                surround: false,
                hfe_context: false,
            },
        );
        let shape: Vec<i64> = if arch.is_temporal() {
            vec![1, 3, 3, 16, 16]
        } else {
            vec![2, 3, 16, 16]
        };
        for v in [0.0, 1.0, 50.0, 1e4] {
            let x = Tensor::full(shape.as_slice(), v, (Kind::Float, Device::Cpu));
            let o = tch::no_grad(|| m.forward(&x));
            assert!(bool::try_from(o.diffuse.isfinite().all()).unwrap(), "{} at {v}", arch.name());
            assert!(bool::try_from(o.highlight.isfinite().all()).unwrap(), "{} at {v}", arch.name());
        }
    }
}

#[test]
fn a_non_finite_loss_stops_the_run_naming_the_checkpoint() {
    let c = cfg(Arch::Frame);
    let vs = nn::VarStore::new(Device::Cpu);
    let m = Remover::new(&vs.root(), &c.model);
    let (sp, df) = batch(Arch::Frame, 3);
    let _ = sp.get(0).get(0).get(0).get(0).fill_(f64::NAN);
    let v = losses(&m, &c, &sp, &df).total.double_value(&[]);
    let err = check_loss(v, 3, 7, Path::new("/runs/x")).unwrap_err().to_string();
    assert!(err.contains("epoch 3 step 7") && err.contains("/runs/x/last.safetensors"), "{err}");
}

#[test]
fn vgg_weights_switch_the_perceptual_term_on_and_bad_files_are_named() {
    let d = tempfile::tempdir().unwrap();
    // torchvision's layout with random weights: real VGG16 weights are not reachable here.
    let layers = [
        (0, 3, 64),
        (2, 64, 64),
        (5, 64, 128),
        (7, 128, 128),
        (10, 128, 256),
        (12, 256, 256),
        (14, 256, 256),
    ];
    let mut named = Vec::new();
    for (i, cin, cout) in layers {
        named.push((
            format!("features.{i}.weight"),
            Tensor::randn([cout, cin, 3, 3], (Kind::Float, Device::Cpu)) * 0.05,
        ));
        named.push((format!("features.{i}.bias"), Tensor::zeros([cout], (Kind::Float, Device::Cpu))));
    }
    let vgg = d.path().join("vgg16.safetensors");
    Tensor::write_safetensors(&named, &vgg).unwrap();
    let mut c = cfg(Arch::Frame);
    c.epochs = 1;
    c.steps_per_epoch = 1;
    c.vgg_weights = Some(vgg);
    fit(&d.path().join("run"), c.clone(), false, true).unwrap();
    let saved: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.path().join("run/config.json")).unwrap()).unwrap();
    assert_eq!(saved["loss"]["perceptual"], 0.1);
    let bad = d.path().join("bad.safetensors");
    Tensor::write_safetensors(&named[..3], &bad).unwrap();
    c.vgg_weights = Some(bad);
    let err = fit(&d.path().join("run2"), c, false, true).unwrap_err().to_string();
    assert!(err.contains("bad.safetensors") && err.contains("features.2.bias"), "{err}");
}

/// A seeded small frame model saved as DIR/frame.safetensors (the warm starts' checkpoint).
fn frame_checkpoint(dir: &std::path::Path, seed: i64) -> (nn::VarStore, Remover, PathBuf) {
    tch::manual_seed(seed);
    let vs = nn::VarStore::new(Device::Cpu);
    let frame = Remover::new(&vs.root(), &cfg(Arch::Frame).model);
    let ckpt = dir.join("frame.safetensors");
    vs.save(&ckpt).unwrap();
    (vs, frame, ckpt)
}

#[test]
fn a_temporal_model_warm_started_from_a_frame_checkpoint_computes_the_frame_model_then_learns() {
    let d = tempfile::tempdir().unwrap();
    let (_fvs, frame, ckpt) = frame_checkpoint(d.path(), 5);
    let (sp, df) = batch(Arch::Temporal, 3);
    let s = sp.size();
    let frame_out = frame
        .forward(&sp.reshape([s[0] * s[1], s[2], s[3], s[4]]))
        .diffuse
        .reshape(s.as_slice());
    for (arch, block) in [
        (Arch::Temporal, TemporalBlock::Lstm),
        (Arch::Temporal, TemporalBlock::Conv3d),
        (Arch::TemporalNolstm, TemporalBlock::Lstm),
    ] {
        tch::manual_seed(6);
        let mut vs = nn::VarStore::new(Device::Cpu);
        let mut c = cfg(arch);
        c.model.temporal_block = block;
        let m = Remover::new(&vs.root(), &c.model);
        let before = (m.forward(&sp).diffuse - &frame_out).abs().max().double_value(&[]);
        assert!(
            before > 1e-3,
            "{}: a fresh model should differ from the checkpoint ({before})",
            arch.name()
        );
        spade_train::fit::warm_start(&mut vs, &m, &ckpt).unwrap();
        let diff = (m.forward(&sp).diffuse - &frame_out).abs().max().double_value(&[]);
        assert!(diff < 1e-6, "{}: warm start differs from the frame model by {diff}", arch.name());
        // The LSTM's zeroed gate still gets a gradient, so it can learn from the first step.
        if let Some((_, weights)) = m.lstm_weights() {
            losses(&m, &c, &sp, &df).total.backward();
            let g: f64 = weights.iter().map(|w| w.grad().abs().sum(Kind::Float).double_value(&[])).sum();
            assert!(g > 0.0, "the warm-started LSTM receives no gradient");
        }
        // The conv3d block starts as identity; its last layer gets a gradient from the first step.
        if c.model.arch == Arch::Temporal && block == TemporalBlock::Conv3d {
            losses(&m, &c, &sp, &df).total.backward();
            let g = m.var("tmix.pw2.weight").grad().abs().sum(Kind::Float).double_value(&[]);
            assert!(g > 0.0, "the warm-started conv3d block receives no gradient");
        }
    }
    // A checkpoint of another width is refused, naming the file.
    let mut vs = nn::VarStore::new(Device::Cpu);
    let mut c = cfg(Arch::Temporal);
    c.model.width = 12;
    let m = Remover::new(&vs.root(), &c.model);
    let e = spade_train::fit::warm_start(&mut vs, &m, &ckpt).unwrap_err().to_string();
    assert!(e.contains("frame.safetensors"), "{e}");
}

#[test]
fn train_only_moves_the_named_variables_and_nothing_else() {
    let d = tempfile::tempdir().unwrap();
    // A frame checkpoint to start from.
    tch::manual_seed(8);
    let fvs = nn::VarStore::new(Device::Cpu);
    let _frame = Remover::new(&fvs.root(), &cfg(Arch::Frame).model);
    let ckpt = d.path().join("frame.safetensors");
    fvs.save(&ckpt).unwrap();
    let mut c = cfg(Arch::Temporal);
    c.epochs = 1;
    c.steps_per_epoch = 3;
    c.lr = 1e-2;
    c.init = Some(ckpt.clone());
    c.train_only = vec!["lstm.".into()];
    let run = d.path().join("run");
    fit(&run, c.clone(), false, true).unwrap();
    let mut after = nn::VarStore::new(Device::Cpu);
    let _m = Remover::new(&after.root(), &c.model);
    after.load(run.join("last.safetensors")).unwrap();
    let before = fvs.variables();
    let mut moved_lstm = 0.0;
    for (name, v) in after.variables() {
        match before.get(&name) {
            Some(b) => {
                let diff = (&v - b).abs().max().double_value(&[]);
                assert_eq!(diff, 0.0, "{name} is frozen but moved by {diff}");
            }
            None => {
                assert!(name.starts_with("lstm."), "{name}");
                moved_lstm += v.abs().sum(Kind::Float).double_value(&[]);
            }
        }
    }
    assert!(moved_lstm > 0.0);
    // The zeroed cell-input gate rows of the LSTM have learnt something in 3 steps.
    let w = after.variables()["lstm.weight_ih"].shallow_clone();
    let h = w.size()[0] / 4;
    assert!(w.narrow(0, 2 * h, h).abs().sum(Kind::Float).double_value(&[]) > 0.0);
    // A prefix that matches nothing is refused.
    let mut bad = c;
    bad.train_only = vec!["nosuch.".into()];
    let e = fit(&d.path().join("bad"), bad, false, true).unwrap_err().to_string();
    assert!(e.contains("nosuch."), "{e}");
}

#[test]
fn the_mask_marks_brighter_pixels_or_any_change_by_mode() {
    use spade_train::fit::{MaskMode, pair_mask};
    // Four pixels: specular brighter by 0.5 (a highlight), darker by 0.5 (a metal whose target is
    // its brighter base colour), equal, and brighter by exactly the threshold (not above it).
    let spec = Tensor::from_slice(&[0.9f32, 0.2, 0.5, 0.6])
        .reshape([1, 1, 1, 4])
        .repeat([1, 3, 1, 1]);
    let diff = Tensor::from_slice(&[0.4f32, 0.7, 0.5, 0.5])
        .reshape([1, 1, 1, 4])
        .repeat([1, 3, 1, 1]);
    let got = |mode| Vec::<f32>::try_from(pair_mask(&spec, &diff, 0.1 + 1e-6, mode, 1).flatten(0, -1)).unwrap();
    assert_eq!(got(MaskMode::Brighter), vec![1.0, 0.0, 0.0, 0.0]);
    assert_eq!(got(MaskMode::Changed), vec![1.0, 1.0, 0.0, 0.0]);
    // A run recorded before the field existed reads as the old behaviour.
    let mut v = serde_json::to_value(cfg(Arch::Frame)).unwrap();
    v.as_object_mut().unwrap().remove("mask_mode");
    let old: FitConfig = serde_json::from_value(v).unwrap();
    assert_eq!(old.mask_mode, MaskMode::Brighter);
    assert_eq!(FitConfig::new(Arch::Frame, &fixture()).mask_mode, MaskMode::Brighter);
}

/// A test model of `arch` made after `tch::manual_seed(seed)`, with its config and the fixture
/// batch of the same seed.
fn seeded(arch: Arch, seed: u64) -> (nn::VarStore, FitConfig, Remover, Tensor, Tensor) {
    tch::manual_seed(seed as i64);
    let vs = nn::VarStore::new(Device::Cpu);
    let c = cfg(arch);
    let m = Remover::new(&vs.root(), &c.model);
    let (sp, df) = batch(arch, seed);
    (vs, c, m, sp, df)
}

/// The loss of one batch and every variable's gradient (NCHW copies, sorted by name), from zeroed
/// gradients.
fn loss_and_grads(vs: &nn::VarStore, m: &Remover, c: &FitConfig, sp: &Tensor, df: &Tensor) -> (f64, Vec<(String, Tensor)>) {
    for (_, v) in vs.variables() {
        let mut g = v.grad();
        if g.defined() {
            let _ = g.zero_();
        }
    }
    let l = losses(m, c, sp, df).total;
    l.backward();
    let mut g: Vec<(String, Tensor)> = vs.variables().into_iter().map(|(k, v)| (k, v.grad().contiguous().copy())).collect();
    g.sort_by(|a, b| a.0.cmp(&b.0));
    (l.double_value(&[]), g)
}

#[test]
fn channels_last_computes_the_same_loss_gradients_and_checkpoint_as_nchw() {
    for arch in [Arch::Frame, Arch::Temporal] {
        let (vs, c, mut m, sp, df) = seeded(arch, 3);
        let grads = |m: &Remover| loss_and_grads(&vs, m, &c, &sp, &df);
        let (l0, g0) = grads(&m);
        m.set_channels_last(true);
        // The 2-D convolution weights really are laid out channels-last now.
        let w = &m.var("hfe1.weight");
        assert_eq!(
            w.stride()[1],
            1,
            "{}: hfe1 weights not channels-last: strides {:?}",
            arch.name(),
            w.stride()
        );
        let (l1, g1) = grads(&m);
        assert!((l0 - l1).abs() < 1e-6, "{}: loss {l0} NCHW vs {l1} channels-last", arch.name());
        for ((name, a), (_, b)) in g0.iter().zip(&g1) {
            let d = (a - b).abs().max().double_value(&[]);
            let scale = a.abs().max().double_value(&[]).max(1e-6);
            assert!(
                d / scale < 1e-4,
                "{}: gradient of {name} differs by {d} (scale {scale})",
                arch.name()
            );
        }
        // A run trained channels-last saves an ordinary checkpoint: the same two steps trained
        // NCHW and channels-last (same seed, same batches) load back into NCHW models that agree.
        let run = |channels_last: bool| {
            let dir = tempfile::tempdir().unwrap();
            let mut fc = cfg(arch);
            fc.epochs = 1;
            fc.steps_per_epoch = 2;
            fc.channels_last = channels_last;
            fit(dir.path(), fc, false, true).unwrap();
            let (vs, m, saved, _) = spade_train::fit::load_run(dir.path()).unwrap();
            assert_eq!(saved.channels_last, channels_last);
            assert!(!m.channels_last && m.var("hfe1.weight").is_contiguous(), "loaded weights are NCHW");
            let y = tch::no_grad(|| m.forward(&sp).diffuse);
            drop(vs);
            y
        };
        assert!(cfg(arch).channels_last, "channels-last is the default");
        let (a, b) = (run(false), run(true));
        let d = (&a - &b).abs().max().double_value(&[]);
        assert!(
            d < 1e-3,
            "{}: NCHW- and channels-last-trained checkpoints differ by {d}",
            arch.name()
        );
    }
}

#[test]
fn bf16_training_follows_f32_and_stays_finite_on_extreme_inputs() {
    for arch in [Arch::Frame, Arch::Temporal] {
        let (vs, c, mut m, sp, df) = seeded(arch, 4);
        m.set_channels_last(true);
        let grads = |m: &Remover| loss_and_grads(&vs, m, &c, &sp, &df);
        let (l32, g32) = grads(&m);
        m.bf16 = true;
        let (l16, g16) = grads(&m);
        assert!((l32 - l16).abs() / l32 < 0.02, "{}: loss {l32} f32 vs {l16} bf16", arch.name());
        // Every conv weight's gradient points the same way (cosine similarity).
        for ((name, a), (_, b)) in g32.iter().zip(&g16) {
            if !name.ends_with(".weight") || name.starts_with("lstm") {
                continue;
            }
            let cos = (a * b).sum(Kind::Double).double_value(&[]) / (a.norm().double_value(&[]) * b.norm().double_value(&[]) + 1e-30);
            assert!(cos > 0.95, "{}: gradient of {name} in bf16 has cosine {cos} to f32's", arch.name());
        }
        // Extreme inputs: black, white, a hard checkerboard, values next to zero.
        let shape = sp.size();
        let checker = Tensor::arange(shape.iter().product::<i64>(), (Kind::Float, Device::Cpu))
            .remainder(2.0)
            .reshape(shape.as_slice());
        for (what, x) in [
            ("black", sp.zeros_like()),
            ("white", sp.ones_like()),
            ("checkerboard", checker),
            ("next to zero", sp.zeros_like() + 1e-7),
        ] {
            let o = tch::no_grad(|| m.forward(&x));
            for (part, t) in [("diffuse", &o.diffuse), ("highlight", &o.highlight)] {
                assert_eq!(t.kind(), Kind::Float, "{what}: {part} comes out f32");
                assert!(
                    t.isfinite().all().int64_value(&[]) == 1,
                    "{}: {what}: non-finite {part}",
                    arch.name()
                );
            }
        }
    }
    // A bf16 run learns: one epoch on the fixture lowers the training loss like f32 does.
    let dir = tempfile::tempdir().unwrap();
    let mut fc = cfg(Arch::Frame);
    fc.epochs = 2;
    fc.steps_per_epoch = 15;
    fc.bf16 = true;
    let state = fit(dir.path(), fc, false, true).unwrap();
    assert!(state.best_val_psnr.is_finite(), "{state:?}");
    let csv = std::fs::read_to_string(dir.path().join("epochs.csv")).unwrap();
    let loss: Vec<f64> = csv.lines().skip(1).map(|l| l.split(',').nth(2).unwrap().parse().unwrap()).collect();
    assert!(loss[1] < loss[0], "bf16 training loss did not fall: {loss:?}");
}

/// The SSIM map's frame mean as scikit-image computes it (spade-metrics, itself pinned against
/// scikit-image), for [1, 3, H, W] tensors.
fn reference_ssim(p: &Tensor, g: &Tensor) -> f64 {
    let frame = |t: &Tensor| {
        let s = t.size();
        let v = Vec::<f32>::try_from(t.contiguous().flatten(0, -1)).unwrap();
        spade_core::Frame::from_planar(s[3] as usize, s[2] as usize, &v).unwrap()
    };
    spade_metrics::ssim(&frame(p), &frame(g), spade_metrics::SsimKind::Uniform7).unwrap()
}

#[test]
fn the_ssim_term_is_scikit_images_ssim_and_stays_finite_on_stiff_frames() {
    use spade_train::fit::ssim_map;
    let (sp, df) = batch(Arch::Frame, 7);
    for k in 0..3 {
        let (p, g) = (sp.get(k).unsqueeze(0), df.get(k).unsqueeze(0));
        let got = ssim_map(&p, &g).mean(Kind::Double).double_value(&[]);
        let want = reference_ssim(&p, &g);
        assert!((got - want).abs() < 1e-4, "frame {k}: {got} vs scikit-image's {want}");
        assert!(want < 0.999, "the fixture pair should differ (SSIM {want})");
    }
    // Identical frames: exactly 1. Constant frames (zero variance, SSIM's stiff denominators): finite,
    // equal to the luminance term alone; black against white is near 0, not NaN.
    let ones = Tensor::ones([1, 3, 16, 16], (Kind::Float, Device::Cpu));
    let same = ssim_map(&sp.get(0).unsqueeze(0), &sp.get(0).unsqueeze(0))
        .mean(Kind::Double)
        .double_value(&[]);
    assert!((same - 1.0).abs() < 1e-5, "{same}");
    let (c1, a, b) = (1e-4, 0.25f64, 0.75f64);
    let lum = (2.0 * a * b + c1) / (a * a + b * b + c1);
    let flat = ssim_map(&(&ones * a), &(&ones * b)).mean(Kind::Double).double_value(&[]);
    assert!((flat - lum).abs() < 1e-5, "{flat} vs {lum}");
    let bw = ssim_map(&ones.zeros_like(), &ones).mean(Kind::Double).double_value(&[]);
    assert!(bw.is_finite() && bw.abs() < 1e-3, "{bw}");
    // HDR values far above 1 stay finite too, and the gradient through the term is finite.
    let hdr = (&ones * 1e4).set_requires_grad(true);
    let s = ssim_map(&hdr, &ones).mean(Kind::Float);
    s.backward();
    assert!(s.double_value(&[]).is_finite() && hdr.grad().isfinite().all().int64_value(&[]) == 1);

    // In the loss: the term adds exactly weight x (1 - mean SSIM) over the frames (and over the
    // frames of every window for a temporal model); weight 0 (the default) leaves the loss as it was.
    for arch in [Arch::Frame, Arch::Temporal] {
        let (_vs, mut c, m, sp, df) = seeded(arch, 3);
        assert_eq!(c.loss.ssim, 0.0);
        let base = tch::no_grad(|| losses(&m, &c, &sp, &df).total.double_value(&[]));
        c.loss.ssim = 2.0;
        let with = tch::no_grad(|| losses(&m, &c, &sp, &df).total.double_value(&[]));
        let out = tch::no_grad(|| m.forward(&sp).diffuse);
        let (p, g) = (out.reshape([-1, 3, 32, 32]), df.reshape([-1, 3, 32, 32]));
        let mean = ssim_map(&p, &g).mean(Kind::Double).double_value(&[]);
        let want = base + 2.0 * (1.0 - mean);
        assert!((with - want).abs() < 1e-4 * want.abs().max(1.0), "{arch:?}: {with} vs {want}");
    }
    // A run recorded before the field existed reads as weight 0.
    let mut v = serde_json::to_value(cfg(Arch::Frame)).unwrap();
    v["loss"].as_object_mut().unwrap().remove("ssim");
    let old: FitConfig = serde_json::from_value(v).unwrap();
    assert_eq!(old.loss.ssim, 0.0);
}

#[test]
fn data_can_be_restricted_to_material_classes() {
    use spade_core::dataset::MaterialClass;
    let all = Data::load(&fixture()).unwrap();
    assert_eq!(all.train.len(), 2);
    let ids = |d: &Data| d.train.iter().chain(&d.val).map(|s| s.id.clone()).collect::<Vec<_>>();
    let metal = Data::load_only(&fixture(), &[MaterialClass::Metallic]).unwrap();
    assert_eq!(ids(&metal), ["seq_00003"]);
    let two = Data::load_only(&fixture(), &[MaterialClass::WoodOrganic, MaterialClass::CeramicStone]).unwrap();
    assert_eq!(ids(&two), ["seq_00000", "seq_00001"]);
    let none = Data::load_only(&fixture(), &[MaterialClass::Plastic]).err().unwrap().to_string();
    assert!(none.contains("no training sequences of material plastic"), "{none}");
    // A run recorded before the field existed trains on every class.
    let mut v = serde_json::to_value(cfg(Arch::Frame)).unwrap();
    v.as_object_mut().unwrap().remove("materials");
    assert!(serde_json::from_value::<FitConfig>(v).unwrap().materials.is_empty());
}

#[test]
fn a_surround_model_warm_started_from_a_checkpoint_without_it_starts_as_the_checkpoint_and_learns() {
    let d = tempfile::tempdir().unwrap();
    let (_fvs, frame, ckpt) = frame_checkpoint(d.path(), 8);
    let (sp, df) = batch(Arch::Frame, 4);
    let want = frame.forward(&sp).diffuse;
    tch::manual_seed(9);
    let mut vs = nn::VarStore::new(Device::Cpu);
    let mut c = cfg(Arch::Frame);
    c.model.surround = true;
    let m = Remover::new(&vs.root(), &c.model);
    assert_eq!(m.var("gate1_feat.weight").size(), [8, 11, 3, 3]);
    // A fresh model already has its cue's input weights at zero.
    let fresh = m.var("gate1_gate.weight").narrow(1, 7, 4).abs().max().double_value(&[]);
    assert_eq!(fresh, 0.0);
    spade_train::fit::warm_start(&mut vs, &m, &ckpt).unwrap();
    let got = m.forward(&sp).diffuse;
    let diff = (&got - &want).abs().max().double_value(&[]);
    assert!(diff < 1e-6, "the surround model started from the checkpoint differs by {diff}");
    // The checkpoint's weights are in the first 7 inputs; the cue's 4 get a gradient at once.
    let old = frame.var("gate1_feat.weight");
    assert_eq!(
        (m.var("gate1_feat.weight").narrow(1, 0, 7) - old).abs().max().double_value(&[]),
        0.0
    );
    losses(&m, &c, &sp, &df).total.backward();
    for name in ["gate1_feat.weight", "gate1_gate.weight"] {
        let g = m.var(name).grad().narrow(1, 7, 4).abs().sum(Kind::Float).double_value(&[]);
        assert!(g > 0.0, "{name}: the cue's inputs get no gradient");
    }
    // The fill starts at zero (the checkpoint lacks it) and gets a gradient at once.
    assert_eq!(m.var("fill.weight").abs().max().double_value(&[]), 0.0);
    let g = m.var("fill.weight").grad().abs().sum(Kind::Float).double_value(&[]);
    assert!(g > 0.0, "the fill gets no gradient");
    // Extreme inputs stay finite through the cue (black, white, saturated everywhere).
    for v in [0.0, 1.0] {
        let x = Tensor::full([2, 3, 32, 32], v, (Kind::Float, Device::Cpu));
        let y = m.forward(&x).diffuse;
        assert!(y.isfinite().all().int64_value(&[]) == 1, "input {v}: non-finite output");
    }
    // A checkpoint whose gates have neither 7 inputs nor the network's is refused by name.
    let mut vs = nn::VarStore::new(Device::Cpu);
    let mut wide = cfg(Arch::Frame);
    wide.model.width = 12;
    wide.model.surround = true;
    let m = Remover::new(&vs.root(), &wide.model);
    let e = spade_train::fit::warm_start(&mut vs, &m, &ckpt).unwrap_err().to_string();
    assert!(e.contains("frame.safetensors"), "{e}");
}

#[test]
fn a_context_block_warm_started_from_a_checkpoint_without_it_starts_as_the_checkpoint_and_learns() {
    let d = tempfile::tempdir().unwrap();
    let (_fvs, frame, ckpt) = frame_checkpoint(d.path(), 8);
    let (sp, df) = batch(Arch::Frame, 4);
    let want = frame.forward(&sp).diffuse;
    let want_map = frame.forward(&sp).highlight;
    // The bottleneck's context block ("ctx"), the highlight map's ("hctx"), and both.
    for (arch, context, hfe_context) in [
        (Arch::Frame, true, false),
        (Arch::Temporal, true, false),
        (Arch::Frame, false, true),
        (Arch::Temporal, true, true),
    ] {
        tch::manual_seed(9);
        let mut vs = nn::VarStore::new(Device::Cpu);
        let mut c = cfg(arch);
        c.model.context = context;
        c.model.hfe_context = hfe_context;
        let m = Remover::new(&vs.root(), &c.model);
        let dilations = |v: &[spade_train::net::Conv2d]| v.iter().map(|c| c.dilation).collect::<Vec<_>>();
        assert_eq!(dilations(&m.net.enc.context), if context { vec![2, 4, 8] } else { vec![] });
        assert_eq!(dilations(&m.net.hfe.context), if hfe_context { vec![2, 4, 8] } else { vec![] });
        spade_train::fit::warm_start(&mut vs, &m, &ckpt).unwrap();
        let x = if arch.is_temporal() {
            sp.reshape([2, 4, 3, 32, 32])
        } else {
            sp.shallow_clone()
        };
        let y = if arch.is_temporal() {
            df.reshape([2, 4, 3, 32, 32])
        } else {
            df.shallow_clone()
        };
        let out = m.forward(&x);
        let got = out.diffuse.reshape(want.size().as_slice());
        let diff = (&got - &want).abs().max().double_value(&[]);
        let map_diff = (out.highlight.reshape(want_map.size().as_slice()) - &want_map)
            .abs()
            .max()
            .double_value(&[]);
        assert!(
            diff < 1e-6 && map_diff < 1e-6,
            "{} (context {context}, map context {hfe_context}): the zero-initialised blocks changed the output by {diff}, the map by {map_diff}",
            arch.name()
        );
        // Every context variable gets a gradient at the first step (relu sits before each conv).
        losses(&m, &c, &x, &y).total.backward();
        let block = |n: &str| (context && n.starts_with("ctx")) || (hfe_context && n.starts_with("hctx"));
        let vars: Vec<_> = vs.variables().into_iter().filter(|(n, _)| block(n)).collect();
        assert_eq!(vars.len(), 6 * (context as usize + hfe_context as usize), "weights and biases");
        for (name, v) in vars {
            let g = v.grad().abs().sum(Kind::Float).double_value(&[]);
            assert!(g > 0.0, "{}: {name} has no gradient", arch.name());
        }
    }
}

#[test]
fn the_card_names_the_architecture_its_cost_and_the_warm_start_chain() {
    let d = tempfile::tempdir().unwrap();
    let mut a = cfg(Arch::Frame);
    a.epochs = 1;
    a.steps_per_epoch = 1;
    fit(&d.path().join("a"), a, false, true).unwrap();
    let mut b = cfg(Arch::Temporal);
    b.epochs = 1;
    b.steps_per_epoch = 1;
    b.init = Some(d.path().join("a/best.safetensors"));
    fit(&d.path().join("b"), b.clone(), false, true).unwrap();
    let card = spade_train::card::card(&d.path().join("b")).unwrap();
    let vs = nn::VarStore::new(Device::Cpu);
    let (p, m) = Remover::new(&vs.root(), &b.model).cost(128, 128);
    assert!(card.starts_with("# temporal model card\n"), "{card}");
    assert!(card.contains(&format!("{p} parameters; {:.3} GMAC", m as f64 / 1e9)), "{card}");
    assert!(
        card.contains("- warm-start chain: `") && card.contains("a/best.safetensors` (frame,"),
        "{card}"
    );
    assert!(card.contains("## Epochs (epochs.csv)"), "{card}");
    let e = spade_train::card::card(&d.path().join("nope")).unwrap_err().to_string();
    assert!(e.contains("nope") && e.contains("config.json"), "{e}");
}

/// With --balance each dataset's validation mean counts the same: one dataset of one sequence
/// beside one of three, the checkpoint score is the mean of the two means, not of the four.
#[test]
#[allow(clippy::single_range_in_vec_init)] // one dataset's range: a Vec of one Range is meant
fn balanced_validation_weighs_each_dataset_alike() {
    let d = Data::load(&fixture()).unwrap();
    let (a, b) = (d.val[0].clone(), d.train[0].clone());
    assert_eq!(a.frames, b.frames);
    tch::manual_seed(0);
    let vs = nn::VarStore::new(Device::Cpu);
    let mut c = cfg(Arch::Frame);
    let m = Remover::new(&vs.root(), &c.model);
    let data = |val: Vec<Sequence>, groups: Vec<std::ops::Range<usize>>| Data {
        dataset_id: "x".into(),
        train: Vec::new(),
        val,
        train_groups: vec![0..0],
        val_groups: groups,
    };
    let pa = validate(&m, &c, &data(vec![a.clone()], vec![0..1])).unwrap();
    let pb = validate(&m, &c, &data(vec![b.clone()], vec![0..1])).unwrap();
    assert!(
        (pa - pb).abs() > 0.1,
        "{pa} vs {pb}: the two sequences must score apart for the test to say anything"
    );
    let mixed = data(vec![a, b.clone(), b.clone(), b], vec![0..1, 1..4]);
    let pooled = validate(&m, &c, &mixed).unwrap();
    assert!((pooled - (pa + 3.0 * pb) / 4.0).abs() < 1e-6, "unbalanced {pooled}");
    c.balance = true;
    let balanced = validate(&m, &c, &mixed).unwrap();
    assert!(
        (balanced - (pa + pb) / 2.0).abs() < 1e-6,
        "balanced {balanced}, want {}",
        (pa + pb) / 2.0
    );
}

/// A balanced run over a dataset mixed with another trains and records the setting; a run that
/// never set it reads back as unbalanced.
#[test]
fn a_balanced_mixed_run_trains_and_records_it() {
    let d = tempfile::tempdir().unwrap();
    let mut c = cfg(Arch::Frame);
    c.epochs = 1;
    c.steps_per_epoch = 2;
    c.mix = vec![fixture()];
    c.balance = true;
    let s = fit(&d.path().join("run"), c, false, true).unwrap();
    assert_eq!(s.epoch, 1);
    assert!(s.best_val_psnr.is_finite());
    let saved: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.path().join("run/config.json")).unwrap()).unwrap();
    assert_eq!(saved["balance"], true);
    let old: FitConfig = serde_json::from_str(&serde_json::to_string(&FitConfig::new(Arch::Frame, &fixture())).unwrap()).unwrap();
    assert!(!old.balance);
}

#[test]
fn the_saturated_term_is_the_error_over_clipped_input_pixels_and_zero_without_them() {
    let (_vs, c, m, sp, df) = seeded(Arch::Frame, 11);
    let sp = sp.clamp_max(0.9);
    let mut on = c.clone();
    on.loss.saturated = 2.0;
    let total = |cfg: &FitConfig, sp: &Tensor| tch::no_grad(|| losses(&m, cfg, sp, &df).total.double_value(&[]));
    // No input pixel is clipped: the term adds nothing (and stays finite).
    assert_eq!(total(&c, &sp), total(&on, &sp));
    // Clip a square in every frame: the term is the mean absolute error there, times its weight.
    let clipped = sp.copy();
    let _ = clipped.narrow(2, 8, 8).narrow(3, 8, 8).fill_(1.0);
    let out = tch::no_grad(|| m.forward(&clipped).diffuse);
    let want = (out - &df)
        .abs()
        .narrow(2, 8, 8)
        .narrow(3, 8, 8)
        .mean(Kind::Double)
        .double_value(&[]);
    let got = total(&on, &clipped) - total(&c, &clipped);
    assert!((got - 2.0 * want).abs() < 1e-4 * (1.0 + want), "term {got}, want 2 x {want}");
    assert!(want > 0.0);
    // Extreme input (all clipped, values far above 1): finite.
    let hot = sp.ones_like() * 1e4;
    assert!(total(&on, &hot).is_finite());
}

#[test]
fn the_specular_boost_brightens_the_input_of_a_window_and_leaves_its_target() {
    // One window drawn with the same seed, boost off and on: the same crop, flip and jitter (the
    // boost's gain is drawn after them), so the targets are equal and the input only brighter.
    let data = Data::load(&fixture()).unwrap();
    let draw = |boost: f32| {
        let aug = Augment {
            specular_boost: boost,
            ..Augment::new(32)
        };
        sample(&data.train, &mut Rng::new(5), 1, 1, false, aug)
    };
    let (off, on) = (draw(1.0), draw(4.0));
    assert_eq!(off.diffuse, on.diffuse);
    assert!(off.specular.iter().zip(&on.specular).all(|(a, b)| b >= a && b.is_finite()));
    let brighter = off.specular.iter().zip(&on.specular).filter(|(a, b)| b > a).count();
    assert!(brighter > 0, "the boost changed nothing");
    // Where the input was not brighter than the target it is unchanged.
    for ((a, b), d) in off.specular.iter().zip(&on.specular).zip(&off.diffuse) {
        if a <= d {
            assert_eq!(a, b);
        }
    }
}

#[test]
fn a_coloured_light_recolours_only_the_light_above_the_target() {
    use spade_train::data::{LightTint, tint_specular};
    // The illuminants: about white at 6600 K, warm (red > green > blue) below, blue above.
    let white = LightTint::at(6600.0).0;
    assert!(white.iter().all(|v| *v > 0.97 && *v <= 1.0), "{white:?}");
    let warm = LightTint::at(2500.0).0;
    assert!(warm[0] == 1.0 && warm[1] < 1.0 && warm[2] < warm[1] && warm[2] > 0.0, "{warm:?}");
    let cool = LightTint::at(10000.0).0;
    assert!(cool[2] == 1.0 && cool[0] < cool[1] && cool[1] < 1.0, "{cool:?}");
    // Finite at and beyond the ends of the range.
    for k in [0.0, 1.0, 1000.0, 1e6, f32::MAX] {
        assert!(LightTint::at(k).0.iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v)), "{k} K");
    }
    // A strong highlight (specular far above the target) takes the light's colour: the warm
    // light keeps red, lowers green and blue; no channel rises; where the input is not above the
    // target nothing moves; white light changes nothing.
    let (spec, diff) = (
        [250u8, 250, 250, 90, 90, 90, 40, 200, 40],
        [140u8, 40, 20, 100, 100, 100, 40, 200, 40],
    );
    let out = tint_specular(&spec, &diff, 1.0, LightTint(warm));
    assert_eq!(out[0], 250.0);
    assert!(out[1] < 250.0 && out[2] < out[1] && out[2] > diff[2] as f32, "{out:?}");
    assert_eq!(&out[3..], &[90.0, 90.0, 90.0, 40.0, 200.0, 40.0]);
    assert_eq!(tint_specular(&spec, &diff, 1.0, LightTint::WHITE), spec.map(f32::from).to_vec());
    // In a window: the same seed with the tint off and certain draws the same crop (the light is
    // drawn after it), the target is the same, and the input no brighter anywhere.
    let data = Data::load(&fixture()).unwrap();
    let draw = |p: f32, seed: u64| {
        let aug = Augment {
            light_tint: p,
            ..Augment::new(32)
        };
        sample(&data.train, &mut Rng::new(seed), 1, 1, false, aug)
    };
    let mut moved = 0;
    for seed in 0..8 {
        let (off, on) = (draw(0.0, seed), draw(1.0, seed));
        assert_eq!(off.diffuse, on.diffuse);
        assert!(off.specular.iter().zip(&on.specular).all(|(a, b)| *b <= *a + 1e-6 && b.is_finite()));
        moved += off.specular.iter().zip(&on.specular).filter(|(a, b)| **b < **a - 1e-6).count();
    }
    assert!(moved > 0, "the coloured light changed no pixel in 8 windows");
}

#[test]
fn glints_brighten_the_input_of_a_window_and_leave_its_target() {
    // One window, the same seed, glints off and certain: the same crop, flip and jitter (the
    // glints are drawn after them), so the targets are equal and the input only brighter, some
    // of it to white (a clipped glint), and most of the crop untouched.
    let data = Data::load(&fixture()).unwrap();
    let draw = |glints: f32, seed: u64| {
        let aug = Augment {
            glints,
            ..Augment::new(32)
        };
        sample(&data.train, &mut Rng::new(seed), 1, 1, false, aug)
    };
    let mut clipped = 0;
    for seed in 0..8 {
        let (off, on) = (draw(0.0, seed), draw(1.0, seed));
        assert_eq!(off.diffuse, on.diffuse);
        assert!(off.specular.iter().zip(&on.specular).all(|(a, b)| *b >= *a - 1e-6 && b.is_finite()));
        let brighter = off.specular.iter().zip(&on.specular).filter(|(a, b)| **b > **a + 1e-6).count();
        assert!(brighter > 0, "seed {seed}: the glints changed nothing");
        assert!(brighter < on.specular.len(), "seed {seed}: a glint covered the whole crop");
        // Clipped at white: a plateau of brightened pixels at their channel's largest value
        // (jittered white), where an unclipped spot has a single peak.
        let n = on.specular.len() / 3;
        for c in 0..3 {
            let (p_on, p_off) = (&on.specular[c * n..(c + 1) * n], &off.specular[c * n..(c + 1) * n]);
            let top = p_on.iter().cloned().fold(0.0f32, f32::max);
            let plateau = p_on.iter().zip(p_off).filter(|(v, o)| **v == top && **v > **o + 1e-6).count();
            if plateau >= 4 {
                clipped += 1;
            }
        }
    }
    assert!(clipped > 0, "no glint clipped at white in 8 windows");
}

#[test]
fn the_chroma_term_is_the_chromaticity_error_under_the_highlight_mask() {
    let (_vs, c, m, _sp, df) = seeded(Arch::Frame, 13);
    let mut on = c.clone();
    on.loss.chroma = 3.0;
    let total = |cfg: &FitConfig, sp: &Tensor, df: &Tensor| tch::no_grad(|| losses(&m, cfg, sp, df).total.double_value(&[]));
    // A highlight: a bright square over the target; elsewhere the input is the target.
    let base = df.clamp_max(0.5);
    let spec = base.copy();
    let _ = spec.narrow(2, 4, 10).narrow(3, 4, 10).fill_(0.95);
    let out = tch::no_grad(|| m.forward(&spec).diffuse);
    let chroma = |t: &Tensor| t / (t.sum_dim_intlist(&[1i64][..], true, Kind::Float) + spade_train::fit::CHROMA_EPS);
    let mask = spade_train::fit::pair_mask(&spec, &base, c.mask_threshold, c.mask_mode, 1);
    assert!(mask.sum(Kind::Float).double_value(&[]) > 0.0);
    let want = ((chroma(&out) - chroma(&base)).abs() * &mask).sum(Kind::Float).double_value(&[])
        / (mask.sum(Kind::Float).double_value(&[]) * 3.0 + 1e-6);
    let got = total(&on, &spec, &base) - total(&c, &spec, &base);
    assert!((got - 3.0 * want).abs() < 1e-4 * (1.0 + want), "term {got}, want 3 x {want}");
    assert!(want > 0.0);
    // No highlight in the pair (input = target): the mask is empty and the term adds nothing.
    assert_eq!(total(&on, &base, &base), total(&c, &base, &base));
    // Black and extreme frames stay finite.
    assert!(total(&on, &base.zeros_like(), &base.zeros_like()).is_finite());
    assert!(total(&on, &(base.ones_like() * 1e4), &base).is_finite());
}

/// A highlight: a bright square (0.95) over a target clamped to 0.5; (target, input, the pair's
/// mask), the mask not empty.
fn square_highlight(c: &FitConfig, df: &Tensor) -> (Tensor, Tensor, Tensor) {
    let base = df.clamp_max(0.5);
    let spec = base.copy();
    let _ = spec.narrow(2, 4, 10).narrow(3, 4, 10).fill_(0.95);
    let mask = spade_train::fit::pair_mask(&spec, &base, c.mask_threshold, c.mask_mode, 1);
    assert!(mask.sum(Kind::Float).double_value(&[]) > 0.0);
    (base, spec, mask)
}

/// `c` as an older run's config.json without the loss field `field` reads back.
fn without_loss_field(c: &FitConfig, field: &str) -> FitConfig {
    let mut old: serde_json::Value = serde_json::to_value(c).unwrap();
    old["loss"].as_object_mut().unwrap().remove(field);
    serde_json::from_value(old).unwrap()
}

#[test]
fn the_union_region_weighs_the_highlights_the_map_misses_and_equals_the_map_where_it_finds_them() {
    use spade_train::fit::HighlightRegion;
    let (_vs, c, m, _sp, df) = seeded(Arch::Frame, 17);
    let mut union = c.clone();
    union.loss.highlight_region = HighlightRegion::Union;
    assert_eq!(c.loss.highlight_region, HighlightRegion::Map, "the default is the map, as before");
    let parts = |cfg: &FitConfig, sp: &Tensor, df: &Tensor| tch::no_grad(|| losses(&m, cfg, sp, df).parts);
    let (base, spec, mask) = square_highlight(&c, &df);
    let out = tch::no_grad(|| m.forward(&spec));
    // The union's term is the error averaged over max(map, mask), by hand.
    let w = out.highlight.maximum(&mask);
    let err = (&out.diffuse - &base).abs();
    let want = (&err * &w).sum(Kind::Float).double_value(&[]) / (w.sum(Kind::Float).double_value(&[]) * 3.0 + 1e-6);
    let got = parts(&union, &spec, &base)[1];
    assert!((got - want).abs() < 1e-5 * (1.0 + want), "union term {got}, by hand {want}");
    // An untrained map marks little of the square, so the union weighs the square's error more
    // than the map alone does (the square is where the error is).
    let map_term = parts(&c, &spec, &base)[1];
    assert!(got > map_term, "union {got} not above map {map_term}");
    // No highlight in the pair (input = target): the mask is empty, the union is the map.
    assert_eq!(parts(&union, &base, &base)[1], parts(&c, &base, &base)[1]);
    // Extreme frames stay finite.
    assert!(parts(&union, &(base.ones_like() * 1e4), &base).iter().all(|v| v.is_finite()));
    // Older runs' config.json (no field) read as the map.
    let old = without_loss_field(&c, "highlight_region");
    assert_eq!(old.loss.highlight_region, HighlightRegion::Map);
}

#[test]
fn the_mask_pos_weight_weighs_the_highlight_pixels_of_the_bce_and_one_is_the_plain_mean() {
    let (_vs, c, m, _sp, df) = seeded(Arch::Frame, 19);
    assert_eq!(c.loss.mask_pos_weight, 1.0, "the default is the plain mean, as before");
    let mut heavy = c.clone();
    heavy.loss.mask_pos_weight = 5.0;
    let parts = |cfg: &FitConfig, sp: &Tensor, df: &Tensor| tch::no_grad(|| losses(&m, cfg, sp, df).parts);
    let (base, spec, mask) = square_highlight(&c, &df);
    let out = tch::no_grad(|| m.forward(&spec));
    // By hand: -(W m log h + (1 - m) log(1 - h)), averaged over every pixel.
    let h = out.highlight.clamp(1e-6, 1.0 - 1e-6);
    let by_hand = |w: f64| {
        let t = &mask * h.log() * w + (mask.ones_like() - &mask) * (h.ones_like() - &h).log();
        -t.mean(Kind::Float).double_value(&[])
    };
    for (cfg, w) in [(&c, 1.0), (&heavy, 5.0)] {
        let got = parts(cfg, &spec, &base)[2];
        assert!(
            (got - by_hand(w)).abs() < 1e-5 * (1.0 + got),
            "W {w}: {got}, by hand {}",
            by_hand(w)
        );
    }
    // The untrained map is low on the square, so weighing the square more raises the term.
    assert!(parts(&heavy, &spec, &base)[2] > parts(&c, &spec, &base)[2]);
    // No highlight in the pair: the weight has nothing to weigh.
    assert_eq!(parts(&heavy, &base, &base)[2], parts(&c, &base, &base)[2]);
    // Extreme frames stay finite.
    assert!(parts(&heavy, &(base.ones_like() * 1e4), &base).iter().all(|v| v.is_finite()));
    // Older runs' config.json (no field) read as 1.
    let old = without_loss_field(&c, "mask_pos_weight");
    assert_eq!(old.loss.mask_pos_weight, 1.0);
}

#[test]
fn the_correction_is_the_delta_of_the_output_and_its_term_is_its_error_over_the_mask() {
    // The output is x + h * correction, for the frame and the temporal models alike.
    for arch in [Arch::Frame, Arch::Temporal] {
        let (_vs, _c, m, sp, _df) = seeded(arch, 23);
        let x = if arch.is_temporal() {
            sp.reshape([2, 4, 3, 32, 32])
        } else {
            sp.shallow_clone()
        };
        let out = tch::no_grad(|| m.forward(&x));
        assert_eq!(out.correction.size(), x.size(), "{}", arch.name());
        let rebuilt = &x + &out.highlight * &out.correction;
        let d = (rebuilt - &out.diffuse).abs().max().double_value(&[]);
        assert!(d < 1e-5, "{}: x + h * correction is off the output by {d}", arch.name());
    }
    // The term alone (every other weight 0), by hand: mean |x + delta - target| over the mask.
    let (vs, c, m, _sp, df) = seeded(Arch::Frame, 23);
    assert_eq!(c.loss.correction, 0.0, "off by default");
    let mut only = c.clone();
    only.loss = spade_train::fit::LossWeights {
        l1: 0.0,
        highlight_l1: 0.0,
        mask_bce: 0.0,
        temporal: 0.0,
        perceptual: 0.0,
        ssim: 0.0,
        saturated: 0.0,
        chroma: 0.0,
        correction: 1.0,
        ..c.loss.clone()
    };
    let (base, spec, mask) = square_highlight(&c, &df);
    let msum = mask.sum(Kind::Float).double_value(&[]);
    let out = tch::no_grad(|| m.forward(&spec));
    let e = (&spec + &out.correction - &base).abs();
    let want = (&e * &mask).sum(Kind::Float).double_value(&[]) / (msum * 3.0 + 1e-6);
    let total = losses(&m, &only, &spec, &base).total;
    let got = total.double_value(&[]);
    assert!((got - want).abs() < 1e-5 * (1.0 + want), "term {got}, by hand {want}");
    // It trains the correction's last layer whatever the map says there.
    total.backward();
    let g = vs.variables()["out.weight"].grad().abs().sum(Kind::Float).double_value(&[]);
    assert!(g > 0.0, "out.weight has no gradient from the correction term");
    // No highlight in the pair: nothing to correct, the term is 0.
    let none = tch::no_grad(|| losses(&m, &only, &base, &base).total.double_value(&[]));
    assert_eq!(none, 0.0);
    // Extreme frames stay finite.
    let big = tch::no_grad(|| losses(&m, &only, &(base.ones_like() * 1e4), &base).total.double_value(&[]));
    assert!(big.is_finite());
    // Older runs' config.json (no field) read as 0.
    let old = without_loss_field(&c, "correction");
    assert_eq!(old.loss.correction, 0.0);
}
