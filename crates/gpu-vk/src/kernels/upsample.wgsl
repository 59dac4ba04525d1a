// Trilinear (bilinear: Z = 1, fz = 1) upsampling by integer factors, align_corners=False:
// output index o reads input coordinate max((o + 0.5) / f - 0.5, 0), the upper neighbour
// clamped to the last; plus skip[i] (the output's shape) when p.skip is 1.
struct P { n: u32, c: u32, ix: u32, iy: u32, iz: u32, fx: u32, fy: u32, fz: u32, skip: u32 }
// @bindings x skip -> out

struct Axis { i0: u32, i1: u32, t: f32 }

fn axis(o: u32, f: u32, len: u32) -> Axis {
    let s = max((f32(o) + 0.5) / f32(f) - 0.5, 0.0);
    let i0 = min(u32(floor(s)), len - 1u);
    return Axis(i0, min(i0 + 1u, len - 1u), s - floor(s));
}

fn each(i: u32) {
    if i >= p.n { return; }
    let c = i % p.c;
    let v = i / p.c;
    let oz_n = p.iz * p.fz;
    let oy_n = p.iy * p.fy;
    let ax = axis(v / (oz_n * oy_n), p.fx, p.ix);
    let ay = axis((v / oz_n) % oy_n, p.fy, p.iy);
    let az = axis(v % oz_n, p.fz, p.iz);
    var acc = 0.0;
    for (var dx = 0u; dx < 2u; dx++) {
        let wx = select(ax.t, 1.0 - ax.t, dx == 0u);
        let xi = select(ax.i1, ax.i0, dx == 0u);
        for (var dy = 0u; dy < 2u; dy++) {
            let wy = select(ay.t, 1.0 - ay.t, dy == 0u);
            let yi = select(ay.i1, ay.i0, dy == 0u);
            for (var dz = 0u; dz < 2u; dz++) {
                let wz = select(az.t, 1.0 - az.t, dz == 0u);
                let zi = select(az.i1, az.i0, dz == 0u);
                acc = fma(wx * wy * wz, f32(x[((xi * p.iy + yi) * p.iz + zi) * p.c + c]), acc);
            }
        }
    }
    if p.skip != 0u {
        acc = acc + f32(skip[i]);
    }
    out[i] = out_t(acc);
}
