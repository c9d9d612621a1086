//! The aligned temporal model: the frame model on every frame, flow estimated between the frame
//! model's highlight-free estimates (highlights down-weighted: they move with the light, not the
//! surface), each neighbour of a window warped into the centre frame, then the fusion stage (an
//! ONNX graph, `candidates` -> `diffuse`) weighs the candidates per pixel. Flow, warping and
//! candidate assembly are Rust (`spade_core::align`) between the two ONNX graphs.
//!
//! A fusion stage trained on the learned flow (metadata `flow` = `learned`) gets its flow from
//! [`learned_flow`] instead: Lucas-Kanade on the input frames refined by a third ONNX graph
//! (experimental: that network does not learn yet, docs/aligned.md). One trained on the motion
//! model's flow (`flow` = `model`) gets Lucas-Kanade between neighbouring frames filled under
//! glare by planar models fitted around it (`spade_core::motion::step`), chained to farther
//! neighbours (`align::chain_by`). One trained on TV-L1 (`flow` = `tvl1`) gets TV-L1 between
//! neighbouring frames' estimates (`spade_core::tvl1::step`), chained and checked the same way
//! (`tvl1-plane`: ring planes only where the input is saturated, and there the steps' dominant
//! planes composed; `tvl1-model`: each step also filled by the motion model; `tvl1-ring`: each glare region of a
//! step filled by the plane its ring of trusted flow agrees on, `spade_core::motion::fill_rings`;
//! `tvl1-direct`: TV-L1 between the centre and each neighbour directly, no chain).
//!
//! Within one `process` call (a chunk of the video) every frame's window is centred on it; at the
//! chunk's (and the video's) ends the missing neighbours are marked invalid, so the output there
//! leans on fewer frames, down to the frame model's own estimate.

use crate::methods::{Method, MethodError, MethodKind};
use crate::model::OnnxModel;
use crate::onnx_method::{OnnxMethod, crop, pad_reflect};
use spade_core::Frame;
use spade_core::align::{self, Field, FlowParams, Grey, Neighbour, View};
use spade_core::motion;
use spade_core::tvl1::StepFill;
use std::collections::HashMap;
use std::time::Instant;

/// A flow step a -> a + 1 both ways, with the dominant planes `tvl1-plane` found.
type StepEntry = (Field, Field, Option<motion::Homography>, Option<motion::Homography>);

/// Identifies a frame by its content (working-resolution frames or tiles: cheap to hash).
fn frame_key(f: &Frame) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    f.dims().hash(&mut h);
    for v in f.data() {
        v.to_bits().hash(&mut h);
    }
    h.finish()
}

pub struct AlignedMethod {
    frame: OnnxMethod,
    fusion: OnnxModel,
    /// Neighbours before and after the centre.
    before: usize,
    after: usize,
    params: FlowParams,
    id: String,
    label: Option<String>,
    highlights: bool,
    last_highlight: Vec<Frame>,
    /// Milliseconds spent in the frame model, the flow and the fusion stage, summed over calls.
    pub timing: [f64; 3],
    /// Align by the dataset's exact flow (`set_exact_flow`) instead of estimating it: the oracle
    /// bound of the ablation, for evaluation only.
    pub oracle: bool,
    exact: Option<(Vec<Field>, Vec<Field>)>,
    /// The photometric validity test is waived where a highlight map exceeds this (the fusion
    /// file's `highlight_waiver`, as it was trained; 0: never).
    waiver: f32,
    /// The validity given to warped pixels in view that failed the checks (the fusion file's
    /// `unchecked`, as it was trained; 0: masked).
    unchecked: f32,
    /// Estimated flow: the forward-backward test waived where the centre is saturated
    /// (`motion::waive_under_glare`; metadata `waive_under_glare`, as it was trained).
    under_glare: bool,
    /// With `under_glare` on `tvl1-plane`: waive only in the glare regions whose ring the
    /// composed plane explains within this many pixels (`motion::explained_blind`; metadata
    /// `waive_fit`).
    waive_fit: Option<f32>,
    /// Under the centre's glare (its saturated regions that touch no edge of the frame,
    /// `motion::enclosed`), the masked lower median of the valid neighbours instead of the fusion
    /// stage's output (`align::glare_median`; metadata `glare_fill` = `median`, set at export: a
    /// rule after the trained stage, not part of its training), with its checks (metadata
    /// `glare_spread`, `glare_cover`, `glare_edge`; files without them: the spread alone).
    glare_median: Option<align::GlareRule>,
    /// The masked lower median as one more candidate of the fusion stage, as it was trained
    /// (`align::with_glare_median`; metadata `glare_candidate` = `median`).
    median_candidate: bool,
    /// `tvl1-plane`: each neighbour also aligned by the plain chain of the same steps, as more
    /// candidates valid only where the centre is saturated (`align::with_alternatives`; metadata
    /// `alternatives` = `chain`, as it was trained).
    alternatives: bool,
    /// The output let differ from the frame model's estimate only where that changed the input
    /// or the input is saturated (`align::Gate`; metadata `gate_radius`, `gate_change`, set at
    /// export: a rule after the trained stage; files without them: no gate).
    gate: Option<align::Gate>,
    /// Each warped neighbour checked against the centre's own unsaturated texture around every
    /// pixel and made invalid where it does not match (`align::TextureCheck`; metadata
    /// `check_radius`, `check_limit`, as it was trained or set at export; absent: no check).
    check: Option<align::TextureCheck>,
    /// `tvl1-plane`'s dominant planes and the rules under the centre's glare (the waiver, the
    /// median candidate, the second alignment) take only its white pixels as glare
    /// (`motion::glare_mask`; metadata `glare_mask` = `white`; `any` or absent: any channel
    /// saturated, as runs from before it were trained).
    white_glare: bool,
    /// `tvl1-plane`: in the centre's glare regions whose ring the composed plane does not explain
    /// within this many pixels (`motion::explained_blind`), every neighbour is invalid: the plane
    /// moves those pixels to another part of the surface (metadata `plane_check`; absent: none).
    plane_check: Option<f32>,
    /// `tvl1-plane` only: the composed plane under the centre's glare refined photometrically
    /// between the two frames' estimates (`motion::refined_planes`; metadata `plane_refine` =
    /// `photometric`, or `set_plane_refine`; absent: the composed plane as it is).
    plane_refine: bool,
    /// `tvl1-plane` only: in each of the centre's enclosed glare regions a neighbour is invalid
    /// where the region's own motion to it (its shape found again in the neighbour's glare) is
    /// more than this share of the frame's short side off the plane the neighbour is moved by
    /// there (`motion::off_plane_regions`: a white object's face, not a glare; metadata
    /// `region_check`; absent: none).
    region_check: Option<f32>,
    /// The learned flow refinement (`pair` -> `flow`, spade-train export-flow): flow is then
    /// Lucas-Kanade on the input frames refined by it, instead of Lucas-Kanade on the frame
    /// model's estimates.
    refine: Option<OnnxModel>,
    /// The centres whose outputs are used in the next calls (`Method::set_emit`; `None`: all).
    emit: Option<std::ops::Range<usize>>,
    /// The last call's frame-model outputs (estimate, highlight map) and flow steps, by the
    /// content of the frames they are of: overlapping windows share frames, and what was computed
    /// for them is not computed again.
    /// Each entry carries the window (`epoch`) it was last used in; entries older than the last
    /// window are dropped. A window is one `set_emit` (the tiles of a window are several calls),
    /// or one call where no `set_emit` comes (spade-report's whole sequences).
    est_cache: HashMap<u64, ((Frame, Frame), u64)>,
    step_cache: HashMap<(u64, u64), (StepEntry, u64)>,
    epoch: u64,
    hinted: bool,
    /// Run the flow and the stage also for centres whose gate is shut on the whole frame, whose
    /// output is the estimate either way (`align::Gate::is_shut`): a check of that, slower.
    pub fuse_everywhere: bool,
    /// Centres output so far: fused, and passed by a gate shut on the whole frame.
    gate_counts: GateCounts,
}

