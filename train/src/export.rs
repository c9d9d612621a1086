//! The trained graph as ONNX (opset 17): `net::Network::forward` interpreted by [`OnnxWriter`],
//! the parameters taken from the model by name. Inputs and outputs (the model contract): frame
//! model `specular` [N,3,H,W] -> `diffuse` [N,3,H,W], `highlight` [N,1,H,W]; temporal models
//! [N,T,3,H,W] -> [N,T,3,H,W] and [N,T,1,H,W]. [`import`] reads such a file back into a model.

use crate::model::{Arch, ModelConfig, Remover, TemporalBlock};
use crate::net::{BiLstm, Block, Conv2d, Conv3d, Ops};
use spade_onnx::{Dim, Graph, attr_int, attr_ints, attr_string};
use std::collections::HashMap;
use tch::Tensor;

fn data(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.detach().to_kind(tch::Kind::Float).contiguous().flatten(0, -1)).expect("f32 tensor")
}

/// PyTorch gate order (i, f, g, o) to ONNX (i, o, f, c), for a [4H, ...] tensor.
fn reorder_gates(t: &Tensor) -> Tensor {
    let ch = t.chunk(4, 0);
    Tensor::cat(&[&ch[0], &ch[3], &ch[1], &ch[2]], 0)
}

/// ONNX gate order (i, o, f, c) back to PyTorch's (i, f, g, o).
fn unorder_gates(t: &Tensor) -> Tensor {
    let ch = t.chunk(4, 0);
    Tensor::cat(&[&ch[0], &ch[2], &ch[3], &ch[1]], 0)
}

#[derive(Clone, Debug, PartialEq)]
pub struct Metadata {
    pub training_data: String,
    pub epochs: usize,
    pub window: i64,
    pub commit: String,
    /// The frame side spade-infer's working resolution aims at (metadata `training_resolution`;
    /// None: read from `training_data`'s `rN`). For a model trained on a mix of sizes.
    pub training_resolution: Option<usize>,
}

/// The ONNX interpreter of `Network::forward`: each operation appends nodes to a graph; values
/// are the names of ONNX values; parameters become initializers under their checkpoint names.
pub struct OnnxWriter<'a> {
    pub g: Graph,
    vars: &'a HashMap<String, Tensor>,
    /// The input's [N, T] (temporal models), as an int64 vector value.
    nt: Option<String>,
    /// Float constants written so far (their initializer names).
    consts: usize,
}

impl OnnxWriter<'_> {
    fn var(&self, name: &str) -> &Tensor {
        self.vars.get(name).unwrap_or_else(|| panic!("the network has no parameter {name}"))
    }
    fn nt(&self) -> String {
        self.nt.clone().expect("a temporal operation in a frame model")
    }
    /// Elements `idx` of `x`'s shape.
    fn dims(&mut self, x: &str, idx: &[i64]) -> String {
        let s = self.g.shape(x);
        self.g.gather(&s, idx)
    }
    /// `x`'s indices [from, to) along `axis`.
    fn slice(&mut self, x: &str, from: i64, to: i64, axis: i64) -> String {
        let starts = self.g.constant_i64(&[from]);
        let ends = self.g.constant_i64(&[to]);
        let axes = self.g.constant_i64(&[axis]);
        self.g.node("Slice", &[x, &starts, &ends, &axes], vec![])
    }
}

