// Argmax over channels (ties: the lower channel) to u8 labels, four per u32 word
// (little-endian: voxel 4w + b in byte b of word w).
struct P { positions: u32, c: u32, words: u32 }
// @bindings x -> out:u32

fn each(w: u32) {
    if w >= p.words { return; }
    var word = 0u;
    for (var b = 0u; b < 4u; b++) {
        let v = 4u * w + b;
        if v >= p.positions { break; }
        var best = 0u;
        var bv = f32(x[v * p.c]);
        for (var c = 1u; c < p.c; c++) {
            let e = f32(x[v * p.c + c]);
            if e > bv {
                bv = e;
                best = c;
            }
        }
        word |= (best & 0xffu) << (8u * b);
    }
    out[w] = word;
}
