//! spade-datagen against the real Blender (the full bootstrap tier installs it): tiny renders,
//! 32x32, 4 frames, 4 samples.

use spade_core::Frame;
use spade_core::dataset::Manifest;
use spade_core::flow::Flow;
use spade_core::folder::ImageFolder;
use std::path::Path;
use std::process::Command;

fn datagen() -> Command {
    Command::new(env!("CARGO_BIN_EXE_spade-datagen"))
}

const TINY: [&str; 10] = ["--frames", "4", "--res", "32", "--samples", "4", "--seed", "11", "--flow", "-q"];

fn render(out: &Path, sequences: usize, extra: &[&str]) {
    let st = datagen()
        .arg("render")
        .arg("--out")
        .arg(out)
        .args(["--sequences", &sequences.to_string()])
        .args(TINY)
        .args(extra)
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
}

fn frames(dir: &Path) -> Vec<Frame> {
    let f = ImageFolder::open(dir).unwrap();
    f.frames().map(|x| x.unwrap()).collect()
}

#[test]
fn pairs_share_everything_but_the_highlights() {
    let d = tempfile::tempdir().unwrap();
    render(d.path(), 2, &[]);
    let m = Manifest::load(d.path()).unwrap();
    m.check_files(d.path()).unwrap();
    assert_eq!(m.sequences.len(), 2);
    let mut brighter = 0.0f64;
    let mut max_gain = 0.0f32;
    let mut highlights = 0usize;
    for s in &m.sequences {
        let dir = d.path().join(&s.path);
        let (sp, df, mk) = (
            frames(&dir.join("specular")),
            frames(&dir.join("diffuse")),
            frames(&dir.join("mask")),
        );
        for ((a, b), m) in sp.iter().zip(&df).zip(&mk) {
            let (w, h) = a.dims();
            for y in 0..h {
                for x in 0..w {
                    // Pixels whose whole 3x3 neighbourhood is background see only the world.
                    let near_object = (y.saturating_sub(1)..(y + 2).min(h))
                        .any(|yy| (x.saturating_sub(1)..(x + 2).min(w)).any(|xx| m.pixel(xx, yy)[0] > 0.5));
                    let (pa, pb) = (a.pixel(x, y), b.pixel(x, y));
                    if !near_object {
                        assert_eq!(pa, pb, "{}: background differs at {x},{y}", s.id);
                    } else if m.pixel(x, y)[0] > 0.5 {
                        let g = (0..3).map(|c| pa[c] - pb[c]).sum::<f32>() / 3.0;
                        brighter += g as f64;
                        max_gain = max_gain.max(g);
                        if g > 0.1 && (pa[0] + pa[1] + pa[2]) / 3.0 > 0.4 {
                            highlights += 1;
                        }
                    }
                }
            }
        }
        // The camera is the same for both variants: it is one plan, and meta.json records it.
        let meta = spade_core::dataset::SequenceMeta::load(&dir).unwrap();
        assert_eq!(meta.camera.keys.len(), 16);
        assert_eq!(meta.plan["camera"]["positions"].as_array().unwrap().len(), 4);
    }
    // Where the specular variant is much brighter than the target there is a highlight: those
    // pixels exist and are bright in the input. (The mean over the object may be either sign:
    // a dielectric's specular lobe takes energy from its diffuse lobe.)
    eprintln!("mean gain over object pixels {brighter:.3} (sum), max gain {max_gain:.3}, highlight pixels {highlights}");
    assert!(max_gain > 0.15, "somewhere there is a real highlight: max gain {max_gain}");
    assert!(highlights > 3, "{highlights} highlight pixels");
}

#[test]
fn two_runs_give_identical_pixels_and_shards_merge_to_one_run() {
    let d = tempfile::tempdir().unwrap();
    let (a, b) = (d.path().join("a"), d.path().join("b"));
    render(&a, 3, &[]);
    render(&b, 3, &["--shard", "1/2"]);
    render(&b, 3, &["--shard", "0/2"]);
    assert!(!b.join("manifest.json").exists(), "shards write shard manifests");
    let st = datagen().arg("merge").arg(&b).output().unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let (ma, mb) = (Manifest::load(&a).unwrap(), Manifest::load(&b).unwrap());
    assert_eq!(ma.sequences, mb.sequences);
    for s in &ma.sequences {
        for sub in ["specular", "diffuse", "mask"] {
            assert_eq!(
                frames(&a.join(&s.path).join(sub)),
                frames(&b.join(&s.path).join(sub)),
                "{} {sub}",
                s.id
            );
        }
    }
}

