// `out[v, c] = src[index[v], c]`, zero where the index is out of range (u32::MAX = none).
struct P { n: u32, c: u32, src_positions: u32 }
var<immediate> p: P;

@group(0) @binding(0) var<storage, read> src: array<f32>;
@group(0) @binding(1) var<storage, read> index: array<u32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

fn each(i: u32) {
    if i >= p.n { return; }
    let c = i % p.c;
    let j = index[i / p.c];
    var v = 0.0;
    if j < p.src_positions { v = src[j * p.c + c]; }
    out[i] = v;
}
