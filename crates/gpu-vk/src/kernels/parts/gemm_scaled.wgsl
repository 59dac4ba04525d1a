// A = the row-major matrix `a [M, K]` with column k scaled by `gate[k]` (squeeze-excite's
// channel scale, applied as the tile loads, before the projection).
fn load_a(r: u32, k: u32) -> f32 {
    return f32(a[r * p.k + k]) * f32(gate[k]);
}
