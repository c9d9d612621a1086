//! Training the aligned temporal model's fusion stage (`net::Fusion`).
//!
//! Its input is built the way spade-infer builds it at inference: the frame model's estimate and
//! highlight map of every frame (from DATA/cache/NAME, written by scripts/aligned_cache.sh with
//! the shipped frame model's ONNX file), neighbours warped into the centre frame by flow, and the
//! candidates assembled by `spade_core::align::candidates`. The flow is either **estimated** from
//! the frame model's estimates (`spade_core::align::estimate`, highlights down-weighted, as at
//! inference), the same filled under glare by planar motion models and chained across frames
//! (**model**, `spade_core::motion`), TV-L1 between neighbours chained the same way (**tvl1**,
//! `spade_core::tvl1`; **tvl1-model** filled by the motion model, **tvl1-ring** by each glare
//! region's ring plane, **tvl1-plane** by ring planes only where saturated and the steps' dominant
//! planes composed there), or the dataset's **exact** flow (the oracle arm); all with
//! forward-backward validity. Flows are computed once per dataset and kept in DATA/cache/NAME/SEQ/flow-*.bin.

use crate::fit::{MaskMode, State, pair_mask, psnr, save_vs, ssim_map, write_json};
use crate::model::{FusionConfig, FusionModel};
use half::f16;
use serde::{Deserialize, Serialize};
use spade_core::align::{self, Field, FlowParams, Grey, Neighbour, View};
use spade_core::dataset::{Manifest, Split};
use spade_core::folder::ImageFolder;
use spade_core::motion;
use spade_core::tvl1::StepFill;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tch::{Device, Kind, Tensor, nn, nn::OptimizerConfig};

/// Which flow aligns the neighbours.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum FlowSource {
    /// Estimated from the frame model's highlight-free estimates (what inference can do).
    Estimated,
    /// The dataset's exact flow (an oracle bound), composed across frames.
    Exact,
    /// Lucas-Kanade on the input frames refined by the learned flow network (`FuseConfig::flow_run`,
    /// spade-train flow), what `--method aligned --flow-model` does at inference.
    Learned,
    /// Lucas-Kanade between neighbouring frames' estimates, filled under glare by planar motion
    /// models fitted around it (`spade_core::motion::step`), chained to farther frames; the
    /// photometric test waived where either frame is unsure (`spade_core::motion::valid`).
    Model,
    /// TV-L1 between neighbouring frames' estimates, the data term weighted by 1 - highlight map
    /// (`spade_core::tvl1::step`), chained and checked as `Model`.
    Tvl1,
    /// As `Tvl1`, each step then filled by the motion model as `Model` fills Lucas-Kanade's.
    Tvl1Model,
    /// As `Tvl1`, each glare region of a step then filled by the plane its ring of trusted flow
    /// agrees on (`spade_core::motion::fill_rings`), left as TV-L1 gave it where no plane fits.
    Tvl1Ring,
    /// TV-L1 between the centre and each neighbour directly (no chain: a far neighbour's flow does
    /// not add up the single steps' errors), checked as `Model`.
    Tvl1Direct,
    /// As `Tvl1Ring`, the ring fill only where the input is saturated (`motion::saturated`), and
    /// the centre's saturated pixels moved by the steps' dominant planes composed
    /// (`spade_core::tvl1::plane_step`, `motion::chain_planes`); checked as `Model`.
    Tvl1Plane,
    /// `Tvl1Plane`'s chain refined by the learned correction (`FuseConfig::flow_run`, a
    /// `spade-train flow --chain-cache` run), checked as `Model` on the refined flows.
    Tvl1PlaneLearned,
}

impl FlowSource {
    pub fn name(self) -> &'static str {
        match self {
            FlowSource::Estimated => "estimated",
            FlowSource::Exact => "exact",
            FlowSource::Learned => "learned",
            FlowSource::Model => "model",
            FlowSource::Tvl1 => "tvl1",
            FlowSource::Tvl1Model => "tvl1-model",
            FlowSource::Tvl1Ring => "tvl1-ring",
            FlowSource::Tvl1Direct => "tvl1-direct",
            FlowSource::Tvl1Plane => "tvl1-plane",
            FlowSource::Tvl1PlaneLearned => "tvl1-plane-learned",
        }
    }
    /// Whether the flow needs a flow run (`--flow-run`).
    pub fn learned(self) -> bool {
        matches!(self, FlowSource::Learned | FlowSource::Tvl1PlaneLearned)
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FuseConfig {
    pub fusion: FusionConfig,
    pub data: PathBuf,
    #[serde(default)]
    pub mix: Vec<PathBuf>,
    /// The cache folder's name under each dataset's `cache/`.
    pub cache: String,
    pub flow: FlowSource,
    /// Neighbours on each side of the centre (the window is 2 * radius + 1 frames).
    pub radius: usize,
    pub epochs: usize,
    pub steps_per_epoch: usize,
    pub crop: usize,
    pub batch: usize,
    pub threads: i32,
    pub seed: u64,
    pub lr: f64,
    pub ssim_weight: f64,
    pub highlight_weight: f64,
    /// Chance that a neighbour is dropped (marked invalid) in training, so that the model copes
    /// with missing ones (ends of the video, occlusions, cuts).
    pub drop: f32,
    pub bf16: bool,
    #[serde(default)]
    pub dataset_id: String,
    /// Estimated flow: the photometric validity test is waived where a highlight map exceeds
    /// this (`align::valid_waived`); 0: never waived (runs from before the field).
    #[serde(default)]
    pub highlight_waiver: f32,
    /// `--flow learned`: the flow run (spade-train flow) whose best checkpoint refines the flow.
    #[serde(default)]
    pub flow_run: Option<PathBuf>,
    /// Draw crops from each dataset (`data` and every `mix`) equally often and keep the checkpoint
    /// with the best mean over the datasets of validation PSNR; false (runs from before the field):
    /// every sequence equally often, validation over the frames pooled.
    #[serde(default)]
    pub balance: bool,
    /// With `balance`: the share of training crops drawn from the `mix` datasets together (split
    /// equally among them), `data` taking the rest, and the checkpoint criterion weighting the
    /// datasets' validation PSNR alike; 0 (runs from before the field): every dataset equally
    /// often (`data` and one `mix`: 0.5 each).
    #[serde(default)]
    pub mix_share: f32,
    /// The validity given to a neighbour's pixel in view that failed the flow's checks
    /// (`align::candidates`): 0 (runs from before the field) masks it; in (0, 1) a soft prior.
    #[serde(default)]
    pub unchecked: f32,
    /// Estimated flow: a neighbour's pixel counts at the centre's saturated pixels without the
    /// forward-backward test (`motion::waive_under_glare`); false (runs from before the field):
    /// tested there too.
    #[serde(default)]
    pub waive_under_glare: bool,
    /// The masked lower median of the neighbours under the centre's glare (its saturated regions
    /// that touch no edge) as one more candidate (`align::with_glare_median`, spread only): the
    /// stage learns where to trust it. False (runs from before the field): no such candidate.
    #[serde(default)]
    pub median_candidate: bool,
    /// `tvl1-plane` only: each neighbour also aligned by the plain chain of the same TV-L1 steps
    /// (no composed planes), as more candidates valid only where the centre is saturated
    /// (`align::with_alternatives`), so that the stage learns under the glare which of the two
    /// alignments to trust (the composed plane is right on prints and pictures and far off on
    /// orbited boxes and bottles; docs/aligned.md, tenth session). False (runs from before the
    /// field): one alignment.
    #[serde(default)]
    pub alternatives: bool,
    /// Each neighbour checked against the centre's own unsaturated texture around every pixel
    /// (window radius `check_radius`) and made invalid where the mean difference there exceeds
    /// this (`align::TextureCheck`); 0 (runs from before the field): no check.
    #[serde(default)]
    pub check_limit: f32,
    #[serde(default)]
    pub check_radius: usize,
    /// Weight of a loss on the error the output adds over the frame model's estimate per pixel
    /// (mean over pixels of max(0, |out - target| - |estimate - target|)): the stage pays twice
    /// where it makes a pixel worse than the frame model already had it. 0 (runs from before the
    /// field): no such term.
    #[serde(default)]
    pub harm_weight: f64,
    /// `tvl1-plane`'s dominant planes (where they replace the chained dense flow) and the rules
    /// under the centre's glare (the waiver, the median candidate, the second alignment) take
    /// only its white pixels (every channel saturated, `motion::glare`) as glare, not a bright
    /// coloured surface saturated in one channel, whose texture the dense flow follows; false
    /// (runs from before the field): any channel (`motion::saturated`).
    #[serde(default)]
    pub white_glare: bool,
    /// The stage trained behind a gate that opens only on the centre's glare (`align::Gate` of
    /// this radius with `Gate::GLARE_ONLY`, on `white_glare`'s mask): the output is the frame
    /// model's estimate everywhere else, in the loss, in validation and at inference (the export
    /// carries the gate), so the stage learns only what to put under the glare, not to average
    /// neighbours over surfaces the centre already shows (which scores as denoising on renders
    /// with new grain each frame and as a loss on renders whose grain stays put). 0 (runs from
    /// before the field): no gate.
    #[serde(default)]
    pub gate: usize,
    /// With `gate`: only glare regions at least this deep open it (`align::Gate::depth`; 0:
    /// every region).
    #[serde(default)]
    pub gate_depth: usize,
    /// With `gate`: only glare regions that touch no edge of the frame open it
    /// (`align::Gate::enclosed`).
    #[serde(default)]
    pub gate_enclosed: bool,
    /// `tvl1-plane`: the composed plane under the centre's glare refined photometrically between
    /// the two frames' estimates, kept where the refinement back undoes it
    /// (`motion::refined_planes`); false (runs from before the field): the composed plane.
    #[serde(default)]
    pub plane_refine: bool,
    /// The learning rate falls along a half cosine from `lr` at the run's first step to 0 at its
    /// last (over `epochs` x `steps_per_epoch` steps, [`cosine_lr`]); false (runs from before
    /// the field): `lr` throughout.
    #[serde(default)]
    pub cosine: bool,
}

impl FuseConfig {
    /// What [`load`] needs to give `--flow tvl1-plane`'s links at `radius` from the frame-model
    /// cache `cache` (the learned flow correction's initial flow, `flownet`); the rest unused.
    pub(crate) fn chain(cache: &str, radius: usize) -> FuseConfig {
        FuseConfig {
            fusion: crate::model::FusionConfig {
                width: 0,
                lstm: false,
                median_prior: 0.0,
                agreement: 0.0,
            },
            data: PathBuf::new(),
            mix: Vec::new(),
            cache: cache.to_string(),
            flow: FlowSource::Tvl1Plane,
            radius,
            epochs: 0,
            steps_per_epoch: 0,
            crop: 0,
            batch: 0,
            threads: 1,
            seed: 0,
            lr: 0.0,
            ssim_weight: 0.0,
            highlight_weight: 0.0,
            drop: 0.0,
            bf16: false,
            dataset_id: String::new(),
            highlight_waiver: 0.0,
            flow_run: None,
            balance: false,
            mix_share: 0.0,
            unchecked: 0.0,
            waive_under_glare: false,
            median_candidate: false,
            alternatives: false,
            check_limit: 0.0,
            check_radius: 0,
            harm_weight: 0.0,
            white_glare: false,
            gate: 0,
            gate_depth: 0,
            gate_enclosed: false,
            plane_refine: false,
            cosine: false,
        }
    }

    /// The gate the stage is trained behind and exported with (None: `gate` 0).
    pub fn training_gate(&self) -> Option<align::Gate> {
        (self.gate > 0).then_some(align::Gate {
            radius: self.gate,
            change: align::Gate::GLARE_ONLY,
            depth: self.gate_depth,
            enclosed: self.gate_enclosed,
        })
    }

    /// The texture check the run's candidates are built with (None: `check_limit` 0).
    pub fn texture_check(&self) -> Option<align::TextureCheck> {
        (self.check_limit > 0.0).then_some(align::TextureCheck {
            radius: self.check_radius,
            limit: self.check_limit,
        })
    }
}

/// A field from one frame to another at half precision, with its validity.
pub struct Link {
    pub u: Vec<f16>,
    pub v: Vec<f16>,
    pub valid: Vec<bool>,
}

impl Link {
    pub(crate) fn new(f: &Field, valid: Vec<bool>) -> Link {
        Link {
            u: f.u.iter().map(|&x| f16::from_f32(x)).collect(),
            v: f.v.iter().map(|&x| f16::from_f32(x)).collect(),
            valid,
        }
    }
    pub(crate) fn crop(&self, width: usize, x0: usize, y0: usize, w: usize, h: usize) -> (Field, Vec<bool>) {
        let mut f = Field::zeros(w, h);
        let mut valid = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let i = (y0 + y) * width + x0 + x;
                f.u[y * w + x] = self.u[i].to_f32();
                f.v[y * w + x] = self.v[i].to_f32();
                valid.push(self.valid[i]);
            }
        }
        (f, valid)
    }
}

