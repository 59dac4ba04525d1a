// `out = act(a + b)`, elementwise.
struct P { n: u32, act: u32, slope: f32 }
// @bindings a b -> out

fn each(i: u32) {
    if i >= p.n { return; }
    out[i] = out_t(act(f32(a[i]) + f32(b[i]), p.act, p.slope));
}
