//! Parity with the PyTorch reference: every golden stage of every golden model
//! (`tests/data/net/{tiny,q0,dual}`, `docs/network.md` section 5) on the reference oracle, the
//! CPU backend and the Vulkan backend (lavapipe in CI; skipped only where no Vulkan device
//! exists): max relative error `|a - b| / max(|b|, rms(b))` <= 1e-4 on every stage, argmax
//! agreement >= 99.99% of the voxels. Also: the tables Rust builds are the ones the reference
//! sampled (`tables.safetensors` beside the goldens).

use std::path::{Path, PathBuf};

use model::Seam;
use model::golden::Golden;
use tensor::{BackendError, Reference};

const MODELS: [&str; 3] = ["tiny", "q0", "dual"];

fn dir(model: &str) -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data/net")).join(model)
}

fn load(model: &str) -> Golden {
    Golden::load(&dir(model)).unwrap()
}

/// Checks `b` against the golden of `model`: every stage within the tolerance, the labels in
/// agreement; returns the worst stage and its error.
/// Gives the backend back.
fn compare<B: Seam>(model: &str, backend: &str, g: &Golden, b: B) -> B {
    let (r, b) = g.check(b).unwrap();
    assert!(
        r.mismatched.is_empty(),
        "{model} {backend}: stages {:?}",
        r.mismatched
    );
    for (name, e) in &r.stages {
        eprintln!(
            "{model:>5} {backend:>9} {name:<18} {:?} {e:.2e}",
            r.tolerance.metric
        );
    }
    for (name, e) in &r.stages {
        assert!(
            *e <= r.tolerance.stage_tolerance,
            "{model} {backend}: {name}: {:?} {e:.3e} > {:.0e}",
            r.tolerance.metric,
            r.tolerance.stage_tolerance
        );
    }
    eprintln!(
        "{model:>5} {backend:>9} labels agreement {:.4}%",
        100.0 * r.agreement
    );
    assert!(
        r.agreement >= r.tolerance.min_agreement,
        "{model} {backend}: argmax agreement {} < {}",
        r.agreement,
        r.tolerance.min_agreement
    );
    assert!(r.pass());
    b
}

#[test]
fn rust_tables_are_the_tables_the_reference_sampled() {
    for model in MODELS {
        let g = load(model);
        let ours = g.tables.to_safetensors().unwrap();
        let theirs = std::fs::read(dir(model).join("tables.safetensors")).unwrap();
        let (a, b) = (
            safetensors::SafeTensors::deserialize(&ours).unwrap(),
            safetensors::SafeTensors::deserialize(&theirs).unwrap(),
        );
        let mut na = a.names();
        let mut nb = b.names();
        na.sort();
        nb.sort();
        assert_eq!(na, nb, "{model}");
        for n in na {
            let (ta, tb) = (a.tensor(n).unwrap(), b.tensor(n).unwrap());
            assert_eq!(ta, tb, "{model}: {n}");
        }
        let ma = safetensors::SafeTensors::read_metadata(&ours).unwrap().1;
        let mb = safetensors::SafeTensors::read_metadata(&theirs).unwrap().1;
        assert_eq!(ma.metadata(), mb.metadata(), "{model}: metadata");
    }
}

#[test]
fn golden_parity_on_the_reference_oracle() {
    for model in MODELS {
        let g = load(model);
        compare(model, "reference", &g, Reference);
    }
}

#[test]
fn golden_parity_on_cpu() {
    let mut cpu = cpu::Cpu::new().unwrap();
    for model in MODELS {
        let g = load(model);
        cpu = compare(model, "cpu", &g, cpu);
    }
}

#[test]
fn golden_parity_on_vulkan() {
    parity_on_vulkan("vulkan", gpu_vk::Vulkan::new());
}

/// With f16 storage, within the f16 tolerances (`model::golden::tolerances`).
#[test]
fn golden_parity_on_vulkan_with_f16_storage() {
    parity_on_vulkan("vulkan-f16", gpu_vk::Vulkan::f16());
}

fn parity_on_vulkan(name: &str, vk: tensor::Result<gpu_vk::Vulkan>) {
    let mut vk = match vk {
        Ok(v) => v,
        Err(BackendError::Unavailable(why)) => {
            eprintln!("SKIP: no Vulkan device ({why})");
            return;
        }
        Err(e) => panic!("{e}"),
    };
    for model in MODELS {
        let g = load(model);
        vk = compare(model, name, &g, vk);
    }
}
