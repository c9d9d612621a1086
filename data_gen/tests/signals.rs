//! spade-datagen stopped by a signal, and what killed runs leave behind: with a stand-in for
//! Blender (a shell script that answers `--version` and then sleeps as a long render would), so
//! these run without the full bootstrap tier.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A stand-in for Blender in `dir`: `--version` answers at once; a render writes its process id
/// to `dir/blender.pid` and sleeps for a minute (exec: the sleep is that process).
fn slow_blender(dir: &Path) -> std::path::PathBuf {
    let path = dir.join("blender");
    let pid = dir.join("blender.pid");
    std::fs::write(
        &path,
        format!(
            "#!/bin/sh\nif [ \"$1\" = \"--version\" ]; then echo 'Blender 4.2.0'; exit 0; fi\necho $$ > '{}'\nexec sleep 60\n",
            pid.display()
        ),
    )
    .unwrap();
    Command::new("chmod").arg("+x").arg(&path).status().unwrap();
    path
}

fn wait_for(what: &str, limit: Duration, mut ok: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !ok() {
        assert!(t0.elapsed() < limit, "{what}: not within {limit:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The names in `dir` that a run leaves only while it works: `.ID.part-PID` folders and the
/// `.spade-work` folder of scene scripts.
fn leftovers(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".part-") || n == ".spade-work")
        .collect()
}

/// SIGTERM (and Ctrl-C's SIGINT) while Blender renders: the run stops within about a second,
/// Blender with it, exit status 130, the unfinished sequence's folder and the scene script gone,
/// a valid manifest left; and a run killed outright (SIGKILL, no chance to clean up) leaves its
/// part folder and script, which the next run removes, while a live process's are kept.
#[test]
fn a_signal_stops_blender_and_leaves_nothing_behind_and_stale_parts_are_removed() {
    for signal in ["-TERM", "-INT"] {
        let d = tempfile::tempdir().unwrap();
        let blender = slow_blender(d.path());
        let out = d.path().join("ds");
        // Stale leftovers of a run killed earlier (a process id that cannot be running:
        // above Linux's largest) and of a live one (this test's own process).
        let me = std::process::id();
        std::fs::create_dir_all(out.join(".seq_00007.part-4194999")).unwrap();
        std::fs::create_dir_all(out.join(format!(".seq_00008.part-{me}"))).unwrap();
        std::fs::create_dir_all(out.join(".spade-work")).unwrap();
        std::fs::write(out.join(".spade-work/render_scene-4194999.py"), "").unwrap();
        let mut child = Command::new(env!("CARGO_BIN_EXE_spade-datagen"))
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
                "--blender",
            ])
            .arg(&blender)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let pid_file = d.path().join("blender.pid");
        wait_for("Blender started", Duration::from_secs(30), || {
            std::fs::read_to_string(&pid_file).is_ok_and(|s| s.ends_with('\n'))
        });
        let blender_pid = std::fs::read_to_string(&pid_file).unwrap().trim().to_string();
        let names = leftovers(&out);
        assert!(!names.iter().any(|n| n.contains("4194999")), "stale part kept: {names:?}");
        assert!(
            names.contains(&format!(".seq_00008.part-{me}")),
            "a live process's part removed: {names:?}"
        );
        assert!(names.iter().any(|n| n.starts_with(".seq_00000.part-")), "{names:?}");
        assert!(!out.join(".spade-work/render_scene-4194999.py").exists(), "stale script kept");
        let t0 = Instant::now();
        Command::new("kill").arg(signal).arg(child.id().to_string()).status().unwrap();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            assert!(t0.elapsed() < Duration::from_secs(5), "{signal}: still running after 5 s");
            std::thread::sleep(Duration::from_millis(20));
        };
        let err = std::io::read_to_string(child.stderr.take().unwrap()).unwrap();
        assert_eq!(status.code(), Some(130), "{signal}: {err}");
        assert!(err.contains("interrupted"), "{err}");
        wait_for("Blender stopped", Duration::from_secs(2), || {
            !Path::new("/proc").join(&blender_pid).exists()
        });
        let names = leftovers(&out);
        assert_eq!(names, vec![format!(".seq_00008.part-{me}")], "{signal}: left behind");
        let m = spade_core::dataset::Manifest::load(&out).unwrap();
        assert!(
            m.sequences.is_empty() && m.failures.is_empty(),
            "{signal}: an interrupt is no failure"
        );
    }
}
