//! spade-onnx: writes ONNX files from Rust. The protobuf messages are declared by hand
//! ([`proto`], no protoc), and [`Graph`] builds a graph node by node with generated names.
//! Used by spade-train to export trained models, and by spade-infer's tests to make small models.

pub mod proto;

use proto::*;

pub const OPSET: i64 = 17;
pub const IR_VERSION: i64 = 8;

/// A dimension of a graph input or output: fixed, or named and dynamic.
#[derive(Clone, Debug)]
pub enum Dim {
    Fixed(i64),
    Param(&'static str),
}

fn value_info(name: &str, dims: &[Dim]) -> ValueInfoProto {
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TypeProtoTensor {
                elem_type: data_type::FLOAT,
                shape: Some(TensorShapeProto {
                    dim: dims
                        .iter()
                        .map(|d| Dimension {
                            value: Some(match d {
                                Dim::Fixed(v) => dimension::Value::DimValue(*v),
                                Dim::Param(p) => dimension::Value::DimParam(p.to_string()),
                            }),
                        })
                        .collect(),
                }),
            }),
        }),
    }
}

pub fn attr_int(name: &str, v: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        i: v,
        r#type: attribute_type::INT,
        ..Default::default()
    }
}
pub fn attr_ints(name: &str, v: &[i64]) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        ints: v.to_vec(),
        r#type: attribute_type::INTS,
        ..Default::default()
    }
}
pub fn attr_float(name: &str, v: f32) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        f: v,
        r#type: attribute_type::FLOAT,
        ..Default::default()
    }
}
pub fn attr_floats(name: &str, v: &[f32]) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        floats: v.to_vec(),
        r#type: attribute_type::FLOATS,
        ..Default::default()
    }
}
pub fn attr_string(name: &str, v: &str) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        s: v.as_bytes().to_vec(),
        r#type: attribute_type::STRING,
        ..Default::default()
    }
}

#[derive(Default)]
pub struct Graph {
    name: String,
    nodes: Vec<NodeProto>,
    inits: Vec<TensorProto>,
    inputs: Vec<ValueInfoProto>,
    outputs: Vec<ValueInfoProto>,
    counter: usize,
}

impl Graph {
    pub fn new(name: &str) -> Self {
        Graph {
            name: name.into(),
            ..Default::default()
        }
    }

    fn fresh(&mut self, prefix: &str) -> String {
        self.counter += 1;
        format!("{prefix}_{}", self.counter)
    }

    pub fn input(&mut self, name: &str, dims: &[Dim]) -> String {
        self.inputs.push(value_info(name, dims));
        name.to_string()
    }

    /// Declare `value` as the graph output `name` (through an Identity node).
    pub fn output(&mut self, value: &str, name: &str, dims: &[Dim]) {
        self.nodes.push(NodeProto {
            op_type: "Identity".into(),
            input: vec![value.into()],
            output: vec![name.into()],
            name: format!("out_{name}"),
            ..Default::default()
        });
        self.outputs.push(value_info(name, dims));
    }

    /// A float initializer; `name` is used as given (it names the weight in the file).
    pub fn init(&mut self, name: &str, dims: &[i64], data: &[f32]) -> String {
        assert_eq!(
            dims.iter().product::<i64>() as usize,
            data.len(),
            "initializer {name}: dims do not match data"
        );
        let raw = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.inits.push(TensorProto {
            dims: dims.to_vec(),
            data_type: data_type::FLOAT,
            name: name.into(),
            raw_data: raw,
        });
        name.to_string()
    }

    pub fn init_i64(&mut self, prefix: &str, data: &[i64]) -> String {
        let name = self.fresh(prefix);
        let raw = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.inits.push(TensorProto {
            dims: vec![data.len() as i64],
            data_type: data_type::INT64,
            name: name.clone(),
            raw_data: raw,
        });
        name
    }

    pub fn node_n(&mut self, op: &str, inputs: &[&str], outputs: usize, attrs: Vec<AttributeProto>) -> Vec<String> {
        let outs: Vec<String> = (0..outputs).map(|_| self.fresh(&op.to_ascii_lowercase())).collect();
        let name = self.fresh(&format!("n_{op}"));
        self.nodes.push(NodeProto {
            op_type: op.into(),
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: outs.clone(),
            name,
            attribute: attrs,
            ..Default::default()
        });
        outs
    }

    pub fn node(&mut self, op: &str, inputs: &[&str], attrs: Vec<AttributeProto>) -> String {
        self.node_n(op, inputs, 1, attrs).pop().unwrap()
    }

