//! The analyses behind docs/results.md, on the tables' own bootstrap ([`bootstrap_mean`]):
//! - [`paired`]: A - B over the sequences both methods scored, with a 95% interval of the mean
//!   difference and how many sequences A is better on (`spade-report paired`);
//! - [`separation`]: for a method against a baseline, both unpaired intervals and the smallest
//!   score every sequence of one class would have to reach for them to separate: a what-if on the
//!   results, not a result (`spade-report separation`);
//! - [`oracle_route`]: an ORACLE bound, not a method: one method's records on one class and
//!   another's on the rest, chosen by the ground-truth label (`spade-report oracle-route`).

use crate::records::{Record, SequenceRecord};
use crate::report::{Stat, bootstrap_mean};
use spade_core::dataset::MaterialClass;

/// Why [`separation`] has nothing to compare.
#[derive(Debug, thiserror::Error)]
pub enum SeparationError {
    #[error("no sequence records of {missing} (have: {})", have.join(", "))]
    NoRecords { missing: String, have: Vec<String> },
    #[error("no sequence of class {class} scored by both {method} and {baseline}")]
    NoClass {
        class: &'static str,
        method: String,
        baseline: String,
    },
}

/// A per-sequence metric the analyses compare: its key in tables, label, direction and value
/// (non-finite values and absent metrics are left out of a pair, as the tables leave them out).
#[derive(Clone, Copy, Debug)]
pub struct PairedMetric {
    pub label: &'static str,
    pub higher_is_better: bool,
    pub get: fn(&SequenceRecord) -> Option<f64>,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// The metrics of docs/results_paired.md.
pub const PAIRED_METRICS: [PairedMetric; 5] = [
    PairedMetric {
        label: "PSNR (dB)",
        higher_is_better: true,
        get: |r| finite(r.psnr),
    },
    PairedMetric {
        label: "SSIM",
        higher_is_better: true,
        get: |r| finite(r.ssim),
    },
    PairedMetric {
        label: "TC vs target",
        higher_is_better: false,
        get: |r| r.temporal_consistency_vs_target.and_then(finite),
    },
    PairedMetric {
        label: "warping error",
        higher_is_better: false,
        get: |r| r.warping_error.and_then(finite),
    },
    PairedMetric {
        label: "highlight error",
        higher_is_better: false,
        get: |r| r.highlight_error.and_then(finite),
    },
];

/// A - B on one metric.
#[derive(Clone, Debug, PartialEq)]
pub struct Paired {
    /// Mean difference and its 95% interval, over `n` sequences.
    pub diff: Stat,
    /// Sequences on which A is better (higher or lower as the metric wants; ties are not).
    pub a_better: usize,
}

/// The records of `method`, in load order (results files sorted, then file order).
fn of<'a>(records: &'a [SequenceRecord], method: &str) -> Vec<&'a SequenceRecord> {
    records.iter().filter(|r| r.method == method).collect()
}

/// A - B over the sequences both scored (matched by dataset and sequence id, in A's order).
pub fn paired(records: &[SequenceRecord], a: &str, b: &str, m: &PairedMetric) -> Option<Paired> {
    let bs = of(records, b);
    let diffs: Vec<f64> = of(records, a)
        .into_iter()
        .filter_map(|ra| {
            let rb = bs.iter().find(|rb| rb.sequence == ra.sequence && rb.dataset_id == ra.dataset_id)?;
            Some((m.get)(ra)? - (m.get)(rb)?)
        })
        .collect();
    let diff = bootstrap_mean(&diffs)?;
    let a_better = diffs
        .iter()
        .filter(|&&d| if m.higher_is_better { d > 0.0 } else { d < 0.0 })
        .count();
    Some(Paired { diff, a_better })
}

