// FLoSP lifting, one scale per dispatch: thread (voxel n, channel c) samples the feature map
// `feat [h, w, C]` at `pos[n] + offset` (formed in f32), bilinear (flags bit 0 clear) or
// nearest `floor(p + 0.5)` (bit 0 set); taps outside read 0 unless wrap (bit 1) takes x
// modulo w; masked voxels give 0. Writes `out[n, coff + c]` of `oc` channels, or adds to it
// (bit 2, summed scales). Bit 3: an offset buffer is bound. Adjacent threads read adjacent
// channels of one feature pixel.
struct P { n: u32, c: u32, h: u32, w: u32, oc: u32, coff: u32, flags: u32 }
// @bindings feat pos offset mask:u32 -> out

fn tap(x: i32, y: i32, c: u32) -> f32 {
    if y < 0 || y >= i32(p.h) { return 0.0; }
    var xx = x;
    if (p.flags & 2u) != 0u {
        xx = ((x % i32(p.w)) + i32(p.w)) % i32(p.w);
    } else if x < 0 || x >= i32(p.w) {
        return 0.0;
    }
    return f32(feat[(u32(y) * p.w + u32(xx)) * p.c + c]);
}

fn each(i: u32) {
    if i >= p.n * p.c { return; }
    let c = i % p.c;
    let n = i / p.c;
    var v = 0.0;
    if mask[n] != 0u {
        var px = f32(pos[2u * n]);
        var py = f32(pos[2u * n + 1u]);
        if (p.flags & 8u) != 0u {
            px = px + f32(offset[0]);
            py = py + f32(offset[1]);
        }
        if (p.flags & 1u) != 0u {
            v = tap(i32(floor(px + 0.5)), i32(floor(py + 0.5)), c);
        } else {
            let x0 = floor(px);
            let y0 = floor(py);
            let fx = px - x0;
            let fy = py - y0;
            let xi = i32(x0);
            let yi = i32(y0);
            v = (1.0 - fx) * (1.0 - fy) * tap(xi, yi, c)
                + fx * (1.0 - fy) * tap(xi + 1, yi, c)
                + (1.0 - fx) * fy * tap(xi, yi + 1, c)
                + fx * fy * tap(xi + 1, yi + 1, c);
        }
    }
    let o = n * p.oc + p.coff + c;
    if (p.flags & 4u) != 0u {
        out[o] = out_t(f32(out[o]) + v);
    } else {
        out[o] = out_t(v);
    }
}