    /// 2-D convolution with a square kernel, `pad` on every side.
    pub fn conv(&mut self, x: &str, w: &str, b: &str, kernel: i64, stride: i64, pad: i64) -> String {
        self.conv_node(x, w, b, kernel, stride, pad, 1)
    }

    /// A convolution dilated by `dilation`, padded by as much (the output keeps the input's size
    /// at stride 1 for a 3x3 kernel). Dilation 1 is exactly `conv(.., pad 1)`.
    pub fn conv_dilated(&mut self, x: &str, w: &str, b: &str, kernel: i64, stride: i64, dilation: i64) -> String {
        self.conv_node(x, w, b, kernel, stride, dilation, dilation)
    }

    /// The Conv node; the `dilations` attribute only where it is not 1.
    #[allow(clippy::too_many_arguments)]
    fn conv_node(&mut self, x: &str, w: &str, b: &str, kernel: i64, stride: i64, pad: i64, dilation: i64) -> String {
        let mut attrs = vec![
            attr_ints("kernel_shape", &[kernel, kernel]),
            attr_ints("strides", &[stride, stride]),
        ];
        if dilation != 1 {
            attrs.push(attr_ints("dilations", &[dilation, dilation]));
        }
        attrs.push(attr_ints("pads", &[pad, pad, pad, pad]));
        self.node("Conv", &[x, w, b], attrs)
    }

    pub fn unary(&mut self, op: &str, x: &str) -> String {
        self.node(op, &[x], vec![])
    }

    pub fn binary(&mut self, op: &str, a: &str, b: &str) -> String {
        self.node(op, &[a, b], vec![])
    }

    pub fn concat(&mut self, xs: &[&str], axis: i64) -> String {
        self.node("Concat", xs, vec![attr_int("axis", axis)])
    }

