//! The SPADE network, written once.
//!
//! Every layer is a spec (its name in checkpoints and ONNX files, its shape, how it starts) and
//! every sub-network a struct whose `forward` is written here, once, against [`Ops`]: the
//! operations a forward pass needs. Three interpreters give it meaning:
//! - `model::Tch` runs it in libtorch for training (channels-last, bfloat16 inside);
//! - `export::OnnxWriter` writes it as an ONNX graph (opset 17, dynamic N, T, H, W);
//! - [`Counter`] counts parameters and multiply-adds by following shapes.
//!
//! Frame network, per frame x (sRGB in [0, 1]):
//! - [`HighlightExtractor`]: a small encoder-decoder to a sigmoid highlight map `h` (supervised
//!   by the pair's mask);
//! - [`Encoder`] on [x, h] down to the 1/4-resolution bottleneck (optionally with the dilated
//!   context block), then the [`Time`] block across the frames of a window, then [`Decoder`]
//!   with skips, predicting a coarse image;
//! - [`Gates`]: two gated convolutions (feature * sigmoid(gate)) over [x, h, coarse], then a
//!   correction `delta`; the output is `x + h * delta`, so where no highlight is detected the
//!   input passes through untouched.

use crate::model::{Arch, ModelConfig, TemporalBlock};

/// How a layer's parameters start, beyond the default initialisation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Start {
    /// libtorch's default (Kaiming-uniform weights, uniform bias).
    Default,
    /// Weights and bias zero: a residual block that starts as identity.
    Zero,
    /// Default weights, the bias filled with this value.
    Bias(f64),
    /// Default weights scaled by this factor.
    ScaleWeight(f64),
    /// Default weights and bias, the weights of input channels from this one on zero: a layer
    /// whose added inputs start unheard (the surround cue's, `Surround`).
    ZeroInputsFrom(i64),
}

/// A 3x3 convolution (padding = dilation, so stride 1 keeps the size).
#[derive(Clone, Debug, PartialEq)]
pub struct Conv2d {
    /// Its name in checkpoints and ONNX files: `NAME.weight` [cout, cin, 3, 3], `NAME.bias` [cout].
    pub name: String,
    pub cin: i64,
    pub cout: i64,
    pub stride: i64,
    pub dilation: i64,
    pub start: Start,
}

impl Conv2d {
    pub const KERNEL: i64 = 3;
    fn new(name: &str, cin: i64, cout: i64, stride: i64) -> Self {
        Conv2d {
            name: name.into(),
            cin,
            cout,
            stride,
            dilation: 1,
            start: Start::Default,
        }
    }
    fn starting(mut self, start: Start) -> Self {
        self.start = start;
        self
    }
    pub fn weight_name(&self) -> String {
        format!("{}.weight", self.name)
    }
    pub fn bias_name(&self) -> String {
        format!("{}.bias", self.name)
    }
    pub fn weight_shape(&self) -> [i64; 4] {
        [self.cout, self.cin, Self::KERNEL, Self::KERNEL]
    }
}

/// A 3-D convolution over [N, C, T, h, w], depthwise (3x3x3, one filter per channel) or pointwise
/// (1x1x1); padding keeps the size.
#[derive(Clone, Debug, PartialEq)]
pub struct Conv3d {
    pub name: String,
    pub channels: i64,
    pub depthwise: bool,
    pub start: Start,
}

impl Conv3d {
    pub fn kernel(&self) -> i64 {
        if self.depthwise { 3 } else { 1 }
    }
    pub fn padding(&self) -> i64 {
        self.kernel() / 2
    }
    pub fn groups(&self) -> i64 {
        if self.depthwise { self.channels } else { 1 }
    }
    pub fn weight_name(&self) -> String {
        format!("{}.weight", self.name)
    }
    pub fn bias_name(&self) -> String {
        format!("{}.bias", self.name)
    }
    pub fn weight_shape(&self) -> [i64; 5] {
        let k = self.kernel();
        [self.channels, self.channels / self.groups(), k, k, k]
    }
}

/// A bidirectional single-layer LSTM, parameters named and laid out as PyTorch's (gates i, f, g,
/// o): `NAME.weight_ih` [4H, input], `NAME.weight_hh` [4H, H], `NAME.bias_ih`, `NAME.bias_hh`
/// [4H], then the same with `_reverse`. Uniform in +-1/sqrt(H).
#[derive(Clone, Debug, PartialEq)]
pub struct BiLstm {
    pub name: String,
    pub input: i64,
    pub hidden: i64,
}

impl BiLstm {
    /// The eight parameter names and shapes in PyTorch's order (forward, then reverse).
    pub fn params(&self) -> Vec<(String, Vec<i64>)> {
        let (i, h) = (self.input, self.hidden);
        let mut v = Vec::new();
        for suffix in ["", "_reverse"] {
            v.push((format!("{}.weight_ih{suffix}", self.name), vec![4 * h, i]));
            v.push((format!("{}.weight_hh{suffix}", self.name), vec![4 * h, h]));
            v.push((format!("{}.bias_ih{suffix}", self.name), vec![4 * h]));
            v.push((format!("{}.bias_hh{suffix}", self.name), vec![4 * h]));
        }
        v
    }
}

