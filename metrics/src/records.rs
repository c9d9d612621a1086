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
    /// SPADE-2: the sequence's scene family and glare statistics, from the manifest.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub glare: Option<spade_core::dataset::GlareStats>,
    /// The split the sequence belongs to, from the manifest. Absent from older results files.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub split: Option<spade_core::dataset::Split>,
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
            scene: seq.scene.clone(),
            glare: seq.glare.clone(),
            split: Some(seq.split),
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

/// A results file as read: its complete blocks (each sequence's frame records, then its sequence
/// record), and what follows the last complete block, if anything (an interrupted write).
#[derive(Debug, Clone, PartialEq)]
pub struct RecordsFile {
    pub records: Vec<Record>,
    /// Bytes of the file that hold the complete blocks.
    pub complete_bytes: usize,
    /// What comes after them: a torn line, or frame records whose sequence record never came.
    pub incomplete: Option<Incomplete>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Incomplete {
    /// 1-based line where the incomplete tail starts.
    pub line: usize,
    pub bytes: usize,
    /// The sequence whose block it was, when a line of it parses.
    pub sequence: Option<String>,
}

/// Read a results file, separating complete blocks from an incomplete tail (a run killed while
/// appending). A malformed line anywhere but the tail is an error naming the line.
pub fn read_records_file(path: &Path) -> anyhow::Result<RecordsFile> {
    let text = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let mut records = Vec::new();
    let mut pending: Vec<Record> = Vec::new();
    let (mut offset, mut complete_bytes, mut tail_line) = (0usize, 0usize, None::<usize>);
    let mut tail_seq = None;
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    for (i, raw) in lines.iter().enumerate() {
        offset += raw.len();
        let line = raw.trim_end_matches('\n');
        if line.trim().is_empty() {
            if pending.is_empty() {
                complete_bytes = offset;
            }
            continue;
        }
        let last = i + 1 == lines.len();
        match serde_json::from_str::<Record>(line) {
            Ok(Record::Sequence(s)) if raw.ends_with('\n') || !last => {
                if let Some(Record::Frame(f)) = pending.iter().find(|r| matches!(r, Record::Frame(f) if f.sequence != s.sequence)) {
                    anyhow::bail!(
                        "{}: line {}: sequence record of {} after frame records of {}",
                        path.display(),
                        i + 1,
                        s.sequence,
                        f.sequence
                    );
                }
                records.append(&mut pending);
                records.push(Record::Sequence(s));
                complete_bytes = offset;
                tail_line = None;
                tail_seq = None;
            }
            Ok(Record::Frame(f)) if raw.ends_with('\n') || !last => {
                if pending.is_empty() {
                    tail_line = Some(i + 1);
                    tail_seq = Some(f.sequence.clone());
                }
                pending.push(Record::Frame(f));
            }
            // The last line without its newline: cut while written.
            Ok(_) | Err(_) if last && !raw.ends_with('\n') => {
                tail_line.get_or_insert(i + 1);
            }
            Ok(_) => unreachable!("a complete line is matched above"),
            Err(e) => anyhow::bail!("{}: line {}: {e}", path.display(), i + 1),
        }
    }
    let incomplete = (complete_bytes < text.len()).then(|| Incomplete {
        line: tail_line.unwrap_or(text[..complete_bytes].lines().count() + 1),
        bytes: text.len() - complete_bytes,
        sequence: tail_seq,
    });
    Ok(RecordsFile {
        records,
        complete_bytes,
        incomplete,
    })
}

/// Read every record of a results file. An incomplete tail (a run killed while writing) is
/// refused, naming the file, the line and the sequence, and saying how to repair it: tables over a
/// silently different set of sequences would carry the same title.
pub fn read_records(path: &Path) -> anyhow::Result<Vec<Record>> {
    let f = read_records_file(path)?;
    if let Some(t) = &f.incomplete {
        anyhow::bail!(
            "{}: line {} onwards ({} bytes{}) is an incomplete block, left by an interrupted run; rerun the same `spade-report eval` (it removes the block and evaluates that sequence again) or delete those lines",
            path.display(),
            t.line,
            t.bytes,
            t.sequence.as_ref().map(|s| format!(", sequence {s}")).unwrap_or_default()
        );
    }
    Ok(f.records)
}
