//! The models' configuration (frame, temporal, temporal-nolstm; widths; the temporal block) and
//! [`Remover`], the network of `net.rs` with its parameters in libtorch: `net::Network::forward`
//! interpreted by [`Tch`] for training (channels-last and bfloat16 optional).

use crate::net::{BiLstm, Block, Conv2d, Conv3d, Layer, Network, Ops, Start, gaussian_taps};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use tch::nn;
use tch::{Kind, Tensor};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Arch {
    Frame,
    Temporal,
    TemporalNolstm,
}

impl Arch {
    pub fn name(self) -> &'static str {
        match self {
            Arch::Frame => "frame",
            Arch::Temporal => "temporal",
            Arch::TemporalNolstm => "temporal-nolstm",
        }
    }
    pub fn is_temporal(self) -> bool {
        self != Arch::Frame
    }
}

/// What the temporal model runs across frames at the bottleneck (residual, `z = e3 + block(e3)`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum TemporalBlock {
    /// Per-location bidirectional LSTM: every bottleneck cell is a sequence over the window.
    #[default]
    Lstm,
    /// Two depthwise-separable 3x3x3 convolutions over (time, height, width): each cell sees its
    /// 3x3 neighbours (+-4 pixels per layer) in the frames before and after, so a feature that
    /// moved by a few pixels between frames can still be matched. The thesis's model has an LSTM;
    /// this is our try.
    Conv3d,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    pub arch: Arch,
    /// Base width of the coarse network and the gate generator (bottleneck is 4x).
    pub width: i64,
    /// Base width of the highlight feature extractor.
    pub hfe_width: i64,
    /// `temporal` only; runs recorded before the field existed used the LSTM.
    #[serde(default)]
    pub temporal_block: TemporalBlock,
    /// A context block at the bottleneck: three residual 3x3 convolutions dilated 2, 4 and 8
    /// (each `z + conv(relu(z))`, zero-initialised, so a warm start begins as its checkpoint),
    /// which widen the receptive field by 112 pixels. Absent from older runs: off.
    #[serde(default)]
    pub context: bool,
    /// The surround-colour cue (`net::Surround`): the gates also see the colour of the surface
    /// around each pixel, a normalised Gaussian convolution of the input where the highlight map
    /// is low, and how much of it there is. Its input weights start at zero, so a warm start from
    /// a checkpoint without it begins as that checkpoint. Absent from older runs: off.
    #[serde(default)]
    pub surround: bool,
    /// A context block in the highlight extractor: three residual 3x3 convolutions dilated 2, 4
    /// and 8 at its half resolution (each `h + conv(relu(h))`, zero-initialised, so a warm start
    /// begins as its checkpoint), which widen what the highlight map sees from 6 pixels either
    /// side to about 34: without it the map cannot tell a highlight wider than a few pixels, or
    /// its halo, from a bright surface (docs/realworld.md). Absent from older runs: off.
    #[serde(default)]
    pub hfe_context: bool,
}

impl ModelConfig {
    pub fn new(arch: Arch) -> Self {
        ModelConfig {
            arch,
            width: 24,
            hfe_width: 12,
            temporal_block: TemporalBlock::Lstm,
            context: false,
            surround: false,
            hfe_context: false,
        }
    }
    /// Dilations of the context block's convolutions.
    pub const CONTEXT_DILATIONS: [i64; 3] = [2, 4, 8];
    /// Height and width must be multiples of this (two stride-2 stages).
    pub const STRIDE: i64 = 4;
}

