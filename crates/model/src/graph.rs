//! The graph machinery: a list of seam-op steps over logical tensors, assembled once, with the
//! activations mapped onto a small set of preallocated buffers (a buffer is reused by a later
//! value of the same shape once every reader of its previous value has run), and an executor
//! that runs the steps without allocating.
//!
//! Conventions: the crate docs'; tensors channels last (`tensor` crate docs), each step one op
//! of the seam with its `output_shape` checked when the step is recorded.

use decoder::{
    ArgmaxParams, CbamChannelParams, CbamSpatialParams, Conv3dParams, DepthwiseConv3dParams,
    ExpertMixtureParams, GateParams, GatherParams, GradEnergyParams, Ops3d,
};
use lift::flosp::{FlospParams, FlospScale, LiftOps, ScaleFusionParams};
use nn2d::{
    AddParams, ConcatParams, Conv2dParams, DepthwiseConv2dParams, GlobalPoolParams,
    GroupNormParams, LinearParams, Mlp, Ops2d, PointwiseParams, SqueezeExciteParams,
    UpsampleParams,
};
use tensor::{BackendError, DType, Shape};

use crate::error::{Error, Result};

/// A backend the network runs on: the three op traits of the seam.
pub trait NetBackend: Ops2d + Ops3d + LiftOps {}

impl<B: Ops2d + Ops3d + LiftOps> NetBackend for B {}

/// A logical tensor: a constant (weights, tables) or an activation.
pub(crate) type Id = usize;

/// Where the time goes (the paper's Table 10 columns).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Phase {
    /// 2D encoders + decoders + GDC.
    Enc2d,
    /// Cartesian lifting, fusion (and dual fusion).
    Lift2Cart,
    /// Polar lifting, fusion (and dual fusion), gather, align, reduce.
    Cart2Polar,
    /// DWLite3D, AMoE-3D, head, argmax.
    Decoder3d,
}

/// The largest number of feature scales one lifting step reads.
pub(crate) const MAX_SCALES: usize = 3;

/// One FLoSP scale: features, positions, optional GDC offset.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ScaleIds {
    pub features: Id,
    pub positions: Id,
    pub offset: Option<Id>,
}

/// One seam op with its operands (logical ids) and params.
#[derive(Clone, Debug)]
pub(crate) enum Step {
    Conv2d(Id, Id, Option<Id>, Conv2dParams),
    Depthwise2d(Id, Id, Option<Id>, DepthwiseConv2dParams),
    Pointwise(Id, Id, Option<Id>, PointwiseParams),
    Linear(Id, Id, Option<Id>, LinearParams),
    GroupNorm(Id, Id, Id, GroupNormParams),
    SqueezeExcite(Id, [Id; 4], SqueezeExciteParams),
    GlobalPool(Id, GlobalPoolParams),
    Upsample2d(Id, UpsampleParams),
    Concat([Id; 2]),
    Add(Id, Id, AddParams),
    Depthwise3d(Id, Id, Option<Id>, DepthwiseConv3dParams),
    Conv3d(Id, Id, Option<Id>, Conv3dParams),
    Upsample3d(Id, UpsampleParams),
    Gather(Id, Id, GatherParams),
    CbamChannel(Id, [Id; 4], CbamChannelParams),
    CbamSpatial(Id, Id, Id, CbamSpatialParams),
    GradEnergy(Id),
    Gate(Id, GateParams),
    Experts(Id, Id, [Id; 4], ExpertMixtureParams),
    Argmax(Id),
    Flosp([ScaleIds; MAX_SCALES], usize, Id, FlospParams),
    ScaleFusion(Id, Id, Id, ScaleFusionParams),
}

