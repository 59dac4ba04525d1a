// Per-channel affine map + activation: `out = act(x * scale[c] + shift[c])` (bias_act: no
// scale; batch_norm: both). flags bit 0: scale present, bit 1: shift present.
struct P { n: u32, c: u32, act: u32, slope: f32, flags: u32 }
// @bindings x scale shift -> out

fn each(i: u32) {
    if i >= p.n { return; }
    let c = i % p.c;
    var v = f32(x[i]);
    if (p.flags & 1u) != 0u { v *= f32(scale[c]); }
    if (p.flags & 2u) != 0u { v += f32(shift[c]); }
    out[i] = out_t(act(v, p.act, p.slope));
}
