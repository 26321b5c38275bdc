//! Building an ONNX graph in memory, for networks whose weights hrapr holds (its own E and APR),
//! so that tract runs them: convolutions with batch norm folded in, the activations and pools
//! of EfficientNet and PoseNet, fully connected layers, and the matrix products, reshapes,
//! softmax and layer norm of MS-Transformer's attention.
//!
//! ```
//! use hrapr_onnx::graph::GraphBuilder;
//! use hrapr_onnx::{OnnxConfig, OnnxModel};
//! let mut g = GraphBuilder::new("image", [1, 3, 4, 4]);
//! let x = g.input();
//! let y = g.conv(&x, &[2, 3, 1, 1], vec![1.0; 6], Some(vec![0.0, 1.0]), 1, [0; 4], 1);
//! let p = g.global_average_pool(&y);
//! let e = g.flatten(&p);
//! let model = g.finish(&[("embedding", &e)]);
//! let config = OnnxConfig { embedding_output: Some("embedding".into()), ..OnnxConfig::default() };
//! let m = OnnxModel::from_proto(&model, "built.onnx".as_ref(), &config).unwrap();
//! let out = m.run_tensor(&vec![0.5; 48], 1).unwrap();
//! assert_eq!(out.embeddings.unwrap(), vec![1.5, 2.5]);
//! ```

/// tract's ONNX protobuf types ([`ModelProto`] is what [`GraphBuilder::finish`] returns).
pub use tract_onnx::pb;
use tract_onnx::pb::{
    attribute_proto::AttributeType, tensor_proto::DataType, tensor_shape_proto::dimension,
    tensor_shape_proto::Dimension, type_proto, AttributeProto, GraphProto, ModelProto, NodeProto,
    OperatorSetIdProto, TensorProto, TensorShapeProto, TypeProto, ValueInfoProto,
};

/// An ONNX graph under construction: one float32 input, nodes appended in order.
#[derive(Debug, Clone)]
pub struct GraphBuilder {
    input: String,
    input_shape: [usize; 4],
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
    next: usize,
}

fn ints(name: &str, v: &[i64]) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: AttributeType::Ints as i32,
        ints: v.to_vec(),
        ..Default::default()
    }
}

fn int(name: &str, v: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: AttributeType::Int as i32,
        i: v,
        ..Default::default()
    }
}

fn float(name: &str, v: f32) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: AttributeType::Float as i32,
        f: v,
        ..Default::default()
    }
}

