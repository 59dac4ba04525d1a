// GroupNorm, stage 3: `out = act((x - mean_g) * rstd_g * gamma[c] + beta[c])`.
struct P { n: u32, c: u32, cpg: u32, act: u32, slope: f32 }
// @bindings x stats gamma beta -> out

fn each(i: u32) {
    if i >= p.n { return; }
    let c = i % p.c;
    let g = c / p.cpg;
    let xhat = (x[i] - stats[2u * g]) * stats[2u * g + 1u];
    out[i] = act(fma(xhat, gamma[c], beta[c]), p.act, p.slope);
}
