//! The refinement network's layers on the GPU, with the weights read from the
//! same ONNX file that tract runs, so one model file serves both backends.
//!
//! Takes an ONNX model (parsed with tract-onnx's protobuf reader) whose graph uses Conv (any
//! group count: depthwise and pointwise included; strides, pads, dilations), ConvTranspose,
//! LeakyRelu, Relu, Sigmoid, Resize / Upsample (nearest, integer factors), Concat (channels)
//! and Add, on one batch-1 NCHW input; gives its first output. Activations that directly follow
//! a convolution (and are its only reader) are fused into it. Tensors stay on the device
//! between layers; the test `tests/api/gpu_nn.rs` checks the result against tract.

use super::device::{download, Gpu};
use super::shaders;
use crate::error::{Error, Result};
use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex};

/// Activation of a layer (fused into a convolution or standalone).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Act {
    /// Identity.
    None,
    /// LeakyReLU with slope alpha.
    Leaky(f32),
    /// ReLU.
    Relu,
    /// Logistic sigmoid.
    Sigmoid,
    /// Hyperbolic tangent.
    Tanh,
    /// Multiplication by a constant.
    Scale(f32),
}

impl Act {
    fn code(self) -> (u32, f32) {
        match self {
            Act::None => (0, 0.0),
            Act::Leaky(a) => (1, a),
            Act::Relu => (2, 0.0),
            Act::Sigmoid => (3, 0.0),
            Act::Tanh => (4, 0.0),
            Act::Scale(a) => (5, a),
        }
    }
}

/// Geometry of a convolution.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvSpec {
    /// Weight tensor name (initializer).
    pub weight: String,
    /// Bias tensor name, if any.
    pub bias: Option<String>,
    /// Kernel (h, w), strides, begin pads (end pads must make the usual output size),
    /// dilations, groups.
    pub kernel: (usize, usize),
    pub stride: (usize, usize),
    pub pads: [usize; 4],
    pub dilation: (usize, usize),
    pub groups: usize,
    /// ConvTranspose output padding (h, w).
    pub output_padding: (usize, usize),
}

/// One layer of the graph.
#[derive(Clone, Debug, PartialEq)]
pub enum Op {
    /// Convolution with a fused activation.
    Conv(ConvSpec, Act),
    /// Transposed convolution with a fused activation.
    ConvTranspose(ConvSpec, Act),
    /// Standalone activation.
    Activation(Act),
    /// Nearest upsampling by integer factors (h, w).
    Upsample(usize, usize),
    /// Concatenation along channels.
    Concat,
    /// Elementwise sum of two same-shape tensors.
    Add,
    /// Channels `start..end` (end clamped to the channel count).
    Slice(usize, usize),
    /// Softmax over the channels of each pixel.
    Softmax,
}

/// A node: its op, input and output tensor names.
#[derive(Clone, Debug, PartialEq)]
pub struct Node {
    /// The layer.
    pub op: Op,
    /// Input tensor names (data inputs only; weights are in the ConvSpec).
    pub inputs: Vec<String>,
    /// Output tensor name.
    pub output: String,
}

/// A parsed network: nodes in execution order and the weights.
#[derive(Clone, Debug)]
pub struct Network {
    /// Graph input name.
    pub input: String,
    /// Graph output name.
    pub output: String,
    /// Nodes in order.
    pub nodes: Vec<Node>,
    /// Initializers: name -> (shape, values).
    pub weights: HashMap<String, (Vec<usize>, Vec<f32>)>,
}

fn bad(path: &Path, msg: impl std::fmt::Display) -> Error {
    Error::model(path, msg.to_string())
}

