//! [`Checked`]: an op's params, carried into a backend after its operands were checked.

use core::ops::Deref;

/// The params `P` of one op call whose operand shapes and element types were checked against
/// the op's rule (`decoder::Op::run` checks them, then calls the backend with a `Checked`).
///
/// Backends compute from the operands without checking them again: an op method taking a
/// `Checked` may rely on every operand having the shape and element type the rule names (the
/// CPU kernels read with unchecked SIMD loads). The only safe way to make one is to run the op
/// through `decoder::Op::run`; it derefs to `P`. It is neither `Clone` nor `Copy`, so a backend
/// cannot keep one for other operands.
#[derive(Debug)]
pub struct Checked<P>(P);

impl<P> Checked<P> {
    /// Wraps `p` for a call whose operands are known to pass the op's rule.
    ///
    /// # Safety
    /// The operands the backend method receives with this value must have exactly the shapes
    /// and element types the op's rule (its params' `output_shape` and `decoder::Op::output`)
    /// accepts, the output included; a backend may read out of bounds otherwise.
    pub const unsafe fn assume(p: P) -> Self {
        Self(p)
    }
}

impl<P> Deref for Checked<P> {
    type Target = P;

    fn deref(&self) -> &P {
        &self.0
    }
}
