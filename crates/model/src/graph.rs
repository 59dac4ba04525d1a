//! The graph machinery: a list of seam-op steps over logical tensors, assembled once, with the
//! activations mapped onto a small set of preallocated buffers (a buffer is reused by a later
//! value of the same shape once every reader of its previous value has run), and an executor
//! that runs the steps without allocating.
//!
//! Conventions: the crate docs'; tensors channels last (`tensor` crate docs), each step one op
//! of the seam with its `output_shape` checked when the step is recorded.

use decoder::{MAX_OPERANDS, Op, Seam};
use tensor::{Backend, BackendError, DType, Result as TensorResult, Shape};

use crate::error::{Error, Result};

/// A logical tensor: a constant (weights, tables) or an activation.
pub(crate) type Id = usize;

/// Where the time goes (the paper's Table 10 columns).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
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

impl Phase {
    /// The column's name in the stage tables (`2D enc+dec`, `Lift2Cart`, ...).
    pub(crate) const fn name(self) -> &'static str {
        match self {
            Self::Enc2d => "2D enc+dec",
            Self::Lift2Cart => "Lift2Cart",
            Self::Cart2Polar => "Cart2Polar",
            Self::Decoder3d => "3D decoder",
        }
    }
}

/// A step: one op of the seam, the logical tensors it reads (in the op's operand layout), the
/// value it writes and when it runs.
#[derive(Clone, Debug)]
pub(crate) struct Node {
    pub op: Op,
    pub operands: Vec<Id>,
    pub out: Id,
    pub phase: Phase,
    /// The FLOPs of the reference's layers that this step runs composed into one (its weights
    /// their product, taken at load), counted instead of the step's own so that a frame's
    /// FLOPs stay the reference's; `None` for a step that is one layer of the reference.
    pub reference_flops: Option<u64>,
}

/// Assembles the graph: uploads constants, records steps with checked output shapes.
pub(crate) struct Builder<'b, B: Backend> {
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

impl<'b, B: Backend> Builder<'b, B> {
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

    /// Records `op` on `operands` (logical ids in the op's operand layout): the output's shape
    /// and type come from [`Op::output`], so a graph that builds runs.
    pub fn op(&mut self, op: Op, operands: &[Id]) -> Result<Id> {
        self.record(op, operands, None)
    }

    /// [`Builder::op`] for a step that runs several affine layers of the reference composed
    /// into one at load (their weights multiplied), whose FLOPs the reference counts as
    /// `reference_flops`.
    pub fn op_composed(&mut self, op: Op, operands: &[Id], reference_flops: u64) -> Result<Id> {
        self.record(op, operands, Some(reference_flops))
    }

    /// Appends the step `op` on `operands` with its output's shape, in the current phase.
    fn record(&mut self, op: Op, operands: &[Id], reference_flops: Option<u64>) -> Result<Id> {
        if operands.len() > MAX_OPERANDS {
            return Err(
                BackendError::shape(op.name(), format!("{} operands", operands.len())).into(),
            );
        }
        let mut shapes = [(Shape::from([1]), DType::F32); MAX_OPERANDS];
        for (s, &id) in shapes.iter_mut().zip(operands) {
            *s = self.shapes[id];
        }
        let (shape, dtype) = op.output(&shapes[..operands.len()])?;
        let out = self.push_id(None, shape, dtype);
        self.nodes.push(Node {
            op,
            operands: operands.to_vec(),
            out,
            phase: self.phase,
            reference_flops,
        });
        Ok(out)
    }