fn tensor_values(path: &Path, t: &tract_onnx::pb::TensorProto) -> Result<(Vec<usize>, Vec<f32>)> {
    let dims: Vec<usize> = t.dims.iter().map(|&d| d.max(0) as usize).collect();
    let n: usize = dims.iter().product();
    let vals: Vec<f32> = match t.data_type {
        // FLOAT
        1 => {
            if !t.raw_data.is_empty() {
                t.raw_data
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect()
            } else {
                t.float_data.clone()
            }
        }
        // INT64 (Resize sizes / scales are floats; shapes may be int64)
        7 => {
            if !t.raw_data.is_empty() {
                t.raw_data
                    .chunks_exact(8)
                    .map(|b| i64::from_le_bytes(b.try_into().expect("8 bytes")) as f32)
                    .collect()
            } else {
                t.int64_data.iter().map(|&v| v as f32).collect()
            }
        }
        other => {
            return Err(bad(
                path,
                format!(
                    "tensor `{}` has ONNX data type {other}, expected float",
                    t.name
                ),
            ))
        }
    };
    if vals.len() != n {
        return Err(bad(
            path,
            format!(
                "tensor `{}` holds {} values, its shape {:?} needs {n} (external data is not \
                 supported)",
                t.name,
                vals.len(),
                dims
            ),
        ));
    }
    Ok((dims, vals))
}

