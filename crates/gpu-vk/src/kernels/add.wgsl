// `out = act(a + b)`, elementwise.
struct P { n: u32, act: u32, slope: f32 }
var<immediate> p: P;

@group(0) @binding(0) var<storage, read> a: array<f32>;
@group(0) @binding(1) var<storage, read> b: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

fn each(i: u32) {
    if i >= p.n { return; }
    out[i] = act(a[i] + b[i], p.act, p.slope);
}
