//! Aggregation of cached results into the thesis's Table 6.1 layout: methods as columns, metrics
//! as rows, 95% bootstrap confidence intervals over sequences, relative change against the first
//! method, and the thesis's own figures beside ours for reference.

use crate::records::{FrameRecord, Record, SequenceRecord, read_records};
use spade_core::dataset::MotionBin;
use std::collections::BTreeMap;
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum GroupBy {
    None,
    Material,
    /// Two groups: metallic, and every other class together (dielectric). The metals' target is a
    /// re-rendering of the object as a dielectric, not the input minus a highlight, so the two
    /// groups ask different things of a method.
    Metal,
    Motion,
    Object,
    /// SPADE-2's scene families (print, picture, packaging, lacquer, screen, object).
    Scene,
    /// SPADE-2's recoverable-glare bins: no glare (< 1% of the object saturated), glare of which
    /// +-8 frames uncover less than half, glare of which they uncover half or more.
    Glare,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Table,
    Markdown,
    Csv,
    Json,
}

#[derive(Clone, Copy, Debug)]
pub struct MetricDef {
    pub key: &'static str,
    pub label: &'static str,
    pub higher_is_better: bool,
    pub get: fn(&SequenceRecord) -> Option<f64>,
    /// Thesis Table 6.1 (frame, temporal), where the thesis reports the metric.
    pub thesis: Option<(f64, f64)>,
}

pub const METRICS: [MetricDef; 7] = [
    MetricDef {
        key: "psnr",
        label: "PSNR (dB)",
        higher_is_better: true,
        get: |r| r.psnr.is_finite().then_some(r.psnr),
        thesis: Some((23.31, 27.08)),
    },
    MetricDef {
        key: "ssim",
        label: "SSIM",
        higher_is_better: true,
        get: |r| Some(r.ssim),
        thesis: Some((0.816, 0.899)),
    },
    MetricDef {
        key: "tc",
        label: "TC (thesis)",
        higher_is_better: false,
        get: |r| r.temporal_consistency,
        thesis: Some((0.0272, 0.0266)),
    },
    MetricDef {
        key: "tc_target",
        label: "TC vs target",
        higher_is_better: false,
        get: |r| r.temporal_consistency_vs_target,
        thesis: None,
    },
    MetricDef {
        key: "warp",
        label: "Warping error",
        higher_is_better: false,
        get: |r| r.warping_error,
        thesis: None,
    },
    MetricDef {
        key: "highlight",
        label: "Highlight error",
        higher_is_better: false,
        get: |r| r.highlight_error,
        thesis: Some((0.2963, 0.3030)),
    },
    MetricDef {
        key: "ms",
        label: "ms / frame",
        higher_is_better: false,
        get: |r| Some(r.ms_per_frame),
        thesis: None,
    },
];

/// Methods in the order the report shows them; unknown methods follow alphabetically.
pub const ORDER: [&str; 5] = ["identity", "yang2010", "frame", "temporal-nolstm", "temporal"];

#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Stat {
    pub mean: f64,
    pub lo: f64,
    pub hi: f64,
    pub n: usize,
}