/// The aligned model's centres so far: how many went through the flow and the fusion stage, and
/// how many its gate was shut on (no glare it opens on: the frame model's estimate, no flow).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GateCounts {
    pub fused: u64,
    pub shut: u64,
}

/// Neighbours before and after the centre for a window of `w` frames (w >= 1).
pub fn window_sides(w: usize) -> (usize, usize) {
    let w = w.max(1);
    let before = (w - 1) / 2;
    (before, w - 1 - before)
}

/// The flows a fusion file's `flow` metadata may name (spade-train's `FlowSource`): `exact` files
/// align by Lucas-Kanade's direct flow unless `--exact-flow` gives them the dataset's.
pub const FLOWS: [&str; 10] = [
    "estimated",
    "exact",
    "learned",
    "model",
    "tvl1",
    "tvl1-model",
    "tvl1-ring",
    "tvl1-direct",
    "tvl1-plane",
    "tvl1-plane-learned",
];

impl AlignedMethod {
    /// `window`: frames fused per output frame (centre included).
    pub fn new(frame: OnnxMethod, fusion: OnnxModel, window: usize, id: String) -> Result<AlignedMethod, MethodError> {
        if fusion.names != crate::model::Names::FUSION {
            return Err(MethodError::Model(format!(
                "{id}: the fusion stage must take `candidates` (a spade-train export-fusion file); --temporal runs the aligned model, whose --model is its fusion stage: a frame or LSTM temporal model runs with --method frame or --method temporal"
            )));
        }
        if frame.is_temporal() {
            return Err(MethodError::Model(format!(
                "{id}: the aligned model's first stage must be a frame model"
            )));
        }
        let (before, after) = window_sides(window);
        let waiver = fusion.metadata.get("highlight_waiver").and_then(|v| v.parse().ok()).unwrap_or(0.0);
        // Files from before the field masked every pixel that failed the checks.
        let unchecked: f32 = fusion.metadata.get("unchecked").and_then(|v| v.parse().ok()).unwrap_or(0.0);
        if !(0.0..1.0).contains(&unchecked) {
            return Err(MethodError::Model(format!(
                "{id}: the fusion file's `unchecked` validity {unchecked} is not in [0, 1)"
            )));
        }
        let md = |key: &str| fusion.metadata.get(key).map(String::as_str);
        let refuse = |key: &str, v: &str, want: &str| MethodError::Model(format!("{id}: the fusion file's `{key}` is `{v}`, not {want}"));
        let under_glare = match md("waive_under_glare") {
            None | Some("false") => false,
            Some("true") => true,
            Some(v) => return Err(refuse("waive_under_glare", v, "true or false")),
        };
        // A distance in pixels, 0 or more (absent: None).
        let pixels = |key: &str| -> Result<Option<f32>, MethodError> {
            md(key)
                .map(|v| {
                    v.parse::<f32>()
                        .ok()
                        .filter(|x| x.is_finite() && *x >= 0.0)
                        .ok_or_else(|| refuse(key, v, "a finite number of pixels >= 0"))
                })
                .transpose()
        };
        let waive_fit = pixels("waive_fit")?;
        if waive_fit.is_some() && !(under_glare && md("flow") == Some("tvl1-plane")) {
            return Err(MethodError::Model(format!(
                "{id}: the fusion file's `waive_fit` limits the waiver under glare of `tvl1-plane`, and it has no such waiver"
            )));
        }
        let glare_median = match md("glare_fill") {
            None | Some("none") => None,
            Some("median") => {
                let d = align::GlareRule::SPREAD_ONLY;
                let number = |key: &str, default: f32| match md(key) {
                    None => Ok(default),
                    Some(v) => v
                        .parse::<f32>()
                        .ok()
                        .filter(|x| !x.is_nan() && *x >= 0.0)
                        .ok_or_else(|| refuse(key, v, "a number >= 0 (inf allowed)")),
                };
                Some(align::GlareRule {
                    spread: number("glare_spread", d.spread)?,
                    cover: number("glare_cover", d.cover)?,
                    edge: number("glare_edge", d.edge)?,
                })
            }
            Some(v) => return Err(refuse("glare_fill", v, "none or median")),
        };
        let median_candidate = match md("glare_candidate") {
            None | Some("none") => false,
            Some("median") => true,
            Some(v) => return Err(refuse("glare_candidate", v, "none or median")),
        };
        let alternatives = match md("alternatives") {
            None | Some("none") => false,
            Some("chain") if md("flow") == Some("tvl1-plane") && waive_fit.is_none() => true,
            Some("chain") => {
                return Err(MethodError::Model(format!(
                    "{id}: the fusion file's second alignment (`alternatives` = `chain`) is tvl1-plane's plain chain, without `waive_fit`"
                )));
            }
            Some(v) => return Err(refuse("alternatives", v, "none or chain")),
        };
        let gate = match md("gate_radius") {
            None | Some("0") => None,
            Some(v) => {
                let radius = v
                    .parse::<usize>()
                    .map_err(|_| refuse("gate_radius", v, "a whole number of pixels"))?;
                let change = match md("gate_change") {
                    None => align::Gate::CHANGE,
                    Some(c) => c
                        .parse::<f32>()
                        .ok()
                        .filter(|x| x.is_finite() && *x >= 0.0)
                        .ok_or_else(|| refuse("gate_change", c, "a finite number >= 0"))?,
                };
                let depth = match md("gate_depth") {
                    None => 0,
                    Some(d) => d
                        .parse::<usize>()
                        .map_err(|_| refuse("gate_depth", d, "a whole number of pixels"))?,
                };
                let enclosed = match md("gate_enclosed") {
                    None | Some("false") => false,
                    Some("true") => true,
                    Some(e) => return Err(refuse("gate_enclosed", e, "true or false")),
                };
                Some(align::Gate {
                    radius,
                    change,
                    depth,
                    enclosed,
                })
            }
        };
        let check = match md("check_limit") {
            None | Some("0") => None,
            Some(v) => {
                let limit = v
                    .parse::<f32>()
                    .ok()
                    .filter(|x| x.is_finite() && *x > 0.0)
                    .ok_or_else(|| refuse("check_limit", v, "a finite number > 0"))?;
                let r = md("check_radius").unwrap_or("");
                let radius = r
                    .parse::<usize>()
                    .ok()
                    .filter(|&r| r >= 1)
                    .ok_or_else(|| refuse("check_radius", r, "a whole number of pixels, 1 or more"))?;
                Some(align::TextureCheck { radius, limit })
            }
        };
        let white_glare = match md("glare_mask") {
            None | Some("any") => false,
            Some("white") => true,
            Some(v) => return Err(refuse("glare_mask", v, "any or white")),
        };
        let plane_check = pixels("plane_check")?;
        let plane_refine = match md("plane_refine") {
            None | Some("none") => false,
            Some("photometric") if md("flow") == Some("tvl1-plane") => true,
            Some("photometric") => {
                return Err(MethodError::Model(format!(
                    "{id}: the fusion file's `plane_refine` refines tvl1-plane's composed planes, and its flow is not tvl1-plane"
                )));
            }
            Some(v) => return Err(refuse("plane_refine", v, "none or photometric")),
        };
        let region_check = match md("region_check") {
            None => None,
            Some(v) if md("flow") != Some("tvl1-plane") => {
                return Err(MethodError::Model(format!(
                    "{id}: the fusion file's `region_check` ({v}) tests the planes of tvl1-plane, and its flow is not tvl1-plane"
                )));
            }
            Some(v) => Some(
                v.parse::<f32>()
                    .ok()
                    .filter(|x| *x > 0.0 && *x <= 1.0)
                    .ok_or_else(|| refuse("region_check", v, "a share of the frame's short side in (0, 1]"))?,
            ),
        };
        if plane_check.is_some() && md("flow") != Some("tvl1-plane") {
            return Err(MethodError::Model(format!(
                "{id}: the fusion file's `plane_check` tests tvl1-plane's composed planes, and its flow is not tvl1-plane"
            )));
        }
        // The flow it was trained on decides how this method aligns: one it does not know would
        // silently get another flow than the one it learned to trust.
        if let Some(f) = fusion.metadata.get("flow")
            && !FLOWS.contains(&f.as_str())
        {
            return Err(MethodError::Model(format!(
                "{id}: the fusion file was trained on flow `{f}`, which this spade-infer does not know (it knows {})",
                FLOWS.join(", ")
            )));
        }
        let mut frame = frame;
        frame.set_highlights(true);
        Ok(AlignedMethod {
            frame,
            fusion,
            before,
            after,
            params: FlowParams::default(),
            id,
            label: None,
            highlights: true,
            last_highlight: Vec::new(),
            timing: [0.0; 3],
            oracle: false,
            exact: None,
            waiver,
            unchecked,
            under_glare,
            waive_fit,
            glare_median,
            median_candidate,
            alternatives,
            gate,
            check,
            white_glare,
            plane_check,
            plane_refine,
            region_check,
            refine: None,
            emit: None,
            est_cache: HashMap::new(),
            step_cache: HashMap::new(),
            epoch: 0,
            hinted: false,
            fuse_everywhere: false,
            gate_counts: GateCounts::default(),
        })
    }
    /// Align by the learned flow refinement (`pair` -> `flow`); `hash` identifies it in the id.
    pub fn set_flow_model(&mut self, model: OnnxModel, hash: &str) -> Result<(), MethodError> {
        if model.names != crate::model::Names::FLOW {
            return Err(MethodError::Model(format!(
                "{}: the flow model must take `pair` (a spade-train export-flow file)",
                self.id
            )));
        }
        self.refine = Some(model);
        self.id = format!("{}+flow@{hash}", self.id);
        Ok(())
    }
    /// Whether the fusion file was trained on a learned flow (its `flow` metadata: `learned`, the
    /// refinement of Lucas-Kanade, or `tvl1-plane-learned`, the refinement of `tvl1-plane`'s
    /// chain): it then needs the flow model.
    pub fn wants_learned_flow(&self) -> bool {
        self.fusion
            .metadata
            .get("flow")
            .is_some_and(|f| f == "learned" || f == "tvl1-plane-learned")
    }
    /// Whether the fusion file was trained on the motion model's chained flow (`flow` = `model`).
    pub fn wants_model_flow(&self) -> bool {
        self.fusion.metadata.get("flow").is_some_and(|f| f == "model")
    }
    /// Whether the fusion file was trained on TV-L1 between neighbouring frames, chained
    /// (`flow` = `tvl1`), the same filled by the motion model (`tvl1-model`) or by ring planes
    /// (`tvl1-ring`): `Some(what fills it)`.
    pub fn wants_tvl1_flow(&self) -> Option<StepFill> {
        match self.fusion.metadata.get("flow").map(String::as_str) {
            Some("tvl1") => Some(StepFill::Plain),
            Some("tvl1-model") => Some(StepFill::Model(motion::FillParams::default())),
            Some("tvl1-ring") => Some(StepFill::Rings(motion::RingParams::default())),
            _ => None,
        }
    }
    /// Whether the fusion file was trained on TV-L1 steps filled by ring planes where the input is
    /// saturated, the centre's saturated pixels moved by the steps' dominant planes composed
    /// (`flow` = `tvl1-plane`: `spade_core::tvl1::plane_step`, `motion::chain_planes`).
    /// `tvl1-plane-learned`: the same chain, refined by the flow model ([`refined_chain`]).
    pub fn wants_tvl1_plane(&self) -> bool {
        self.fusion
            .metadata
            .get("flow")
            .is_some_and(|f| f == "tvl1-plane" || f == "tvl1-plane-learned")
    }
    /// Whether the fusion file wants TV-L1 estimated directly between the centre and each
    /// neighbour (`flow` = `tvl1-direct`), not chained through single steps.
    pub fn wants_tvl1_direct(&self) -> bool {
        self.fusion.metadata.get("flow").is_some_and(|f| f == "tvl1-direct")
    }
    pub fn set_label(&mut self, l: &str) {
        self.label = Some(l.into());
    }
    /// Only glare regions at least `depth` pixels deep open the gate from now on (its
    /// `align::Gate::depth`; 0 or 1: every region), whatever the fusion file says. A stage
    /// without a gate has nothing this could act on: an error.
    pub fn set_gate_depth(&mut self, depth: usize) -> Result<(), String> {
        match &mut self.gate {
            Some(g) => {
                g.depth = depth;
                Ok(())
            }
            None => Err("this fusion stage has no gate (metadata `gate_radius`), so a gate depth has nothing to act on".into()),
        }
    }
    /// The composed plane under the centre's glare refined photometrically from now on (on) or
    /// not (off), whatever the fusion file says (`plane_refine`). Only `tvl1-plane` has composed
    /// planes: on for another flow is an error.
    pub fn set_plane_refine(&mut self, on: bool) -> Result<(), String> {
        if on && self.fusion.metadata.get("flow").map(String::as_str) != Some("tvl1-plane") {
            return Err("--plane-refine refines tvl1-plane's composed planes, and this fusion stage's flow is not tvl1-plane".into());
        }
        self.plane_refine = on;
        Ok(())
    }
    pub fn window(&self) -> usize {
        self.before + 1 + self.after
    }
}