/// A second field from a centre frame at some of its pixels only (`idx`: the centre's saturated
/// pixels, where [`FuseConfig::alternatives`]' second alignment differs from the first), with its
/// validity.
pub struct SparseLink {
    idx: Vec<u32>,
    u: Vec<f16>,
    v: Vec<f16>,
    valid: Vec<bool>,
}

impl SparseLink {
    /// `l` at the pixels where `keep` is true.
    fn new(l: &Link, keep: &[bool]) -> SparseLink {
        let idx: Vec<u32> = (0..keep.len()).filter(|&i| keep[i]).map(|i| i as u32).collect();
        SparseLink {
            u: idx.iter().map(|&i| l.u[i as usize]).collect(),
            v: idx.iter().map(|&i| l.v[i as usize]).collect(),
            valid: idx.iter().map(|&i| l.valid[i as usize]).collect(),
            idx,
        }
    }
    /// Over the region (x0, y0, w, h) of a frame `width` wide: `base` (the first alignment's
    /// crop) with this field put in where it is given, valid only there.
    fn crop_over(&self, width: usize, (x0, y0, w, h): (usize, usize, usize, usize), base: &Field) -> (Field, Vec<bool>) {
        let mut f = base.clone();
        let mut valid = vec![false; w * h];
        for (k, &i) in self.idx.iter().enumerate() {
            let (x, y) = (i as usize % width, i as usize / width);
            if x >= x0 && x < x0 + w && y >= y0 && y < y0 + h {
                let r = (y - y0) * w + x - x0;
                f.u[r] = self.u[k].to_f32();
                f.v[r] = self.v[k].to_f32();
                valid[r] = self.valid[k];
            }
        }
        (f, valid)
    }
}

/// One sequence with everything the fusion stage's input is built from (8-bit, as on disk).
pub struct AlignedSeq {
    pub id: String,
    pub frames: usize,
    pub width: usize,
    pub height: usize,
    /// The sequence's folder.
    pub(crate) path: PathBuf,
    pub(crate) specular: Vec<u8>,
    diffuse: Vec<u8>,
    pub(crate) estimate: Vec<u8>,
    highlight: Vec<u8>,
    /// links[t][slot]: centre t to t + offset(slot), offsets -radius..=radius without 0.
    pub(crate) links: Vec<Vec<Option<Link>>>,
    /// With [`FuseConfig::alternatives`]: alt[t][slot], the second alignment at t's saturated
    /// pixels; empty otherwise.
    pub(crate) alt: Vec<Vec<Option<SparseLink>>>,
}

pub fn offsets(radius: usize) -> Vec<i64> {
    (-(radius as i64)..=radius as i64).filter(|&o| o != 0).collect()
}

fn to_f32(b: &[u8]) -> Vec<f32> {
    b.iter().map(|&v| v as f32 / 255.0).collect()
}

impl AlignedSeq {
    fn frame_len(&self) -> usize {
        self.width * self.height
    }
    fn rgb(buf: &[u8], t: usize, n: usize) -> &[u8] {
        &buf[t * n * 3..(t + 1) * n * 3]
    }
}

pub(crate) fn read_rgb(folder: &Path, what: &str) -> anyhow::Result<(Vec<u8>, usize)> {
    let f = ImageFolder::open(folder).map_err(|e| anyhow::anyhow!("{what} {}: {e}", folder.display()))?;
    let mut v = Vec::new();
    for i in 0..f.len() {
        v.extend(f.read(i)?.to_rgb8());
    }
    Ok((v, f.len()))
}

fn grey_of(rgb: &[u8], w: usize, h: usize) -> Grey {
    let data = rgb
        .chunks_exact(3)
        .map(|p| (0.2126 * p[0] as f32 + 0.7152 * p[1] as f32 + 0.0722 * p[2] as f32) / 255.0)
        .collect();
    Grey { width: w, height: h, data }
}

/// Every pair of frames t < j within `radius` of each other, both ways: `pair(t, j)` gives the
/// flow t -> j with its validity and j -> t with its own, stored in t's slot +d and j's slot -d.
pub(crate) fn link_pairs(
    frames: usize,
    radius: usize,
    mut pair: impl FnMut(usize, usize) -> anyhow::Result<((Field, Vec<bool>), (Field, Vec<bool>))>,
) -> anyhow::Result<Vec<Vec<Option<Link>>>> {
    let offs = offsets(radius);
    let slot = |o: i64| offs.iter().position(|&x| x == o).expect("an offset");
    let mut links: Vec<Vec<Option<Link>>> = (0..frames).map(|_| (0..offs.len()).map(|_| None).collect()).collect();
    for t in 0..frames {
        for d in 1..=radius {
            let j = t + d;
            if j >= frames {
                break;
            }
            let ((tj, vt), (jt, vj)) = pair(t, j)?;
            links[t][slot(d as i64)] = Some(Link::new(&tj, vt));
            links[j][slot(-(d as i64))] = Some(Link::new(&jt, vj));
        }
    }
    Ok(links)
}

/// What the estimated flows are computed from, per frame: the estimate's luma, the highlight map
/// (channel 0 of the cached map) and the confidence 1 - map.
struct Looks {
    grey: Vec<Grey>,
    maps: Vec<Grey>,
    conf: Vec<Grey>,
}

