//! The exact trained graph as ONNX (opset 17), mirroring `Remover::forward` node for node.
//! Inputs and outputs follow DESIGN.md: frame model `specular` [N,3,H,W] -> `diffuse` [N,3,H,W],
//! `highlight` [N,1,H,W]; temporal models [N,T,3,H,W] -> [N,T,3,H,W] and [N,T,1,H,W].

use crate::model::{Conv, ModelConfig, Remover};
use spade_onnx::{Dim, Graph, attr_int, attr_ints, attr_string};
use tch::Tensor;

fn data(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.detach().to_kind(tch::Kind::Float).flatten(0, -1)).expect("f32 tensor")
}

fn conv(g: &mut Graph, c: &Conv, x: &str) -> String {
    let w = g.init(&format!("{}.weight", c.name), &[c.cout, c.cin, 3, 3], &data(&c.conv.ws));
    let b = g.init(
        &format!("{}.bias", c.name),
        &[c.cout],
        &data(c.conv.bs.as_ref().expect("conv bias")),
    );
    g.conv_dilated(x, &w, &b, 3, c.stride, c.dilation)
}

/// PyTorch gate order (i, f, g, o) to ONNX (i, o, f, c), for a [4H, ...] tensor.
fn reorder_gates(t: &Tensor, hidden: i64) -> Tensor {
    let ch = t.chunk(4, 0);
    let _ = hidden;
    Tensor::cat(&[&ch[0], &ch[3], &ch[1], &ch[2]], 0)
}

pub struct Metadata {
    pub training_data: String,
    pub epochs: usize,
    pub window: i64,
    pub commit: String,
}