/// A run stopped after a finished sequence's folder is in place but before the manifest lists
/// it: the next run adopts the folder (its meta.json records the same plan) instead of rendering
/// it again; a folder whose plan differs is rendered again.
#[test]
fn a_finished_folder_the_manifest_missed_is_adopted_not_rendered_again() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("ds");
    render(&out, 2, &[]);
    let full = Manifest::load(&out).unwrap();
    let mut m = full.clone();
    m.sequences.retain(|e| e.id != "seq_00001");
    std::fs::write(out.join("manifest.json"), serde_json::to_string_pretty(&m).unwrap()).unwrap();
    let stamp = |id: &str| std::fs::metadata(out.join(id).join("meta.json")).unwrap().modified().unwrap();
    let before = stamp("seq_00001");
    render(&out, 2, &[]);
    let back = Manifest::load(&out).unwrap();
    assert_eq!(back.sequences, full.sequences);
    back.check_files(&out).unwrap();
    assert_eq!(stamp("seq_00001"), before, "adopted, not rendered again");
    // The same, but the folder's meta.json names another plan: it is not adopted.
    std::fs::write(out.join("manifest.json"), serde_json::to_string_pretty(&m).unwrap()).unwrap();
    let meta = out.join("seq_00001/meta.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&meta).unwrap()).unwrap();
    v["plan"]["seed"] = serde_json::json!(12345);
    std::fs::write(&meta, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    render(&out, 2, &[]);
    assert_eq!(Manifest::load(&out).unwrap().sequences, full.sequences);
    let again: serde_json::Value = serde_json::from_slice(&std::fs::read(&meta).unwrap()).unwrap();
    assert_ne!(again["plan"]["seed"], serde_json::json!(12345), "rendered again from its own plan");
}

#[test]
fn an_interrupted_run_resumes_without_redoing_finished_sequences() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("ds");
    let mut child = datagen()
        .arg("render")
        .arg("--out")
        .arg(&out)
        .args(["--sequences", "3"])
        .args(TINY)
        .spawn()
        .unwrap();
    // Kill it once the first sequence is in place.
    let t0 = std::time::Instant::now();
    while !out.join("seq_00000/meta.json").exists() {
        assert!(t0.elapsed().as_secs() < 120, "first sequence never appeared");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    // Valid after the kill, listing only finished sequences (the first may be missing from it if
    // the kill fell between its folder's move and the manifest's save: the resume adopts it).
    let m = Manifest::load(&out).unwrap();
    m.check_files(&out).unwrap();
    let first = std::fs::metadata(out.join("seq_00000/meta.json")).unwrap().modified().unwrap();
    render(&out, 3, &[]);
    let m = Manifest::load(&out).unwrap();
    assert_eq!(m.sequences.len(), 3);
    m.check_files(&out).unwrap();
    assert_eq!(
        std::fs::metadata(out.join("seq_00000/meta.json")).unwrap().modified().unwrap(),
        first,
        "not re-rendered"
    );
    let stray: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    // The killed run's part folder and scene script (SIGKILL: no chance to clean up) are removed
    // by the resumed run, which leaves none of its own.
    assert!(stray.iter().all(|n| !n.contains(".part-") && n != ".spade-work"), "{stray:?}");
}

/// Warp frame t-1 onto t with the backward flow (bilinear) and compare on object pixels.
fn warp_error(prev: &Frame, cur: &Frame, flow: &Flow, mask: &Frame, use_flow: bool) -> f64 {
    let (w, h) = cur.dims();
    let (mut s, mut n) = (0.0, 0);
    for y in 0..h {
        for x in 0..w {
            if mask.pixel(x, y)[0] < 0.5 {
                continue;
            }
            let [u, v, _, _] = if use_flow { flow.at(x, y) } else { [0.0; 4] };
            let (qx, qy) = (x as f32 + u, y as f32 + v);
            if qx < 0.0 || qy < 0.0 || qx > (w - 1) as f32 || qy > (h - 1) as f32 {
                continue;
            }
            let (x0, y0) = (qx.floor() as usize, qy.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (fx, fy) = (qx - x0 as f32, qy - y0 as f32);
            let c = cur.pixel(x, y);
            for (k, ck) in c.iter().enumerate() {
                let top = prev.pixel(x0, y0)[k] * (1.0 - fx) + prev.pixel(x1, y0)[k] * fx;
                let bot = prev.pixel(x0, y1)[k] * (1.0 - fx) + prev.pixel(x1, y1)[k] * fx;
                s += ((top * (1.0 - fy) + bot * fy) - ck).abs() as f64;
            }
            n += 1;
        }
    }
    s / n.max(1) as f64
}

#[test]
fn flow_warps_the_previous_frame_onto_the_next() {
    let d = tempfile::tempdir().unwrap();
    // More pixels and samples so that texture, not noise, dominates the comparison.
    let st = datagen()
        .arg("render")
        .arg("--out")
        .arg(d.path())
        .args([
            "--sequences",
            "2",
            "--frames",
            "3",
            "--res",
            "64",
            "--samples",
            "16",
            "--seed",
            "5",
            "--flow",
            "-q",
        ])
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let m = Manifest::load(d.path()).unwrap();
    let (mut with, mut without) = (0.0, 0.0);
    for s in &m.sequences {
        let dir = d.path().join(&s.path);
        let diff = frames(&dir.join("diffuse"));
        let masks = frames(&dir.join("mask"));
        let flows = ImageFolder::open(dir.join("flow")).unwrap();
        for t in 1..diff.len() {
            let fl = Flow::read(&flows.files()[t]).unwrap();
            with += warp_error(&diff[t - 1], &diff[t], &fl, &masks[t], true);
            without += warp_error(&diff[t - 1], &diff[t], &fl, &masks[t], false);
        }
    }
    assert!(with < 0.8 * without, "warping with the flow: {with:.4} vs without: {without:.4}");
}

#[test]
fn user_assets_are_imported_centred_and_split_by_asset() {
    let d = tempfile::tempdir().unwrap();
    let assets = d.path().join("assets");
    std::fs::create_dir(&assets).unwrap();
    std::fs::write(
        assets.join("pyramid.obj"),
        "v 0 0 0\nv 3 0 0\nv 3 3 0\nv 0 3 0\nv 1.5 1.5 4\nf 1 2 3 4\nf 1 2 5\nf 2 3 5\nf 3 4 5\nf 4 1 5\n",
    )
    .unwrap();
    let out = d.path().join("ds");
    let st = datagen()
        .arg("render")
        .arg("--out")
        .arg(&out)
        .args([
            "--sequences",
            "2",
            "--frames",
            "2",
            "--res",
            "32",
            "--samples",
            "4",
            "-q",
            "--assets",
        ])
        .arg(&assets)
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let m = Manifest::load(&out).unwrap();
    assert_eq!(m.sequences.len(), 2, "{:?}", m.failures);
    assert!(
        m.sequences
            .iter()
            .all(|s| s.object_id == "asset_0000_pyramid" && s.split == m.sequences[0].split)
    );
    let mask = frames(&out.join("seq_00000/mask"));
    let covered = mask[0].data().iter().filter(|v| **v > 0.5).count() / 3;
    assert!(covered > 32 * 32 / 10, "the asset is in view: {covered} pixels");
}

/// The SPADE-mini recipe is byte for byte what it was: the committed fixture's first sequence
/// (`make fixture`: seed 1, 64x64, 8 frames, 16 samples, flow), rendered again, has the same
/// PNG files and the same meta.json but for the render timings.
#[test]
fn the_spade_mini_recipe_renders_the_committed_fixture_byte_for_byte() {
    let fx = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/tiny");
    let d = tempfile::tempdir().unwrap();
    // Only sequence 0 of the fixture's 4: shard 0/4 renders indices 0 (the split permutation
    // still sees 4 sequences).
    let st = datagen()
        .args(["render", "--out"])
        .arg(d.path())
        .args([
            "--sequences",
            "4",
            "--frames",
            "8",
            "--res",
            "64",
            "--samples",
            "16",
            "--seed",
            "1",
            "--flow",
            "-q",
        ])
        .args(["--shard", "0/4"])
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let (a, b) = (fx.join("seq_00000"), d.path().join("seq_00000"));
    for sub in ["specular", "diffuse", "mask"] {
        for f in 1..=8 {
            let name = format!("{sub}/{f:04}.png");
            assert!(
                std::fs::read(a.join(&name)).unwrap() == std::fs::read(b.join(&name)).unwrap(),
                "{name} differs from the fixture's"
            );
        }
    }
    let meta = |p: &Path| {
        let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(p.join("meta.json")).unwrap()).unwrap();
        v.as_object_mut().unwrap().remove("timings");
        // The fixture predates the plan's object_id (the manifest had it); nothing else may differ.
        v["plan"].as_object_mut().unwrap().remove("object_id");
        v
    };
    assert_eq!(meta(&a), meta(&b));
}

fn render_spade2(out: &Path, sequences: usize, extra: &[&str]) {
    let st = datagen()
        .args(["render", "--preset", "spade-2", "--out"])
        .arg(out)
        .args([
            "--sequences",
            &sequences.to_string(),
            "--frames",
            "6",
            "--res",
            "48",
            "--samples",
            "4",
            "--seed",
            "3",
            "-q",
        ])
        .args(extra)
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
}

/// Two renders of one scene share the target and the mask, frame for frame.
fn assert_same_target_and_mask(a: &Path, b: &Path, id: &str) {
    for sub in ["diffuse", "mask"] {
        assert_eq!(frames(&a.join(sub)), frames(&b.join(sub)), "{id} {sub}");
    }
}

/// `--preset spade-2` on this machine: Blender's worlds, the photographs and fonts found and
/// named in the manifest; every sequence with its scene family, glare statistics, camera
/// artefacts and exposure in meta.json; `check` prints the glare summary; flags override the
/// preset (here --frames, --res, --sequences) and `--artefacts off` renders the input clean.
#[test]
fn spade2_preset_renders_scene_families_with_glare_statistics_and_artefacts() {
    let d = tempfile::tempdir().unwrap();
    let (on, off) = (d.path().join("on"), d.path().join("off"));
    render_spade2(&on, 3, &[]);
    let m = Manifest::load(&on).unwrap();
    m.check_files(&on).unwrap();
    let settings = &m.generator["settings"];
    assert_eq!(settings["recipe"], "spade2");
    assert_eq!((settings["frames"].as_u64(), settings["res"].as_u64()), (Some(6), Some(48)));
    for pool in ["worlds", "photos", "fonts"] {
        assert!(!settings[pool].as_array().unwrap().is_empty(), "{pool} found on this machine");
    }
    let sources: Vec<&str> = settings["sources"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["licence"].as_str().unwrap())
        .collect();
    assert!(sources[0].contains("CC0") && sources[1].contains("GPL-2+"), "{sources:?}");
    for s in &m.sequences {
        let g = s.glare.as_ref().expect("glare statistics in the manifest");
        assert!((0.0..=1.0).contains(&g.saturated) && g.recoverable_4 <= g.recoverable_8);
        let meta = spade_core::dataset::SequenceMeta::load(on.join(&s.path)).unwrap();
        assert_eq!(meta.glare.as_ref(), Some(g));
        assert_eq!(meta.scene, s.scene);
        assert!(meta.artefacts.is_some());
        assert!(meta.render["exposure_gain"].as_f64().unwrap() > 0.0);
        assert_eq!(frames(&on.join(&s.path).join("specular")).len(), 6);
        assert!(on.join(&s.path).join("flow/0006.exr").exists(), "spade-2 always writes flow");
    }
    let out = datagen().arg("check").arg(&on).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("scene:") && text.contains("frames to uncover"),
        "{text}"
    );
    // Artefacts off: the same scenes; the target and mask identical, the input clean (differs).
    render_spade2(&off, 3, &["--artefacts", "off"]);
    let m2 = Manifest::load(&off).unwrap();
    let mut input_differs = false;
    for (a, b) in m.sequences.iter().zip(&m2.sequences) {
        assert_eq!((&a.scene, &a.glare), (&b.scene, &b.glare), "artefacts come after the statistics");
        assert_same_target_and_mask(&on.join(&a.path), &off.join(&b.path), &a.id);
        input_differs |= frames(&on.join(&a.path).join("specular")) != frames(&off.join(&b.path).join("specular"));
        assert!(
            spade_core::dataset::SequenceMeta::load(off.join(&b.path))
                .unwrap()
                .artefacts
                .is_none()
        );
    }
    assert!(input_differs, "the artefacts change the input");
}