impl Looks {
    fn new((frames, w, h): (usize, usize, usize), estimate: &[u8], highlight: &[u8]) -> Looks {
        let n = w * h;
        let grey = (0..frames).map(|t| grey_of(AlignedSeq::rgb(estimate, t, n), w, h)).collect();
        let maps: Vec<Grey> = (0..frames)
            .map(|t| Grey {
                width: w,
                height: h,
                data: AlignedSeq::rgb(highlight, t, n)
                    .chunks_exact(3)
                    .map(|p| p[0] as f32 / 255.0)
                    .collect(),
            })
            .collect();
        let conf = maps
            .iter()
            .map(|m| Grey {
                data: m.data.iter().map(|v| 1.0 - v).collect(),
                ..m.clone()
            })
            .collect();
        Looks { grey, maps, conf }
    }
}

/// Links of one sequence (flows t -> t+o and their validity), estimated or exact; with `chain`
/// (`tvl1-plane` only) also the plain chain of the same steps, written there (the second
/// alignment of `FuseConfig::alternatives`).
fn compute_links(
    dir: &Path,
    (frames, w, h): (usize, usize, usize),
    (estimate, highlight): (&[u8], &[u8]),
    radius: usize,
    (flow, chain): (FlowSource, Option<&Path>),
    (waiver, white, plane_refine): (f32, bool, bool),
    (specular, refine): (&[u8], Option<&crate::model::FlowModel>),
) -> anyhow::Result<Vec<Vec<Option<Link>>>> {
    anyhow::ensure!(
        !plane_refine || flow == FlowSource::Tvl1Plane,
        "the planes' photometric refinement is tvl1-plane's only, not {}'s",
        flow.name()
    );
    anyhow::ensure!(
        chain.is_none() || flow == FlowSource::Tvl1Plane,
        "the second alignment (the plain chain) is tvl1-plane's only, not {}'s",
        flow.name()
    );
    let n = w * h;
    let p = FlowParams::default();
    match flow {
        FlowSource::Estimated | FlowSource::Learned => {
            let Looks { grey, maps, conf } = Looks::new((frames, w, h), estimate, highlight);
            let check = |t: usize, j: usize, tj: &Field, jt: &Field| {
                let m = (waiver > 0.0).then(|| (&maps[t], &maps[j], waiver));
                align::valid_waived(&grey[t], &grey[j], tj, jt, m)
            };
            link_pairs(frames, radius, |t, j| {
                let (tj, jt) = match (flow, refine) {
                    (FlowSource::Learned, Some(model)) => (
                        crate::flownet::refined_flow(model, specular, (w, h), t, j)?,
                        crate::flownet::refined_flow(model, specular, (w, h), j, t)?,
                    ),
                    _ => (
                        align::estimate(&grey[t], &grey[j], Some(&conf[t]), Some(&conf[j]), &p),
                        align::estimate(&grey[j], &grey[t], Some(&conf[j]), Some(&conf[t]), &p),
                    ),
                };
                let (vt, vj) = (check(t, j, &tj, &jt), check(j, t, &jt, &tj));
                Ok(((tj, vt), (jt, vj)))
            })
        }
        FlowSource::Model | FlowSource::Tvl1 | FlowSource::Tvl1Model | FlowSource::Tvl1Ring => {
            let Looks { grey, maps, conf } = Looks::new((frames, w, h), estimate, highlight);
            let unsure: Vec<Vec<bool>> = (0..frames)
                .map(|t| motion::unsure(&to_f32(AlignedSeq::rgb(specular, t, n)), &maps[t].data, w, h))
                .collect();
            let view = |t: usize| motion::StepFrame {
                grey: &grey[t],
                conf: &conf[t],
                unsure: &unsure[t],
            };
            let fp = motion::FillParams::default();
            let mut steps: HashMap<(usize, usize), Field> = HashMap::new();
            for t in 0..frames.saturating_sub(1) {
                let tp = spade_core::tvl1::TvL1Params::default();
                let (ab, ba) = match flow {
                    FlowSource::Tvl1 => spade_core::tvl1::step(&view(t), &view(t + 1), &tp, &StepFill::Plain),
                    FlowSource::Tvl1Model => spade_core::tvl1::step(&view(t), &view(t + 1), &tp, &StepFill::Model(fp)),
                    FlowSource::Tvl1Ring => {
                        spade_core::tvl1::step(&view(t), &view(t + 1), &tp, &StepFill::Rings(motion::RingParams::default()))
                    }
                    _ => motion::step(&view(t), &view(t + 1), &p, &fp),
                };
                steps.insert((t, t + 1), ab);
                steps.insert((t + 1, t), ba);
            }
            let check = |t: usize, j: usize, tj: &Field, jt: &Field| motion::valid(&grey[t], &grey[j], tj, jt, &unsure[t], &unsure[j]);
            link_pairs(frames, radius, |t, j| {
                let tj = align::chain_by(t, j, |a, b| &steps[&(a, b)]);
                let jt = align::chain_by(j, t, |a, b| &steps[&(a, b)]);
                let (vt, vj) = (check(t, j, &tj, &jt), check(j, t, &jt, &tj));
                Ok(((tj, vt), (jt, vj)))
            })
        }
        FlowSource::Tvl1Plane | FlowSource::Tvl1PlaneLearned => {
            let Looks { grey, maps, conf } = Looks::new((frames, w, h), estimate, highlight);
            let est: Vec<Vec<f32>> = (0..frames).map(|t| to_f32(AlignedSeq::rgb(estimate, t, n))).collect();
            let correct = |a: usize, b: usize, f: Field| -> anyhow::Result<Field> {
                match (flow, refine) {
                    (FlowSource::Tvl1PlaneLearned, Some(model)) => crate::flownet::refine_field(model, &est[a], &est[b], (w, h), &f),
                    (FlowSource::Tvl1PlaneLearned, None) => anyhow::bail!("--flow tvl1-plane-learned needs --flow-run"),
                    _ => Ok(f),
                }
            };
            let unsure: Vec<Vec<bool>> = (0..frames)
                .map(|t| motion::unsure(&to_f32(AlignedSeq::rgb(specular, t, n)), &maps[t].data, w, h))
                .collect();
            let blind: Vec<Vec<bool>> = (0..frames)
                .map(|t| motion::glare_mask(&to_f32(AlignedSeq::rgb(specular, t, n)), w, h, white))
                .collect();
            let view = |t: usize| motion::StepFrame {
                grey: &grey[t],
                conf: &conf[t],
                unsure: &unsure[t],
            };
            let tp = spade_core::tvl1::TvL1Params::default();
            let mut steps: HashMap<(usize, usize), Field> = HashMap::new();
            let mut planes: HashMap<(usize, usize), Option<motion::Homography>> = HashMap::new();
            for t in 0..frames.saturating_sub(1) {
                let ((ab, pa), (ba, pb)) = spade_core::tvl1::plane_step(&view(t), &view(t + 1), (&blind[t], &blind[t + 1]), &tp);
                steps.insert((t, t + 1), ab);
                steps.insert((t + 1, t), ba);
                planes.insert((t, t + 1), pa);
                planes.insert((t + 1, t), pb);
            }
            let check = |t: usize, j: usize, tj: &Field, jt: &Field| motion::valid(&grey[t], &grey[j], tj, jt, &unsure[t], &unsure[j]);
            if let Some(path) = chain {
                let plain = link_pairs(frames, radius, |t, j| {
                    let tj = align::chain_by(t, j, |a, b| &steps[&(a, b)]);
                    let jt = align::chain_by(j, t, |a, b| &steps[&(a, b)]);
                    let (vt, vj) = (check(t, j, &tj, &jt), check(j, t, &jt, &tj));
                    Ok(((tj, vt), (jt, vj)))
                })?;
                write_links(path, &plain)?;
            }
            // Where each estimate lends itself to the planes' photometric refinement.
            let photo: Vec<Vec<bool>> = if plane_refine {
                (0..frames)
                    .map(|t| {
                        let sat = motion::saturated(&to_f32(AlignedSeq::rgb(specular, t, n)), w, h);
                        motion::photo_usable(&sat, &maps[t].data)
                    })
                    .collect()
            } else {
                Vec::new()
            };
            // Each frame's blurred pyramid for the refinement, made once for every pair it is in.
            let pyramids: Vec<motion::PhotoPyramid> = if plane_refine {
                grey.iter().map(motion::PhotoPyramid::new).collect()
            } else {
                Vec::new()
            };
            link_pairs(frames, radius, |t, j| {
                let composed = |a: usize, b: usize| motion::composed_plane(a, b, |x, y| planes[&(x, y)]);
                let (htj, hjt) = if plane_refine {
                    motion::refined_planes_on(
                        &pyramids[t],
                        &pyramids[j],
                        (composed(t, j), composed(j, t)),
                        (&photo[t], &photo[j]),
                        (&blind[t], &blind[j]),
                    )
                } else {
                    (composed(t, j), composed(j, t))
                };
                let tj = correct(t, j, motion::chain_with_plane(t, j, |a, b| &steps[&(a, b)], htj, &blind[t]))?;
                let jt = correct(j, t, motion::chain_with_plane(j, t, |a, b| &steps[&(a, b)], hjt, &blind[j]))?;
                let (vt, vj) = (check(t, j, &tj, &jt), check(j, t, &jt, &tj));
                Ok(((tj, vt), (jt, vj)))
            })
        }
        FlowSource::Tvl1Direct => {
            let Looks { grey, maps, conf } = Looks::new((frames, w, h), estimate, highlight);
            let unsure: Vec<Vec<bool>> = (0..frames)
                .map(|t| motion::unsure(&to_f32(AlignedSeq::rgb(specular, t, n)), &maps[t].data, w, h))
                .collect();
            let tp = spade_core::tvl1::TvL1Params::default();
            let est = |a: usize, b: usize| spade_core::tvl1::estimate(&grey[a], &grey[b], (Some(&conf[a]), Some(&conf[b])), None, &tp);
            let check = |t: usize, j: usize, tj: &Field, jt: &Field| motion::valid(&grey[t], &grey[j], tj, jt, &unsure[t], &unsure[j]);
            link_pairs(frames, radius, |t, j| {
                let (tj, jt) = (est(t, j), est(j, t));
                let (vt, vj) = (check(t, j, &tj, &jt), check(j, t, &jt, &tj));
                Ok(((tj, vt), (jt, vj)))
            })
        }
        FlowSource::Exact => exact_links(dir, frames, radius),
    }
}