/// The same [N, C, H, W] tensor with channels-last strides (NHWC in memory): oneDNN's faster
/// convolution layout on CPU. Values and shape are unchanged.
pub fn to_channels_last(x: &Tensor) -> Tensor {
    x.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

/// The network with its parameters in a libtorch `VarStore`.
#[derive(Debug)]
pub struct Remover {
    /// Run the 2-D convolutions channels-last (weights converted by `set_channels_last`, the input
    /// at each forward; what follows keeps the layout).
    pub channels_last: bool,
    /// Compute the 2-D convolutions in bfloat16 (training on CPUs with AMX / AVX512-BF16).
    pub bf16: bool,
    pub config: ModelConfig,
    pub net: Network,
    /// The parameters by name (shallow copies of the `VarStore`'s variables: loading a checkpoint
    /// into the store changes them too).
    pub vars: HashMap<String, Tensor>,
}

pub struct Output {
    pub diffuse: Tensor,
    pub highlight: Tensor,
    /// The correction at full strength, `delta` of `x + h * delta`, shaped as the input.
    pub correction: Tensor,
}

/// Apply a layer's `Start` to its freshly created weight and bias.
fn start(s: Start, w: &Tensor, b: &Tensor) {
    tch::no_grad(|| match s {
        Start::Default => {}
        Start::Zero => {
            let _ = w.shallow_clone().zero_();
            let _ = b.shallow_clone().zero_();
        }
        Start::Bias(v) => {
            let _ = b.shallow_clone().fill_(v);
        }
        Start::ScaleWeight(f) => {
            let _ = w.shallow_clone().g_mul_scalar_(f);
        }
        Start::ZeroInputsFrom(i) => {
            let cin = w.size()[1];
            let _ = w.narrow(1, i, cin - i).shallow_clone().zero_();
        }
    });
}

/// Create the layers' parameters under `vs`, in order (which fixes the random initialisation for
/// a seed), each started as its spec says; returned by checkpoint name.
fn create_vars(vs: &nn::Path, layers: &[Layer]) -> HashMap<String, Tensor> {
    let mut vars = HashMap::new();
    for layer in layers {
        match *layer {
            Layer::Conv2d(c) => {
                let cfg = nn::ConvConfig {
                    stride: c.stride,
                    padding: c.dilation,
                    dilation: c.dilation,
                    ..Default::default()
                };
                let conv = nn::conv2d(sub(vs, &c.name), c.cin, c.cout, Conv2d::KERNEL, cfg);
                let bias = conv.bs.expect("conv bias");
                start(c.start, &conv.ws, &bias);
                vars.insert(c.weight_name(), conv.ws);
                vars.insert(c.bias_name(), bias);
            }
            Layer::Conv3d(c) => {
                let cfg = nn::ConvConfig {
                    padding: c.padding(),
                    groups: c.groups(),
                    ..Default::default()
                };
                let conv = nn::conv3d(sub(vs, &c.name), c.channels, c.channels, c.kernel(), cfg);
                let bias = conv.bs.expect("conv bias");
                start(c.start, &conv.ws, &bias);
                vars.insert(c.weight_name(), conv.ws);
                vars.insert(c.bias_name(), bias);
            }
            Layer::Lstm(l) => {
                let k = 1.0 / (l.hidden as f64).sqrt();
                let init = nn::Init::Uniform { lo: -k, up: k };
                let p = sub(vs, &l.name);
                for (name, shape) in l.params() {
                    let leaf = name.rsplit('.').next().expect("dotted name");
                    vars.insert(name.clone(), p.var(leaf, &shape, init));
                }
            }
        }
    }
    vars
}

/// Lay the 2-D convolution weights out channels-last (or back), in place: the variables keep
/// their names, shapes and values, so optimisers and checkpoints see the same parameters.
fn lay_out(vars: &HashMap<String, Tensor>, convs: &[&Conv2d], on: bool) {
    tch::no_grad(|| {
        for c in convs {
            let w = &vars[&c.weight_name()];
            let laid = if on { to_channels_last(w) } else { w.contiguous() };
            w.shallow_clone().set_data(&laid);
        }
    });
}

impl Remover {
    /// Create the network's parameters under `vs`, in `Network::layers` order (so a seed gives
    /// the same initialisation as it always has), each started as its spec says.
    pub fn new(vs: &nn::Path, config: &ModelConfig) -> Remover {
        let net = Network::new(config);
        let vars = create_vars(vs, &net.layers());
        Remover {
            channels_last: false,
            bf16: false,
            config: config.clone(),
            net,
            vars,
        }
    }

    /// A parameter by its checkpoint name (`hfe1.weight`, `lstm.weight_ih_reverse`, ...).
    pub fn var(&self, name: &str) -> &Tensor {
        self.vars.get(name).unwrap_or_else(|| panic!("the network has no parameter {name}"))
    }

    /// The LSTM's eight parameters in PyTorch's order, if the temporal block is one.
    pub fn lstm_weights(&self) -> Option<(&BiLstm, Vec<&Tensor>)> {
        match self.net.time.block() {
            Some(Block::Lstm(l)) => Some((l, l.params().iter().map(|(n, _)| self.var(n)).collect())),
            _ => None,
        }
    }

    /// Lay the 2-D convolution weights out channels-last (or back), in place: the variables keep
    /// their names, shapes and values, so optimisers and checkpoints see the same parameters.
    pub fn set_channels_last(&mut self, on: bool) {
        lay_out(&self.vars, &self.net.convs2d(), on);
        self.channels_last = on;
    }

    /// Frame model: x [B, 3, H, W]. Temporal models: x [N, T, 3, H, W].
    pub fn forward(&self, x: &Tensor) -> Output {
        let rank = if self.net.time.is_window() { 5 } else { 4 };
        assert_eq!(
            x.dim(),
            rank,
            "the {} model takes {}",
            self.config.arch.name(),
            if rank == 5 { "[N, T, 3, H, W]" } else { "[N, 3, H, W]" }
        );
        let mut ops = Tch::new(&self.vars, self.bf16, self.channels_last);
        let o = self.net.forward(&mut ops, x);
        Output {
            correction: o.correction.reshape(x.size().as_slice()),
            diffuse: o.diffuse,
            highlight: o.highlight,
        }
    }

    /// Parameters and multiply-adds per frame at H x W.
    pub fn cost(&self, h: i64, w: i64) -> (i64, i64) {
        self.net.cost(h, w)
    }
}

/// The aligned model's fusion stage (`net::Fusion`): its width and whether the LSTM runs across
/// the candidates.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FusionConfig {
    pub width: i64,
    pub lstm: bool,
    /// `net::Fusion::median_prior` (0 for runs from before the field).
    #[serde(default)]
    pub median_prior: f32,
    /// `net::Fusion::agreement`'s sigma (0: none, as for runs from before the field).
    #[serde(default)]
    pub agreement: f32,
}