/// One layer, for interpreters that create or read parameters.
#[derive(Clone, Copy, Debug)]
pub enum Layer<'a> {
    Conv2d(&'a Conv2d),
    Conv3d(&'a Conv3d),
    Lstm(&'a BiLstm),
}

/// The operations a forward pass needs. `V` is whatever the interpreter computes with: a tensor,
/// the name of an ONNX value, a shape.
pub trait Ops {
    type V;
    /// The network's input as a batch of frames [B, 3, H, W]: the frame model's input as it is,
    /// a window [N, T, 3, H, W] with time folded into the batch (the interpreter remembers N, T).
    fn frames(&mut self, input: &Self::V, temporal: bool) -> Self::V;
    /// The inverse of `frames` for an output [N*T, C, H, W] (temporal) or [N, C, H, W].
    fn unframes(&mut self, x: &Self::V, temporal: bool) -> Self::V;
    /// Into the precision the convolutions run in (bfloat16 while training with `--bf16`).
    fn compute(&mut self, x: &Self::V) -> Self::V;
    /// Back to f32 (the temporal block, the output and the highlight map the losses see).
    fn full(&mut self, x: &Self::V) -> Self::V;
    fn conv2d(&mut self, c: &Conv2d, x: &Self::V) -> Self::V;
    fn relu(&mut self, x: &Self::V) -> Self::V;
    fn sigmoid(&mut self, x: &Self::V) -> Self::V;
    fn add(&mut self, a: &Self::V, b: &Self::V) -> Self::V;
    fn mul(&mut self, a: &Self::V, b: &Self::V) -> Self::V;
    /// Concatenation along channels.
    fn cat(&mut self, xs: &[&Self::V]) -> Self::V;
    /// Nearest-neighbour 2x upsampling (PyTorch's `upsample_nearest2d`).
    fn up2(&mut self, x: &Self::V) -> Self::V;
    /// [N*T, C, h, w] -> [N, C, T, h, w], for 3-D convolutions over time.
    fn time_as_depth(&mut self, x: &Self::V) -> Self::V;
    /// [N, C, T, h, w] -> [N*T, C, h, w].
    fn depth_as_time(&mut self, x: &Self::V) -> Self::V;
    fn conv3d(&mut self, c: &Conv3d, x: &Self::V) -> Self::V;
    /// [N*T, C, h, w] -> [T, N*h*w, C]: every location a sequence over the window.
    fn cells_as_sequences(&mut self, x: &Self::V) -> Self::V;
    /// [T, N*h*w, C] -> [N*T, C, h, w], the spatial size taken from `like`.
    fn sequences_as_cells(&mut self, y: &Self::V, like: &Self::V) -> Self::V;
    /// [T, B, input] -> [T, B, 2 * hidden], zero initial states.
    fn bilstm(&mut self, l: &BiLstm, seq: &Self::V) -> Self::V;
    /// Channels [from, to).
    fn channels(&mut self, x: &Self::V, from: i64, to: i64) -> Self::V;
    /// a * x + b.
    fn affine(&mut self, x: &Self::V, a: f32, b: f32) -> Self::V;
    /// [N*T, C, H, W]: softmax across the T members of each window, per location and channel.
    fn softmax_time(&mut self, x: &Self::V) -> Self::V;
    /// [N*T, C, H, W] -> [N, C, H, W]: the sum over each window's T members.
    fn sum_time(&mut self, x: &Self::V) -> Self::V;
    /// Each of the `channels` channels convolved with the normalised Gaussian `gaussian_taps(sigma)` along x, then
    /// along y; zeros outside the frame (so a normalised convolution, a blur of `v * w` over a
    /// blur of `w`, needs no border rule). f32 in, f32 out.
    fn blur(&mut self, x: &Self::V, channels: i64, sigma: f32) -> Self::V;
    /// a / b, elementwise (b broadcast over channels).
    fn div(&mut self, a: &Self::V, b: &Self::V) -> Self::V;
    /// [`Agreement`] of the window's candidates [N*T, 9, H, W] (f32) -> [N*T, 2, H, W] (f32).
    fn agreement(&mut self, x: &Self::V, a: &Agreement) -> Self::V;
}

/// How far the other candidates of a window agree with each candidate's colour, per pixel: the
/// fusion stage's cue of where an alignment is right. Aligned, the neighbours that show a surface
/// point see the same colour there; misaligned, each shows a different point. With
/// w_j = max(0, valid_j (1 - highlight_j)) (a candidate counts where it is valid and not itself
/// under a highlight) and g(k, j) = exp(-|rgb_k - rgb_j|^2 / sigma^2), over the other candidates
/// j != k:
///
/// - support_k = num_k / (den_k + EPS), num_k = sum_j w_j g(k, j), den_k = sum_j w_j: the share of
///   the others' weight that agrees with k, in [0, 1);
/// - count_k = num_k / COUNT: how many of them agree (soft), scaled to about [0, 1] at window 17.
///
/// Computed from the candidates themselves (no parameters), so the ONNX graph computes it too
/// and the candidates' format (`spade_core::align::CANDIDATE_CHANNELS`) is unchanged.
#[derive(Clone, Debug, PartialEq)]
pub struct Agreement {
    /// The colour distance (Euclidean over rgb, 0-1 levels) at which agreement falls to 1/e.
    pub sigma: f32,
}

impl Agreement {
    pub const CHANNELS: i64 = 2;
    pub const EPS: f32 = 1e-3;
    pub const COUNT: f32 = 16.0;
}

/// The taps of a Gaussian of standard deviation `sigma` pixels, radius ceil(3 sigma), summing to 1.
pub fn gaussian_taps(sigma: f32) -> Vec<f32> {
    let r = (3.0 * sigma).ceil() as i64;
    let w: Vec<f64> = (-r..=r).map(|i| (-(i * i) as f64 / (2.0 * (sigma as f64).powi(2))).exp()).collect();
    let sum: f64 = w.iter().sum();
    w.iter().map(|v| (v / sum) as f32).collect()
}

/// The surround-colour cue, for the gates: at every pixel the mean colour of the surface around
/// it, the highlight left out. A normalised convolution (Knutsson and Westin): the input weighted
/// by `w = relu(1 - 2 h)` (none where the highlight map is 0.5 or more), blurred by a Gaussian,
/// over the blurred weights; and the blurred weights themselves (the support, in [0, 1]: near 0
/// inside a highlight wider than the Gaussian). Where the input is in [0, 1] the colour is too,
/// `num <= den` channel by channel, and the `EPS` in the denominator keeps it finite where the
/// support is zero. It is the cue the frame network lacked on real glints: the colour a highlight
/// should fall to, which the full-resolution gates could not see from 7 pixels across.
#[derive(Clone, Debug, PartialEq)]
pub struct Surround {
    /// The Gaussian's standard deviation, in (working-resolution) pixels.
    pub sigma: f32,
}

impl Surround {
    pub const SIGMA: f32 = 3.0;
    pub const EPS: f32 = 1e-3;
    /// Channels it adds to the gates' input: colour (3) and support (1).
    pub const CHANNELS: i64 = 4;
    /// x [B, 3, H, W], hmap [B, 1, H, W] -> [B, 4, H, W]: surround colour, support.
    pub fn forward<O: Ops>(&self, o: &mut O, x: &O::V, hmap: &O::V) -> O::V {
        let x = o.full(x);
        let h = o.full(hmap);
        let w = o.affine(&h, -2.0, 1.0);
        let w = o.relu(&w);
        let xw = o.mul(&x, &w);
        let both = o.cat(&[&xw, &w]);
        let b = o.blur(&both, Self::CHANNELS, self.sigma);
        let num = o.channels(&b, 0, 3);
        let den = o.channels(&b, 3, 4);
        let safe = o.affine(&den, 1.0, Self::EPS);
        let colour = o.div(&num, &safe);
        let cue = o.cat(&[&colour, &den]);
        o.compute(&cue)
    }
}

/// The highlight feature extractor: x -> sigmoid highlight map [B, 1, H, W].
#[derive(Clone, Debug, PartialEq)]
pub struct HighlightExtractor {
    pub hfe1: Conv2d,
    /// Stride 2.
    pub hfe2: Conv2d,
    pub hfe3: Conv2d,
    /// On [up(hfe3), hfe1].
    pub hfe4: Conv2d,
    /// To one channel; starts almost off (sigmoid(-3) = 0.05): highlights cover few pixels.
    pub hfe5: Conv2d,
    /// The map's context block: residual 3x3 convolutions dilated 2, 4 and 8 on `hfe3`'s half
    /// resolution (each `h + conv(relu(h))`, zero-initialised); empty without
    /// `ModelConfig::hfe_context`.
    pub context: Vec<Conv2d>,
}

impl HighlightExtractor {
    fn new(ch: i64, context: bool) -> Self {
        HighlightExtractor {
            hfe1: Conv2d::new("hfe1", 3, ch, 1),
            hfe2: Conv2d::new("hfe2", ch, 2 * ch, 2),
            hfe3: Conv2d::new("hfe3", 2 * ch, 2 * ch, 1),
            hfe4: Conv2d::new("hfe4", 3 * ch, ch, 1),
            hfe5: Conv2d::new("hfe5", ch, 1, 1).starting(Start::Bias(-3.0)),
            context: residual_dilated("hctx", 2 * ch, context),
        }
    }
    fn layers(&self) -> Vec<&Conv2d> {
        // The context block last, so the other layers start as they would without it.
        let mut v = vec![&self.hfe1, &self.hfe2, &self.hfe3, &self.hfe4, &self.hfe5];
        v.extend(&self.context);
        v
    }
    pub fn forward<O: Ops>(&self, o: &mut O, x: &O::V) -> O::V {
        let c = o.conv2d(&self.hfe1, x);
        let h1 = o.relu(&c);
        let c = o.conv2d(&self.hfe2, &h1);
        let h2 = o.relu(&c);
        let c = o.conv2d(&self.hfe3, &h2);
        let h3 = o.relu(&c);
        let h3 = residual(o, &self.context, h3);
        let u = o.up2(&h3);
        let skip = o.cat(&[&u, &h1]);
        let c = o.conv2d(&self.hfe4, &skip);
        let h4 = o.relu(&c);
        let c = o.conv2d(&self.hfe5, &h4);
        o.sigmoid(&c)
    }
}

/// [x, h] down to the bottleneck at 1/4 resolution; returns the three levels (full, 1/2, 1/4).
#[derive(Clone, Debug, PartialEq)]
pub struct Encoder {
    pub enc1: Conv2d,
    /// Stride 2.
    pub enc2: Conv2d,
    /// Stride 2: the bottleneck.
    pub enc3: Conv2d,
    /// The context block: residual 3x3 convolutions dilated 2, 4 and 8 at the bottleneck (each
    /// `z + conv(relu(z))`, zero-initialised); empty without `ModelConfig::context`.
    pub context: Vec<Conv2d>,
}

impl Encoder {
    fn new(c: i64, context: bool) -> Self {
        Encoder {
            enc1: Conv2d::new("enc1", 4, c, 1),
            enc2: Conv2d::new("enc2", c, 2 * c, 2),
            enc3: Conv2d::new("enc3", 2 * c, 4 * c, 2),
            context: residual_dilated("ctx", 4 * c, context),
        }
    }
    pub fn forward<O: Ops>(&self, o: &mut O, x: &O::V, hmap: &O::V) -> (O::V, O::V, O::V) {
        let xh = o.cat(&[x, hmap]);
        let c = o.conv2d(&self.enc1, &xh);
        let e1 = o.relu(&c);
        let c = o.conv2d(&self.enc2, &e1);
        let e2 = o.relu(&c);
        let c = o.conv2d(&self.enc3, &e2);
        let e3 = o.relu(&c);
        let e3 = residual(o, &self.context, e3);
        (e1, e2, e3)
    }
}

/// A context block's convolutions, `NAME1`.. (`ModelConfig::CONTEXT_DILATIONS`, `channels` in
/// and out, zero-initialised), or none when `on` is false.
fn residual_dilated(name: &str, channels: i64, on: bool) -> Vec<Conv2d> {
    if !on {
        return Vec::new();
    }
    ModelConfig::CONTEXT_DILATIONS
        .iter()
        .enumerate()
        .map(|(i, &d)| Conv2d {
            dilation: d,
            ..Conv2d::new(&format!("{name}{}", i + 1), channels, channels, 1).starting(Start::Zero)
        })
        .collect()
}

/// `z + conv(relu(z))` through each of `convs` in turn (a context block; identity when empty).
fn residual<O: Ops>(o: &mut O, convs: &[Conv2d], mut z: O::V) -> O::V {
    for conv in convs {
        let r = o.relu(&z);
        let y = o.conv2d(conv, &r);
        z = o.add(&z, &y);
    }
    z
}

/// The `conv3d` temporal block over [N, C, T, h, w]: depthwise 3x3x3, pointwise, ReLU, depthwise
/// 3x3x3, pointwise (no ReLU after it: its gradient at zero would be zero); the last pointwise
/// convolution starts at zero, so the residual block starts as identity.
#[derive(Clone, Debug, PartialEq)]
pub struct TemporalConv {
    pub dw1: Conv3d,
    pub pw1: Conv3d,
    pub dw2: Conv3d,
    pub pw2: Conv3d,
}

impl TemporalConv {
    fn new(c: i64) -> Self {
        let conv = |name: &str, depthwise, start| Conv3d {
            name: format!("tmix.{name}"),
            channels: c,
            depthwise,
            start,
        };
        TemporalConv {
            dw1: conv("dw1", true, Start::Default),
            pw1: conv("pw1", false, Start::Default),
            dw2: conv("dw2", true, Start::Default),
            pw2: conv("pw2", false, Start::Zero),
        }
    }
    pub fn forward<O: Ops>(&self, o: &mut O, v: &O::V) -> O::V {
        let a = o.conv3d(&self.dw1, v);
        let a = o.conv3d(&self.pw1, &a);
        let a = o.relu(&a);
        let a = o.conv3d(&self.dw2, &a);
        o.conv3d(&self.pw2, &a)
    }
}

/// What runs across the frames of a window at the bottleneck, as a residual `z = e3 + block(e3)`.
#[derive(Clone, Debug, PartialEq)]
pub enum Block {
    /// Nothing: the `temporal-nolstm` ablation (a temporal network whose frames never meet).
    Identity,
    /// The thesis's per-location bidirectional LSTM: every bottleneck cell a sequence over T.
    Lstm(BiLstm),
    /// Two depthwise-separable 3x3x3 convolutions over (time, height, width).
    Conv3d(TemporalConv),
}

impl Block {
    pub fn name(&self) -> &'static str {
        match self {
            Block::Identity => "none",
            Block::Lstm(_) => "lstm",
            Block::Conv3d(_) => "conv3d",
        }
    }
}

/// Whether the network sees one frame or a window, and what a window does at the bottleneck.
// One per network, built once: the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum Time {
    /// The frame model: input [N, 3, H, W].
    Frame,
    /// A temporal model: input [N, T, 3, H, W].
    Window(Block),
}