/// Flow from frame `a` to frame `b` by the learned refinement: Lucas-Kanade on the frames' luma
/// (`align::initial_flow`), refined by the network; frames reflected out to a multiple of the
/// network's stride and the field cropped back.
pub fn learned_flow(model: &mut OnnxModel, a: &Frame, b: &Frame) -> Result<Field, MethodError> {
    refine_padded(model, a, b, align::initial_flow)
}

/// `init`, the flow from frame `a` to frame `b` (`tvl1-plane`'s chain between the frame model's
/// estimates), refined by the learned correction; frames reflected and the field extended by its
/// edge out to a multiple of the network's stride, the result cropped back.
pub fn refined_chain(model: &mut OnnxModel, a: &Frame, b: &Frame, init: &Field) -> Result<Field, MethodError> {
    let (w, h) = a.dims();
    refine_padded(model, a, b, |pa, _| {
        let (pw, ph) = pa.dims();
        if (pw, ph) == (w, h) {
            return init.clone();
        }
        let mut f = Field::zeros(pw, ph);
        for y in 0..ph {
            for x in 0..pw {
                let i = y.min(h - 1) * w + x.min(w - 1);
                f.u[y * pw + x] = init.u[i];
                f.v[y * pw + x] = init.v[i];
            }
        }
        f
    })
}