impl FusionConfig {
    pub fn arch_name(&self) -> &'static str {
        if self.lstm { "aligned" } else { "aligned-nolstm" }
    }
}

/// The fusion network with its parameters in libtorch.
pub struct FusionModel {
    pub config: FusionConfig,
    pub net: crate::net::Fusion,
    pub vars: HashMap<String, Tensor>,
    pub bf16: bool,
    pub channels_last: bool,
}

impl FusionModel {
    pub fn new(vs: &nn::Path, config: &FusionConfig) -> FusionModel {
        let net = crate::net::Fusion::new(config.width, config.lstm)
            .with_median_prior(config.median_prior)
            .with_agreement(config.agreement);
        let vars = create_vars(vs, &net.layers());
        FusionModel {
            config: config.clone(),
            net,
            vars,
            bf16: false,
            channels_last: false,
        }
    }
    pub fn set_channels_last(&mut self, on: bool) {
        lay_out(&self.vars, &self.net.convs2d(), on);
        self.channels_last = on;
    }
    /// x [N, K, 9, H, W] -> (diffuse [N, 3, H, W], weights [N, K, 1, H, W]).
    pub fn forward(&self, x: &Tensor) -> (Tensor, Tensor) {
        assert_eq!(x.dim(), 5, "the fusion network takes [N, K, 9, H, W]");
        let mut ops = Tch::new(&self.vars, self.bf16, self.channels_last);
        let o = self.net.forward(&mut ops, x);
        (o.diffuse, o.weights)
    }
}

/// The learned flow refinement (`net::FlowRefine`) with its parameters in libtorch.
pub struct FlowModel {
    pub width: i64,
    pub net: crate::net::FlowRefine,
    pub vars: HashMap<String, Tensor>,
    pub bf16: bool,
    pub channels_last: bool,
}