/// `--glint-lights 1`: the same scenes with small lamps seen only in glossy reflection. The
/// target, the mask and the exposure are those without them, byte for byte (the lamps are left
/// out of the target's render, and metering is on the target); the input gains bright glints.
#[test]
fn glint_lamps_add_glints_to_the_input_and_leave_the_target_and_exposure_alone() {
    let d = tempfile::tempdir().unwrap();
    let (on, off) = (d.path().join("on"), d.path().join("off"));
    render_spade2(&on, 3, &["--glint-lights", "1"]);
    render_spade2(&off, 3, &[]);
    let (m, m2) = (Manifest::load(&on).unwrap(), Manifest::load(&off).unwrap());
    assert!(
        m.dataset_id.ends_with("-glints1") && !m2.dataset_id.contains("glints"),
        "{}",
        m.dataset_id
    );
    let mut brighter = 0;
    for (a, b) in m.sequences.iter().zip(&m2.sequences) {
        assert_same_target_and_mask(&on.join(&a.path), &off.join(&b.path), &a.id);
        let gain = |dir: &Path| spade_core::dataset::SequenceMeta::load(dir).unwrap().render["exposure_gain"].as_f64();
        assert_eq!(gain(&on.join(&a.path)), gain(&off.join(&b.path)), "{}: the exposure", a.id);
        for (x, y) in frames(&on.join(&a.path).join("specular"))
            .iter()
            .zip(&frames(&off.join(&b.path).join("specular")))
        {
            brighter += x
                .data()
                .chunks(3)
                .zip(y.data().chunks(3))
                .filter(|(p, q)| p.iter().sum::<f32>() > q.iter().sum::<f32>() + 0.6)
                .count();
        }
    }
    assert!(
        brighter >= 5,
        "{brighter} input pixels brighter by 0.2 or more on average with the lamps"
    );
}

