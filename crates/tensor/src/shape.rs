//! Shapes and element types.

use core::fmt;

use crate::error::{BackendError, Result};

/// Element type of a tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DType {
    /// 32-bit float: features, weights, sample positions.
    F32,
    /// 32-bit unsigned integer: gather indices (`J`), FoV masks (0 or 1).
    U32,
    /// 8-bit unsigned integer: labels (the argmax output).
    U8,
}

impl DType {
    /// Size of one element in bytes.
    pub fn size(self) -> usize {
        match self {
            Self::F32 | Self::U32 => 4,
            Self::U8 => 1,
        }
    }
}

impl fmt::Display for DType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::F32 => "f32",
            Self::U32 => "u32",
            Self::U8 => "u8",
        })
    }
}

/// The dimensions of a tensor, rank 1 to [`Shape::MAX_RANK`], row-major with the last axis
/// contiguous (channels last; see the crate docs).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Shape {
    dims: [usize; Shape::MAX_RANK],
    rank: u8,
}

impl Shape {
    /// The largest rank (dense conv3d weights `[KX, KY, KZ, Cin, Cout]` have 5).
    pub const MAX_RANK: usize = 6;

    /// The shape of `dims`; rank 1 to [`Shape::MAX_RANK`].
    pub fn new(dims: &[usize]) -> Result<Self> {
        if dims.is_empty() || dims.len() > Self::MAX_RANK {
            return Err(BackendError::shape(
                "shape",
                alloc::format!("rank {} is not in 1..={}", dims.len(), Self::MAX_RANK),
            ));
        }
        let mut d = [1; Self::MAX_RANK];
        d[..dims.len()].copy_from_slice(dims);
        Ok(Self {
            dims: d,
            rank: dims.len() as u8,
        })
    }

    /// A 2D feature map `[H, W, C]`.
    pub fn hwc(h: usize, w: usize, c: usize) -> Self {
        Self::from([h, w, c])
    }

    /// A 3D volume `[X, Y, Z, C]`.
    pub fn xyzc(x: usize, y: usize, z: usize, c: usize) -> Self {
        Self::from([x, y, z, c])
    }

    /// The dimensions.
    pub fn dims(&self) -> &[usize] {
        &self.dims[..self.rank as usize]
    }

    /// Number of axes.
    pub fn rank(&self) -> usize {
        self.rank as usize
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.dims().iter().product()
    }

    /// Whether the tensor has no element.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The last (channel) axis.
    pub fn channels(&self) -> usize {
        self.dims[self.rank as usize - 1]
    }

    /// All axes but the last (the spatial axes of a feature map or volume).
    pub fn spatial(&self) -> &[usize] {
        &self.dims[..self.rank as usize - 1]
    }

    /// Number of positions (pixels, voxels): the product of [`Shape::spatial`].
    pub fn positions(&self) -> usize {
        self.spatial().iter().product()
    }

    /// This shape with the last axis replaced by `c`.
    pub fn with_channels(&self, c: usize) -> Self {
        let mut s = *self;
        s.dims[s.rank as usize - 1] = c;
        s
    }

    /// This shape without its last axis (a label volume of a score volume); rank >= 2.
    pub fn without_channels(&self) -> Result<Self> {
        Self::new(self.spatial())
    }
}

impl<const N: usize> From<[usize; N]> for Shape {
    /// # Panics
    /// If `N` is 0 or above [`Shape::MAX_RANK`] (a programming error, caught at the first run).
    fn from(dims: [usize; N]) -> Self {
        match Self::new(&dims) {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        }
    }
}

impl fmt::Debug for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

impl fmt::Display for Shape {
    /// `[d0, d1, ...]`, or `d0xd1x...` with the alternate flag `{:#}`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let sep = if f.alternate() { "x" } else { ", " };
        if !f.alternate() {
            f.write_str("[")?;
        }
        for (i, d) in self.dims().iter().enumerate() {
            if i > 0 {
                f.write_str(sep)?;
            }
            write!(f, "{d}")?;
        }
        if !f.alternate() {
            f.write_str("]")?;
        }
        Ok(())
    }
}

/// Output length of a convolution along one axis (PyTorch's formula, dilation 1):
/// `(input + 2 padding - kernel) / stride + 1`, or `None` when the kernel does not fit or the
/// stride is 0.
pub fn conv_output_len(
    input: usize,
    kernel: usize,
    stride: usize,
    padding: usize,
) -> Option<usize> {
    let padded = input + 2 * padding;
    if stride == 0 || kernel == 0 || padded < kernel {
        return None;
    }
    Some((padded - kernel) / stride + 1)
}

/// `Ok` when `got == want`, else a [`BackendError::Shape`] of `op` naming the operand `what`.
pub fn expect_shape(op: &'static str, what: &str, got: Shape, want: Shape) -> Result<()> {
    if got == want {
        Ok(())
    } else {
        Err(BackendError::shape(
            op,
            alloc::format!("{what} is {got}, expected {want}"),
        ))
    }
}
