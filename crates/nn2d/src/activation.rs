//! Activation functions (fused into the ops that take one).

/// An elementwise activation, applied after bias / normalisation.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum Activation {
    /// `x`.
    #[default]
    Identity,
    /// `max(x, 0)`.
    Relu,
    /// `x` for `x >= 0`, `slope * x` otherwise (PyTorch default slope 0.01).
    LeakyRelu(f32),
    /// `x * sigmoid(x)` (swish).
    Silu,
    /// `0.5 x (1 + erf(x / sqrt 2))`: the exact GELU, PyTorch's default (`approximate='none'`).
    Gelu,
    /// `1 / (1 + exp(-x))`.
    Sigmoid,
}

impl Activation {
    /// The definition, in `f64` (the reference's).
    pub fn apply(self, x: f64) -> f64 {
        match self {
            Self::Identity => x,
            Self::Relu => x.max(0.0),
            Self::LeakyRelu(slope) => {
                if x >= 0.0 {
                    x
                } else {
                    f64::from(slope) * x
                }
            }
            Self::Silu => x / (1.0 + libm::exp(-x)),
            Self::Gelu => 0.5 * x * libm::erfc(-x * core::f64::consts::FRAC_1_SQRT_2),
            Self::Sigmoid => 1.0 / (1.0 + libm::exp(-x)),
        }
    }
}
