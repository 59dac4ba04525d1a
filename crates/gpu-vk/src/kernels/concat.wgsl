// One input of a channel concat: `out[v, off + c] = x[v, c]` for `c < cx`, `out` has `co`
// channels.
struct P { n: u32, cx: u32, co: u32, off: u32 }
// @bindings x -> out

fn each(i: u32) {
    if i >= p.n { return; }
    let c = i % p.cx;
    let v = i / p.cx;
    out[v * p.co + p.off + c] = out_t(x[i]);
}
