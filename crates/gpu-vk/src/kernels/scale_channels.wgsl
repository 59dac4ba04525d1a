// `out[v, c] = x[v, c] * s[c]` (squeeze-excite and CBAM channel attention).
struct P { n: u32, c: u32 }
var<immediate> p: P;

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> s: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

fn each(i: u32) {
    if i >= p.n { return; }
    out[i] = x[i] * s[i % p.c];
}
