//! The spade-infer command line as a user meets it: exit codes, messages, nothing lost.

use std::path::Path;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_spade-infer"))
}

fn make_clip(p: &Path, frames: u32) {
    make_clip_sized(p, "64x48", frames);
}

/// An H.264 test-pattern clip of `size` (WxH) and `frames` frames at 25 fps.
fn make_clip_sized(p: &Path, size: &str, frames: u32) {
    let out = Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-nostdin", "-f", "lavfi", "-i"])
        .arg(format!("testsrc=size={size}:rate=25"))
        .arg("-frames:v")
        .arg(frames.to_string())
        .args(["-c:v", "libx264", "-pix_fmt", "yuv420p"])
        .arg(p)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

/// The names in a folder, as strings.
fn names_in(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect()
}

/// Wait (at most `secs`) until a run's hidden temporary output (`.NAME.part-PID.EXT`) is in `dir`.
fn wait_for_temporary(dir: &Path, secs: u64) {
    let t0 = std::time::Instant::now();
    while !names_in(dir).iter().any(|n| n.contains(".part")) {
        assert!(
            t0.elapsed().as_secs() < secs,
            "no temporary output in {} after {secs} s",
            dir.display()
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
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
fn temporal_runs_the_embedded_aligned_model_or_says_plainly_there_is_none() {
    let d = tempfile::tempdir().unwrap();
    let clip = d.path().join("clip.mp4");
    make_clip(&clip, 3);
    let out = bin().arg(&clip).arg("--temporal").arg("--json").output().unwrap();
    let produced = d.path().join("clip_diffuse.mp4");
    if spade_infer::onnx_method::embedded::ALIGNED.is_some() {
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["frames"], 3);
        // The shipped temporal model is the aligned one, on the embedded frame model.
        let method = v["method"].as_str().unwrap();
        assert!(method.starts_with("aligned@") && method.contains("+frame@"), "{method}");
        assert_eq!(spade_core::video::probe(&produced).unwrap().frames, Some(3));
    } else {
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("no trained aligned model"), "{err}");
        assert!(!produced.exists());
    }
    // The unaligned LSTM model stays for the ablation: --method temporal.
    let lstm = d.path().join("lstm.mp4");
    let out = bin()
        .arg(&clip)
        .args(["--method", "temporal", "--json", "-o"])
        .arg(&lstm)
        .output()
        .unwrap();
    if spade_infer::onnx_method::embedded::TEMPORAL.is_some() {
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert!(v["method"].as_str().unwrap().starts_with("temporal@"));
    }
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
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("nope.mp4"), "{err}");
    // What is wrong, said once (the error's cause is not printed again after its own message).
    assert_eq!(err.matches("no such file or folder").count(), 1, "{err}");
    let txt = d.path().join("text.mov");
    std::fs::write(&txt, "hello").unwrap();
    let out = bin().arg(&txt).args(["--method", "identity"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("text.mov") && err.contains("not a video"), "{err}");
    let names: Vec<_> = std::fs::read_dir(d.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names.len(), 1, "nothing written: {names:?}");
}

/// `frames` written into the folder `dir` (made if missing) as 8-bit PNGs 0001.png, 0002.png ...
fn write_frames(dir: &Path, frames: impl IntoIterator<Item = spade_core::Frame>) {
    std::fs::create_dir_all(dir).unwrap();
    for (i, f) in frames.into_iter().enumerate() {
        spade_core::image_io::write_png(dir.join(format!("{:04}.png", i + 1)), &f, spade_core::image_io::PngDepth::Eight).unwrap();
    }
}

/// A folder `dir/frames` of `n` PNG frames (0001.png ...) of one flat colour, [0.1, 0.5, 0.9].
fn flat_frames(dir: &Path, n: usize, (w, h): (usize, usize)) -> std::path::PathBuf {
    let frames = dir.join("frames");
    write_frames(&frames, (0..n).map(|_| spade_core::Frame::filled(w, h, [0.1, 0.5, 0.9])));
    frames
}

#[test]
fn a_frame_folder_goes_to_a_frame_folder() {
    let d = tempfile::tempdir().unwrap();
    let frames = flat_frames(d.path(), 3, (8, 6));
    let out = bin().arg(&frames).args(["--method", "identity", "-q"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let f = spade_core::folder::ImageFolder::open(d.path().join("frames_diffuse")).unwrap();
    assert_eq!(f.len(), 3);
    assert_eq!(
        f.read(0).unwrap().to_rgb8(),
        spade_core::Frame::filled(8, 6, [0.1, 0.5, 0.9]).to_rgb8()
    );
}

/// `--gate-depth` leaves glints smaller than it to the frame model: on five still frames with a
/// white glint 1 px wide (5 deep on the aligned model's widened glare mask) and one 9 px wide,
/// the shipped gate opens on every frame; at depth 7 only where the wide glint is; with no
/// aligned method the flag is refused.
#[test]
fn gate_depth_leaves_small_glints_to_the_frame_model() {
    if spade_infer::onnx_method::embedded::ALIGNED.is_none() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let frames = d.path().join("frames");
    write_frames(
        &frames,
        (1..=5).map(|i| {
            let mut f = spade_core::Frame::filled(64, 48, [0.55, 0.2, 0.15]);
            f.set_pixel(20, 24, [1.0, 1.0, 1.0]);
            if i >= 4 {
                for y in 20..29 {
                    for x in 40..49 {
                        f.set_pixel(x, y, [1.0, 1.0, 1.0]);
                    }
                }
            }
            f
        }),
    );
    let counts = |depth: Option<&str>| {
        let mut cmd = bin();
        cmd.arg(&frames)
            .args(["--temporal", "--json", "--force", "-o"])
            .arg(d.path().join("out"));
        if let Some(p) = depth {
            cmd.args(["--gate-depth", p]);
        }
        let out = cmd.output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        (v["frames_fused"].as_u64().unwrap(), v["frames_gate_shut"].as_u64().unwrap())
    };
    assert_eq!(counts(None), (5, 0), "the shipped gate opens on a 1 px glint");
    assert_eq!(counts(Some("7")), (2, 3), "depth 7: only the frames with the 9 px glint");
    let out = bin().arg(&frames).args(["--gate-depth", "7", "-q"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--gate-depth") && err.contains("no gate"), "{err}");
}

/// `--temporal` on one picture runs, and says it has no neighbours to take the glare from; on a
/// folder of frames it says nothing of the kind.
#[test]
fn temporal_on_one_frame_says_it_has_no_neighbours() {
    if spade_infer::onnx_method::embedded::ALIGNED.is_none() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let frames = flat_frames(d.path(), 3, (16, 12));
    let one = frames.join("0001.png");
    let out = bin()
        .arg(&one)
        .arg("--temporal")
        .arg("-o")
        .arg(d.path().join("one.png"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("is one frame: --temporal has no neighbouring frames"), "{err}");
    assert!(d.path().join("one.png").exists());
    let out = bin().arg(&frames).arg("--temporal").output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(!err.contains("one frame"), "{err}");
    // -q: no note.
    let out = bin()
        .arg(&one)
        .args(["--temporal", "-q", "--force"])
        .arg("-o")
        .arg(d.path().join("one.png"))
        .output()
        .unwrap();
    assert!(
        out.status.success() && out.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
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
    // The libraries it needs and the paths it searches, not the section's addresses (a table at
    // 0x46c10 would read as c10).
    let linked: Vec<&str> = dynamic
        .lines()
        .filter(|l| l.contains("(NEEDED)") || l.contains("(RUNPATH)") || l.contains("(RPATH)"))
        .collect();
    assert!(
        linked.iter().any(|l| l.contains("libc.so")),
        "readelf printed the dynamic section: {dynamic}"
    );
    for l in &linked {
        assert!(!l.contains("torch") && !l.contains("libc10"), "{l}");
        // ONNX Runtime is loaded at run time, not linked.
        assert!(!l.contains("onnxruntime"), "{l}");
    }
}

fn frame_folder(dir: &Path, n: usize, w: usize, h: usize) {
    write_frames(
        dir,
        (0..n).map(|i| {
            let mut f = spade_core::Frame::new(w, h);
            for (k, v) in f.data_mut().iter_mut().enumerate() {
                *v = ((k * 31 + i * 17) % 256) as f32 / 255.0;
            }
            f
        }),
    );
}

fn folder_frames(dir: &Path) -> Vec<Vec<u8>> {
    let f = spade_core::folder::ImageFolder::open(dir).unwrap();
    f.frames().map(|x| x.unwrap().to_rgb8()).collect()
}

#[test]
fn identity_through_a_lossless_path_returns_the_input_exactly() {
    let d = tempfile::tempdir().unwrap();
    frame_folder(&d.path().join("in"), 5, 30, 22);
    let out = bin()
        .arg(d.path().join("in"))
        .arg("-o")
        .arg(d.path().join("out"))
        .args(["--method", "identity", "-q"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(folder_frames(&d.path().join("out")) == folder_frames(&d.path().join("in")));
}

#[test]
fn onnx_models_run_padded_tiled_and_windowed_without_changing_a_pass_through() {
    let d = tempfile::tempdir().unwrap();
    let input = d.path().join("in");
    frame_folder(&input, 11, 37, 26); // not a multiple of the stride: padded and cropped back
    let want = folder_frames(&input);
    let frame_model = d.path().join("frame.onnx");
    let temporal_model = d.path().join("temporal.onnx");
    std::fs::write(&frame_model, spade_onnx::passthrough_model(false, "specular")).unwrap();
    std::fs::write(&temporal_model, spade_onnx::passthrough_model(true, "specular")).unwrap();
    let cases: Vec<(&str, Vec<&str>, &Path)> = vec![
        ("frame", vec!["--method", "frame"], &frame_model),
        ("frame_tiled", vec!["--method", "frame", "--tile", "16"], &frame_model),
        (
            "t_one_window",
            vec!["--method", "temporal", "--window", "16", "--overlap", "0"],
            &temporal_model,
        ),
        (
            "t_many_windows",
            vec!["--method", "temporal", "--window", "4", "--overlap", "2"],
            &temporal_model,
        ),
        (
            "t_tiled",
            vec!["--method", "temporal", "--window", "5", "--overlap", "1", "--tile", "16"],
            &temporal_model,
        ),
    ];
    for (name, args, model) in cases {
        let o = d.path().join(name);
        let out = bin()
            .arg(&input)
            .arg("-o")
            .arg(&o)
            .args(&args)
            .arg("--model")
            .arg(model)
            .arg("--json")
            .output()
            .unwrap();
        assert!(out.status.success(), "{name}: {}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["frames"], 11, "{name}");
        assert!(folder_frames(&o) == want, "{name}: output differs from the pass-through input");
    }
    // The highlight maps come out too.
    let m = d.path().join("mask");
    let out = bin()
        .arg(&input)
        .arg("-o")
        .arg(d.path().join("x"))
        .arg("--mask-out")
        .arg(&m)
        .args(["--method", "frame", "-q", "--model"])
        .arg(&frame_model)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(folder_frames(&m).len(), 11);
}

#[test]
fn video_keeps_frame_count_size_and_fps() {
    let d = tempfile::tempdir().unwrap();
    let clip = d.path().join("c.mp4");
    make_clip(&clip, 9);
    let out = bin()
        .arg(&clip)
        .args(["--method", "yang2010", "-q"])
        .arg("--side-by-side")
        .arg(d.path().join("sbs.mp4"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let a = spade_core::video::probe(&clip).unwrap();
    let b = spade_core::video::probe(d.path().join("c_diffuse.mp4")).unwrap();
    assert_eq!((b.width, b.height, b.fps, b.frames), (a.width, a.height, a.fps, a.frames));
    let s = spade_core::video::probe(d.path().join("sbs.mp4")).unwrap();
    assert_eq!((s.width, s.frames), (2 * a.width, a.frames));
}

#[test]
fn the_encoder_preset_changes_the_encoding_not_the_frames_count() {
    // x264's presets reach ffmpeg: ultrafast and veryslow give different files of the same frames.
    let d = tempfile::tempdir().unwrap();
    let clip = d.path().join("c.mp4");
    make_clip(&clip, 6);
    let mut sizes = Vec::new();
    for preset in ["ultrafast", "veryslow"] {
        let out_path = d.path().join(format!("{preset}.mp4"));
        let out = bin()
            .arg(&clip)
            .args(["--method", "identity", "-q", "--encoder-preset", preset, "-o"])
            .arg(&out_path)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert_eq!(spade_core::video::probe(&out_path).unwrap().frames, Some(6));
        sizes.push(std::fs::metadata(&out_path).unwrap().len());
    }
    assert_ne!(sizes[0], sizes[1], "the preset made no difference: {sizes:?}");
}

fn assert_fails_cleanly(args: &[&std::ffi::OsStr], dir: &Path, needles: &[&str]) {
    let before: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    let out = bin().args(args).output().unwrap();
    assert_eq!(out.status.code(), Some(2), "{args:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    for n in needles {
        assert!(err.contains(n), "{args:?}: `{n}` not in: {err}");
    }
    let after: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(before, after, "{args:?}: files appeared");
}

#[test]
fn bad_models_bad_options_and_huge_frames_are_clear_errors_that_write_nothing() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    frame_folder(&p.join("in"), 2, 16, 16);
    std::fs::write(p.join("garbage.onnx"), b"not a model").unwrap();
    std::fs::write(p.join("wrong.onnx"), spade_onnx::passthrough_model(false, "x")).unwrap();
    std::fs::write(p.join("temporal.onnx"), spade_onnx::passthrough_model(true, "specular")).unwrap();
    let os = |s: &str| std::ffi::OsString::from(s);
    let inp = p.join("in").into_os_string();
    let path = |n: &str| p.join(n).into_os_string();
    assert_fails_cleanly(
        &[&inp, &os("--model"), &path("garbage.onnx")],
        p,
        &["garbage.onnx", "not a usable ONNX model"],
    );
    assert_fails_cleanly(
        &[&inp, &os("--model"), &path("wrong.onnx")],
        p,
        &["wrong.onnx", "expected input `specular`"],
    );
    assert_fails_cleanly(
        &[&inp, &os("--model"), &path("temporal.onnx")],
        p,
        &["temporal model but --method frame"],
    );
    assert_fails_cleanly(
        &[
            &inp,
            &os("--method"),
            &os("temporal"),
            &os("--window"),
            &os("4"),
            &os("--overlap"),
            &os("3"),
        ],
        p,
        &["more than half"],
    );
    assert_fails_cleanly(
        &[&inp, &os("--method"), &os("identity"), &os("--mask-out"), &path("m")],
        p,
        &["makes no highlight map"],
    );
    assert_fails_cleanly(
        &[&inp, &os("-o"), &path("no/such/dir/out.mp4"), &os("--method"), &os("identity")],
        p,
        &["does not exist"],
    );
    assert_fails_cleanly(
        &[&inp, &os("--backend"), &os("ort"), &os("--precision"), &os("bf16")],
        p,
        &["--precision bf16 needs --backend openvino"],
    );
    assert_fails_cleanly(
        &[&inp, &os("--backend"), &os("tensorrt")],
        p,
        &["--backend tensorrt: expected auto, ort or openvino"],
    );
    assert_fails_cleanly(
        &[&inp, &os("--backend"), &os("openvino"), &os("--precision"), &os("fp8")],
        p,
        &["--precision fp8"],
    );
    assert_fails_cleanly(
        &[&inp, &os("--encoder-preset"), &os("warp9")],
        p,
        &["--encoder-preset", "warp9", "veryfast"],
    );
    // A 4K frame at full resolution, every tile (--scale 1 --dense) and no --tile: one pass of
    // the model would not fit. (By default it runs at working resolution: no flag needed.)
    if spade_infer::onnx_method::embedded::FRAME.is_some() {
        let big = p.join("big.png");
        spade_core::image_io::write_png(&big, &spade_core::Frame::new(3840, 2160), spade_core::image_io::PngDepth::Eight).unwrap();
        assert_fails_cleanly(
            &[big.as_os_str(), &os("--scale"), &os("1"), &os("--dense")],
            p,
            &["3840x2160", "--tile"],
        );
        std::fs::remove_file(&big).unwrap();
    }
}

#[test]
fn ctrl_c_leaves_nothing_under_the_final_name() {
    let d = tempfile::tempdir().unwrap();
    let clip = d.path().join("long.mp4");
    make_clip_sized(&clip, "320x240", 600);
    // SIGINT and (issue 20, case 5) SIGTERM, which left `.NAME.part-PID.mp4` behind.
    for signal in ["-INT", "-TERM"] {
        let mut child = bin().arg(&clip).args(["--method", "yang2010", "-q"]).spawn().unwrap();
        // Wait until the run is under way (its temporary output exists), then signal it.
        wait_for_temporary(d.path(), 30);
        std::thread::sleep(std::time::Duration::from_millis(300));
        Command::new("kill").args([signal, &child.id().to_string()]).status().unwrap();
        let status = child.wait().unwrap();
        assert_eq!(status.code(), Some(130), "{signal}");
        let names = names_in(d.path());
        assert_eq!(names, vec!["long.mp4".to_string()], "{signal}: only the input remains");
    }
}

/// Ctrl-C in a terminal signals the whole foreground process group: spade-infer and its ffmpeg
/// decoder and encoder alike. The children run in a group of their own, so the run still stops in
/// order ("interrupted", 130, nothing left) instead of failing on a dead encoder's broken pipe; a
/// second Ctrl-C, which stops at once, ends them too.
#[test]
fn ctrl_c_to_the_terminal_group_stops_in_order_and_a_second_one_ends_ffmpeg() {
    use std::os::unix::process::CommandExt;
    let d = tempfile::tempdir().unwrap();
    let clip = d.path().join("long.mp4");
    make_clip_sized(&clip, "320x240", 600);
    // The aligned model's calls take a window of frames at a time, so the signal lands inside a
    // call and the frames after it meet an encoder the signal reached too (where that was seen).
    let method = if spade_infer::onnx_method::embedded::ALIGNED.is_some() {
        "aligned"
    } else {
        "yang2010"
    };
    // Generous waits: under a load average near 5 (an evaluation and a render beside the test
    // build) the run took over 30 s to write its first output; the waits only bound a broken run.
    const PATIENCE_S: u64 = 120;
    for twice in [false, true] {
        let mut child = bin()
            .arg(&clip)
            .args(["--method", method])
            .process_group(0)
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        wait_for_temporary(d.path(), PATIENCE_S);
        std::thread::sleep(std::time::Duration::from_millis(300));
        // The ffmpeg processes this run started, to check that none outlives it.
        let ffmpegs: Vec<String> = String::from_utf8(
            Command::new("pgrep")
                .args(["-P", &child.id().to_string(), "ffmpeg"])
                .output()
                .unwrap()
                .stdout,
        )
        .unwrap()
        .split_whitespace()
        .map(str::to_string)
        .collect();
        assert!(!ffmpegs.is_empty(), "no ffmpeg child found");
        // Its stderr read on a thread, line by line, so the second signal can follow the first's
        // answer at once (while the run still waits for the model call under way).
        let (tx, rx) = std::sync::mpsc::channel::<String>();
        let stderr = child.stderr.take().unwrap();
        let reader = std::thread::spawn(move || {
            use std::io::BufRead;
            let mut all = String::new();
            for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
                let _ = tx.send(line.clone());
                all.push_str(&line);
                all.push('\n');
            }
            all
        });
        let group = -(child.id() as libc::pid_t);
        // SAFETY: kill(2) on the process group this test started.
        assert_eq!(unsafe { libc::kill(group, libc::SIGINT) }, 0);
        if twice {
            let t0 = std::time::Instant::now();
            while !rx
                .recv_timeout(std::time::Duration::from_secs(PATIENCE_S))
                .unwrap()
                .contains("stopping after")
            {
                assert!(t0.elapsed().as_secs() < PATIENCE_S);
            }
            // SAFETY: as above.
            unsafe { libc::kill(group, libc::SIGINT) };
        }
        let status = child.wait().unwrap();
        let err = reader.join().unwrap();
        assert_eq!(status.code(), Some(130), "twice {twice}: {err}");
        assert!(err.contains("no output written"), "twice {twice}: {err}");
        // The second signal lands while the first waits for the model call: the hard stop.
        if method == "aligned" {
            assert_eq!(err.contains("interrupted again"), twice, "{err}");
        }
        assert!(!err.contains("error"), "twice {twice}: {err}");
        let t0 = std::time::Instant::now();
        while ffmpegs.iter().any(|p| Path::new("/proc").join(p).exists()) {
            assert!(t0.elapsed().as_secs() < 5, "twice {twice}: ffmpeg {ffmpegs:?} still running");
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        assert_eq!(
            names_in(d.path()),
            vec!["long.mp4".to_string()],
            "twice {twice}: only the input remains"
        );
    }
}

#[test]
fn an_interrupt_in_tile_mode_stops_between_tiles() {
    // Issue 20, case 5: with --tile on a large frame SIGINT waited for every tile of the frame.
    // One 1536x1536 frame in 128-pixel tiles is well over a hundred model calls; the run must stop
    // at the next tile (exit 130), not finish the frame (exit 0). At full resolution (--scale 1):
    // the working resolution would make it one tile.
    if spade_infer::onnx_method::embedded::FRAME.is_none() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let img = d.path().join("big.png");
    let mut f = spade_core::Frame::new(1536, 1536);
    for (i, v) in f.data_mut().iter_mut().enumerate() {
        *v = ((i * 7919) % 1000) as f32 / 999.0;
    }
    spade_core::image_io::write_png(&img, &f, spade_core::image_io::PngDepth::Eight).unwrap();
    let mut child = bin()
        .arg(&img)
        .args(["--method", "frame", "--scale", "1", "--tile", "128", "--threads", "1", "-q"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "the run finished instead of stopping at the next tile");
    let names = names_in(d.path());
    assert_eq!(names, vec!["big.png".to_string()]);
}

#[test]
fn a_second_interrupt_stops_at_once_during_a_model_call_and_leaves_nothing() {
    // The first Ctrl-C waits for the model call under way (an OpenVINO compile can take minutes);
    // the second stops at once, removes the unfinished output's temporary and exits 130. A
    // 1024x512 clip in 512-pixel tiles at full resolution: each tile a call of about a second on
    // one thread, so the second signal (50 ms after the first) lands inside one; a run where the
    // first signal happened to land at a call's end (it stops on its own) is tried again.
    if spade_infer::onnx_method::embedded::FRAME.is_none() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let clip = d.path().join("big.mp4");
    make_clip_sized(&clip, "1024x512", 30);
    let mut stopped_at_once = false;
    for _ in 0..3 {
        let child = bin()
            .arg(&clip)
            .args([
                "--method",
                "frame",
                "--scale",
                "1",
                "--tile",
                "512",
                "--threads",
                "1",
                "--backend",
                "ort",
            ])
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // Under way: its temporary output exists.
        wait_for_temporary(d.path(), 60);
        std::thread::sleep(std::time::Duration::from_millis(300));
        let pid = child.id().to_string();
        Command::new("kill").args(["-INT", &pid]).status().unwrap();
        std::thread::sleep(std::time::Duration::from_millis(50));
        let _ = Command::new("kill").args(["-INT", &pid]).status();
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(130), "{err}");
        // The encoder the run started may still be closing the temporary it was writing.
        std::thread::sleep(std::time::Duration::from_millis(500));
        let names = names_in(d.path());
        assert_eq!(names, vec!["big.mp4".to_string()], "{err}");
        assert!(
            err.contains("interrupt again to stop now"),
            "the first signal is not acknowledged: {err}"
        );
        if err.contains("interrupted again: stopped now (1 unfinished output(s) removed)") {
            stopped_at_once = true;
            break;
        }
        eprintln!("this run stopped on the first signal: {err}");
    }
    assert!(stopped_at_once, "no run stopped at the second signal");
}

#[test]
fn openvino_runs_the_embedded_frame_model_end_to_end_close_to_onnx_runtime() {
    if spade_infer::onnx_method::embedded::FRAME.is_none() {
        eprintln!("no embedded frame model in this build");
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    frame_folder(&p.join("in"), 3, 40, 24);
    let run = |out: &str, extra: &[&str]| {
        let o = bin()
            .arg(p.join("in"))
            .arg("-o")
            .arg(p.join(out))
            .args(["--json", "--threads", "1"])
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["frames"], 3);
        (v["backend"].as_str().unwrap().to_string(), folder_frames(&p.join(out)))
    };
    let (b0, ort) = run("ort", &["--backend", "ort"]);
    let (b1, f32) = run("ov32", &["--backend", "openvino", "--precision", "f32"]);
    // The default is the automatic choice: OpenVINO (it loads here), in bf16 where the CPU has
    // bf16 units, else f32.
    let (auto, _) = run("auto", &[]);
    let want = if spade_infer::model::cpu_bf16().is_some() {
        "openvino-bf16"
    } else {
        "openvino-f32"
    };
    assert_eq!(auto, want);
    let (b2, bf16) = run("ovbf", &["--backend", "openvino", "--precision", "bf16"]);
    assert_eq!((b0.as_str(), b1.as_str(), b2.as_str()), ("ort", "openvino-f32", "openvino-bf16"));
    for (name, got, levels) in [("f32", &f32, 1), ("bf16", &bf16, 4)] {
        for (a, b) in got.iter().zip(&ort) {
            let worst = a.iter().zip(b).map(|(x, y)| x.abs_diff(*y)).max().unwrap();
            assert!(worst <= levels, "{name}: 8-bit output {worst} levels from ONNX Runtime's");
        }
    }
}

#[cfg(unix)]
#[test]
fn a_path_that_is_not_utf8_runs_with_json_and_keeps_its_name() {
    // Issue 20, case 3: this panicked after writing the output (exit 101) with --json, and
    // without it the default output name was mangled (U+FFFD).
    use std::os::unix::ffi::OsStrExt;
    let d = tempfile::tempdir().unwrap();
    let clip = d.path().join(std::ffi::OsStr::from_bytes(b"caf\xe9.mp4"));
    make_clip(&clip, 4);
    for json in [true, false] {
        let mut c = bin();
        c.arg(&clip).args(["--method", "identity", "--force", "-q"]);
        if json {
            c.arg("--json");
        }
        let out = c.output().unwrap();
        assert!(out.status.success(), "json {json}: {}", String::from_utf8_lossy(&out.stderr));
        let produced = d.path().join(std::ffi::OsStr::from_bytes(b"caf\xe9_diffuse.mp4"));
        assert_eq!(spade_core::video::probe(&produced).unwrap().frames, Some(4), "json {json}");
        if json {
            let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
            assert_eq!(v["frames"], 4);
        }
    }
    let names: Vec<_> = std::fs::read_dir(d.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names.len(), 2, "nothing mangled or left behind: {names:?}");
}

fn make_frames(dir: &Path, n: usize) {
    write_frames(dir, (0..n).map(|_| spade_core::Frame::filled(16, 12, [0.2, 0.5, 0.9])));
}

fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = walk(dir)
        .into_iter()
        .map(|p| p.strip_prefix(dir).unwrap().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        }
        out.push(p);
    }
    out
}

#[test]
fn force_never_reaches_the_input_nor_a_folder_spade_did_not_write() {
    // Issue 20, case 1: `spade-infer DIR/frames -o DIR --force` replaced DIR, input and all.
    let d = tempfile::tempdir().unwrap();
    let dir = d.path().join("project");
    make_frames(&dir.join("frames"), 3);
    make_clip(&dir.join("clip.mp4"), 3);
    std::fs::write(dir.join("notes.txt"), b"unrelated").unwrap();
    let before = listing(&dir);
    for input in [dir.join("frames"), dir.join("clip.mp4")] {
        let out = bin()
            .arg(&input)
            .arg("-o")
            .arg(&dir)
            .args(["--method", "identity", "--force"])
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("holds the input") && err.contains("project"), "{err}");
        assert_eq!(listing(&dir), before, "the input's folder changed");
    }
    // A folder the user made (not holding the input) is not replaced by --force either.
    let other = d.path().join("photos");
    std::fs::create_dir(&other).unwrap();
    std::fs::write(other.join("keep.jpg"), b"mine").unwrap();
    let out = bin()
        .arg(dir.join("frames"))
        .arg("-o")
        .arg(&other)
        .args(["--method", "identity", "--force"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("spade did not write"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(std::fs::read(other.join("keep.jpg")).unwrap(), b"mine");
    // spade-infer's own output folder is replaced by --force.
    let own = d.path().join("diffuse");
    for _ in 0..2 {
        let out = bin()
            .arg(dir.join("frames"))
            .arg("-o")
            .arg(&own)
            .args(["--method", "identity", "--force", "-q"])
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    assert_eq!(listing(&own), [".spade-output", "0001.png", "0002.png", "0003.png"]);
    assert_eq!(spade_core::folder::ImageFolder::open(&own).unwrap().len(), 3);
    assert_eq!(listing(&dir), before);
}

#[test]
fn an_output_that_appears_during_the_run_is_kept_and_so_is_this_runs() {
    // Issue 20, case 6: a second run to the same output (no --force) silently replaced the first's.
    let d = tempfile::tempdir().unwrap();
    let clip = d.path().join("clip.mp4");
    make_clip_sized(&clip, "320x240", 250);
    let dst = d.path().join("out.mp4");
    let child = bin()
        .arg(&clip)
        .arg("-o")
        .arg(&dst)
        .args(["--method", "identity", "-q"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Once its temporary exists, the run is past its checks: another "run" finishes first.
    let pid = child.id();
    let part = d.path().join(format!(".out.part-{pid}.mp4"));
    let t0 = std::time::Instant::now();
    while !part.exists() {
        assert!(t0.elapsed().as_secs() < 60, "no temporary appeared");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    std::fs::write(&dst, b"the other run's output").unwrap();
    let res = child.wait_with_output().unwrap();
    assert_eq!(res.status.code(), Some(2));
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(err.contains("appeared while this run was writing"), "{err}");
    assert_eq!(std::fs::read(&dst).unwrap(), b"the other run's output");
    let kept = d.path().join(format!("out.spade-{pid}.mp4"));
    assert!(err.contains(&*kept.to_string_lossy()), "{err}");
    assert_eq!(spade_core::video::probe(&kept).unwrap().frames, Some(250));
}

#[test]
fn unsupported_output_formats_are_refused_before_any_work_naming_what_is_supported() {
    // Issue 20, case 7: `-o out.xyz` silently wrote a folder of PNGs, `.webm` failed after
    // decoding, `.jpg` was refused only after the model had run.
    let d = tempfile::tempdir().unwrap();
    let clip = d.path().join("clip.mp4");
    make_clip(&clip, 3);
    for (name, want) in [
        ("out.xyz", "unknown output format `.xyz`"),
        ("out.webm", "WebM"),
        ("out.jpg", "JPEG"),
    ] {
        let out = bin()
            .arg(&clip)
            .arg("-o")
            .arg(d.path().join(name))
            .args(["--method", "frame"])
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{name}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(name) && err.contains(want) && err.contains(".mp4, .mkv, .mov"),
            "{name}: {err}"
        );
        // The mask output is checked as well.
        let out = bin()
            .arg(&clip)
            .arg("--mask-out")
            .arg(d.path().join(name))
            .args(["--method", "frame", "-o"])
            .arg(d.path().join("ok.mp4"))
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "--mask-out {name}");
    }
    let mut names: Vec<_> = std::fs::read_dir(d.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    names.sort();
    assert_eq!(names, ["clip.mp4"], "nothing written");
    // An odd size into H.264 is padded, and the run says so.
    let odd = d.path().join("odd.mp4");
    let st = Command::new("ffmpeg")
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
            "2",
        ])
        .args(["-vf", "crop=63:47", "-c:v", "libx264rgb"])
        .arg(&odd)
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let out = bin().arg(&odd).args(["--method", "identity"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("63x47 has an odd side") && err.contains("64x48"), "{err}");
}

#[test]
fn sixteen_bit_and_alpha_are_kept_where_the_output_can_hold_them_and_named_where_not() {
    // Issue 20, case 7: 16-bit PNG input came out 8-bit and RGBA lost its alpha, without a word.
    let d = tempfile::tempdir().unwrap();
    let frames = d.path().join("frames");
    std::fs::create_dir(&frames).unwrap();
    for i in 1..=2u16 {
        // 16-bit RGBA with a gradient alpha and values that 8 bits cannot hold.
        let img = image::ImageBuffer::<image::Rgba<u16>, _>::from_fn(16, 8, |x, y| {
            image::Rgba([1000 * i + 3, 40000 + x as u16, 257 * y as u16 + 1, 4096 * x as u16])
        });
        img.save(frames.join(format!("{i:04}.png"))).unwrap();
    }
    let out = d.path().join("out");
    let r = bin()
        .arg(&frames)
        .arg("-o")
        .arg(&out)
        .args(["--method", "identity"])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    for i in 1..=2u16 {
        let a = image::open(frames.join(format!("{i:04}.png"))).unwrap();
        let b = image::open(out.join(format!("{i:04}.png"))).unwrap();
        assert_eq!(b.color(), image::ColorType::Rgba16, "frame {i}");
        // Identity through the f32 path: alpha exactly, RGB within a 16-bit step.
        let (a, b) = (a.to_rgba16(), b.to_rgba16());
        for (p, q) in a.pixels().zip(b.pixels()) {
            assert_eq!(p.0[3], q.0[3]);
            for c in 0..3 {
                assert!((p.0[c] as i32 - q.0[c] as i32).abs() <= 1, "{p:?} {q:?}");
            }
        }
    }
    // Into a video: both reductions are said.
    let r = bin()
        .arg(&frames)
        .arg("-o")
        .arg(d.path().join("v.mp4"))
        .args(["--method", "identity"])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("16-bit samples") && err.contains("alpha channel") && err.contains("dropped"),
        "{err}"
    );
}

/// Wait (up to 20 s) until no process's command line names a path under `dir`.
fn wait_for_children_of(dir: &std::path::Path) {
    let needle = dir.to_string_lossy().into_owned();
    let busy = || {
        std::fs::read_dir("/proc").into_iter().flatten().flatten().any(|e| {
            std::fs::read(e.path().join("cmdline"))
                .map(|c| String::from_utf8_lossy(&c).contains(&needle))
                .unwrap_or(false)
        })
    };
    let t0 = std::time::Instant::now();
    while busy() && t0.elapsed() < std::time::Duration::from_secs(20) {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

#[test]
fn killed_at_any_point_nothing_under_the_final_name_and_the_next_run_works() {
    // SIGKILL, which no handler sees, at several moments: never a partial file under the final
    // name, the input untouched; the next run (no --force) succeeds and clears the dead run's
    // hidden temporary.
    let d = tempfile::tempdir().unwrap();
    let clip = d.path().join("clip.mp4");
    make_clip(&clip, 60);
    let input = std::fs::read(&clip).unwrap();
    let dst = d.path().join("out.mp4");
    for delay_ms in [0u64, 50, 150, 400] {
        let mut child = bin()
            .arg(&clip)
            .arg("-o")
            .arg(&dst)
            .args(["--method", "yang2010", "-q"])
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(delay_ms));
        let _ = child.kill();
        let status = child.wait().unwrap();
        if status.success() {
            // Finished before the kill: a whole file.
            assert_eq!(spade_core::video::probe(&dst).unwrap().frames, Some(60));
            std::fs::remove_file(&dst).unwrap();
            continue;
        }
        assert!(!dst.exists(), "kill at {delay_ms} ms left a file under the final name");
        assert_eq!(std::fs::read(&clip).unwrap(), input);
        // SIGKILL does not reach the killed run's ffmpeg encoder: it finishes on its own (its
        // +faststart pass can write the hidden temporary again after the next run cleared it).
        // Wait for it, as a user's next run would usually find it long gone.
        wait_for_children_of(d.path());
        let out = bin()
            .arg(&clip)
            .arg("-o")
            .arg(&dst)
            .args(["--method", "identity", "-q"])
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert_eq!(spade_core::video::probe(&dst).unwrap().frames, Some(60));
        let mut names: Vec<_> = std::fs::read_dir(d.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(names, ["clip.mp4", "out.mp4"], "kill at {delay_ms} ms");
        std::fs::remove_file(&dst).unwrap();
    }
}

/// The shipped frame model on a white glint over a flat red surface (a Gaussian of sigma 3 px,
/// peak 3 before clipping, on a 256x256 image): it takes a white amount of light off and leaves
/// a pale pink; by default the glint then takes the red's proportions at the brightness the model
/// gave it, and `--no-recolour` gives the model's output as it is. Outside the glint both are the
/// input's own pixels.
#[test]
fn a_glint_on_a_red_surface_takes_the_surface_colour_unless_told_not_to() {
    if spade_infer::onnx_method::embedded::FRAME.is_none() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let img = d.path().join("red.png");
    let red = [0.58f32, 0.14, 0.05];
    let mut f = spade_core::Frame::filled(256, 256, red);
    for y in 0..256 {
        for x in 0..256 {
            let g = 3.0 * (-(((x as f32 - 128.0).powi(2) + (y as f32 - 128.0).powi(2)) / 18.0)).exp();
            f.set_pixel(x, y, red.map(|c| (c + g).min(1.0)));
        }
    }
    spade_core::image_io::write_png(&img, &f, spade_core::image_io::PngDepth::Eight).unwrap();
    let input = spade_core::image_io::read_image(&img).unwrap();
    let run = |extra: &[&str], name: &str| {
        let o = d.path().join(name);
        let out = bin()
            .arg(&img)
            .arg("-o")
            .arg(&o)
            .args(extra)
            .args(["--threads", "1", "-q"])
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        spade_core::image_io::read_image(&o).unwrap()
    };
    let (plain, coloured) = (run(&["--no-recolour"], "plain.png"), run(&[], "coloured.png"));
    // The centre's 5x5 mean: green over red.
    let ratio = |f: &spade_core::Frame| {
        let (mut r, mut g) = (0.0, 0.0);
        for y in 126..131 {
            for x in 126..131 {
                let p = f.pixel(x, y);
                (r, g) = (r + p[0], g + p[1]);
            }
        }
        g / r
    };
    let (rp, rc) = (ratio(&plain), ratio(&coloured));
    assert!(rp > 0.6, "the model alone leaves a pale glint (green / red {rp:.3})");
    assert!(
        rc < 0.45,
        "recoloured, the glint takes the red's proportions (0.24): green / red {rc:.3}"
    );
    // The brightness the model gave the glint (its largest channel) is kept.
    assert!((coloured.pixel(128, 128)[0] - plain.pixel(128, 128)[0]).abs() < 0.02);
    // Far from the glint, both are the input to the bit.
    for (x, y) in [(10, 10), (200, 60), (128, 20)] {
        assert_eq!(plain.pixel(x, y), input.pixel(x, y));
        assert_eq!(coloured.pixel(x, y), input.pixel(x, y));
    }
}