impl Network {
    /// Parses an ONNX file (see the module text for the supported ops).
    pub fn from_onnx(path: &Path) -> Result<Network> {
        use tract_onnx::prelude::Framework;
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let proto = tract_onnx::onnx()
            .proto_model_for_read(&mut bytes.as_slice())
            .map_err(|e| bad(path, format!("not an ONNX model: {e}")))?;
        let graph = proto
            .graph
            .as_ref()
            .ok_or_else(|| bad(path, "the model has no graph"))?;
        let mut weights = HashMap::new();
        for t in &graph.initializer {
            weights.insert(t.name.clone(), tensor_values(path, t)?);
        }
        // Constant nodes become weights too.
        for n in graph.node.iter().filter(|n| n.op_type == "Constant") {
            if let (Some(out), Some(t)) = (
                n.output.first(),
                n.attribute
                    .iter()
                    .find(|a| a.name == "value")
                    .and_then(|a| a.t.as_ref()),
            ) {
                weights.insert(out.clone(), tensor_values(path, t)?);
            }
        }
        let input = graph
            .input
            .iter()
            .map(|v| v.name.clone())
            .find(|n| !weights.contains_key(n))
            .ok_or_else(|| bad(path, "the graph has no data input"))?;
        let output = graph
            .output
            .first()
            .map(|v| v.name.clone())
            .ok_or_else(|| bad(path, "the graph has no output"))?;
        let mut nodes = Vec::new();
        for n in &graph.node {
            let attr_i = |name: &str| n.attribute.iter().find(|a| a.name == name).map(|a| a.i);
            let attr_f = |name: &str| n.attribute.iter().find(|a| a.name == name).map(|a| a.f);
            let attr_ints = |name: &str| {
                n.attribute.iter().find(|a| a.name == name).map(|a| {
                    a.ints
                        .iter()
                        .map(|&v| v.max(0) as usize)
                        .collect::<Vec<_>>()
                })
            };
            let out = n
                .output
                .first()
                .cloned()
                .ok_or_else(|| bad(path, format!("node `{}` has no output", n.name)))?;
            let data = |k: usize| -> Result<String> {
                n.input
                    .get(k)
                    .cloned()
                    .ok_or_else(|| bad(path, format!("node `{}` lacks input {k}", n.name)))
            };
            let op = match n.op_type.as_str() {
                "Constant" => continue,
                "Conv" | "ConvTranspose" => {
                    let w = data(1)?;
                    let (wshape, _) = weights
                        .get(&w)
                        .ok_or_else(|| bad(path, format!("weight `{w}` is not an initializer")))?;
                    if wshape.len() != 4 {
                        return Err(bad(
                            path,
                            format!("node `{}`: only 2-D convolutions", n.name),
                        ));
                    }
                    let k = attr_ints("kernel_shape").unwrap_or(vec![wshape[2], wshape[3]]);
                    let s = attr_ints("strides").unwrap_or(vec![1, 1]);
                    let d = attr_ints("dilations").unwrap_or(vec![1, 1]);
                    let p = attr_ints("pads").unwrap_or(vec![0, 0, 0, 0]);
                    let op = attr_ints("output_padding").unwrap_or(vec![0, 0]);
                    if n.attribute
                        .iter()
                        .any(|a| a.name == "auto_pad" && !a.s.is_empty() && a.s != b"NOTSET")
                    {
                        return Err(bad(
                            path,
                            format!("node `{}`: auto_pad is not supported", n.name),
                        ));
                    }
                    if k.len() != 2 || s.len() != 2 || d.len() != 2 || p.len() != 4 || op.len() != 2
                    {
                        return Err(bad(
                            path,
                            format!("node `{}`: 2-D attributes expected", n.name),
                        ));
                    }
                    let spec = ConvSpec {
                        weight: w,
                        bias: n.input.get(2).filter(|b| !b.is_empty()).cloned(),
                        kernel: (k[0], k[1]),
                        stride: (s[0].max(1), s[1].max(1)),
                        pads: [p[0], p[1], p[2], p[3]],
                        dilation: (d[0].max(1), d[1].max(1)),
                        groups: attr_i("group").unwrap_or(1).max(1) as usize,
                        output_padding: (op[0], op[1]),
                    };
                    if n.op_type == "Conv" {
                        Op::Conv(spec, Act::None)
                    } else {
                        Op::ConvTranspose(spec, Act::None)
                    }
                }
                "LeakyRelu" => Op::Activation(Act::Leaky(attr_f("alpha").unwrap_or(0.01))),
                "Relu" => Op::Activation(Act::Relu),
                "Sigmoid" => Op::Activation(Act::Sigmoid),
                "Concat" => {
                    if attr_i("axis") != Some(1) {
                        return Err(bad(
                            path,
                            format!("node `{}`: Concat only on axis 1", n.name),
                        ));
                    }
                    Op::Concat
                }
                "Add" => Op::Add,
                "Tanh" => Op::Activation(Act::Tanh),
                "Mul" => {
                    // Only by a constant scalar (the residual bound).
                    let c = n
                        .input
                        .iter()
                        .filter_map(|i| weights.get(i))
                        .find(|(_, v)| v.len() == 1)
                        .map(|(_, v)| v[0]);
                    match c {
                        Some(c) if n.input.len() == 2 => Op::Activation(Act::Scale(c)),
                        _ => {
                            return Err(bad(
                                path,
                                format!("node `{}`: Mul only by a constant scalar", n.name),
                            ))
                        }
                    }
                }
                "Softmax" => {
                    if attr_i("axis") != Some(1) {
                        return Err(bad(
                            path,
                            format!("node `{}`: Softmax only on axis 1", n.name),
                        ));
                    }
                    Op::Softmax
                }
                "Slice" => {
                    // Constant starts, ends, axes = [1], steps = [1] (opset 10+ inputs).
                    let cst = |k: usize| {
                        n.input
                            .get(k)
                            .filter(|s| !s.is_empty())
                            .and_then(|s| weights.get(s))
                            .map(|(_, v)| v.clone())
                    };
                    let (st, en) = (cst(1), cst(2));
                    let axes = cst(3).unwrap_or(vec![0.0]);
                    let steps = cst(4).unwrap_or(vec![1.0]);
                    match (st, en) {
                        (Some(st), Some(en))
                            if st.len() == 1
                                && en.len() == 1
                                && axes == [1.0]
                                && steps == [1.0]
                                && st[0] >= 0.0 =>
                        {
                            let end = if en[0] >= 1.0e9 {
                                usize::MAX
                            } else {
                                en[0].max(0.0) as usize
                            };
                            Op::Slice(st[0] as usize, end)
                        }
                        _ => {
                            return Err(bad(
                                path,
                                format!("node `{}`: Slice only of constant channel ranges", n.name),
                            ))
                        }
                    }
                }
                "Resize" | "Upsample" => {
                    let mode = n
                        .attribute
                        .iter()
                        .find(|a| a.name == "mode")
                        .map(|a| a.s.clone());
                    if mode.as_deref().is_some_and(|m| m != b"nearest") {
                        return Err(bad(
                            path,
                            format!("node `{}`: only nearest resizing", n.name),
                        ));
                    }
                    // Upsample: input 1 = scales; Resize: input 2 = scales (or 3 = sizes).
                    let si = if n.op_type == "Upsample" { 1 } else { 2 };
                    let scales = n
                        .input
                        .get(si)
                        .filter(|s| !s.is_empty())
                        .and_then(|s| weights.get(s))
                        .map(|(_, v)| v.clone())
                        .filter(|v| v.len() == 4);
                    let Some(sc) = scales else {
                        return Err(bad(
                            path,
                            format!(
                                "node `{}`: resize needs constant scales (N, C, H, W)",
                                n.name
                            ),
                        ));
                    };
                    let int = |v: f32| (v >= 1.0 && v.fract() == 0.0).then_some(v as usize);
                    match (sc[0] == 1.0 && sc[1] == 1.0, int(sc[2]), int(sc[3])) {
                        (true, Some(a), Some(b)) => Op::Upsample(a, b),
                        _ => {
                            return Err(bad(
                                path,
                                format!(
                                    "node `{}`: scales {sc:?}: only integer H, W factors",
                                    n.name
                                ),
                            ))
                        }
                    }
                }
                other => {
                    return Err(bad(
                        path,
                        format!("node `{}`: op {other} is not supported on the GPU", n.name),
                    ))
                }
            };
            let inputs = match &op {
                Op::Concat | Op::Add => n.input.clone(),
                Op::Activation(Act::Scale(_)) => n
                    .input
                    .iter()
                    .filter(|i| !weights.contains_key(*i))
                    .cloned()
                    .collect(),
                _ => vec![data(0)?],
            };
            nodes.push(Node {
                op,
                inputs,
                output: out,
            });
        }
        let mut net = Network {
            input,
            output,
            nodes,
            weights,
        };
        net.fuse_activations();
        Ok(net)
    }

