//! A frame's FLOPs per stage against PyTorch's FLOP counter on the reference network, for the
//! shipped-size `tiny` and the paper-size `paper-h3o`: `python -m oneocc_ref.flops` (torch
//! 2.15, batch 1; the GDC heads counted with the encoders and the training-only aux heads
//! left out, as the Rust graph runs them).

use model::{ModelConfig, Network, Tables, Weights, Work, Workspace};

/// `(config, 2D encoders + decoders, lifting + 3D decoder)` as PyTorch counts them.
const PYTORCH_FLOPS: [(&str, u64, u64); 2] = [
    ("tiny", 405_343_168, 600_135_296),
    ("paper-h3o", 43_920_539_008, 7_705_530_368),
];

#[test]
fn flops_per_stage_are_pytorchs_count() {
    for (name, enc2d, lift3d) in PYTORCH_FLOPS {
        let config = ModelConfig::preset(name).expect("preset");
        let weights = Weights::random(&config, 1);
        let tables = Tables::build(&config, None).expect("tables");
        let work = Work::plan(&config, &weights, &tables).expect("plan");
        let f = work.flops;
        assert_eq!((f[0], f[1] + f[2] + f[3]), (enc2d, lift3d), "{name}");
        if name == "tiny" {
            let net = Network::new(tensor::Reference, &config, &weights, &tables).expect("net");
            assert_eq!(net.work(), work, "the built network's work is the plan's");
        }
        // Every step reads and writes something: each stage moves at least its buffers.
        let plan = Workspace::plan(&config, &weights, &tables).expect("plan");
        let written = [plan.enc2d, plan.lift2cart, plan.cart2polar, plan.decoder3d];
        for (bytes, buffers) in work.bytes.iter().zip(written) {
            assert!(*bytes >= buffers as u64, "{name}: {bytes} < {buffers}");
        }
    }
}
