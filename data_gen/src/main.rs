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
    /// Render paired specular/diffuse sequences with Blender (resumes, retrying failed renders; shardable).
    Render {
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        settings: SettingsArgs,
        /// I/N, or N with I from SLURM_ARRAY_TASK_ID / JOB_COMPLETION_INDEX.
        #[arg(long)]
        shard: Option<String>,
        /// Render only the sequences the plan puts in this split (train, val, test, heldout): a
        /// test split to evaluate on without the training set; the rest renders on a later run
        /// without the flag.
        #[arg(long)]
        split: Option<String>,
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
    let mut by_scene: BTreeMap<String, usize> = BTreeMap::new();
    let mut frames = 0;
    for s in &m.sequences {
        *by_material.get_mut(s.material.label()).unwrap() += 1;
        *by_motion.get_mut(s.motion_bin()?.label()).unwrap() += 1;
        *by_split.entry(format!("{:?}", s.split).to_lowercase()).or_default() += 1;
        if let Some(sc) = &s.scene {
            *by_scene.entry(sc.clone()).or_default() += 1;
        }
        frames += s.frames;
    }
    let glare = glare_summary(&m);
    if json {
        let mut v = serde_json::json!({"dataset_id": m.dataset_id, "sequences": m.sequences.len(), "frames": frames,
            "by_split": by_split, "by_material": by_material, "by_motion": by_motion});
        if !by_scene.is_empty() {
            v["by_scene"] = serde_json::json!(by_scene);
            v["glare"] = serde_json::json!(glare);
        }
        println!("{v}");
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
        if !by_scene.is_empty() {
            println!("  scene:    {by_scene:?}");
            println!(
                "  glare (saturated: every channel 255 on the object in the clean input; recoverable: unsaturated in a frame within +-k along the exact flow):"
            );
            println!(
                "    split     seqs  >=1% sat  of those >=50% rec. within 8  mean sat  mean rec4  mean rec8  mean size px  median frames to uncover"
            );
            for g in &glare {
                println!(
                    "    {:<8} {:>5}  {:>8}  {:>29}  {:>7.2}%  {:>9.2}  {:>9.2}  {:>12.1}  {:>24}",
                    g.split,
                    g.sequences,
                    format!("{} ({:.0}%)", g.glare_1pct, 100.0 * g.glare_1pct as f64 / g.sequences.max(1) as f64),
                    format!(
                        "{} ({:.0}%)",
                        g.recoverable_half_8,
                        100.0 * g.recoverable_half_8 as f64 / g.glare_1pct.max(1) as f64
                    ),
                    100.0 * g.mean_saturated,
                    g.mean_recoverable_4,
                    g.mean_recoverable_8,
                    g.mean_size_px,
                    g.median_frames_to_uncover.map_or("-".into(), |v| format!("{v:.0}"))
                );
            }
        }
    }
    Ok(())
}

/// Per split (and "all"): how many sequences have at least 1% of the object saturated, how many
/// of those have at least half of it recoverable within +-8 frames, and the means.
#[derive(serde::Serialize)]
struct GlareRow {
    split: String,
    sequences: usize,
    glare_1pct: usize,
    recoverable_half_8: usize,
    mean_saturated: f64,
    mean_recoverable_4: f64,
    mean_recoverable_8: f64,
    mean_size_px: f64,
    median_frames_to_uncover: Option<f64>,
}

