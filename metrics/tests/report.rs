//! The tables, plots and results files on the committed results fixture (no inference).

use spade_metrics::records::{Record, read_records};
use spade_metrics::report::{Format, GroupBy, build, load_results};
use std::path::Path;

#[test]
fn report_of_the_committed_results_fixture_matches_expected_text() {
    let fx = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let recs = load_results(&fx.join("results"), None).unwrap();
    for (by, name) in [(GroupBy::None, "report_none.txt"), (GroupBy::Material, "report_material.txt")] {
        let got = build(&recs, by).render(Format::Table);
        let want = std::fs::read_to_string(fx.join(name)).unwrap();
        assert_eq!(got, want, "{name}");
    }
    // A writer's temporary left by a killed eval is not a results file.
    let d = tempfile::tempdir().unwrap();
    let ds = d.path().join("synthetic-3");
    std::fs::create_dir(&ds).unwrap();
    for m in ["identity", "yang2010"] {
        std::fs::copy(fx.join(format!("results/synthetic-3/{m}.jsonl")), ds.join(format!("{m}.jsonl"))).unwrap();
    }
    std::fs::copy(fx.join("results/synthetic-3/identity.jsonl"), ds.join(".identity.part-99.jsonl")).unwrap();
    assert_eq!(load_results(d.path(), None).unwrap(), recs);
    let csv = build(&recs, GroupBy::None).render(Format::Csv);
    assert!(csv.starts_with("group,metric,method,mean,ci_lo,ci_hi,n,change_pct\n"));
    assert_eq!(csv.lines().count(), 1 + 7 * 2);
}

#[test]
fn plots_are_written_as_readable_non_blank_pngs() {
    let fx = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/results");
    let (seqs, frames) = spade_metrics::report::load_all(&fx, None).unwrap();
    let d = tempfile::tempdir().unwrap();
    let files = spade_metrics::plots::write_plots(d.path(), &seqs, &frames).unwrap();
    assert_eq!(files.len(), 5);
    for f in files {
        let img = spade_core::image_io::read_image(&f).unwrap();
        assert_eq!(img.dims(), (900, 520));
        let ink = img.data().iter().filter(|v| **v < 0.5).count();
        assert!(ink > 2000, "{}: only {ink} dark samples", f.display());
    }
}

#[test]
fn frame_records_keep_their_flat_json_layout() {
    // Every line of the committed results fixture parses and is written back byte for byte: the
    // frame records' scores are a flattened FrameScore, in the layout files were written in.
    let fx = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/results/synthetic-3/identity.jsonl");
    let text = std::fs::read_to_string(&fx).unwrap();
    let recs = read_records(&fx).unwrap();
    assert_eq!(recs.len(), text.lines().count());
    let mut frames = 0;
    for (line, r) in text.lines().zip(&recs) {
        assert_eq!(serde_json::to_string(r).unwrap(), line);
        frames += matches!(r, Record::Frame(_)) as usize;
    }
    assert_eq!(frames, 12);
    // An identical frame: infinite PSNR is the string "inf", both ways.
    let line = r#"{"kind":"frame","sequence":"s","index":3,"psnr":"inf","ssim":1.0,"highlight_error":null,"highlight_pixels":null,"mae":0.0,"diff_prev":null,"target_diff_prev":null,"diff_vs_target":null,"ms":1.5}"#;
    let r: Record = serde_json::from_str(line).unwrap();
    match &r {
        Record::Frame(f) => assert!(f.score.psnr == f64::INFINITY && f.score.index == 3 && f.ms == 1.5),
        other => panic!("{other:?}"),
    }
    assert_eq!(serde_json::to_string(&r).unwrap(), line);
    // A misspelt infinity is an error, not a number.
    assert!(serde_json::from_str::<Record>(&line.replace("\"inf\"", "\"infinity\"")).is_err());
}

#[test]
fn the_results_reader_never_panics_and_never_takes_a_torn_block() {
    // Seeded mutations of a committed results file (issue 20's reader fuzzing): the reader
    // returns records or an error; when it returns records, every frame record has its
    // sequence record (no incomplete block is ever averaged in).
    let fx = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/results/synthetic-3/identity.jsonl");
    let bytes = std::fs::read(&fx).unwrap();
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("m.jsonl");
    let mut rng = spade_core::rng::Rng::new(11);
    let n: usize = std::env::var("SPADE_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(500);
    for k in 0..n {
        let mut v = bytes.clone();
        match rng.below(3) {
            0 => v.truncate(rng.below(v.len() + 1)),
            1 => {
                let i = rng.below(v.len());
                v[i] ^= 1 << rng.below(8);
            }
            _ => {
                let i = rng.below(v.len());
                v.insert(i, b"\n{}\"x"[rng.below(5)]);
            }
        }
        std::fs::write(&p, &v).unwrap();
        let r = std::panic::catch_unwind(|| read_records(&p));
        let Ok(r) = r else { panic!("case {k} panicked") };
        if let Ok(recs) = r {
            let seqs: Vec<&str> = recs
                .iter()
                .filter_map(|r| match r {
                    Record::Sequence(s) => Some(s.sequence.as_str()),
                    _ => None,
                })
                .collect();
            for r in &recs {
                if let Record::Frame(f) = r {
                    assert!(
                        seqs.contains(&f.sequence.as_str()),
                        "case {k}: frame of {} without its sequence",
                        f.sequence
                    );
                }
            }
        }
    }
}
