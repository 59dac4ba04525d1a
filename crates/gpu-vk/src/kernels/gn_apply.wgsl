// GroupNorm, stage 3: `out = act((x - mean_g) * rstd_g * gamma[c] + beta[c])`.
struct P { n: u32, c: u32, cpg: u32, act: u32, slope: f32 }
var<immediate> p: P;

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> stats: array<f32>;
@group(0) @binding(2) var<storage, read> gamma: array<f32>;
@group(0) @binding(3) var<storage, read> beta: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

fn each(i: u32) {
    if i >= p.n { return; }
    let c = i % p.c;
    let g = c / p.cpg;
    let xhat = (x[i] - stats[2u * g]) * stats[2u * g + 1u];
    out[i] = act(fma(xhat, gamma[c], beta[c]), p.act, p.slope);
}