/// `--window-lights 1`: the same scenes with a window seen only in glossy reflection. The target,
/// the mask and the exposure are those without it, byte for byte; the input gains a sheet of
/// light, and (camera artefacts off, so that nothing spreads a change over the frame) is the same
/// grain elsewhere: the panes are emitting meshes reached only by the glossy rays that hit them,
/// so no other pixel's light samples move.
#[test]
fn a_window_adds_a_reflection_to_the_input_and_leaves_the_rest_of_the_pair_alone() {
    let d = tempfile::tempdir().unwrap();
    let (on, off) = (d.path().join("on"), d.path().join("off"));
    render_spade2(&on, 3, &["--window-lights", "1", "--artefacts", "off"]);
    render_spade2(&off, 3, &["--artefacts", "off"]);
    let (m, m2) = (Manifest::load(&on).unwrap(), Manifest::load(&off).unwrap());
    assert!(
        m.dataset_id.ends_with("-windows1") && !m2.dataset_id.contains("windows"),
        "{}",
        m.dataset_id
    );
    let (mut brighter, mut darker, mut same, mut total) = (0, 0, 0, 0);
    for (a, b) in m.sequences.iter().zip(&m2.sequences) {
        assert_same_target_and_mask(&on.join(&a.path), &off.join(&b.path), &a.id);
        let meta = |dir: &Path| spade_core::dataset::SequenceMeta::load(dir).unwrap();
        let (ma, mb) = (meta(&on.join(&a.path)), meta(&off.join(&b.path)));
        assert_eq!(
            ma.render["exposure_gain"].as_f64(),
            mb.render["exposure_gain"].as_f64(),
            "{}: the exposure",
            a.id
        );
        for (x, y) in frames(&on.join(&a.path).join("specular"))
            .iter()
            .zip(&frames(&off.join(&b.path).join("specular")))
        {
            for (p, q) in x.data().chunks(3).zip(y.data().chunks(3)) {
                let (sp, sq) = (p.iter().sum::<f32>(), q.iter().sum::<f32>());
                total += 1;
                if sp > sq + 0.3 {
                    brighter += 1;
                } else if sp < sq - 0.3 {
                    darker += 1;
                } else if p == q {
                    same += 1;
                }
            }
        }
    }
    eprintln!("window: {brighter} brighter, {darker} darker, {same} unchanged of {total} pixels");
    assert!(
        brighter >= 10,
        "{brighter} input pixels brighter by 0.1 or more on average with the window"
    );
    // Light only adds: the odd pixel darker is grain where a glossy ray's path changed.
    assert!(darker * 20 <= brighter, "{darker} pixels darker, {brighter} brighter");
    assert!(
        same as f64 >= 0.99 * (total - brighter) as f64,
        "{same} of {} pixels outside the reflection unchanged",
        total - brighter
    );
}