impl Ops for OnnxWriter<'_> {
    type V = String;
    fn frames(&mut self, input: &String, temporal: bool) -> String {
        if !temporal {
            return input.clone();
        }
        let s = self.g.shape(input);
        let nt = self.g.gather(&s, &[0, 1]);
        let hw = self.g.gather(&s, &[2, 3, 4]);
        let minus1 = self.g.constant_i64(&[-1]);
        let shp = self.g.concat(&[&minus1, &hw], 0);
        self.nt = Some(nt);
        self.g.reshape(input, &shp)
    }
    fn unframes(&mut self, x: &String, temporal: bool) -> String {
        if !temporal {
            return x.clone();
        }
        let nt = self.nt();
        let chw = self.dims(x, &[1, 2, 3]);
        let shp = self.g.concat(&[&nt, &chw], 0);
        self.g.reshape(x, &shp)
    }
    fn compute(&mut self, x: &String) -> String {
        x.clone()
    }
    fn full(&mut self, x: &String) -> String {
        x.clone()
    }
    fn conv2d(&mut self, c: &Conv2d, x: &String) -> String {
        let w = data(self.var(&c.weight_name()));
        let b = data(self.var(&c.bias_name()));
        let w = self.g.init(&c.weight_name(), &c.weight_shape(), &w);
        let b = self.g.init(&c.bias_name(), &[c.cout], &b);
        self.g.conv_dilated(x, &w, &b, Conv2d::KERNEL, c.stride, c.dilation)
    }
    fn relu(&mut self, x: &String) -> String {
        self.g.unary("Relu", x)
    }
    fn sigmoid(&mut self, x: &String) -> String {
        self.g.unary("Sigmoid", x)
    }
    fn add(&mut self, a: &String, b: &String) -> String {
        self.g.binary("Add", a, b)
    }
    fn mul(&mut self, a: &String, b: &String) -> String {
        self.g.binary("Mul", a, b)
    }
    fn cat(&mut self, xs: &[&String]) -> String {
        let xs: Vec<&str> = xs.iter().map(|s| s.as_str()).collect();
        self.g.concat(&xs, 1)
    }
    fn up2(&mut self, x: &String) -> String {
        self.g.upsample2x(x)
    }
    fn time_as_depth(&mut self, x: &String) -> String {
        let nt = self.nt();
        let chw = self.dims(x, &[1, 2, 3]);
        let shp = self.g.concat(&[&nt, &chw], 0);
        let a = self.g.reshape(x, &shp);
        self.g.transpose(&a, &[0, 2, 1, 3, 4])
    }
    fn depth_as_time(&mut self, x: &String) -> String {
        let y = self.g.transpose(x, &[0, 2, 1, 3, 4]);
        let chw = self.dims(&y, &[2, 3, 4]);
        let m1 = self.g.constant_i64(&[-1]);
        let shp = self.g.concat(&[&m1, &chw], 0);
        self.g.reshape(&y, &shp)
    }
    fn conv3d(&mut self, c: &Conv3d, x: &String) -> String {
        let w = data(self.var(&c.weight_name()));
        let b = data(self.var(&c.bias_name()));
        let w = self.g.init(&c.weight_name(), &c.weight_shape(), &w);
        let b = self.g.init(&c.bias_name(), &[c.channels], &b);
        let (k, p) = (c.kernel(), c.padding());
        self.g.node(
            "Conv",
            &[x, &w, &b],
            vec![
                attr_ints("kernel_shape", &[k, k, k]),
                attr_ints("strides", &[1, 1, 1]),
                attr_ints("pads", &[p, p, p, p, p, p]),
                attr_int("group", c.groups()),
            ],
        )
    }
    fn cells_as_sequences(&mut self, x: &String) -> String {
        // [N*T, C, h, w] -> [N, T, C, h*w] -> [T, N, h*w, C] -> [T, N*h*w, C]
        let nt = self.nt();
        let c = self.dims(x, &[1]);
        let hh = self.dims(x, &[2]);
        let ww = self.dims(x, &[3]);
        let hw = self.g.binary("Mul", &hh, &ww);
        let s1 = self.g.concat(&[&nt, &c, &hw], 0);
        let a = self.g.reshape(x, &s1);
        let a = self.g.transpose(&a, &[1, 0, 3, 2]);
        let t = self.g.gather(&nt, &[1]);
        let m1 = self.g.constant_i64(&[-1]);
        let s2 = self.g.concat(&[&t, &m1, &c], 0);
        self.g.reshape(&a, &s2)
    }
    fn sequences_as_cells(&mut self, y: &String, like: &String) -> String {
        // [T, N*h*w, C] -> [T, N, h*w, C] -> [N, T, C, h*w] -> [N*T, C, h, w]
        let nt = self.nt();
        let t = self.g.gather(&nt, &[1]);
        let n = self.g.gather(&nt, &[0]);
        let hh = self.dims(like, &[2]);
        let ww = self.dims(like, &[3]);
        let hw = self.g.binary("Mul", &hh, &ww);
        let m1 = self.g.constant_i64(&[-1]);
        let s3 = self.g.concat(&[&t, &n, &hw, &m1], 0);
        let a = self.g.reshape(y, &s3);
        let a = self.g.transpose(&a, &[1, 0, 3, 2]);
        let chw = self.dims(like, &[1, 2, 3]);
        let s4 = self.g.concat(&[&m1, &chw], 0);
        self.g.reshape(&a, &s4)
    }
    fn bilstm(&mut self, l: &BiLstm, seq: &String) -> String {
        let hid = l.hidden;
        let names = l.params();
        let (mut ws, mut rs, mut bs) = (Vec::new(), Vec::new(), Vec::new());
        for d in 0..2 {
            let p = |i: usize| self.var(&names[4 * d + i].0);
            ws.push(reorder_gates(p(0)));
            rs.push(reorder_gates(p(1)));
            bs.push(Tensor::cat(&[reorder_gates(p(2)), reorder_gates(p(3))], 0));
        }
        let w = self
            .g
            .init(&format!("{}.W", l.name), &[2, 4 * hid, l.input], &data(&Tensor::stack(&ws, 0)));
        let r = self
            .g
            .init(&format!("{}.R", l.name), &[2, 4 * hid, hid], &data(&Tensor::stack(&rs, 0)));
        let b = self.g.init(&format!("{}.B", l.name), &[2, 8 * hid], &data(&Tensor::stack(&bs, 0)));
        let outs = self.g.node_n(
            "LSTM",
            &[seq, &w, &r, &b],
            1,
            vec![attr_string("direction", "bidirectional"), attr_int("hidden_size", hid)],
        );
        // Y: [T, 2, B, hid] -> [T, B, 2, hid] -> [T, B, 2 * hid]
        let y = self.g.transpose(&outs[0], &[0, 2, 1, 3]);
        let shp = self.g.constant_i64(&[0, 0, -1]);
        self.g.reshape(&y, &shp)
    }
    fn channels(&mut self, x: &String, from: i64, to: i64) -> String {
        self.slice(x, from, to, 1)
    }
    fn affine(&mut self, x: &String, a: f32, b: f32) -> String {
        self.consts += 1;
        let ka = self.g.init(&format!("affine{}.a", self.consts), &[1], &[a]);
        let kb = self.g.init(&format!("affine{}.b", self.consts), &[1], &[b]);
        let y = self.g.binary("Mul", x, &ka);
        self.g.binary("Add", &y, &kb)
    }
    fn softmax_time(&mut self, x: &String) -> String {
        let nt = self.nt();
        let chw = self.dims(x, &[1, 2, 3]);
        let shp = self.g.concat(&[&nt, &chw], 0);
        let a = self.g.reshape(x, &shp);
        let sm = self.g.node("Softmax", &[&a], vec![attr_int("axis", 1)]);
        let m1 = self.g.constant_i64(&[-1]);
        let back = self.g.concat(&[&m1, &chw], 0);
        self.g.reshape(&sm, &back)
    }
    fn sum_time(&mut self, x: &String) -> String {
        let nt = self.nt();
        let chw = self.dims(x, &[1, 2, 3]);
        let shp = self.g.concat(&[&nt, &chw], 0);
        let a = self.g.reshape(x, &shp);
        let axes = self.g.constant_i64(&[1]);
        self.g.node("ReduceSum", &[&a, &axes], vec![attr_int("keepdims", 0)])
    }
    fn blur(&mut self, x: &String, c: i64, sigma: f32) -> String {
        // One Conv per direction, its taps an initializer: the vertical pass grouped (one kx1
        // kernel per channel), the horizontal one a dense c -> c Conv whose kernels are the taps
        // on the diagonal and zeros elsewhere (the same sums). OpenVINO 2026.4.1's CPU plugin
        // never finishes compiling a grouped 1xk Conv with k >= 15 in bf16 on a CPU with
        // avx512_bf16 and no AMX (measured: k <= 13 and kx1 compile in 0.1 s; the dense form too);
        // at c = 4 the dense pass costs 4 times a pass that is a few hundred MACs a pixel.
        let taps = crate::net::gaussian_taps(sigma);
        let (k, r) = (taps.len() as i64, taps.len() as i64 / 2);
        let rows: Vec<f32> = (0..c).flat_map(|_| taps.iter().copied()).collect();
        let mut diagonal = vec![0f32; (c * c * k) as usize];
        for ch in 0..c as usize {
            let at = (ch * c as usize + ch) * k as usize;
            diagonal[at..at + k as usize].copy_from_slice(&taps);
        }
        self.consts += 1;
        let gx = self.g.init(&format!("blur{}.x", self.consts), &[c, c, 1, k], &diagonal);
        let gy = self.g.init(&format!("blur{}.y", self.consts), &[c, 1, k, 1], &rows);
        let conv = |g: &mut Graph, x: &str, w: &str, kernel: [i64; 2], pads: [i64; 4], group: i64| {
            g.node(
                "Conv",
                &[x, w],
                vec![
                    attr_ints("kernel_shape", &kernel),
                    attr_ints("pads", &pads),
                    attr_int("group", group),
                ],
            )
        };
        let y = conv(&mut self.g, x, &gx, [1, k], [0, r, 0, r], 1);
        conv(&mut self.g, &y, &gy, [k, 1], [r, 0, r, 0], c)
    }
    fn div(&mut self, a: &String, b: &String) -> String {
        self.g.binary("Div", a, b)
    }
    fn agreement(&mut self, x: &String, a: &crate::net::Agreement) -> String {
        use crate::net::Agreement;
        // [N*T, 9, H, W] -> [N, T, 9, H, W]; the pairs as a broadcast [N, T, T, ., H, W].
        let nt = self.nt();
        let chw = self.dims(x, &[1, 2, 3]);
        let shp = self.g.concat(&[&nt, &chw], 0);
        let x5 = self.g.reshape(x, &shp);
        let rgb = self.slice(&x5, 0, 3, 2);
        let hl = self.slice(&x5, 3, 4, 2);
        let valid = self.slice(&x5, 4, 5, 2);
        self.consts += 1;
        let k = self.consts;
        let one = self.g.init(&format!("agree{k}.one"), &[1], &[1.0]);
        let scale = self.g.init(&format!("agree{k}.scale"), &[1], &[-1.0 / (a.sigma * a.sigma)]);
        let eps = self.g.init(&format!("agree{k}.eps"), &[1], &[Agreement::EPS]);
        let per = self.g.init(&format!("agree{k}.count"), &[1], &[1.0 / Agreement::COUNT]);
        let clear = self.g.binary("Sub", &one, &hl);
        let w = self.g.binary("Mul", &valid, &clear);
        let w = self.g.unary("Relu", &w);
        let (ax1, ax2, ax3) = (self.g.constant_i64(&[1]), self.g.constant_i64(&[2]), self.g.constant_i64(&[3]));
        let rk = self.g.node("Unsqueeze", &[&rgb, &ax2], vec![]);
        let rj = self.g.node("Unsqueeze", &[&rgb, &ax1], vec![]);
        let d = self.g.binary("Sub", &rk, &rj);
        let d2 = self.g.binary("Mul", &d, &d);
        let d2 = self.g.node("ReduceSum", &[&d2, &ax3], vec![attr_int("keepdims", 1)]);
        let e = self.g.binary("Mul", &d2, &scale);
        let gk = self.g.unary("Exp", &e);
        let wj = self.g.node("Unsqueeze", &[&w, &ax1], vec![]);
        let gw = self.g.binary("Mul", &gk, &wj);
        let num = self.g.node("ReduceSum", &[&gw, &ax2], vec![attr_int("keepdims", 0)]);
        let num = self.g.binary("Sub", &num, &w);
        let num = self.g.unary("Relu", &num);
        let all = self.g.node("ReduceSum", &[&w, &ax1], vec![attr_int("keepdims", 1)]);
        let den = self.g.binary("Sub", &all, &w);
        let den = self.g.unary("Relu", &den);
        let den = self.g.binary("Add", &den, &eps);
        let support = self.g.binary("Div", &num, &den);
        let count = self.g.binary("Mul", &num, &per);
        let out = self.g.concat(&[&support, &count], 2);
        let hw = self.dims(x, &[2, 3]);
        let m1 = self.g.constant_i64(&[-1]);
        let two = self.g.constant_i64(&[Agreement::CHANNELS]);
        let back = self.g.concat(&[&m1, &two, &hw], 0);
        self.g.reshape(&out, &back)
    }
}

