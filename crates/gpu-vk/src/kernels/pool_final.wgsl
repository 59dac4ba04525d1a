// Global pooling, stage 2: one workgroup per channel reduces the `chunks` partials (a tree in
// workgroup memory); mode 0 divides the sum by `positions`. Writes `out[off + c]`.
struct P { positions: u32, c: u32, chunks: u32, mode: u32, off: u32 }
// @bindings part -> out

var<workgroup> red: array<f32, 256>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let c = wid.x;
    let is_max = p.mode == 1u;
    var acc = select(0.0, f32(part[c]), is_max);
    for (var k = li; k < p.chunks; k += 256u) {
        let e = f32(part[k * p.c + c]);
        acc = select(acc + e, max(acc, e), is_max);
    }
    red[li] = acc;
    workgroupBarrier();
    for (var s = 128u; s > 0u; s >>= 1u) {
        if li < s {
            red[li] = select(red[li] + red[li + s], max(red[li], red[li + s]), is_max);
        }
        workgroupBarrier();
    }
    if li == 0u {
        out[p.off + c] = out_t(select(red[0] / f32(p.positions), red[0], is_max));
    }
}