#[test]
fn a_split_alone_renders_only_that_splits_sequences_and_a_bad_one_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("d");
    render(&out, 5, &["--split", "test"]);
    let m = Manifest::load(&out).unwrap();
    let planned: Vec<String> = (0..5)
        .filter(|&i| spade_datagen::plan::split_of(11, 5, i) == spade_core::dataset::Split::Test)
        .map(|i| format!("seq_{i:05}"))
        .collect();
    assert!(!planned.is_empty());
    let got: Vec<String> = m.sequences.iter().map(|s| s.id.clone()).collect();
    assert_eq!(got, planned);
    assert!(m.sequences.iter().all(|s| s.split == spade_core::dataset::Split::Test));
    let st = datagen()
        .args(["render", "--out"])
        .arg(d.path().join("e"))
        .args(["--sequences", "2", "--split", "tset"])
        .args(TINY)
        .output()
        .unwrap();
    assert_eq!(st.status.code(), Some(2), "{}", String::from_utf8_lossy(&st.stderr));
    assert!(String::from_utf8_lossy(&st.stderr).contains("--split tset"));
    assert!(!d.path().join("e").join("manifest.json").exists());
}

/// Correlation of the grain (each pixel minus its 3x3 mean, luma) of `a` and `b` over the pixels
/// whose whole 3x3 neighbourhood is object in `mask`.
fn grain_correlation(a: &Frame, b: &Frame, mask: &Frame) -> f64 {
    let (w, h) = a.dims();
    let luma = |f: &Frame, x: usize, y: usize| f.pixel(x, y).iter().sum::<f32>() as f64 / 3.0;
    let grain = |f: &Frame, x: usize, y: usize| {
        let mean = (y - 1..=y + 1)
            .flat_map(|yy| (x - 1..=x + 1).map(move |xx| (xx, yy)))
            .map(|(xx, yy)| luma(f, xx, yy))
            .sum::<f64>()
            / 9.0;
        luma(f, x, y) - mean
    };
    let (mut ab, mut aa, mut bb) = (0.0, 0.0, 0.0);
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            if (y - 1..=y + 1).any(|yy| (x - 1..=x + 1).any(|xx| mask.pixel(xx, yy)[0] < 0.5)) {
                continue;
            }
            let (ga, gb) = (grain(a, x, y), grain(b, x, y));
            ab += ga * gb;
            aa += ga * ga;
            bb += gb * gb;
        }
    }
    ab / (aa * bb).sqrt().max(1e-12)
}

