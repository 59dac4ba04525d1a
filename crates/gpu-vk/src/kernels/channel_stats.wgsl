// CBAM spatial, stage 1: `m[v] = (mean_c x[v, c], max_c x[v, c])`.
struct P { positions: u32, c: u32 }
var<immediate> p: P;

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read_write> m: array<f32>;

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let v = linear_id(wid, nwg, li);
    if v >= p.positions { return; }
    var s = 0.0;
    var mx = x[v * p.c];
    for (var c = 0u; c < p.c; c++) {
        let e = x[v * p.c + c];
        s += e;
        mx = max(mx, e);
    }
    m[2u * v] = s / f32(p.c);
    m[2u * v + 1u] = mx;
}