fn glare_summary(m: &Manifest) -> Vec<GlareRow> {
    let mut splits: Vec<String> = m.sequences.iter().map(|s| format!("{:?}", s.split).to_lowercase()).collect();
    splits.sort();
    splits.dedup();
    splits.push("all".into());
    splits
        .into_iter()
        .filter_map(|sp| {
            let gs: Vec<&spade_core::dataset::GlareStats> = m
                .sequences
                .iter()
                .filter(|s| sp == "all" || format!("{:?}", s.split).to_lowercase() == sp)
                .filter_map(|s| s.glare.as_ref())
                .collect();
            if gs.is_empty() {
                return None;
            }
            let n = gs.len() as f64;
            let glare: Vec<_> = gs.iter().filter(|g| g.saturated >= 0.01).collect();
            let mut unc: Vec<f64> = glare.iter().filter_map(|g| g.frames_to_uncover).collect();
            unc.sort_by(f64::total_cmp);
            Some(GlareRow {
                split: sp,
                sequences: gs.len(),
                glare_1pct: glare.len(),
                recoverable_half_8: glare.iter().filter(|g| g.recoverable_8 >= 0.5).count(),
                mean_saturated: gs.iter().map(|g| g.saturated).sum::<f64>() / n,
                mean_recoverable_4: gs.iter().map(|g| g.recoverable_4).sum::<f64>() / n,
                mean_recoverable_8: gs.iter().map(|g| g.recoverable_8).sum::<f64>() / n,
                mean_size_px: gs.iter().map(|g| g.mean_highlight_px).sum::<f64>() / n,
                median_frames_to_uncover: (!unc.is_empty()).then(|| unc[unc.len() / 2]),
            })
        })
        .collect()
}