/// `--grain fixed` (SPADE-mini's default) draws the same samples every frame and for both renders,
/// so the grain stays put on the screen; `--grain independent` (SPADE-2's) draws new ones each
/// frame and others for the target. Same plans otherwise; the manifest and the id say which.
#[test]
fn independent_grain_is_new_every_frame_and_apart_from_the_input() {
    let d = tempfile::tempdir().unwrap();
    let (fixed, indep) = (d.path().join("fixed"), d.path().join("indep"));
    render(&fixed, 2, &[]);
    render(&indep, 2, &["--grain", "independent"]);
    let (mf, mi) = (Manifest::load(&fixed).unwrap(), Manifest::load(&indep).unwrap());
    assert!(
        mf.generator["settings"].get("grain").is_none(),
        "fixed grain is absent from the manifest"
    );
    assert_eq!(mi.generator["settings"]["grain"], "independent");
    assert!(
        !mf.dataset_id.ends_with("-grain-indep") && mi.dataset_id.ends_with("-grain-indep"),
        "{} {}",
        mf.dataset_id,
        mi.dataset_id
    );
    // (frames t and t + 1 of the target, the target and the input of t), per dataset.
    let mut corr = [[0.0f64; 2]; 2];
    for (k, (root, m)) in [(&fixed, &mf), (&indep, &mi)].into_iter().enumerate() {
        let mut n = 0;
        for s in &m.sequences {
            let dir = root.join(&s.path);
            let (sp, df, mk) = (
                frames(&dir.join("specular")),
                frames(&dir.join("diffuse")),
                frames(&dir.join("mask")),
            );
            for t in 0..df.len() - 1 {
                corr[k][0] += grain_correlation(&df[t], &df[t + 1], &mk[t]);
                corr[k][1] += grain_correlation(&df[t], &sp[t], &mk[t]);
                n += 1;
            }
        }
        corr[k] = corr[k].map(|c| c / n as f64);
    }
    let plans = |root: &Path, m: &Manifest| -> Vec<serde_json::Value> {
        m.sequences
            .iter()
            .map(|s| spade_core::dataset::SequenceMeta::load(root.join(&s.path)).unwrap().plan["camera"].clone())
            .collect()
    };
    assert_eq!(plans(&fixed, &mf), plans(&indep, &mi), "the grain changes nothing else");
    eprintln!(
        "grain correlation, target t vs t+1 / target vs input: fixed {:?}, independent {:?}",
        corr[0], corr[1]
    );
    assert!(corr[0][0] > 0.5, "fixed: the grain stays on the screen ({:.3})", corr[0][0]);
    assert!(
        corr[1][0] < corr[0][0] - 0.3,
        "independent: new grain every frame ({:.3} vs {:.3})",
        corr[1][0],
        corr[0][0]
    );
    assert!(
        corr[1][1] < corr[0][1] - 0.15,
        "independent: the target's grain apart from the input's ({:.3} vs {:.3})",
        corr[1][1],
        corr[0][1]
    );
}

