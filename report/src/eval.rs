//! `spade-report eval`: run methods over a dataset split through the product's own pipeline and
//! cache per-frame and per-sequence results (`spade_metrics::records`), so that reports are
//! regenerated without rerunning and an interrupted evaluation resumes where it stopped.

use spade_core::dataset::{Manifest, Split};
use spade_core::flow::Flow;
use spade_core::folder::ImageFolder;
use spade_infer::methods::{Method, MethodKind};
use spade_infer::pipeline::{self, RunError, RunOptions};
use spade_metrics::SsimKind;
use spade_metrics::records::{FrameRecord, Record, SequenceRecord, read_records_file, results_file};
use spade_metrics::score::SequenceScorer;
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

pub struct EvalOptions {
    pub split: Split,
    pub ssim: SsimKind,
    pub quiet: bool,
    /// Temporal methods: window and overlap (frame methods ignore them).
    pub window: usize,
    pub overlap: usize,
    /// Also write each output frame as PNG (16-bit) to DIR/SEQUENCE/NNNN.png, for the sequences
    /// evaluated in this run (those already in the results file are skipped, as for scoring).
    pub frames_out: Option<PathBuf>,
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
    // The file's complete blocks; each finished sequence rewrites the file with its block added,
    // under a temporary name renamed into place, so the file only ever holds complete blocks.
    let mut content = String::new();
    if file.exists() {
        let f = read_records_file(&file)?;
        let text = std::fs::read_to_string(&file).map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
        content = text[..f.complete_bytes].to_string();
        if let Some(t) = &f.incomplete {
            spade_core::atomic::write_atomic(&file, content.as_bytes())?;
            eprintln!(
                "eval {name}: {}: removed an incomplete block from line {} ({} bytes{}), left by an interrupted run; evaluating it again",
                file.display(),
                t.line,
                t.bytes,
                t.sequence.as_ref().map(|s| format!(", sequence {s}")).unwrap_or_default()
            );
        }
        for r in f.records {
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
        // Aligned methods get the sequence's exact flow; only an oracle (a fusion stage trained on
        // it, or labelled aligned-exact) uses it, the others ignore it.
        let exact = match &flows {
            Some(f) if method.kind() == MethodKind::Aligned => Some(f.files().iter().map(Flow::read).collect::<Result<Vec<_>, _>>()?),
            _ => None,
        };
        method.set_exact_flow(exact.clone());
        let mut src = (0..inputs.len()).map(|i| inputs.read(i));
        let run_opts = RunOptions {
            window: opts.window,
            overlap: opts.overlap,
            skip_clean: None,
            ..Default::default()
        };
        let frames_dir = opts.frames_out.as_ref().map(|d| d.join(&seq.id));
        if let Some(d) = &frames_dir {
            std::fs::create_dir_all(d).map_err(|e| anyhow::anyhow!("{}: {e}", d.display()))?;
        }
        let summary = pipeline::run(&mut src, method, &run_opts, &AtomicBool::new(false), &mut |e| {
            let i = e.index as usize;
            if let Some(d) = &frames_dir {
                let path = d.join(format!("{:04}.png", i + 1));
                spade_core::image_io::write_png(&path, &e.output, spade_core::image_io::PngDepth::Sixteen)
                    .map_err(|err| RunError::Io(format!("{}: {err}", path.display())))?;
            }
            let target = targets.read(i).map_err(|err| RunError::Io(err.to_string()))?;
            // Read once per sequence where the method was handed it already.
            let flow = match &exact {
                Some(v) => v.get(i).cloned(),
                None => flows
                    .as_ref()
                    .map(|f| Flow::read(&f.files()[i]))
                    .transpose()
                    .map_err(|err| RunError::Io(err.to_string()))?,
            };
            let fs = scorer
                .push(e.output, target, Some(e.input), flow)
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
        content.push_str(&block);
        spade_core::atomic::write_atomic(&file, content.as_bytes())?;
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