/// Each link's validity from centre t with the forward-backward test waived where t's input
/// (`specular`, frames of `w` x `h` interleaved RGB) is saturated (`motion::waive_under_glare`;
/// `white`: in every channel, `motion::glare_mask`): applied to the cached links as they are read,
/// so the flow cache stays the same file.
pub(crate) fn waive_links_under_glare(links: &mut [Vec<Option<Link>>], specular: &[u8], (w, h): (usize, usize), white: bool) {
    let n = w * h;
    for (t, row) in links.iter_mut().enumerate() {
        let blind = motion::glare_mask(&to_f32(AlignedSeq::rgb(specular, t, n)), w, h, white);
        for l in row.iter_mut().flatten() {
            motion::waive_under_glare(&mut l.valid, &blind);
        }
    }
}

/// The dataset's exact flow t -> t+o (|o| <= radius) composed across frames (`align::chain`),
/// valid where `align::exact_valid` trusts it: the oracle's links, and the flow network's target.
pub fn exact_links(dir: &Path, frames: usize, radius: usize) -> anyhow::Result<Vec<Vec<Option<Link>>>> {
    let (fwd, bwd) = align::exact_steps(dir, frames)?;
    link_pairs(frames, radius, |t, j| {
        let (tj, jt) = (align::chain(&fwd, &bwd, t, j), align::chain(&fwd, &bwd, j, t));
        let vt = align::exact_valid(&tj, &jt, &fwd[t], &bwd[t]);
        let vj = align::exact_valid(&jt, &tj, &fwd[j], &bwd[j]);
        Ok(((tj, vt), (jt, vj)))
    })
}

const MAGIC: &[u8; 8] = b"SPDLNK01";

pub(crate) fn write_links(path: &Path, links: &[Vec<Option<Link>>]) -> anyhow::Result<()> {
    let mut b = Vec::new();
    b.extend_from_slice(MAGIC);
    for row in links {
        for l in row {
            match l {
                None => b.push(0),
                Some(l) => {
                    b.push(1);
                    b.extend(l.u.iter().flat_map(|x| x.to_le_bytes()));
                    b.extend(l.v.iter().flat_map(|x| x.to_le_bytes()));
                    b.extend(l.valid.iter().map(|&x| x as u8));
                }
            }
        }
    }
    spade_core::atomic::write_atomic(path, &b)?;
    Ok(())
}

pub fn read_links(path: &Path, frames: usize, slots: usize, n: usize) -> anyhow::Result<Vec<Vec<Option<Link>>>> {
    let b = std::fs::read(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    anyhow::ensure!(b.starts_with(MAGIC), "{}: not a SPADE flow cache", path.display());
    let mut p = MAGIC.len();
    let mut out = Vec::with_capacity(frames);
    let bad = || anyhow::anyhow!("{}: truncated flow cache (delete it to recompute)", path.display());
    for _ in 0..frames {
        let mut row = Vec::with_capacity(slots);
        for _ in 0..slots {
            let tag = *b.get(p).ok_or_else(bad)?;
            p += 1;
            if tag == 0 {
                row.push(None);
                continue;
            }
            anyhow::ensure!(b.len() >= p + n * 5, bad());
            let half = |s: &[u8]| s.chunks_exact(2).map(|c| f16::from_le_bytes([c[0], c[1]])).collect::<Vec<_>>();
            let u = half(&b[p..p + 2 * n]);
            let v = half(&b[p + 2 * n..p + 4 * n]);
            let valid = b[p + 4 * n..p + 5 * n].iter().map(|&x| x != 0).collect();
            p += 5 * n;
            row.push(Some(Link { u, v, valid }));
        }
        out.push(row);
    }
    anyhow::ensure!(p == b.len(), bad());
    Ok(out)
}

/// Load a split of a dataset with its cache; flows computed (in `threads` threads) if not cached.
pub fn load(root: &Path, split: Split, cfg: &FuseConfig, threads: usize) -> anyhow::Result<(String, Vec<AlignedSeq>)> {
    let m = Manifest::load(root)?;
    let cache = root.join("cache").join(&cfg.cache);
    anyhow::ensure!(
        cache.is_dir(),
        "{}: no frame-model cache (run scripts/aligned_cache.sh {} FRAME.onnx {})",
        cache.display(),
        root.display(),
        cfg.cache
    );
    let entries: Vec<_> = m.split(split).cloned().collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..threads.max(1) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(e) = entries.get(i) else { break };
                    let r = (|| -> anyhow::Result<AlignedSeq> {
                        let dir = root.join(&e.path);
                        let (specular, frames) = read_rgb(&dir.join("specular"), "input")?;
                        let (diffuse, _) = read_rgb(&dir.join("diffuse"), "target")?;
                        let c = cache.join(&e.id);
                        let (estimate, fe) = read_rgb(&c.join("estimate"), "frame-model estimate")?;
                        let (highlight, fh) = read_rgb(&c.join("highlight"), "frame-model highlight map")?;
                        anyhow::ensure!(
                            fe == frames && fh == frames,
                            "{}: cache has {fe}/{fh} frames, the sequence {frames}",
                            c.display()
                        );
                        let (w, h) = (e.width, e.height);
                        let waived = if cfg.flow == FlowSource::Estimated && cfg.highlight_waiver > 0.0 {
                            format!("-w{}", cfg.highlight_waiver)
                        } else {
                            String::new()
                        };
                        // Learned flow: the cache names the checkpoint (a retrained network
                        // gets its own file).
                        let refine = match (cfg.flow, &cfg.flow_run) {
                            (f, Some(run)) if f.learned() => Some(crate::flownet::load_flow_run(run)?),
                            (f, None) if f.learned() => anyhow::bail!("--flow {} needs --flow-run", f.name()),
                            _ => None,
                        };
                        let tag = match &refine {
                            Some((_, _, _, _, hash)) => format!("-{hash}"),
                            None => String::new(),
                        };
                        // The motion model's settings name its cache (a change gets its own file).
                        let tag = match (cfg.flow, motion::FillParams::default().beyond) {
                            (FlowSource::Model | FlowSource::Tvl1Model, Some(tol)) => format!("{tag}-b{tol}"),
                            _ => tag,
                        };
                        // So do TV-L1's (the first caches, 5 x 30 iterations, had no tag).
                        let tag = match cfg.flow {
                            FlowSource::Tvl1
                            | FlowSource::Tvl1Model
                            | FlowSource::Tvl1Ring
                            | FlowSource::Tvl1Direct
                            | FlowSource::Tvl1Plane
                            | FlowSource::Tvl1PlaneLearned => {
                                format!("{tag}-{}", spade_core::tvl1::TvL1Params::default().tag())
                            }
                            _ => tag,
                        };
                        // White-only glare changes where tvl1-plane's planes replace the flow.
                        let tag = match cfg.flow {
                            FlowSource::Tvl1Plane | FlowSource::Tvl1PlaneLearned if cfg.white_glare => format!("{tag}-white"),
                            _ => tag,
                        };
                        // So do the planes' photometric refinement and its settings.
                        let tag = if cfg.plane_refine {
                            format!("{tag}-photo{}r{}", motion::PHOTO_MAP, motion::PHOTO_ROUND_TRIP)
                        } else {
                            tag
                        };
                        let lp = c.join(format!("flow-{}{tag}-r{}{waived}.bin", cfg.flow.name(), cfg.radius));
                        let cp = c.join(format!("flow-{}-chain{tag}-r{}.bin", cfg.flow.name(), cfg.radius));
                        let slots = offsets(cfg.radius).len();
                        let chain_missing = cfg.alternatives && read_links(&cp, frames, slots, w * h).is_err();
                        let links = match read_links(&lp, frames, slots, w * h) {
                            Ok(l) if !chain_missing => l,
                            _ => {
                                let l = compute_links(
                                    &dir,
                                    (frames, w, h),
                                    (&estimate, &highlight),
                                    cfg.radius,
                                    (cfg.flow, cfg.alternatives.then_some(cp.as_path())),
                                    (cfg.highlight_waiver, cfg.white_glare, cfg.plane_refine),
                                    (&specular, refine.as_ref().map(|r| &r.1)),
                                )?;
                                write_links(&lp, &l)?;
                                l
                            }
                        };
                        let mut links = links;
                        if cfg.waive_under_glare && cfg.flow != FlowSource::Exact {
                            waive_links_under_glare(&mut links, &specular, (w, h), cfg.white_glare);
                        }
                        let alt = if cfg.alternatives {
                            let mut plain = read_links(&cp, frames, slots, w * h)?;
                            if cfg.waive_under_glare {
                                waive_links_under_glare(&mut plain, &specular, (w, h), cfg.white_glare);
                            }
                            plain
                                .iter()
                                .enumerate()
                                .map(|(t, row)| {
                                    let blind = motion::glare_mask(&to_f32(AlignedSeq::rgb(&specular, t, w * h)), w, h, cfg.white_glare);
                                    row.iter().map(|l| l.as_ref().map(|l| SparseLink::new(l, &blind))).collect()
                                })
                                .collect()
                        } else {
                            Vec::new()
                        };
                        Ok(AlignedSeq {
                            id: e.id.clone(),
                            path: dir.clone(),
                            frames,
                            width: w,
                            height: h,
                            specular,
                            diffuse,
                            estimate,
                            highlight,
                            links,
                            alt,
                        })
                    })();
                    results.lock().unwrap().push((i, r));
                }
            });
        }
    });
    let mut r = results.into_inner().unwrap();
    r.sort_by_key(|(i, _)| *i);
    let seqs = r.into_iter().map(|(_, s)| s).collect::<anyhow::Result<Vec<_>>>()?;
    Ok((m.dataset_id, seqs))
}

