// Channel MLP, layer 2, summed over the rows, then sigmoid:
// `s[c] = sigmoid(sum_r (b2[c] + sum_j h[r, j] w2[j, c]))`.
struct P { rows: u32, c: u32, h: u32 }
// @bindings hid w2 b2 -> s

fn each(c: u32) {
    if c >= p.c { return; }
    var acc = 0.0;
    for (var r = 0u; r < p.rows; r++) {
        var row = f32(b2[c]);
        for (var j = 0u; j < p.h; j++) {
            row = fma(f32(hid[r * p.h + j]), f32(w2[j * p.c + c]), row);
        }
        acc += row;
    }
    s[c] = s_t(sigmoid(acc));
}
