//! The shared conformance suite (`cpu::suite::cases`, the cases of `cargo xtask conformance`)
//! on the Vulkan backend, so `cargo test` checks what the conformance table checks.

use cpu::suite;
use gpu_vk::Vulkan;
use tensor::{Backend, BackendError, Reference};

#[test]
fn shared_suite_passes_on_vulkan() {
    passes_on(Vulkan::new());
}

/// With f16 storage every case is within its tolerance widened by
/// `suite::STORAGE_ROUNDINGS` roundings of 2^-11.
#[test]
fn shared_suite_passes_on_vulkan_with_f16_storage() {
    passes_on(Vulkan::f16());
}

fn passes_on(vk: tensor::Result<Vulkan>) {
    let mut vk = match vk {
        Ok(v) => v,
        Err(BackendError::Unavailable(why)) => {
            eprintln!("SKIP: no Vulkan device ({why})");
            return;
        }
        Err(e) => panic!("{e}"),
    };
    let u = vk.storage_roundoff();
    let mut misses = Vec::new();
    let cases = suite::cases();
    for case in &cases {
        let want = suite::run(&mut Reference, case).unwrap();
        let got = suite::run(&mut vk, case).unwrap_or_else(|e| panic!("{}: {e}", case.op));
        let e = suite::compare(&got, &want, case.tolerance.with_storage_roundoff(u));
        if !e.pass {
            misses.push(format!("{} {}: {:.3e} rel", case.op, case.label, e.max_rel));
        }
    }
    assert!(!cases.is_empty());
    assert!(misses.is_empty(), "misses:\n{}", misses.join("\n"));
}