impl Step {
    /// Calls `f` on every operand the step reads.
    fn inputs(&self, f: &mut impl FnMut(Id)) {
        let opt = |o: &Option<Id>, f: &mut dyn FnMut(Id)| {
            if let Some(i) = o {
                f(*i);
            }
        };
        match self {
            Self::Conv2d(x, w, b, _)
            | Self::Depthwise2d(x, w, b, _)
            | Self::Pointwise(x, w, b, _)
            | Self::Linear(x, w, b, _)
            | Self::Depthwise3d(x, w, b, _)
            | Self::Conv3d(x, w, b, _) => {
                f(*x);
                f(*w);
                opt(b, f);
            }
            Self::GroupNorm(x, a, b, _)
            | Self::CbamSpatial(x, a, b, _)
            | Self::ScaleFusion(x, a, b, _) => {
                f(*x);
                f(*a);
                f(*b);
            }
            Self::SqueezeExcite(x, m, _) | Self::CbamChannel(x, m, _) => {
                f(*x);
                m.iter().for_each(|&i| f(i));
            }
            Self::GlobalPool(x, _)
            | Self::Upsample2d(x, _)
            | Self::Upsample3d(x, _)
            | Self::GradEnergy(x)
            | Self::Gate(x, _)
            | Self::Argmax(x) => f(*x),
            Self::Concat(xs) => xs.iter().for_each(|&i| f(i)),
            Self::Add(a, b, _) | Self::Gather(a, b, _) => {
                f(*a);
                f(*b);
            }
            Self::Experts(y, g, m, _) => {
                f(*y);
                f(*g);
                m.iter().for_each(|&i| f(i));
            }
            Self::Flosp(scales, n, mask, _) => {
                for s in &scales[..*n] {
                    f(s.features);
                    f(s.positions);
                    opt(&s.offset, f);
                }
                f(*mask);
            }
        }
    }
}

/// A step, the value it writes and when it runs.
#[derive(Clone, Debug)]
pub(crate) struct Node {
    pub step: Step,
    pub out: Id,
    pub phase: Phase,
}

/// Assembles the graph: uploads constants, records steps with checked output shapes.
pub(crate) struct Builder<'b, B: NetBackend> {
    backend: &'b mut B,
    /// Constants' tensors (slot `i` for constant `i`).
    consts: Vec<B::Tensor>,
    /// Logical id -> `Some(constant index)` or `None` for an activation.
    kinds: Vec<Option<usize>>,
    /// Logical id -> shape and element type.
    shapes: Vec<(Shape, DType)>,
    /// Activations that keep their own buffer (inputs, golden stages, outputs).
    pinned: Vec<bool>,
    nodes: Vec<Node>,
    phase: Phase,
}

impl<'b, B: NetBackend> Builder<'b, B> {
    pub fn new(backend: &'b mut B) -> Self {
        Self {
            backend,
            consts: Vec::new(),
            kinds: Vec::new(),
            shapes: Vec::new(),
            pinned: Vec::new(),
            nodes: Vec::new(),
            phase: Phase::Enc2d,
        }
    }

    pub fn set_phase(&mut self, phase: Phase) {
        self.phase = phase;
    }

    pub fn shape(&self, id: Id) -> Shape {
        self.shapes[id].0
    }

    fn push_id(&mut self, kind: Option<usize>, shape: Shape, dtype: DType) -> Id {
        self.kinds.push(kind);
        self.shapes.push((shape, dtype));
        self.pinned.push(false);
        self.kinds.len() - 1
    }

    /// Uploads an `f32` constant of `dims`.
    pub fn konst(&mut self, dims: &[usize], data: &[f32]) -> Result<Id> {
        let shape = Shape::new(dims)?;
        let t = self.backend.upload_f32(shape, data)?;
        self.consts.push(t);
        Ok(self.push_id(Some(self.consts.len() - 1), shape, DType::F32))
    }

    /// Uploads a `u32` constant of `dims`.
    pub fn konst_u32(&mut self, dims: &[usize], data: &[u32]) -> Result<Id> {
        let shape = Shape::new(dims)?;
        let t = self.backend.upload_u32(shape, data)?;
        self.consts.push(t);
        Ok(self.push_id(Some(self.consts.len() - 1), shape, DType::U32))
    }

    /// A fresh activation (written by a step or by the caller), pinned.
    pub fn input(&mut self, shape: Shape) -> Id {
        let id = self.push_id(None, shape, DType::F32);
        self.pinned[id] = true;
        id
    }

