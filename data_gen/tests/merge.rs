//! `spade-datagen merge` validates everything before it moves anything (issue 20, case 2), on
//! shards built from the committed fixture (no Blender needed).

use std::path::{Path, PathBuf};
use std::process::Command;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/tiny")
}

fn copy_dir(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let p = e.unwrap().path();
        let q = dst.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &q)
        } else {
            std::fs::copy(&p, &q).map(|_| ()).unwrap()
        }
    }
}

/// A shard folder holding the fixture's sequences `ids`, its manifest listing them (with `path`
/// overriding a listed path when given).
fn shard(dir: &Path, ids: &[&str], path: Option<(&str, &str)>) {
    let mut m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(fixture().join("manifest.json")).unwrap()).unwrap();
    let seqs: Vec<serde_json::Value> = m["sequences"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| ids.contains(&s["id"].as_str().unwrap()))
        .cloned()
        .map(|mut s| {
            if let Some((id, p)) = path
                && s["id"] == id
            {
                s["path"] = p.into();
            }
            s
        })
        .collect();
    m["sequences"] = seqs.into();
    std::fs::create_dir_all(dir).unwrap();
    for id in ids {
        copy_dir(&fixture().join(id), &dir.join(id));
    }
    std::fs::write(dir.join("manifest.json"), serde_json::to_string_pretty(&m).unwrap()).unwrap();
}

fn listing(dir: &Path) -> Vec<String> {
    fn walk(d: &Path, base: &Path, out: &mut Vec<String>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            out.push(p.strip_prefix(base).unwrap().to_string_lossy().into_owned());
            if p.is_dir() {
                walk(&p, base, out);
            }
        }
    }
    let mut v = Vec::new();
    walk(dir, dir, &mut v);
    v.sort();
    v
}

fn merge(dirs: &[&Path]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_spade-datagen"))
        .arg("merge")
        .args(dirs)
        .output()
        .unwrap()
}

#[test]
fn a_refused_merge_leaves_every_folder_where_it_was() {
    let d = tempfile::tempdir().unwrap();
    let (root, good, bad) = (d.path().join("root"), d.path().join("good"), d.path().join("bad"));
    shard(&root, &["seq_00000"], None);
    shard(&good, &["seq_00001"], None);
    // A manifest that points outside its dataset.
    shard(&bad, &["seq_00002"], Some(("seq_00002", "../../etc")));
    let before: Vec<_> = [&root, &good, &bad].iter().map(|p| listing(p)).collect();
    let manifest_before = std::fs::read(root.join("manifest.json")).unwrap();
    let out = merge(&[&root, &good, &bad]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad") && err.contains("leaves the dataset folder"), "{err}");
    let after: Vec<_> = [&root, &good, &bad].iter().map(|p| listing(p)).collect();
    assert_eq!(before, after, "a folder moved");
    assert_eq!(std::fs::read(root.join("manifest.json")).unwrap(), manifest_before);
    // A listed folder that is missing is refused the same way, before anything moves.
    std::fs::remove_dir_all(bad.join("seq_00002")).unwrap();
    shard(&bad, &["seq_00003"], None);
    std::fs::remove_dir_all(bad.join("seq_00003")).unwrap();
    let out = merge(&[&root, &good, &bad]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("does not exist"));
    assert_eq!(listing(&good), before[1]);
}

#[test]
fn one_id_with_two_different_contents_is_refused_naming_both() {
    let d = tempfile::tempdir().unwrap();
    let (root, a, b) = (d.path().join("root"), d.path().join("a"), d.path().join("b"));
    shard(&root, &["seq_00000"], None);
    shard(&a, &["seq_00001"], None);
    shard(&b, &["seq_00001"], None);
    // b's seq_00001 was rendered differently (another plan, another time).
    let meta = b.join("seq_00001/meta.json");
    let text = std::fs::read_to_string(&meta)
        .unwrap()
        .replacen('{', "{\"note\": \"other render\",", 1);
    std::fs::write(&meta, text).unwrap();
    let out = merge(&[&root, &a, &b]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("seq_00001 differs between") && err.contains("/a/") && err.contains("/b/"),
        "{err}"
    );
    assert!(a.join("seq_00001").is_dir() && b.join("seq_00001").is_dir() && !root.join("seq_00001").exists());
    // The same sequence twice (rendered again: only its timings differ) is fine, and a valid
    // merge moves and lists everything.
    std::fs::remove_dir_all(&b).unwrap();
    shard(&b, &["seq_00001", "seq_00002"], None);
    let meta = b.join("seq_00001/meta.json");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&meta).unwrap()).unwrap();
    v["timings"]["total_s"] = 99.0.into();
    std::fs::write(&meta, serde_json::to_string(&v).unwrap()).unwrap();
    let out = merge(&[&root, &a, &b]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let m = spade_core::dataset::Manifest::load(&root).unwrap();
    assert_eq!(
        m.sequences.iter().map(|s| s.id.as_str()).collect::<Vec<_>>(),
        ["seq_00000", "seq_00001", "seq_00002"]
    );
    m.check_files(&root).unwrap();
    assert!(!a.join("seq_00001").exists(), "moved into the root");
}

#[test]
fn a_merge_killed_between_moves_is_finished_by_running_it_again() {
    // merge moves folders, then writes the manifest. Killed after any number of moves (here: the
    // state it leaves, made by hand), the same command finishes the job and loses nothing.
    for moved in 0..=2 {
        let d = tempfile::tempdir().unwrap();
        let (root, a) = (d.path().join("root"), d.path().join("a"));
        shard(&root, &["seq_00000"], None);
        shard(&a, &["seq_00001", "seq_00002"], None);
        for id in ["seq_00001", "seq_00002"].iter().take(moved) {
            std::fs::rename(a.join(id), root.join(id)).unwrap();
        }
        let out = merge(&[&root, &a]);
        assert!(
            out.status.success(),
            "after {moved} moves: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let m = spade_core::dataset::Manifest::load(&root).unwrap();
        assert_eq!(m.sequences.len(), 3, "after {moved} moves");
        m.check_files(&root).unwrap();
    }
}
