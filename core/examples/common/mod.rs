//! What the flow examples share: the sequences of a split that have the frame model's cache
//! (scripts/aligned_cache.sh), a sequence's highlight maps from it and the confidence 1 - map
//! that weighs the flows' data terms.
// Each example compiles this module on its own and uses a part of it.
#![allow(dead_code)]
use spade_core::Frame;
use spade_core::align::{self, Field, Grey};
use spade_core::dataset::{Manifest, SequenceEntry, Split};
use spade_core::folder::ImageFolder;
use std::path::{Path, PathBuf};

/// The first `max` sequences of `split` whose cache `cache` exists under `root`/cache, each with
/// its folder and its cache folder.
pub fn cached_sequences<'a>(
    m: &'a Manifest,
    root: &Path,
    split: Split,
    cache: &str,
    max: usize,
) -> Vec<(&'a SequenceEntry, PathBuf, PathBuf)> {
    m.split(split)
        .map(|e| (e, root.join(&e.path), root.join("cache").join(cache).join(&e.id)))
        .filter(|(_, _, cdir)| cdir.join("estimate").is_dir())
        .take(max)
        .collect()
}

/// What the flow examples read of one sequence: its input frames, the frame model's estimates (as
/// luma), highlight maps and confidence, where each input is unsure (`motion::unsure`) and
/// saturated (`motion::saturated`), the exact single steps, and its folders' masks.
pub struct Sequence {
    pub frames: usize,
    pub width: usize,
    pub height: usize,
    pub inputs: Vec<Frame>,
    pub grey: Vec<Grey>,
    pub maps: Vec<Grey>,
    pub conf: Vec<Grey>,
    pub unsure: Vec<Vec<bool>>,
    pub blind: Vec<Vec<bool>>,
    /// The exact flow's single steps forward and backward (`align::exact_steps`).
    pub exact: (Vec<Field>, Vec<Field>),
    pub mask: ImageFolder,
}

impl Sequence {
    /// The sequence in `dir` with its frame-model cache `cdir`.
    pub fn load(dir: &Path, cdir: &Path) -> Result<Sequence, spade_core::error::Error> {
        let sp = ImageFolder::open(dir.join("specular"))?;
        let mask = ImageFolder::open(dir.join("mask"))?;
        let es = ImageFolder::open(cdir.join("estimate"))?;
        let hl = ImageFolder::open(cdir.join("highlight"))?;
        let frames = sp.len();
        let exact = align::exact_steps(dir, frames)?;
        let grey: Vec<Grey> = (0..frames).map(|t| es.read(t).map(|f| Grey::luma(&f))).collect::<Result<_, _>>()?;
        let (maps, conf) = maps_and_confidence(&hl, frames)?;
        let (width, height) = (grey[0].width, grey[0].height);
        let inputs: Vec<Frame> = (0..frames).map(|t| sp.read(t)).collect::<Result<_, _>>()?;
        let unsure = (0..frames)
            .map(|t| spade_core::motion::unsure(inputs[t].data(), &maps[t].data, width, height))
            .collect();
        let blind = (0..frames)
            .map(|t| spade_core::motion::saturated(inputs[t].data(), width, height))
            .collect();
        Ok(Sequence {
            frames,
            width,
            height,
            inputs,
            grey,
            maps,
            conf,
            unsure,
            blind,
            exact,
            mask,
        })
    }
    /// `--flow tvl1-plane`'s single steps between neighbouring frames, as `tvl1::plane_step`
    /// gives them: element t holds (t -> t+1, t+1 -> t), each with its dominant plane.
    pub fn plane_steps(&self, tp: &spade_core::tvl1::TvL1Params) -> Vec<(Step, Step)> {
        let view = |t: usize| spade_core::motion::StepFrame {
            grey: &self.grey[t],
            conf: &self.conf[t],
            unsure: &self.unsure[t],
        };
        (0..self.frames - 1)
            .map(|t| spade_core::tvl1::plane_step(&view(t), &view(t + 1), (&self.blind[t], &self.blind[t + 1]), tp))
            .collect()
    }
    /// The object's pixels in frame `t` (its mask's first channel above 0.5).
    pub fn object(&self, t: usize) -> Result<Vec<bool>, spade_core::error::Error> {
        Ok(self.mask.read(t)?.data().chunks_exact(3).map(|p| p[0] > 0.5).collect())
    }
}