    /// Keeps `id`'s buffer for it alone (its value stays readable after the run).
    pub fn pin(&mut self, id: Id) {
        self.pinned[id] = true;
    }

    fn node(&mut self, step: Step, shape: Shape, dtype: DType) -> Id {
        let out = self.push_id(None, shape, dtype);
        self.nodes.push(Node {
            step,
            out,
            phase: self.phase,
        });
        out
    }

    fn opt_shape(&self, b: Option<Id>) -> Option<Shape> {
        b.map(|b| self.shape(b))
    }

    pub fn conv2d(&mut self, x: Id, w: Id, b: Option<Id>, p: Conv2dParams) -> Result<Id> {
        let s = p.output_shape(self.shape(x), self.shape(w), self.opt_shape(b))?;
        Ok(self.node(Step::Conv2d(x, w, b, p), s, DType::F32))
    }

    pub fn depthwise2d(
        &mut self,
        x: Id,
        w: Id,
        b: Option<Id>,
        p: DepthwiseConv2dParams,
    ) -> Result<Id> {
        let s = p.output_shape(self.shape(x), self.shape(w), self.opt_shape(b))?;
        Ok(self.node(Step::Depthwise2d(x, w, b, p), s, DType::F32))
    }

    pub fn pointwise(&mut self, x: Id, w: Id, b: Option<Id>, p: PointwiseParams) -> Result<Id> {
        let s = p.output_shape(self.shape(x), self.shape(w), self.opt_shape(b))?;
        Ok(self.node(Step::Pointwise(x, w, b, p), s, DType::F32))
    }

    pub fn linear(&mut self, x: Id, w: Id, b: Option<Id>, p: LinearParams) -> Result<Id> {
        let s = p.output_shape(self.shape(x), self.shape(w), self.opt_shape(b))?;
        Ok(self.node(Step::Linear(x, w, b, p), s, DType::F32))
    }

    pub fn group_norm(&mut self, x: Id, g: Id, b: Id, p: GroupNormParams) -> Result<Id> {
        let s = p.output_shape(self.shape(x), self.shape(g), self.shape(b))?;
        Ok(self.node(Step::GroupNorm(x, g, b, p), s, DType::F32))
    }

    pub fn squeeze_excite(&mut self, x: Id, m: [Id; 4], p: SqueezeExciteParams) -> Result<Id> {
        let [a, b, c, d] = m.map(|i| self.shape(i));
        let s = p.output_shape(self.shape(x), a, b, c, d)?;
        Ok(self.node(Step::SqueezeExcite(x, m, p), s, DType::F32))
    }

    pub fn global_pool(&mut self, x: Id, p: GlobalPoolParams) -> Result<Id> {
        let s = p.output_shape(self.shape(x))?;
        Ok(self.node(Step::GlobalPool(x, p), s, DType::F32))
    }

    pub fn upsample2d(&mut self, x: Id) -> Result<Id> {
        let p = UpsampleParams { factor: 2 };
        let s = p.output_shape(self.shape(x), 2)?;
        Ok(self.node(Step::Upsample2d(x, p), s, DType::F32))
    }

    pub fn concat(&mut self, a: Id, b: Id) -> Result<Id> {
        let s = ConcatParams.output_shape(&[self.shape(a), self.shape(b)])?;
        Ok(self.node(Step::Concat([a, b]), s, DType::F32))
    }

    pub fn add(&mut self, a: Id, b: Id) -> Result<Id> {
        let p = AddParams::default();
        let s = p.output_shape(self.shape(a), self.shape(b))?;
        Ok(self.node(Step::Add(a, b, p), s, DType::F32))
    }

    pub fn depthwise3d(
        &mut self,
        x: Id,
        w: Id,
        b: Option<Id>,
        p: DepthwiseConv3dParams,
    ) -> Result<Id> {
        let s = p.output_shape(self.shape(x), self.shape(w), self.opt_shape(b))?;
        Ok(self.node(Step::Depthwise3d(x, w, b, p), s, DType::F32))
    }

