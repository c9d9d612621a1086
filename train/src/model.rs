//! The frame model (M2-Net-like) and the temporal model (the same family with a bidirectional
//! LSTM across frames at the bottleneck, or, with `TemporalBlock::Conv3d`, two depthwise-separable
//! 3x3x3 convolutions over time and space there), and `temporal-nolstm`, the temporal network with
//! that block replaced by identity. Widths are configuration; the exporter in `export.rs` mirrors `forward`.
//!
//! Frame network, per frame x (sRGB in [0, 1]):
//! - HFE: a small encoder-decoder to a sigmoid highlight map `h` (supervised by the pair's mask);
//! - coarse encoder-decoder with skips on [x, h], predicting a coarse residual image;
//! - gate generator: two gated convolutions (feature * sigmoid(gate)) over [x, h, coarse], then
//!   a correction `delta`; the output is `x + h * delta`, so where no highlight is detected the
//!   input passes through untouched.

use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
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
}

impl ModelConfig {
    pub fn new(arch: Arch) -> Self {
        ModelConfig {
            arch,
            width: 24,
            hfe_width: 12,
            temporal_block: TemporalBlock::Lstm,
            context: false,
        }
    }
    /// Dilations of the context block's convolutions.
    pub const CONTEXT_DILATIONS: [i64; 3] = [2, 4, 8];
    /// Height and width must be multiples of this (two stride-2 stages).
    pub const STRIDE: i64 = 4;
}

/// A 3x3 convolution with its geometry kept for export.
#[derive(Debug)]
pub struct Conv {
    pub name: String,
    pub conv: nn::Conv2D,
    pub stride: i64,
    /// Dilation (and padding): 1 but in the context block.
    pub dilation: i64,
    pub cin: i64,
    pub cout: i64,
}

impl Conv {
    fn new(vs: &nn::Path, name: &str, cin: i64, cout: i64, stride: i64) -> Conv {
        Conv::dilated(vs, name, cin, cout, stride, 1)
    }

    fn dilated(vs: &nn::Path, name: &str, cin: i64, cout: i64, stride: i64, dilation: i64) -> Conv {
        let cfg = nn::ConvConfig {
            stride,
            padding: dilation,
            dilation,
            ..Default::default()
        };
        Conv {
            name: name.into(),
            conv: nn::conv2d(vs / name, cin, cout, 3, cfg),
            stride,
            dilation,
            cin,
            cout,
        }
    }
    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.conv.forward(x)
    }
}

/// Bidirectional single-layer LSTM, parameters laid out as PyTorch's (gates i, f, g, o).
#[derive(Debug)]
pub struct BiLstm {
    pub input: i64,
    pub hidden: i64,
    /// [w_ih, w_hh, b_ih, b_hh] forward, then reverse.
    pub weights: Vec<Tensor>,
}

impl BiLstm {
    fn new(vs: &nn::Path, input: i64, hidden: i64) -> BiLstm {
        let vs = vs / "lstm";
        let k = 1.0 / (hidden as f64).sqrt();
        let init = nn::Init::Uniform { lo: -k, up: k };
        let mut weights = Vec::new();
        for suffix in ["", "_reverse"] {
            weights.push(vs.var(&format!("weight_ih{suffix}"), &[4 * hidden, input], init));
            weights.push(vs.var(&format!("weight_hh{suffix}"), &[4 * hidden, hidden], init));
            weights.push(vs.var(&format!("bias_ih{suffix}"), &[4 * hidden], init));
            weights.push(vs.var(&format!("bias_hh{suffix}"), &[4 * hidden], init));
        }
        BiLstm { input, hidden, weights }
    }

    /// x: [T, B, input] -> [T, B, 2 * hidden]
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let b = x.size()[1];
        let zeros = Tensor::zeros([2, b, self.hidden], (Kind::Float, x.device()));
        let w: Vec<&Tensor> = self.weights.iter().collect();
        let (out, _, _) = x.lstm(&[&zeros, &zeros], &w, true, 1, 0.0, false, true, false);
        out
    }
}

