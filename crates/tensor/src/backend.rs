//! The [`Backend`] trait: memory and synchronisation; the ops extend it in their own crates.

use alloc::vec;
use alloc::vec::Vec;

use crate::error::Result;
use crate::shape::{DType, Shape};

/// A place where tensors live and ops run: the base of the seam.
///
/// Tensors are backend-owned handles ([`Backend::Tensor`]): a GPU backend keeps them on the
/// device and may only *record* each op, submitting the whole graph as one command buffer at
/// [`Backend::flush`] or at the first download. The CPU backends run each op at the call.
///
/// Contract for every op method of the op traits (`nn2d::Ops2d`, `decoder::Ops3d`,
/// `decoder::flosp::LiftOps`), which `decoder::Op::run` calls:
/// - inputs are `&Self::Tensor`, the output is a caller-allocated `&mut Self::Tensor` of the
///   shape `decoder::Op::output` computes, so a steady-state graph allocates nothing; the op
///   overwrites the whole output, and never reads it;
/// - the params arrive as [`crate::Checked`]: shapes and element types were checked once,
///   before the call, so a backend computes only; a recording backend reports device errors at
///   the call or at the next flush;
/// - results agree with the reference oracle within the op's named tolerance, widened by a
///   few units of [`Backend::storage_roundoff`] for a backend that stores tensors rounded.
///
/// Dropping a tensor releases it; a recording backend must keep its memory alive until the
/// work that uses it has finished.
pub trait Backend {
    /// A tensor handle of this backend.
    type Tensor;

    /// A short name for tables and logs (`reference`, `cpu`, `vulkan`).
    fn name(&self) -> &str;

    /// A new tensor of `shape`, every element zero.
    fn alloc(&mut self, dtype: DType, shape: Shape) -> Result<Self::Tensor>;

    /// A new `f32` tensor of `shape` holding `data` (row-major, `shape.len()` elements).
    fn upload_f32(&mut self, shape: Shape, data: &[f32]) -> Result<Self::Tensor>;

    /// A new `u32` tensor of `shape` holding `data` (row-major, `shape.len()` elements).
    fn upload_u32(&mut self, shape: Shape, data: &[u32]) -> Result<Self::Tensor>;

    /// Overwrites the `f32` tensor `t` with `data` (the next frame's input, without allocating).
    fn write_f32(&mut self, t: &mut Self::Tensor, data: &[f32]) -> Result<()>;

    /// Copies the `f32` tensor `t` into `out` (`shape.len()` elements), after all recorded work
    /// has finished (blocking).
    fn download_f32(&mut self, t: &Self::Tensor, out: &mut [f32]) -> Result<()>;

    /// Copies the `u32` tensor `t` into `out`, after all recorded work has finished (blocking).
    fn download_u32(&mut self, t: &Self::Tensor, out: &mut [u32]) -> Result<()>;

    /// Copies the `u8` tensor `t` into `out`, after all recorded work has finished (blocking).
    fn download_u8(&mut self, t: &Self::Tensor, out: &mut [u8]) -> Result<()>;

    /// The shape of `t`.
    fn shape(&self, t: &Self::Tensor) -> Shape;

    /// The element type of `t`.
    fn dtype(&self, t: &Self::Tensor) -> DType;

    /// Submits all recorded work and waits for it (a no-op for backends that run at the call).
    fn flush(&mut self) -> Result<()>;

    /// The unit roundoff with which the tensors that ops write are stored: 0 when they hold
    /// exact `f32` values (the default), `2^-11` for a backend that stores them as IEEE half.
    fn storage_roundoff(&self) -> f64 {
        0.0
    }

    /// [`Backend::download_f32`] into a new vector.
    fn to_vec_f32(&mut self, t: &Self::Tensor) -> Result<Vec<f32>> {
        let mut v = vec![0.0; self.shape(t).len()];
        self.download_f32(t, &mut v)?;
        Ok(v)
    }

    /// [`Backend::download_u8`] into a new vector.
    fn to_vec_u8(&mut self, t: &Self::Tensor) -> Result<Vec<u8>> {
        let mut v = vec![0; self.shape(t).len()];
        self.download_u8(t, &mut v)?;
        Ok(v)
    }
}