pub fn export(model: &Remover, meta: &Metadata) -> Vec<u8> {
    let cfg: &ModelConfig = &model.config;
    let temporal = cfg.arch.is_temporal();
    let mut g = Graph::new(&format!("spade_{}", cfg.arch.name()));
    let input_dims: Vec<Dim> = if temporal {
        vec![Dim::Param("N"), Dim::Param("T"), Dim::Fixed(3), Dim::Param("H"), Dim::Param("W")]
    } else {
        vec![Dim::Param("N"), Dim::Fixed(3), Dim::Param("H"), Dim::Param("W")]
    };
    let input = g.input("specular", &input_dims);
    // Temporal: fold time into the batch, [N*T, 3, H, W].
    let (x, in_shape) = if temporal {
        let s = g.shape(&input);
        let nt = g.gather(&s, &[0, 1]);
        let hw = g.gather(&s, &[2, 3, 4]);
        let minus1 = g.constant_i64(&[-1]);
        let shp = g.concat(&[&minus1, &hw], 0);
        (g.reshape(&input, &shp), Some(nt))
    } else {
        (input.clone(), None)
    };
    let relu = |g: &mut Graph, v: String| g.unary("Relu", &v);
    let h1 = conv(&mut g, &model.hfe[0], &x);
    let h1 = relu(&mut g, h1);
    let h2 = conv(&mut g, &model.hfe[1], &h1);
    let h2 = relu(&mut g, h2);
    let h3 = conv(&mut g, &model.hfe[2], &h2);
    let h3 = relu(&mut g, h3);
    let h3u = g.upsample2x(&h3);
    let c4 = g.concat(&[&h3u, &h1], 1);
    let h4 = conv(&mut g, &model.hfe[3], &c4);
    let h4 = relu(&mut g, h4);
    let h5 = conv(&mut g, &model.hfe[4], &h4);
    let hmap = g.unary("Sigmoid", &h5);
    let xe = g.concat(&[&x, &hmap], 1);
    let e1 = conv(&mut g, &model.enc[0], &xe);
    let e1 = relu(&mut g, e1);
    let e2 = conv(&mut g, &model.enc[1], &e1);
    let e2 = relu(&mut g, e2);
    let e3 = conv(&mut g, &model.enc[2], &e2);
    let mut e3 = relu(&mut g, e3);
    for c in &model.ctx {
        let r = relu(&mut g, e3.clone());
        let y = conv(&mut g, c, &r);
        e3 = g.binary("Add", &e3, &y);
    }
    let z = match (&model.lstm, &model.tmix, &in_shape) {
        (Some(l), _, Some(nt)) => {
            // [N*T, C, h, w] -> [N, T, C, h*w] -> [T, N, h*w, C] -> [T, N*h*w, C]
            let s = g.shape(&e3);
            let chw = g.gather(&s, &[1, 2, 3]);
            let c = g.gather(&s, &[1]);
            let hh = g.gather(&s, &[2]);
            let ww = g.gather(&s, &[3]);
            let hw = g.binary("Mul", &hh, &ww);
            let s1 = g.concat(&[nt, &c, &hw], 0);
            let a = g.reshape(&e3, &s1);
            let a = g.transpose(&a, &[1, 0, 3, 2]);
            let t_ = g.gather(nt, &[1]);
            let m1 = g.constant_i64(&[-1]);
            let s2 = g.concat(&[&t_, &m1, &c], 0);
            let seq = g.reshape(&a, &s2);
            let hid = l.hidden;
            let mut ws = Vec::new();
            let mut rs = Vec::new();
            let mut bs = Vec::new();
            for d in 0..2 {
                let (wi, wh, bi, bh) = (
                    &l.weights[4 * d],
                    &l.weights[4 * d + 1],
                    &l.weights[4 * d + 2],
                    &l.weights[4 * d + 3],
                );
                ws.push(reorder_gates(wi, hid));
                rs.push(reorder_gates(wh, hid));
                bs.push(Tensor::cat(&[reorder_gates(bi, hid), reorder_gates(bh, hid)], 0));
            }
            let w = g.init("lstm.W", &[2, 4 * hid, l.input], &data(&Tensor::stack(&ws, 0)));
            let r = g.init("lstm.R", &[2, 4 * hid, hid], &data(&Tensor::stack(&rs, 0)));
            let b = g.init("lstm.B", &[2, 8 * hid], &data(&Tensor::stack(&bs, 0)));
            let outs = g.node_n(
                "LSTM",
                &[&seq, &w, &r, &b],
                1,
                vec![attr_string("direction", "bidirectional"), attr_int("hidden_size", hid)],
            );
            // Y: [T, 2, N*h*w, hid] -> [T, N*h*w, 2, hid] -> [T, N, h*w, C] -> [N, T, C, h*w] -> [N*T, C, h, w]
            let y = g.transpose(&outs[0], &[0, 2, 1, 3]);
            let n_ = g.gather(nt, &[0]);
            let s3 = g.concat(&[&t_, &n_, &hw, &c], 0);
            let y = g.reshape(&y, &s3);
            let y = g.transpose(&y, &[1, 0, 3, 2]);
            let s4 = g.concat(&[&m1, &chw], 0);
            let y = g.reshape(&y, &s4);
            g.binary("Add", &e3, &y)
        }
        (None, Some(tm), Some(nt)) => {
            // [N*T, C, h, w] -> [N, T, C, h, w] -> [N, C, T, h, w], the block, and back.
            let s = g.shape(&e3);
            let chw = g.gather(&s, &[1, 2, 3]);
            let s1 = g.concat(&[nt, &chw], 0);
            let a = g.reshape(&e3, &s1);
            let mut cur = g.transpose(&a, &[0, 2, 1, 3, 4]);
            let c = tm.channels;
            for (i, (name, conv)) in ["dw1", "pw1", "dw2", "pw2"].iter().zip(&tm.convs).enumerate() {
                let depthwise = i % 2 == 0;
                let (cin, k) = if depthwise { (1, 3) } else { (c, 1) };
                let w = g.init(&format!("tmix.{name}.weight"), &[c, cin, k, k, k], &data(&conv.ws));
                let b = g.init(&format!("tmix.{name}.bias"), &[c], &data(conv.bs.as_ref().expect("conv bias")));
                let p = if depthwise { 1 } else { 0 };
                cur = g.node(
                    "Conv",
                    &[&cur, &w, &b],
                    vec![
                        attr_ints("kernel_shape", &[k, k, k]),
                        attr_ints("strides", &[1, 1, 1]),
                        attr_ints("pads", &[p, p, p, p, p, p]),
                        attr_int("group", if depthwise { c } else { 1 }),
                    ],
                );
                if i == 1 {
                    cur = g.unary("Relu", &cur);
                }
            }
            let y = g.transpose(&cur, &[0, 2, 1, 3, 4]);
            let m1 = g.constant_i64(&[-1]);
            let s2 = g.concat(&[&m1, &chw], 0);
            let y = g.reshape(&y, &s2);
            g.binary("Add", &e3, &y)
        }
        _ => e3,
    };
    let zu = g.upsample2x(&z);
    let c2 = g.concat(&[&zu, &e2], 1);
    let d2 = conv(&mut g, &model.dec[0], &c2);
    let d2 = relu(&mut g, d2);
    let d2u = g.upsample2x(&d2);
    let c1 = g.concat(&[&d2u, &e1], 1);
    let d1 = conv(&mut g, &model.dec[1], &c1);
    let d1 = relu(&mut g, d1);
    let d0 = conv(&mut g, &model.dec[2], &d1);
    let coarse = g.binary("Add", &x, &d0);
    let gin = g.concat(&[&x, &hmap, &coarse], 1);
    let mut cur = gin;
    for i in 0..2 {
        let f = conv(&mut g, &model.gate_feat[i], &cur);
        let f = relu(&mut g, f);
        let q = conv(&mut g, &model.gate_gate[i], &cur);
        let q = g.unary("Sigmoid", &q);
        cur = g.binary("Mul", &f, &q);
    }
    let delta = conv(&mut g, &model.out, &cur);
    let hd = g.binary("Mul", &hmap, &delta);
    let diffuse = g.binary("Add", &x, &hd);
    let (diffuse, hmap) = match &in_shape {
        Some(nt) => {
            let s = g.shape(&x);
            let hw = g.gather(&s, &[2, 3]);
            let three = g.constant_i64(&[3]);
            let one = g.constant_i64(&[1]);
            let sd = g.concat(&[nt, &three, &hw], 0);
            let sh = g.concat(&[nt, &one, &hw], 0);
            (g.reshape(&diffuse, &sd), g.reshape(&hmap, &sh))
        }
        None => (diffuse, hmap),
    };
    let (dd, hd_): (Vec<Dim>, Vec<Dim>) = if temporal {
        (
            vec![Dim::Param("N"), Dim::Param("T"), Dim::Fixed(3), Dim::Param("H"), Dim::Param("W")],
            vec![Dim::Param("N"), Dim::Param("T"), Dim::Fixed(1), Dim::Param("H"), Dim::Param("W")],
        )
    } else {
        (
            vec![Dim::Param("N"), Dim::Fixed(3), Dim::Param("H"), Dim::Param("W")],
            vec![Dim::Param("N"), Dim::Fixed(1), Dim::Param("H"), Dim::Param("W")],
        )
    };
    g.output(&diffuse, "diffuse", &dd);
    g.output(&hmap, "highlight", &hd_);
    let (params, macs) = model.cost(128, 128);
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
        ("lstm".into(), model.lstm.is_some().to_string()),
        ("context_block".into(), (!model.ctx.is_empty()).to_string()),
        (
            "temporal_block".into(),
            match (&model.lstm, &model.tmix) {
                (Some(_), _) => "lstm",
                (_, Some(_)) => "conv3d",
                _ => "none",
            }
            .into(),
        ),
    ];
    g.to_bytes(&md)
}