#[derive(clap::Args, Clone)]
struct SettingsArgs {
    /// The recipe and its defaults: mini (SPADE-mini: procedural objects and skies, 60 x 24
    /// frames at 128x128) or spade-2 (Blender's environment maps, photographs, print, glare,
    /// uncovering camera paths, camera artefacts; 24 frames at 256x256 with flow). Every other
    /// flag given overrides the preset's value.
    #[arg(long, value_enum, default_value = "mini")]
    preset: Preset,
    /// [default: 60; spade-2: 200]
    #[arg(long)]
    sequences: Option<usize>,
    /// [default: 24]
    #[arg(long)]
    frames: Option<usize>,
    /// [default: 128; spade-2: 256]
    #[arg(long)]
    res: Option<usize>,
    #[arg(long, default_value_t = 16)]
    samples: u32,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value = "same-roughness", value_parser = parse_gt)]
    gt: spade_core::dataset::GtMode,
    #[arg(long, value_enum, default_value = "cycles")]
    engine: plan::Engine,
    /// Write the exact optical flow (always on with spade-2: its glare statistics need it).
    #[arg(long)]
    flow: bool,
    #[arg(long)]
    exr: bool,
    /// Camera artefacts on the input (noise, defocus, motion blur, H.264) [default: off; spade-2: on]
    #[arg(long, value_enum)]
    artefacts: Option<OnOff>,
    /// The renders' grain: fixed (one seed for every frame and for input and target: it stays put
    /// on the screen while the scene moves) or independent (a seed per frame, another for the
    /// target) [default: fixed; spade-2: independent]
    #[arg(long, value_enum)]
    grain: Option<plan::Grain>,
    /// spade-2: the share of sequences also lit by one to three small, bright, coloured lamps
    /// (2500-10000 K) seen only in glossy reflection: glints over the surface's own colour, the
    /// target and the exposure those of the scene without them [default: 0]
    #[arg(long, default_value_t = 0.0)]
    glint_lights: f64,
    /// spade-2: the share of sequences also lit by a window: one to six large, dim, upright panes
    /// (2700-7500 K) seen only in glossy reflection: a soft sheet of light over the surface, mostly
    /// unclipped, the target and the exposure those of the scene without it [default: 0]
    #[arg(long, default_value_t = 0.0)]
    window_lights: f64,
    /// mini: the share of sequences whose object is a glazed cup or bowl, white inside and coloured
    /// outside (one in five white all over): the lit white insides and rims of real crockery
    /// [default: 0]
    #[arg(long, default_value_t = 0.0)]
    white_glaze: f64,
    /// Folder of object files (.blend, .obj, .glb, .gltf, .fbx) to use instead of the procedural library.
    #[arg(long)]
    assets: Option<PathBuf>,
    /// Folder of environment maps (.hdr, .exr) to light scenes with instead of procedural skies
    /// (spade-2: beside Blender's own).
    #[arg(long)]
    hdri: Option<PathBuf>,
    /// spade-2: the environment maps [default: the studio-light worlds of the installed Blender]
    #[arg(long)]
    worlds: Option<PathBuf>,
    /// spade-2: photographs for albedo [default: /usr/share/backgrounds/mate/nature, Debian's mate-backgrounds]
    #[arg(long)]
    photos: Option<PathBuf>,
    /// spade-2: fonts for generated print (.ttf, .otf, searched recursively) [default: /usr/share/fonts]
    #[arg(long)]
    fonts: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Preset {
    Mini,
    #[value(name = "spade-2")]
    Spade2,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum OnOff {
    On,
    Off,
}

/// Where Blender keeps its studio-light worlds: beside a system install, or in the versioned
/// folder next to an unpacked binary.
fn blender_worlds(blender: &std::path::Path) -> Option<PathBuf> {
    let mut candidates = vec![PathBuf::from("/usr/share/blender/datafiles/studiolights/world")];
    let bin = which(blender)?;
    if let Some(dir) = bin.parent()
        && let Ok(rd) = std::fs::read_dir(dir)
    {
        for e in rd.flatten() {
            candidates.push(e.path().join("datafiles/studiolights/world"));
        }
    }
    if let Ok(rd) = std::fs::read_dir("/usr/share/blender") {
        for e in rd.flatten() {
            candidates.push(e.path().join("datafiles/studiolights/world"));
        }
    }
    candidates.into_iter().find(|c| c.is_dir())
}

fn which(p: &std::path::Path) -> Option<PathBuf> {
    if p.components().count() > 1 {
        return std::fs::canonicalize(p).ok();
    }
    std::env::var_os("PATH")?
        .to_str()?
        .split(':')
        .map(|d| std::path::Path::new(d).join(p))
        .find(|c| c.is_file())
        .and_then(|c| std::fs::canonicalize(c).ok())
}

fn list_recursive(dir: &std::path::Path, exts: &[&str], out: &mut Vec<String>) -> anyhow::Result<()> {
    for e in std::fs::read_dir(dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))? {
        let p = e?.path();
        if p.is_dir() {
            list_recursive(&p, exts, out)?;
        } else if p
            .extension()
            .and_then(|x| x.to_str())
            .is_some_and(|x| exts.contains(&x.to_ascii_lowercase().as_str()))
        {
            out.push(std::fs::canonicalize(&p)?.to_string_lossy().into_owned());
        }
    }
    Ok(())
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
    fn settings(&self, blender: &std::path::Path) -> anyhow::Result<plan::Settings> {
        let spade2 = self.preset == Preset::Spade2;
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
        let (mut worlds, mut photos, mut fonts, mut sources) = (vec![], vec![], vec![], vec![]);
        if spade2 {
            let wdir = match &self.worlds {
                Some(d) => d.clone(),
                None => blender_worlds(blender).ok_or_else(|| {
                    anyhow::anyhow!(
                        "--preset spade-2: found no studio-light worlds of {} (datafiles/studiolights/world); pass --worlds DIR",
                        blender.display()
                    )
                })?,
            };
            worlds = list_files(&wdir, &["exr", "hdr"], "environment map")?;
            let licence = std::fs::read_to_string(wdir.join("license.txt")).unwrap_or_else(|_| "see the folder".into());
            sources.push(plan::Source {
                pool: "worlds".into(),
                origin: format!("{} (Blender's studio-light worlds)", wdir.display()),
                licence: licence.split_whitespace().collect::<Vec<_>>().join(" "),
                files: worlds.len(),
            });
            let pdir = self.photos.clone().unwrap_or_else(|| "/usr/share/backgrounds/mate/nature".into());
            photos = list_files(&pdir, &["jpg", "jpeg", "png"], "photograph").map_err(|e| {
                e.context("--preset spade-2 needs photographs: `scripts/bootstrap.sh full` installs Debian's mate-backgrounds, or pass --photos DIR")
            })?;
            sources.push(plan::Source {
                pool: "photos".into(),
                origin: if self.photos.is_some() {
                    pdir.display().to_string()
                } else {
                    format!("{} (Debian package mate-backgrounds)", pdir.display())
                },
                licence: if self.photos.is_some() {
                    "the user's".into()
                } else {
                    "GPL-2+ (/usr/share/doc/mate-backgrounds/copyright)".into()
                },
                files: photos.len(),
            });
            let fdir = self.fonts.clone().unwrap_or_else(|| "/usr/share/fonts".into());
            list_recursive(&fdir, &["ttf", "otf"], &mut fonts)?;
            fonts.sort();
            anyhow::ensure!(
                !fonts.is_empty(),
                "{}: no fonts (.ttf, .otf) for print; pass --fonts DIR",
                fdir.display()
            );
            sources.push(plan::Source {
                pool: "fonts".into(),
                origin: fdir.display().to_string(),
                licence: "each font's own (Debian fonts-dejavu-core: Bitstream Vera; fonts-liberation2: OFL-1.1; fonts-freefont-ttf: GPL-3+ with font exception)".into(),
                files: fonts.len(),
            });
        }
        for (flag, share) in [("--glint-lights", self.glint_lights), ("--window-lights", self.window_lights)] {
            anyhow::ensure!(
                share.is_finite() && (0.0..=1.0).contains(&share),
                "{flag} {share}: a share of the sequences, between 0 (none) and 1"
            );
            anyhow::ensure!(
                spade2 || share == 0.0,
                "{flag}: only with --preset spade-2 (SPADE-mini's plans have no place for it)"
            );
        }
        anyhow::ensure!(
            self.white_glaze.is_finite() && (0.0..=1.0).contains(&self.white_glaze),
            "--white-glaze {}: a share of the sequences, between 0 (none) and 1",
            self.white_glaze
        );
        anyhow::ensure!(
            !spade2 || self.white_glaze == 0.0,
            "--white-glaze: only with the mini preset (SPADE-2 plans its own scene families)"
        );
        Ok(plan::Settings {
            sequences: self.sequences.unwrap_or(if spade2 { 200 } else { 60 }),
            frames: self.frames.unwrap_or(24),
            res: self.res.unwrap_or(if spade2 { 256 } else { 128 }),
            samples: self.samples,
            seed: self.seed,
            gt: self.gt,
            engine: self.engine,
            flow: self.flow || spade2,
            exr: self.exr,
            fps: 30,
            keyframes: 16,
            assets,
            hdris,
            recipe: if spade2 { plan::Recipe::Spade2 } else { plan::Recipe::Mini },
            artefacts: self.artefacts.map_or(spade2, |a| a == OnOff::On),
            grain: self
                .grain
                .unwrap_or(if spade2 { plan::Grain::Independent } else { plan::Grain::Fixed }),
            worlds,
            photos,
            fonts,
            sources,
            glint_lights: self.glint_lights,
            window_lights: self.window_lights,
            white_glaze: self.white_glaze,
        })
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Ctrl-C and SIGTERM: Blender is stopped, the unfinished sequence removed, the manifest kept.
    let _ = ctrlc::set_handler(spade_core::interrupt::request);
    let r = match cli.cmd {
        Cmd::Check { dir, json } => check(dir, json),
        Cmd::Render {
            out,
            settings,
            shard,
            split,
            blender,
            timeout,
            quiet,
        } => (|| {
            let shard = shard.as_deref().map(render::parse_shard).transpose()?.unwrap_or((0, 1));
            let only = split
                .as_deref()
                .map(|s| {
                    s.parse::<spade_core::dataset::Split>()
                        .map_err(|e| anyhow::anyhow!("--split {s}: {e}"))
                })
                .transpose()?;
            let job = render::RenderJob {
                out,
                settings: settings.settings(&blender)?,
                shard,
                only,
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
            .settings(std::path::Path::new("blender"))
            .and_then(|s| Ok(plan::plan(&s, index)?))
            .map(|p| println!("{}", serde_json::to_string_pretty(&p).unwrap())),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if matches!(e.downcast_ref(), Some(render::RenderError::Interrupted)) => {
            eprintln!("spade-datagen: interrupted; the finished sequences are kept, the same command resumes");
            ExitCode::from(130)
        }
        Err(e) => {
            eprintln!("spade-datagen: error: {}", spade_core::error::describe(e.as_ref()));
            ExitCode::from(2)
        }
    }
}