/// Candidates per centre: the window's frames, the masked lower median with `median_candidate`,
/// the second alignment of every neighbour with `alternatives`, the frame model's estimate.
pub fn candidate_count(cfg: &FuseConfig) -> usize {
    2 * cfg.radius + 2 + cfg.median_candidate as usize + if cfg.alternatives { 2 * cfg.radius } else { 0 }
}

/// The fusion input of one region of centre frame t: planar [K, 9, h, w] (K =
/// [`candidate_count`]), and the region's input and target (planar RGB). With
/// `cfg.median_candidate` the masked lower median as a candidate (`align::with_glare_median`
/// under the centre's enclosed saturated regions of the whole frame); with `cfg.alternatives`
/// the second alignment of each neighbour (`align::with_alternatives`, valid only where t is
/// saturated). A dropped neighbour is dropped in both alignments.
pub fn region_input(
    s: &AlignedSeq,
    t: usize,
    cfg: &FuseConfig,
    region: (usize, usize, usize, usize),
    dropped: &dyn Fn(usize) -> bool,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let (radius, unchecked, median) = (cfg.radius, cfg.unchecked, cfg.median_candidate);
    let n = s.frame_len();
    let (x0, y0, w, h) = region;
    let offs = offsets(radius);
    let lo = t.saturating_sub(radius);
    let hi = (t + radius).min(s.frames - 1);
    let inputs: Vec<Vec<f32>> = (lo..=hi).map(|j| to_f32(AlignedSeq::rgb(&s.specular, j, n))).collect();
    let hls: Vec<Vec<f32>> = (lo..=hi)
        .map(|j| {
            s.highlight[j * n * 3..(j + 1) * n * 3]
                .chunks_exact(3)
                .map(|p| p[0] as f32 / 255.0)
                .collect()
        })
        .collect();
    let est = to_f32(AlignedSeq::rgb(&s.estimate, t, n));
    let view = |j: usize| View {
        input: &inputs[j - lo],
        highlight: &hls[j - lo],
    };
    let crops: Vec<Option<(Field, Vec<bool>)>> = offs
        .iter()
        .enumerate()
        .map(|(k, _)| s.links[t][k].as_ref().map(|l| l.crop(s.width, x0, y0, w, h)))
        .collect();
    let slots = align::window_slots(t, s.frames, radius, radius, |j, k| match &crops[k] {
        Some((f, valid)) if !dropped(k) => Some(Neighbour {
            view: view(j),
            field: f,
            valid,
        }),
        _ => None,
    });
    let mut cand = align::candidates((s.width, s.height), view(t), &est, &slots, region, unchecked);
    let check = cfg.texture_check();
    let blind = (median || cfg.alternatives).then(|| motion::glare_mask(&inputs[t - lo], s.width, s.height, cfg.white_glare));
    let unseen = check.map(|_| motion::saturated(&inputs[t - lo], s.width, s.height));
    let in_region = |m: &[bool]| -> Vec<bool> {
        (y0..y0 + h)
            .flat_map(|y| m[y * s.width + x0..y * s.width + x0 + w].to_vec())
            .collect()
    };
    let blind_here = unseen.as_ref().map(|u| in_region(u));
    if let (Some(c), Some(b)) = (&check, &blind_here) {
        c.apply(&mut cand, &slots, (w, h), b);
    }
    let mut k = slots.len() + 1;
    if median {
        let under = in_region(&motion::enclosed(blind.as_ref().expect("computed"), s.width, s.height));
        cand = align::with_glare_median(&cand, k, (w, h), &under, &align::GlareRule::SPREAD_ONLY);
        k += 1;
    }
    if cfg.alternatives {
        let alt: Vec<Option<(Field, Vec<bool>)>> = offs
            .iter()
            .enumerate()
            .map(|(k, _)| match (&crops[k], s.alt.get(t).and_then(|row| row[k].as_ref())) {
                (Some((base, _)), Some(a)) => Some(a.crop_over(s.width, region, base)),
                _ => None,
            })
            .collect();
        let slots_alt = align::window_slots(t, s.frames, radius, radius, |j, k| match &alt[k] {
            Some((f, valid)) if !dropped(k) => Some(Neighbour {
                view: view(j),
                field: f,
                valid,
            }),
            _ => None,
        });
        let mut second = align::candidates((s.width, s.height), view(t), &est, &slots_alt, region, unchecked);
        if let (Some(c), Some(b)) = (&check, &blind_here) {
            c.apply(&mut second, &slots_alt, (w, h), b);
        }
        cand = align::with_alternatives(&cand, k, &second, &slots_alt, (w, h), &in_region(blind.as_ref().expect("computed")));
    }
    let planar = |buf: &[u8]| -> Vec<f32> {
        let mut v = vec![0.0; 3 * w * h];
        for y in 0..h {
            for x in 0..w {
                let i = ((y0 + y) * s.width + x0 + x) * 3 + t * n * 3;
                for c in 0..3 {
                    v[c * w * h + y * w + x] = buf[i + c] as f32 / 255.0;
                }
            }
        }
        v
    };
    (cand, planar(&s.specular), planar(&s.diffuse))
}

/// The training gate's weight over one region of centre frame t (row-major, `w * h`), computed
/// on the whole frame (the glare's widening crosses the region's edges) as spade-infer does;
/// None without a gate.
pub fn region_gate(s: &AlignedSeq, t: usize, cfg: &FuseConfig, (x0, y0, w, h): (usize, usize, usize, usize)) -> Option<Vec<f32>> {
    let gate = cfg.training_gate()?;
    let n = s.frame_len();
    let input = to_f32(AlignedSeq::rgb(&s.specular, t, n));
    let est = to_f32(AlignedSeq::rgb(&s.estimate, t, n));
    let glare = motion::glare_mask(&input, s.width, s.height, cfg.white_glare);
    let g = gate.weights(&input, &est, &glare, (s.width, s.height));
    Some(
        (y0..y0 + h)
            .flat_map(|y| g[y * s.width + x0..y * s.width + x0 + w].to_vec())
            .collect(),
    )
}

/// The frame model's estimate in a batch of candidates ([B, K, C, h, w] -> [B, 3, h, w]): the last
/// candidate's rgb.
fn estimate_of(cand: &Tensor) -> Tensor {
    let k = cand.size()[1];
    cand.narrow(1, k - 1, 1).narrow(2, 0, 3).squeeze_dim(1)
}

/// The stage's output behind the gate: est + g (out - est) ([B, K, C, h, w] candidates,
/// [B, 1, h, w] gate).
fn gated(out: &Tensor, cand: &Tensor, gate: Option<&Tensor>) -> Tensor {
    match gate {
        None => out.shallow_clone(),
        Some(g) => {
            let est = estimate_of(cand);
            &est + g * (out - &est)
        }
    }
}

struct FuseBatch {
    cand: Tensor,
    input: Tensor,
    target: Tensor,
    gate: Option<Tensor>,
}

/// The chance of each dataset (`data` first, then every `mix`) being drawn with `balance`:
/// equal, or with `mix_share` the mix datasets together that share and `data` the rest. None
/// without `balance` (every sequence equally often).
fn dataset_shares(cfg: &FuseConfig, datasets: usize) -> Option<Vec<f64>> {
    if !cfg.balance || datasets == 0 {
        return None;
    }
    if cfg.mix_share <= 0.0 || datasets == 1 {
        return Some(vec![1.0 / datasets as f64; datasets]);
    }
    let m = f64::from(cfg.mix_share);
    let mut w = vec![m / (datasets - 1) as f64; datasets];
    w[0] = 1.0 - m;
    Some(w)
}

