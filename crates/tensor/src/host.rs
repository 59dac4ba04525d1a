//! Host-memory tensors, shared by the [`Reference`] oracle and the CPU backend.

use alloc::vec;
use alloc::vec::Vec;

use crate::aligned::AlignedF32;
use crate::backend::Backend;
use crate::error::{BackendError, Result};
use crate::shape::{DType, Shape};

/// The elements of a [`HostTensor`].
#[derive(Clone, Debug, PartialEq)]
pub enum HostData {
    /// `f32` elements, starting a cache line (so the CPU kernels' vector loads of rows of 16
    /// floats and more do not straddle lines).
    F32(AlignedF32),
    /// `u32` elements.
    U32(Vec<u32>),
    /// `u8` elements.
    U8(Vec<u8>),
}

/// A tensor in host memory: a shape and its row-major elements.
#[derive(Clone, Debug, PartialEq)]
pub struct HostTensor {
    shape: Shape,
    data: HostData,
}

fn check_len(shape: Shape, len: usize) -> Result<()> {
    if shape.len() == len {
        Ok(())
    } else {
        Err(BackendError::Length { shape, len })
    }
}

impl HostTensor {
    /// A zero tensor.
    pub fn zeros(dtype: DType, shape: Shape) -> Self {
        let n = shape.len();
        let data = match dtype {
            DType::F32 => HostData::F32(AlignedF32::zeros(n)),
            DType::U32 => HostData::U32(vec![0; n]),
            DType::U8 => HostData::U8(vec![0; n]),
        };
        Self { shape, data }
    }

    /// An `f32` tensor holding a copy of `data`.
    pub fn from_f32(shape: Shape, data: &[f32]) -> Result<Self> {
        check_len(shape, data.len())?;
        Ok(Self {
            shape,
            data: HostData::F32(AlignedF32::from_slice(data)),
        })
    }

    /// A `u32` tensor holding a copy of `data`.
    pub fn from_u32(shape: Shape, data: &[u32]) -> Result<Self> {
        check_len(shape, data.len())?;
        Ok(Self {
            shape,
            data: HostData::U32(data.to_vec()),
        })
    }

    /// The shape.
    pub fn shape(&self) -> Shape {
        self.shape
    }

    /// The element type.
    pub fn dtype(&self) -> DType {
        match self.data {
            HostData::F32(_) => DType::F32,
            HostData::U32(_) => DType::U32,
            HostData::U8(_) => DType::U8,
        }
    }

    fn wrong(&self, op: &'static str, expected: DType) -> BackendError {
        BackendError::DType {
            op,
            expected,
            found: self.dtype(),
        }
    }

    /// The `f32` elements (`op` names the caller in the error).
    pub fn f32(&self, op: &'static str) -> Result<&[f32]> {
        match &self.data {
            HostData::F32(v) => Ok(v),
            _ => Err(self.wrong(op, DType::F32)),
        }
    }

    /// The `f32` data of an optional operand (e.g. a bias), `None` when absent.
    pub fn opt_f32<'a>(t: Option<&'a HostTensor>, op: &'static str) -> Result<Option<&'a [f32]>> {
        t.map(|t| t.f32(op)).transpose()
    }

    /// The `f32` elements, mutable.
    pub fn f32_mut(&mut self, op: &'static str) -> Result<&mut [f32]> {
        let wrong = self.wrong(op, DType::F32);
        match &mut self.data {
            HostData::F32(v) => Ok(v),
            _ => Err(wrong),
        }
    }

    /// The `u32` elements.
    pub fn u32(&self, op: &'static str) -> Result<&[u32]> {
        match &self.data {
            HostData::U32(v) => Ok(v),
            _ => Err(self.wrong(op, DType::U32)),
        }
    }

    /// The `u8` elements, mutable.
    pub fn u8_mut(&mut self, op: &'static str) -> Result<&mut [u8]> {
        let wrong = self.wrong(op, DType::U8);
        match &mut self.data {
            HostData::U8(v) => Ok(v),
            _ => Err(wrong),
        }
    }

    /// Overwrites the `f32` elements with `data`.
    pub fn write_f32(&mut self, data: &[f32]) -> Result<()> {
        check_len(self.shape, data.len())?;
        self.f32_mut("write_f32")?.copy_from_slice(data);
        Ok(())
    }

    /// Copies the `f32` elements into `out`.
    pub fn read_f32(&self, out: &mut [f32]) -> Result<()> {
        check_len(self.shape, out.len())?;
        out.copy_from_slice(self.f32("download_f32")?);
        Ok(())
    }

    /// Copies the `u32` elements into `out`.
    pub fn read_u32(&self, out: &mut [u32]) -> Result<()> {
        check_len(self.shape, out.len())?;
        out.copy_from_slice(self.u32("download_u32")?);
        Ok(())
    }

    /// Copies the `u8` elements into `out`.
    pub fn read_u8(&self, out: &mut [u8]) -> Result<()> {
        check_len(self.shape, out.len())?;
        match &self.data {
            HostData::U8(v) => out.copy_from_slice(v),
            _ => return Err(self.wrong("download_u8", DType::U8)),
        }
        Ok(())
    }
}

/// The oracle: every op as plain loops, obviously right, accumulating in `f64` where order
/// matters. Its op implementations live beside each op trait (`nn2d::reference`,
/// `decoder::reference`, `decoder::flosp::reference`) as functions on slices.
#[derive(Clone, Copy, Debug, Default)]
pub struct Reference;

/// A backend whose tensors live in host memory as [`HostTensor`]s and whose ops run at the
/// call: the whole [`Backend`] (allocation, upload, download, a no-op flush) follows from its
/// name.
pub trait HostBackend {
    /// A short name for tables and logs.
    fn host_name(&self) -> &str;
}

impl<H: HostBackend> Backend for H {
    type Tensor = HostTensor;

    fn name(&self) -> &str {
        self.host_name()
    }
    fn alloc(&mut self, dtype: DType, shape: Shape) -> Result<HostTensor> {
        Ok(HostTensor::zeros(dtype, shape))
    }
    fn upload_f32(&mut self, shape: Shape, data: &[f32]) -> Result<HostTensor> {
        HostTensor::from_f32(shape, data)
    }
    fn upload_u32(&mut self, shape: Shape, data: &[u32]) -> Result<HostTensor> {
        HostTensor::from_u32(shape, data)
    }
    fn write_f32(&mut self, t: &mut HostTensor, data: &[f32]) -> Result<()> {
        t.write_f32(data)
    }
    fn download_f32(&mut self, t: &HostTensor, out: &mut [f32]) -> Result<()> {
        t.read_f32(out)
    }
    fn download_u32(&mut self, t: &HostTensor, out: &mut [u32]) -> Result<()> {
        t.read_u32(out)
    }
    fn download_u8(&mut self, t: &HostTensor, out: &mut [u8]) -> Result<()> {
        t.read_u8(out)
    }
    fn shape(&self, t: &HostTensor) -> Shape {
        t.shape()
    }
    fn dtype(&self, t: &HostTensor) -> DType {
        t.dtype()
    }
    fn flush(&mut self) -> Result<()> {
        Ok(())
    }
}

impl HostBackend for Reference {
    fn host_name(&self) -> &str {
        "reference"
    }
}
