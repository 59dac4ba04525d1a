
// The entry point of a one-thread-per-item kernel (appended by `kernels::compose` to a kernel that defines `fn each`): 256-thread
// workgroups over a 2D grid (`groups_1d` on the host); the kernel's `each(i)` does item `i`
// and returns at once past its item count.
@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    each(linear_id(wid, nwg, li));
}