/// One training sequence: a dataset drawn first by `shares` (see [`dataset_shares`]), otherwise
/// every sequence equally often. `groups` are the datasets' sequences; none is empty.
fn pick<'a>(groups: &'a [Vec<AlignedSeq>], shares: Option<&[f64]>, rng: &mut crate::data::Rng) -> &'a AlignedSeq {
    if let Some(w) = shares {
        let u = f64::from(rng.f32()) * w.iter().sum::<f64>();
        let (mut acc, mut k) = (0.0, groups.len() - 1);
        for (i, wi) in w.iter().enumerate() {
            acc += wi;
            if u < acc {
                k = i;
                break;
            }
        }
        let g = &groups[k];
        return &g[rng.below(g.len())];
    }
    let mut i = rng.below(groups.iter().map(Vec::len).sum());
    for g in groups {
        if i < g.len() {
            return &g[i];
        }
        i -= g.len();
    }
    unreachable!("the index is below the total")
}

fn sample(groups: &[Vec<AlignedSeq>], cfg: &FuseConfig, rng: &mut crate::data::Rng) -> FuseBatch {
    let crop = cfg.crop.min(groups.iter().flatten().map(|s| s.width.min(s.height)).min().unwrap()) / 4 * 4;
    let k = candidate_count(cfg);
    let (mut cand, mut inp, mut tgt, mut gate) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let shares = dataset_shares(cfg, groups.len());
    for _ in 0..cfg.batch {
        let s = pick(groups, shares.as_deref(), rng);
        let t = rng.below(s.frames);
        let (x0, y0) = (rng.below(s.width - crop + 1), rng.below(s.height - crop + 1));
        let drops: Vec<bool> = (0..2 * cfg.radius).map(|_| rng.f32() < cfg.drop).collect();
        let (c, i, g) = region_input(s, t, cfg, (x0, y0, crop, crop), &|k| drops[k]);
        let gw = region_gate(s, t, cfg, (x0, y0, crop, crop));
        let flip = rng.below(2) == 1;
        let fl = |v: Vec<f32>| -> Vec<f32> {
            if !flip {
                return v;
            }
            let mut o = v.clone();
            for (p, row) in v.chunks_exact(crop).enumerate() {
                for x in 0..crop {
                    o[p * crop + x] = row[crop - 1 - x];
                }
            }
            o
        };
        cand.extend(fl(c));
        inp.extend(fl(i));
        tgt.extend(fl(g));
        if let Some(gw) = gw {
            gate.extend(fl(gw));
        }
    }
    let (b, c) = (cfg.batch as i64, crop as i64);
    FuseBatch {
        cand: Tensor::from_slice(&cand).reshape([b, k as i64, align::CANDIDATE_CHANNELS as i64, c, c]),
        input: Tensor::from_slice(&inp).reshape([b, 3, c, c]),
        target: Tensor::from_slice(&tgt).reshape([b, 3, c, c]),
        gate: (!gate.is_empty()).then(|| Tensor::from_slice(&gate).reshape([b, 1, c, c])),
    }
}

fn loss(model: &FusionModel, cfg: &FuseConfig, b: &FuseBatch) -> (Tensor, [f64; 3]) {
    let (out, _) = model.forward(&b.cand);
    let out = gated(&out, &b.cand, b.gate.as_ref());
    let err = (&out - &b.target).abs();
    let l1 = err.mean(Kind::Float);
    let mask = pair_mask(&b.input, &b.target, 0.1, MaskMode::Brighter, 1);
    let hl = (&err * &mask).sum(Kind::Float) / (mask.sum(Kind::Float) * 3.0 + 1.0);
    let ssim: Tensor = 1.0 - ssim_map(&out, &b.target).mean(Kind::Float);
    let mut total = &l1 + &hl * cfg.highlight_weight + &ssim * cfg.ssim_weight;
    if cfg.harm_weight > 0.0 {
        let est = estimate_of(&b.cand);
        let harm = (&err - (&est - &b.target).abs()).relu().mean(Kind::Float);
        total += harm * cfg.harm_weight;
    }
    let parts = [l1.double_value(&[]), hl.double_value(&[]), ssim.double_value(&[])];
    (total, parts)
}

/// Validation over the datasets' val sequences: per dataset, the mean PSNR over every 4th frame
/// (whole frames) of the fused output and of the frame model's estimate (what the fusion has to
/// beat); and the two figures the run is judged by: with `balance` the datasets' means weighted
/// by their training shares ([`dataset_shares`]; a dataset without val sequences left out),
/// otherwise the frames pooled.
fn validate_all(model: &FusionModel, cfg: &FuseConfig, groups: &[Vec<AlignedSeq>]) -> (f64, f64, Vec<(f64, f64)>) {
    let per: Vec<(f64, f64, usize)> = groups.iter().map(|g| validate(model, cfg, g)).collect();
    let means: Vec<(f64, f64)> = per.iter().map(|&(a, e, n)| (a / n.max(1) as f64, e / n.max(1) as f64)).collect();
    let (a, e) = if let Some(w) = dataset_shares(cfg, groups.len()) {
        let used: Vec<(&(f64, f64), f64)> = means
            .iter()
            .zip(&per)
            .zip(&w)
            .filter(|((_, p), _)| p.2 > 0)
            .map(|((m, _), &w)| (m, w))
            .collect();
        let k = used.iter().map(|u| u.1).sum::<f64>().max(f64::MIN_POSITIVE);
        (
            used.iter().map(|(m, w)| m.0 * w).sum::<f64>() / k,
            used.iter().map(|(m, w)| m.1 * w).sum::<f64>() / k,
        )
    } else {
        let n = per.iter().map(|p| p.2).sum::<usize>().max(1) as f64;
        (per.iter().map(|p| p.0).sum::<f64>() / n, per.iter().map(|p| p.1).sum::<f64>() / n)
    };
    (a, e, means)
}

/// The sums of PSNR over every 4th frame of `seqs`, of the fused output and of the estimate, and
/// the frame count.
fn validate(model: &FusionModel, cfg: &FuseConfig, seqs: &[AlignedSeq]) -> (f64, f64, usize) {
    let (mut a, mut e, mut n) = (0.0, 0.0, 0);
    tch::no_grad(|| {
        for s in seqs {
            for t in (0..s.frames).step_by(4) {
                let (w, h) = (s.width / 2 * 2, s.height / 2 * 2);
                let (c, _, g) = region_input(s, t, cfg, (0, 0, w, h), &|_| false);
                let k = candidate_count(cfg) as i64;
                let cand = Tensor::from_slice(&c).reshape([1, k, align::CANDIDATE_CHANNELS as i64, h as i64, w as i64]);
                let tgt = Tensor::from_slice(&g).reshape([1, 3, h as i64, w as i64]);
                let (out, _) = model.forward(&cand);
                let g = region_gate(s, t, cfg, (0, 0, w, h)).map(|g| Tensor::from_slice(&g).reshape([1, 1, h as i64, w as i64]));
                let out = gated(&out, &cand, g.as_ref());
                a += psnr(&out.clamp(0.0, 1.0), &tgt);
                let est = estimate_of(&cand);
                e += psnr(&est, &tgt);
                n += 1;
            }
        }
    });
    (a, e, n)
}

/// The learning rate at `step` (0-based, counted over the whole run) of a run of `total` steps
/// whose rate falls along a half cosine from `base` to 0: `base` at step 0, half of it halfway,
/// and above 0 at the last step (which is step `total - 1`).
pub fn cosine_lr(base: f64, step: usize, total: usize) -> f64 {
    let t = step as f64 / total.max(1) as f64;
    base * 0.5 * (1.0 + (std::f64::consts::PI * t.min(1.0)).cos())
}

