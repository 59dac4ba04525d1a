// Tiled GEMM `out[m, n] = epilogue(sum_k A[m, k] B[k, n])`, B row-major `[K, N]` at `b_off`.
// A is `load_a` (direct `[M, K]`, or the implicit im2col of a convolution; see the loader
// prepended before this body). Workgroup 16 x 16 threads, tile BM x BN (consts prepended),
// K step BK; thread (tx, ty) owns rows ty + 16 i and columns tx + 16 j of the tile.
// Epilogue (flags bit 1 clear): act(acc + bias[n]); (bit 1 set, expert mixture):
// resid[m, n] + gate[m * gate_stride + gate_k] * (acc + bias[n]). Bit 0: bias present.
// Bit 2 (bit 1 clear): act(acc + bias[n]) + resid[m, n].

struct P {
    m: u32, n: u32, k: u32, act: u32,
    slope: f32, flags: u32, gate_k: u32, gate_stride: u32,
    b_off: u32, bias_off: u32,
    // Convolution geometry (im2col loader only): input dims and channels, output Y and Z,
    // kernel extents, strides, paddings.
    ix: u32, iy: u32, iz: u32, cin: u32,
    oy: u32, oz: u32, kx: u32, ky: u32, kz: u32,
    sx: u32, sy: u32, sz: u32, px: u32, py: u32, pz: u32,
}

// @bindings a b bias resid gate -> out

const BK: u32 = 16u;
const BM: u32 = 16u * TM;
const BN: u32 = 16u * TN;

var<workgroup> a_tile: array<f32, 1024>; // [BK][BM], BM <= 64
var<workgroup> b_tile: array<f32, 1024>; // [BK][BN], BN <= 64

@compute @workgroup_size(16, 16)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let row0 = wid.y * BM;
    let col0 = wid.x * BN;
    var acc: array<f32, 16>; // [TM][TN], zero-initialised
    for (var k0 = 0u; k0 < p.k; k0 += BK) {
        for (var i = li; i < BM * BK; i += 256u) {
            let r = i / BK;
            let kk = i % BK;
            var v = 0.0;
            if row0 + r < p.m && k0 + kk < p.k {
                v = load_a(row0 + r, k0 + kk);
            }
            a_tile[kk * BM + r] = v;
        }
        for (var i = li; i < BK * BN; i += 256u) {
            let kk = i / BN;
            let c = i % BN;
            var v = 0.0;
            if k0 + kk < p.k && col0 + c < p.n {
                v = f32(b[p.b_off + (k0 + kk) * p.n + col0 + c]);
            }
            b_tile[kk * BN + c] = v;
        }
        workgroupBarrier();
        for (var kk = 0u; kk < BK; kk++) {
            for (var i = 0u; i < TM; i++) {
                let av = a_tile[kk * BM + lid.y + 16u * i];
                for (var j = 0u; j < TN; j++) {
                    acc[i * TN + j] = fma(av, b_tile[kk * BN + lid.x + 16u * j], acc[i * TN + j]);
                }
            }
        }
        workgroupBarrier();
    }
    for (var i = 0u; i < TM; i++) {
        let r = row0 + lid.y + 16u * i;
        for (var j = 0u; j < TN; j++) {
            let c = col0 + lid.x + 16u * j;
            if r < p.m && c < p.n {
                var v = acc[i * TN + j];
                if (p.flags & 1u) != 0u {
                    v += f32(bias[p.bias_off + c]);
                }
                if (p.flags & 2u) != 0u {
                    v = f32(resid[r * p.n + c]) + f32(gate[r * p.gate_stride + p.gate_k]) * v;
                } else {
                    v = act(v, p.act, p.slope);
                    if (p.flags & 4u) != 0u {
                        v += f32(resid[r * p.n + c]);
                    }
                }
                out[r * p.n + c] = out_t(v);
            }
        }
    }
}