    /// Folds an activation into the convolution before it when it is that output's only
    /// reader (and the convolution's output is not the graph output).
    fn fuse_activations(&mut self) {
        let mut i = 0;
        while i + 1 < self.nodes.len() {
            let readers = |name: &str, nodes: &[Node]| {
                nodes
                    .iter()
                    .filter(|n| n.inputs.iter().any(|x| x == name))
                    .count()
            };
            let (a, b) = (&self.nodes[i], &self.nodes[i + 1]);
            let fusable = matches!(
                a.op,
                Op::Conv(_, Act::None) | Op::ConvTranspose(_, Act::None)
            ) && matches!(b.op, Op::Activation(_))
                && b.inputs.len() == 1
                && b.inputs[0] == a.output
                && a.output != self.output
                && readers(&a.output, &self.nodes) == 1;
            if fusable {
                let Op::Activation(act) = b.op else {
                    unreachable!()
                };
                let out = b.output.clone();
                let a = &mut self.nodes[i];
                a.op = match a.op.clone() {
                    Op::Conv(s, _) => Op::Conv(s, act),
                    Op::ConvTranspose(s, _) => Op::ConvTranspose(s, act),
                    o => o,
                };
                a.output = out;
                self.nodes.remove(i + 1);
            }
            i += 1;
        }
    }
}

/// A [`Network`] with its weights on the device.
pub struct GpuNetwork {
    gpu: Arc<Gpu>,
    net: Network,
    weights: HashMap<String, wgpu::Buffer>,
    dummy: wgpu::Buffer,
    /// Each node's output buffer of the last run, reused while its size stays (submissions on
    /// one queue run in order, so the next run's writes come after this run's reads).
    cache: Mutex<HashMap<usize, wgpu::Buffer>>,
}

fn groups_1d(n: usize) -> (u32, u32, u32) {
    let gx = n.div_ceil(16).clamp(1, 4096);
    let cols = gx * 16;
    let rows = n.div_ceil(cols);
    (gx as u32, rows.div_ceil(16).max(1) as u32, 1)
}

impl GpuNetwork {
    /// Uploads the weights of `net` to `gpu`.
    pub fn new(gpu: Arc<Gpu>, net: Network) -> Result<Self> {
        let mut weights = HashMap::new();
        for (name, (_, v)) in &net.weights {
            weights.insert(name.clone(), gpu.upload(name, v)?);
        }
        for (e, name) in [
            ("conv", "nn_conv"),
            ("convt", "nn_convt"),
            ("upsample", "nn_up"),
            ("act", "nn_act"),
            ("add", "nn_add"),
            ("softmax", "nn_softmax"),
        ] {
            gpu.pipeline(name, shaders::NN, e)?;
        }
        let dummy = gpu.storage("nn dummy", 4)?;
        Ok(GpuNetwork {
            gpu,
            net,
            weights,
            dummy,
            cache: Mutex::new(HashMap::new()),
        })
    }