pub fn export(model: &Remover, meta: &Metadata) -> Vec<u8> {
    let cfg: &ModelConfig = &model.config;
    let temporal = model.net.time.is_window();
    let mut w = OnnxWriter {
        g: Graph::new(&format!("spade_{}", cfg.arch.name())),
        vars: &model.vars,
        nt: None,
        consts: 0,
    };
    let dims = |c: i64| -> Vec<Dim> {
        if temporal {
            vec![Dim::Param("N"), Dim::Param("T"), Dim::Fixed(c), Dim::Param("H"), Dim::Param("W")]
        } else {
            vec![Dim::Param("N"), Dim::Fixed(c), Dim::Param("H"), Dim::Param("W")]
        }
    };
    let input = w.g.input("specular", &dims(3));
    let out = model.net.forward(&mut w, &input);
    w.g.output(&out.diffuse, "diffuse", &dims(3));
    w.g.output(&out.highlight, "highlight", &dims(1));
    let (params, macs) = model.cost(128, 128);
    let block = model.net.time.block();
    let md = vec![
        ("architecture".to_string(), cfg.arch.name().to_string()),
        ("stride".into(), ModelConfig::STRIDE.to_string()),
        ("window".into(), if temporal { meta.window.to_string() } else { "1".into() }),
        ("training_data".into(), meta.training_data.clone()),
        ("training_epochs".into(), meta.epochs.to_string()),
        ("commit".into(), meta.commit.clone()),
        ("width".into(), cfg.width.to_string()),
        ("hfe_width".into(), cfg.hfe_width.to_string()),
        ("parameters".into(), params.to_string()),
        ("macs_per_frame_128".into(), macs.to_string()),
        ("lstm".into(), matches!(block, Some(Block::Lstm(_))).to_string()),
        ("context_block".into(), (!model.net.enc.context.is_empty()).to_string()),
        ("temporal_block".into(), block.map_or("none", Block::name).into()),
    ];
    let md: Vec<(String, String)> = md
        .into_iter()
        .chain(meta.training_resolution.map(|r| ("training_resolution".to_string(), r.to_string())))
        // Only where it is on: files from before the cue read back, and export again, unchanged.
        .chain(model.net.surround.is_some().then(|| ("surround".to_string(), "true".to_string())))
        .chain((!model.net.hfe.context.is_empty()).then(|| ("hfe_context".to_string(), "true".to_string())))
        .collect();
    w.g.to_bytes(&md)
}

