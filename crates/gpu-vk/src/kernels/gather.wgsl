// `out[v, c] = src[index[v], c]`, zero where the index is out of range (u32::MAX = none).
struct P { n: u32, c: u32, src_positions: u32 }
// @bindings src index:u32 -> out

fn each(i: u32) {
    if i >= p.n { return; }
    let c = i % p.c;
    let j = index[i / p.c];
    var v = 0.0;
    if j < p.src_positions { v = f32(src[j * p.c + c]); }
    out[i] = out_t(v);
}
