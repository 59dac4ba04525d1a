// `out[v, c] = x[v, c] * s[c]` (squeeze-excite and CBAM channel attention).
struct P { n: u32, c: u32 }
// @bindings x s -> out

fn each(i: u32) {
    if i >= p.n { return; }
    out[i] = out_t(f32(x[i]) * f32(s[i % p.c]));
}
