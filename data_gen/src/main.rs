//! spade-datagen: renders paired specular/diffuse videos with Blender.
//!
//! In this build only `check` exists (dataset validation); `render` and `merge` land with issue 3.

use clap::{Parser, Subcommand};
use spade_core::dataset::{Manifest, MaterialClass, MotionBin};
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    let r = match cli.cmd {
        Cmd::Check { dir, json } => check(dir, json),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("spade-datagen: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