/// Mean with a 95% percentile-bootstrap interval over the values (2000 resamples, fixed seed,
/// so reports are reproducible).
pub fn bootstrap_mean(values: &[f64]) -> Option<Stat> {
    if values.is_empty() {
        return None;
    }
    let n = values.len();
    let mean = values.iter().sum::<f64>() / n as f64;
    let mut rng = spade_core::rng::Rng::new(0x5eed_5eed);
    let mut next = || rng.next_u64();
    let mut means: Vec<f64> = (0..2000)
        .map(|_| (0..n).map(|_| values[(next() % n as u64) as usize]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(|a, b| a.total_cmp(b));
    Some(Stat {
        mean,
        lo: means[49],
        hi: means[1949],
        n,
    })
}

pub fn load_results(results: &Path, dataset_id: Option<&str>) -> anyhow::Result<Vec<SequenceRecord>> {
    Ok(load_all(results, dataset_id)?.0)
}

/// Sequence records and (method, frame record) pairs of every results file.
/// Sequence records, and every frame record with the method that produced it.
pub type AllRecords = (Vec<SequenceRecord>, Vec<(String, FrameRecord)>);

pub fn load_all(results: &Path, dataset_id: Option<&str>) -> anyhow::Result<AllRecords> {
    let mut files = Vec::new();
    let entries = std::fs::read_dir(results).map_err(|e| anyhow::anyhow!("{}: {e}", results.display()))?;
    for e in entries {
        let p = e?.path();
        if p.is_dir() {
            if dataset_id.is_some_and(|id| p.file_name().is_some_and(|n| n != id)) {
                continue;
            }
            for f in std::fs::read_dir(&p)? {
                let f = f?.path();
                // Hidden files are writers' temporaries (`.METHOD.part-PID.jsonl`, left by a
                // killed `eval`), never results.
                let hidden = f.file_name().is_some_and(|n| n.to_string_lossy().starts_with('.'));
                if f.extension().is_some_and(|x| x == "jsonl") && !hidden {
                    files.push(f);
                }
            }
        }
    }
    files.sort();
    let mut out = Vec::new();
    let mut frames = Vec::new();
    for f in files {
        let method = f.file_stem().unwrap().to_string_lossy().into_owned();
        for r in read_records(&f)? {
            match r {
                Record::Sequence(s) => out.push(s),
                Record::Frame(fr) => frames.push((method.clone(), fr)),
            }
        }
    }
    anyhow::ensure!(
        !out.is_empty(),
        "{}: no results found (run `spade-report eval` first)",
        results.display()
    );
    Ok((out, frames))
}

/// The group a sequence's record falls in under `by` (its label in the tables).
pub fn group_key(r: &SequenceRecord, by: GroupBy) -> String {
    match by {
        GroupBy::None => "all".into(),
        GroupBy::Material => r.material.label().into(),
        GroupBy::Metal => if r.material == spade_core::dataset::MaterialClass::Metallic {
            "metallic"
        } else {
            "dielectric"
        }
        .into(),
        GroupBy::Motion => MotionBin::of_degrees(r.motion_deg)
            .map(|b| b.label().to_string())
            .unwrap_or_else(|_| "invalid".into()),
        GroupBy::Object => r.object_id.clone(),
        GroupBy::Scene => r.scene.clone().unwrap_or_else(|| "no scene family (SPADE-mini)".into()),
        GroupBy::Glare => r.glare.as_ref().map_or("no glare statistics (SPADE-mini)", |g| g.bin()).into(),
    }
}

/// The glare of a group's sequences (each once): mean saturated share and mean share
/// recoverable within +-8 frames, where the dataset measured them.
fn glare_note(rs: &[&SequenceRecord]) -> Option<String> {
    let mut seen = std::collections::BTreeMap::new();
    for r in rs {
        if let Some(g) = &r.glare {
            seen.insert(r.sequence.as_str(), g);
        }
    }
    if seen.is_empty() {
        return None;
    }
    let n = seen.len() as f64;
    let sat = seen.values().map(|g| g.saturated).sum::<f64>() / n;
    let rec = seen.values().map(|g| g.recoverable_8).sum::<f64>() / n;
    Some(format!(
        "{:.2}% of the object saturated, {:.0}% of that recoverable within ±8 frames",
        100.0 * sat,
        100.0 * rec
    ))
}

pub fn method_rank(m: &str) -> (usize, String) {
    (ORDER.iter().position(|o| *o == m).unwrap_or(ORDER.len()), m.to_string())
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct Cell {
    pub group: String,
    pub metric: &'static str,
    pub method: String,
    #[serde(flatten)]
    pub stat: Stat,
    /// Relative change of the mean against the first method, in %.
    pub change_pct: Option<f64>,
}

pub struct Report {
    pub by: GroupBy,
    pub methods: Vec<String>,
    pub groups: Vec<(String, usize)>,
    /// Per group, its glare (SPADE-2 datasets): printed under the group's title.
    pub notes: Vec<(String, String)>,
    pub cells: Vec<Cell>,
}

pub fn build(records: &[SequenceRecord], by: GroupBy) -> Report {
    let mut methods: Vec<String> = records.iter().map(|r| r.method.clone()).collect();
    methods.sort_by_key(|m| method_rank(m));
    methods.dedup();
    let mut groups: BTreeMap<(usize, String), Vec<&SequenceRecord>> = BTreeMap::new();
    for r in records {
        let key = group_key(r, by);
        // Motion and glare bins in their natural order, not alphabetical.
        let rank = match by {
            GroupBy::Motion => MotionBin::ALL.iter().position(|b| b.label() == key).unwrap_or(0),
            GroupBy::Glare => spade_core::dataset::GlareStats::BINS.iter().position(|b| *b == key).unwrap_or(9),
            _ => 0,
        };
        groups.entry((rank, key)).or_default().push(r);
    }
    let mut cells = Vec::new();
    let mut group_list = Vec::new();
    let mut notes = Vec::new();
    for ((_, g), rs) in &groups {
        let seqs: std::collections::BTreeSet<&str> = rs.iter().map(|r| r.sequence.as_str()).collect();
        group_list.push((g.clone(), seqs.len()));
        if let Some(n) = glare_note(rs) {
            notes.push((g.clone(), n));
        }
        for m in &METRICS {
            let mut base: Option<f64> = None;
            for (k, method) in methods.iter().enumerate() {
                let vals: Vec<f64> = rs.iter().filter(|r| &r.method == method).filter_map(|r| (m.get)(r)).collect();
                if let Some(stat) = bootstrap_mean(&vals) {
                    if k == 0 {
                        base = Some(stat.mean);
                    }
                    // A relative change of run time against a near-free baseline says nothing.
                    let change_pct = if k == 0 || m.key == "ms" {
                        None
                    } else {
                        base.filter(|b| *b != 0.0).map(|b| (stat.mean - b) / b.abs() * 100.0)
                    };
                    cells.push(Cell {
                        group: g.clone(),
                        metric: m.key,
                        method: method.clone(),
                        stat,
                        change_pct,
                    });
                }
            }
        }
    }
    Report {
        by,
        methods,
        groups: group_list,
        notes,
        cells,
    }
}

fn fmt_val(v: f64, key: &str) -> String {
    match key {
        "psnr" => format!("{v:.2}"),
        "ms" => format!("{v:.1}"),
        "ssim" => format!("{v:.3}"),
        _ => format!("{v:.4}"),
    }
}

impl Report {
    fn cell(&self, group: &str, metric: &str, method: &str) -> Option<&Cell> {
        self.cells
            .iter()
            .find(|c| c.group == group && c.metric == metric && c.method == method)
    }

    fn cell_text(&self, group: &str, m: &MetricDef, method: &str) -> String {
        match self.cell(group, m.key, method) {
            None => "-".into(),
            Some(c) => {
                let mut s = format!(
                    "{} [{}, {}]",
                    fmt_val(c.stat.mean, m.key),
                    fmt_val(c.stat.lo, m.key),
                    fmt_val(c.stat.hi, m.key)
                );
                if let Some(p) = c.change_pct {
                    s.push_str(&format!(" ({p:+.1}%)"));
                }
                s
            }
        }
    }

    fn rows(&self, group: &str) -> (Vec<String>, Vec<Vec<String>>) {
        let mut header = vec!["metric".to_string()];
        header.extend(self.methods.iter().cloned());
        let thesis = self.by == GroupBy::None;
        if thesis {
            header.push("thesis frame".into());
            header.push("thesis temporal".into());
        }
        let mut rows = Vec::new();
        for m in &METRICS {
            let arrow = if m.higher_is_better { "↑" } else { "↓" };
            let mut row = vec![format!("{} {arrow}", m.label)];
            for method in &self.methods {
                row.push(self.cell_text(group, m, method));
            }
            if thesis {
                let (f, t) = m
                    .thesis
                    .map(|(f, t)| (fmt_val(f, m.key), fmt_val(t, m.key)))
                    .unwrap_or(("-".into(), "-".into()));
                row.push(f);
                row.push(t);
            }
            rows.push(row);
        }
        (header, rows)
    }

    pub fn render(&self, format: Format) -> String {
        let mut out = String::new();
        match format {
            Format::Json => {
                out = serde_json::to_string_pretty(&serde_json::json!({
                    "by": format!("{:?}", self.by).to_lowercase(),
                    "methods": self.methods,
                    "groups": self.groups.iter().map(|(g, n)| serde_json::json!({"group": g, "sequences": n})).collect::<Vec<_>>(),
                    "cells": self.cells,
                }))
                .unwrap();
                out.push('\n');
            }
            Format::Csv => {
                out.push_str("group,metric,method,mean,ci_lo,ci_hi,n,change_pct\n");
                for c in &self.cells {
                    let pct = c.change_pct.map(|p| format!("{p:.3}")).unwrap_or_default();
                    out.push_str(&format!(
                        "{},{},{},{},{},{},{},{}\n",
                        c.group, c.metric, c.method, c.stat.mean, c.stat.lo, c.stat.hi, c.stat.n, pct
                    ));
                }
            }
            Format::Table | Format::Markdown => {
                for (g, n) in &self.groups {
                    let (header, rows) = self.rows(g);
                    let mut title = match self.by {
                        GroupBy::None => format!("All sequences ({n})"),
                        by => format!("{}: {g} ({n} sequences)", format!("{by:?}").to_lowercase()),
                    };
                    if let Some((_, note)) = self.notes.iter().find(|(k, _)| k == g) {
                        title.push_str(&format!("; {note}"));
                    }
                    if format == Format::Markdown {
                        out.push_str(&format!(
                            "### {title}\n\n| {} |\n|{}|\n",
                            header.join(" | "),
                            vec!["---"; header.len()].join("|")
                        ));
                        for r in &rows {
                            out.push_str(&format!("| {} |\n", r.join(" | ")));
                        }
                    } else {
                        out.push_str(&format!("{title}\n"));
                        let widths: Vec<usize> = (0..header.len())
                            .map(|i| {
                                rows.iter()
                                    .map(|r| r[i].chars().count())
                                    .chain([header[i].chars().count()])
                                    .max()
                                    .unwrap()
                            })
                            .collect();
                        let line = |cells: &[String]| {
                            cells
                                .iter()
                                .zip(&widths)
                                .map(|(c, w)| format!("{c:<w$}", w = *w))
                                .collect::<Vec<_>>()
                                .join("  ")
                                .trim_end()
                                .to_string()
                        };
                        out.push_str(&line(&header));
                        out.push('\n');
                        for r in &rows {
                            out.push_str(&line(r));
                            out.push('\n');
                        }
                    }
                    out.push('\n');
                }
                out.push_str("Mean [95% bootstrap CI over sequences] (change vs the first column). TC = the thesis's temporal consistency, which rewards frozen output; read it beside TC vs target and warping error.\n");
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bootstrap_interval_brackets_the_mean_and_collapses_for_constants() {
        let s = bootstrap_mean(&[1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
        assert_eq!(s.mean, 3.0);
        assert!(s.lo < 3.0 && s.hi > 3.0 && s.lo >= 1.0 && s.hi <= 5.0);
        let c = bootstrap_mean(&[0.5; 7]).unwrap();
        assert_eq!((c.lo, c.hi), (0.5, 0.5));
        assert!(bootstrap_mean(&[]).is_none());
    }

    fn rec(seq: &str, scene: Option<&str>, saturated: f64, recoverable_8: f64, psnr: f64) -> SequenceRecord {
        SequenceRecord {
            dataset_id: "d".into(),
            method: "identity".into(),
            method_id: "identity".into(),
            sequence: seq.into(),
            object_id: seq.into(),
            material: spade_core::dataset::MaterialClass::Other,
            motion_deg: 20.0,
            frames: 4,
            psnr,
            psnr_infinite_frames: 0,
            ssim: 0.9,
            temporal_consistency: None,
            temporal_consistency_vs_target: None,
            warping_error: None,
            highlight_error: None,
            ms_per_frame: 1.0,
            scene: scene.map(String::from),
            glare: scene.map(|_| spade_core::dataset::GlareStats {
                saturated,
                recoverable_4: recoverable_8 / 2.0,
                recoverable_8,
                mean_highlight_px: 10.0,
                frames_to_uncover: None,
            }),
            split: None,
        }
    }

    #[test]
    fn scene_and_glare_groups_come_in_bin_order_with_their_glare_in_the_title() {
        let rs = vec![
            rec("a", Some("print"), 0.05, 0.9, 20.0),
            rec("b", Some("print"), 0.03, 0.2, 22.0),
            rec("c", Some("screen"), 0.001, 0.0, 30.0),
            rec("m", None, 0.0, 0.0, 25.0),
        ];
        let by_glare = build(&rs, GroupBy::Glare);
        let names: Vec<&str> = by_glare.groups.iter().map(|(g, _)| g.as_str()).collect();
        assert_eq!(
            names,
            [
                "no glare",
                "glare, <50% recoverable",
                "glare, >=50% recoverable",
                "no glare statistics (SPADE-mini)"
            ]
        );
        let by_scene = build(&rs, GroupBy::Scene);
        let md = by_scene.render(Format::Markdown);
        assert!(
            md.contains("scene: print (2 sequences); 4.00% of the object saturated, 55% of that recoverable within ±8 frames"),
            "{md}"
        );
        assert!(
            md.contains("scene: no scene family (SPADE-mini) (1 sequences)\n"),
            "no glare note without statistics: {md}"
        );
    }
}