/// Train (or with `resume`, continue) a fusion run in `dir`.
pub fn fit_fusion(dir: &Path, mut cfg: FuseConfig, resume: bool, quiet: bool) -> anyhow::Result<State> {
    anyhow::ensure!(
        !cfg.alternatives || cfg.flow == FlowSource::Tvl1Plane,
        "the second alignment (alternatives) is tvl1-plane's plain chain, not {}'s",
        cfg.flow.name()
    );
    tch::set_num_threads(cfg.threads);
    let t_load = Instant::now();
    let mut train = Vec::new();
    let mut val = Vec::new();
    let mut ids = Vec::new();
    for root in std::iter::once(&cfg.data).chain(&cfg.mix) {
        let (id, tr) = load(root, Split::Train, &cfg, 2)?;
        let (_, va) = load(root, Split::Val, &cfg, 2)?;
        anyhow::ensure!(!tr.is_empty(), "{}: no training sequences", root.display());
        ids.push(id);
        train.push(tr);
        val.push(va);
    }
    cfg.dataset_id = ids.join("+");
    if !quiet {
        eprintln!(
            "fuse: {} train / {} val sequences with {} flow loaded in {:.0} s",
            train.iter().map(Vec::len).sum::<usize>(),
            val.iter().map(Vec::len).sum::<usize>(),
            cfg.flow.name(),
            t_load.elapsed().as_secs_f64()
        );
    }
    std::fs::create_dir_all(dir)?;
    let cfg_path = dir.join("config.json");
    let mut vs = nn::VarStore::new(Device::Cpu);
    tch::manual_seed(cfg.seed as i64);
    let mut model = FusionModel::new(&vs.root(), &cfg.fusion);
    let mut state = State::default();
    if resume && dir.join("state.json").is_file() {
        let saved: FuseConfig = crate::runfile::read_json(&cfg_path)?;
        let mut a = saved.clone();
        a.epochs = cfg.epochs;
        anyhow::ensure!(
            a == cfg,
            "{}: --resume needs the same settings (only --epochs may change)",
            cfg_path.display()
        );
        // The schedule is laid over the run's epochs: more of them would raise the rate again.
        anyhow::ensure!(
            !cfg.cosine || saved.epochs == cfg.epochs,
            "{}: --resume with --cosine needs the same --epochs ({}; the rate's schedule spans them)",
            cfg_path.display(),
            saved.epochs
        );
        state = crate::runfile::read_json(&dir.join("state.json"))?;
        crate::runfile::load_vars(&mut vs, &dir.join("last.safetensors"))?;
    } else {
        write_json(&cfg_path, &cfg)?;
        std::fs::write(
            dir.join("epochs.csv"),
            "epoch,train_loss,l1,highlight_l1,ssim,val_psnr,val_psnr_estimate,seconds\n",
        )?;
    }
    model.bf16 = cfg.bf16;
    model.set_channels_last(true);
    let mut opt = nn::Adam::default().build(&vs, cfg.lr)?;
    while state.epoch < cfg.epochs {
        let epoch = state.epoch + 1;
        let t0 = Instant::now();
        let mut rng = crate::data::Rng::new(cfg.seed.wrapping_add(epoch as u64 * 7919));
        let (mut sum, mut parts) = (0.0, [0.0; 3]);
        // A line every sixth of an epoch (full-size epochs run for 20 minutes here).
        let every = (cfg.steps_per_epoch / 6).max(1);
        for step in 0..cfg.steps_per_epoch {
            if cfg.cosine {
                let total = cfg.epochs * cfg.steps_per_epoch;
                opt.set_lr(cosine_lr(cfg.lr, (epoch - 1) * cfg.steps_per_epoch + step, total));
            }
            let b = sample(&train, &cfg, &mut rng);
            let (l, p) = loss(&model, &cfg, &b);
            let v = l.double_value(&[]);
            crate::fit::check_loss(v, epoch, step, dir)?;
            opt.backward_step(&l);
            sum += v;
            for i in 0..3 {
                parts[i] += p[i];
            }
            let done = step + 1;
            if !quiet && done % every == 0 && done < cfg.steps_per_epoch {
                let el = t0.elapsed().as_secs_f64();
                eprintln!(
                    "  epoch {epoch}: step {done}/{}, loss {:.4}, {el:.0} s, about {:.0} s left in the epoch",
                    cfg.steps_per_epoch,
                    sum / done as f64,
                    el / done as f64 * (cfg.steps_per_epoch - done) as f64
                );
            }
        }
        let steps = cfg.steps_per_epoch.max(1) as f64;
        let (val_psnr, est_psnr, per) = validate_all(&model, &cfg, &val);
        let secs = t0.elapsed().as_secs_f64();
        state.epoch = epoch;
        state.seconds += secs;
        save_vs(&vs, &dir.join("last.safetensors"))?;
        if val_psnr > state.best_val_psnr || epoch == 1 {
            state.best_val_psnr = val_psnr;
            state.best_epoch = epoch;
            state.bad_epochs = 0;
            save_vs(&vs, &dir.join("best.safetensors"))?;
        } else {
            // No early stop here (the run's epochs are its budget); counted as fit counts it.
            state.bad_epochs += 1;
        }
        let line = format!(
            "{epoch},{:.6},{:.6},{:.6},{:.6},{val_psnr:.4},{est_psnr:.4},{secs:.2}\n",
            sum / steps,
            parts[0] / steps,
            parts[1] / steps,
            parts[2] / steps
        );
        let mut csv = crate::runfile::read_text(&dir.join("epochs.csv"))?;
        csv.push_str(&line);
        spade_core::atomic::write_atomic(dir.join("epochs.csv"), csv.as_bytes())?;
        write_json(&dir.join("state.json"), &state)?;
        if !quiet {
            eprintln!(
                "{} epoch {epoch}/{}: loss {:.4}, val PSNR {val_psnr:.2} dB (frame estimate {est_psnr:.2}), {secs:.1} s",
                cfg.fusion.arch_name(),
                cfg.epochs,
                sum / steps
            );
            if per.len() > 1 {
                for (id, (a, e)) in ids.iter().zip(&per) {
                    eprintln!("  {id}: val PSNR {a:.2} dB (frame estimate {e:.2})");
                }
            }
        }
    }
    Ok(state)
}

/// A fusion run's model from its best checkpoint, with its settings.
pub fn load_fusion_run(dir: &Path) -> anyhow::Result<(nn::VarStore, FusionModel, FuseConfig, State)> {
    load_fusion_checkpoint(dir, false)
}

/// A fusion run's best checkpoint, or with `last` its last epoch's (`last.safetensors`); the
/// state then says that epoch is the one exported (`State::exported_epoch`).
pub fn load_fusion_checkpoint(dir: &Path, last: bool) -> anyhow::Result<(nn::VarStore, FusionModel, FuseConfig, State)> {
    let cfg: FuseConfig = read_run_json(&dir.join("config.json"))?;
    let mut state: State = read_run_json(&dir.join("state.json"))?;
    let mut vs = nn::VarStore::new(Device::Cpu);
    let model = FusionModel::new(&vs.root(), &cfg.fusion);
    let file = dir.join(if last { "last.safetensors" } else { "best.safetensors" });
    crate::runfile::load_vars(&mut vs, &file)?;
    if last {
        state.best_epoch = state.epoch;
    }
    Ok((vs, model, cfg, state))
}

