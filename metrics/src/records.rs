//! The results files `spade-report eval` writes and the tables read: per-frame and per-sequence
//! records as JSONL, keyed by dataset id and method id.
//!
//! Layout: `RESULTS/<dataset_id>/<method>.jsonl`; each sequence is appended as one block (its
//! frame records, then its sequence record) once it is complete.

use crate::score::{FrameScore, SequenceScore, de_f64_inf, ser_f64_inf};
use serde::{Deserialize, Serialize};
use spade_core::dataset::{MaterialClass, SequenceEntry};
use std::path::{Path, PathBuf};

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