/// The pairs docs/results_paired.md shows for the methods present: the shipped models against
/// identity and each other, try variants against their baselines, each engine variant against
/// the same model in ONNX Runtime; then `extra`.
pub fn default_pairs(methods: &[String], extra: &[(String, String)]) -> Vec<(String, String)> {
    let has = |m: &str| methods.iter().any(|x| x == m);
    let mut v: Vec<(String, String)> = [
        ("frame", "identity"),
        ("temporal", "identity"),
        ("temporal", "frame"),
        ("temporal", "temporal-nolstm"),
        ("temporal-nolstm", "frame"),
        // The shipped temporal model (the aligned one, window 17) against the frame model and
        // the unaligned LSTM model.
        ("aligned-w17", "frame"),
        ("aligned-w17", "temporal"),
    ]
    .iter()
    .map(|(a, b)| (a.to_string(), b.to_string()))
    .collect();
    let mut sorted = methods.to_vec();
    sorted.sort();
    sorted.dedup();
    for m in &sorted {
        let engine = m.contains("-openvino-");
        if m.starts_with("temporal-") && m != "temporal-nolstm" && !m.starts_with("temporal-w") && !engine {
            v.extend(["frame", "temporal-nolstm"].map(|b| (m.clone(), b.to_string())));
        }
        if m.starts_with("frame-") && !engine {
            v.extend(["identity", "frame"].map(|b| (m.clone(), b.to_string())));
        }
    }
    for m in &sorted {
        if let Some((base, _)) = m.split_once("-openvino-") {
            v.push((m.clone(), base.to_string()));
        }
    }
    v.extend(extra.iter().cloned());
    v.retain(|(a, b)| has(a) && has(b));
    v
}

/// The paired table as markdown, one row per pair.
pub fn paired_markdown(records: &[SequenceRecord], pairs: &[(String, String)]) -> String {
    let mut s = String::from("| A - B |");
    for m in &PAIRED_METRICS {
        s.push_str(&format!(" {} |", m.label));
    }
    s.push_str("\n|---|");
    s.push_str(&"---|".repeat(PAIRED_METRICS.len()));
    s.push('\n');
    for (a, b) in pairs {
        s.push_str(&format!("| {a} - {b} |"));
        for m in &PAIRED_METRICS {
            match paired(records, a, b, m) {
                Some(p) => s.push_str(&format!(
                    " {:+.4} [{:+.4}, {:+.4}], A better on {}/{} |",
                    p.diff.mean, p.diff.lo, p.diff.hi, p.a_better, p.diff.n
                )),
                None => s.push_str(" - |"),
            }
        }
        s.push('\n');
    }
    s
}

/// One metric's row of the separation table.
#[derive(Clone, Debug, PartialEq)]
pub struct Separation {
    pub label: &'static str,
    pub baseline: Stat,
    pub method: Stat,
    pub class_baseline_mean: f64,
    pub class_method_mean: f64,
    /// The smallest score (rounded up to the metric's resolution) that, given to every sequence of
    /// the class whose score is below it, lifts the method's lower end above the baseline's upper
    /// end; `None` when no value up to the metric's maximum does. Absent when already apart.
    pub needed: Option<Option<f64>>,
}

/// The separation analysis: how many sequences both methods scored, how many of the class, and a
/// row per metric.
#[derive(Clone, Debug, PartialEq)]
pub struct SeparationTable {
    pub n: usize,
    pub n_class: usize,
    pub rows: Vec<Separation>,
}