impl FlowModel {
    pub fn new(vs: &nn::Path, width: i64) -> FlowModel {
        let net = crate::net::FlowRefine::new(width);
        let vars = create_vars(vs, &net.layers());
        FlowModel {
            width,
            net,
            vars,
            bf16: false,
            channels_last: false,
        }
    }
    pub fn set_channels_last(&mut self, on: bool) {
        lay_out(&self.vars, &self.net.convs2d(), on);
        self.channels_last = on;
    }
    /// x [N, C, H, W] (`spade_core::align::refine_input`) -> flow [N, 2, H, W] in pixels.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        assert_eq!(x.dim(), 4, "the flow network takes [N, C, H, W]");
        let mut ops = Tch::new(&self.vars, self.bf16, self.channels_last);
        self.net.forward(&mut ops, x)
    }
}

/// `vs / "a" / "b"` for the name "a.b".
fn sub<'a>(vs: &nn::Path<'a>, dotted: &str) -> nn::Path<'a> {
    let mut parts = dotted.split('.');
    let mut p = vs / parts.next().expect("a name");
    for part in parts {
        p = &p / part;
    }
    p
}

/// The libtorch interpreter of `Network::forward`.
pub struct Tch<'a> {
    pub vars: &'a HashMap<String, Tensor>,
    /// 2-D convolutions in bfloat16 (`compute` casts to it; `full` back to f32).
    pub bf16: bool,
    /// The input frames laid out channels-last (the weights must be too).
    pub channels_last: bool,
    nt: (i64, i64),
}

