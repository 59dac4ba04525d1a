// Channel MLP, layer 1, on `rows` pooled vectors: `h[r, j] = act(b1[j] + sum_c v[r, c] w1[c, j])`.
struct P { rows: u32, c: u32, h: u32, act: u32, slope: f32 }
// @bindings v w1 b1 -> hid

fn each(i: u32) {
    if i >= p.rows * p.h { return; }
    let j = i % p.h;
    let r = i / p.h;
    var acc = f32(b1[j]);
    for (var c = 0u; c < p.c; c++) {
        acc = fma(f32(v[r * p.c + c]), f32(w1[c * p.h + j]), acc);
    }
    hid[i] = hid_t(act(acc, p.act, p.slope));
}