/// A render that failed (here: recorded as timed out, its folder gone) is tried again on the next
/// run; a rejected plan is not (the same settings give the same plan).
#[test]
fn a_failed_render_is_retried_and_a_rejected_plan_is_not() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("ds");
    render(&out, 3, &[]);
    let path = out.join("manifest.json");
    let mut m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    m["sequences"].as_array_mut().unwrap().retain(|e| e["id"] == "seq_00000");
    m["failures"] = serde_json::json!([
        {"index": 1, "id": "seq_00001", "reason": "Blender timed out after 1800 s"},
        {"index": 2, "id": "seq_00002", "reason": "plan rejected: for this test"}
    ]);
    std::fs::write(&path, serde_json::to_string_pretty(&m).unwrap()).unwrap();
    std::fs::remove_dir_all(out.join("seq_00001")).unwrap();
    std::fs::remove_dir_all(out.join("seq_00002")).unwrap();
    render(&out, 3, &[]);
    let m = Manifest::load(&out).unwrap();
    let ids: Vec<&str> = m.sequences.iter().map(|e| e.id.as_str()).collect();
    assert_eq!(ids, ["seq_00000", "seq_00001"], "the timed-out one rendered again");
    m.check_files(&out).unwrap();
    let failed: Vec<(&str, &str)> = m.failures.iter().map(|f| (f.id.as_str(), f.reason.as_str())).collect();
    assert_eq!(
        failed,
        [("seq_00002", "plan rejected: for this test")],
        "the rejected plan stays rejected, the retried one's record is gone"
    );
    assert!(!out.join("seq_00002").exists());
}

