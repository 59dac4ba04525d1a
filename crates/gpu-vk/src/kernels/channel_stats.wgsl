// CBAM spatial, stage 1: `m[v] = (mean_c x[v, c], max_c x[v, c])`.
struct P { positions: u32, c: u32 }
// @bindings x -> m

fn each(v: u32) {
    if v >= p.positions { return; }
    var s = 0.0;
    var mx = f32(x[v * p.c]);
    for (var c = 0u; c < p.c; c++) {
        let e = f32(x[v * p.c + c]);
        s += e;
        mx = max(mx, e);
    }
    m[2u * v] = m_t(s / f32(p.c));
    m[2u * v + 1u] = m_t(mx);
}
