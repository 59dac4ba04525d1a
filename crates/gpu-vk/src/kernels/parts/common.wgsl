// Shared by every kernel (prepended by `kernels::compose`): activations, linear workgroup index.

const ACT_IDENTITY: u32 = 0u;
const ACT_RELU: u32 = 1u;
const ACT_LEAKY_RELU: u32 = 2u;
const ACT_SILU: u32 = 3u;
const ACT_GELU: u32 = 4u;
const ACT_SIGMOID: u32 = 5u;

// erfc(z), Numerical Recipes' `erfcc` (Chebyshev fit, fractional error < 1.2e-7 everywhere).
fn erfc_f32(z: f32) -> f32 {
    let a = abs(z);
    let t = 1.0 / (1.0 + 0.5 * a);
    let poly = -1.26551223 + t * (1.00002368 + t * (0.37409196 + t * (0.09678418
        + t * (-0.18628806 + t * (0.27886807 + t * (-1.13520398 + t * (1.48851587
        + t * (-0.82215223 + t * 0.17087277))))))));
    let r = t * exp(-a * a + poly);
    return select(2.0 - r, r, z >= 0.0);
}

fn sigmoid(x: f32) -> f32 {
    return 1.0 / (1.0 + exp(-x));
}

// The activation `kind` (ACT_*) with LeakyReLU's `slope`.
fn act(x: f32, kind: u32, slope: f32) -> f32 {
    switch kind {
        case 1u: { return max(x, 0.0); }
        case 2u: { return select(slope * x, x, x >= 0.0); }
        case 3u: { return x / (1.0 + exp(-x)); }
        case 4u: { return 0.5 * x * erfc_f32(-x * 0.70710678118654752); }
        case 5u: { return sigmoid(x); }
        default: { return x; }
    }
}

// The linear thread index of a 1D launch spread over a 2D grid of 256-thread workgroups
// (`groups_1d` on the host), so that launches past 65535 workgroups still fit.
fn linear_id(wid: vec3<u32>, nwg: vec3<u32>, li: u32) -> u32 {
    return (wid.y * nwg.x + wid.x) * 256u + li;
}
