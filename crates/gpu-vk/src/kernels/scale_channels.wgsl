// `out[v, c] = x[v, c] * s[c]` (squeeze-excite and CBAM channel attention).
struct P { n: u32, c: u32 }
// @bindings x s -> out

fn each(i: u32) {
    if i >= p.n { return; }
    out[i] = x[i] * s[i % p.c];
}
