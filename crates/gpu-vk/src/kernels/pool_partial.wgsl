// Global pooling, stage 1: `part[k, c]` = sum (mode 0) or max (mode 1) of `x[v, c]` over the
// positions `v` of chunk `k` (`chunk` positions each).
struct P { positions: u32, c: u32, chunk: u32, chunks: u32, mode: u32 }
// @bindings x -> part

fn each(i: u32) {
    if i >= p.chunks * p.c { return; }
    let c = i % p.c;
    let k = i / p.c;
    let v0 = k * p.chunk;
    let v1 = min(v0 + p.chunk, p.positions);
    var acc = select(0.0, f32(x[v0 * p.c + c]), p.mode == 1u);
    for (var v = v0; v < v1; v++) {
        let e = f32(x[v * p.c + c]);
        acc = select(acc + e, max(acc, e), p.mode == 1u);
    }
    part[i] = part_t(acc);
}