    /// Maps the activations onto buffers and allocates them: walking the steps in order, an
    /// output takes a free buffer of its shape and type (or a new one), and after each step
    /// every unpinned value read for the last time frees its buffer.
    pub fn finish(self) -> Result<Graph<B>> {
        let n = self.kinds.len();
        let mut last_use: Vec<Option<usize>> = vec![None; n];
        for (i, node) in self.nodes.iter().enumerate() {
            for &id in &node.operands {
                last_use[id] = Some(i);
            }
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
            let mut read = node.operands.clone();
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
    shape.len() * dtype.size()
}

/// The assembled graph: buffers (constants first), the logical -> buffer map, the steps.
pub(crate) struct Graph<B: Backend> {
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

impl<B: Backend> Graph<B> {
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

    /// The bytes of the largest intermediate one step holds whole ([`Op::scratch_elements`]),
    /// which the backend keeps beside the buffers.
    pub fn scratch_bytes(&self) -> usize {
        let shape = |id: Id| self.shapes[id].0;
        let steps = self.nodes.iter().map(|n| {
            let operands: Vec<Shape> = n.operands.iter().map(|&id| shape(id)).collect();
            n.op.scratch_elements(&operands, shape(n.out)) * DType::F32.size()
        });
        steps.max().unwrap_or(0)
    }

    /// The FLOPs ([`Op::flops`], with those folded into the step's weights) and the
    /// compulsory bytes ([`Op::traffic_bytes`]) of the steps of each phase, in [`Phase`]
    /// order.
    pub fn work(&self) -> [(u64, u64); 4] {
        let mut work = [(0, 0); 4];
        for node in &self.nodes {
            let (flops, bytes) = self.node_work(node);
            let w = &mut work[node.phase as usize];
            w.0 += flops;
            w.1 += bytes;
        }
        work
    }

    /// The FLOPs and the compulsory bytes of one step.
    fn node_work(&self, node: &Node) -> (u64, u64) {
        let mut operands = [(Shape::from([1]), DType::F32); MAX_OPERANDS];
        let mut shapes = [Shape::from([1]); MAX_OPERANDS];
        for ((o, s), &id) in operands.iter_mut().zip(&mut shapes).zip(&node.operands) {
            *o = self.shapes[id];
            *s = o.0;
        }
        let n = node.operands.len();
        let out = self.shapes[node.out];
        (
            node.reference_flops
                .unwrap_or_else(|| node.op.flops(&shapes[..n], out.0)),
            Op::traffic_bytes(&operands[..n], out),
        )
    }

    /// The tensor of logical id `id`.
    pub fn tensor(&self, id: Id) -> Result<&B::Tensor> {
        self.slots[self.slot_of[id]].as_ref().ok_or_else(busy)
    }

    /// The tensor of logical id `id`, writable (inputs).
    pub fn tensor_mut(&mut self, id: Id) -> Result<&mut B::Tensor> {
        self.slots[self.slot_of[id]].as_mut().ok_or_else(busy)
    }
}

impl<B: Seam> Graph<B> {
    /// Runs one step through [`Op::run`] (the dispatch the conformance suite runs), its
    /// operands gathered on the stack.
    fn exec(&self, b: &mut B, node: &Node, out: &mut B::Tensor) -> Result<()> {
        let get = |id: Id| self.slots[self.slot_of[id]].as_ref().ok_or_else(busy);
        let first = get(node.operands[0])?;
        let mut refs = [first; MAX_OPERANDS];
        for (r, &id) in refs.iter_mut().zip(&node.operands) {
            *r = get(id)?;
        }
        Ok(node.op.run(b, &refs[..node.operands.len()], out)?)
    }

    /// Runs step `i` through [`Graph::exec`], its output buffer taken out while it runs.
    fn step(&mut self, b: &mut B, i: usize) -> Result<()> {
        let node = &self.nodes[i];
        let o = self.slot_of[node.out];
        let mut out = self.slots[o].take().ok_or_else(busy)?;
        let r = self.exec(b, node, &mut out);
        self.slots[o] = Some(out);
        r
    }

    /// Runs every step, flushing after each, and adds each step's wall time in ms to
    /// `times[(phase, op name)]` with its call count and FLOPs: where a frame's time goes, op
    /// by op.
    pub fn run_profiled(
        &mut self,
        b: &mut B,
        times: &mut std::collections::BTreeMap<(Phase, &'static str), (usize, f64, u64)>,
    ) -> Result<()> {
        for i in 0..self.nodes.len() {
            let start = std::time::Instant::now();
            self.step(b, i)?;
            b.flush()?;
            let ms = start.elapsed().as_secs_f64() * 1e3;
            let node = &self.nodes[i];
            let (flops, _) = self.node_work(node);
            let t = times.entry((node.phase, node.op.name())).or_default();
            *t = (t.0 + 1, t.1 + ms, t.2 + flops);
        }
        Ok(())
    }

    /// Runs every step; `at_phase(phase)` is called before the first step of each phase
    /// (and `at_phase(None)` after the last), e.g. to flush and read a clock.
    pub fn run(
        &mut self,
        b: &mut B,
        mut at_phase: impl FnMut(&mut B, Option<Phase>) -> Result<()>,
    ) -> Result<()> {
        let mut phase = None;
        for i in 0..self.nodes.len() {
            if phase != Some(self.nodes[i].phase) {
                phase = Some(self.nodes[i].phase);
                at_phase(b, phase)?;
            }
            self.step(b, i)?;
        }
        at_phase(b, None)
    }
}

/// A backend that only records shapes: an upload keeps no data and an allocation takes no
/// memory, so the builder run on it gives a network's exact buffer plan without allocating it.
/// It cannot run ops or download.
pub(crate) struct Plan;

fn planned() -> BackendError {
    BackendError::unsupported("plan", "a shape-only plan holds no data")
}

impl Backend for Plan {
    type Tensor = (Shape, DType);

    fn name(&self) -> &str {
        "plan"
    }
    fn alloc(&mut self, dtype: DType, shape: Shape) -> TensorResult<Self::Tensor> {
        Ok((shape, dtype))
    }
    fn upload_f32(&mut self, shape: Shape, data: &[f32]) -> TensorResult<Self::Tensor> {
        expect_len(shape, data.len())?;
        Ok((shape, DType::F32))
    }
    fn upload_u32(&mut self, shape: Shape, data: &[u32]) -> TensorResult<Self::Tensor> {
        expect_len(shape, data.len())?;
        Ok((shape, DType::U32))
    }
    fn write_f32(&mut self, _: &mut Self::Tensor, _: &[f32]) -> TensorResult<()> {
        Err(planned())
    }
    fn download_f32(&mut self, _: &Self::Tensor, _: &mut [f32]) -> TensorResult<()> {
        Err(planned())
    }
    fn download_u32(&mut self, _: &Self::Tensor, _: &mut [u32]) -> TensorResult<()> {
        Err(planned())
    }
    fn download_u8(&mut self, _: &Self::Tensor, _: &mut [u8]) -> TensorResult<()> {
        Err(planned())
    }
    fn shape(&self, t: &Self::Tensor) -> Shape {
        t.0
    }
    fn dtype(&self, t: &Self::Tensor) -> DType {
        t.1
    }
    fn flush(&mut self) -> TensorResult<()> {
        Ok(())
    }
}

fn expect_len(shape: Shape, found: usize) -> TensorResult<()> {
    if found == shape.len() {
        Ok(())
    } else {
        Err(BackendError::Length { shape, len: found })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nn2d::{Activation, PointwiseParams};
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
        let y1 = b.op(Op::Pointwise(p, true), &[x, w1, bias]).unwrap();
        let y2 = b.op(Op::Pointwise(p, true), &[y1, w, bias]).unwrap();
        b.set_phase(Phase::Decoder3d);
        let y3 = b.op(Op::Pointwise(p, true), &[y2, w, bias]).unwrap();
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
        let y1 = b.op(Op::Pointwise(p, false), &[x, w]).unwrap();
        let y2 = b.op(Op::Pointwise(p, false), &[y1, w]).unwrap();
        let y3 = b.op(Op::Pointwise(p, false), &[y2, w]).unwrap();
        let _ = y3;
        let g = b.finish().unwrap();
        let (_, activations, phases) = g.buffer_bytes();
        let t = 4 * 4 * 3 * 4;
        // The input, y1, y2; y3 writes y1's buffer again.
        assert_eq!(activations, 3 * t);
        assert_eq!(phases, [2 * t, 0, 0, 0]);
    }
}
