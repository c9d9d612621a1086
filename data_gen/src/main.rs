//! spade-datagen: renders paired specular/diffuse videos with Blender (`render`, `merge`, `plan`,
//! `check`); the work is the library's (`spade_datagen::plan`, `spade_datagen::render`).

use clap::{Parser, Subcommand};
use spade_core::dataset::{Manifest, MaterialClass, MotionBin};
use spade_datagen::{plan, render};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "spade-datagen", version, about = "Paired specular/diffuse video datasets")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Render paired specular/diffuse sequences with Blender (resumes; shardable).
    Render {
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        settings: SettingsArgs,
        /// I/N, or N with I from SLURM_ARRAY_TASK_ID / JOB_COMPLETION_INDEX.
        #[arg(long)]
        shard: Option<String>,
        #[arg(long, default_value = "blender")]
        blender: PathBuf,
        /// Seconds one sequence may take in Blender before it is killed and recorded as failed.
        #[arg(long, default_value_t = 1800)]
        timeout: u64,
        #[arg(long, short)]
        quiet: bool,
    },
    /// Merge shard manifests (and shard folders) into the first folder's manifest.json.
    Merge { dirs: Vec<PathBuf> },
    /// Print the scene plan of one sequence as JSON (what `render` hands to Blender).
    Plan {
        #[arg(long, default_value_t = 0)]
        index: usize,
        #[command(flatten)]
        settings: SettingsArgs,
    },
    /// Validate a dataset and print counts by material and camera-motion bin.
    Check {
        dir: PathBuf,
        #[arg(long)]
        json: bool,
    },
}

fn check(dir: PathBuf, json: bool) -> anyhow::Result<()> {
    let m = Manifest::load(&dir)?;
    m.check_files(&dir)?;
    let mut by_material: BTreeMap<&str, usize> = MaterialClass::ALL.iter().map(|c| (c.label(), 0)).collect();
    let mut by_motion: BTreeMap<&str, usize> = MotionBin::ALL.iter().map(|b| (b.label(), 0)).collect();
    let mut by_split: BTreeMap<String, usize> = BTreeMap::new();
    let mut frames = 0;
    for s in &m.sequences {
        *by_material.get_mut(s.material.label()).unwrap() += 1;
        *by_motion.get_mut(s.motion_bin()?.label()).unwrap() += 1;
        *by_split.entry(format!("{:?}", s.split).to_lowercase()).or_default() += 1;
        frames += s.frames;
    }
    if json {
        println!(
            "{}",
            serde_json::json!({"dataset_id": m.dataset_id, "sequences": m.sequences.len(), "frames": frames,
                "by_split": by_split, "by_material": by_material, "by_motion": by_motion})
        );
    } else {
        println!(
            "{}: {} sequences, {} frames, all files present",
            dir.display(),
            m.sequences.len(),
            frames
        );
        println!("  split:    {by_split:?}");
        println!("  material: {by_material:?}");
        println!("  motion:   {by_motion:?}");
    }
    Ok(())
}

#[derive(clap::Args, Clone)]
struct SettingsArgs {
    #[arg(long, default_value_t = 60)]
    sequences: usize,
    #[arg(long, default_value_t = 24)]
    frames: usize,
    #[arg(long, default_value_t = 128)]
    res: usize,
    #[arg(long, default_value_t = 16)]
    samples: u32,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value = "same-roughness", value_parser = parse_gt)]
    gt: spade_core::dataset::GtMode,
    #[arg(long, value_enum, default_value = "cycles")]
    engine: plan::Engine,
    #[arg(long)]
    flow: bool,
    #[arg(long)]
    exr: bool,
    /// Folder of object files (.blend, .obj, .glb, .gltf, .fbx) to use instead of the procedural library.
    #[arg(long)]
    assets: Option<PathBuf>,
    /// Folder of environment maps (.hdr, .exr) to light scenes with instead of procedural skies.
    #[arg(long)]
    hdri: Option<PathBuf>,
}

/// Sorted absolute paths of the files in `dir` with one of `exts`; an empty result is an error.
fn list_files(dir: &std::path::Path, exts: &[&str], what: &str) -> anyhow::Result<Vec<String>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))? {
        let p = e?.path();
        let ext = p
            .extension()
            .and_then(|x| x.to_str())
            .map(|x| x.to_ascii_lowercase())
            .unwrap_or_default();
        if exts.contains(&ext.as_str()) {
            out.push(std::fs::canonicalize(&p)?.to_string_lossy().into_owned());
        }
    }
    out.sort();
    anyhow::ensure!(!out.is_empty(), "{}: no {what} files ({})", dir.display(), exts.join(", "));
    Ok(out)
}

fn parse_gt(s: &str) -> Result<spade_core::dataset::GtMode, String> {
    serde_json::from_value(serde_json::Value::String(s.into()))
        .map_err(|_| format!("unknown ground-truth mode `{s}` (same-roughness, thesis or passes)"))
}

impl SettingsArgs {
    fn settings(&self) -> anyhow::Result<plan::Settings> {
        let assets = self
            .assets
            .as_deref()
            .map(|d| list_files(d, &["blend", "obj", "glb", "gltf", "fbx"], "object"))
            .transpose()?
            .unwrap_or_default();
        let hdris = self
            .hdri
            .as_deref()
            .map(|d| list_files(d, &["hdr", "exr"], "environment map"))
            .transpose()?
            .unwrap_or_default();
        Ok(plan::Settings {
            sequences: self.sequences,
            frames: self.frames,
            res: self.res,
            samples: self.samples,
            seed: self.seed,
            gt: self.gt,
            engine: self.engine,
            flow: self.flow,
            exr: self.exr,
            fps: 30,
            keyframes: 16,
            assets,
            hdris,
        })
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let r = match cli.cmd {
        Cmd::Check { dir, json } => check(dir, json),
        Cmd::Render {
            out,
            settings,
            shard,
            blender,
            timeout,
            quiet,
        } => (|| {
            let shard = shard.as_deref().map(render::parse_shard).transpose()?.unwrap_or((0, 1));
            let job = render::RenderJob {
                out,
                settings: settings.settings()?,
                shard,
                blender,
                timeout: std::time::Duration::from_secs(timeout),
                quiet,
            };
            let s = render::render(&job)?;
            eprintln!(
                "spade-datagen: {} rendered, {} skipped (already done), {} failed; {} frames in {:.0} s ({:.2} s/frame)",
                s.rendered,
                s.skipped,
                s.failed,
                s.frames,
                s.seconds,
                s.seconds / s.frames.max(1) as f64
            );
            Ok(())
        })(),
        Cmd::Merge { dirs } => {
            render::merge(&dirs).map(|m| eprintln!("spade-datagen: merged {} sequences into {}", m.sequences.len(), dirs[0].display()))
        }
        Cmd::Plan { index, settings } => settings
            .settings()
            .and_then(|s| Ok(plan::plan(&s, index)?))
            .map(|p| println!("{}", serde_json::to_string_pretty(&p).unwrap())),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("spade-datagen: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
