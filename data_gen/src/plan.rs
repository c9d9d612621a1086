//! Scene planning: (settings, seed, index) -> a complete, explicit scene plan. Blender only
//! executes plans, so every choice is made (and unit tested) here and saved in meta.json.

use serde::{Deserialize, Serialize};
use spade_core::dataset::{GtMode, MaterialClass, Split};
use spade_core::rng::Rng;

/// Everything a run is configured with; recorded in the manifest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    pub sequences: usize,
    pub frames: usize,
    pub res: usize,
    pub samples: u32,
    pub seed: u64,
    pub gt: GtMode,
    pub engine: Engine,
    pub flow: bool,
    pub exr: bool,
    pub fps: u32,
    /// Camera keyframes of the random walk (the thesis: 16).
    pub keyframes: usize,
    /// User object files (--assets), sorted; empty: the procedural library.
    #[serde(default)]
    pub assets: Vec<String>,
    /// User environment maps (--hdri), sorted; empty: procedural skies and studio gradients.
    #[serde(default)]
    pub hdris: Vec<String>,
    /// The scene recipe: SPADE-mini's (absent from the manifest, so its settings and plans are
    /// byte for byte as before) or SPADE-2's.
    #[serde(default, skip_serializing_if = "Recipe::is_mini")]
    pub recipe: Recipe,
    /// Camera artefacts on the input (SPADE-2's default; `--artefacts off`).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub artefacts: bool,
    /// SPADE-2's pools, sorted absolute paths: the environment maps Blender ships (its studio-light
    /// worlds), photographs from a Debian backgrounds package, and the machine's fonts for print.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub worlds: Vec<String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub photos: Vec<String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub fonts: Vec<String>,
    /// Where the pools come from and under which licences (recorded in the manifest).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sources: Vec<Source>,
    /// The renders' Monte-Carlo grain: fixed (one seed for every frame and both renders, absent
    /// from the manifest, so older datasets resume as they were) or independent (SPADE-2's
    /// default: a seed per frame, another for the target than for the input).
    #[serde(default, skip_serializing_if = "Grain::is_fixed")]
    pub grain: Grain,
    /// SPADE-2: the share of sequences lit also by small, bright, coloured lamps seen only in
    /// glossy reflection, whose mirror images are glints (`spade2::glint_lights`); 0, absent from
    /// the manifest: none, and the plans are as before (the lamps are drawn from their own random
    /// stream, so the rest of a scene is the same with and without them).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub glint_lights: f64,
    /// SPADE-2: the share of sequences lit also by a window: one to six large, dim, rectangular
    /// panes seen only in glossy reflection, whose mirror image is a soft, mostly unclipped sheet
    /// of light over the surface (`spade2::window_lights`); 0, absent from the manifest: none.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub window_lights: f64,
    /// SPADE-mini: the share of sequences whose object is a glazed cup or bowl, white (or pale)
    /// inside and coloured outside (`white_glaze`): the lit white insides and rims of real
    /// crockery, which the mini recipe otherwise lacks beside its broad highlights on tan wood; 0,
    /// absent from the manifest: none, and the plans are as before (drawn from their own stream).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub white_glaze: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

/// How the renders draw their Monte-Carlo samples from frame to frame and between the input and
/// the target. With one seed for everything (`Fixed`) the grain stays put on the screen while the
/// scene moves (consecutive targets' grain correlates 0.96 on SPADE-2's table, and 0.00 once
/// warped by the exact flow), so on a textureless surface no flow aligns better than the true one,
/// and the target's grain is half predictable from the input of the same frame (correlation 0.5):
/// both favour copying the centre frame over fusing aligned neighbours, which a real camera's
/// noise, new every frame, does not. `Independent` draws a new seed every frame (Cycles'
/// animated seed) and renders the target with another seed than the input.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Grain {
    #[default]
    Fixed,
    Independent,
}

impl Grain {
    pub fn is_fixed(&self) -> bool {
        *self == Grain::Fixed
    }
}

/// In manifests: `spade2` (the CLI's preset is `spade-2`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Recipe {
    #[default]
    Mini,
    Spade2,
}

impl Recipe {
    pub fn is_mini(&self) -> bool {
        *self == Recipe::Mini
    }
}

/// One pool's origin: what it is, where it was found, its licence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Source {
    pub pool: String,
    pub origin: String,
    pub licence: String,
    pub files: usize,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Engine {
    Cycles,
    Eevee,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    Vessel,
    Cup,
    Bottle,
    BevelBox,
    Blob,
    Torus,
    Suzanne,
    Furniture,
    Can,
    Teapot,
    /// A user's file from --assets (geometry only; SPADE's materials replace its own).
    Asset,
    /// SPADE-2: a sheet of paper, flat or bent, lying on a table.
    Page,
    /// SPADE-2: a thin board (a framed picture, a lacquered panel) lying on a table.
    Board,
    /// SPADE-2: a phone or tablet, screen up.
    Phone,
}

impl Family {
    pub const ALL: [Family; 10] = [
        Family::Vessel,
        Family::Cup,
        Family::Bottle,
        Family::BevelBox,
        Family::Blob,
        Family::Torus,
        Family::Suzanne,
        Family::Furniture,
        Family::Can,
        Family::Teapot,
    ];