    pub fn conv3d(&mut self, x: Id, w: Id, b: Option<Id>, p: Conv3dParams) -> Result<Id> {
        let s = p.output_shape(self.shape(x), self.shape(w), self.opt_shape(b))?;
        Ok(self.node(Step::Conv3d(x, w, b, p), s, DType::F32))
    }

    pub fn upsample3d(&mut self, x: Id) -> Result<Id> {
        let p = UpsampleParams { factor: 2 };
        let s = p.output_shape(self.shape(x), 3)?;
        Ok(self.node(Step::Upsample3d(x, p), s, DType::F32))
    }

    pub fn gather(&mut self, src: Id, index: Id, p: GatherParams) -> Result<Id> {
        let s = p.output_shape(self.shape(src), self.shape(index), self.shapes[index].1)?;
        Ok(self.node(Step::Gather(src, index, p), s, DType::F32))
    }

    pub fn cbam_channel(&mut self, x: Id, m: [Id; 4], p: CbamChannelParams) -> Result<Id> {
        let [a, b, c, d] = m.map(|i| self.shape(i));
        let s = p.output_shape(self.shape(x), a, b, c, d)?;
        Ok(self.node(Step::CbamChannel(x, m, p), s, DType::F32))
    }

    pub fn cbam_spatial(&mut self, x: Id, w: Id, b: Id, p: CbamSpatialParams) -> Result<Id> {
        let s = p.output_shape(self.shape(x), self.shape(w), self.shape(b))?;
        Ok(self.node(Step::CbamSpatial(x, w, b, p), s, DType::F32))
    }

    pub fn grad_energy(&mut self, x: Id) -> Result<Id> {
        let s = GradEnergyParams.output_shape(self.shape(x))?;
        Ok(self.node(Step::GradEnergy(x), s, DType::F32))
    }

    pub fn gate(&mut self, logits: Id, p: GateParams) -> Result<Id> {
        let s = p.output_shape(self.shape(logits))?;
        Ok(self.node(Step::Gate(logits, p), s, DType::F32))
    }

    pub fn experts(&mut self, y: Id, g: Id, m: [Id; 4], p: ExpertMixtureParams) -> Result<Id> {
        let [a, b, c, d] = m.map(|i| self.shape(i));
        let s = p.output_shape(self.shape(y), self.shape(g), a, b, c, d)?;
        Ok(self.node(Step::Experts(y, g, m, p), s, DType::F32))
    }

    pub fn argmax(&mut self, x: Id) -> Result<Id> {
        let s = ArgmaxParams.output_shape(self.shape(x))?;
        Ok(self.node(Step::Argmax(x), s, DType::U8))
    }

    pub fn flosp(&mut self, scales: &[ScaleIds], mask: Id, p: FlospParams) -> Result<Id> {
        let n = scales.len();
        if n == 0 || n > MAX_SCALES {
            return Err(BackendError::shape("flosp", format!("{n} scales")).into());
        }
        let fs: Vec<FlospScale<'_, Id>> = scales
            .iter()
            .map(|s| FlospScale {
                features: &s.features,
                positions: &s.positions,
                offset: s.offset.as_ref(),
            })
            .collect();
        let s = p.output_shape(&fs, &mask, |&i| self.shape(i))?;
        let arr = core::array::from_fn(|i| scales[i.min(n - 1)]);
        Ok(self.node(Step::Flosp(arr, n, mask, p), s, DType::F32))
    }

    pub fn scale_fusion(&mut self, x: Id, w: Id, b: Id, p: ScaleFusionParams) -> Result<Id> {
        let s = p.output_shape(self.shape(x), self.shape(w), self.shape(b))?;
        Ok(self.node(Step::ScaleFusion(x, w, b, p), s, DType::F32))
    }

