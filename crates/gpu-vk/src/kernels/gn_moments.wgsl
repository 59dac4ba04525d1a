// GroupNorm, stage 1: workgroup (chunk k, group g) computes the count, mean and M2 (sum of
// squared deviations, two passes over its 256 positions x cpg channels) of its slice:
// `part[(g * chunks + k) * 3 ..]`.
struct P { positions: u32, c: u32, cpg: u32, chunks: u32 }
// @bindings x -> part

var<workgroup> red: array<f32, 256>;

fn reduce_sum(li: u32, v: f32) -> f32 {
    red[li] = v;
    workgroupBarrier();
    for (var s = 128u; s > 0u; s >>= 1u) {
        if li < s { red[li] += red[li + s]; }
        workgroupBarrier();
    }
    let total = red[0];
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let k = wid.x;
    let g = wid.y;
    let v0 = k * 256u;
    let count = min(256u, p.positions - v0) * p.cpg;
    let v = v0 + li;
    let in_range = v < p.positions;
    let base = v * p.c + g * p.cpg;
    var s = 0.0;
    if in_range {
        for (var j = 0u; j < p.cpg; j++) { s += f32(x[base + j]); }
    }
    let mean = reduce_sum(li, s) / f32(count);
    var q = 0.0;
    if in_range {
        for (var j = 0u; j < p.cpg; j++) {
            let d = f32(x[base + j]) - mean;
            q = fma(d, d, q);
        }
    }
    let m2 = reduce_sum(li, q);
    if li == 0u {
        let o = (g * p.chunks + k) * 3u;
        part[o] = part_t(f32(count));
        part[o + 1u] = part_t(mean);
        part[o + 2u] = part_t(m2);
    }
}