/// The refinement network on frames `a`, `b` reflected out to a multiple of its stride, from the
/// initial flow `init` gives on the padded frames; the refined field cropped back.
fn refine_padded(model: &mut OnnxModel, a: &Frame, b: &Frame, init: impl Fn(&Frame, &Frame) -> Field) -> Result<Field, MethodError> {
    let (w, h) = a.dims();
    let s = align::REFINE_STRIDE;
    let (pw, ph) = (w.div_ceil(s) * s, h.div_ceil(s) * s);
    let (pa, pb) = if (pw, ph) == (w, h) {
        (a.clone(), b.clone())
    } else {
        (pad_reflect(a, pw, ph), pad_reflect(b, pw, ph))
    };
    let x = align::refine_input(pa.data(), pb.data(), (pw, ph), &init(&pa, &pb), (0, 0));
    let r = model
        .run(&[1, align::REFINE_CHANNELS as i64, ph as i64, pw as i64], &x)
        .map_err(|e| MethodError::Model(e.to_string()))?;
    let f = align::field_from_planar(pw, ph, &r.diffuse);
    Ok(if (pw, ph) == (w, h) { f } else { f.crop(0, 0, w, h) })
}

/// The first channel of a grey map held in an RGB frame.
fn plane(f: &Frame) -> Vec<f32> {
    f.data().chunks_exact(3).map(|p| p[0]).collect()
}