    /// Object category, in the spirit of the thesis's object groups.
    pub fn category(self) -> &'static str {
        match self {
            Family::Vessel | Family::Cup | Family::Bottle | Family::Can | Family::Teapot => "kitchenware",
            Family::Furniture | Family::BevelBox => "furniture",
            Family::Blob | Family::Suzanne => "organic",
            Family::Torus => "geometric",
            Family::Asset => "asset",
            Family::Page => "print",
            Family::Board => "panel",
            Family::Phone => "screen",
        }
    }

    /// Nominal width, depth, height before jitter.
    pub(crate) fn aspect(self) -> [f64; 3] {
        match self {
            Family::Vessel => [1.0, 1.0, 1.2],
            Family::Cup => [1.3, 1.0, 0.9],
            Family::Bottle => [0.6, 0.6, 1.8],
            Family::BevelBox => [1.2, 0.9, 0.8],
            Family::Blob => [1.0, 1.0, 1.0],
            Family::Torus => [1.4, 1.4, 0.5],
            Family::Suzanne => [1.4, 1.0, 1.2],
            Family::Furniture => [1.4, 0.9, 1.0],
            Family::Can => [0.9, 0.9, 1.2],
            Family::Teapot => [1.6, 1.0, 1.1],
            Family::Asset => [2.0, 2.0, 2.0],
            Family::Page => [1.414, 1.0, 0.01],
            Family::Board => [1.4, 1.0, 0.05],
            Family::Phone => [0.5, 1.0, 0.05],
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectPlan {
    pub family: Family,
    pub category: String,
    /// Exact bounding-box dimensions after normalisation (largest = 2), centred on the origin.
    pub dims: [f64; 3],
    /// Family-specific shape parameters (profile radii, displacement, ...).
    pub params: serde_json::Value,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TexturePlan {
    /// noise | voronoi | wave | stripes | checker
    pub kind: String,
    pub scale: f64,
    pub detail: f64,
    pub color_a: [f64; 3],
    pub color_b: [f64; 3],
    /// SPADE-2: an image albedo (kind `image`) instead of a procedural pattern.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<ImagePlan>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImagePlan {
    /// An absolute path (a photograph), or `print.png`: the generated print, written beside the
    /// plan before Blender runs.
    pub file: String,
    /// flat (Generated XY: a page, a board), box (Object, blended box projection), tube (a label
    /// around a can or bottle)
    pub projection: String,
    /// Repeats across the surface, and where the image starts.
    pub scale: f64,
    pub offset: [f64; 2],
}

/// SPADE-2: a clear coat over the base (varnish, lacquer, a screen's glass).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CoatPlan {
    pub clearcoat: f64,
    pub roughness: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BsdfPlan {
    pub metallic: f64,
    pub specular: f64,
    pub roughness: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaterialPlan {
    pub class: MaterialClass,
    pub texture: TexturePlan,
    /// The specular (input) variant.
    pub specular_bsdf: BsdfPlan,
    /// The matte (target) variant; unused in `passes` mode, where the target comes from passes.
    pub target_bsdf: BsdfPlan,
    /// Mean albedo luminance, which sets the adaptive specular level.
    pub albedo_luminance: f64,
    /// SPADE-2: a clear coat on the input only (the target has none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coat: Option<CoatPlan>,
    /// SPADE-2: the generated print this material's image is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub print: Option<crate::print::PrintPlan>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldPlan {
    /// sky (Nishita, no sun disc) | studio (vertical gradient)
    pub kind: String,
    pub strength: f64,
    pub sun_elevation_deg: f64,
    pub sun_rotation_deg: f64,
    pub top: [f64; 3],
    pub bottom: [f64; 3],
    /// SPADE-2: where an environment map came from (blender-studiolight, user).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LightPlan {
    pub name: String,
    pub azimuth_deg: f64,
    pub elevation_deg: f64,
    pub distance: f64,
    pub energy_w: f64,
    pub size: f64,
    pub color: [f64; 3],
    /// Seen only in glossy reflection (Cycles' ray visibility: no diffuse, transmission or volume
    /// light): a glint lamp, whose light stays out of the target and the exposure. Absent: false.
    #[serde(default, skip_serializing_if = "is_false")]
    pub glossy_only: bool,
    /// A window pane's height (upright, along its local y), `size` its width: render_scene.py
    /// makes it an emitting rectangle seen only in glossy reflection rather than a lamp. Absent:
    /// a square area lamp `size` wide.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub size_y: Option<f64>,
}

fn is_false(v: &bool) -> bool {
    !*v
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraKeyPlan {
    /// Frame position of the key (fractional when there are more keys than frames).
    pub time: f64,
    pub azimuth_deg: f64,
    pub polar_deg: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraPlan {
    pub lens_mm: f64,
    pub sensor_mm: f64,
    pub distance: f64,
    pub keys: Vec<CameraKeyPlan>,
    /// Per-frame (azimuth, polar) in degrees, Bezier-interpolated through the keys.
    pub frames: Vec<[f64; 2]>,
    /// Per-frame world position.
    pub positions: Vec<[f64; 3]>,
    /// Angle between the first and last view direction (the motion-bin quantity).
    pub angular_displacement_deg: f64,
    /// Sum of the angles between consecutive view directions.
    pub path_length_deg: f64,
    pub fill_first: f64,
    pub fill_min: f64,
    pub fill_max: f64,
    /// Framing retries taken (distance factors tried before acceptance).
    pub framing_factor: f64,
    /// SPADE-2: the path kind (orbit, arc, handheld) and its hand-held shake, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shake_deg: Option<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RenderPlan {
    pub engine: Engine,
    pub samples: u32,
    pub seed: u32,
    pub gt: GtMode,
    pub width: usize,
    pub height: usize,
    pub fps: u32,
    pub flow: bool,
    pub exr: bool,
    /// Light-path bounces, set by what the materials use (no transmission, volume or caustics).
    pub max_bounces: u32,
    pub diffuse_bounces: u32,
    pub glossy_bounces: u32,
    pub transmission_bounces: u32,
    pub volume_bounces: u32,
    /// SPADE-2: exposure offset in stops from the auto exposure (the target's 99th-percentile object
    /// pixel at 0.8 linear), the same gain for input and target; meta.json's render records the gain.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exposure_ev: Option<f64>,
    /// The grain ([`Grain`]; absent when fixed).
    #[serde(default, skip_serializing_if = "Grain::is_fixed")]
    pub grain: Grain,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScenePlan {
    pub id: String,
    pub index: u64,
    pub seed: u64,
    pub frames: usize,
    pub split: Split,
    /// Splits are by object: sequences of one object share its id and its split.
    pub object_id: String,
    pub object: ObjectPlan,
    pub material: MaterialPlan,
    pub world: WorldPlan,
    pub lights: Vec<LightPlan>,
    pub camera: CameraPlan,
    pub render: RenderPlan,
    /// SPADE-2: the scene family, the table under a flat object (matte in both renders, not in
    /// the mask), whether the key light was set to clip, and the camera artefacts on the input.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub table: Option<TablePlan>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub glare_light: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub artefacts: Option<crate::artefacts::ArtefactPlan>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TablePlan {
    pub color_a: [f64; 3],
    pub color_b: [f64; 3],
    pub scale: f64,
    /// Height of the table top (the object's underside).
    pub z: f64,
}

pub const POLAR_MIN_DEG: f64 = 36.0; // 0.2 pi
pub const POLAR_MAX_DEG: f64 = 144.0; // 0.8 pi
pub const MAX_STEP_DEG: f64 = 10.0;
/// `--white-glaze`: how far the camera's walk is tilted down, and how near the vertical it may go.
pub const GLAZE_TILT_DEG: f64 = 55.0;
pub const GLAZE_POLAR_MIN_DEG: f64 = 15.0;
pub const TARGET_FILL: f64 = 0.8;
pub const MIN_FILL: f64 = 0.3;
pub const FRAMING_FACTORS: [f64; 3] = [0.8, 0.6, 0.4];

/// The random walk of the thesis: each step at most 10 degrees in each angle, halved when the
/// previous step in that angle exceeded 5 degrees; polar angle clamped to [0.2 pi, 0.8 pi].
pub fn random_walk(rng: &mut Rng, keys: usize) -> Vec<[f64; 2]> {
    let mut az = rng.range(0.0, 360.0);
    let mut polar = rng.range(60.0, 120.0);
    let mut out = vec![[az, polar]];
    let (mut prev_da, mut prev_dp) = (0.0f64, 0.0f64);
    for _ in 1..keys {
        let mut da = rng.range(-MAX_STEP_DEG, MAX_STEP_DEG);
        let mut dp = rng.range(-MAX_STEP_DEG, MAX_STEP_DEG);
        if prev_da.abs() > 5.0 {
            da *= 0.5;
        }
        if prev_dp.abs() > 5.0 {
            dp *= 0.5;
        }
        az += da;
        let np = (polar + dp).clamp(POLAR_MIN_DEG, POLAR_MAX_DEG);
        dp = np - polar;
        polar = np;
        prev_da = da;
        prev_dp = dp;
        out.push([az, polar]);
    }
    out
}

/// Cubic Bezier through the keys with Catmull-Rom handles (continuous velocity, no stop at keys),
/// sampled at `frames` evenly spaced times; keys span the whole clip.
pub fn interpolate(keys: &[[f64; 2]], frames: usize) -> Vec<[f64; 2]> {
    let n = keys.len();
    if n == 1 || frames == 1 {
        return vec![keys[0]; frames];
    }
    let k = |i: isize| keys[i.clamp(0, n as isize - 1) as usize];
    (0..frames)
        .map(|f| {
            let u = f as f64 / (frames - 1) as f64 * (n - 1) as f64;
            let i = (u.floor() as usize).min(n - 2);
            let t = u - i as f64;
            let (p0, p1, p2, p3) = (k(i as isize - 1), k(i as isize), k(i as isize + 1), k(i as isize + 2));
            std::array::from_fn(|c| {
                let b1 = p1[c] + (p2[c] - p0[c]) / 6.0;
                let b2 = p2[c] - (p3[c] - p1[c]) / 6.0;
                let s = 1.0 - t;
                s * s * s * p1[c] + 3.0 * s * s * t * b1 + 3.0 * s * t * t * b2 + t * t * t * p2[c]
            })
        })
        .collect()
}

pub fn direction(az_deg: f64, polar_deg: f64) -> [f64; 3] {
    let (a, p) = (az_deg.to_radians(), polar_deg.to_radians());
    [p.sin() * a.cos(), p.sin() * a.sin(), p.cos()]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn norm(a: [f64; 3]) -> [f64; 3] {
    let l = dot(a, a).sqrt();
    [a[0] / l, a[1] / l, a[2] / l]
}

fn angle_between(a: [f64; 2], b: [f64; 2]) -> f64 {
    dot(direction(a[0], a[1]), direction(b[0], b[1]))
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

/// Net angular displacement: the angle between the first and the last view direction, degrees.
/// This is what the motion bins use: the summed path length of a 16-key walk with steps up to
/// 10 degrees is almost always above 45 degrees, which would leave the thesis's lower bins empty.
pub fn angular_displacement(frames: &[[f64; 2]]) -> f64 {
    angle_between(frames[0], frames[frames.len() - 1])
}

/// Summed angle between consecutive view directions, degrees (recorded beside the net value).
pub fn path_length(frames: &[[f64; 2]]) -> f64 {
    frames.windows(2).map(|w| angle_between(w[0], w[1])).sum()
}

/// Fraction of the (square) frame the projected bounding box fills: max of its width and height
/// fractions, for a camera at `distance` along (az, polar) looking at the origin with Z up.
pub fn fill(dims: [f64; 3], az: f64, polar: f64, distance: f64, half_fov_tan: f64) -> f64 {
    let dir = direction(az, polar);
    let cam = [dir[0] * distance, dir[1] * distance, dir[2] * distance];
    let f = norm([-cam[0], -cam[1], -cam[2]]);
    let r = norm(cross(f, [0.0, 0.0, 1.0]));
    let u = cross(r, f);
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for i in 0..8 {
        let p = [
            if i & 1 == 0 { -dims[0] / 2.0 } else { dims[0] / 2.0 },
            if i & 2 == 0 { -dims[1] / 2.0 } else { dims[1] / 2.0 },
            if i & 4 == 0 { -dims[2] / 2.0 } else { dims[2] / 2.0 },
        ];
        let v = [p[0] - cam[0], p[1] - cam[1], p[2] - cam[2]];
        let z = dot(v, f);
        if z <= 1e-6 {
            return f64::INFINITY; // a corner behind the camera: the object does not fit
        }
        let (x, y) = (dot(v, r) / z, dot(v, u) / z);
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    ((x1 - x0) / (2.0 * half_fov_tan)).max((y1 - y0) / (2.0 * half_fov_tan))
}

/// Distance at which the first view fills `target` of the frame (fill falls with distance).
pub fn distance_for_fill(dims: [f64; 3], az: f64, polar: f64, half_fov_tan: f64, target: f64) -> f64 {
    let radius = (dot(dims, dims)).sqrt() / 2.0;
    let (mut lo, mut hi) = (radius * 1.001, radius * 200.0);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if fill(dims, az, polar, mid, half_fov_tan) > target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Why a scene plan was rejected (recorded in the manifest's failures; rendering goes on).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("framing failed: fill ranges {min:.2}..{max:.2} at 80% first-view fill and no distance factor keeps it in [0.30, 1.00]")]
    Framing { min: f64, max: f64 },
}

/// Framing: 80% fill from the first viewpoint; every frame must keep at least 30% fill and stay
/// inside the frame, else retry with a smaller (or, if it overflows, larger) distance by the
/// factors 0.8, 0.6, 0.4; else reject with the reason.
pub fn frame_camera(dims: [f64; 3], frames: &[[f64; 2]], half_fov_tan: f64) -> Result<(f64, f64, f64, f64, f64), PlanError> {
    let d0 = distance_for_fill(dims, frames[0][0], frames[0][1], half_fov_tan, TARGET_FILL);
    let eval = |d: f64| {
        let fills: Vec<f64> = frames.iter().map(|f| fill(dims, f[0], f[1], d, half_fov_tan)).collect();
        (
            fills.iter().cloned().fold(f64::MAX, f64::min),
            fills.iter().cloned().fold(f64::MIN, f64::max),
            fills[0],
        )
    };
    let (mn, mx, first) = eval(d0);
    if mn >= MIN_FILL && mx <= 1.0 {
        return Ok((d0, first, mn, mx, 1.0));
    }
    for f in FRAMING_FACTORS {
        let d = if mn < MIN_FILL { d0 * f } else { d0 / f };
        let (a, b, c) = eval(d);
        if a >= MIN_FILL && b <= 1.0 {
            return Ok((d, c, a, b, if mn < MIN_FILL { f } else { 1.0 / f }));
        }
    }
    Err(PlanError::Framing { min: mn, max: mx })
}

/// Split by object from a seeded permutation of all indices: 80/10/10.
pub fn split_of(seed: u64, total: usize, index: usize) -> Split {
    let mut order: Vec<usize> = (0..total).collect();
    let mut rng = Rng::new(seed ^ 0x0005_9117);
    for i in (1..order.len()).rev() {
        let j = rng.below(i + 1);
        order.swap(i, j);
    }
    let pos = order.iter().position(|&o| o == index).unwrap_or(0);
    let n_test = (total as f64 * 0.1).round().max(if total >= 3 { 1.0 } else { 0.0 }) as usize;
    let n_val = n_test;
    if pos < n_test {
        Split::Test
    } else if pos < n_test + n_val {
        Split::Val
    } else {
        Split::Train
    }
}

pub(crate) fn luminance(c: [f64; 3]) -> f64 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

pub(crate) fn hsv(h: f64, s: f64, v: f64) -> [f64; 3] {
    let i = (h * 6.0).floor();
    let f = h * 6.0 - i;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - f * s), v * (1.0 - (1.0 - f) * s));
    match (i as i64).rem_euclid(6) {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    }
}

/// The thesis's adaptive rule: a little more specular on very light albedo (mean luminance
/// `lum`), less on very dark.
fn adaptive_specular(lum: f64) -> f64 {
    if lum > 0.7 {
        1.1
    } else if lum < 0.1 {
        0.8
    } else {
        1.0
    }
}

pub(crate) fn plan_material(rng: &mut Rng, gt: GtMode) -> MaterialPlan {
    // `passes` separates diffuse from glossy light: only dielectrics have a diffuse component.
    let classes: &[MaterialClass] = if gt == GtMode::Passes {
        &MaterialClass::ALL[1..]
    } else {
        &MaterialClass::ALL
    };
    let class = *rng.pick(classes);
    let jitter = |rng: &mut Rng, c: [f64; 3], a: f64| c.map(|v| (v * rng.range(1.0 - a, 1.0 + a)).clamp(0.0, 1.0));
    let (kind, a, b, metallic) = match class {
        MaterialClass::Metallic => {
            let base = *rng.pick(&[[1.0, 0.78, 0.34], [0.95, 0.64, 0.54], [0.91, 0.92, 0.92], [0.56, 0.57, 0.58]]);
            let a = jitter(rng, base, 0.05);
            ("noise", a, a.map(|v| v * 0.8), 1.0)
        }
        MaterialClass::Plastic => {
            let h = rng.f64();
            let a = hsv(h, rng.range(0.5, 0.95), rng.range(0.4, 0.9));
            let b = hsv((h + rng.range(0.1, 0.5)) % 1.0, rng.range(0.3, 0.9), rng.range(0.3, 0.9));
            (*rng.pick(&["stripes", "checker", "noise"]), a, b, 0.0)
        }
        MaterialClass::WoodOrganic => {
            let a = hsv(rng.range(0.05, 0.1), rng.range(0.5, 0.8), rng.range(0.35, 0.65));
            ("wave", a, a.map(|v| v * rng.range(0.45, 0.7)), 0.0)
        }
        MaterialClass::CeramicStone => {
            let base = *rng.pick(&[[0.9, 0.9, 0.88], [0.6, 0.6, 0.6], [0.72, 0.4, 0.28], [0.45, 0.5, 0.55]]);
            let a = jitter(rng, base, 0.08);
            (*rng.pick(&["voronoi", "noise"]), a, a.map(|v| v * rng.range(0.6, 0.85)), 0.0)
        }
        MaterialClass::Other => {
            let a = hsv(rng.f64(), rng.range(0.2, 1.0), rng.range(0.2, 0.95));
            let b = hsv(rng.f64(), rng.range(0.2, 1.0), rng.range(0.2, 0.95));
            (*rng.pick(&["voronoi", "stripes"]), a, b, 0.0)
        }
    };
    let texture = TexturePlan {
        kind: kind.into(),
        scale: rng.range(1.5, 5.0),
        detail: rng.range(1.0, 6.0),
        color_a: a,
        color_b: b,
        image: None,
    };
    let lum = 0.5 * (luminance(a) + luminance(b));
    let specular = adaptive_specular(lum);
    let roughness = 0.05;
    let target_bsdf = match gt {
        GtMode::Thesis => BsdfPlan {
            metallic: 0.0,
            specular: 0.0,
            roughness: 1.0,
        },
        GtMode::SameRoughness | GtMode::Passes => BsdfPlan {
            metallic: 0.0,
            specular: 0.0,
            roughness,
        },
    };
    MaterialPlan {
        class,
        texture,
        specular_bsdf: BsdfPlan {
            metallic,
            specular,
            roughness,
        },
        target_bsdf,
        albedo_luminance: lum,
        coat: None,
        print: None,
    }
}

pub(crate) fn plan_object(rng: &mut Rng) -> ObjectPlan {
    let family = *rng.pick(&Family::ALL);
    plan_object_of(rng, family)
}

/// An object of the given (procedural) family.
pub(crate) fn plan_object_of(rng: &mut Rng, family: Family) -> ObjectPlan {
    let a = family.aspect();
    let raw: Vec<f64> = a.iter().map(|v| v * rng.range(0.85, 1.15)).collect();
    let (w, d, h) = if matches!(family, Family::Vessel | Family::Bottle | Family::Can | Family::Blob | Family::Torus) {
        (raw[0], raw[0], raw[2]) // round in plan view
    } else {
        (raw[0], raw[1], raw[2])
    };
    let m = w.max(d).max(h);
    let dims = [2.0 * w / m, 2.0 * d / m, 2.0 * h / m];
    let params = match family {
        Family::Vessel | Family::Cup => {
            let radii: Vec<f64> = (0..6)
                .map(|i| if i == 0 { rng.range(0.3, 0.6) } else { rng.range(0.45, 1.0) })
                .collect();
            serde_json::json!({"profile_radii": radii, "wall": rng.range(0.03, 0.07)})
        }
        Family::Bottle => {
            serde_json::json!({"body": rng.range(0.55, 0.75), "neck_radius": rng.range(0.2, 0.35), "shoulder": rng.range(0.1, 0.25)})
        }
        Family::BevelBox => serde_json::json!({"bevel": rng.range(0.05, 0.25), "segments": 1 + rng.below(4)}),
        Family::Blob => {
            serde_json::json!({"noise_scale": rng.range(0.5, 1.5), "strength": rng.range(0.15, 0.45), "noise_seed": rng.below(1000)})
        }
        Family::Torus => serde_json::json!({"minor": rng.range(0.2, 0.45)}),
        Family::Suzanne => serde_json::json!({"subdivisions": 2}),
        Family::Furniture => serde_json::json!({"kind": rng.pick(&["table", "stool", "shelf"]), "leg": rng.range(0.06, 0.14)}),
        Family::Can => serde_json::json!({"bevel": rng.range(0.02, 0.1), "rim": rng.range(0.0, 1.0) > 0.5}),
        Family::Teapot => serde_json::json!({"spout": rng.range(0.5, 0.8), "lid": rng.range(0.2, 0.35)}),
        Family::Asset => unreachable!("assets are planned by plan_asset"),
        Family::Page | Family::Board | Family::Phone => unreachable!("SPADE-2's flat families are planned by spade2"),
    };
    ObjectPlan {
        family,
        category: family.category().into(),
        dims,
        params,
    }
}

/// A user asset: scaled uniformly so its largest side is 2 and centred, so it fits the bounding
/// cube the framing uses (framing is then conservative: the real fill can only be smaller).
pub(crate) fn plan_asset(file: &str) -> ObjectPlan {
    ObjectPlan {
        family: Family::Asset,
        category: "asset".into(),
        dims: [2.0, 2.0, 2.0],
        params: serde_json::json!({"file": file}),
    }
}

pub(crate) fn plan_world(rng: &mut Rng, hdris: &[String]) -> WorldPlan {
    if !hdris.is_empty() {
        return WorldPlan {
            kind: format!("hdri:{}", rng.pick(hdris)),
            strength: rng.range(0.5, 1.5),
            sun_elevation_deg: 0.0,
            sun_rotation_deg: rng.range(0.0, 360.0),
            top: [0.0; 3],
            bottom: [0.0; 3],
            source: None,
        };
    }
    if rng.f64() < 0.5 {
        WorldPlan {
            kind: "sky".into(),
            strength: 0.05,
            sun_elevation_deg: rng.range(10.0, 60.0),
            sun_rotation_deg: rng.range(0.0, 360.0),
            top: [0.0; 3],
            bottom: [0.0; 3],
            source: None,
        }
    } else {
        let g = rng.range(0.3, 0.9);
        WorldPlan {
            kind: "studio".into(),
            strength: rng.range(0.3, 0.8),
            sun_elevation_deg: 0.0,
            sun_rotation_deg: 0.0,
            top: [g, g, g * rng.range(0.9, 1.1)],
            bottom: [g * 0.2, g * 0.2, g * 0.22],
            source: None,
        }
    }
}

/// Key at about 45 degrees horizontally and 30 vertically from the first camera direction, a
/// dimmer fill on the other side, a rim light behind.
pub(crate) fn plan_lights(rng: &mut Rng, cam_az: f64, cam_elev: f64) -> Vec<LightPlan> {
    let warm = [1.0, rng.range(0.9, 1.0), rng.range(0.8, 0.95)];
    let key_w = rng.range(250.0, 600.0);
    vec![
        LightPlan {
            name: "key".into(),
            azimuth_deg: cam_az + 45.0 + rng.range(-5.0, 5.0),
            elevation_deg: (cam_elev + 30.0 + rng.range(-5.0, 5.0)).min(80.0),
            distance: rng.range(4.0, 6.0),
            energy_w: key_w,
            size: rng.range(0.8, 1.6),
            color: warm,
            glossy_only: false,
            size_y: None,
        },
        LightPlan {
            name: "fill".into(),
            azimuth_deg: cam_az - 60.0 + rng.range(-10.0, 10.0),
            elevation_deg: cam_elev + rng.range(0.0, 15.0),
            distance: rng.range(4.0, 6.0),
            energy_w: key_w * rng.range(0.2, 0.4),
            size: rng.range(1.5, 3.0),
            color: [rng.range(0.85, 0.95), rng.range(0.9, 1.0), 1.0],
            glossy_only: false,
            size_y: None,
        },
        LightPlan {
            name: "rim".into(),
            azimuth_deg: cam_az + 180.0 + rng.range(-20.0, 20.0),
            elevation_deg: cam_elev + rng.range(20.0, 45.0),
            distance: rng.range(4.0, 6.0),
            energy_w: key_w * rng.range(0.4, 0.8),
            size: rng.range(0.5, 1.0),
            color: [1.0, 1.0, 1.0],
            glossy_only: false,
            size_y: None,
        },
    ]
}

pub const LENS_MM: f64 = 50.0;
pub const SENSOR_MM: f64 = 36.0;

/// Camera positions at `distance` along each frame's (azimuth, polar).
pub(crate) fn positions(frames: &[[f64; 2]], distance: f64) -> Vec<[f64; 3]> {
    frames
        .iter()
        .map(|f| {
            let d = direction(f[0], f[1]);
            [d[0] * distance, d[1] * distance, d[2] * distance]
        })
        .collect()
}

/// The render settings of a plan; its seed is the next draw of `rng`. Bounces are what the
/// materials use (no transmission, volume or caustics).
pub(crate) fn render_plan(settings: &Settings, rng: &mut Rng, exposure_ev: Option<f64>) -> RenderPlan {
    RenderPlan {
        engine: settings.engine,
        samples: settings.samples,
        seed: (rng.next_u64() & 0x7fff_ffff) as u32,
        gt: settings.gt,
        width: settings.res,
        height: settings.res,
        fps: settings.fps,
        flow: settings.flow,
        exr: settings.exr,
        max_bounces: 4,
        diffuse_bounces: 2,
        glossy_bounces: 2,
        transmission_bounces: 0,
        volume_bounces: 0,
        exposure_ev,
        grain: settings.grain,
    }
}

/// The glazed cup or bowl of sequence `index`, with probability `share`: a vessel or a cup
/// (with its handle) whose inside, and the rim that faces up, is a white glaze (value 0.82-0.96,
/// saturation under 0.08, warm or cool), and whose outside is a coloured glaze (any hue,
/// saturation 0.45-0.95, value 0.25-0.8; one in five white outside too); glossy as every mini
/// material, its target the same surface matte. `Texture::kind` "two_tone": the render script
/// gives a surface the inside colour where its normal faces the vessel's axis. Drawn from its own
/// random stream: the rest of the scene is planned as without it.
pub fn white_glaze(seed: u64, index: usize, share: f64, gt: GtMode) -> Option<(ObjectPlan, MaterialPlan)> {
    let mut rng = Rng::for_sequence(seed ^ 0x0061_A2E5, index as u64);
    if rng.f64() >= share {
        return None;
    }
    let family = if rng.f64() < 0.5 { Family::Cup } else { Family::Vessel };
    let mut object = plan_object_of(&mut rng, family);
    // Crockery's walls and rims are thicker than the mini vessels' (0.03-0.07).
    object.params["wall"] = serde_json::json!(rng.range(0.06, 0.12));
    let inside = hsv(
        if rng.f64() < 0.6 {
            rng.range(0.05, 0.15)
        } else {
            rng.range(0.5, 0.65)
        },
        rng.range(0.0, 0.08),
        rng.range(0.82, 0.96),
    );
    let outside = if rng.f64() < 0.2 {
        inside
    } else {
        hsv(rng.f64(), rng.range(0.45, 0.95), rng.range(0.25, 0.8))
    };
    let mut m = plan_material(&mut rng, gt);
    m.class = MaterialClass::CeramicStone;
    m.texture = TexturePlan {
        kind: "two_tone".into(),
        scale: 1.0,
        detail: 0.0,
        color_a: outside,
        color_b: inside,
        image: None,
    };
    m.albedo_luminance = 0.5 * (luminance(outside) + luminance(inside));
    m.specular_bsdf = BsdfPlan {
        metallic: 0.0,
        specular: adaptive_specular(m.albedo_luminance),
        roughness: m.specular_bsdf.roughness,
    };
    Some((object, m))
}

/// The complete plan of sequence `index`, or why it was rejected.
pub fn plan(settings: &Settings, index: usize) -> Result<ScenePlan, PlanError> {
    if settings.recipe == Recipe::Spade2 {
        return crate::spade2::plan(settings, index);
    }
    let mut rng = Rng::for_sequence(settings.seed, index as u64);
    let mut object = plan_object(&mut rng);
    let (object_id, split) = if settings.assets.is_empty() {
        (format!("obj_{index:05}"), split_of(settings.seed, settings.sequences, index))
    } else {
        // Each asset is one object: it cycles through the sequences and stays in one split.
        let a = index % settings.assets.len();
        object = plan_asset(&settings.assets[a]);
        let stem = std::path::Path::new(&settings.assets[a])
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        (format!("asset_{a:04}_{stem}"), split_of(settings.seed, settings.assets.len(), a))
    };
    let mut material = plan_material(&mut rng, settings.gt);
    let mut glazed = false;
    if settings.assets.is_empty()
        && settings.white_glaze > 0.0
        && let Some((o, m)) = white_glaze(settings.seed, index, settings.white_glaze, settings.gt)
    {
        (object, material, glazed) = (o, m, true);
    }
    let world = plan_world(&mut rng, &settings.hdris);
    let mut keys = random_walk(&mut rng, settings.keyframes.max(1));
    if glazed {
        // Crockery is mostly seen from above, into the cup: the walk tilted 55 degrees down, to
        // 15 degrees from the vertical at most (the walk's own limit is 36).
        for k in &mut keys {
            k[1] = (k[1] - GLAZE_TILT_DEG).max(GLAZE_POLAR_MIN_DEG);
        }
    }
    let frames = interpolate(&keys, settings.frames.max(1));
    let half_fov_tan = SENSOR_MM / 2.0 / LENS_MM;
    let (distance, fill_first, fill_min, fill_max, framing_factor) = frame_camera(object.dims, &frames, half_fov_tan)?;
    let positions = positions(&frames, distance);
    let lights = plan_lights(&mut rng, keys[0][0], 90.0 - keys[0][1]);
    let n_keys = keys.len();
    let camera = CameraPlan {
        lens_mm: LENS_MM,
        sensor_mm: SENSOR_MM,
        distance,
        keys: keys
            .iter()
            .enumerate()
            .map(|(i, k)| CameraKeyPlan {
                time: if n_keys > 1 {
                    i as f64 / (n_keys - 1) as f64 * (settings.frames.max(1) - 1) as f64
                } else {
                    0.0
                },
                azimuth_deg: k[0],
                polar_deg: k[1],
            })
            .collect(),
        angular_displacement_deg: angular_displacement(&frames),
        path_length_deg: path_length(&frames),
        frames,
        positions,
        fill_first,
        fill_min,
        fill_max,
        framing_factor,
        path: None,
        shake_deg: None,
    };
    let render = render_plan(settings, &mut rng, None);
    Ok(ScenePlan {
        id: format!("seq_{index:05}"),
        index: index as u64,
        seed: settings.seed,
        frames: settings.frames,
        split,
        object_id,
        object,
        material,
        world,
        lights,
        camera,
        render,
        scene: None,
        table: None,
        glare_light: None,
        artefacts: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> Settings {
        Settings {
            sequences: 50,
            frames: 24,
            res: 64,
            samples: 4,
            seed: 7,
            gt: GtMode::SameRoughness,
            engine: Engine::Cycles,
            flow: true,
            exr: false,
            fps: 30,
            keyframes: 16,
            assets: vec![],
            hdris: vec![],
            recipe: Recipe::Mini,
            artefacts: false,
            worlds: vec![],
            photos: vec![],
            fonts: vec![],
            sources: vec![],
            grain: Grain::Fixed,
            glint_lights: 0.0,
            window_lights: 0.0,
            white_glaze: 0.0,
        }
    }

    #[test]
    fn assets_cycle_through_sequences_and_keep_one_split_per_asset() {
        let mut s = settings();
        s.assets = (0..10).map(|i| format!("/a/obj{i}.glb")).collect();
        let plans: Vec<ScenePlan> = (0..40).filter_map(|i| plan(&s, i).ok()).collect();
        for p in &plans {
            assert_eq!(p.object.family, Family::Asset);
            for q in &plans {
                if p.object_id == q.object_id {
                    assert_eq!(p.split, q.split, "{}", p.object_id);
                }
            }
        }
        assert_eq!(plans[3].object.params["file"], "/a/obj3.glb");
    }

    #[test]
    fn walk_steps_are_bounded_damped_and_polar_clamped() {
        for seed in 0..200 {
            let mut rng = Rng::new(seed);
            let keys = random_walk(&mut rng, 16);
            assert_eq!(keys.len(), 16);
            let (mut prev_a, mut prev_p) = (0.0f64, 0.0f64);
            for w in keys.windows(2) {
                let (da, dp) = (w[1][0] - w[0][0], w[1][1] - w[0][1]);
                assert!(da.abs() <= MAX_STEP_DEG && dp.abs() <= MAX_STEP_DEG);
                if prev_a.abs() > 5.0 {
                    assert!(da.abs() <= MAX_STEP_DEG / 2.0, "azimuth step after a large one is halved");
                }
                if prev_p.abs() > 5.0 {
                    assert!(dp.abs() <= MAX_STEP_DEG / 2.0 + 1e-9, "polar step after a large one is halved");
                }
                assert!((POLAR_MIN_DEG..=POLAR_MAX_DEG).contains(&w[1][1]));
                (prev_a, prev_p) = (da, dp);
            }
        }
    }

    #[test]
    fn interpolation_passes_through_keys_and_stays_smooth() {
        let keys = vec![[0.0, 90.0], [10.0, 80.0], [15.0, 85.0], [20.0, 100.0]];
        let f = interpolate(&keys, 31); // keys at frames 0, 10, 20, 30
        for (i, k) in keys.iter().enumerate() {
            let p = f[i * 10];
            assert!((p[0] - k[0]).abs() < 1e-9 && (p[1] - k[1]).abs() < 1e-9);
        }
        // No stop at a key: the step across key 1 is comparable to the steps around it.
        let step = |i: usize| (f[i + 1][0] - f[i][0]).abs();
        assert!(step(10) > 0.5 * step(9) && step(10) > 0.2);
        assert_eq!(interpolate(&keys[..1], 3), vec![[0.0, 90.0]; 3]);
    }

    #[test]
    fn framing_fills_80_percent_first_and_never_below_30() {
        let dims = [2.0, 1.0, 1.2];
        let t = SENSOR_MM / 2.0 / LENS_MM;
        let d = distance_for_fill(dims, 30.0, 70.0, t, 0.8);
        assert!((fill(dims, 30.0, 70.0, d, t) - 0.8).abs() < 1e-6);
        assert!(fill(dims, 30.0, 70.0, d * 2.0, t) < 0.5, "fill falls with distance");
        for index in 0..50 {
            if let Ok(p) = plan(&settings(), index) {
                assert!(p.camera.fill_min >= MIN_FILL - 1e-9 && p.camera.fill_max <= 1.0 + 1e-9);
                assert!(
                    p.camera
                        .positions
                        .iter()
                        .all(|q| (q[0].hypot(q[1]).hypot(q[2]) - p.camera.distance).abs() < 1e-9)
                );
            }
        }
    }

    #[test]
    fn a_thin_object_seen_edge_on_is_retried_or_rejected_with_a_reason() {
        let t = SENSOR_MM / 2.0 / LENS_MM;
        // A needle along x: end-on it is a dot (framed close), side-on it overflows the frame.
        let frames: Vec<[f64; 2]> = (0..10).map(|i| [i as f64 * 10.0, 90.0]).collect();
        let r = frame_camera([2.0, 0.02, 0.02], &frames, t);
        match r {
            Ok((_, _, mn, mx, f)) => assert!(mn >= MIN_FILL && mx <= 1.0 && f != 1.0),
            Err(reason) => assert!(reason.to_string().contains("framing failed"), "{reason}"),
        }
    }

    #[test]
    fn plans_are_deterministic_by_seed_and_index() {
        let s = settings();
        assert_eq!(plan(&s, 3), plan(&s, 3));
        assert_ne!(plan(&s, 3).unwrap().object, plan(&s, 4).unwrap().object);
        let mut other = s.clone();
        other.seed = 8;
        assert_ne!(plan(&s, 3).unwrap().camera.keys, plan(&other, 3).unwrap().camera.keys);
    }

    #[test]
    fn white_glaze_replaces_a_share_of_the_objects_and_leaves_the_rest_as_they_were() {
        let plain = settings();
        let mut half = settings();
        half.white_glaze = 0.5;
        let (mut glazed, mut n) = (0, 0);
        for i in 0..200 {
            let (a, b) = (plan(&plain, i).unwrap(), plan(&half, i).unwrap());
            n += 1;
            if b.material.texture.kind == "two_tone" {
                glazed += 1;
                assert!(matches!(b.object.family, Family::Cup | Family::Vessel), "{:?}", b.object.family);
                let wall = b.object.params["wall"].as_f64().unwrap();
                assert!((0.06..0.12).contains(&wall), "a thick wall: {wall}");
                let inside = b.material.texture.color_b;
                let (mx, mn) = (
                    inside.iter().cloned().fold(0.0, f64::max),
                    inside.iter().cloned().fold(1.0, f64::min),
                );
                assert!(mx >= 0.82 && mx - mn <= 0.08 * mx + 1e-9, "a white inside: {inside:?}");
                // Seen from above: every key tilted down (or at the walk's limit).
                for (ka, kb) in a.camera.keys.iter().zip(&b.camera.keys) {
                    assert!(kb.polar_deg <= ka.polar_deg && kb.polar_deg >= GLAZE_POLAR_MIN_DEG - 1e-9);
                }
                // The world is the scene's own, as without the glaze; the lights the same lamps,
                // placed relative to the tilted view.
                assert_eq!(a.world, b.world);
                let lamps = |p: &ScenePlan| p.lights.iter().map(|l| (l.energy_w, l.color)).collect::<Vec<_>>();
                assert_eq!(lamps(&a), lamps(&b));
            } else {
                assert_eq!(a, b, "sequence {i}: no glaze drawn, the plan as without the option");
            }
        }
        assert!((70..130).contains(&glazed), "{glazed} of {n} glazed at a share of 0.5");
        let mut all = settings();
        all.white_glaze = 1.0;
        assert!((0..20).all(|i| plan(&all, i).unwrap().material.texture.kind == "two_tone"));
    }

    #[test]
    fn splits_are_80_10_10_fixed_by_seed() {
        let n = 100;
        let splits: Vec<Split> = (0..n).map(|i| split_of(7, n, i)).collect();
        let count = |s: Split| splits.iter().filter(|x| **x == s).count();
        assert_eq!((count(Split::Train), count(Split::Val), count(Split::Test)), (80, 10, 10));
        assert_eq!(splits, (0..n).map(|i| split_of(7, n, i)).collect::<Vec<_>>());
        assert_ne!(splits, (0..n).map(|i| split_of(8, n, i)).collect::<Vec<_>>());
    }

    #[test]
    fn passes_mode_never_plans_a_metal() {
        let mut s = settings();
        s.gt = GtMode::Passes;
        for i in 0..60 {
            if let Ok(p) = plan(&s, i) {
                assert_ne!(p.material.class, MaterialClass::Metallic);
            }
        }
    }

    #[test]
    fn motion_bins_are_all_reachable() {
        let s = settings();
        let mut bins = std::collections::BTreeSet::new();
        for i in 0..200 {
            if let Ok(p) = plan(&s, i) {
                bins.insert(spade_core::dataset::MotionBin::of_degrees(p.camera.angular_displacement_deg).unwrap());
            }
        }
        assert_eq!(bins.len(), 4, "{bins:?}");
    }
}