    /// Maps the activations onto buffers and allocates them: walking the steps in order, an
    /// output takes a free buffer of its shape and type (or a new one), and after each step
    /// every unpinned value read for the last time frees its buffer.
    pub fn finish(self) -> Result<Graph<B>> {
        let n = self.kinds.len();
        let mut last_use: Vec<Option<usize>> = vec![None; n];
        for (i, node) in self.nodes.iter().enumerate() {
            node.step.inputs(&mut |id| last_use[id] = Some(i));
        }
        let constants = self.consts.len();
        let mut slots: Vec<Option<B::Tensor>> = self.consts.into_iter().map(Some).collect();
        let mut slot_of = vec![usize::MAX; n];
        let mut free: Vec<(Shape, DType, usize)> = Vec::new();
        let mut new_slot = |slots: &mut Vec<Option<B::Tensor>>, s: Shape, d: DType| {
            slots.push(Some(self.backend.alloc(d, s)?));
            Ok::<usize, Error>(slots.len() - 1)
        };
        for (id, kind) in self.kinds.iter().enumerate() {
            if let Some(c) = kind {
                slot_of[id] = *c;
            } else if self.pinned[id] {
                let (s, d) = self.shapes[id];
                slot_of[id] = new_slot(&mut slots, s, d)?;
            }
        }
        for (i, node) in self.nodes.iter().enumerate() {
            let out = node.out;
            if slot_of[out] == usize::MAX {
                let (s, d) = self.shapes[out];
                slot_of[out] = match free.iter().position(|&(fs, fd, _)| fs == s && fd == d) {
                    Some(k) => free.swap_remove(k).2,
                    None => new_slot(&mut slots, s, d)?,
                };
            }
            let mut release = |id: Id| {
                if self.kinds[id].is_none() && !self.pinned[id] && last_use[id] == Some(i) {
                    let (s, d) = self.shapes[id];
                    free.push((s, d, slot_of[id]));
                }
            };
            let mut read = Vec::new();
            node.step.inputs(&mut |id| read.push(id));
            read.sort_unstable();
            read.dedup();
            read.into_iter().for_each(&mut release);
            if last_use[out].is_none() && !self.pinned[out] {
                let (s, d) = self.shapes[out];
                free.push((s, d, slot_of[out]));
            }
        }
        Ok(Graph {
            slots,
            slot_of,
            constants,
            nodes: self.nodes,
            shapes: self.shapes,
        })
    }
}

/// Bytes of a buffer of `shape` and element type `dtype`.
fn bytes_of((shape, dtype): (Shape, DType)) -> usize {
    let size = match dtype {
        DType::F32 | DType::U32 => 4,
        DType::U8 => 1,
    };
    shape.len() * size
}

/// The assembled graph: buffers (constants first), the logical -> buffer map, the steps.
pub(crate) struct Graph<B: NetBackend> {
    slots: Vec<Option<B::Tensor>>,
    slot_of: Vec<usize>,
    /// Number of constant buffers (the first slots).
    constants: usize,
    nodes: Vec<Node>,
    shapes: Vec<(Shape, DType)>,
}

fn busy() -> Error {
    BackendError::unsupported("graph", "an operand aliases the output buffer").into()
}

impl<B: NetBackend> Graph<B> {
    /// Number of buffers (constants and activations).
    pub fn buffers(&self) -> usize {
        self.slots.len()
    }

    /// Shape of logical tensor `id`.
    pub fn shape(&self, id: Id) -> Shape {
        self.shapes[id].0
    }

    /// Bytes of the constant buffers, of the activation buffers, and per phase (in
    /// [`Phase`] order) of the distinct activation buffers its steps write.
    pub fn buffer_bytes(&self) -> (usize, usize, [usize; 4]) {
        // Every logical tensor of a buffer has the buffer's shape and element type.
        let mut bytes = vec![0; self.slots.len()];
        for (&slot, &shape) in self.slot_of.iter().zip(&self.shapes) {
            if let Some(b) = bytes.get_mut(slot) {
                *b = bytes_of(shape);
            }
        }
        let constants = bytes[..self.constants].iter().sum();
        let activations = bytes[self.constants..].iter().sum();
        let mut written = vec![[false; 4]; bytes.len()];
        let mut phases = [0; 4];
        for node in &self.nodes {
            let (slot, p) = (self.slot_of[node.out], node.phase as usize);
            if !written[slot][p] {
                written[slot][p] = true;
                phases[p] += bytes[slot];
            }
        }
        (constants, activations, phases)
    }