/// The aligned model's fusion stage as ONNX: input `candidates` [N, K, 9, H, W] (see
/// `net::Fusion`), outputs `diffuse` [N, 3, H, W] and `weights` [N, K, 1, H, W]. `flow` says
/// which flow aligned its training candidates (`estimated`, `exact`).
/// `recipe`: how the run's candidates were built.
/// How a fusion run's candidates were built (`FuseConfig`'s flow, `highlight_waiver`,
/// `unchecked` and `waive_under_glare`): metadata that spade-infer builds them by again.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CandidateRecipe<'a> {
    pub flow: &'a str,
    pub highlight_waiver: f32,
    pub unchecked: f32,
    pub waive_under_glare: bool,
    /// Under the centre's glare the masked lower median of the valid neighbours replaces the
    /// stage's output at inference, with these checks (`spade_core::align::glare_median`;
    /// metadata `glare_fill`, `glare_spread`, `glare_cover`, `glare_edge`).
    pub glare_median: Option<spade_core::align::GlareRule>,
    /// The run's candidates hold the masked lower median (`FuseConfig::median_candidate`;
    /// metadata `glare_candidate` = `median`).
    pub median_candidate: bool,
    /// At inference the output is let differ from the frame model's estimate only where that
    /// changed the input or the input is saturated (`spade_core::align::Gate`; metadata
    /// `gate_radius`, `gate_change`; None: no gate).
    pub gate: Option<spade_core::align::Gate>,
    /// With `waive_under_glare` on `tvl1-plane`: waive only in the glare regions whose ring the
    /// composed plane explains within this many pixels (`spade_core::motion::explained_blind`;
    /// metadata `waive_fit`; None: every saturated pixel).
    pub waive_fit: Option<f32>,
    /// The flow the stage was trained on, where it is not `flow` (a stage trained on the exact
    /// flow exported to run on an estimated one; metadata `trained_on_flow`).
    pub trained_on: Option<&'a str>,
    /// The run's candidates hold each neighbour aligned a second way under the centre's glare
    /// (`FuseConfig::alternatives`: `tvl1-plane`'s plain chain; metadata `alternatives` =
    /// `chain`; absent: none).
    pub alternatives: bool,
    /// Each neighbour checked against the centre's unsaturated texture around every pixel and
    /// made invalid where it does not match (`spade_core::align::TextureCheck`; metadata
    /// `check_radius`, `check_limit`; None: no check): as the run was trained
    /// (`FuseConfig::check_limit`) or set at export.
    pub texture_check: Option<spade_core::align::TextureCheck>,
    /// The rules under the centre's glare take only its white pixels as glare (every channel
    /// saturated; `FuseConfig::white_glare`, or set at export; metadata `glare_mask` = `white`;
    /// absent: `any` channel).
    pub white_glare: bool,
    /// `tvl1-plane`: every neighbour invalid in the centre's glare regions whose ring the
    /// composed plane does not explain within this many pixels (metadata `plane_check`; set at
    /// export, a rule after the trained stage; None: no such check).
    pub plane_check: Option<f32>,
    /// `tvl1-plane`: the composed plane under the centre's glare refined photometrically
    /// (`FuseConfig::plane_refine`; metadata `plane_refine` = `photometric`; absent: none).
    pub plane_refine: bool,
    /// `tvl1-plane`: a neighbour invalid in each of the centre's enclosed glare regions whose own
    /// motion to it is more than this share of the frame's short side off the plane
    /// (`spade_core::motion::off_plane_regions`; metadata `region_check`; set at export, a rule
    /// after the trained stage; None: no such check).
    pub region_check: Option<f32>,
}