impl Time {
    pub fn is_window(&self) -> bool {
        matches!(self, Time::Window(_))
    }
    pub fn block(&self) -> Option<&Block> {
        match self {
            Time::Frame => None,
            Time::Window(b) => Some(b),
        }
    }
    pub fn forward<O: Ops>(&self, o: &mut O, e3: O::V) -> O::V {
        let block = match self {
            Time::Frame | Time::Window(Block::Identity) => return e3,
            Time::Window(b) => b,
        };
        // The block runs in f32 (also when the convolutions run in bfloat16).
        let e3 = o.full(&e3);
        let y = match block {
            Block::Identity => unreachable!("returned above"),
            Block::Lstm(l) => {
                let seq = o.cells_as_sequences(&e3);
                let y = o.bilstm(l, &seq);
                o.sequences_as_cells(&y, &e3)
            }
            Block::Conv3d(tm) => {
                let v = o.time_as_depth(&e3);
                let y = tm.forward(o, &v);
                o.depth_as_time(&y)
            }
        };
        let z = o.add(&e3, &y);
        o.compute(&z)
    }
}

/// The bottleneck back up to full resolution with skips; returns the coarse image x + residual.
#[derive(Clone, Debug, PartialEq)]
pub struct Decoder {
    /// On [up(z), e2]: 1/2 resolution.
    pub dec2: Conv2d,
    /// On [up(dec2), e1]: full resolution.
    pub dec1: Conv2d,
    /// To the coarse residual image.
    pub dec0: Conv2d,
}