    /// The tensor of logical id `id`.
    pub fn tensor(&self, id: Id) -> Result<&B::Tensor> {
        self.slots[self.slot_of[id]].as_ref().ok_or_else(busy)
    }

    /// The tensor of logical id `id`, writable (inputs).
    pub fn tensor_mut(&mut self, id: Id) -> Result<&mut B::Tensor> {
        self.slots[self.slot_of[id]].as_mut().ok_or_else(busy)
    }

    /// Runs every step; `at_phase(phase)` is called before the first step of each phase
    /// (and `at_phase(None)` after the last), e.g. to flush and read a clock.
    pub fn run(
        &mut self,
        b: &mut B,
        mut at_phase: impl FnMut(&mut B, Option<Phase>) -> Result<()>,
    ) -> Result<()> {
        let mut phase = None;
        for node in &self.nodes {
            if phase != Some(node.phase) {
                phase = Some(node.phase);
                at_phase(b, phase)?;
            }
            let o = self.slot_of[node.out];
            let mut out = self.slots[o].take().ok_or_else(busy)?;
            let slots = &self.slots;
            let slot_of = &self.slot_of;
            let get = |id: Id| slots[slot_of[id]].as_ref().ok_or_else(busy);
            let r = exec(b, &get, &node.step, &mut out);
            self.slots[o] = Some(out);
            r?;
        }
        at_phase(b, None)
    }
}

