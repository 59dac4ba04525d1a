//! Load-time weight conversion from PyTorch layouts to the seam's (crate docs): one copy, once.

use alloc::vec;
use alloc::vec::Vec;

use crate::error::{BackendError, Result};

fn check(op: &'static str, len: usize, dims: &[usize]) -> Result<()> {
    let want: usize = dims.iter().product();
    if len == want {
        Ok(())
    } else {
        Err(BackendError::shape(
            op,
            alloc::format!("{len} elements for PyTorch dims {dims:?}"),
        ))
    }
}

/// Dense conv weights `[Cout, Cin, K...]` (PyTorch, any number of kernel axes) to
/// `[K..., Cin, Cout]`.
pub fn conv_weight_from_torch(
    w: &[f32],
    cout: usize,
    cin: usize,
    kernel: &[usize],
) -> Result<Vec<f32>> {
    let taps: usize = kernel.iter().product();
    check("conv_weight_from_torch", w.len(), &[cout, cin, taps])?;
    let mut out = vec![0.0; w.len()];
    for o in 0..cout {
        for i in 0..cin {
            for t in 0..taps {
                out[(t * cin + i) * cout + o] = w[(o * cin + i) * taps + t];
            }
        }
    }
    Ok(out)
}

/// Depthwise conv weights `[C, 1, K...]` (PyTorch, `groups = C`) to `[K..., C]`.
pub fn depthwise_weight_from_torch(w: &[f32], c: usize, kernel: &[usize]) -> Result<Vec<f32>> {
    let taps: usize = kernel.iter().product();
    check("depthwise_weight_from_torch", w.len(), &[c, taps])?;
    let mut out = vec![0.0; w.len()];
    for ch in 0..c {
        for t in 0..taps {
            out[t * c + ch] = w[ch * taps + t];
        }
    }
    Ok(out)
}

/// Linear (and 1x1 / 1x1x1 conv) weights `[Out, In]` (PyTorch) to `[In, Out]`.
pub fn linear_weight_from_torch(
    w: &[f32],
    out_features: usize,
    in_features: usize,
) -> Result<Vec<f32>> {
    conv_weight_from_torch(w, out_features, in_features, &[])
}