impl Decoder {
    fn new(c: i64) -> Self {
        Decoder {
            dec2: Conv2d::new("dec2", 6 * c, 2 * c, 1),
            dec1: Conv2d::new("dec1", 3 * c, c, 1),
            dec0: Conv2d::new("dec0", c, 3, 1),
        }
    }
    pub fn forward<O: Ops>(&self, o: &mut O, x: &O::V, z: &O::V, e2: &O::V, e1: &O::V) -> O::V {
        let u = o.up2(z);
        let s = o.cat(&[&u, e2]);
        let c = o.conv2d(&self.dec2, &s);
        let d2 = o.relu(&c);
        let u = o.up2(&d2);
        let s = o.cat(&[&u, e1]);
        let c = o.conv2d(&self.dec1, &s);
        let d1 = o.relu(&c);
        let r = o.conv2d(&self.dec0, &d1);
        o.add(x, &r)
    }
}

/// Two gated convolutions over [x, h, coarse], then the correction `delta` (starts small).
#[derive(Clone, Debug, PartialEq)]
pub struct Gates {
    pub gate1_feat: Conv2d,
    pub gate1_gate: Conv2d,
    pub gate2_feat: Conv2d,
    pub gate2_gate: Conv2d,
    pub out: Conv2d,
    /// With the surround cue: a per-pixel amount `f` of the way to the surround colour, added to
    /// the correction as `f * (colour - x)` (zero-initialised: the gates start as without it).
    /// The cue's four input channels alone were not enough: their zero-initialised weights stayed
    /// near zero through a fine-tuning run (docs/realworld.md); a fill the gradient reaches
    /// directly can learn in a few hundred steps.
    pub fill: Option<Conv2d>,
}

impl Gates {
    /// Channels of [x, h, coarse].
    pub const INPUTS: i64 = 7;
    fn new(c: i64, surround: bool) -> Self {
        let (cin, start) = if surround {
            (Self::INPUTS + Surround::CHANNELS, Start::ZeroInputsFrom(Self::INPUTS))
        } else {
            (Self::INPUTS, Start::Default)
        };
        Gates {
            gate1_feat: Conv2d::new("gate1_feat", cin, c, 1).starting(start),
            gate1_gate: Conv2d::new("gate1_gate", cin, c, 1).starting(start),
            gate2_feat: Conv2d::new("gate2_feat", c, c, 1),
            gate2_gate: Conv2d::new("gate2_gate", c, c, 1),
            out: Conv2d::new("out", c, 3, 1).starting(Start::ScaleWeight(0.1)),
            fill: surround.then(|| Conv2d::new("fill", c, 1, 1).starting(Start::Zero)),
        }
    }
    /// `cue`: the surround cue, for gates built with it.
    pub fn forward<O: Ops>(&self, o: &mut O, x: &O::V, hmap: &O::V, coarse: &O::V, cue: Option<&O::V>) -> O::V {
        let g_in = match cue {
            Some(cue) => o.cat(&[x, hmap, coarse, cue]),
            None => o.cat(&[x, hmap, coarse]),
        };
        let g1 = gated(o, &self.gate1_feat, &self.gate1_gate, &g_in);
        let g2 = gated(o, &self.gate2_feat, &self.gate2_gate, &g1);
        let delta = o.conv2d(&self.out, &g2);
        match (&self.fill, cue) {
            (Some(fill), Some(cue)) => {
                let f = o.conv2d(fill, &g2);
                let colour = o.channels(cue, 0, 3);
                let minus_x = o.affine(x, -1.0, 0.0);
                let towards = o.add(&colour, &minus_x);
                let filled = o.mul(&f, &towards);
                o.add(&delta, &filled)
            }
            _ => delta,
        }
    }
}

/// relu(feat(x)) * sigmoid(gate(x)).
fn gated<O: Ops>(o: &mut O, feat: &Conv2d, gate: &Conv2d, x: &O::V) -> O::V {
    let f = o.conv2d(feat, x);
    let f = o.relu(&f);
    let g = o.conv2d(gate, x);
    let g = o.sigmoid(&g);
    o.mul(&f, &g)
}

/// The whole network.
#[derive(Clone, Debug, PartialEq)]
pub struct Network {
    pub hfe: HighlightExtractor,
    pub enc: Encoder,
    pub time: Time,
    pub dec: Decoder,
    /// The surround cue the gates see (`ModelConfig::surround`).
    pub surround: Option<Surround>,
    pub gates: Gates,
}

/// The network's two outputs.
pub struct Out<V> {
    /// [N, 3, H, W] or [N, T, 3, H, W].
    pub diffuse: V,
    /// [N, 1, H, W] or [N, T, 1, H, W], in [0, 1].
    pub highlight: V,
    /// The correction `delta` at full strength (the output is `x + highlight * delta`), in the
    /// frames' layout [N * T, 3, H, W]: for a training loss only; no exported graph outputs it.
    pub correction: V,
}

impl Network {
    pub fn new(config: &ModelConfig) -> Self {
        let c = config.width;
        let time = match config.arch {
            Arch::Frame => Time::Frame,
            Arch::TemporalNolstm => Time::Window(Block::Identity),
            Arch::Temporal => Time::Window(match config.temporal_block {
                TemporalBlock::Lstm => Block::Lstm(BiLstm {
                    name: "lstm".into(),
                    input: 4 * c,
                    hidden: 2 * c,
                }),
                TemporalBlock::Conv3d => Block::Conv3d(TemporalConv::new(4 * c)),
            }),
        };
        Network {
            hfe: HighlightExtractor::new(config.hfe_width, config.hfe_context),
            enc: Encoder::new(c, config.context),
            time,
            dec: Decoder::new(c),
            surround: config.surround.then_some(Surround { sigma: Surround::SIGMA }),
            gates: Gates::new(c, config.surround),
        }
    }

    /// Frame model: x [N, 3, H, W]; temporal models: x [N, T, 3, H, W] (H, W multiples of
    /// `ModelConfig::STRIDE`).
    pub fn forward<O: Ops>(&self, o: &mut O, input: &O::V) -> Out<O::V> {
        let temporal = self.time.is_window();
        let x = o.frames(input, temporal);
        let xk = o.compute(&x);
        let hmap = self.hfe.forward(o, &xk);
        let (e1, e2, e3) = self.enc.forward(o, &xk, &hmap);
        let z = self.time.forward(o, e3);
        let coarse = self.dec.forward(o, &xk, &z, &e2, &e1);
        let cue = self.surround.as_ref().map(|s| s.forward(o, &xk, &hmap));
        let delta = self.gates.forward(o, &xk, &hmap, &coarse, cue.as_ref());
        let delta = o.full(&delta);
        let hmap = o.full(&hmap);
        let hd = o.mul(&hmap, &delta);
        let diffuse = o.add(&x, &hd);
        Out {
            diffuse: o.unframes(&diffuse, temporal),
            highlight: o.unframes(&hmap, temporal),
            correction: delta,
        }
    }