/// The `conv3d` temporal block over [N, C, T, h, w]: depthwise 3x3x3, pointwise, ReLU, depthwise
/// 3x3x3, pointwise; the last pointwise convolution starts at zero, so the residual block starts
/// as identity (z = e3) and a warm-started model computes its frame checkpoint exactly.
#[derive(Debug)]
pub struct TemporalConv {
    pub channels: i64,
    /// dw1, pw1, dw2, pw2.
    pub convs: [nn::Conv3D; 4],
}

impl TemporalConv {
    fn new(vs: &nn::Path, c: i64) -> TemporalConv {
        let vs = vs / "tmix";
        let dw = nn::ConvConfig {
            padding: 1,
            groups: c,
            ..Default::default()
        };
        let pw = nn::ConvConfig::default();
        let convs = [
            nn::conv3d(&vs / "dw1", c, c, 3, dw),
            nn::conv3d(&vs / "pw1", c, c, 1, pw),
            nn::conv3d(&vs / "dw2", c, c, 3, dw),
            nn::conv3d(&vs / "pw2", c, c, 1, pw),
        ];
        tch::no_grad(|| {
            let _ = convs[3].ws.shallow_clone().zero_();
            if let Some(b) = &convs[3].bs {
                let _ = b.shallow_clone().zero_();
            }
        });
        TemporalConv { channels: c, convs }
    }

    /// x: [N, C, T, h, w] -> the same.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let y = self.convs[1].forward(&self.convs[0].forward(x)).relu();
        // No ReLU after the last (zero-initialised) layer: its gradient at zero would be zero.
        self.convs[3].forward(&self.convs[2].forward(&y))
    }
}

