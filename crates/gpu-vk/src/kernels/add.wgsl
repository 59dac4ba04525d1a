// `out = act(a + b)`, elementwise.
struct P { n: u32, act: u32, slope: f32 }
var<immediate> p: P;

@group(0) @binding(0) var<storage, read> a: array<f32>;
@group(0) @binding(1) var<storage, read> b: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let i = linear_id(wid, nwg, li);
    if i >= p.n { return; }
    out[i] = act(a[i] + b[i], p.act, p.slope);
}