    /// Every layer, in the order their parameters are created (which fixes the random
    /// initialisation for a seed).
    pub fn layers(&self) -> Vec<Layer<'_>> {
        let mut v: Vec<Layer> = self.hfe.layers().into_iter().map(Layer::Conv2d).collect();
        v.extend([&self.enc.enc1, &self.enc.enc2, &self.enc.enc3].map(Layer::Conv2d));
        v.extend(self.enc.context.iter().map(Layer::Conv2d));
        match self.time.block() {
            Some(Block::Lstm(l)) => v.push(Layer::Lstm(l)),
            Some(Block::Conv3d(tm)) => v.extend([&tm.dw1, &tm.pw1, &tm.dw2, &tm.pw2].map(Layer::Conv3d)),
            Some(Block::Identity) | None => {}
        }
        v.extend([&self.dec.dec2, &self.dec.dec1, &self.dec.dec0].map(Layer::Conv2d));
        let g = &self.gates;
        v.extend([&g.gate1_feat, &g.gate2_feat, &g.gate1_gate, &g.gate2_gate, &g.out].map(Layer::Conv2d));
        v.extend(g.fill.iter().map(Layer::Conv2d));
        v
    }

    /// The 2-D convolutions (the layers a channels-last layout applies to).
    pub fn convs2d(&self) -> Vec<&Conv2d> {
        self.layers()
            .into_iter()
            .filter_map(|l| match l {
                Layer::Conv2d(c) => Some(c),
                _ => None,
            })
            .collect()
    }

    /// Name prefixes of the blocks that start as identity, so that a checkpoint without them
    /// (a frame checkpoint for a temporal model, one without the context block) is a warm start.
    pub fn identity_blocks(&self) -> Vec<String> {
        let mut v: Vec<String> = self
            .hfe
            .context
            .iter()
            .chain(&self.enc.context)
            .map(|c| format!("{}.", c.name))
            .collect();
        match self.time.block() {
            Some(Block::Lstm(l)) => v.push(format!("{}.", l.name)),
            Some(Block::Conv3d(_)) => v.push("tmix.".into()),
            _ => {}
        }
        v.extend(self.gates.fill.iter().map(|c| format!("{}.", c.name)));
        v
    }

    /// Weights that gained input channels over an older checkpoint of the same network, with the
    /// number the checkpoint has: a warm start copies those and keeps the rest at zero.
    pub fn widened_inputs(&self) -> Vec<(String, i64)> {
        match self.surround {
            Some(_) => [&self.gates.gate1_feat, &self.gates.gate1_gate]
                .map(|c| (c.weight_name(), Gates::INPUTS))
                .to_vec(),
            None => Vec::new(),
        }
    }

    /// Parameters and multiply-adds per frame at H x W, counted by running the forward on shapes.
    pub fn cost(&self, h: i64, w: i64) -> (i64, i64) {
        let mut c = Counter::default();
        let t = if self.time.is_window() { 2 } else { 1 };
        let input = if self.time.is_window() {
            vec![1, t, 3, h, w]
        } else {
            vec![1, 3, h, w]
        };
        let _ = self.forward(&mut c, &input);
        (c.params, c.macs / t)
    }
}

/// The aligned temporal model's second stage: per-pixel fusion of candidates already aligned to
/// the centre frame (the warping by estimated flow happens before it, in Rust: docs/aligned.md).
///
/// Input [N, K, 9, H, W]: K candidates for every pixel of the centre frame, each
/// `[rgb 3, highlight 1, valid 1, centre estimate 3, is-estimate 1]`: the window's frames warped
/// into the centre's coordinates (rgb: the input frame; highlight: its frame-model highlight
/// map, warped; valid: 1 where the flow is forward-backward consistent and stays in view), the
/// centre frame itself, and the frame model's highlight-free estimate of the centre (flag 1).
/// Every candidate goes through the same convolutions (full and 1/2 resolution), the thesis's
/// bidirectional LSTM runs across the K candidates of each 1/2-resolution cell (or nothing: the
/// no-LSTM ablation), and a per-pixel score becomes a softmax over the candidates, invalid ones
/// masked out (score - 30). The output is the weighted sum of the candidates' rgb: a pixel that
/// glare hides in the centre frame is taken from a frame where it is not, or from the estimate.
#[derive(Clone, Debug, PartialEq)]
pub struct Fusion {
    pub fus1: Conv2d,
    /// Stride 2.
    pub fus2: Conv2d,
    pub fus3: Conv2d,
    /// Across the candidates at 1/2 resolution: `Window(Lstm)` or `Window(Identity)`.
    pub time: Time,
    /// On [up(fus3 + time), fus1].
    pub fus4: Conv2d,
    /// The candidate's score.
    pub fus5: Conv2d,
    /// Added to the score of the masked lower median's candidate (flag
    /// `spade_core::align::MEDIAN_FLAG`) where it is valid: a prior that starts the stage as the
    /// rule under the glare, which training can overrule where the rule is wrong. 0: no prior
    /// (and no operators for it in the graph).
    pub median_prior: f32,
    /// The candidates' [`Agreement`] as two more input channels of `fus1` (None: not computed,
    /// as in every stage trained before it).
    pub agreement: Option<Agreement>,
}

/// The fusion network's two outputs.
pub struct FusionOut<V> {
    /// [N, 3, H, W].
    pub diffuse: V,
    /// [N, K, 1, H, W]: each candidate's weight (they sum to 1 per pixel).
    pub weights: V,
}

impl Fusion {
    /// Channels per candidate.
    pub const CHANNELS: i64 = 9;
    /// Index of the validity channel.
    pub const VALID: i64 = 4;
    /// Index of the flag channel (0 the window's frames, 0.5 the masked lower median, 1 the
    /// frame model's estimate).
    pub const FLAG: i64 = 8;
    /// What an invalid candidate's score loses: e^-30 of the weight.
    pub const MASK_PENALTY: f32 = 30.0;

    pub fn new(width: i64, lstm: bool) -> Self {
        let c = width;
        let time = Time::Window(if lstm {
            Block::Lstm(BiLstm {
                name: "fuse_lstm".into(),
                input: 2 * c,
                hidden: c,
            })
        } else {
            Block::Identity
        });
        Fusion {
            fus1: Conv2d::new("fus1", Self::CHANNELS, c, 1),
            fus2: Conv2d::new("fus2", c, 2 * c, 2),
            fus3: Conv2d::new("fus3", 2 * c, 2 * c, 1),
            time,
            fus4: Conv2d::new("fus4", 3 * c, c, 1),
            fus5: Conv2d::new("fus5", c, 1, 1),
            median_prior: 0.0,
            agreement: None,
        }
    }

    /// The network with the candidates' [`Agreement`] at `sigma` as input (0: none).
    pub fn with_agreement(mut self, sigma: f32) -> Self {
        let extra = if sigma > 0.0 { Agreement::CHANNELS } else { 0 };
        self.fus1 = Conv2d::new("fus1", Self::CHANNELS + extra, self.fus1.cout, 1);
        self.agreement = (sigma > 0.0).then_some(Agreement { sigma });
        self
    }

    /// The network with [`Fusion::median_prior`] = `p`.
    pub fn with_median_prior(mut self, p: f32) -> Self {
        self.median_prior = p;
        self
    }