impl Method for AlignedMethod {
    fn kind(&self) -> MethodKind {
        MethodKind::Aligned
    }
    fn id(&self) -> String {
        self.id.clone()
    }
    fn name(&self) -> String {
        self.label.clone().unwrap_or_else(|| "aligned".into())
    }
    fn is_temporal(&self) -> bool {
        true
    }
    fn training_side(&self) -> Option<usize> {
        self.frame.training_side()
    }
    fn take_highlight(&mut self) -> Option<Vec<Frame>> {
        self.highlights.then(|| std::mem::take(&mut self.last_highlight))
    }
    fn set_highlights(&mut self, on: bool) {
        self.highlights = on;
    }
    fn context(&self) -> usize {
        self.before.max(self.after)
    }
    fn gate_counts(&self) -> Option<GateCounts> {
        self.gate.map(|_| self.gate_counts)
    }
    fn set_emit(&mut self, range: std::ops::Range<usize>) {
        self.emit = Some(range);
        self.hinted = true;
        self.epoch += 1;
    }
    fn set_exact_flow(&mut self, flows: Option<Vec<spade_core::flow::Flow>>) {
        self.exact = flows.filter(|_| self.oracle).map(|f| {
            let fwd = f.iter().map(|x| Field::from_flow(x, true)).collect();
            let bwd = f.iter().map(|x| Field::from_flow(x, false)).collect();
            (fwd, bwd)
        });
    }
    fn process(&mut self, frames: &[Frame]) -> Result<Vec<Frame>, MethodError> {
        if frames.is_empty() {
            return Ok(Vec::new());
        }
        let t0 = Instant::now();
        if !self.hinted {
            self.epoch += 1;
        }
        let epoch = self.epoch;
        self.est_cache.retain(|_, (_, g)| *g + 1 >= epoch);
        self.step_cache.retain(|_, (_, g)| *g + 1 >= epoch);
        let keys: Vec<u64> = frames.iter().map(frame_key).collect();
        let todo: Vec<usize> = (0..frames.len()).filter(|i| !self.est_cache.contains_key(&keys[*i])).collect();
        let fresh: Vec<Frame> = todo.iter().map(|&i| frames[i].clone()).collect();
        let (mut fresh_est, mut fresh_maps) = if fresh.is_empty() {
            (Vec::new(), Vec::new())
        } else {
            (self.frame.process(&fresh)?, self.frame.take_highlight().unwrap_or_default())
        };
        if fresh_maps.len() != fresh.len() {
            return Err(MethodError::Model(format!("{}: the frame model gave no highlight maps", self.id)));
        }
        let mut fresh_iter = todo.iter().rev();
        let mut from_model: HashMap<usize, (Frame, Frame)> = HashMap::new();
        while let (Some(&i), Some(e), Some(m)) = (fresh_iter.next(), fresh_est.pop(), fresh_maps.pop()) {
            from_model.insert(i, (e, m));
        }
        let (mut estimates, mut maps) = (Vec::with_capacity(frames.len()), Vec::with_capacity(frames.len()));
        for (i, key) in keys.iter().enumerate() {
            if let Some(em) = from_model.remove(&i) {
                self.est_cache.insert(*key, (em, epoch));
            }
            let ((e, m), g) = self.est_cache.get_mut(key).expect("computed or cached above");
            *g = epoch;
            estimates.push(e.clone());
            maps.push(m.clone());
        }
        self.timing[0] += t0.elapsed().as_secs_f64() * 1e3;
        let (w, h) = frames[0].dims();
        // The fusion stage halves once: even sizes (reflected), cropped back at the end.
        let (pw, ph) = (w.div_ceil(2) * 2, h.div_ceil(2) * 2);
        let pad = |f: &Frame| if (pw, ph) == (w, h) { f.clone() } else { pad_reflect(f, pw, ph) };
        let inputs: Vec<Frame> = frames.iter().map(pad).collect();
        let ests: Vec<Frame> = estimates.iter().map(pad).collect();
        let hls: Vec<Vec<f32>> = maps.iter().map(|m| plane(&pad(m))).collect();
        let t1 = Instant::now();
        let greys: Vec<Grey> = ests.iter().map(Grey::luma).collect();
        let hmaps: Vec<Grey> = hls
            .iter()
            .map(|h| Grey {
                width: pw,
                height: ph,
                data: h.clone(),
            })
            .collect();
        let confs: Vec<Grey> = hls
            .iter()
            .map(|h| Grey {
                width: pw,
                height: ph,
                data: h.iter().map(|v| 1.0 - v.clamp(0.0, 1.0)).collect(),
            })
            .collect();
        let n = frames.len();
        if self.oracle {
            let ok = self
                .exact
                .as_ref()
                .is_some_and(|(f, _)| f.len() == n && f[0].width == pw && f[0].height == ph);
            if !ok {
                return Err(MethodError::Model(format!(
                    "{}: the exact-flow oracle (a fusion stage trained on the dataset's exact flow, or run as aligned-exact) needs the dataset's flow of the whole sequence (even frame sizes) in one call: it runs only in spade-report eval on a rendered split",
                    self.id
                )));
            }
        }
        let tvl1 = self.wants_tvl1_flow();
        let direct = self.wants_tvl1_direct() && self.exact.is_none();
        let planar = self.wants_tvl1_plane() && self.exact.is_none();
        // Checked as the motion model's flows are (photometric test waived under glare).
        let chained = (self.wants_model_flow() || tvl1.is_some() || direct || planar) && self.exact.is_none();
        let exact = self.exact.as_ref();
        let mut fields: HashMap<(usize, usize), Field> = HashMap::new();
        let mut refine = self.refine.as_mut();
        let params = self.params;
        // The motion model's single steps (a, a +- 1), computed once and shared by every centre.
        let unsure: Vec<Vec<bool>> = if chained {
            inputs.iter().zip(&hls).map(|(f, h)| motion::unsure(f.data(), h, pw, ph)).collect()
        } else {
            Vec::new()
        };
        // Where each input is saturated (`tvl1-plane`: the ring fill and the dominant planes there).
        let waive = self.under_glare && self.exact.is_none();
        let blind: Vec<Vec<bool>> = if planar
            || waive
            || self.glare_median.is_some()
            || self.median_candidate
            || self.alternatives
            || self.gate.is_some()
            || self.check.is_some()
        {
            inputs.iter().map(|f| motion::saturated(f.data(), pw, ph)).collect()
        } else {
            Vec::new()
        };
        // What the rules under the glare take as glare (white only, or `blind` itself).
        let white: Vec<Vec<bool>> = if self.white_glare {
            inputs.iter().map(|f| motion::glare(f.data(), pw, ph)).collect()
        } else {
            Vec::new()
        };
        let glare_of = |t: usize| -> &[bool] { if self.white_glare { &white[t] } else { &blind[t] } };
        let mut steps: HashMap<(usize, usize), Field> = HashMap::new();
        let mut planes: HashMap<(usize, usize), Option<motion::Homography>> = HashMap::new();
        let fill = motion::FillParams::default();
        let mut step_cache = std::mem::take(&mut self.step_cache);
        let keys = &keys;
        // Where each estimate lends itself to the planes' photometric refinement.
        let photo_use: Vec<Vec<bool>> = if planar && self.plane_refine {
            blind.iter().zip(&hls).map(|(b, m)| motion::photo_usable(b, m)).collect()
        } else {
            Vec::new()
        };
        let plane_refine = self.plane_refine;
        let mut photo_planes: HashMap<(usize, usize), Option<motion::Homography>> = HashMap::new();
        let mut flow_of = |a: usize,
                           b: usize,
                           fields: &mut HashMap<(usize, usize), Field>,
                           steps: &mut HashMap<(usize, usize), Field>,
                           planes: &mut HashMap<(usize, usize), Option<motion::Homography>>,
                           pyramids: &mut HashMap<usize, motion::PhotoPyramid>|
         -> Result<(), MethodError> {
            if fields.contains_key(&(a, b)) {
                return Ok(());
            }
            let f = match (exact, refine.as_deref_mut()) {
                (Some((fwd, bwd)), _) => align::chain(fwd, bwd, a, b),
                (None, Some(model)) if !planar => learned_flow(model, &inputs[a], &inputs[b])?,
                (None, None) if direct => spade_core::tvl1::estimate(
                    &greys[a],
                    &greys[b],
                    (Some(&confs[a]), Some(&confs[b])),
                    None,
                    &spade_core::tvl1::TvL1Params::default(),
                ),
                (None, refined) if chained => {
                    let (lo, hi) = (a.min(b), a.max(b));
                    for k in lo..hi {
                        if !steps.contains_key(&(k, k + 1))
                            && let Some(((ab, ba, pa, pb), g)) = step_cache.get_mut(&(keys[k], keys[k + 1]))
                        {
                            *g = epoch;
                            steps.insert((k, k + 1), ab.clone());
                            steps.insert((k + 1, k), ba.clone());
                            planes.insert((k, k + 1), *pa);
                            planes.insert((k + 1, k), *pb);
                        }
                        if !steps.contains_key(&(k, k + 1)) {
                            let view = |t: usize| motion::StepFrame {
                                grey: &greys[t],
                                conf: &confs[t],
                                unsure: &unsure[t],
                            };
                            let tp = spade_core::tvl1::TvL1Params::default();
                            let (ab, ba) = match &tvl1 {
                                _ if planar => {
                                    let ((ab, pa), (ba, pb)) =
                                        spade_core::tvl1::plane_step(&view(k), &view(k + 1), (glare_of(k), glare_of(k + 1)), &tp);
                                    planes.insert((k, k + 1), pa);
                                    planes.insert((k + 1, k), pb);
                                    (ab, ba)
                                }
                                Some(filled) => spade_core::tvl1::step(&view(k), &view(k + 1), &tp, filled),
                                None => motion::step(&view(k), &view(k + 1), &params, &fill),
                            };
                            let (pa, pb) = (
                                planes.get(&(k, k + 1)).copied().flatten(),
                                planes.get(&(k + 1, k)).copied().flatten(),
                            );
                            step_cache.insert((keys[k], keys[k + 1]), ((ab.clone(), ba.clone(), pa, pb), epoch));
                            steps.insert((k, k + 1), ab);
                            steps.insert((k + 1, k), ba);
                        }
                    }
                    let f = if planar {
                        let composed = |x: usize, y: usize| motion::composed_plane(x, y, |p, q| planes[&(p, q)]);
                        let plane = if plane_refine {
                            if !photo_planes.contains_key(&(a, b)) {
                                let given = (composed(a, b), composed(b, a));
                                // Without glare in either frame the refinement keeps the planes
                                // given (`refined_planes`): no pyramid is made for them.
                                let (ab, ba) = if glare_of(a).contains(&true) || glare_of(b).contains(&true) {
                                    for k in [a, b] {
                                        pyramids.entry(k).or_insert_with(|| motion::PhotoPyramid::new(&greys[k]));
                                    }
                                    motion::refined_planes_on(
                                        &pyramids[&a],
                                        &pyramids[&b],
                                        given,
                                        (&photo_use[a], &photo_use[b]),
                                        (glare_of(a), glare_of(b)),
                                    )
                                } else {
                                    given
                                };
                                photo_planes.insert((a, b), ab);
                                photo_planes.insert((b, a), ba);
                            }
                            photo_planes[&(a, b)]
                        } else {
                            composed(a, b)
                        };
                        motion::chain_with_plane(a, b, |x, y| &steps[&(x, y)], plane, glare_of(a))
                    } else {
                        align::chain_by(a, b, |x, y| &steps[&(x, y)])
                    };
                    match refined {
                        Some(model) => refined_chain(model, &ests[a], &ests[b], &f)?,
                        None => f,
                    }
                }
                (None, _) => align::estimate(&greys[a], &greys[b], Some(&confs[a]), Some(&confs[b]), &params),
            };
            fields.insert((a, b), f);
            Ok(())
        };
        // The second alignment (`alternatives`): the plain chain of the same steps (the oracle's
        // exact flow again, where it aligns).
        let mut alt_fields: HashMap<(usize, usize), Field> = HashMap::new();
        // Each frame's blurred pyramid for the plane refinement, made once and shared by its pairs.
        let mut pyramids: HashMap<usize, motion::PhotoPyramid> = HashMap::new();
        let mut counts = GateCounts::default();
        let mut out = Vec::with_capacity(n);
        let mut fusion_ms = 0.0;
        let emit = self.emit.clone().unwrap_or(0..n);
        for t in 0..n {
            // Fields no centre from t on needs are dropped (memory stays bounded by the window).
            fields.retain(|&(a, b), _| a.max(b) + self.before >= t);
            steps.retain(|&(a, b), _| a.max(b) + self.before >= t);
            planes.retain(|&(a, b), _| a.max(b) + self.before >= t);
            alt_fields.retain(|&(a, b), _| a.max(b) + self.before >= t);
            pyramids.retain(|&k, _| k + self.before >= t);
            if !emit.contains(&t) {
                // Not used (the pipeline takes it from another window): the estimate stands in.
                out.push(estimates[t].clone());
                continue;
            }
            // No glare the gate opens on in this frame: the gate would bring every pixel of the
            // stage's output back to the estimate, so the estimate is the output to the bit,
            // without the flow, the candidates or the stage.
            if let Some(g) = &self.gate
                && !self.fuse_everywhere
                && g.is_shut(inputs[t].data(), ests[t].data(), glare_of(t), (pw, ph))
            {
                counts.shut += 1;
                out.push(estimates[t].clone());
                continue;
            }
            counts.fused += 1;
            let lo = t.saturating_sub(self.before);
            let hi = (t + self.after).min(n - 1);
            for j in lo..=hi {
                if j != t {
                    flow_of(t, j, &mut fields, &mut steps, &mut planes, &mut pyramids)?;
                    flow_of(j, t, &mut fields, &mut steps, &mut planes, &mut pyramids)?;
                }
            }
            // As the fusion stage was trained: exact flow (the oracle) where Blender wrote a
            // vector; estimated flow forward-backward and photometrically consistent (waived on
            // highlights if the file says so).
            if self.alternatives {
                for j in (lo..=hi).filter(|&j| j != t) {
                    for (a, b) in [(t, j), (j, t)] {
                        alt_fields.entry((a, b)).or_insert_with(|| {
                            if planar {
                                align::chain_by(a, b, |x, y| &steps[&(x, y)])
                            } else {
                                fields[&(a, b)].clone()
                            }
                        });
                    }
                }
            }
            // The centre's enclosed glare regions, for `region_check`.
            let centre_regions = match self.region_check {
                Some(_) if planar => motion::regions(&motion::enclosed(glare_of(t), pw, ph), pw, ph),
                _ => Vec::new(),
            };
            let validity = |j: usize, fields: &HashMap<(usize, usize), Field>, plane: bool| -> Vec<bool> {
                let (tj, jt) = (&fields[&(t, j)], &fields[&(j, t)]);
                let mut v = match exact {
                    Some((fwd, bwd)) => align::exact_valid(tj, jt, &fwd[t], &bwd[t]),
                    None if chained => motion::valid(&greys[t], &greys[j], tj, jt, &unsure[t], &unsure[j]),
                    None => {
                        let m = (self.waiver > 0.0).then(|| (&hmaps[t], &hmaps[j], self.waiver));
                        align::valid_waived(&greys[t], &greys[j], tj, jt, m)
                    }
                };
                match self.waive_fit {
                    Some(tol) if waive && planar && plane => {
                        let m = motion::explained_blind((t, j), |x, y| &steps[&(x, y)], |x, y| planes[&(x, y)], glare_of(t), tol);
                        motion::waive_under_glare(&mut v, &m);
                    }
                    _ if waive => motion::waive_under_glare(&mut v, glare_of(t)),
                    _ => {}
                }
                if let Some(share) = self.region_check
                    && planar
                    && plane
                {
                    let limit = share as f64 * pw.min(ph) as f64;
                    let off = motion::off_plane_regions(&centre_regions, glare_of(j), &fields[&(t, j)], limit);
                    for (v, &o) in v.iter_mut().zip(&off) {
                        if o {
                            *v = false;
                        }
                    }
                }
                if let Some(tol) = self.plane_check
                    && planar
                    && plane
                {
                    let g = glare_of(t);
                    let m = motion::explained_blind((t, j), |x, y| &steps[&(x, y)], |x, y| planes[&(x, y)], g, tol);
                    for ((v, &g), &m) in v.iter_mut().zip(g).zip(&m) {
                        if g && !m {
                            *v = false;
                        }
                    }
                }
                v
            };
            let valid: HashMap<usize, Vec<bool>> = (lo..=hi).filter(|&j| j != t).map(|j| (j, validity(j, &fields, true))).collect();
            let view = |j: usize| View {
                input: inputs[j].data(),
                highlight: &hls[j],
            };
            let slots = align::window_slots(t, n, self.before, self.after, |j, _| {
                Some(Neighbour {
                    view: view(j),
                    field: &fields[&(t, j)],
                    valid: &valid[&j],
                })
            });
            let mut cand = align::candidates((pw, ph), view(t), ests[t].data(), &slots, (0, 0, pw, ph), self.unchecked);
            if let Some(c) = &self.check {
                c.apply(&mut cand, &slots, (pw, ph), &blind[t]);
            }
            let mut k = slots.len() as i64 + 1;
            if self.median_candidate {
                let under = motion::enclosed(glare_of(t), pw, ph);
                cand = align::with_glare_median(&cand, k as usize, (pw, ph), &under, &align::GlareRule::SPREAD_ONLY);
                k += 1;
            }
            // The rule after the stage (`glare_median`) sees the first alignment only.
            let fill = self.glare_median.as_ref().map(|rule| {
                let under = motion::enclosed(glare_of(t), pw, ph);
                align::glare_median(&cand, k as usize, (pw, ph), &under, rule)
            });
            if self.alternatives {
                let alt_valid: HashMap<usize, Vec<bool>> = (lo..=hi)
                    .filter(|&j| j != t)
                    .map(|j| (j, validity(j, &alt_fields, false)))
                    .collect();
                let slots_alt = align::window_slots(t, n, self.before, self.after, |j, _| {
                    Some(Neighbour {
                        view: view(j),
                        field: &alt_fields[&(t, j)],
                        valid: &alt_valid[&j],
                    })
                });
                let mut second = align::candidates((pw, ph), view(t), ests[t].data(), &slots_alt, (0, 0, pw, ph), self.unchecked);
                if let Some(c) = &self.check {
                    c.apply(&mut second, &slots_alt, (pw, ph), &blind[t]);
                }
                cand = align::with_alternatives(&cand, k as usize, &second, &slots_alt, (pw, ph), glare_of(t));
                k += slots_alt.len() as i64 - 1;
            }
            let tf = Instant::now();
            let r = self
                .fusion
                .run(&[1, k, align::CANDIDATE_CHANNELS as i64, ph as i64, pw as i64], &cand)
                .map_err(|e| MethodError::Model(e.to_string()))?;
            fusion_ms += tf.elapsed().as_secs_f64() * 1e3;
            let mut d = Frame::from_planar(pw, ph, &r.diffuse).map_err(|e| MethodError::Model(e.to_string()))?;
            if let Some(fill) = &fill {
                for (i, c) in fill.iter().enumerate() {
                    if let Some(c) = c {
                        d.data_mut()[i * 3..i * 3 + 3].copy_from_slice(c);
                    }
                }
            }
            if let Some(g) = &self.gate {
                g.apply(d.data_mut(), inputs[t].data(), ests[t].data(), glare_of(t), (pw, ph));
            }
            out.push(if (pw, ph) == (w, h) { d } else { crop(&d, 0, 0, w, h) });
        }
        self.gate_counts.fused += counts.fused;
        self.gate_counts.shut += counts.shut;
        self.step_cache = step_cache;
        self.timing[1] += t1.elapsed().as_secs_f64() * 1e3 - fusion_ms;
        self.timing[2] += fusion_ms;
        self.last_highlight = if self.highlights { maps } else { Vec::new() };
        Ok(out)
    }
}