impl<'a> CandidateRecipe<'a> {
    /// The recipe with the forward-backward test kept under the centre's glare.
    pub fn new(flow: &'a str, highlight_waiver: f32, unchecked: f32) -> Self {
        CandidateRecipe {
            flow,
            highlight_waiver,
            unchecked,
            waive_under_glare: false,
            glare_median: None,
            median_candidate: false,
            gate: None,
            waive_fit: None,
            trained_on: None,
            alternatives: false,
            texture_check: None,
            white_glare: false,
            plane_check: None,
            plane_refine: false,
            region_check: None,
        }
    }
    /// A run's recipe.
    pub fn of(cfg: &'a crate::fuse::FuseConfig) -> Self {
        CandidateRecipe {
            flow: cfg.flow.name(),
            highlight_waiver: cfg.highlight_waiver,
            unchecked: cfg.unchecked,
            waive_under_glare: cfg.waive_under_glare,
            glare_median: None,
            median_candidate: cfg.median_candidate,
            gate: cfg.training_gate(),
            waive_fit: None,
            trained_on: None,
            alternatives: cfg.alternatives,
            texture_check: cfg.texture_check(),
            white_glare: cfg.white_glare,
            plane_check: None,
            plane_refine: cfg.plane_refine,
            region_check: None,
        }
    }
}