    /// The parsed network.
    pub fn network(&self) -> &Network {
        &self.net
    }

    /// Runs the network on one CHW input of shape `shape` = (c, h, w); gives the output's
    /// shape and values (CHW).
    pub fn run(&self, input: &[f32], shape: [usize; 3]) -> Result<([usize; 3], Vec<f32>)> {
        let gpu = &*self.gpu;
        if input.len() != shape.iter().product::<usize>() || input.is_empty() {
            return Err(Error::mismatch(
                "network input",
                format!("{} values for shape {shape:?}", input.len()),
            ));
        }
        let ibuf = gpu.upload("nn input", input)?;
        let mut enc = gpu.encoder();
        let (oshape, obuf) = self.record(&mut enc, &ibuf, shape)?;
        gpu.queue.submit([enc.finish()]);
        let mut v = vec![0f32; oshape.iter().product()];
        download(gpu, &obuf, &mut v)?;
        Ok((oshape, v))
    }

    /// An output buffer of `bytes` for node `i`: last run's when it has that size.
    fn out_buffer(&self, i: usize, bytes: u64) -> Result<wgpu::Buffer> {
        let bytes = bytes.max(4).next_multiple_of(4);
        let mut c = self
            .cache
            .lock()
            .map_err(|_| Error::Gpu("network buffer cache poisoned".into()))?;
        if let Some(b) = c.get(&i) {
            if b.size() == bytes {
                return Ok(b.clone());
            }
        }
        let b = self.gpu.storage("nn tensor", bytes)?;
        c.insert(i, b.clone());
        Ok(b)
    }

