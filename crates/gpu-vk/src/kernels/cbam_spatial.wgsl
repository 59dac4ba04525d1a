// CBAM spatial, stage 2: per voxel `a = sigmoid(b + sum_{t, i} m[v + t - K/2, i] w[t, i])`
// (K^3 taps, zero padding), then `out[v, c] = x[v, c] * a`.
struct P { positions: u32, c: u32, dx: u32, dy: u32, dz: u32, k: u32 }
// @bindings x m w b -> out

fn each(v: u32) {
    if v >= p.positions { return; }
    let vz = v % p.dz;
    let vy = (v / p.dz) % p.dy;
    let vx = v / (p.dz * p.dy);
    let r = i32(p.k / 2u);
    var acc = f32(b[0]);
    for (var tx = 0u; tx < p.k; tx++) {
        let xx = i32(vx + tx) - r;
        if xx < 0 || xx >= i32(p.dx) { continue; }
        for (var ty = 0u; ty < p.k; ty++) {
            let yy = i32(vy + ty) - r;
            if yy < 0 || yy >= i32(p.dy) { continue; }
            for (var tz = 0u; tz < p.k; tz++) {
                let zz = i32(vz + tz) - r;
                if zz < 0 || zz >= i32(p.dz) { continue; }
                let mi = 2u * ((u32(xx) * p.dy + u32(yy)) * p.dz + u32(zz));
                let wi = 2u * ((tx * p.k + ty) * p.k + tz);
                acc = fma(f32(m[mi]), f32(w[wi]), acc);
                acc = fma(f32(m[mi + 1u]), f32(w[wi + 1u]), acc);
            }
        }
    }
    let a = sigmoid(acc);
    for (var c = 0u; c < p.c; c++) {
        out[v * p.c + c] = out_t(f32(x[v * p.c + c]) * a);
    }
}