    pub fn forward<O: Ops>(&self, o: &mut O, input: &O::V) -> FusionOut<O::V> {
        let x = o.frames(input, true);
        let xk = match &self.agreement {
            Some(a) => {
                let agree = o.agreement(&x, a);
                let xa = o.cat(&[&x, &agree]);
                o.compute(&xa)
            }
            None => o.compute(&x),
        };
        let c = o.conv2d(&self.fus1, &xk);
        let f1 = o.relu(&c);
        let c = o.conv2d(&self.fus2, &f1);
        let f2 = o.relu(&c);
        let c = o.conv2d(&self.fus3, &f2);
        let f3 = o.relu(&c);
        let z = self.time.forward(o, f3);
        let u = o.up2(&z);
        let s = o.cat(&[&u, &f1]);
        let c = o.conv2d(&self.fus4, &s);
        let f4 = o.relu(&c);
        let score = o.conv2d(&self.fus5, &f4);
        let score = o.full(&score);
        let valid = o.channels(&x, Self::VALID, Self::VALID + 1);
        let penalty = o.affine(&valid, Self::MASK_PENALTY, -Self::MASK_PENALTY);
        let mut score = o.add(&score, &penalty);
        if self.median_prior != 0.0 {
            // 4 f (1 - f): 1 at the median's flag (0.5), 0 at the window's (0) and the estimate's (1).
            let flag = o.channels(&x, Self::FLAG, Self::FLAG + 1);
            let rest = o.affine(&flag, -4.0, 4.0);
            let is_median = o.mul(&flag, &rest);
            let on = o.mul(&is_median, &valid);
            let prior = o.affine(&on, self.median_prior, 0.0);
            score = o.add(&score, &prior);
        }
        let w = o.softmax_time(&score);
        let rgb = o.channels(&x, 0, 3);
        let wr = o.mul(&w, &rgb);
        FusionOut {
            diffuse: o.sum_time(&wr),
            weights: o.unframes(&w, true),
        }
    }

    pub fn layers(&self) -> Vec<Layer<'_>> {
        let mut v: Vec<Layer> = [&self.fus1, &self.fus2, &self.fus3].map(Layer::Conv2d).to_vec();
        if let Some(Block::Lstm(l)) = self.time.block() {
            v.push(Layer::Lstm(l));
        }
        v.extend([&self.fus4, &self.fus5].map(Layer::Conv2d));
        v
    }

    pub fn convs2d(&self) -> Vec<&Conv2d> {
        vec![&self.fus1, &self.fus2, &self.fus3, &self.fus4, &self.fus5]
    }

    /// Parameters and multiply-adds per output frame at H x W with K candidates.
    pub fn cost(&self, k: i64, h: i64, w: i64) -> (i64, i64) {
        let mut c = Counter::default();
        let _ = self.forward(&mut c, &vec![1, k, Self::CHANNELS, h, w]);
        (c.params, c.macs)
    }
}

/// The learned flow refinement (the aligned model's flow estimator): a U-Net on
/// `spade_core::align::refine_input`'s channels (frame A, frame B warped into A by the initial
/// flow, that flow / `FLOW_SCALE`, inside mask, the local cost volume around it) that adds a
/// correction to the initial flow. Its
/// last layer starts at zero, so an untrained network returns the initial flow. Output: the
/// refined flow A -> B in pixels, [N, 2, H, W] (H, W multiples of 8).
#[derive(Clone, Debug, PartialEq)]
pub struct FlowRefine {
    /// Full resolution.
    pub flow0a: Conv2d,
    pub flow0b: Conv2d,
    /// Stride 2 (1/2).
    pub flow1a: Conv2d,
    pub flow1b: Conv2d,
    /// Stride 2 (1/4).
    pub flow2a: Conv2d,
    pub flow2b: Conv2d,
    /// Stride 2 (1/8), then two more at 1/8.
    pub flow3a: Conv2d,
    pub flow3b: Conv2d,
    pub flow3c: Conv2d,
    /// On [up(1/8), 1/4].
    pub up2: Conv2d,
    /// On [up(1/4), 1/2].
    pub up1: Conv2d,
    /// On [up(1/2), full].
    pub up0: Conv2d,
    /// To the correction (u, v) / FLOW_SCALE; starts at zero.
    pub out: Conv2d,
}

impl FlowRefine {
    /// Channels of the input (`spade_core::align::REFINE_CHANNELS`: 9 + the cost volume).
    pub const CHANNELS: i64 = spade_core::align::REFINE_CHANNELS as i64;
    /// Where the initial flow's two channels start in the input.
    pub const FLOW: i64 = 6;
    /// Input sides are multiples of this.
    pub const STRIDE: i64 = 8;
    /// The last layer's output times this is the correction in the input flow's units.
    pub const DELTA_GAIN: f32 = 1.0 / spade_core::align::FLOW_SCALE;

    /// `width`: channels at full resolution (x2, x3, x4 at the coarser levels).
    pub fn new(width: i64) -> Self {
        let c = width;
        // He initialisation (libtorch's default bound 1/sqrt(fan_in), times sqrt(6)). With the
        // correction in 1-pixel units (DELTA_GAIN), a warm-up and a clipped gradient
        // (flownet::train_step) one batch is fitted without diverging; over the whole of SPADE-2
        // it has not improved on the initial flow yet (docs/aligned.md, "Where the gap is").
        let he =
            |name: &str, cin: i64, cout: i64, stride: i64| Conv2d::new(name, cin, cout, stride).starting(Start::ScaleWeight(6f64.sqrt()));
        FlowRefine {
            flow0a: he("flow0a", Self::CHANNELS, c, 1),
            flow0b: he("flow0b", c, c, 1),
            flow1a: he("flow1a", c, 2 * c, 2),
            flow1b: he("flow1b", 2 * c, 2 * c, 1),
            flow2a: he("flow2a", 2 * c, 3 * c, 2),
            flow2b: he("flow2b", 3 * c, 3 * c, 1),
            flow3a: he("flow3a", 3 * c, 4 * c, 2),
            flow3b: he("flow3b", 4 * c, 4 * c, 1),
            flow3c: he("flow3c", 4 * c, 4 * c, 1),
            up2: he("flow_up2", 7 * c, 3 * c, 1),
            up1: he("flow_up1", 5 * c, 2 * c, 1),
            up0: he("flow_up0", 3 * c, c, 1),
            out: Conv2d::new("flow_out", c, 2, 1).starting(Start::Zero),
        }
    }