/// The same [N, C, H, W] tensor with channels-last strides (NHWC in memory): oneDNN's faster
/// convolution layout on CPU. Values and shape are unchanged.
pub fn to_channels_last(x: &Tensor) -> Tensor {
    x.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

#[derive(Debug)]
pub struct Remover {
    /// Run the 2-D convolutions channels-last (weights converted by `set_channels_last`, the input
    /// at each forward; what follows keeps the layout).
    pub channels_last: bool,
    /// Compute the 2-D convolutions in bfloat16 (training on CPUs with AMX / AVX512-BF16).
    pub bf16: bool,
    pub config: ModelConfig,
    pub hfe: [Conv; 5],
    pub enc: [Conv; 3],
    /// The context block (empty without `ModelConfig::context`).
    pub ctx: Vec<Conv>,
    pub lstm: Option<BiLstm>,
    pub tmix: Option<TemporalConv>,
    pub dec: [Conv; 3],
    pub gate_feat: [Conv; 2],
    pub gate_gate: [Conv; 2],
    pub out: Conv,
}

pub struct Output {
    pub diffuse: Tensor,
    pub highlight: Tensor,
}

fn up(x: &Tensor) -> Tensor {
    let s = x.size();
    x.upsample_nearest2d([s[2] * 2, s[3] * 2], None, None)
}

impl Remover {
    pub fn new(vs: &nn::Path, config: &ModelConfig) -> Remover {
        let (c, ch) = (config.width, config.hfe_width);
        let hfe = [
            Conv::new(vs, "hfe1", 3, ch, 1),
            Conv::new(vs, "hfe2", ch, 2 * ch, 2),
            Conv::new(vs, "hfe3", 2 * ch, 2 * ch, 1),
            Conv::new(vs, "hfe4", 3 * ch, ch, 1),
            Conv::new(vs, "hfe5", ch, 1, 1),
        ];
        let enc = [
            Conv::new(vs, "enc1", 4, c, 1),
            Conv::new(vs, "enc2", c, 2 * c, 2),
            Conv::new(vs, "enc3", 2 * c, 4 * c, 2),
        ];
        let ctx: Vec<Conv> = if config.context {
            ModelConfig::CONTEXT_DILATIONS
                .iter()
                .enumerate()
                .map(|(i, &d)| Conv::dilated(vs, &format!("ctx{}", i + 1), 4 * c, 4 * c, 1, d))
                .collect()
        } else {
            Vec::new()
        };
        let block = (config.arch == Arch::Temporal).then_some(config.temporal_block);
        let lstm = (block == Some(TemporalBlock::Lstm)).then(|| BiLstm::new(vs, 4 * c, 2 * c));
        let tmix = (block == Some(TemporalBlock::Conv3d)).then(|| TemporalConv::new(vs, 4 * c));
        let dec = [
            Conv::new(vs, "dec2", 6 * c, 2 * c, 1),
            Conv::new(vs, "dec1", 3 * c, c, 1),
            Conv::new(vs, "dec0", c, 3, 1),
        ];
        let gate_feat = [Conv::new(vs, "gate1_feat", 7, c, 1), Conv::new(vs, "gate2_feat", c, c, 1)];
        let gate_gate = [Conv::new(vs, "gate1_gate", 7, c, 1), Conv::new(vs, "gate2_gate", c, c, 1)];
        let out = Conv::new(vs, "out", c, 3, 1);
        // Start near the identity, which is a strong baseline (highlights cover few pixels): the
        // highlight map begins almost off (sigmoid(-3) = 0.05) and the correction small.
        tch::no_grad(|| {
            if let Some(b) = &hfe[4].conv.bs {
                let _ = b.shallow_clone().fill_(-3.0);
            }
            let _ = out.conv.ws.shallow_clone().g_mul_scalar_(0.1);
            for c in &ctx {
                let _ = c.conv.ws.shallow_clone().zero_();
                if let Some(b) = &c.conv.bs {
                    let _ = b.shallow_clone().zero_();
                }
            }
        });
        Remover {
            channels_last: false,
            bf16: false,
            config: config.clone(),
            hfe,
            enc,
            ctx,
            lstm,
            tmix,
            dec,
            gate_feat,
            gate_gate,
            out,
        }
    }

    /// Lay the 2-D convolution weights out channels-last (or back), in place: the variables keep
    /// their names, shapes and values, so optimisers and checkpoints see the same parameters.
    pub fn set_channels_last(&mut self, on: bool) {
        tch::no_grad(|| {
            for c in self.convs() {
                let w = &c.conv.ws;
                let laid = if on { to_channels_last(w) } else { w.contiguous() };
                w.shallow_clone().set_data(&laid);
            }
        });
        self.channels_last = on;
    }

    /// Frame model: x [B, 3, H, W]. Temporal models: x [N, T, 3, H, W].
    pub fn forward(&self, x: &Tensor) -> Output {
        let s = x.size();
        let (n, t, frames) = if self.config.arch.is_temporal() {
            assert_eq!(s.len(), 5, "temporal models take [N, T, 3, H, W]");
            (s[0], s[1], x.reshape([s[0] * s[1], s[2], s[3], s[4]]))
        } else {
            assert_eq!(s.len(), 4, "the frame model takes [N, 3, H, W]");
            (s[0], 1, x.shallow_clone())
        };
        let frames = if self.channels_last { to_channels_last(&frames) } else { frames };
        let o = self.forward_frames(&frames, n, t);
        if self.config.arch.is_temporal() {
            let (h, w) = (s[3], s[4]);
            Output {
                diffuse: o.diffuse.reshape([n, t, 3, h, w]),
                highlight: o.highlight.reshape([n, t, 1, h, w]),
            }
        } else {
            o
        }
    }

    fn forward_frames(&self, x: &Tensor, n: i64, t: i64) -> Output {
        // In bf16 mode the convolutions and what lies between them run in bfloat16 (weights cast
        // at each use; the f32 variables stay the masters); the temporal block, the output and the
        // highlight map the losses see are f32.
        let xk = if self.bf16 { x.to_kind(Kind::BFloat16) } else { x.shallow_clone() };
        let h1 = self.conv(&self.hfe[0], &xk).relu();
        let h2 = self.conv(&self.hfe[1], &h1).relu();
        let h3 = self.conv(&self.hfe[2], &h2).relu();
        let h4 = self.conv(&self.hfe[3], &Tensor::cat(&[up(&h3), h1], 1)).relu();
        let hmap = self.conv(&self.hfe[4], &h4).sigmoid();
        let e1 = self.conv(&self.enc[0], &Tensor::cat(&[&xk, &hmap], 1)).relu();
        let e2 = self.conv(&self.enc[1], &e1).relu();
        let mut e3 = self.conv(&self.enc[2], &e2).relu();
        for c in &self.ctx {
            e3 = &e3 + self.conv(c, &e3.relu());
        }
        let k = e3.kind();
        let z = match (&self.lstm, &self.tmix) {
            (Some(lstm), _) => {
                // Per-location BiLSTM: every bottleneck position is a sequence over T.
                let e3 = e3.to_kind(Kind::Float);
                let s = e3.size();
                let (c, hh, ww) = (s[1], s[2], s[3]);
                let seq = e3.reshape([n, t, c, hh * ww]).permute([1, 0, 3, 2]).reshape([t, n * hh * ww, c]);
                let y = lstm.forward(&seq); // [T, N*h*w, 2*hidden] with 2*hidden == c
                let y = y.reshape([t, n, hh * ww, c]).permute([1, 0, 3, 2]).reshape([n * t, c, hh, ww]);
                (&e3 + y).to_kind(k)
            }
            (None, Some(tm)) => {
                let e3 = e3.to_kind(Kind::Float);
                let s = e3.size();
                let (c, hh, ww) = (s[1], s[2], s[3]);
                let v = e3.reshape([n, t, c, hh, ww]).permute([0, 2, 1, 3, 4]);
                let y = tm.forward(&v).permute([0, 2, 1, 3, 4]).reshape([n * t, c, hh, ww]);
                (&e3 + y).to_kind(k)
            }
            (None, None) => e3,
        };
        let d2 = self.conv(&self.dec[0], &Tensor::cat(&[up(&z), e2], 1)).relu();
        let d1 = self.conv(&self.dec[1], &Tensor::cat(&[up(&d2), e1], 1)).relu();
        let coarse = &xk + self.conv(&self.dec[2], &d1);
        let g_in = Tensor::cat(&[&xk, &hmap, &coarse], 1);
        let g1 = self.conv(&self.gate_feat[0], &g_in).relu() * self.conv(&self.gate_gate[0], &g_in).sigmoid();
        let g2 = self.conv(&self.gate_feat[1], &g1).relu() * self.conv(&self.gate_gate[1], &g1).sigmoid();
        let delta = self.conv(&self.out, &g2).to_kind(Kind::Float);
        let hmap = hmap.to_kind(Kind::Float);
        Output {
            diffuse: x + &hmap * delta,
            highlight: hmap,
        }
    }

    /// One of the 2-D convolutions, in f32 or (bf16 mode) in bfloat16.
    fn conv(&self, c: &Conv, x: &Tensor) -> Tensor {
        if !self.bf16 {
            return c.forward(x);
        }
        let k = Kind::BFloat16;
        let b = c.conv.bs.as_ref().map(|b| b.to_kind(k));
        x.to_kind(k).conv2d(
            &c.conv.ws.to_kind(k),
            b.as_ref(),
            [c.stride, c.stride],
            [c.dilation, c.dilation],
            [c.dilation, c.dilation],
            1,
        )
    }

    pub fn convs(&self) -> Vec<&Conv> {
        let mut v: Vec<&Conv> = self
            .hfe
            .iter()
            .chain(&self.enc)
            .chain(&self.ctx)
            .chain(&self.dec)
            .chain(&self.gate_feat)
            .chain(&self.gate_gate)
            .collect();
        v.push(&self.out);
        v
    }

    /// Parameters and multiply-adds per frame at H x W.
    pub fn cost(&self, h: i64, w: i64) -> (i64, i64) {
        let mut params = 0;
        let mut macs = 0;
        for c in self.convs() {
            params += c.cin * c.cout * 9 + c.cout;
            // Output resolution of each conv: the stride-2 convs are the 2nd of hfe and enc.
            let scale = match c.name.as_str() {
                "hfe2" | "hfe3" | "enc2" | "dec2" => 2,
                "enc3" => 4,
                n if n.starts_with("ctx") => 4,
                _ => 1,
            };
            macs += c.cin * c.cout * 9 * (h / scale) * (w / scale);
        }
        if let Some(l) = &self.lstm {
            params += 2 * (4 * l.hidden * (l.input + l.hidden) + 8 * l.hidden);
            macs += 2 * 4 * l.hidden * (l.input + l.hidden) * (h / 4) * (w / 4);
        }
        if let Some(tm) = &self.tmix {
            // Per layer: depthwise 27 taps per channel, pointwise C x C, plus biases.
            let c = tm.channels;
            params += 2 * (c * 27 + c + c * c + c);
            macs += 2 * (c * 27 + c * c) * (h / 4) * (w / 4);
        }
        (params, macs)
    }
}