pub fn export_fusion(model: &crate::model::FusionModel, meta: &Metadata, recipe: &CandidateRecipe) -> Vec<u8> {
    let mut w = OnnxWriter {
        g: Graph::new(&format!("spade_{}", model.config.arch_name())),
        vars: &model.vars,
        nt: None,
        consts: 0,
    };
    let input = w.g.input(
        "candidates",
        &[
            Dim::Param("N"),
            Dim::Param("K"),
            Dim::Fixed(crate::net::Fusion::CHANNELS),
            Dim::Param("H"),
            Dim::Param("W"),
        ],
    );
    let out = model.net.forward(&mut w, &input);
    w.g.output(
        &out.diffuse,
        "diffuse",
        &[Dim::Param("N"), Dim::Fixed(3), Dim::Param("H"), Dim::Param("W")],
    );
    w.g.output(
        &out.weights,
        "weights",
        &[Dim::Param("N"), Dim::Param("K"), Dim::Fixed(1), Dim::Param("H"), Dim::Param("W")],
    );
    let (params, macs) = model.net.cost(meta.window + 1, 128, 128);
    let md = vec![
        ("architecture".to_string(), model.config.arch_name().to_string()),
        ("stage".into(), "fusion".into()),
        ("stride".into(), "2".into()),
        ("window".into(), meta.window.to_string()),
        ("flow".into(), recipe.flow.to_string()),
        ("training_data".into(), meta.training_data.clone()),
        ("training_epochs".into(), meta.epochs.to_string()),
        ("commit".into(), meta.commit.clone()),
        ("width".into(), model.config.width.to_string()),
        ("parameters".into(), params.to_string()),
        ("macs_per_frame_128".into(), macs.to_string()),
        ("lstm".into(), model.config.lstm.to_string()),
        ("median_prior".into(), model.config.median_prior.to_string()),
        ("agreement".into(), model.config.agreement.to_string()),
        ("highlight_waiver".into(), recipe.highlight_waiver.to_string()),
        ("unchecked".into(), recipe.unchecked.to_string()),
        ("waive_under_glare".into(), recipe.waive_under_glare.to_string()),
        (
            "glare_fill".into(),
            if recipe.glare_median.is_some() { "median" } else { "none" }.to_string(),
        ),
        (
            "glare_candidate".into(),
            if recipe.median_candidate { "median" } else { "none" }.to_string(),
        ),
    ];
    let mut md = md;
    if let Some(r) = &recipe.glare_median {
        md.push(("glare_spread".into(), r.spread.to_string()));
        md.push(("glare_cover".into(), r.cover.to_string()));
        md.push(("glare_edge".into(), r.edge.to_string()));
    }
    if let Some(g) = &recipe.gate {
        md.push(("gate_radius".into(), g.radius.to_string()));
        md.push(("gate_change".into(), g.change.to_string()));
        if g.depth > 1 {
            md.push(("gate_depth".into(), g.depth.to_string()));
        }
        if g.enclosed {
            md.push(("gate_enclosed".into(), "true".into()));
        }
    }
    if let Some(tol) = recipe.waive_fit {
        md.push(("waive_fit".into(), tol.to_string()));
    }
    if let Some(f) = recipe.trained_on {
        md.push(("trained_on_flow".into(), f.to_string()));
    }
    if recipe.alternatives {
        md.push(("alternatives".into(), "chain".into()));
    }
    if let Some(c) = &recipe.texture_check {
        md.push(("check_radius".into(), c.radius.to_string()));
        md.push(("check_limit".into(), c.limit.to_string()));
    }
    if recipe.white_glare {
        md.push(("glare_mask".into(), "white".into()));
    }
    if let Some(tol) = recipe.plane_check {
        md.push(("plane_check".into(), tol.to_string()));
    }
    if recipe.plane_refine {
        md.push(("plane_refine".into(), "photometric".into()));
    }
    if let Some(share) = recipe.region_check {
        md.push(("region_check".into(), share.to_string()));
    }
    w.g.to_bytes(&md)
}

