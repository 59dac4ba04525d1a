// A = im2col of the channels-last volume `a [IX, IY, IZ, CIN]` (a 2D map is `[H, W, 1, C]`):
// row r = output voxel (ox, oy, oz), column k = tap (tx, ty, tz) and channel ci, in the
// order of the weights `[KX, KY, KZ, CIN, COUT]`; taps in the zero padding read 0.
fn load_a(r: u32, k: u32) -> f32 {
    let oz = r % p.oz;
    let oy = (r / p.oz) % p.oy;
    let ox = r / (p.oz * p.oy);
    let ci = k % p.cin;
    let t = k / p.cin;
    let tz = t % p.kz;
    let ty = (t / p.kz) % p.ky;
    let tx = t / (p.kz * p.ky);
    let x = i32(ox * p.sx + tx) - i32(p.px);
    let y = i32(oy * p.sy + ty) - i32(p.py);
    let z = i32(oz * p.sz + tz) - i32(p.pz);
    if x < 0 || y < 0 || z < 0 || x >= i32(p.ix) || y >= i32(p.iy) || z >= i32(p.iz) {
        return 0.0;
    }
    return f32(a[((u32(x) * p.iy + u32(y)) * p.iz + u32(z)) * p.cin + ci]);
}