    /// Records the whole network on `input` (a device buffer holding a CHW tensor of `shape`)
    /// into `enc`; gives the output's shape and the device buffer that will hold it once `enc`
    /// is submitted. Nothing is read back.
    pub fn record(
        &self,
        enc: &mut wgpu::CommandEncoder,
        input: &wgpu::Buffer,
        shape: [usize; 3],
    ) -> Result<([usize; 3], wgpu::Buffer)> {
        let gpu = &*self.gpu;
        if shape.iter().product::<usize>() == 0
            || input.size() < (shape.iter().product::<usize>() * 4) as u64
        {
            return Err(Error::mismatch(
                "network input",
                format!("a buffer of {} bytes for shape {shape:?}", input.size()),
            ));
        }
        let mut env: HashMap<&str, ([usize; 3], wgpu::Buffer)> = HashMap::new();
        env.insert(self.net.input.as_str(), (shape, input.clone()));
        for (ni, node) in self.net.nodes.iter().enumerate() {
            let get = |name: &str,
                       env: &HashMap<&str, ([usize; 3], wgpu::Buffer)>|
             -> Result<([usize; 3], wgpu::Buffer)> {
                env.get(name).cloned().ok_or_else(|| {
                    Error::format(
                        "network",
                        format!("tensor `{name}` is not computed before use"),
                    )
                })
            };
            let (oshape, obuf) = match &node.op {
                Op::Conv(spec, act) | Op::ConvTranspose(spec, act) => {
                    let transposed = matches!(node.op, Op::ConvTranspose(..));
                    let (ish, ibuf) = get(&node.inputs[0], &env)?;
                    let (wshape, _) = &self.net.weights[&spec.weight];
                    let (ic, ih, iw) = (ish[0], ish[1], ish[2]);
                    let g = spec.groups;
                    let (kh, kw) = spec.kernel;
                    let (sh, sw) = spec.stride;
                    let (dh, dw) = spec.dilation;
                    let [pt, pl, pb, pr] = spec.pads;
                    let (oc, oh, ow) = if transposed {
                        if wshape[0] != ic || ic % g != 0 {
                            return Err(Error::mismatch(
                                "network",
                                format!("ConvTranspose weight {wshape:?} vs {ic} input channels"),
                            ));
                        }
                        let oc = wshape[1] * g;
                        let o = |i: usize,
                                 s: usize,
                                 d: usize,
                                 k: usize,
                                 a: usize,
                                 b: usize,
                                 op: usize| {
                            ((i - 1) * s + d * (k - 1) + 1 + op).checked_sub(a + b)
                        };
                        (
                            oc,
                            o(ih, sh, dh, kh, pt, pb, spec.output_padding.0),
                            o(iw, sw, dw, kw, pl, pr, spec.output_padding.1),
                        )
                    } else {
                        if wshape[1] * g != ic || wshape[0] % g != 0 {
                            return Err(Error::mismatch(
                                "network",
                                format!(
                                    "Conv weight {wshape:?} (groups {g}) vs {ic} input channels"
                                ),
                            ));
                        }
                        let o = |i: usize, s: usize, d: usize, k: usize, a: usize, b: usize| {
                            (i + a + b).checked_sub(d * (k - 1) + 1).map(|v| v / s + 1)
                        };
                        (
                            wshape[0],
                            o(ih, sh, dh, kh, pt, pb),
                            o(iw, sw, dw, kw, pl, pr),
                        )
                    };
                    let (Some(oh), Some(ow)) = (oh, ow) else {
                        return Err(Error::mismatch(
                            "network",
                            format!("input {ish:?} too small for a {kh}x{kw} kernel"),
                        ));
                    };
                    let out = self.out_buffer(ni, (oc * oh * ow * 4) as u64)?;
                    let (code, alpha) = act.code();
                    let params = gpu.uniform(&[
                        ic as u32,
                        ih as u32,
                        iw as u32,
                        oc as u32,
                        oh as u32,
                        ow as u32,
                        kh as u32,
                        kw as u32,
                        sh as u32,
                        sw as u32,
                        pt as u32,
                        pl as u32,
                        g as u32,
                        code,
                        alpha.to_bits(),
                        spec.bias.is_some() as u32,
                        dh as u32,
                        dw as u32,
                        0,
                        0,
                    ]);
                    let w = &self.weights[&spec.weight];
                    let b = spec.bias.as_ref().map_or(&self.dummy, |b| &self.weights[b]);
                    let pipe = if transposed {
                        gpu.pipeline("nn_convt", shaders::NN, "convt")?
                    } else {
                        gpu.pipeline("nn_conv", shaders::NN, "conv")?
                    };
                    gpu.dispatch(
                        enc,
                        &pipe,
                        &[&params, &ibuf, w, b, &out],
                        (ow.div_ceil(16) as u32, oh.div_ceil(16) as u32, oc as u32),
                    );
                    ([oc, oh, ow], out)
                }
                Op::Activation(act) => {
                    let (ish, ibuf) = get(&node.inputs[0], &env)?;
                    let n: usize = ish.iter().product();
                    let out = self.out_buffer(ni, (n * 4) as u64)?;
                    let (code, alpha) = act.code();
                    let mut words = [0u32; 20];
                    words[13] = code;
                    words[14] = alpha.to_bits();
                    words[18] = n as u32;
                    let params = gpu.uniform(&words);
                    let pipe = gpu.pipeline("nn_act", shaders::NN, "act")?;
                    gpu.dispatch_at(
                        enc,
                        &pipe,
                        &[(0, &params), (1, &ibuf), (4, &out)],
                        groups_1d(n),
                    );
                    (ish, out)
                }
                Op::Softmax => {
                    let (ish, ibuf) = get(&node.inputs[0], &env)?;
                    let n: usize = ish.iter().product();
                    let out = self.out_buffer(ni, (n * 4) as u64)?;
                    let mut words = [0u32; 20];
                    words[0] = ish[0] as u32;
                    words[18] = (ish[1] * ish[2]) as u32;
                    let params = gpu.uniform(&words);
                    let pipe = gpu.pipeline("nn_softmax", shaders::NN, "softmax")?;
                    gpu.dispatch_at(
                        enc,
                        &pipe,
                        &[(0, &params), (1, &ibuf), (4, &out)],
                        groups_1d(ish[1] * ish[2]),
                    );
                    (ish, out)
                }
                Op::Slice(start, end) => {
                    // CHW: a channel range is one contiguous copy.
                    let (ish, ibuf) = get(&node.inputs[0], &env)?;
                    let end = (*end).min(ish[0]);
                    if *start >= end {
                        return Err(Error::mismatch(
                            "network",
                            format!("Slice {start}..{end} of {} channels is empty", ish[0]),
                        ));
                    }
                    let plane = (ish[1] * ish[2] * 4) as u64;
                    let c = end - start;
                    let out = self.out_buffer(ni, c as u64 * plane)?;
                    enc.copy_buffer_to_buffer(
                        &ibuf,
                        *start as u64 * plane,
                        &out,
                        0,
                        c as u64 * plane,
                    );
                    ([c, ish[1], ish[2]], out)
                }
                Op::Add => {
                    let (a, ab) = get(&node.inputs[0], &env)?;
                    let (b, bb) = get(node.inputs.get(1).map(|s| s.as_str()).unwrap_or(""), &env)?;
                    if a != b {
                        return Err(Error::mismatch(
                            "network",
                            format!("Add of shapes {a:?} and {b:?}"),
                        ));
                    }
                    let n: usize = a.iter().product();
                    let out = self.out_buffer(ni, (n * 4) as u64)?;
                    let mut words = [0u32; 20];
                    words[18] = n as u32;
                    let params = gpu.uniform(&words);
                    let pipe = gpu.pipeline("nn_add", shaders::NN, "add")?;
                    gpu.dispatch_at(
                        enc,
                        &pipe,
                        &[(0, &params), (1, &ab), (2, &bb), (4, &out)],
                        groups_1d(n),
                    );
                    (a, out)
                }
                Op::Upsample(fh, fw) => {
                    let (ish, ibuf) = get(&node.inputs[0], &env)?;
                    let (c, oh, ow) = (ish[0], ish[1] * fh, ish[2] * fw);
                    let out = self.out_buffer(ni, (c * oh * ow * 4) as u64)?;
                    let mut words = [0u32; 20];
                    words[0] = c as u32;
                    words[1] = ish[1] as u32;
                    words[2] = ish[2] as u32;
                    words[3] = c as u32;
                    words[4] = oh as u32;
                    words[5] = ow as u32;
                    words[8] = *fh as u32;
                    words[9] = *fw as u32;
                    let params = gpu.uniform(&words);
                    let pipe = gpu.pipeline("nn_up", shaders::NN, "upsample")?;
                    gpu.dispatch_at(
                        enc,
                        &pipe,
                        &[(0, &params), (1, &ibuf), (4, &out)],
                        (ow.div_ceil(16) as u32, oh.div_ceil(16) as u32, c as u32),
                    );
                    ([c, oh, ow], out)
                }
                Op::Concat => {
                    // CHW tensors: a channel concatenation is consecutive copies.
                    let parts: Vec<([usize; 3], wgpu::Buffer)> = node
                        .inputs
                        .iter()
                        .map(|n| get(n, &env))
                        .collect::<Result<_>>()?;
                    let (h, w) = (parts[0].0[1], parts[0].0[2]);
                    if parts.iter().any(|(s, _)| (s[1], s[2]) != (h, w)) {
                        return Err(Error::mismatch(
                            "network",
                            format!(
                                "Concat of different sizes {:?}",
                                parts.iter().map(|p| p.0).collect::<Vec<_>>()
                            ),
                        ));
                    }
                    let c: usize = parts.iter().map(|(s, _)| s[0]).sum();
                    let out = self.out_buffer(ni, (c * h * w * 4) as u64)?;
                    let mut off = 0u64;
                    for (s, b) in &parts {
                        let bytes = (s[0] * h * w * 4) as u64;
                        enc.copy_buffer_to_buffer(b, 0, &out, off, bytes);
                        off += bytes;
                    }
                    ([c, h, w], out)
                }
            };
            env.insert(node.output.as_str(), (oshape, obuf));
        }
        env.get(self.net.output.as_str()).cloned().ok_or_else(|| {
            Error::format(
                "network",
                format!("output `{}` was never computed", self.net.output),
            )
        })
    }
}
