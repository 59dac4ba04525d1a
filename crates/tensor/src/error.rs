//! The error type of every backend call.

use alloc::string::String;
use core::fmt;

use crate::shape::{DType, Shape};

/// Result of a backend call.
pub type Result<T, E = BackendError> = core::result::Result<T, E>;

/// Why a backend call failed. Shape and type errors are the caller's; the others come from the
/// backend (a caller may turn [`BackendError::Unavailable`] into a CPU fallback).
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum BackendError {
    /// Shapes of the operands (or a params struct) disagree.
    Shape {
        /// The op (method name) that refused.
        op: &'static str,
        /// What disagrees, with the shapes.
        detail: String,
    },
    /// An operand has the wrong element type.
    DType {
        /// The op (method name) that refused.
        op: &'static str,
        /// The element type the op needs.
        expected: DType,
        /// The element type it got.
        found: DType,
    },
    /// A host buffer's length does not match the tensor.
    Length {
        /// The tensor's shape.
        shape: Shape,
        /// The host buffer's length in elements.
        len: usize,
    },
    /// The backend does not implement this op or parameter combination.
    Unsupported {
        /// The op (method name).
        op: &'static str,
        /// What is missing.
        detail: String,
    },
    /// The backend ran out of (device or host) memory.
    OutOfMemory {
        /// The allocation that failed, in bytes.
        bytes: usize,
    },
    /// The backend cannot run here (no Vulkan loader, no device): fall back to another one.
    Unavailable(String),
    /// The device was lost; tensors of this backend are gone.
    DeviceLost(String),
    /// Any other driver or device error.
    Device(String),
}

impl BackendError {
    /// A [`BackendError::Shape`] of `op`.
    pub fn shape(op: &'static str, detail: impl Into<String>) -> Self {
        Self::Shape {
            op,
            detail: detail.into(),
        }
    }

    /// A [`BackendError::Unsupported`] of `op`.
    pub fn unsupported(op: &'static str, detail: impl Into<String>) -> Self {
        Self::Unsupported {
            op,
            detail: detail.into(),
        }
    }
}

impl fmt::Display for BackendError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Shape { op, detail } => write!(f, "{op}: shape mismatch: {detail}"),
            Self::DType {
                op,
                expected,
                found,
            } => write!(f, "{op}: expected a {expected} tensor, got {found}"),
            Self::Length { shape, len } => {
                write!(
                    f,
                    "host buffer of {len} elements for a tensor of shape {shape}"
                )
            }
            Self::Unsupported { op, detail } => write!(f, "{op}: unsupported: {detail}"),
            Self::OutOfMemory { bytes } => write!(f, "out of memory allocating {bytes} bytes"),
            Self::Unavailable(why) => write!(f, "backend unavailable: {why}"),
            Self::DeviceLost(why) => write!(f, "device lost: {why}"),
            Self::Device(why) => write!(f, "device error: {why}"),
        }
    }
}

impl core::error::Error for BackendError {}
