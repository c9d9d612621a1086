//! Running Blender on plans and turning its EXRs into the dataset layout.
//!
//! One Blender process per sequence, with a timeout. A sequence is built in a hidden temporary
//! folder and renamed into place when complete; the manifest is rewritten atomically after each
//! one, so an interrupted run leaves a valid dataset and a rerun skips what is done.

use crate::plan::{self, ScenePlan, Settings};
use crate::{artefacts, glare, print};
use spade_core::Frame;
use spade_core::dataset::{
    CameraKey, CameraMeta, Failure, GlareStats, GtMode, Manifest, MaterialMeta, ObjectMeta, SequenceEntry, SequenceMeta,
};
use spade_core::flow::Flow;
use spade_core::image_io::{ExrPrecision, PngDepth, read_exr_channels, write_exr, write_png};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Why one sequence (or the job) could not be rendered; a sequence's reason is recorded in the
/// manifest's failures.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("--shard {0}")]
    Shard(String),
    #[error("{}: cannot run Blender ({source}); run `scripts/bootstrap.sh full` or pass --blender PATH", path.display())]
    NoBlender { path: PathBuf, source: std::io::Error },
    #[error("Blender timed out after {0} s")]
    Timeout(u64),
    #[error("Blender failed ({status}): {tail}")]
    Blender { status: String, tail: String },
    #[error("Blender wrote no blender.json: {0}")]
    NoInfo(std::io::Error),
    #[error("blender.json: {0}")]
    Info(#[from] serde_json::Error),
    #[error("generated print: {0}")]
    Print(#[from] crate::print::PrintError),
    #[error("{}: no `{channel}` channel", file.display())]
    Channel { file: PathBuf, channel: String },
    #[error("frame {frame}: Blender produced a non-finite value {value} at x={x}, y={y}, channel {c}")]
    NonFinite {
        frame: usize,
        value: f32,
        x: usize,
        y: usize,
        c: usize,
    },
    #[error("interrupted (Ctrl-C or SIGTERM)")]
    Interrupted,
    #[error(transparent)]
    Core(#[from] spade_core::Error),
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// The most that SPADE-2's auto exposure brightens a scene.
pub const MAX_GAIN: f32 = 2.5;

pub const SCENE_SCRIPT: &str = include_str!("../blender/render_scene.py");

#[derive(Clone, Debug)]
pub struct RenderJob {
    pub out: PathBuf,
    pub settings: Settings,
    /// (I, N): this process renders the indices i with i % N == I.
    pub shard: (usize, usize),
    /// Only the sequences the plan puts in this split (`None`: all).
    pub only: Option<spade_core::dataset::Split>,
    pub blender: PathBuf,
    pub timeout: Duration,
    pub quiet: bool,
}

#[derive(Debug, Default, Clone, PartialEq)]
pub struct Summary {
    pub rendered: usize,
    pub skipped: usize,
    pub failed: usize,
    pub frames: usize,
    pub seconds: f64,
}

pub fn manifest_name(shard: (usize, usize)) -> String {
    if shard.1 <= 1 {
        "manifest.json".into()
    } else {
        format!("manifest.shard-{}-of-{}.json", shard.0, shard.1)
    }
}

/// Shard from `--shard`: `I/N`, or `N` alone with I from SLURM_ARRAY_TASK_ID or
/// JOB_COMPLETION_INDEX (Slurm arrays and Kubernetes Indexed Jobs).
pub fn parse_shard(s: &str) -> Result<(usize, usize), RenderError> {
    let (i, n) = match s.split_once('/') {
        Some((i, n)) => (i.trim().to_string(), n.trim().to_string()),
        None => {
            let i = std::env::var("SLURM_ARRAY_TASK_ID")
                .or_else(|_| std::env::var("JOB_COMPLETION_INDEX"))
                .map_err(|_| RenderError::Shard(format!("{s}: give I/N, or set SLURM_ARRAY_TASK_ID or JOB_COMPLETION_INDEX")))?;
            (i, s.trim().to_string())
        }
    };
    let i: usize = i
        .parse()
        .map_err(|_| RenderError::Shard(format!("{s}: `{i}` is not a shard index")))?;
    let n: usize = n
        .parse()
        .map_err(|_| RenderError::Shard(format!("{s}: `{n}` is not a shard count")))?;
    if n == 0 || i >= n {
        return Err(RenderError::Shard(format!("{i}/{n}: the index must be below the count")));
    }
    Ok((i, n))
}

/// A setting's value for an error message: absent as `default`, long lists by their length.
fn short(v: Option<&serde_json::Value>) -> String {
    match v {
        None => "default".into(),
        Some(serde_json::Value::Array(a)) if a.len() > 3 => format!("{} entries", a.len()),
        Some(v) => v.to_string(),
    }
}

/// How a rejected plan's failure reason starts (never retried, unlike a failed render).
const PLAN_REJECTED: &str = "plan rejected: ";

fn dataset_id(s: &Settings) -> String {
    format!(
        "spade-s{}-n{}-f{}-r{}-spp{}-{}{}{}{}{}",
        s.seed,
        s.sequences,
        s.frames,
        s.res,
        s.samples,
        serde_json::to_value(s.gt).unwrap().as_str().unwrap(),
        if s.grain.is_fixed() { "" } else { "-grain-indep" },
        share_suffix("glints", s.glint_lights),
        share_suffix("windows", s.window_lights),
        share_suffix("glaze", s.white_glaze)
    )
}

/// `-NAMEshare` for a lighting share in use, nothing when it is off (older ids unchanged).
fn share_suffix(name: &str, share: f64) -> String {
    if share > 0.0 { format!("-{name}{share}") } else { String::new() }
}

fn blender_version(blender: &Path) -> Result<String, RenderError> {
    let out = Command::new(blender)
        .arg("--version")
        .output()
        .map_err(|source| RenderError::NoBlender {
            path: blender.to_path_buf(),
            source,
        })?;
    let text = String::from_utf8_lossy(&out.stdout);
    Ok(text.lines().next().unwrap_or("").trim().to_string())
}

/// Run Blender on one plan, killing it after `timeout`.
/// Whether process `pid` is running (Linux: /proc/PID exists).
fn alive(pid: u32) -> bool {
    Path::new("/proc").join(pid.to_string()).exists()
}

/// What runs that ended without cleaning up (killed) left in `out`: `.ID.part-PID` folders and
/// `.spade-work/render_scene-PID.py` scripts whose process is gone. A live process's (a shard
/// rendering into the same folder) are left alone.
fn remove_stale(out: &Path, work: &Path) {
    let pid_of = |name: &str, marker: &str, suffix: &str| -> Option<u32> {
        let rest = &name[name.rfind(marker)? + marker.len()..];
        rest.strip_suffix(suffix).unwrap_or(rest).parse().ok()
    };
    let entries = |d: &Path| -> Vec<(PathBuf, String)> {
        std::fs::read_dir(d)
            .map(|r| {
                r.flatten()
                    .map(|e| (e.path(), e.file_name().to_string_lossy().into_owned()))
                    .collect()
            })
            .unwrap_or_default()
    };
    for (path, name) in entries(out) {
        if name.starts_with('.')
            && let Some(pid) = pid_of(&name, ".part-", "")
            && !alive(pid)
        {
            let _ = std::fs::remove_dir_all(&path);
        }
    }
    for (path, name) in entries(work) {
        if name.starts_with("render_scene-")
            && let Some(pid) = pid_of(&name, "render_scene-", ".py")
            && !alive(pid)
        {
            let _ = std::fs::remove_file(&path);
        }
    }
}

fn run_blender(job: &RenderJob, script: &Path, plan_path: &Path, raw: &Path) -> Result<serde_json::Value, RenderError> {
    let mut child = Command::new(&job.blender)
        .args(["--background", "--factory-startup", "--python-exit-code", "3", "--python"])
        .arg(script)
        .arg("--")
        .arg(plan_path)
        .arg(raw)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|source| RenderError::NoBlender {
            path: job.blender.clone(),
            source,
        })?;
    let stdout = child.stdout.take().unwrap();
    let stderr = child.stderr.take().unwrap();
    let out_t = std::thread::spawn(move || std::io::read_to_string(stdout).unwrap_or_default());
    let err_t = std::thread::spawn(move || std::io::read_to_string(stderr).unwrap_or_default());
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait()? {
            break s;
        }
        if t0.elapsed() > job.timeout {
            let _ = child.kill();
            let _ = child.wait();
            return Err(RenderError::Timeout(job.timeout.as_secs()));
        }
        if spade_core::interrupt::requested() {
            let _ = child.kill();
            let _ = child.wait();
            return Err(RenderError::Interrupted);
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let (out, err) = (out_t.join().unwrap_or_default(), err_t.join().unwrap_or_default());
    if !status.success() {
        let tail: Vec<&str> = out.lines().chain(err.lines()).filter(|l| !l.starts_with("Fra:")).collect();
        let tail = tail[tail.len().saturating_sub(6)..].join(" | ");
        return Err(RenderError::Blender {
            status: status.to_string(),
            tail,
        });
    }
    let info = std::fs::read_to_string(raw.join("blender.json")).map_err(RenderError::NoInfo)?;
    Ok(serde_json::from_str(&info)?)
}

fn channel<'a>(chs: &'a BTreeMap<String, Vec<f32>>, suffix: &str, file: &Path) -> Result<&'a [f32], RenderError> {
    chs.iter()
        .find(|(k, _)| k.ends_with(suffix))
        .map(|(_, v)| v.as_slice())
        .ok_or_else(|| RenderError::Channel {
            file: file.to_path_buf(),
            channel: suffix.to_string(),
        })
}

fn rgb(chs: &BTreeMap<String, Vec<f32>>, pass: &str, w: usize, h: usize, file: &Path) -> Result<Frame, RenderError> {
    let (r, g, b) = (
        channel(chs, &format!("{pass}.R"), file)?,
        channel(chs, &format!("{pass}.G"), file)?,
        channel(chs, &format!("{pass}.B"), file)?,
    );
    let mut data = Vec::with_capacity(w * h * 3);
    for i in 0..w * h {
        data.extend_from_slice(&[r[i], g[i], b[i]]);
    }
    Ok(Frame::from_vec(w, h, data)?)
}

/// Linear light to the 8-bit sRGB the dataset stores (Blender's "Standard" view transform).
fn to_display(linear: &Frame) -> Frame {
    linear.map(|v| spade_core::frame::linear_to_srgb(v.clamp(0.0, 1.0)))
}

/// Blender's Vector pass to the spade-core flow convention (image y down): the previous-frame
/// position is (x + X, y - Y), the next-frame position (x - Z, y + W).
pub fn vector_to_flow(x: &[f32], y: &[f32], z: &[f32], w_: &[f32], w: usize, h: usize) -> Flow {
    let mut f = Flow::zeros(w, h);
    for i in 0..w * h {
        f.data[i] = [x[i], -y[i], -z[i], w_[i]];
    }
    f
}

/// Blender's EXRs to the sequence folder; SPADE-2 plans also get their glare statistics (on the
/// clean 8-bit input) and then the camera artefacts on the input. Returns the statistics and the
/// exposure gain applied.
fn convert(plan: &ScenePlan, raw: &Path, dst: &Path) -> Result<Option<(GlareStats, f64)>, RenderError> {
    for sub in ["specular", "diffuse", "mask"] {
        std::fs::create_dir_all(dst.join(sub))?;
    }
    if plan.render.flow {
        std::fs::create_dir_all(dst.join("flow"))?;
    }
    if plan.render.exr {
        std::fs::create_dir_all(dst.join("linear/specular"))?;
        std::fs::create_dir_all(dst.join("linear/diffuse"))?;
    }
    // SPADE-2 keeps the input frames until the whole clip is read (statistics, artefacts).
    let spade2 = plan.scene.is_some();
    let mut linear: Vec<(Frame, Frame)> = Vec::new();
    let mut masks: Vec<Vec<bool>> = Vec::new();
    let mut flows: Vec<Flow> = Vec::new();
    for f in 1..=plan.frames {
        let sp = raw.join(format!("specular_{f:04}.exr"));
        let (w, h, chs) = read_exr_channels(&sp)?;
        let spec = rgb(&chs, "Combined", w, h, &sp)?;
        let diff = if plan.render.gt == GtMode::Passes {
            let gd = rgb(&chs, "GlossDir", w, h, &sp)?;
            let gi = rgb(&chs, "GlossInd", w, h, &sp)?;
            let d: Vec<f32> = spec
                .data()
                .iter()
                .zip(gd.data())
                .zip(gi.data())
                .map(|((c, a), b)| (c - a - b).max(0.0))
                .collect();
            Frame::from_vec(w, h, d)?
        } else {
            let dp = raw.join(format!("diffuse_{f:04}.exr"));
            let (_, _, dchs) = read_exr_channels(&dp)?;
            rgb(&dchs, "Combined", w, h, &dp)?
        };
        if let Some((x, y, c, v)) = spec.first_non_finite().or(diff.first_non_finite()) {
            return Err(RenderError::NonFinite {
                frame: f,
                value: v,
                x,
                y,
                c,
            });
        }
        let idx = channel(&chs, "IndexOB.X", &sp)?;
        let mask: Vec<f32> = idx.iter().flat_map(|&v| [if v > 0.5 { 1.0 } else { 0.0 }; 3]).collect();
        write_png(dst.join(format!("mask/{f:04}.png")), &Frame::from_vec(w, h, mask)?, PngDepth::Eight)?;
        if plan.render.flow {
            let v = |c: &str| channel(&chs, &format!("Vector.{c}"), &sp);
            let flow = vector_to_flow(v("X")?, v("Y")?, v("Z")?, v("W")?, w, h);
            flow.write(dst.join(format!("flow/{f:04}.exr")))?;
            if spade2 {
                flows.push(flow);
            }
        }
        if spade2 {
            // Kept until the whole clip is read: exposure, statistics and artefacts need it all.
            masks.push(idx.iter().map(|&v| v > 0.5).collect());
            linear.push((spec, diff));
            continue;
        }
        write_png(dst.join(format!("specular/{f:04}.png")), &to_display(&spec), PngDepth::Eight)?;
        write_png(dst.join(format!("diffuse/{f:04}.png")), &to_display(&diff), PngDepth::Eight)?;
        if plan.render.exr {
            write_exr(dst.join(format!("linear/specular/{f:04}.exr")), &spec, ExrPrecision::Half)?;
            write_exr(dst.join(format!("linear/diffuse/{f:04}.exr")), &diff, ExrPrecision::Half)?;
        }
    }
    if !spade2 {
        return Ok(None);
    }
    // Auto exposure, as a camera meters: the target's bright object pixels (99th percentile of
    // the largest channel) land at 0.8 in linear light, times the plan's offset in stops; the
    // highlights above that clip, the diffuse surface does not.
    let mut bright: Vec<f32> = linear
        .iter()
        .zip(&masks)
        .flat_map(|((_, d), m)| {
            d.data()
                .chunks(3)
                .zip(m.iter())
                .filter(|(_, o)| **o)
                .map(|(c, _)| c[0].max(c[1]).max(c[2]))
        })
        .collect();
    let gain = if bright.is_empty() {
        1.0
    } else {
        let k = (bright.len() * 99 / 100).min(bright.len() - 1);
        let p99 = *bright.select_nth_unstable_by(k, |a, b| a.total_cmp(b)).1;
        // Capped: a dark object (a screen that is off) is not metered up until its reflections clip.
        (0.8 * 2f32.powf(plan.render.exposure_ev.unwrap_or(0.0) as f32) / p99.max(1e-4)).min(MAX_GAIN)
    };
    let mut inputs = Vec::with_capacity(linear.len());
    for (i, (spec, diff)) in linear.iter().enumerate() {
        let (spec, diff) = (spec.map(|v| v * gain), diff.map(|v| v * gain));
        write_png(dst.join(format!("diffuse/{:04}.png", i + 1)), &to_display(&diff), PngDepth::Eight)?;
        if plan.render.exr {
            write_exr(dst.join(format!("linear/specular/{:04}.exr", i + 1)), &spec, ExrPrecision::Half)?;
            write_exr(dst.join(format!("linear/diffuse/{:04}.exr", i + 1)), &diff, ExrPrecision::Half)?;
        }
        // Quantised as the PNG will be, so "saturated" means 255 in the file.
        inputs.push(Frame::from_rgb8(spec.width(), spec.height(), &to_display(&spec).to_rgb8())?);
    }
    let flows = (!flows.is_empty()).then_some(flows.as_slice());
    let stats = glare::stats(&inputs, &masks, flows);
    if let Some(a) = &plan.artefacts {
        inputs = artefacts::apply(a, &inputs, flows, plan.render.fps, raw)?;
    }
    for (i, f) in inputs.iter().enumerate() {
        write_png(dst.join(format!("specular/{:04}.png", i + 1)), f, PngDepth::Eight)?;
    }
    Ok(Some((stats, gain as f64)))
}

fn meta(plan: &ScenePlan, blender: &serde_json::Value, post_s: f64, glare: Option<(GlareStats, f64)>) -> SequenceMeta {
    let v = |x: &dyn erased::Ser| x.value();
    let mut timings = blender["timings"].clone();
    timings["convert_s"] = serde_json::json!(post_s);
    let mut render = v(&plan.render);
    if let Some((_, gain)) = &glare {
        render["exposure_gain"] = serde_json::json!(gain);
    }
    SequenceMeta {
        id: plan.id.clone(),
        seed: plan.seed,
        frames: plan.frames,
        fps: plan.render.fps as f64,
        width: plan.render.width,
        height: plan.render.height,
        object: ObjectMeta {
            family: v(&plan.object.family).as_str().unwrap_or("").to_string(),
            params: v(&plan.object),
        },
        material: MaterialMeta {
            class: plan.material.class,
            params: v(&plan.material),
        },
        world: v(&plan.world),
        lights: v(&plan.lights),
        camera: CameraMeta {
            keys: plan
                .camera
                .keys
                .iter()
                .map(|k| CameraKey {
                    frame: k.time.round() as u32 + 1,
                    azimuth_deg: k.azimuth_deg,
                    elevation_deg: 90.0 - k.polar_deg,
                    distance: plan.camera.distance,
                })
                .collect(),
            angular_displacement_deg: plan.camera.angular_displacement_deg,
            lens_mm: Some(plan.camera.lens_mm),
        },
        render,
        gt_mode: plan.render.gt,
        blender_version: blender["blender_version"].as_str().map(String::from),
        timings,
        plan: v(plan),
        scene: plan.scene.clone(),
        glare: glare.map(|g| g.0),
        artefacts: plan.artefacts.as_ref().map(|a| v(a)),
    }
}

mod erased {
    pub trait Ser {
        fn value(&self) -> serde_json::Value;
    }
    impl<T: serde::Serialize> Ser for T {
        fn value(&self) -> serde_json::Value {
            serde_json::to_value(self).expect("plan serializes")
        }
    }
}

fn entry(plan: &ScenePlan, glare: Option<GlareStats>) -> SequenceEntry {
    SequenceEntry {
        id: plan.id.clone(),
        path: plan.id.clone(),
        split: plan.split,
        frames: plan.frames,
        width: plan.render.width,
        height: plan.render.height,
        object_id: plan.object_id.clone(),
        material: plan.material.class,
        motion_deg: plan.camera.angular_displacement_deg,
        scene: plan.scene.clone(),
        glare,
    }
}

pub fn render(job: &RenderJob) -> anyhow::Result<Summary> {
    let t_run = Instant::now();
    let s = &job.settings;
    anyhow::ensure!(
        s.engine == plan::Engine::Cycles,
        "--engine eevee is not supported yet: Eevee has no object-index pass for masks (and needs EGL); use cycles"
    );
    anyhow::ensure!(
        s.frames >= 1 && s.res >= 8 && s.sequences >= 1 && s.samples >= 1,
        "need at least 1 sequence, 1 frame, 1 sample and 8x8 pixels"
    );
    std::fs::create_dir_all(&job.out).map_err(|e| anyhow::anyhow!("{}: {e}", job.out.display()))?;
    let version = blender_version(&job.blender).map_err(anyhow::Error::msg)?;
    let mpath = job.out.join(manifest_name(job.shard));
    let generator = serde_json::json!({"settings": s, "tool": format!("spade-datagen {}", env!("CARGO_PKG_VERSION"))});
    let mut manifest = if mpath.exists() {
        let text = std::fs::read_to_string(&mpath)?;
        let m: Manifest = serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", mpath.display()))?;
        let (was, now) = (&m.generator["settings"], &generator["settings"]);
        if was != now {
            // Name the settings that differ (a key absent on one side holds its default there).
            let keys: std::collections::BTreeSet<&String> =
                [was, now].iter().filter_map(|v| v.as_object()).flat_map(|o| o.keys()).collect();
            let differ: Vec<String> = keys
                .into_iter()
                .filter(|k| was.get(k.as_str()) != now.get(k.as_str()))
                .map(|k| format!("{k} (folder: {}, now: {})", short(was.get(k.as_str())), short(now.get(k.as_str()))))
                .collect();
            anyhow::bail!(
                "{}: this folder holds a dataset made with other settings: {}; use another --out or the same settings to resume",
                mpath.display(),
                differ.join(", ")
            );
        }
        m
    } else {
        Manifest {
            version: 1,
            dataset_id: dataset_id(s),
            blender_version: Some(version.clone()),
            generator,
            sequences: vec![],
            failures: vec![],
        }
    };
    let save = |m: &Manifest| -> anyhow::Result<()> {
        let text = serde_json::to_string_pretty(m)?;
        spade_core::atomic::write_atomic(&mpath, text.as_bytes())?;
        Ok(())
    };
    // The folder holds a valid manifest from the start (listing what is finished), so a run
    // stopped at any point leaves one.
    save(&manifest)?;
    let work = job.out.join(".spade-work");
    std::fs::create_dir_all(&work)?;
    remove_stale(&job.out, &work);
    let script = work.join(format!("render_scene-{}.py", std::process::id()));
    std::fs::write(&script, SCENE_SCRIPT)?;
    // Stopped by a signal: what this run had not finished goes, the manifest lists what it had.
    let stop = |tmp: Option<&Path>| -> anyhow::Error {
        if let Some(tmp) = tmp {
            let _ = std::fs::remove_dir_all(tmp);
        }
        let _ = std::fs::remove_file(&script);
        let _ = std::fs::remove_dir(&work);
        RenderError::Interrupted.into()
    };
    let indices: Vec<usize> = (0..s.sequences).filter(|i| i % job.shard.1 == job.shard.0).collect();
    let mut summary = Summary::default();
    let mut done_frames_time = (0usize, 0.0f64);
    for (k, &index) in indices.iter().enumerate() {
        if spade_core::interrupt::requested() {
            save(&manifest)?;
            return Err(stop(None));
        }
        let id = format!("seq_{index:05}");
        let final_dir = job.out.join(&id);
        if manifest.sequences.iter().any(|e| e.id == id) && final_dir.join("meta.json").exists() {
            summary.skipped += 1;
            continue;
        }
        // A rejected plan is final (the same settings give the same plan); a render that failed
        // (Blender crashed, timed out, was stopped) is tried again, its old record dropped.
        if manifest.failures.iter().any(|f| f.id == id && f.reason.starts_with(PLAN_REJECTED)) {
            summary.skipped += 1;
            continue;
        }
        manifest.failures.retain(|f| f.id != id);
        let plan = match plan::plan(s, index) {
            Ok(p) if job.only.is_some_and(|sp| sp != p.split) => continue,
            Ok(p) => p,
            Err(reason) => {
                manifest.failures.push(Failure {
                    index: index as u64,
                    id: id.clone(),
                    reason: format!("{PLAN_REJECTED}{reason}"),
                });
                save(&manifest)?;
                summary.failed += 1;
                continue;
            }
        };
        // A finished folder the manifest does not list yet: the run was stopped between moving
        // it into place and saving the manifest. Its meta.json records the plan it was rendered
        // from; the same plan adopts it instead of rendering it again.
        if let Ok(m) = SequenceMeta::load(&final_dir)
            && m.plan == serde_json::to_value(&plan)?
        {
            manifest.sequences.push(entry(&plan, m.glare));
            manifest.sequences.sort_by(|a, b| a.id.cmp(&b.id));
            save(&manifest)?;
            summary.skipped += 1;
            continue;
        }
        let tmp = job.out.join(format!(".{id}.part-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        let raw = tmp.join("raw");
        std::fs::create_dir_all(&raw)?;
        let plan_path = tmp.join("plan.json");
        std::fs::write(&plan_path, serde_json::to_string_pretty(&plan)?)?;
        let print_path = tmp.join("print.png");
        let t0 = Instant::now();
        let result = plan
            .material
            .print
            .as_ref()
            .map_or(Ok(()), |p| print::write(p, &print_path).map_err(RenderError::from))
            .and_then(|()| run_blender(job, &script, &plan_path, &raw))
            .and_then(|info| {
                let tp = Instant::now();
                let glare = convert(&plan, &raw, &tmp)?;
                meta(&plan, &info, tp.elapsed().as_secs_f64(), glare.clone()).save(&tmp)?;
                Ok(glare.map(|g| g.0))
            });
        match result {
            Ok(glare) => {
                let _ = std::fs::remove_dir_all(&raw);
                let _ = std::fs::remove_file(&plan_path);
                let _ = std::fs::remove_file(&print_path);
                if final_dir.exists() {
                    std::fs::remove_dir_all(&final_dir)?; // a stale folder the manifest did not list
                }
                std::fs::rename(&tmp, &final_dir)?;
                manifest.sequences.retain(|e| e.id != id);
                manifest.sequences.push(entry(&plan, glare));
                manifest.sequences.sort_by(|a, b| a.id.cmp(&b.id));
                save(&manifest)?;
                summary.rendered += 1;
                summary.frames += plan.frames;
                done_frames_time.0 += plan.frames;
                done_frames_time.1 += t0.elapsed().as_secs_f64();
            }
            Err(RenderError::Interrupted) => {
                save(&manifest)?;
                return Err(stop(Some(&tmp)));
            }
            Err(reason) => {
                let _ = std::fs::remove_dir_all(&tmp);
                manifest.failures.push(Failure {
                    index: index as u64,
                    id: id.clone(),
                    reason: reason.to_string(),
                });
                save(&manifest)?;
                summary.failed += 1;
            }
        }
        if !job.quiet {
            let spf = done_frames_time.1 / done_frames_time.0.max(1) as f64;
            let left = (indices.len() - k - 1) * s.frames;
            eprintln!(
                "spade-datagen: {}/{} {id} ({} rendered, {} failed, {} skipped) {:.2} s/frame, ETA {:.0} s",
                k + 1,
                indices.len(),
                summary.rendered,
                summary.failed,
                summary.skipped,
                spf,
                spf * left as f64
            );
        }
    }
    let _ = std::fs::remove_file(&script);
    let _ = std::fs::remove_dir(&work);
    save(&manifest)?;
    summary.seconds = t_run.elapsed().as_secs_f64();
    Ok(summary)
}

/// Merge shard manifests (and whole shard folders) into the first folder's manifest.json.
/// Order independent: sequences are sorted by id; settings must agree.
/// A sequence's meta.json without its render timings: what makes two renders the same sequence.
fn scene_of(meta: &Path) -> Option<serde_json::Value> {
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(meta).ok()?).ok()?;
    v.as_object_mut()?.remove("timings");
    Some(v)
}

/// Merge shard manifests (and, for shards in other folders, their sequence folders) into the
/// first folder. Everything is validated first (every manifest parses and is valid, paths stay
/// inside their dataset, settings agree, every listed folder exists, one id never names two
/// different sequences); only then are folders moved and the manifest written, so a refused merge
/// leaves every folder where it was.
pub fn merge(dirs: &[PathBuf]) -> anyhow::Result<Manifest> {
    anyhow::ensure!(!dirs.is_empty(), "merge: name at least one folder");
    let root = &dirs[0];
    let mut merged: Option<Manifest> = None;
    // Where each id came from (manifest file, sequence folder), to name both sides of a conflict.
    let mut origin: BTreeMap<String, (PathBuf, PathBuf)> = BTreeMap::new();
    let mut moves: Vec<(PathBuf, PathBuf)> = Vec::new();
    for dir in dirs {
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("manifest") && n.ends_with(".json"))
            })
            .collect();
        files.sort();
        anyhow::ensure!(!files.is_empty(), "{}: no manifest.json or manifest.shard-*.json", dir.display());
        for f in files {
            let m: Manifest = serde_json::from_str(&std::fs::read_to_string(&f).map_err(|e| anyhow::anyhow!("{}: {e}", f.display()))?)
                .map_err(|e| anyhow::anyhow!("{}: {e}", f.display()))?;
            m.validate().map_err(|e| anyhow::anyhow!("{}: {e}", f.display()))?;
            if let Some(acc) = &merged {
                anyhow::ensure!(
                    acc.generator["settings"] == m.generator["settings"],
                    "{}: made with other settings than the rest",
                    f.display()
                );
            }
            for e in &m.sequences {
                let src = dir.join(&e.path);
                let dst = root.join(&e.path);
                let here = if src.is_dir() {
                    src.clone()
                } else if dst.is_dir() {
                    dst.clone() // moved by an earlier merge
                } else {
                    anyhow::bail!("{}: sequence {} lists {}, which does not exist", f.display(), e.id, src.display());
                };
                if let Some((f0, at0)) = origin.get(&e.id) {
                    let first = merged.as_ref().and_then(|acc| acc.sequences.iter().find(|x| x.id == e.id));
                    let same_meta = scene_of(&at0.join("meta.json")) == scene_of(&here.join("meta.json"));
                    anyhow::ensure!(
                        first.is_none_or(|x| x == e) && same_meta,
                        "sequence {} differs between {} ({}) and {} ({}): refusing to pick one; remove one of them",
                        e.id,
                        f0.display(),
                        at0.display(),
                        f.display(),
                        here.display()
                    );
                    continue;
                }
                origin.insert(e.id.clone(), (f.clone(), here.clone()));
                if here != dst {
                    anyhow::ensure!(
                        !dst.exists(),
                        "{}: already exists in {} and is not listed by its manifests; move it away before merging",
                        dst.display(),
                        root.display()
                    );
                    moves.push((here, dst));
                }
            }
            match &mut merged {
                None => merged = Some(m),
                Some(acc) => {
                    for e in m.sequences {
                        if !acc.sequences.iter().any(|x| x.id == e.id) {
                            acc.sequences.push(e);
                        }
                    }
                    for fl in m.failures {
                        if !acc.failures.iter().any(|x| x.id == fl.id) {
                            acc.failures.push(fl);
                        }
                    }
                }
            }
        }
    }
    let mut m = merged.expect("at least one manifest");
    m.sequences.sort_by(|a, b| a.id.cmp(&b.id));
    m.failures.sort_by_key(|f| f.index);
    m.failures.retain(|f| !m.sequences.iter().any(|s| s.id == f.id));
    m.validate().map_err(|e| anyhow::anyhow!("merged manifest: {e}"))?;
    // Validated: now move, then write the manifest.
    for (src, dst) in &moves {
        if let Some(parent) = dst.parent() {
            std::fs::create_dir_all(parent).map_err(|e| anyhow::anyhow!("{}: {e}", parent.display()))?;
        }
        std::fs::rename(src, dst).map_err(|err| anyhow::anyhow!("{} -> {}: {err}", src.display(), dst.display()))?;
    }
    m.save(root)?;
    Ok(m)
}
