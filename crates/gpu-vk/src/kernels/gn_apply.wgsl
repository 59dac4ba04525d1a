// GroupNorm, stage 3: `out = act((x - mean_g) * rstd_g * gamma[c] + beta[c])`.
struct P { n: u32, c: u32, cpg: u32, act: u32, slope: f32 }
// @bindings x stats gamma beta -> out

fn each(i: u32) {
    if i >= p.n { return; }
    let c = i % p.c;
    let g = c / p.cpg;
    let xhat = (f32(x[i]) - f32(stats[2u * g])) * f32(stats[2u * g + 1u]);
    out[i] = out_t(act(fma(xhat, f32(gamma[c]), f32(beta[c])), p.act, p.slope));
}
