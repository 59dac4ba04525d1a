// GradEnergy3D: `out[v] = (1 / C) sum_c sum_axis ((x[v + e] - x[v - e]) / 2)^2`, neighbours
// clamped into the volume (replicate border).
struct P { positions: u32, c: u32, dx: u32, dy: u32, dz: u32 }
// @bindings x -> out

fn at(i: u32, j: u32, k: u32) -> u32 {
    return ((i * p.dy + j) * p.dz + k) * p.c;
}

fn each(v: u32) {
    if v >= p.positions { return; }
    let k = v % p.dz;
    let j = (v / p.dz) % p.dy;
    let i = v / (p.dz * p.dy);
    let xp = at(min(i + 1u, p.dx - 1u), j, k);
    let xm = at(max(i, 1u) - 1u, j, k);
    let yp = at(i, min(j + 1u, p.dy - 1u), k);
    let ym = at(i, max(j, 1u) - 1u, k);
    let zp = at(i, j, min(k + 1u, p.dz - 1u));
    let zm = at(i, j, max(k, 1u) - 1u);
    var acc = 0.0;
    for (var c = 0u; c < p.c; c++) {
        let gx = (f32(x[xp + c]) - f32(x[xm + c])) * 0.5;
        let gy = (f32(x[yp + c]) - f32(x[ym + c])) * 0.5;
        let gz = (f32(x[zp + c]) - f32(x[zm + c])) * 0.5;
        acc += gx * gx + gy * gy + gz * gz;
    }
    out[v] = out_t(acc / f32(p.c));
}