/// A fusion run's JSON file; where it is missing, the error also says what folder was expected.
fn read_run_json<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    if !path.is_file() {
        anyhow::bail!(
            "{}: no such file (a `spade-train fuse --out` folder holds config.json, state.json and its checkpoints)",
            path.display()
        );
    }
    crate::runfile::read_json(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The half cosine: the full rate at the first step, half of it halfway, a little above 0 at
    /// the last step, never below 0 or above the rate (also past the end and for an empty run).
    #[test]
    fn the_cosine_rate_falls_from_the_rate_to_zero_over_the_run() {
        assert_eq!(cosine_lr(5e-4, 0, 1200), 5e-4);
        assert!((cosine_lr(5e-4, 600, 1200) - 2.5e-4).abs() < 1e-12);
        let last = cosine_lr(5e-4, 1199, 1200);
        assert!(last > 0.0 && last < 1e-9, "{last}");
        let mut prev = f64::INFINITY;
        for s in 0..1200 {
            let r = cosine_lr(5e-4, s, 1200);
            assert!(r <= prev && (0.0..=5e-4).contains(&r), "step {s}: {r}");
            prev = r;
        }
        assert_eq!(cosine_lr(5e-4, 5000, 1200), 0.0);
        assert_eq!(cosine_lr(5e-4, 0, 0), 5e-4);
    }

    /// A folder that is not a fusion run, or whose config is damaged, is refused naming the file.
    #[test]
    fn loading_a_folder_that_is_not_a_fusion_run_names_the_missing_or_damaged_file() {
        let d = tempfile::tempdir().unwrap();
        let e = load_fusion_checkpoint(d.path(), false).err().expect("refused").to_string();
        assert!(e.contains("config.json") && e.contains("spade-train fuse --out"), "{e}");
        std::fs::write(d.path().join("config.json"), "{ not json").unwrap();
        let e = load_fusion_checkpoint(d.path(), false).err().expect("refused").to_string();
        assert!(e.contains("config.json") && e.contains("not this run's format"), "{e}");
    }

    /// The waiver lets a link through exactly where its centre's input is saturated (widened as
    /// `motion::saturated` widens it), in every slot of that centre and no other.
    #[test]
    fn the_waiver_opens_only_the_saturated_pixels_of_each_centre() {
        let (w, h, frames) = (16usize, 12usize, 3usize);
        let n = w * h;
        let mut specular = vec![100u8; frames * n * 3];
        // Frame 1 saturated at (5, 6), every channel.
        for c in 0..3 {
            specular[n * 3 + (6 * w + 5) * 3 + c] = 255;
        }
        let f = Field::zeros(w, h);
        let mut links: Vec<Vec<Option<Link>>> = (0..frames)
            .map(|t| vec![(t != 2).then(|| Link::new(&f, vec![false; n])), Some(Link::new(&f, vec![false; n]))])
            .collect();
        waive_links_under_glare(&mut links, &specular, (w, h), false);
        let blind = motion::saturated(&to_f32(AlignedSeq::rgb(&specular, 1, n)), w, h);
        assert!(blind[6 * w + 5] && !blind[0] && blind.iter().filter(|&&b| b).count() < n / 2);
        for (t, row) in links.iter().enumerate() {
            for l in row.iter().flatten() {
                if t == 1 {
                    assert_eq!(l.valid, blind, "centre 1");
                } else {
                    assert!(l.valid.iter().all(|&v| !v), "centre {t} has no glare");
                }
            }
        }
        assert!(links[2][0].is_none(), "a missing link stays missing");
    }

    /// The harm term costs exactly what the output adds over the estimate's own error: with the
    /// target the estimate itself it is the whole L1 (weight times it, added to the loss); with
    /// the estimate at the far end of the range from the target (no output of candidates in
    /// [0, 1] is worse) it is nothing.
    #[test]
    fn the_harm_term_counts_only_what_the_output_adds_over_the_estimate() {
        tch::manual_seed(3);
        let (_vs, model) = tiny_model();
        let (k, c) = (3i64, 8i64);
        let batch = |est: f32, target: f32| {
            let cand = Tensor::rand([1, k, align::CANDIDATE_CHANNELS as i64, c, c], (Kind::Float, tch::Device::Cpu));
            let _ = cand.narrow(2, 4, 1).fill_(1.0);
            let _ = cand.narrow(1, k - 1, 1).narrow(2, 0, 3).fill_(est as f64);
            FuseBatch {
                cand,
                input: Tensor::full([1, 3, c, c], 0.5, (Kind::Float, tch::Device::Cpu)),
                target: Tensor::full([1, 3, c, c], target as f64, (Kind::Float, tch::Device::Cpu)),
                gate: None,
            }
        };
        let mut cfg = FuseConfig::chain("x", 1);
        cfg.ssim_weight = 1.0;
        cfg.highlight_weight = 1.0;
        let with = FuseConfig {
            harm_weight: 2.0,
            ..cfg.clone()
        };
        let b = batch(0.4, 0.4);
        let (l0, parts) = loss(&model, &cfg, &b);
        let (l2, _) = loss(&model, &with, &b);
        let added = l2.double_value(&[]) - l0.double_value(&[]);
        assert!(parts[0] > 0.01, "the output differs from the target ({})", parts[0]);
        assert!(
            (added - 2.0 * parts[0]).abs() < 1e-5,
            "target = estimate: the term is 2 x L1 ({added} vs {})",
            2.0 * parts[0]
        );
        let b = batch(1.0, 0.0);
        let (l0, _) = loss(&model, &cfg, &b);
        let (l2, _) = loss(&model, &with, &b);
        assert_eq!(
            l0.double_value(&[]),
            l2.double_value(&[]),
            "the estimate as wrong as can be: no harm to count"
        );
    }

    /// The training gate opens on the centre's white glare and nowhere far from it (a pixel
    /// saturated in red alone, 12 px away, stays shut), the region's weights are the whole
    /// frame's cut out, and behind it the output is the estimate exactly where the gate is shut
    /// and the stage's own where it is fully open.
    #[test]
    fn the_training_gate_keeps_the_estimate_away_from_the_glare() {
        let (w, h) = (32usize, 32usize);
        let n = w * h;
        let mut specular = vec![100u8; n * 3];
        specular[(16 * w + 16) * 3..(16 * w + 16) * 3 + 3].copy_from_slice(&[255, 255, 255]);
        specular[(4 * w + 4) * 3] = 255;
        let s = AlignedSeq {
            frames: 1,
            width: w,
            height: h,
            specular,
            estimate: vec![80u8; n * 3],
            ..seq("glare")
        };
        let mut cfg = FuseConfig::chain("x", 1);
        assert!(region_gate(&s, 0, &cfg, (0, 0, w, h)).is_none(), "no gate unless asked");
        cfg.gate = 2;
        cfg.white_glare = true;
        let g = region_gate(&s, 0, &cfg, (0, 0, w, h)).expect("a gate");
        assert_eq!(g[16 * w + 16], 1.0, "open on the glare");
        assert_eq!(g[4 * w + 4], 0.0, "a surface saturated in red alone is not glare");
        assert_eq!(g[0], 0.0);
        assert!(g.iter().all(|&v| (0.0..=1.0).contains(&v)));
        assert!(g.iter().any(|&v| v > 0.0 && v < 1.0), "feathered");
        let part = region_gate(&s, 0, &cfg, (8, 10, 16, 12)).expect("a gate");
        for y in 0..12 {
            assert_eq!(&part[y * 16..(y + 1) * 16], &g[(10 + y) * w + 8..(10 + y) * w + 24]);
        }
        let (k, c) = (3i64, align::CANDIDATE_CHANNELS as i64);
        let cand = Tensor::rand([1, k, c, h as i64, w as i64], (Kind::Float, tch::Device::Cpu));
        let out = Tensor::rand([1, 3, h as i64, w as i64], (Kind::Float, tch::Device::Cpu));
        let gt = Tensor::from_slice(&g).reshape([1, 1, h as i64, w as i64]);
        let y = gated(&out, &cand, Some(&gt));
        let est = estimate_of(&cand);
        for ch in 0..3 {
            let at = |t: &Tensor, yy: i64, xx: i64| t.double_value(&[0, ch, yy, xx]);
            assert_eq!(at(&y, 0, 0), at(&est, 0, 0), "shut: the estimate");
            assert_eq!(at(&y, 4, 4), at(&est, 4, 4), "shut: the estimate");
            assert!((at(&y, 16, 16) - at(&out, 16, 16)).abs() < 1e-6, "open: the stage's output");
        }
        assert!(gated(&out, &cand, None).equal(&out), "no gate: the output as it is");
        // The loss sees the gated output: shut everywhere, its L1 is the estimate's own.
        tch::manual_seed(5);
        let (_vs, model) = tiny_model();
        let _ = cand.narrow(2, 4, 1).fill_(1.0);
        let target = Tensor::rand([1, 3, h as i64, w as i64], (Kind::Float, tch::Device::Cpu));
        let b = FuseBatch {
            cand: cand.shallow_clone(),
            input: target.shallow_clone(),
            target: target.shallow_clone(),
            gate: Some(Tensor::zeros([1, 1, h as i64, w as i64], (Kind::Float, tch::Device::Cpu))),
        };
        let (_, parts) = loss(&model, &cfg, &b);
        let own = (&est - &target).abs().mean(Kind::Float).double_value(&[]);
        assert!(
            (parts[0] - own).abs() < 1e-6,
            "gate shut: L1 {} against the estimate's {own}",
            parts[0]
        );
    }

    /// A fusion stage of width 4 without its LSTM, drawn from libtorch's generator as seeded.
    fn tiny_model() -> (nn::VarStore, FusionModel) {
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let model = FusionModel::new(
            &vs.root(),
            &FusionConfig {
                width: 4,
                lstm: false,
                median_prior: 0.0,
                agreement: 0.0,
            },
        );
        (vs, model)
    }

    fn seq(id: &str) -> AlignedSeq {
        AlignedSeq {
            id: id.into(),
            path: PathBuf::from(id),
            frames: 1,
            width: 4,
            height: 4,
            specular: vec![],
            diffuse: vec![],
            estimate: vec![],
            highlight: vec![],
            links: vec![],
            alt: vec![],
        }
    }

    /// One dataset of 1 sequence beside one of 9: balanced, each is drawn about half the time;
    /// otherwise the small one about a tenth of the time, as each sequence is drawn alike; with a
    /// mix share of 0.2 the mix (the big one here) a fifth of the time, and with two mix datasets
    /// they split it.
    #[test]
    fn balance_draws_each_dataset_equally_often_or_by_the_mix_share() {
        let small = || vec![seq("small")];
        let big = |p: &str| (0..9).map(|i| seq(&format!("{p}{i}"))).collect::<Vec<_>>();
        let cfg = |balance, mix_share| FuseConfig {
            balance,
            mix_share,
            ..FuseConfig::chain("c", 1)
        };
        for (groups, c, want) in [
            (vec![small(), big("big")], cfg(true, 0.0), vec![0.5, 0.5]),
            (vec![small(), big("big")], cfg(false, 0.0), vec![0.1, 0.9]),
            (vec![small(), big("big")], cfg(true, 0.2), vec![0.8, 0.2]),
            (vec![small(), big("big"), big("other")], cfg(true, 0.2), vec![0.8, 0.1, 0.1]),
            (vec![small(), big("big"), big("other")], cfg(true, 0.0), vec![1.0 / 3.0; 3]),
        ] {
            let mut rng = crate::data::Rng::new(7);
            let n = 20_000;
            let shares = dataset_shares(&c, groups.len());
            let mut got = vec![0usize; groups.len()];
            for _ in 0..n {
                let id = &pick(&groups, shares.as_deref(), &mut rng).id;
                got[groups.iter().position(|g| g.iter().any(|s| &s.id == id)).unwrap()] += 1;
            }
            for (k, (&g, w)) in got.iter().zip(&want).enumerate() {
                let share = g as f64 / n as f64;
                assert!(
                    (share - w).abs() < 0.02,
                    "balance {} mix share {}: dataset {k} drawn {share}, want {w}",
                    c.balance,
                    c.mix_share
                );
            }
        }
    }
}