/// Resuming with other settings is refused, naming the settings that differ; nothing is rendered.
#[test]
fn resuming_with_other_settings_names_them() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("ds");
    render(&out, 1, &[]);
    let before = std::fs::read_to_string(out.join("manifest.json")).unwrap();
    let st = datagen()
        .arg("render")
        .arg("--out")
        .arg(&out)
        .args([
            "--sequences",
            "2",
            "--frames",
            "4",
            "--res",
            "32",
            "--samples",
            "8",
            "--seed",
            "11",
            "--flow",
            "-q",
        ])
        .args(["--grain", "independent"])
        .output()
        .unwrap();
    assert!(!st.status.success());
    let err = String::from_utf8_lossy(&st.stderr);
    for what in [
        "manifest.json",
        "other settings",
        "samples (folder: 4, now: 8)",
        "sequences (folder: 1, now: 2)",
        "grain (folder: default, now: \"independent\")",
    ] {
        assert!(err.contains(what), "{what:?} not in: {err}");
    }
    assert_eq!(
        std::fs::read_to_string(out.join("manifest.json")).unwrap(),
        before,
        "the manifest is untouched"
    );
}

/// `--white-glaze 1`: every object a glazed cup or bowl seen from above, white or pale inside and
/// coloured outside. In the matte target (no highlights), an object coloured outside shows both:
/// pixels about as pale as the inside glaze and pixels about as saturated as the outside one.
#[test]
fn white_glaze_renders_cups_pale_inside_and_coloured_outside() {
    let d = tempfile::tempdir().unwrap();
    // A share out of range, and the option on the SPADE-2 preset, are refused before anything is written.
    for (extra, says) in [
        (&["--white-glaze", "1.5"][..], "--white-glaze 1.5: a share of the sequences"),
        (
            &["--preset", "spade-2", "--white-glaze", "0.5"][..],
            "--white-glaze: only with the mini preset",
        ),
    ] {
        let bad = d.path().join("refused");
        let st = datagen().args(["render", "--out"]).arg(&bad).args(extra).output().unwrap();
        let err = String::from_utf8_lossy(&st.stderr);
        assert!(!st.status.success() && err.contains(says), "{extra:?}: {err}");
        assert!(!bad.join("manifest.json").exists());
    }
    let st = datagen()
        .args([
            "render",
            "--sequences",
            "4",
            "--frames",
            "2",
            "--res",
            "48",
            "--samples",
            "8",
            "--seed",
            "11",
        ])
        .args(["--white-glaze", "1", "-q", "--out"])
        .arg(d.path())
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let m = Manifest::load(d.path()).unwrap();
    assert!(m.dataset_id.ends_with("-glaze1"), "{}", m.dataset_id);
    // HSV saturation: (max - min) / max.
    let chroma = |p: &[f32]| {
        let mx = p.iter().cloned().fold(0.0, f32::max);
        if mx < 0.02 {
            0.0
        } else {
            (mx - p.iter().cloned().fold(1.0, f32::min)) / mx
        }
    };
    let mut two_tone = 0;
    for s in &m.sequences {
        let dir = d.path().join(&s.path);
        let meta: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("meta.json")).unwrap()).unwrap();
        let tex = &meta["material"]["params"]["texture"];
        assert_eq!(tex["kind"], "two_tone", "{}", s.id);
        let col = |k: &str| {
            tex[k]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect::<Vec<_>>()
        };
        let (outside, inside) = (col("color_a"), col("color_b"));
        assert!(chroma(&inside) <= 0.08 + 1e-6, "{}: a white or pale inside {inside:?}", s.id);
        if chroma(&outside) < 0.4 {
            continue; // white all over
        }
        let (mut pale, mut coloured, mut n) = (0, 0, 0);
        for (t, mk) in frames(&dir.join("diffuse")).iter().zip(&frames(&dir.join("mask"))) {
            for (p, q) in t.data().chunks(3).zip(mk.data().chunks(3)) {
                if q[0] > 0.5 && p.iter().sum::<f32>() > 0.15 {
                    n += 1;
                    let c = chroma(p);
                    pale += (c < 0.15) as usize;
                    coloured += (c > 0.6 * chroma(&outside)) as usize;
                }
            }
        }
        eprintln!("{}: {pale} pale, {coloured} coloured of {n} lit object pixels", s.id);
        // Seen from above, the inside fills most of the object; the outside shows at its edge.
        assert!(
            pale * 50 >= n && coloured * 200 >= n,
            "{}: {pale} pale and {coloured} coloured of {n}",
            s.id
        );
        two_tone += 1;
    }
    assert!(two_tone >= 2, "{two_tone} of 4 objects coloured outside");
}
