// Direct convolution, one thread per output element `out[v, o]`: dense convs with few output
// channels (CBAM-style and gate convs; `cin_g = CIN`, `cout_g = COUT`) and depthwise convs
// (2D as `[H, W, 1, C]`, or 3D; `cin_g = cout_g = 1`). `x [IX, IY, IZ, CIN]`,
// `w [KX, KY, KZ, cin_g, COUT]`, zero padding; output `o` reads the input channels of its
// group `g = o / cout_g`, `g cin_g .. (g + 1) cin_g`.
struct P {
    n: u32, cout: u32, cin: u32, cin_g: u32, cout_g: u32, act: u32,
    slope: f32, has_bias: u32,
    ix: u32, iy: u32, iz: u32, oy: u32, oz: u32,
    kx: u32, ky: u32, kz: u32,
    sx: u32, sy: u32, sz: u32, px: u32, py: u32, pz: u32,
}
// @bindings x w bias -> out

fn each(i: u32) {
    if i >= p.n { return; }
    let o = i % p.cout;
    let c0 = (o / p.cout_g) * p.cin_g;
    let v = i / p.cout;
    let oz = v % p.oz;
    let oy = (v / p.oz) % p.oy;
    let ox = v / (p.oz * p.oy);
    var acc = 0.0;
    for (var tx = 0u; tx < p.kx; tx++) {
        let xx = i32(ox * p.sx + tx) - i32(p.px);
        if xx < 0 || xx >= i32(p.ix) { continue; }
        for (var ty = 0u; ty < p.ky; ty++) {
            let yy = i32(oy * p.sy + ty) - i32(p.py);
            if yy < 0 || yy >= i32(p.iy) { continue; }
            for (var tz = 0u; tz < p.kz; tz++) {
                let zz = i32(oz * p.sz + tz) - i32(p.pz);
                if zz < 0 || zz >= i32(p.iz) { continue; }
                let xb = ((u32(xx) * p.iy + u32(yy)) * p.iz + u32(zz)) * p.cin + c0;
                let wb = ((tx * p.ky + ty) * p.kz + tz) * p.cin_g;
                for (var c = 0u; c < p.cin_g; c++) {
                    acc = fma(f32(x[xb + c]), f32(w[(wb + c) * p.cout + o]), acc);
                }
            }
        }
    }
    if p.has_bias != 0u { acc += f32(bias[o]); }
    out[i] = out_t(act(acc, p.act, p.slope));
}
