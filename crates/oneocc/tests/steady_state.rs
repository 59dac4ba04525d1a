//! A warm network allocates (almost) nothing per frame: every activation is preallocated when
//! it is assembled and the CPU kernels' scratch is reused. Counted with a global allocator
//! over every thread (the backend's workers included) while the shipped `tiny` runs frames
//! on the CPU backend, as `predict` runs them. What is left is rayon's: its job queue takes
//! one block (about 1.5 KB, freed when consumed) per 63 ops handed to the pool, so at most
//! 2 a frame of `tiny`'s 90 ops (1.8 measured); the test allows 3.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use model::{Network, Tables};

/// The system allocator, counting allocations (and reallocations) while `COUNTING` is set.
struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards every call to `System` unchanged.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

#[test]
fn a_warm_network_runs_frames_without_allocating() {
    let shipped = oneocc::infer::ShippedModel::named("tiny").expect("shipped tiny");
    let config = shipped.config().expect("config");
    let weights = shipped.weights(&config).expect("weights");
    let tables = Tables::build(&config, None).expect("tables");
    let backend = cpu::Cpu::with_threads(2).expect("cpu backend");
    let mut net = Network::new(backend, &config, &weights, &tables).expect("network");
    let [w, h] = config.image_size(model::ViewName::Er).expect("an ER view");
    let er: Vec<f32> = (0..w as usize * h as usize * 3)
        .map(|i| ((i * 7919) % 255) as f32 / 255.0 - 0.5)
        .collect();
    let mut labels = vec![0u8; net.logits_shape().len() / config.n_classes()];
    // Warm-up: the kernels' per-thread scratch grows to its largest need.
    for _ in 0..2 {
        net.forward(&er, None).expect("frame");
        net.labels_into(&mut labels).expect("labels");
    }
    let warm = labels.clone();
    COUNTING.store(true, Ordering::SeqCst);
    const FRAMES: usize = 5;
    for _ in 0..FRAMES {
        net.forward(&er, None).expect("frame");
        net.labels_into(&mut labels).expect("labels");
    }
    COUNTING.store(false, Ordering::SeqCst);
    let allocations = ALLOCATIONS.load(Ordering::SeqCst);
    assert_eq!(labels, warm, "the same frame gives the same labels");
    assert!(labels.iter().any(|&l| l != 0), "the frame labels something");
    assert!(
        allocations <= 3 * FRAMES,
        "{allocations} allocations in {FRAMES} warm frames"
    );
}
