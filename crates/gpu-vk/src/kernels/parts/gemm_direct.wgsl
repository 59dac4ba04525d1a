// A = the row-major matrix `a [M, K]` (pointwise / linear).
fn load_a(r: u32, k: u32) -> f32 {
    return f32(a[r * p.k + k]);
}
