// AMoE gate per voxel over K <= 32 logits: mode 0 softmax, 1 softmax over the top `topk`
// (ties: lower expert), zero elsewhere, 2 uniform 1 / K.
struct P { positions: u32, k: u32, mode: u32, topk: u32 }
// @bindings logits -> out

fn each(v: u32) {
    if v >= p.positions { return; }
    let base = v * p.k;
    if p.mode == 2u {
        for (var e = 0u; e < p.k; e++) { out[base + e] = out_t(1.0 / f32(p.k)); }
        return;
    }
    // Chosen experts as a bit set (all for softmax).
    var chosen = 0u;
    if p.mode == 0u {
        chosen = select((1u << p.k) - 1u, 0xffffffffu, p.k == 32u);
    } else {
        for (var t = 0u; t < p.topk; t++) {
            var best = 0u;
            var found = false;
            for (var e = 0u; e < p.k; e++) {
                if (chosen & (1u << e)) != 0u { continue; }
                if !found || f32(logits[base + e]) > f32(logits[base + best]) {
                    best = e;
                    found = true;
                }
            }
            chosen |= 1u << best;
        }
    }
    var mx = -3.4028235e38;
    for (var e = 0u; e < p.k; e++) {
        if (chosen & (1u << e)) != 0u { mx = max(mx, f32(logits[base + e])); }
    }
    var z = 0.0;
    for (var e = 0u; e < p.k; e++) {
        if (chosen & (1u << e)) != 0u { z += exp(f32(logits[base + e]) - mx); }
    }
    for (var e = 0u; e < p.k; e++) {
        var g = 0.0;
        if (chosen & (1u << e)) != 0u { g = exp(f32(logits[base + e]) - mx) / z; }
        out[base + e] = out_t(g);
    }
}
