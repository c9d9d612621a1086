//! Bounded, seeded fuzzing of the readers a user's files reach (issue 20): manifests, results-like
//! JSON lines are in spade-metrics; here frame folders, ffprobe output, EXR, PNG and flow files.
//! Each case starts from a real file of the fixture and mutates it (byte flips, truncation,
//! insertion, duplication); every reader must return a value or an error, never panic. About
//! 2,000 cases, a few seconds; `SPADE_FUZZ_CASES=N` runs more.

use spade_core::rng::Rng;
use std::path::{Path, PathBuf};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/tiny")
}

fn cases(default: usize) -> usize {
    std::env::var("SPADE_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// One random mutation of `b`.
fn mutate(rng: &mut Rng, b: &[u8]) -> Vec<u8> {
    let mut v = b.to_vec();
    let pick = |rng: &mut Rng, n: usize| (rng.next_u64() % n.max(1) as u64) as usize;
    for _ in 0..1 + pick(rng, 4) {
        match pick(rng, 6) {
            0 if !v.is_empty() => {
                let i = pick(rng, v.len());
                v[i] ^= 1 << pick(rng, 8);
            }
            1 => {
                let n = pick(rng, v.len() + 1);
                v.truncate(n);
            }
            2 => {
                let i = pick(rng, v.len() + 1);
                let junk: Vec<u8> = (0..1 + pick(rng, 16)).map(|_| rng.next_u64() as u8).collect();
                v.splice(i..i, junk);
            }
            3 if v.len() > 8 => {
                // Duplicate a span (repeated chunks, lengths that no longer add up).
                let i = pick(rng, v.len() - 4);
                let n = 1 + pick(rng, (v.len() - i).min(64));
                let span = v[i..i + n].to_vec();
                v.splice(i..i, span);
            }
            4 if !v.is_empty() => {
                // A large or boundary value over four bytes (sizes, counts, offsets).
                let i = pick(rng, v.len());
                for (k, byte) in [0xff, 0xff, 0xff, 0x7f].into_iter().enumerate() {
                    if i + k < v.len() {
                        v[i + k] = byte;
                    }
                }
            }
            _ => {
                let i = pick(rng, v.len() + 1);
                v.insert(i, 0);
            }
        }
    }
    v
}

/// Run `read` on `cases` mutations of `seed_file`'s bytes written as `name`; a panic fails the
/// test, naming the case (its bytes are left in the temporary folder's `crash-*`).
fn fuzz(seed_file: &Path, name: &str, cases: usize, seed: u64, read: &dyn Fn(&Path)) {
    let bytes = std::fs::read(seed_file).unwrap();
    let d = tempfile::tempdir().unwrap();
    let mut rng = Rng::new(seed);
    for k in 0..cases {
        let m = mutate(&mut rng, &bytes);
        let p = d.path().join(name);
        std::fs::write(&p, &m).unwrap();
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| read(&p)));
        if r.is_err() {
            let keep = std::env::temp_dir().join(format!("crash-{name}-{k}"));
            std::fs::write(&keep, &m).unwrap();
            panic!(
                "{name}: case {k} of seed {seed} panicked the reader; input kept at {}",
                keep.display()
            );
        }
    }
}

#[test]
fn png_and_exr_readers_never_panic() {
    let seq = fixture().join("seq_00000");
    fuzz(&seq.join("specular/0001.png"), "0001.png", cases(400), 1, &|p| {
        let _ = spade_core::image_io::read_image(p);
    });
    fuzz(&seq.join("flow/0002.exr"), "0002.exr", cases(400), 2, &|p| {
        let _ = spade_core::flow::Flow::read(p);
        let _ = spade_core::image_io::read_exr_channels(p);
        let _ = spade_core::image_io::read_exr(p);
    });
}

#[test]
fn manifest_and_meta_readers_never_panic() {
    let d = tempfile::tempdir().unwrap();
    let root = d.path();
    let mut rng = Rng::new(3);
    let manifest = std::fs::read(fixture().join("manifest.json")).unwrap();
    let meta = std::fs::read(fixture().join("seq_00000/meta.json")).unwrap();
    std::fs::create_dir_all(root.join("seq_00000")).unwrap();
    for k in 0..cases(400) {
        std::fs::write(root.join("manifest.json"), mutate(&mut rng, &manifest)).unwrap();
        std::fs::write(root.join("seq_00000/meta.json"), mutate(&mut rng, &meta)).unwrap();
        let r = std::panic::catch_unwind(|| {
            if let Ok(m) = spade_core::dataset::Manifest::load(root) {
                let _ = m.check_files(root);
            }
            let _ = spade_core::dataset::SequenceMeta::load(root.join("seq_00000"));
        });
        assert!(r.is_ok(), "manifest case {k} panicked");
    }
}

#[test]
fn ffprobe_output_parsing_never_panics() {
    // Real ffprobe output of a real clip, then mutations of it (and of its values).
    let d = tempfile::tempdir().unwrap();
    let clip = d.path().join("c.mp4");
    let st = std::process::Command::new("ffmpeg")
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
            "3",
        ])
        .args(["-c:v", "libx264", "-pix_fmt", "yuv420p"])
        .arg(&clip)
        .status()
        .unwrap();
    assert!(st.success());
    let out = std::process::Command::new("ffprobe")
        .args(["-v", "error", "-print_format", "json", "-show_streams", "-show_format"])
        .arg(&clip)
        .output()
        .unwrap();
    let good = spade_core::video::parse_probe(&clip, &out.stdout).unwrap();
    assert_eq!((good.width, good.height), (64, 48));
    let text = String::from_utf8(out.stdout).unwrap();
    // Values a damaged or hostile file can report.
    for (from, to) in [
        ("\"25/1\"", "\"25/0\""),
        ("\"25/1\"", "\"0/0\""),
        ("\"width\": 64", "\"width\": -64"),
        ("\"width\": 64", "\"width\": 18446744073709551615"),
        ("\"nb_frames\": \"3\"", "\"nb_frames\": \"-1\""),
        ("\"codec_type\": \"video\"", "\"codec_type\": \"audio\""),
    ] {
        let t = text.replacen(from, to, 1);
        let r = std::panic::catch_unwind(|| spade_core::video::parse_probe(&clip, t.as_bytes()));
        assert!(r.is_ok(), "{from} -> {to} panicked");
    }
    let mut rng = Rng::new(4);
    for k in 0..cases(800) {
        let m = mutate(&mut rng, text.as_bytes());
        let r = std::panic::catch_unwind(|| spade_core::video::parse_probe(&clip, &m));
        assert!(r.is_ok(), "ffprobe case {k} panicked");
    }
}

#[test]
fn frame_folder_listing_never_panics() {
    let mut rng = Rng::new(5);
    let names = [
        "0001.png",
        "0002.png",
        "0003.exr",
        "01.png",
        "0001.PNG",
        "x.png",
        "0000.png",
        "99999999999999999999.png",
        ".0004.png",
        "0005.jpg",
        "0010.png",
    ];
    for k in 0..cases(200) {
        let d = tempfile::tempdir().unwrap();
        for n in names {
            if rng.next_u64().is_multiple_of(2) {
                std::fs::write(d.path().join(n), b"not an image").unwrap();
            }
        }
        let r = std::panic::catch_unwind(|| {
            if let Ok(f) = spade_core::folder::ImageFolder::open(d.path()) {
                let _ = f.read(0);
            }
        });
        assert!(r.is_ok(), "folder case {k} panicked");
    }
}