    pub fn forward<O: Ops>(&self, o: &mut O, input: &O::V) -> O::V {
        let x = o.frames(input, false);
        let xk = o.compute(&x);
        let conv_relu = |o: &mut O, c: &Conv2d, v: &O::V| {
            let y = o.conv2d(c, v);
            o.relu(&y)
        };
        let f0 = conv_relu(o, &self.flow0a, &xk);
        let f0 = conv_relu(o, &self.flow0b, &f0);
        let f1 = conv_relu(o, &self.flow1a, &f0);
        let f1 = conv_relu(o, &self.flow1b, &f1);
        let f2 = conv_relu(o, &self.flow2a, &f1);
        let f2 = conv_relu(o, &self.flow2b, &f2);
        let f3 = conv_relu(o, &self.flow3a, &f2);
        let f3 = conv_relu(o, &self.flow3b, &f3);
        let f3 = conv_relu(o, &self.flow3c, &f3);
        let u = o.up2(&f3);
        let s = o.cat(&[&u, &f2]);
        let d2 = conv_relu(o, &self.up2, &s);
        let u = o.up2(&d2);
        let s = o.cat(&[&u, &f1]);
        let d1 = conv_relu(o, &self.up1, &s);
        let u = o.up2(&d1);
        let s = o.cat(&[&u, &f0]);
        let d0 = conv_relu(o, &self.up0, &s);
        let delta = o.conv2d(&self.out, &d0);
        // The correction's unit is one pixel (the input's flow is in units of FLOW_SCALE pixels).
        let delta = o.affine(&delta, Self::DELTA_GAIN, 0.0);
        let delta = o.full(&delta);
        let init = o.channels(&x, Self::FLOW, Self::FLOW + 2);
        let f = o.add(&init, &delta);
        let f = o.affine(&f, spade_core::align::FLOW_SCALE, 0.0);
        o.unframes(&f, false)
    }

    pub fn layers(&self) -> Vec<Layer<'_>> {
        self.convs2d().into_iter().map(Layer::Conv2d).collect()
    }

    pub fn convs2d(&self) -> Vec<&Conv2d> {
        vec![
            &self.flow0a,
            &self.flow0b,
            &self.flow1a,
            &self.flow1b,
            &self.flow2a,
            &self.flow2b,
            &self.flow3a,
            &self.flow3b,
            &self.flow3c,
            &self.up2,
            &self.up1,
            &self.up0,
            &self.out,
        ]
    }

    /// Parameters and multiply-adds per flow at H x W.
    pub fn cost(&self, h: i64, w: i64) -> (i64, i64) {
        let mut c = Counter::default();
        let _ = self.forward(&mut c, &vec![1, Self::CHANNELS, h, w]);
        (c.params, c.macs)
    }
}

/// The third interpreter: shapes in, parameters and multiply-adds counted.
#[derive(Debug, Default)]
pub struct Counter {
    pub params: i64,
    pub macs: i64,
    nt: (i64, i64),
}

type Shape = Vec<i64>;