impl<'a> Tch<'a> {
    pub fn new(vars: &'a HashMap<String, Tensor>, bf16: bool, channels_last: bool) -> Tch<'a> {
        Tch {
            vars,
            bf16,
            channels_last,
            nt: (0, 0),
        }
    }
    fn var(&self, name: &str) -> &Tensor {
        self.vars.get(name).unwrap_or_else(|| panic!("the network has no parameter {name}"))
    }
}

impl Ops for Tch<'_> {
    type V = Tensor;
    fn frames(&mut self, x: &Tensor, temporal: bool) -> Tensor {
        let s = x.size();
        let frames = if temporal {
            self.nt = (s[0], s[1]);
            x.reshape([s[0] * s[1], s[2], s[3], s[4]])
        } else {
            self.nt = (s[0], 1);
            x.shallow_clone()
        };
        if self.channels_last { to_channels_last(&frames) } else { frames }
    }
    fn unframes(&mut self, x: &Tensor, temporal: bool) -> Tensor {
        if temporal {
            let s = x.size();
            x.reshape([self.nt.0, self.nt.1, s[1], s[2], s[3]])
        } else {
            x.shallow_clone()
        }
    }
    fn compute(&mut self, x: &Tensor) -> Tensor {
        if self.bf16 { x.to_kind(Kind::BFloat16) } else { x.shallow_clone() }
    }
    fn full(&mut self, x: &Tensor) -> Tensor {
        x.to_kind(Kind::Float)
    }
    fn conv2d(&mut self, c: &Conv2d, x: &Tensor) -> Tensor {
        let (w, b) = (self.var(&c.weight_name()), self.var(&c.bias_name()));
        let (s, d) = ([c.stride, c.stride], [c.dilation, c.dilation]);
        if self.bf16 {
            let k = Kind::BFloat16;
            x.to_kind(k).conv2d(&w.to_kind(k), Some(&b.to_kind(k)), s, d, d, 1)
        } else {
            x.conv2d(w, Some(b), s, d, d, 1)
        }
    }
    fn relu(&mut self, x: &Tensor) -> Tensor {
        x.relu()
    }
    fn sigmoid(&mut self, x: &Tensor) -> Tensor {
        x.sigmoid()
    }
    fn channels(&mut self, x: &Tensor, from: i64, to: i64) -> Tensor {
        x.narrow(1, from, to - from)
    }
    fn affine(&mut self, x: &Tensor, a: f32, b: f32) -> Tensor {
        x * a as f64 + b as f64
    }
    fn softmax_time(&mut self, x: &Tensor) -> Tensor {
        let s = x.size();
        let (n, t) = self.nt;
        x.reshape([n, t, s[1], s[2], s[3]])
            .softmax(1, Kind::Float)
            .reshape([n * t, s[1], s[2], s[3]])
    }
    fn sum_time(&mut self, x: &Tensor) -> Tensor {
        let s = x.size();
        let (n, t) = self.nt;
        x.reshape([n, t, s[1], s[2], s[3]]).sum_dim_intlist(1, false, Kind::Float)
    }
    fn add(&mut self, a: &Tensor, b: &Tensor) -> Tensor {
        a + b
    }
    fn mul(&mut self, a: &Tensor, b: &Tensor) -> Tensor {
        a * b
    }
    fn cat(&mut self, xs: &[&Tensor]) -> Tensor {
        Tensor::cat(xs, 1)
    }
    fn up2(&mut self, x: &Tensor) -> Tensor {
        let s = x.size();
        x.upsample_nearest2d([s[2] * 2, s[3] * 2], None, None)
    }
    fn time_as_depth(&mut self, x: &Tensor) -> Tensor {
        let s = x.size();
        x.reshape([self.nt.0, self.nt.1, s[1], s[2], s[3]]).permute([0, 2, 1, 3, 4])
    }
    fn depth_as_time(&mut self, x: &Tensor) -> Tensor {
        let s = x.size();
        x.permute([0, 2, 1, 3, 4]).reshape([s[0] * s[2], s[1], s[3], s[4]])
    }
    fn conv3d(&mut self, c: &Conv3d, x: &Tensor) -> Tensor {
        let (w, b) = (self.var(&c.weight_name()), self.var(&c.bias_name()));
        let p = c.padding();
        x.conv3d(w, Some(b), [1, 1, 1], [p, p, p], [1, 1, 1], c.groups())
    }
    fn cells_as_sequences(&mut self, x: &Tensor) -> Tensor {
        let (n, t) = self.nt;
        let s = x.size();
        let (c, hw) = (s[1], s[2] * s[3]);
        x.reshape([n, t, c, hw]).permute([1, 0, 3, 2]).reshape([t, n * hw, c])
    }
    fn sequences_as_cells(&mut self, y: &Tensor, like: &Tensor) -> Tensor {
        let (n, t) = self.nt;
        let s = like.size();
        let c = y.size()[2];
        y.reshape([t, n, s[2] * s[3], c])
            .permute([1, 0, 3, 2])
            .reshape([n * t, c, s[2], s[3]])
    }
    fn bilstm(&mut self, l: &BiLstm, seq: &Tensor) -> Tensor {
        let b = seq.size()[1];
        let zeros = Tensor::zeros([2, b, l.hidden], (Kind::Float, seq.device()));
        let names = l.params();
        let w: Vec<&Tensor> = names.iter().map(|(n, _)| self.var(n)).collect();
        let (out, _, _) = seq.lstm(&[&zeros, &zeros], &w, true, 1, 0.0, false, true, false);
        out
    }
    fn blur(&mut self, x: &Tensor, c: i64, sigma: f32) -> Tensor {
        let taps = gaussian_taps(sigma);
        let (k, r) = (taps.len() as i64, taps.len() as i64 / 2);
        let g = Tensor::from_slice(&taps).to_device(x.device());
        let gx = g.reshape([1, 1, 1, k]).expand([c, 1, 1, k], false).contiguous();
        let gy = g.reshape([1, 1, k, 1]).expand([c, 1, k, 1], false).contiguous();
        let x = x.to_kind(Kind::Float);
        let y = x.conv2d(&gx, None::<Tensor>, [1, 1], [0, r], [1, 1], c);
        y.conv2d(&gy, None::<Tensor>, [1, 1], [r, 0], [1, 1], c)
    }
    fn div(&mut self, a: &Tensor, b: &Tensor) -> Tensor {
        a / b
    }
    fn agreement(&mut self, x: &Tensor, a: &crate::net::Agreement) -> Tensor {
        use crate::net::Agreement;
        let (n, t) = self.nt;
        let s = x.size();
        let x5 = x.to_kind(Kind::Float).contiguous().reshape([n, t, s[1], s[2], s[3]]);
        let rgb = x5.narrow(2, 0, 3);
        let hl = x5.narrow(2, 3, 1);
        let valid = x5.narrow(2, 4, 1);
        // [N, T, 1, H, W]
        let clear: Tensor = 1.0 - &hl;
        let w = (&valid * clear).clamp_min(0.0);
        // [N, T, T, 1, H, W]: candidate k (dim 1) against candidate j (dim 2).
        let d = rgb.unsqueeze(2) - rgb.unsqueeze(1);
        let d2 = (&d * &d).sum_dim_intlist(3, true, Kind::Float);
        let g = (d2 * (-1.0 / (a.sigma as f64 * a.sigma as f64))).exp();
        // The others only: g(k, k) = 1, so w_k comes off the sum.
        let num = ((g * w.unsqueeze(1)).sum_dim_intlist(2, false, Kind::Float) - &w).clamp_min(0.0);
        let den = (w.sum_dim_intlist(1, true, Kind::Float) - &w).clamp_min(0.0);
        let support = &num / (den + Agreement::EPS as f64);
        let count = num * (1.0 / Agreement::COUNT as f64);
        let out = Tensor::cat(&[support, count], 2).reshape([n * t, Agreement::CHANNELS, s[2], s[3]]);
        if self.channels_last { to_channels_last(&out) } else { out }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::Surround;

    /// One window of `cands` candidates (rgb, highlight, valid) at one pixel, the other channels 0,
    /// through `Tch::agreement` (channels last or not): [(support, count)] per candidate.
    fn agreement_of(cands: &[([f32; 3], f32, f32)], sigma: f32, channels_last: bool) -> Vec<(f32, f32)> {
        let vars = HashMap::new();
        let mut o = Tch::new(&vars, false, channels_last);
        let t = cands.len() as i64;
        let mut v = vec![0f32; cands.len() * 9 * 4];
        for (k, (rgb, hl, valid)) in cands.iter().enumerate() {
            // A 2x2 region, every pixel the same.
            for p in 0..4 {
                for c in 0..3 {
                    v[(k * 9 + c) * 4 + p] = rgb[c];
                }
                v[(k * 9 + 3) * 4 + p] = *hl;
                v[(k * 9 + 4) * 4 + p] = *valid;
            }
        }
        let x = Tensor::from_slice(&v).reshape([1, t, 9, 2, 2]);
        let f = o.frames(&x, true);
        let a = o.agreement(&f, &crate::net::Agreement { sigma });
        assert_eq!(a.size(), [t, 2, 2, 2]);
        let a = a.contiguous();
        let at = |k: i64, c: i64| a.double_value(&[k, c, 1, 0]) as f32;
        (0..t).map(|k| (at(k, 0), at(k, 1))).collect()
    }

    #[test]
    fn the_candidates_agreement_is_the_share_of_the_others_that_show_the_same_colour() {
        use crate::net::Agreement;
        let grey = [0.2f32, 0.2, 0.2];
        let cands = [
            (grey, 0.0, 1.0),
            (grey, 0.0, 1.0),
            // Far in colour, half under a highlight: weight 0.5, agrees with no one.
            ([0.9, 0.9, 0.9], 0.5, 1.0),
            // The same colour as the first two but invalid: no weight for the others.
            (grey, 0.0, 0.0),
            // Near the grey (distance sigma / sqrt(3) per channel: exactly sigma).
            ([0.2 + 0.1 / 3f32.sqrt(); 3], 0.0, 1.0),
        ];
        for cl in [false, true] {
            let a = agreement_of(&cands, 0.1, cl);
            let e1 = (-1f32).exp();
            let eps = Agreement::EPS;
            let (c, n) = (Agreement::COUNT, 3.5f32);
            // Candidate 0: the others weigh 1 + 0.5 + 0 + 1; candidate 1 agrees fully, 4 by e^-1.
            let num0 = 1.0 + e1;
            let want = [
                (num0 / (n - 1.0 + eps), num0 / c),
                (num0 / (n - 1.0 + eps), num0 / c),
                (0.0, 0.0),
                ((2.0 + e1) / (n + eps), (2.0 + e1) / c),
                (2.0 * e1 / (n - 1.0 + eps), 2.0 * e1 / c),
            ];
            for (k, (got, want)) in a.iter().zip(want).enumerate() {
                assert!(
                    (got.0 - want.0).abs() < 1e-5 && (got.1 - want.1).abs() < 1e-5,
                    "channels last {cl}, candidate {k}: {got:?}, want {want:?}"
                );
            }
        }
        // Stiff: nothing valid, or everything under a highlight: no support, finite.
        for (hl, valid) in [(0.0, 0.0), (1.0, 1.0)] {
            let a = agreement_of(&[(grey, hl, valid); 4], 0.1, false);
            assert!(a.iter().all(|&(s, c)| s == 0.0 && c == 0.0), "{a:?}");
        }
        // A single candidate has no others.
        assert_eq!(agreement_of(&[(grey, 0.0, 1.0)], 0.1, false), vec![(0.0, 0.0)]);
    }

    #[test]
    fn the_surround_cue_is_the_surfaces_colour_under_a_highlight_and_exact_at_the_borders() {
        let vars = HashMap::new();
        let mut o = Tch::new(&vars, false, false);
        let cue = Surround { sigma: Surround::SIGMA };
        let (h, w) = (24, 32);
        // A flat red surface with a clipped white glint of 5x3 pixels the map marks (h = 1).
        let red = [0.58f64, 0.136, 0.05];
        let x = Tensor::cat(&red.map(|v| Tensor::full([1, 1, h, w], v, (Kind::Float, tch::Device::Cpu))), 1);
        let _ = x.narrow(2, 10, 3).narrow(3, 14, 5).fill_(1.0);
        let map = Tensor::zeros([1, 1, h, w], (Kind::Float, tch::Device::Cpu));
        let _ = map.narrow(2, 10, 3).narrow(3, 14, 5).fill_(1.0);
        let out = cue.forward(&mut o, &x, &map);
        assert_eq!(out.size(), [1, 4, h, w]);
        // At the glint's centre: the red, to float precision up to EPS relative to the support.
        let support = out.double_value(&[0, 3, 11, 16]);
        assert!(support > 0.4 && support < 0.9, "support {support}");
        for (c, v) in red.iter().enumerate() {
            let got = out.double_value(&[0, c as i64, 11, 16]);
            let want = v * support / (support + Surround::EPS as f64);
            assert!((got - want).abs() < 1e-5, "channel {c}: {got} vs {want}");
        }
        // On the glint-free image the colour is the input's at every pixel, corners included
        // (zeros outside the frame divide out), and the support falls to a quarter at a corner.
        let plain = Tensor::cat(&red.map(|v| Tensor::full([1, 1, h, w], v, (Kind::Float, tch::Device::Cpu))), 1);
        let none = Tensor::zeros([1, 1, h, w], (Kind::Float, tch::Device::Cpu));
        let out = cue.forward(&mut o, &plain, &none);
        let colour = out.narrow(1, 0, 3);
        let den = out.narrow(1, 3, 1);
        let err = (&colour - &plain * &den / (&den + Surround::EPS as f64))
            .abs()
            .max()
            .double_value(&[]);
        assert!(err < 1e-6, "{err}");
        // At a corner the support is the Gaussian's half (its centre tap included) squared.
        let taps = gaussian_taps(Surround::SIGMA);
        let half: f32 = taps[taps.len() / 2..].iter().sum();
        let corner = out.double_value(&[0, 3, 0, 0]);
        assert!((corner - (half * half) as f64).abs() < 1e-5, "corner support {corner}");
        assert!(corner > 0.3 && corner < 0.35);
        assert!((out.double_value(&[0, 3, 12, 16]) - 1.0).abs() < 1e-5);
        // A highlight map of 0.5 or more everywhere: no support, a colour of 0, finite.
        let all = Tensor::ones([1, 1, h, w], (Kind::Float, tch::Device::Cpu));
        let out = cue.forward(&mut o, &x, &all);
        assert_eq!(out.abs().max().double_value(&[]), 0.0);
        // A far out-of-range input stays finite and within its own range.
        let big = Tensor::full([1, 3, h, w], 1e6, (Kind::Float, tch::Device::Cpu));
        let out = cue.forward(&mut o, &big, &none);
        assert!(out.isfinite().all().int64_value(&[]) == 1);
        assert!(out.narrow(1, 0, 3).max().double_value(&[]) <= 1e6 * 1.0001);
    }
}