/// The learned flow refinement as ONNX: input `pair` [N, C, H, W]
/// (`spade_core::align::refine_input`), output `flow` [N, 2, H, W] in pixels.
pub fn export_flow(model: &crate::model::FlowModel, meta: &Metadata, max_offset: usize) -> Vec<u8> {
    let mut w = OnnxWriter {
        g: Graph::new("spade_flow_refine"),
        vars: &model.vars,
        nt: None,
        consts: 0,
    };
    let input = w.g.input(
        "pair",
        &[
            Dim::Param("N"),
            Dim::Fixed(crate::net::FlowRefine::CHANNELS),
            Dim::Param("H"),
            Dim::Param("W"),
        ],
    );
    let out = model.net.forward(&mut w, &input);
    w.g.output(&out, "flow", &[Dim::Param("N"), Dim::Fixed(2), Dim::Param("H"), Dim::Param("W")]);
    let (params, macs) = model.net.cost(256, 256);
    let md = vec![
        ("architecture".to_string(), "flow-refine".to_string()),
        ("stage".into(), "flow".into()),
        ("stride".into(), crate::net::FlowRefine::STRIDE.to_string()),
        ("flow_scale".into(), spade_core::align::FLOW_SCALE.to_string()),
        (
            "initial_flow".into(),
            "spade_core::align::initial_flow (pyramidal Lucas-Kanade on the input's luma)".into(),
        ),
        ("max_offset".into(), max_offset.to_string()),
        ("training_data".into(), meta.training_data.clone()),
        ("training_epochs".into(), meta.epochs.to_string()),
        ("commit".into(), meta.commit.clone()),
        ("width".into(), model.width.to_string()),
        ("parameters".into(), params.to_string()),
        ("macs_per_flow_256".into(), macs.to_string()),
    ];
    w.g.to_bytes(&md)
}