/// `method` against `baseline` over the sequences both scored, for PSNR and SSIM; the class is
/// the baseline's record's material.
pub fn separation(
    records: &[SequenceRecord],
    method: &str,
    baseline: &str,
    class: MaterialClass,
) -> Result<SeparationTable, SeparationError> {
    let ms = of(records, method);
    let bs = of(records, baseline);
    if ms.is_empty() || bs.is_empty() {
        let mut have: Vec<String> = records.iter().map(|r| r.method.clone()).collect();
        have.sort();
        have.dedup();
        let missing = if ms.is_empty() { method } else { baseline };
        return Err(SeparationError::NoRecords {
            missing: missing.to_string(),
            have,
        });
    }
    let both =
        |r: &SequenceRecord, other: &[&SequenceRecord]| other.iter().any(|o| o.sequence == r.sequence && o.dataset_id == r.dataset_id);
    let m_seqs: Vec<&SequenceRecord> = ms.iter().copied().filter(|r| both(r, &bs)).collect();
    let b_seqs: Vec<&SequenceRecord> = bs.iter().copied().filter(|r| both(r, &ms)).collect();
    let is_member = |r: &SequenceRecord| {
        b_seqs
            .iter()
            .find(|b| b.sequence == r.sequence && b.dataset_id == r.dataset_id)
            .is_some_and(|b| b.material == class)
    };
    let n_class = m_seqs.iter().filter(|r| is_member(r)).count();
    if n_class == 0 {
        return Err(SeparationError::NoClass {
            class: class.label(),
            method: method.to_string(),
            baseline: baseline.to_string(),
        });
    }
    let mut rows = Vec::new();
    type Get = fn(&SequenceRecord) -> f64;
    let metrics: [(&'static str, Get, f64, f64, f64); 2] =
        [("PSNR", |r| r.psnr, 0.002, 60.0, 100.0), ("SSIM", |r| r.ssim, 0.0001, 1.0, 1000.0)];
    for (label, get, step, top, scale) in metrics {
        let bv: Vec<f64> = b_seqs.iter().map(|r| get(r)).collect();
        let mv: Vec<f64> = m_seqs.iter().map(|r| get(r)).collect();
        let (b, m) = (bootstrap_mean(&bv).expect("non-empty"), bootstrap_mean(&mv).expect("non-empty"));
        let members: Vec<bool> = m_seqs.iter().map(|r| is_member(r)).collect();
        let mean_of = |v: &[&SequenceRecord], pick: &dyn Fn(&SequenceRecord) -> bool| {
            let xs: Vec<f64> = v.iter().filter(|r| pick(r)).map(|r| get(r)).collect();
            xs.iter().sum::<f64>() / xs.len() as f64
        };
        let clears = |v: f64| {
            let raised: Vec<f64> = mv.iter().zip(&members).map(|(&x, &is)| if is { x.max(v) } else { x }).collect();
            bootstrap_mean(&raised).expect("non-empty").lo > b.hi
        };
        let needed = if m.lo > b.hi {
            None
        } else if !clears(top) {
            Some(None)
        } else {
            // Every resample's mean grows with v (the draws are the same for every v): bisect.
            let mut lo = mv
                .iter()
                .zip(&members)
                .filter(|(_, is)| **is)
                .map(|(x, _)| *x)
                .fold(f64::INFINITY, f64::min);
            let mut hi = top;
            while hi - lo > step {
                let mid = (lo + hi) / 2.0;
                if clears(mid) { hi = mid } else { lo = mid }
            }
            Some(Some((hi * scale).ceil() / scale))
        };
        rows.push(Separation {
            label,
            baseline: b,
            method: m,
            class_baseline_mean: mean_of(&b_seqs, &|r| r.material == class),
            class_method_mean: mean_of(&m_seqs, &|r| is_member(r)),
            needed,
        });
    }
    Ok(SeparationTable {
        n: m_seqs.len(),
        n_class,
        rows,
    })
}

/// The separation table as markdown, headed by what was compared.
pub fn separation_markdown(what: &str, method: &str, baseline: &str, class: MaterialClass, table: &SeparationTable) -> String {
    let c = class.label();
    let mut s = format!(
        "{what}: {method} against {baseline}, {} sequences, {} of class {c}\n\n",
        table.n, table.n_class
    );
    s.push_str(&format!(
        "| metric | {baseline} | {method} | apart? | {c}: {baseline} mean | {c}: {method} mean | {method}'s {c} needed for apart intervals |\n"
    ));
    s.push_str("|---|---|---|---|---|---|---|\n");
    for r in &table.rows {
        let psnr = r.label == "PSNR";
        let ci = |x: &Stat| {
            if psnr {
                format!("{:.2} [{:.2}, {:.2}]", x.mean, x.lo, x.hi)
            } else {
                format!("{:.4} [{:.4}, {:.4}]", x.mean, x.lo, x.hi)
            }
        };
        let v = |x: f64| if psnr { format!("{x:.2}") } else { format!("{x:.3}") };
        let need = match r.needed {
            None => "already".to_string(),
            Some(None) => "not reachable by that class alone".to_string(),
            Some(Some(x)) => v(x),
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            r.label,
            ci(&r.baseline),
            ci(&r.method),
            if r.needed.is_none() { "yes" } else { "no" },
            v(r.class_baseline_mean),
            v(r.class_method_mean),
            need
        ));
    }
    s
}

/// Route records: per sequence, `metal`'s records where the sequence is metallic (by `other`'s
/// sequence record's ground-truth label) and `other`'s elsewhere, relabelled `label` with method
/// id `oracle:METAL|OTHER`. Frame records follow their sequence.
pub fn oracle_route(metal: &[Record], other: &[Record], label: &str, metal_name: &str, other_name: &str) -> Vec<Record> {
    let metallic = |seq: &str| {
        other
            .iter()
            .any(|r| matches!(r, Record::Sequence(s) if s.sequence == seq && s.material == MaterialClass::Metallic))
    };
    let mut out = Vec::new();
    for (from_metal, records) in [(true, metal), (false, other)] {
        for r in records {
            let seq = match r {
                Record::Frame(f) => &f.sequence,
                Record::Sequence(s) => &s.sequence,
            };
            if metallic(seq) != from_metal {
                continue;
            }
            out.push(match r {
                Record::Sequence(s) => Record::Sequence(SequenceRecord {
                    method: label.to_string(),
                    method_id: format!("oracle:{metal_name}|{other_name}"),
                    ..s.clone()
                }),
                f => f.clone(),
            });
        }
    }
    out
}

/// One render of the working-resolution check (`spade-report resolution`): the dataset's id, its
/// side in pixels and its sequences as (id, scene family), the same scenes in every render.
pub struct ResolutionSet {
    pub dataset_id: String,
    pub size: usize,
    pub scenes: Vec<(String, String)>,
}

/// The working-resolution check's rows: (row name, results label).
pub const RESOLUTION_ROWS: [(&str, &str); 5] = [
    ("identity (the input)", "identity"),
    ("frame, full frame (--scale 1)", "frame"),
    ("frame, working resolution (default)", "frame-scale-auto"),
    ("frame-mini, full frame", "frame-mini"),
    ("frame-mini, working resolution", "frame-mini-scale-auto"),
];

/// The working-resolution check as markdown (docs/resolution.md): per method and render, the
/// mean over the scenes of each scene's mean PSNR, its gain over the input on the same render,
/// its difference from the same method on the same scene in the first render (`sets[0]`, the
/// training size; paired by scene), and ms per frame; then, per scene, the working-resolution
/// frame model's PSNR in each render. A method with no records on a render gets dashes.
pub fn resolution_markdown(sets: &[ResolutionSet], records: &[SequenceRecord]) -> String {
    use std::collections::BTreeMap;
    use std::fmt::Write;
    let per = |set: &ResolutionSet, label: &str| -> BTreeMap<String, (f64, f64)> {
        records
            .iter()
            .filter(|r| r.dataset_id == set.dataset_id && r.method == label)
            .map(|r| (r.sequence.clone(), (r.psnr, r.ms_per_frame)))
            .collect()
    };
    let mean = |v: &[f64]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let Some(first) = sets.first() else {
        return String::new();
    };
    let mut ids: Vec<&(String, String)> = first.scenes.iter().collect();
    ids.sort();
    let sizes: Vec<String> = sets.iter().map(|s| s.size.to_string()).collect();
    let mut o = String::new();
    let _ = writeln!(
        o,
        "# Working resolution on renders larger than training (generated by scripts/resolution_check.sh)\n"
    );
    let listed: Vec<String> = ids.iter().map(|(k, v)| format!("{k} {v}")).collect();
    let _ = writeln!(
        o,
        "The same {} SPADE-2 scenes (seed 1: {}) rendered at {} pixels, 12 frames each. `frame` is the SPADE-2 frame model",
        ids.len(),
        listed.join(", "),
        sizes.join(", ")
    );
    o.push_str(
        "(runs2/frame.onnx, trained at 256: at 256 its working resolution is the frame itself), `frame-mini` the
shipped SPADE-mini model (trained at 128). Mean over the scenes of each scene's mean PSNR; *gain* = minus
the input's PSNR on the same render; *vs 256* = minus the same method on the same scene rendered at 256
(paired by scene; the renders differ a little beyond their size: the input alone moves by the
identity row's *vs 256*). ms/frame: ONNX Runtime, 1 thread, inside spade-report eval, this machine.\n\n",
    );
    let head: Vec<String> = sizes.iter().map(|s| format!("{s}: PSNR (gain) | vs 256 | ms/frame")).collect();
    let _ = writeln!(o, "| method | {} |", head.join(" | "));
    let _ = writeln!(o, "|---{}|", "|---|---|---".repeat(sets.len()));
    for (name, label) in RESOLUTION_ROWS {
        let base = per(first, label);
        let mut cells: Vec<String> = Vec::new();
        for set in sets {
            let r = per(set, label);
            let idn = per(set, "identity");
            let common: Vec<&String> = ids.iter().map(|(k, _)| k).filter(|k| r.contains_key(*k)).collect();
            if common.is_empty() {
                cells.extend(["-".to_string(), "-".to_string(), "-".to_string()]);
                continue;
            }
            let p = mean(&common.iter().map(|k| r[*k].0).collect::<Vec<_>>());
            let g = mean(&common.iter().filter_map(|k| idn.get(*k).map(|i| r[*k].0 - i.0)).collect::<Vec<_>>());
            let v = mean(
                &common
                    .iter()
                    .filter_map(|k| base.get(*k).map(|b| r[*k].0 - b.0))
                    .collect::<Vec<_>>(),
            );
            let ms = mean(&common.iter().map(|k| r[*k].1).collect::<Vec<_>>());
            cells.extend([format!("{p:.2} ({g:+.2})"), format!("{v:+.2}"), format!("{ms:.0}")]);
        }
        let _ = writeln!(o, "| {name} | {} |", cells.join(" | "));
    }
    o.push_str("\nPer scene, working resolution (frame) at the largest size vs the same scene at 256:\n\n");
    let _ = writeln!(o, "| scene | {} |", sizes.join(" | "));
    let _ = writeln!(o, "{}|", "|---".repeat(sets.len() + 1));
    let scaled: Vec<BTreeMap<String, (f64, f64)>> = sets.iter().map(|s| per(s, "frame-scale-auto")).collect();
    for (id, scene) in ids {
        let row: Vec<String> = scaled
            .iter()
            .map(|m| m.get(id).map_or("-".to_string(), |r| format!("{:.2}", r.0)))
            .collect();
        let _ = writeln!(o, "| {id} ({scene}) | {} |", row.join(" | "));
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(method: &str, seq: usize, material: MaterialClass, psnr: f64, ssim: f64) -> SequenceRecord {
        SequenceRecord {
            dataset_id: "d".into(),
            method: method.into(),
            method_id: method.into(),
            sequence: format!("seq_{seq:05}"),
            object_id: format!("o{seq}"),
            material,
            motion_deg: 10.0,
            frames: 8,
            psnr,
            psnr_infinite_frames: 0,
            ssim,
            temporal_consistency: None,
            temporal_consistency_vs_target: Some(0.01),
            warping_error: None,
            highlight_error: Some(0.1),
            ms_per_frame: 1.0,
            scene: None,
            glare: None,
            split: None,
        }
    }

    /// 40 sequences, every fourth metallic: B scores s, A scores s + 1 (dielectric) or s (metal).
    fn synthetic() -> Vec<SequenceRecord> {
        let mut v = Vec::new();
        for i in 0..40 {
            let metal = i % 4 == 0;
            let m = if metal { MaterialClass::Metallic } else { MaterialClass::Plastic };
            let s = 25.0 + (i * 37 % 11) as f64;
            v.push(rec("b", i, m, s, 0.9));
            v.push(rec(
                "a",
                i,
                m,
                s + if metal { 0.0 } else { 1.0 },
                0.9 + if metal { 0.0 } else { 0.01 },
            ));
        }
        v
    }

    #[test]
    fn paired_differences_use_the_tables_bootstrap_and_count_wins_by_direction() {
        let r = synthetic();
        let p = paired(&r, "a", "b", &PAIRED_METRICS[0]).unwrap();
        let diffs: Vec<f64> = (0..40).map(|i| if i % 4 == 0 { 0.0 } else { 1.0 }).collect();
        assert_eq!(p.diff, bootstrap_mean(&diffs).unwrap());
        assert_eq!((p.a_better, p.diff.n), (30, 40));
        assert!((p.diff.mean - 0.75).abs() < 1e-12);
        // Lower is better for the highlight error: equal values are wins for neither.
        let h = paired(&r, "a", "b", &PAIRED_METRICS[4]).unwrap();
        assert_eq!((h.a_better, h.diff.mean), (0, 0.0));
        // A metric nobody has gives no row cell; a PSNR of inf is left out of the pair.
        assert!(paired(&r, "a", "b", &PAIRED_METRICS[3]).is_none());
        let mut r2 = r.clone();
        r2[1].psnr = f64::INFINITY;
        assert_eq!(paired(&r2, "a", "b", &PAIRED_METRICS[0]).unwrap().diff.n, 39);
    }

    #[test]
    fn default_pairs_keep_only_methods_with_results() {
        let m: Vec<String> = [
            "identity",
            "frame",
            "temporal",
            "aligned-w17",
            "frame-openvino-bf16",
            "temporal-conv3d",
        ]
        .map(String::from)
        .to_vec();
        let p = default_pairs(&m, &[("temporal".into(), "identity".into())]);
        let want: Vec<(String, String)> = [
            ("frame", "identity"),
            ("temporal", "identity"),
            ("temporal", "frame"),
            ("aligned-w17", "frame"),
            ("aligned-w17", "temporal"),
            ("temporal-conv3d", "frame"),
            ("frame-openvino-bf16", "frame"),
            ("temporal", "identity"),
        ]
        .map(|(a, b)| (a.to_string(), b.to_string()))
        .to_vec();
        assert_eq!(p, want);
    }

    #[test]
    fn the_separation_threshold_is_the_smallest_that_clears() {
        let r = synthetic();
        let table = separation(&r, "a", "b", MaterialClass::Metallic).unwrap();
        assert_eq!((table.n, table.n_class), (40, 10));
        let psnr = &table.rows[0];
        let need = psnr.needed.expect("overlapping").expect("reachable");
        // Raising the metals to the printed value separates the intervals; 0.02 dB less does not.
        let b: Vec<f64> = r.iter().filter(|x| x.method == "b").map(|x| x.psnr).collect();
        let hi = bootstrap_mean(&b).unwrap().hi;
        let lifted = |v: f64| -> f64 {
            let a: Vec<f64> = r
                .iter()
                .filter(|x| x.method == "a")
                .map(|x| {
                    if x.material == MaterialClass::Metallic {
                        x.psnr.max(v)
                    } else {
                        x.psnr
                    }
                })
                .collect();
            bootstrap_mean(&a).unwrap().lo
        };
        assert!(lifted(need) > hi && lifted(need - 0.02) <= hi, "need {need}");
        assert_eq!(psnr.class_baseline_mean, psnr.class_method_mean);
        let md = separation_markdown("t", "a", "b", MaterialClass::Metallic, &table);
        assert!(md.contains(&format!("{need:.2}")), "{md}");
        assert!(
            separation(&r, "a", "b", MaterialClass::CeramicStone)
                .unwrap_err()
                .to_string()
                .contains("no sequence of class")
        );
        assert!(
            separation(&r, "zz", "b", MaterialClass::Metallic)
                .unwrap_err()
                .to_string()
                .contains("have: a, b")
        );
    }

    #[test]
    fn oracle_route_takes_each_sequence_from_one_method() {
        let r = synthetic();
        let recs = |m: &str| -> Vec<Record> { r.iter().filter(|x| x.method == m).cloned().map(Record::Sequence).collect() };
        let out = oracle_route(&recs("a"), &recs("b"), "oracle", "a", "b");
        assert_eq!(out.len(), 40);
        for rec in &out {
            let Record::Sequence(s) = rec else { panic!() };
            assert_eq!((s.method.as_str(), s.method_id.as_str()), ("oracle", "oracle:a|b"));
            // Metals from a (which scored them s), the rest from b (which scored them s).
            let i: usize = s.sequence[4..].parse().unwrap();
            assert_eq!(s.psnr, 25.0 + (i * 37 % 11) as f64);
        }
    }

    /// Two renders of two scenes: every cell is the mean, the gain and the paired difference from
    /// the first render that the figures give by hand; a method missing from a render is dashes.
    #[test]
    fn the_resolution_table_pairs_each_scene_with_itself() {
        let at = |ds: &str, method: &str, seq: usize, psnr: f64, ms: f64| SequenceRecord {
            dataset_id: ds.into(),
            ms_per_frame: ms,
            ..rec(method, seq, MaterialClass::Plastic, psnr, 0.9)
        };
        let records = vec![
            at("small", "identity", 0, 20.0, 1.0),
            at("small", "identity", 1, 22.0, 1.0),
            at("small", "frame-scale-auto", 0, 21.0, 10.0),
            at("small", "frame-scale-auto", 1, 24.0, 20.0),
            at("big", "identity", 0, 19.5, 2.0),
            at("big", "identity", 1, 21.5, 2.0),
            at("big", "frame-scale-auto", 0, 20.0, 30.0),
            at("big", "frame-scale-auto", 1, 23.5, 50.0),
            at("small", "frame", 0, 30.0, 5.0),
            // Another dataset's record of the same sequence is not this render's.
            at("other", "frame-scale-auto", 0, 99.0, 1.0),
        ];
        let set = |id: &str, size| ResolutionSet {
            dataset_id: id.into(),
            size,
            scenes: vec![("seq_00001".into(), "print".into()), ("seq_00000".into(), "screen".into())],
        };
        let md = resolution_markdown(&[set("small", 256), set("big", 1024)], &records);
        assert!(
            md.contains("seed 1: seq_00000 screen, seq_00001 print) rendered at 256, 1024 pixels"),
            "{md}"
        );
        // identity: 21.00 at 256, 20.50 at 1024 (-0.50 paired).
        assert!(
            md.contains("| identity (the input) | 21.00 (+0.00) | +0.00 | 1 | 20.50 (+0.00) | -0.50 | 2 |"),
            "{md}"
        );
        // frame at working resolution: 22.50 (+1.50) at 256; 21.75 (+1.25), -0.75 at 1024.
        assert!(
            md.contains("| frame, working resolution (default) | 22.50 (+1.50) | +0.00 | 15 | 21.75 (+1.25) | -0.75 | 40 |"),
            "{md}"
        );
        // frame on the full frame: one scene at 256 (no identity pair missing), none at 1024.
        assert!(
            md.contains("| frame, full frame (--scale 1) | 30.00 (+10.00) | +0.00 | 5 | - | - | - |"),
            "{md}"
        );
        assert!(md.contains("| frame-mini, full frame | - | - | - | - | - | - |"), "{md}");
        assert!(md.contains("| seq_00000 (screen) | 21.00 | 20.00 |"), "{md}");
        assert!(md.contains("| seq_00001 (print) | 24.00 | 23.50 |"), "{md}");
        assert_eq!(md.matches("|---|---|---|---|---|---|---|").count(), 1, "{md}");
    }
}