    /// Nearest-neighbour 2x upsampling of NCHW, matching PyTorch's `upsample_nearest2d`.
    pub fn upsample2x(&mut self, x: &str) -> String {
        let scales = self.fresh("scales");
        let raw = [1.0f32, 1.0, 2.0, 2.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        self.inits.push(TensorProto {
            dims: vec![4],
            data_type: data_type::FLOAT,
            name: scales.clone(),
            raw_data: raw,
        });
        self.node(
            "Resize",
            &[x, "", &scales],
            vec![
                attr_string("mode", "nearest"),
                attr_string("coordinate_transformation_mode", "asymmetric"),
                attr_string("nearest_mode", "floor"),
            ],
        )
    }

    pub fn transpose(&mut self, x: &str, perm: &[i64]) -> String {
        self.node("Transpose", &[x], vec![attr_ints("perm", perm)])
    }

    pub fn reshape(&mut self, x: &str, shape: &str) -> String {
        self.node("Reshape", &[x, shape], vec![])
    }

    /// Shape of `x` as an int64 vector.
    pub fn shape(&mut self, x: &str) -> String {
        self.node("Shape", &[x], vec![])
    }

    /// Elements `indices` of the int64 vector `v`, as a vector.
    pub fn gather(&mut self, v: &str, indices: &[i64]) -> String {
        let idx = self.init_i64("idx", indices);
        self.node("Gather", &[v, &idx], vec![attr_int("axis", 0)])
    }

    pub fn constant_i64(&mut self, values: &[i64]) -> String {
        self.init_i64("const", values)
    }

    /// Serialize with opset 17 and the given metadata_props.
    pub fn to_bytes(&self, metadata: &[(String, String)]) -> Vec<u8> {
        use prost::Message;
        let model = ModelProto {
            ir_version: IR_VERSION,
            producer_name: "spade".into(),
            producer_version: env!("CARGO_PKG_VERSION").into(),
            graph: Some(GraphProto {
                node: self.nodes.clone(),
                name: self.name.clone(),
                initializer: self.inits.clone(),
                input: self.inputs.clone(),
                output: self.outputs.clone(),
                ..Default::default()
            }),
            opset_import: vec![OperatorSetIdProto {
                domain: String::new(),
                version: OPSET,
            }],
            metadata_props: metadata
                .iter()
                .map(|(k, v)| StringStringEntryProto {
                    key: k.clone(),
                    value: v.clone(),
                })
                .collect(),
            ..Default::default()
        };
        model.encode_to_vec()
    }
}

/// A pass-through model that fits SPADE's model contract: `diffuse` = `input`, `highlight` = its
/// first channel; stride 4 in its metadata. For tests and smoke checks of the inference path
/// (any windowing, tiling or padding must give the input back exactly).
pub fn passthrough_model(temporal: bool, input_name: &str) -> Vec<u8> {
    let mut g = Graph::new("passthrough");
    let dims: Vec<Dim> = if temporal {
        vec![Dim::Param("N"), Dim::Param("T"), Dim::Fixed(3), Dim::Param("H"), Dim::Param("W")]
    } else {
        vec![Dim::Param("N"), Dim::Fixed(3), Dim::Param("H"), Dim::Param("W")]
    };
    let channel_axis = if temporal { 2 } else { 1 };
    let x = g.input(input_name, &dims);
    let (start, end, axis) = (g.constant_i64(&[0]), g.constant_i64(&[1]), g.constant_i64(&[channel_axis as i64]));
    let h = g.node("Slice", &[&x, &start, &end, &axis], vec![]);
    let d = g.unary("Identity", &x);
    let mut hdims = dims.clone();
    hdims[channel_axis] = Dim::Fixed(1);
    g.output(&d, "diffuse", &dims);
    g.output(&h, "highlight", &hdims);
    g.to_bytes(&[("stride".into(), "4".into()), ("architecture".into(), "passthrough".into())])
}

/// A float initializer read back from a file.
#[derive(Clone, Debug, PartialEq)]
pub struct Initializer {
    pub dims: Vec<i64>,
    pub data: Vec<f32>,
}

/// What [`read`] returns: the metadata and the float initializers by name.
#[derive(Clone, Debug, Default)]
pub struct OnnxFile {
    pub metadata: std::collections::BTreeMap<String, String>,
    pub initializers: std::collections::HashMap<String, Initializer>,
}

#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("not an ONNX model: {0}")]
    Decode(#[from] prost::DecodeError),
    #[error("the model has no graph")]
    NoGraph,
    #[error("initializer `{name}`: {why}")]
    Initializer { name: String, why: String },
}

/// Read the metadata and the float initializers (raw little-endian data, as [`Graph`] writes
/// them) of an ONNX model; integer initializers (shapes, indices) are skipped.
pub fn read(bytes: &[u8]) -> Result<OnnxFile, ReadError> {
    use prost::Message;
    let model = ModelProto::decode(bytes)?;
    let graph = model.graph.ok_or(ReadError::NoGraph)?;
    let mut out = OnnxFile {
        metadata: model.metadata_props.into_iter().map(|p| (p.key, p.value)).collect(),
        ..Default::default()
    };
    for t in graph.initializer {
        if t.data_type != data_type::FLOAT {
            continue;
        }
        let bad = |why: String| ReadError::Initializer { name: t.name.clone(), why };
        if t.dims.iter().any(|&d| d < 0) {
            return Err(bad(format!("negative dimension in {:?}", t.dims)));
        }
        let n: i64 = t.dims.iter().product();
        if t.raw_data.len() as u128 != n as u128 * 4 {
            return Err(bad(format!(
                "{} bytes of raw data for dims {:?} ({} floats): float_data and external data are not read",
                t.raw_data.len(),
                t.dims,
                n
            )));
        }
        let data = t
            .raw_data
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        out.initializers.insert(t.name.clone(), Initializer { dims: t.dims, data });
    }
    Ok(out)
}

#[cfg(test)]
mod read_tests {
    use super::*;

    #[test]
    fn read_gives_back_what_the_writer_wrote() {
        let mut g = Graph::new("t");
        let x = g.input("x", &[Dim::Fixed(2)]);
        let w = g.init("w.weight", &[2, 1], &[1.5, -0.25]);
        let y = g.binary("Add", &x, &w);
        g.output(&y, "y", &[Dim::Fixed(2)]);
        let bytes = g.to_bytes(&[("width".into(), "8".into())]);
        let f = read(&bytes).unwrap();
        assert_eq!(f.metadata["width"], "8");
        assert_eq!(
            f.initializers["w.weight"],
            Initializer {
                dims: vec![2, 1],
                data: vec![1.5, -0.25]
            }
        );
        assert_eq!(f.initializers.len(), 1);
        assert!(matches!(read(b"\xff\xff\xff"), Err(ReadError::Decode(_))));
        // Truncated data is refused with the initializer's name.
        let mut m = <ModelProto as prost::Message>::decode(bytes.as_slice()).unwrap();
        m.graph.as_mut().unwrap().initializer[0].raw_data.pop();
        let e = read(&prost::Message::encode_to_vec(&m)).unwrap_err().to_string();
        assert!(e.contains("w.weight") && e.contains("7 bytes"), "{e}");
    }
}