/// What [`import`] refuses.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error(transparent)]
    Read(#[from] spade_onnx::ReadError),
    #[error("metadata `{key}` is {value:?}: {why}")]
    Metadata { key: String, value: String, why: &'static str },
    #[error("no initializer `{0}`: not an ONNX file of this network")]
    Missing(String),
    #[error("initializer `{name}` has shape {found:?}, this network's is {expected:?}")]
    Shape { name: String, found: Vec<i64>, expected: Vec<i64> },
}

/// A model read back from an ONNX file that `export` wrote: the configuration from its metadata,
/// the parameters from its initializers (the LSTM's gates put back in PyTorch's order). Exporting
/// it again gives the same graph and the same weights. The metadata that is not configuration
/// comes back as `Metadata`.
pub fn import(vs: &tch::nn::Path, bytes: &[u8]) -> Result<(Remover, Metadata), ImportError> {
    let file = spade_onnx::read(bytes)?;
    let get = |key: &str| -> Result<String, ImportError> {
        file.metadata.get(key).cloned().ok_or_else(|| ImportError::Metadata {
            key: key.into(),
            value: String::new(),
            why: "missing",
        })
    };
    let int = |key: &str| -> Result<i64, ImportError> {
        let v = get(key)?;
        v.parse().map_err(|_| ImportError::Metadata {
            key: key.into(),
            value: v,
            why: "not an integer",
        })
    };
    let arch_s = get("architecture")?;
    let arch = match arch_s.as_str() {
        "frame" => Arch::Frame,
        "temporal" => Arch::Temporal,
        "temporal-nolstm" => Arch::TemporalNolstm,
        _ => {
            return Err(ImportError::Metadata {
                key: "architecture".into(),
                value: arch_s,
                why: "not a SPADE architecture",
            });
        }
    };
    let block = get("temporal_block").unwrap_or_else(|_| "none".into());
    let temporal_block = match block.as_str() {
        "conv3d" => TemporalBlock::Conv3d,
        _ => TemporalBlock::Lstm,
    };
    let config = ModelConfig {
        arch,
        width: int("width")?,
        hfe_width: int("hfe_width")?,
        temporal_block,
        context: get("context_block").is_ok_and(|v| v == "true"),
        surround: get("surround").is_ok_and(|v| v == "true"),
        hfe_context: get("hfe_context").is_ok_and(|v| v == "true"),
    };
    let model = Remover::new(vs, &config);
    let tensor = |name: &str, expected: &[i64]| -> Result<Tensor, ImportError> {
        let t = file.initializers.get(name).ok_or_else(|| ImportError::Missing(name.into()))?;
        if t.dims != expected {
            return Err(ImportError::Shape {
                name: name.into(),
                found: t.dims.clone(),
                expected: expected.to_vec(),
            });
        }
        Ok(Tensor::from_slice(&t.data).reshape(expected))
    };
    let set = |name: &str, value: &Tensor| {
        tch::no_grad(|| model.var(name).shallow_clone().copy_(value));
    };
    for c in model.net.convs2d() {
        set(&c.weight_name(), &tensor(&c.weight_name(), &c.weight_shape())?);
        set(&c.bias_name(), &tensor(&c.bias_name(), &[c.cout])?);
    }
    match model.net.time.block() {
        Some(Block::Conv3d(tm)) => {
            for c in [&tm.dw1, &tm.pw1, &tm.dw2, &tm.pw2] {
                set(&c.weight_name(), &tensor(&c.weight_name(), &c.weight_shape())?);
                set(&c.bias_name(), &tensor(&c.bias_name(), &[c.channels])?);
            }
        }
        Some(Block::Lstm(l)) => {
            let (h, i) = (l.hidden, l.input);
            let w = tensor(&format!("{}.W", l.name), &[2, 4 * h, i])?;
            let r = tensor(&format!("{}.R", l.name), &[2, 4 * h, h])?;
            let b = tensor(&format!("{}.B", l.name), &[2, 8 * h])?;
            let names = l.params();
            for d in 0..2 {
                let bd = b.get(d as i64);
                set(&names[4 * d].0, &unorder_gates(&w.get(d as i64)));
                set(&names[4 * d + 1].0, &unorder_gates(&r.get(d as i64)));
                set(&names[4 * d + 2].0, &unorder_gates(&bd.narrow(0, 0, 4 * h)));
                set(&names[4 * d + 3].0, &unorder_gates(&bd.narrow(0, 4 * h, 4 * h)));
            }
        }
        Some(Block::Identity) | None => {}
    }
    let meta = Metadata {
        training_data: get("training_data").unwrap_or_default(),
        epochs: get("training_epochs").ok().and_then(|v| v.parse().ok()).unwrap_or(0),
        window: get("window").ok().and_then(|v| v.parse().ok()).unwrap_or(1),
        commit: get("commit").unwrap_or_default(),
        training_resolution: get("training_resolution").ok().and_then(|v| v.parse().ok()),
    };
    Ok((model, meta))
}