impl Ops for Counter {
    type V = Shape;
    fn frames(&mut self, x: &Shape, temporal: bool) -> Shape {
        if temporal {
            self.nt = (x[0], x[1]);
            vec![x[0] * x[1], x[2], x[3], x[4]]
        } else {
            self.nt = (x[0], 1);
            x.clone()
        }
    }
    fn unframes(&mut self, x: &Shape, temporal: bool) -> Shape {
        if temporal {
            vec![self.nt.0, self.nt.1, x[1], x[2], x[3]]
        } else {
            x.clone()
        }
    }
    fn compute(&mut self, x: &Shape) -> Shape {
        x.clone()
    }
    fn full(&mut self, x: &Shape) -> Shape {
        x.clone()
    }
    fn conv2d(&mut self, c: &Conv2d, x: &Shape) -> Shape {
        assert_eq!(x[1], c.cin, "{}: input channels", c.name);
        let k = Conv2d::KERNEL;
        let out = |n: i64| (n + 2 * c.dilation - c.dilation * (k - 1) - 1) / c.stride + 1;
        let (h, w) = (out(x[2]), out(x[3]));
        self.params += c.cin * c.cout * k * k + c.cout;
        self.macs += x[0] * c.cin * c.cout * k * k * h * w;
        vec![x[0], c.cout, h, w]
    }
    fn relu(&mut self, x: &Shape) -> Shape {
        x.clone()
    }
    fn sigmoid(&mut self, x: &Shape) -> Shape {
        x.clone()
    }
    fn add(&mut self, a: &Shape, b: &Shape) -> Shape {
        assert_eq!(a, b);
        a.clone()
    }
    fn mul(&mut self, a: &Shape, b: &Shape) -> Shape {
        // Broadcast over channels (the highlight map times the correction).
        a.iter().zip(b).map(|(x, y)| *x.max(y)).collect()
    }
    fn cat(&mut self, xs: &[&Shape]) -> Shape {
        let mut s = xs[0].clone();
        s[1] = xs.iter().map(|x| x[1]).sum();
        s
    }
    fn up2(&mut self, x: &Shape) -> Shape {
        vec![x[0], x[1], 2 * x[2], 2 * x[3]]
    }
    fn time_as_depth(&mut self, x: &Shape) -> Shape {
        vec![self.nt.0, x[1], self.nt.1, x[2], x[3]]
    }
    fn depth_as_time(&mut self, x: &Shape) -> Shape {
        vec![x[0] * x[2], x[1], x[3], x[4]]
    }
    fn conv3d(&mut self, c: &Conv3d, x: &Shape) -> Shape {
        let [cout, cin_g, k, _, _] = c.weight_shape();
        self.params += cout * cin_g * k * k * k + cout;
        self.macs += x.iter().product::<i64>() / x[1] * cout * cin_g * k * k * k;
        x.clone()
    }
    fn cells_as_sequences(&mut self, x: &Shape) -> Shape {
        let (n, t) = self.nt;
        vec![t, n * x[2] * x[3], x[1]]
    }
    fn sequences_as_cells(&mut self, y: &Shape, like: &Shape) -> Shape {
        vec![like[0], y[2], like[2], like[3]]
    }
    fn bilstm(&mut self, l: &BiLstm, seq: &Shape) -> Shape {
        let (i, h) = (l.input, l.hidden);
        self.params += 2 * (4 * h * (i + h) + 8 * h);
        self.macs += 2 * 4 * h * (i + h) * seq[0] * seq[1];
        vec![seq[0], seq[1], 2 * h]
    }
    fn channels(&mut self, x: &Shape, from: i64, to: i64) -> Shape {
        assert!(0 <= from && from < to && to <= x[1], "channels {from}..{to} of {}", x[1]);
        vec![x[0], to - from, x[2], x[3]]
    }
    fn affine(&mut self, x: &Shape, _a: f32, _b: f32) -> Shape {
        x.clone()
    }
    fn softmax_time(&mut self, x: &Shape) -> Shape {
        x.clone()
    }
    fn sum_time(&mut self, x: &Shape) -> Shape {
        vec![self.nt.0, x[1], x[2], x[3]]
    }
    fn blur(&mut self, x: &Shape, channels: i64, sigma: f32) -> Shape {
        assert_eq!(x[1], channels, "blur: input channels");
        // Two passes of the taps per channel and pixel, no parameters.
        self.macs += 2 * gaussian_taps(sigma).len() as i64 * x.iter().product::<i64>();
        x.clone()
    }
    fn div(&mut self, a: &Shape, b: &Shape) -> Shape {
        self.mul(a, b)
    }
    fn agreement(&mut self, x: &Shape, _a: &Agreement) -> Shape {
        // Per pixel, each of the T candidates against the T others: 3 differences, their squares
        // and one weight each (counted as multiply-adds), no parameters.
        let t = self.nt.1;
        self.macs += x[0] * t * 7 * x[2] * x[3];
        vec![x[0], Agreement::CHANNELS, x[2], x[3]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn net(arch: Arch, block: TemporalBlock, context: bool) -> Network {
        Network::new(&ModelConfig {
            arch,
            width: 48,
            hfe_width: 24,
            temporal_block: block,
            context,
            surround: false,
            hfe_context: false,
        })
    }

    #[test]
    fn the_surround_cue_adds_four_gate_inputs_and_two_blur_passes() {
        let plain = net(Arch::Frame, TemporalBlock::Lstm, false);
        let cued = Network::new(&ModelConfig {
            surround: true,
            ..ModelConfig::new(Arch::Frame)
        });
        let plain24 = Network::new(&ModelConfig::new(Arch::Frame));
        let (p0, m0) = plain24.cost(128, 128);
        let (p1, m1) = cued.cost(128, 128);
        let c = 24;
        // gate1_feat and gate1_gate: 4 more input channels of 3x3 taps each; the fill: c -> 1.
        assert_eq!(p1 - p0, 2 * 4 * c * 9 + (c * 9 + 1));
        let taps = gaussian_taps(Surround::SIGMA).len() as i64;
        assert_eq!(taps, 19);
        assert_eq!(m1 - m0, (2 * 4 * c * 9 + c * 9) * 128 * 128 + 2 * taps * 4 * 128 * 128);
        assert_eq!(cued.identity_blocks(), ["fill."]);
        assert_eq!(
            cued.widened_inputs(),
            [("gate1_feat.weight".to_string(), 7), ("gate1_gate.weight".to_string(), 7)]
        );
        assert!(plain.widened_inputs().is_empty());
        let g = gaussian_taps(1.5);
        assert_eq!(g.len(), 11);
        assert!((g.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(g.windows(2).take(5).all(|w| w[0] < w[1]), "rising to the centre: {g:?}");
        assert_eq!(g[4], g[6]);
    }

    #[test]
    fn counted_cost_matches_the_closed_forms() {
        // The shipped models' metadata (models/*.onnx, counted by the old name-matching counter):
        // frame 618583 parameters / 3623878656 MACs, temporal 841303 / 3850371072 per 128x128 frame.
        let (p, m) = net(Arch::Frame, TemporalBlock::Lstm, false).cost(128, 128);
        assert_eq!((p, m), (618_583, 3_623_878_656));
        let (p, m) = net(Arch::Temporal, TemporalBlock::Lstm, false).cost(128, 128);
        assert_eq!((p, m), (841_303, 3_850_371_072));
        // The LSTM by hand: 2 directions x 4 gates x hidden x (input + hidden), per bottleneck cell.
        let (c, h) = (192, 96);
        let (pf, mf) = net(Arch::Frame, TemporalBlock::Lstm, false).cost(128, 128);
        assert_eq!(p - pf, 2 * (4 * h * (c + h) + 8 * h));
        assert_eq!(m - mf, 2 * 4 * h * (c + h) * 32 * 32);
        // temporal-nolstm computes exactly the frame network.
        assert_eq!(
            net(Arch::TemporalNolstm, TemporalBlock::Lstm, false).cost(64, 96),
            net(Arch::Frame, TemporalBlock::Lstm, false).cost(64, 96)
        );
        // The context block: three 192 -> 192 3x3 convolutions at 1/4 resolution.
        let (pc, mc) = net(Arch::Frame, TemporalBlock::Lstm, true).cost(128, 128);
        assert_eq!(pc - pf, 3 * (192 * 192 * 9 + 192));
        assert_eq!(mc - mf, 3 * 192 * 192 * 9 * 32 * 32);
        // conv3d: depthwise 27 taps and pointwise C x C, twice.
        let (p3, m3) = net(Arch::Temporal, TemporalBlock::Conv3d, false).cost(128, 128);
        assert_eq!(p3 - pf, 2 * (c * 27 + c + c * c + c));
        assert_eq!(m3 - mf, 2 * (c * 27 + c * c) * 32 * 32);
    }

    #[test]
    fn the_maps_context_block_is_three_dilated_convolutions_at_half_resolution_and_widens_the_maps_view() {
        let plain = net(Arch::Frame, TemporalBlock::Lstm, false);
        let wide = Network::new(&ModelConfig {
            hfe_context: true,
            ..ModelConfig {
                width: 48,
                hfe_width: 24,
                ..ModelConfig::new(Arch::Frame)
            }
        });
        let (p0, m0) = plain.cost(128, 128);
        let (p1, m1) = wide.cost(128, 128);
        // 48 -> 48 3x3 convolutions on the 64x64 half resolution, three of them.
        assert_eq!(p1 - p0, 3 * (48 * 48 * 9 + 48));
        assert_eq!(m1 - m0, 3 * 48 * 48 * 9 * 64 * 64);
        assert_eq!(wide.hfe.context.iter().map(|c| c.dilation).collect::<Vec<_>>(), [2, 4, 8]);
        assert_eq!(wide.identity_blocks(), ["hctx1.", "hctx2.", "hctx3."]);
        // Its layers come last, so the rest of the network starts as it would without them.
        let names: Vec<String> = wide
            .layers()
            .iter()
            .filter_map(|l| match l {
                Layer::Conv2d(c) => Some(c.name.clone()),
                _ => None,
            })
            .collect();
        assert_eq!(&names[..8], ["hfe1", "hfe2", "hfe3", "hfe4", "hfe5", "hctx1", "hctx2", "hctx3"]);
    }

    #[test]
    fn the_fusion_network_counts_its_lstm_per_candidate_and_half_resolution_cell() {
        let (p, m) = Fusion::new(16, true).cost(6, 64, 64);
        let (p0, m0) = Fusion::new(16, false).cost(6, 64, 64);
        let (i, h) = (32, 16);
        assert_eq!(p - p0, 2 * (4 * h * (i + h) + 8 * h));
        assert_eq!(m - m0, 2 * 4 * h * (i + h) * 6 * 32 * 32);
        // Linear in the number of candidates.
        assert_eq!(Fusion::new(16, false).cost(12, 64, 64).1, 2 * m0);
        // The candidates' agreement: two more input channels of fus1, no other parameters.
        let (pa, _) = Fusion::new(16, false).with_agreement(0.1).cost(6, 64, 64);
        assert_eq!(pa - p0, Agreement::CHANNELS * 16 * 9);
        assert_eq!(Fusion::new(16, false).with_agreement(0.0), Fusion::new(16, false));
    }

    #[test]
    fn every_layer_has_a_unique_name_and_identity_blocks_are_its_own() {
        let n = net(Arch::Temporal, TemporalBlock::Conv3d, true);
        let names: Vec<String> = n
            .layers()
            .iter()
            .map(|l| match l {
                Layer::Conv2d(c) => c.name.clone(),
                Layer::Conv3d(c) => c.name.clone(),
                Layer::Lstm(l) => l.name.clone(),
            })
            .collect();
        let unique: std::collections::HashSet<_> = names.iter().collect();
        assert_eq!(unique.len(), names.len(), "{names:?}");
        assert_eq!(n.identity_blocks(), ["ctx1.", "ctx2.", "ctx3.", "tmix."]);
        assert!(net(Arch::Frame, TemporalBlock::Lstm, false).identity_blocks().is_empty());
        assert_eq!(net(Arch::Temporal, TemporalBlock::Lstm, false).identity_blocks(), ["lstm."]);
    }
}
