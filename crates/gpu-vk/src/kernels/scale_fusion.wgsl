// Softmax scale fusion per voxel (S <= 16 scales): `logit_s = b[s] + sum_c V_s[c] w[s, c]`,
// `alpha = softmax(logit)`, `out[c] = sum_s alpha_s V_s[c]`; `stacked [N, S * C]`.
struct P { positions: u32, s: u32, c: u32 }
// @bindings stacked w b -> out

fn each(v: u32) {
    if v >= p.positions { return; }
    let base = v * p.s * p.c;
    var e: array<f32, 16>;
    var mx = -3.4028235e38;
    for (var s = 0u; s < p.s; s++) {
        var l = f32(b[s]);
        for (var c = 0u; c < p.c; c++) {
            l = fma(f32(stacked[base + s * p.c + c]), f32(w[s * p.c + c]), l);
        }
        e[s] = l;
        mx = max(mx, l);
    }
    var z = 0.0;
    for (var s = 0u; s < p.s; s++) {
        e[s] = exp(e[s] - mx);
        z += e[s];
    }
    for (var c = 0u; c < p.c; c++) {
        var acc = 0.0;
        for (var s = 0u; s < p.s; s++) {
            acc = fma(e[s], f32(stacked[base + s * p.c + c]), acc);
        }
        out[v * p.c + c] = out_t(acc / z);
    }
}