fn value_info(name: &str, dims: &[usize]) -> ValueInfoProto {
    let dim = dims
        .iter()
        .map(|&d| Dimension {
            value: Some(dimension::Value::DimValue(d as i64)),
            ..Default::default()
        })
        .collect();
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            value: Some(type_proto::Value::TensorType(type_proto::Tensor {
                elem_type: DataType::Float as i32,
                shape: Some(TensorShapeProto { dim }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

impl GraphBuilder {
    /// A graph whose input `name` is a float32 tensor of `shape` (N, C, H, W).
    pub fn new(name: &str, shape: [usize; 4]) -> Self {
        Self {
            input: name.into(),
            input_shape: shape,
            nodes: Vec::new(),
            initializers: Vec::new(),
            next: 0,
        }
    }

    /// The input's name.
    pub fn input(&self) -> String {
        self.input.clone()
    }

    fn fresh(&mut self, what: &str) -> String {
        self.next += 1;
        format!("{what}_{}", self.next)
    }

    /// A constant float32 tensor.
    pub fn constant(&mut self, dims: &[usize], data: Vec<f32>) -> String {
        assert_eq!(
            dims.iter().product::<usize>(),
            data.len(),
            "constant {dims:?}"
        );
        let name = self.fresh("w");
        self.initializers.push(TensorProto {
            name: name.clone(),
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: DataType::Float as i32,
            float_data: data,
            ..Default::default()
        });
        name
    }

    /// Appends a node of `op` on `inputs`; its one output's name.
    pub fn node(&mut self, op: &str, inputs: &[&str], attribute: Vec<AttributeProto>) -> String {
        let out = self.fresh(&op.to_ascii_lowercase());
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![out.clone()],
            name: out.clone(),
            op_type: op.into(),
            attribute,
            ..Default::default()
        });
        out
    }

    /// A 2-D convolution: weight `[out, in / group, k, k]` row-major, optional bias, `pads`
    /// as `[top, left, bottom, right]`.
    #[allow(clippy::too_many_arguments)]
    pub fn conv(
        &mut self,
        x: &str,
        weight_dims: &[usize; 4],
        weight: Vec<f32>,
        bias: Option<Vec<f32>>,
        stride: usize,
        pads: [usize; 4],
        group: usize,
    ) -> String {
        let w = self.constant(weight_dims, weight);
        let mut inputs = vec![x.to_string(), w];
        if let Some(b) = bias {
            inputs.push(self.constant(&[weight_dims[0]], b));
        }
        let refs: Vec<&str> = inputs.iter().map(String::as_str).collect();
        let k = weight_dims[2] as i64;
        let s = stride as i64;
        let p = pads.map(|v| v as i64);
        self.node(
            "Conv",
            &refs,
            vec![
                ints("kernel_shape", &[k, k]),
                ints("strides", &[s, s]),
                // ONNX orders pads as [top, left, bottom, right] for 2-D.
                ints("pads", &[p[0], p[1], p[2], p[3]]),
                int("group", group as i64),
            ],
        )
    }

    /// `x · sigmoid(x)` (swish / SiLU).
    pub fn swish(&mut self, x: &str) -> String {
        let s = self.node("Sigmoid", &[x], vec![]);
        self.node("Mul", &[x, &s], vec![])
    }

    /// `min(max(x, 0), 6)`.
    pub fn relu6(&mut self, x: &str) -> String {
        let lo = self.constant(&[], vec![0.0]);
        let hi = self.constant(&[], vec![6.0]);
        self.node("Clip", &[x, &lo, &hi], vec![])
    }

    /// GELU, exactly: `x · (1 + erf(x / √2)) / 2`.
    pub fn gelu(&mut self, x: &str) -> String {
        let inv_sqrt2 = self.constant(&[], vec![std::f32::consts::FRAC_1_SQRT_2]);
        let half = self.constant(&[], vec![0.5]);
        let one = self.constant(&[], vec![1.0]);
        let scaled = self.node("Mul", &[x, &inv_sqrt2], vec![]);
        let erf = self.node("Erf", &[&scaled], vec![]);
        let plus = self.node("Add", &[&erf, &one], vec![]);
        let times = self.node("Mul", &[x, &plus], vec![]);
        self.node("Mul", &[&times, &half], vec![])
    }

    /// Elementwise sum or product.
    pub fn binary(&mut self, op: &str, a: &str, b: &str) -> String {
        self.node(op, &[a, b], vec![])
    }

    /// Tensors joined along `axis`.
    pub fn concat(&mut self, xs: &[&str], axis: i64) -> String {
        self.node("Concat", xs, vec![int("axis", axis)])
    }

    /// Mean over H and W, kept as `[N, C, 1, 1]`.
    pub fn global_average_pool(&mut self, x: &str) -> String {
        self.node("GlobalAveragePool", &[x], vec![])
    }

    /// `[N, C, 1, 1]` → `[N, C]`.
    pub fn flatten(&mut self, x: &str) -> String {
        self.node("Flatten", &[x], vec![int("axis", 1)])
    }

    /// `x · W + b` with `W` of `[in, out]` row-major (burn's layout).
    pub fn linear(
        &mut self,
        x: &str,
        d_in: usize,
        d_out: usize,
        w: Vec<f32>,
        b: Option<Vec<f32>>,
    ) -> String {
        let w = self.constant(&[d_in, d_out], w);
        let y = self.node("MatMul", &[x, &w], vec![]);
        match b {
            Some(b) => {
                let b = self.constant(&[d_out], b);
                self.node("Add", &[&y, &b], vec![])
            }
            None => y,
        }
    }

    /// A matrix product with NumPy's broadcasting of leading dimensions (ONNX `MatMul`).
    pub fn matmul(&mut self, a: &str, b: &str) -> String {
        self.node("MatMul", &[a, b], vec![])
    }

    /// `x`'s dimensions permuted: output dimension `i` is input dimension `perm[i]`.
    pub fn transpose(&mut self, x: &str, perm: &[i64]) -> String {
        self.node("Transpose", &[x], vec![ints("perm", perm)])
    }

    /// `x` with the same values in row-major order under `shape`.
    pub fn reshape(&mut self, x: &str, shape: &[usize]) -> String {
        let name = self.fresh("shape");
        self.initializers.push(TensorProto {
            name: name.clone(),
            dims: vec![shape.len() as i64],
            data_type: DataType::Int64 as i32,
            int64_data: shape.iter().map(|&d| d as i64).collect(),
            ..Default::default()
        });
        self.node("Reshape", &[x, &name], vec![])
    }

    /// Softmax over the last dimension.
    pub fn softmax(&mut self, x: &str) -> String {
        self.node("Softmax", &[x], vec![int("axis", -1)])
    }

    /// Layer normalisation over the last dimension (`d` values): `(x − μ) / √(σ² + ε) · γ + β`.
    pub fn layer_norm(&mut self, x: &str, gamma: Vec<f32>, beta: Vec<f32>, epsilon: f32) -> String {
        let g = self.constant(&[gamma.len()], gamma);
        let b = self.constant(&[beta.len()], beta);
        self.node(
            "LayerNormalization",
            &[x, &g, &b],
            vec![int("axis", -1), float("epsilon", epsilon)],
        )
    }

    /// The model, with `outputs` as (graph output name, tensor) pairs.
    pub fn finish(mut self, outputs: &[(&str, &str)]) -> ModelProto {
        let mut output = Vec::new();
        for (name, tensor) in outputs {
            self.nodes.push(NodeProto {
                input: vec![tensor.to_string()],
                output: vec![name.to_string()],
                name: format!("{name}_out"),
                op_type: "Identity".into(),
                ..Default::default()
            });
            output.push(ValueInfoProto {
                name: name.to_string(),
                ..Default::default()
            });
        }
        ModelProto {
            ir_version: 8,
            opset_import: vec![OperatorSetIdProto {
                domain: String::new(),
                version: 13,
            }],
            producer_name: "hrapr".into(),
            graph: Some(GraphProto {
                node: self.nodes,
                name: "hrapr".into(),
                initializer: self.initializers,
                input: vec![value_info(&self.input, &self.input_shape)],
                output,
                ..Default::default()
            }),
            ..Default::default()
        }
    }
}
