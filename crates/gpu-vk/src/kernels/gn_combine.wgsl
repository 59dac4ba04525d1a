// GroupNorm, stage 2: one thread per group merges its chunks' (count, mean, M2) with Chan's
// formula and writes `stats[g] = (mean, 1 / sqrt(var + eps))`, biased variance.
struct P { groups: u32, chunks: u32, eps: f32 }
// @bindings part -> stats

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let g = gid.x;
    if g >= p.groups { return; }
    var n = 0.0;
    var mean = 0.0;
    var m2 = 0.0;
    for (var k = 0u; k < p.chunks; k++) {
        let o = (g * p.chunks + k) * 3u;
        let nb = f32(part[o]);
        let d = f32(part[o + 1u]) - mean;
        let tot = n + nb;
        mean += d * (nb / tot);
        m2 += f32(part[o + 2u]) + d * d * (n * nb / tot);
        n = tot;
    }
    stats[2u * g] = stats_t(mean);
    stats[2u * g + 1u] = stats_t(1.0 / sqrt(m2 / n + p.eps));
}