/// Runs one step on `b`, operands through `get`.
fn exec<'t, B: NetBackend>(
    b: &mut B,
    get: &impl Fn(Id) -> Result<&'t B::Tensor>,
    step: &Step,
    out: &mut B::Tensor,
) -> Result<()>
where
    B::Tensor: 't,
{
    let opt = |o: &Option<Id>| o.map(get).transpose();
    let mlp = |m: &[Id; 4]| -> Result<Mlp<'t, B::Tensor>> {
        Ok(Mlp {
            w1: get(m[0])?,
            b1: get(m[1])?,
            w2: get(m[2])?,
            b2: get(m[3])?,
        })
    };
    match step {
        Step::Conv2d(x, w, bias, p) => b.conv2d(get(*x)?, get(*w)?, opt(bias)?, out, p)?,
        Step::Depthwise2d(x, w, bias, p) => {
            b.depthwise_conv2d(get(*x)?, get(*w)?, opt(bias)?, out, p)?;
        }
        Step::Pointwise(x, w, bias, p) => b.pointwise(get(*x)?, get(*w)?, opt(bias)?, out, p)?,
        Step::Linear(x, w, bias, p) => b.linear(get(*x)?, get(*w)?, opt(bias)?, out, p)?,
        Step::GroupNorm(x, g, be, p) => b.group_norm(get(*x)?, get(*g)?, get(*be)?, out, p)?,
        Step::SqueezeExcite(x, m, p) => b.squeeze_excite(get(*x)?, mlp(m)?, out, p)?,
        Step::GlobalPool(x, p) => b.global_pool(get(*x)?, out, p)?,
        Step::Upsample2d(x, p) => b.upsample_bilinear(get(*x)?, out, p)?,
        Step::Concat([x, y]) => b.concat(&[get(*x)?, get(*y)?], out, &ConcatParams)?,
        Step::Add(x, y, p) => b.add(get(*x)?, get(*y)?, out, p)?,
        Step::Depthwise3d(x, w, bias, p) => {
            b.depthwise_conv3d(get(*x)?, get(*w)?, opt(bias)?, out, p)?;
        }
        Step::Conv3d(x, w, bias, p) => b.conv3d(get(*x)?, get(*w)?, opt(bias)?, out, p)?,
        Step::Upsample3d(x, p) => b.upsample_trilinear(get(*x)?, out, p)?,
        Step::Gather(x, j, p) => b.gather(get(*x)?, get(*j)?, out, p)?,
        Step::CbamChannel(x, m, p) => b.cbam_channel(get(*x)?, mlp(m)?, out, p)?,
        Step::CbamSpatial(x, w, bias, p) => {
            b.cbam_spatial(get(*x)?, get(*w)?, get(*bias)?, out, p)?
        }
        Step::GradEnergy(x) => b.grad_energy(get(*x)?, out, &GradEnergyParams)?,
        Step::Gate(x, p) => b.gate(get(*x)?, out, p)?,
        Step::Experts(y, g, m, p) => b.expert_mixture(get(*y)?, get(*g)?, mlp(m)?, out, p)?,
        Step::Argmax(x) => b.argmax(get(*x)?, out, &ArgmaxParams)?,
        Step::Flosp(scales, n, mask, p) => {
            // Entries past `n` repeat the last scale (valid ids) and are not passed.
            let scale = |s: &ScaleIds| -> Result<FlospScale<'t, B::Tensor>> {
                Ok(FlospScale {
                    features: get(s.features)?,
                    positions: get(s.positions)?,
                    offset: opt(&s.offset)?,
                })
            };
            let fs = [scale(&scales[0])?, scale(&scales[1])?, scale(&scales[2])?];
            b.flosp(&fs[..*n], get(*mask)?, out, p)?;
        }
        Step::ScaleFusion(x, w, bias, p) => {
            b.scale_fusion(get(*x)?, get(*w)?, get(*bias)?, out, p)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nn2d::Activation;
    use tensor::Reference;

    #[test]
    fn buffer_bytes_count_shared_buffers_once_and_per_phase() {
        // input [8, 8, 2] -> pointwise 3 -> pointwise 3 -> pointwise 3. The third output
        // takes the first's buffer back (its last reader ran); the second cannot (it is still
        // being read while the second is written).
        let mut be = Reference;
        let mut b = Builder::new(&mut be);
        let x = b.input(Shape::new(&[8, 8, 2]).unwrap());
        let w1 = b.konst(&[2, 3], &[0.5; 6]).unwrap();
        let w = b.konst(&[3, 3], &[0.25; 9]).unwrap();
        let bias = b.konst(&[3], &[0.0; 3]).unwrap();
        let p = PointwiseParams {
            act: Activation::Identity,
        };
        let y1 = b.pointwise(x, w1, Some(bias), p).unwrap();
        let y2 = b.pointwise(y1, w, Some(bias), p).unwrap();
        b.set_phase(Phase::Decoder3d);
        let y3 = b.pointwise(y2, w, Some(bias), p).unwrap();
        b.pin(y3);
        let g = b.finish().unwrap();
        let (constants, activations, phases) = g.buffer_bytes();
        assert_eq!(constants, 4 * (6 + 9 + 3));
        let (input, out) = (8 * 8 * 2 * 4, 8 * 8 * 3 * 4);
        // y3 is pinned: its own buffer; y1 and y2 one each.
        assert_eq!(activations, input + 3 * out);
        assert_eq!(phases, [2 * out, 0, 0, out]);
    }

    #[test]
    fn an_unpinned_last_value_reuses_a_released_buffer() {
        let mut be = Reference;
        let mut b = Builder::new(&mut be);
        let x = b.input(Shape::new(&[4, 4, 3]).unwrap());
        let w = b.konst(&[3, 3], &[1.0; 9]).unwrap();
        let p = PointwiseParams {
            act: Activation::Identity,
        };
        let y1 = b.pointwise(x, w, None, p).unwrap();
        let y2 = b.pointwise(y1, w, None, p).unwrap();
        let y3 = b.pointwise(y2, w, None, p).unwrap();
        let _ = y3;
        let g = b.finish().unwrap();
        let (_, activations, phases) = g.buffer_bytes();
        let t = 4 * 4 * 3 * 4;
        // The input, y1, y2; y3 writes y1's buffer again.
        assert_eq!(activations, 3 * t);
        assert_eq!(phases, [2 * t, 0, 0, 0]);
    }
}
