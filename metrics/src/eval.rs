//! `spade-report eval`: run methods over a dataset split and cache per-frame and per-sequence
//! results as JSONL, keyed by dataset id and method id, so that reports are regenerated without
//! rerunning and an interrupted evaluation resumes where it stopped.
//!
//! Layout: `RESULTS/<dataset_id>/<method>.jsonl`; each sequence is appended as one block (its
//! frame records, then its sequence record) once it is complete.

use crate::SsimKind;
use crate::score::{FrameScore, SequenceScore, SequenceScorer, de_f64_inf, ser_f64_inf};
use serde::{Deserialize, Serialize};
use spade_core::dataset::{Manifest, MaterialClass, SequenceEntry, Split};
use spade_core::flow::Flow;
use spade_core::folder::ImageFolder;
use spade_infer::methods::Method;
use spade_infer::pipeline::{self, RunError, RunOptions};
use std::collections::HashSet;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// One line of a results file per frame: the frame's scores (written flat, as before the type
/// was shared with the scorer) and the method's time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameRecord {
    pub sequence: String,
    #[serde(flatten)]
    pub score: FrameScore,
    /// Milliseconds the method took for this frame (decode and scoring excluded).
    pub ms: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceRecord {
    pub dataset_id: String,
    pub method: String,
    pub method_id: String,
    pub sequence: String,
    pub object_id: String,
    pub material: MaterialClass,
    pub motion_deg: f64,
    pub frames: usize,
    #[serde(serialize_with = "ser_f64_inf", deserialize_with = "de_f64_inf")]
    pub psnr: f64,
    pub psnr_infinite_frames: usize,
    pub ssim: f64,
    pub temporal_consistency: Option<f64>,
    pub temporal_consistency_vs_target: Option<f64>,
    pub warping_error: Option<f64>,
    pub highlight_error: Option<f64>,
    pub ms_per_frame: f64,
}

impl SequenceRecord {
    /// The record of `method` = (name, id) on dataset entry `seq`, from its finished scores.
    pub fn new(dataset_id: &str, method: (&str, &str), seq: &SequenceEntry, s: &SequenceScore, ms_per_frame: f64) -> Self {
        SequenceRecord {
            dataset_id: dataset_id.to_string(),
            method: method.0.to_string(),
            method_id: method.1.to_string(),
            sequence: seq.id.clone(),
            object_id: seq.object_id.clone(),
            material: seq.material,
            motion_deg: seq.motion_deg,
            frames: s.frames,
            psnr: s.psnr,
            psnr_infinite_frames: s.psnr_infinite_frames,
            ssim: s.ssim,
            temporal_consistency: s.temporal_consistency,
            temporal_consistency_vs_target: s.temporal_consistency_vs_target,
            warping_error: s.warping_error,
            highlight_error: s.highlight_error,
            ms_per_frame,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Record {
    Frame(FrameRecord),
    Sequence(SequenceRecord),
}

pub fn results_file(results: &Path, dataset_id: &str, method: &str) -> PathBuf {
    results.join(dataset_id).join(format!("{method}.jsonl"))
}

/// Read every record of a results file; a torn last line (interrupted write) is ignored,
/// anything else malformed is an error naming the line.
pub fn read_records(path: &Path) -> anyhow::Result<Vec<Record>> {
    let text = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str::<Record>(line) {
            Ok(r) => out.push(r),
            Err(_) if i + 1 == lines.len() && !text.ends_with('\n') => {}
            Err(e) => anyhow::bail!("{}: line {}: {e}", path.display(), i + 1),
        }
    }
    Ok(out)
}

pub struct EvalOptions {
    pub split: Split,
    pub ssim: SsimKind,
    pub quiet: bool,
    /// Temporal methods: window and overlap (frame methods ignore them).
    pub window: usize,
    pub overlap: usize,
}

/// Evaluate one method over a split; returns the results file. Sequences already in the file are
/// skipped (resume).
pub fn eval_method(data: &Path, results: &Path, method: &mut dyn Method, opts: &EvalOptions) -> anyhow::Result<PathBuf> {
    let manifest = Manifest::load(data)?;
    let name = method.name();
    let name = name.as_str();
    let file = results_file(results, &manifest.dataset_id, name);
    std::fs::create_dir_all(file.parent().unwrap()).map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
    let mut done = HashSet::new();
    if file.exists() {
        for r in read_records(&file)? {
            if let Record::Sequence(s) = r {
                anyhow::ensure!(
                    s.method_id == method.id(),
                    "{}: holds results of `{}`, not `{}`; move it away to rerun",
                    file.display(),
                    s.method_id,
                    method.id()
                );
                done.insert(s.sequence);
            }
        }
    }
    let seqs: Vec<_> = manifest.split(opts.split).filter(|s| !done.contains(&s.id)).cloned().collect();
    for (k, seq) in seqs.iter().enumerate() {
        let dir = data.join(&seq.path);
        let inputs = ImageFolder::open(dir.join("specular"))?;
        let targets = ImageFolder::open(dir.join("diffuse"))?;
        let flows = dir.join("flow").exists().then(|| ImageFolder::open(dir.join("flow"))).transpose()?;
        anyhow::ensure!(
            inputs.len() == targets.len(),
            "{}: specular and diffuse frame counts differ",
            dir.display()
        );
        let mut scorer = SequenceScorer::new(opts.ssim);
        let mut recs: Vec<FrameRecord> = Vec::new();
        let mut src = (0..inputs.len()).map(|i| inputs.read(i));
        let run_opts = RunOptions {
            window: opts.window,
            overlap: opts.overlap,
            skip_clean: None,
        };
        let summary = pipeline::run(&mut src, method, &run_opts, &AtomicBool::new(false), &mut |e| {
            let i = e.index as usize;
            let target = targets.read(i).map_err(|err| RunError::Io(err.to_string()))?;
            let flow = flows
                .as_ref()
                .map(|f| Flow::read(&f.files()[i]))
                .transpose()
                .map_err(|err| RunError::Io(err.to_string()))?;
            let fs = scorer
                .push(e.output.clone(), target, Some(e.input), flow)
                .map_err(|err| RunError::Io(format!("{}: {err}", dir.display())))?
                .clone();
            recs.push(FrameRecord {
                sequence: seq.id.clone(),
                score: fs,
                ms: 0.0,
            });
            Ok(())
        })
        .map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
        // Windows are timed as a whole: each frame gets the sequence's mean method time.
        let total_ms = summary.method_ms;
        let mut block = String::new();
        for mut r in recs {
            r.ms = total_ms / summary.frames.max(1) as f64;
            block.push_str(&serde_json::to_string(&Record::Frame(r))?);
            block.push('\n');
        }
        let s = scorer.finish();
        let rec = Record::Sequence(SequenceRecord::new(
            &manifest.dataset_id,
            (name, &method.id()),
            seq,
            &s,
            total_ms / s.frames.max(1) as f64,
        ));
        block.push_str(&serde_json::to_string(&rec)?);
        block.push('\n');
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&file)
            .map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
        f.write_all(block.as_bytes())
            .and_then(|_| f.sync_data())
            .map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
        if !opts.quiet {
            eprintln!(
                "eval {name}: {}/{} {} ({} frames, {:.1} ms/frame)",
                k + 1,
                seqs.len(),
                seq.id,
                s.frames,
                total_ms / s.frames.max(1) as f64
            );
        }
    }
    Ok(file)
}