/// One direction of a `tvl1::plane_step`: the field and its dominant plane.
pub type Step = (Field, Option<spade_core::motion::Homography>);

/// The highlight map of each of the `frames` frames in `highlight` (its first channel), and the
/// confidence 1 - map.
pub fn maps_and_confidence(highlight: &ImageFolder, frames: usize) -> Result<(Vec<Grey>, Vec<Grey>), spade_core::error::Error> {
    let maps: Vec<Grey> = (0..frames)
        .map(|t| {
            let h = highlight.read(t)?;
            let (width, height) = h.dims();
            Ok(Grey {
                width,
                height,
                data: h.data().chunks_exact(3).map(|p| p[0]).collect(),
            })
        })
        .collect::<Result<_, spade_core::error::Error>>()?;
    let conf = maps
        .iter()
        .map(|g| Grey {
            data: g.data.iter().map(|v| 1.0 - v).collect(),
            ..g.clone()
        })
        .collect();
    Ok((maps, conf))
}

/// Where every channel of a frame is saturated (at or above 250/255).
pub fn saturated(input: &Frame) -> Vec<bool> {
    input
        .data()
        .chunks_exact(3)
        .map(|p| p.iter().all(|&c| c >= 250.0 / 255.0))
        .collect()
}

/// The exact flow from t to j chained from a sequence's single steps, and where it is the
/// reference: trusted (`align::exact_valid`) and on the object (`object`, its index mask; off the
/// object SPADE-2's vector pass once looked wrong, and the table's flow is not what the examples
/// ask about).
pub fn exact_on_object(fwd: &[Field], bwd: &[Field], t: usize, j: usize, object: &[bool]) -> (Field, Vec<bool>) {
    let exact = align::chain(fwd, bwd, t, j);
    let trusted = align::exact_valid(&exact, &align::chain(fwd, bwd, j, t), &fwd[t], &bwd[t])
        .into_iter()
        .zip(object)
        .map(|(v, o)| v && *o)
        .collect();
    (exact, trusted)
}

/// The arguments `DATA [SPLIT] [CACHE] [SEQUENCES]` of the examples that score one split
/// (defaults: heldout, frame-mini, all); without DATA the usage line and exit status 2.
pub fn split_args(name: &str) -> Result<(PathBuf, Split, String, usize), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let Some(root) = args.get(1).map(PathBuf::from) else {
        eprintln!("usage: {name} DATA [SPLIT] [CACHE] [SEQUENCES]");
        std::process::exit(2);
    };
    let split: Split = args.get(2).map_or(Ok(Split::Heldout), |s| s.parse())?;
    let cache = args.get(3).map_or("frame-mini", |s| s.as_str()).to_string();
    let max: usize = args.get(4).map_or(Ok(usize::MAX), |s| s.parse())?;
    Ok((root, split, cache, max))
}

/// The clean targets of a sequence's `frames` frames (`dir`/diffuse) as luma, box-blurred with
/// radius 1: what the examples warp to score a misalignment as a fusion stage feels it.
pub fn blurred_targets(dir: &Path, frames: usize) -> Result<Vec<Grey>, spade_core::error::Error> {
    let df = ImageFolder::open(dir.join("diffuse"))?;
    (0..frames)
        .map(|t| df.read(t).map(|f| align::box_blur(&Grey::luma(&f), 1)))
        .collect()
}

/// Each frame's confidence `conf` with the pixels `blind` (saturated, widened) silent: a data term
/// that says nothing where the picture cannot give the flow.
pub fn silent_where(conf: &[Grey], blind: &[Vec<bool>]) -> Vec<Grey> {
    conf.iter()
        .zip(blind)
        .map(|(c, b)| Grey {
            data: c.data.iter().zip(b).map(|(&c, &b)| if b { 0.0 } else { c }).collect(),
            ..c.clone()
        })
        .collect()
}
