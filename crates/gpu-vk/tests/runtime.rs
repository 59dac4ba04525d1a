//! The runtime on whatever device is there (lavapipe in CI): dispatch, barriers between
//! dependent kernels, pool reuse, timestamps, validation-clean.

use gpu_vk::{Error, Gpu, Kernel, Options};

const SCALE: Kernel = Kernel {
    name: "test_scale",
    source: r"
        struct P { n: u32, a: f32 }
        var<immediate> p: P;
        @group(0) @binding(0) var<storage, read> x: array<f32>;
        @group(0) @binding(1) var<storage, read_write> y: array<f32>;
        @compute @workgroup_size(64)
        fn main(@builtin(global_invocation_id) g: vec3<u32>) {
            if g.x < p.n { y[g.x] = x[g.x] * p.a + 1.0; }
        }
    ",
};

fn open(validation: bool) -> Option<Gpu> {
    if validation && !gpu_vk::validation_layer_available() {
        eprintln!("SKIP: VK_LAYER_KHRONOS_validation is not installed (vulkan-validationlayers)");
        return None;
    }
    match Gpu::new(Options {
        validation,
        ..Options::default()
    }) {
        Ok(g) => Some(g),
        Err(e) if e.is_unavailable() => {
            eprintln!("SKIP: no Vulkan device: {e}");
            None
        }
        Err(e) => panic!("{e}"),
    }
}

fn f32s(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|c| f32::from_ne_bytes(c.try_into().unwrap()))
        .collect()
}

fn bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_ne_bytes()).collect()
}

fn chain(gpu: &Gpu, n: usize, steps: usize) -> Vec<f32> {
    let x: Vec<f32> = (0..n).map(|i| i as f32 * 0.5).collect();
    let mut a = gpu.alloc(4 * n as u64).unwrap();
    gpu.upload(&a, 0, &bytes(&x)).unwrap();
    for _ in 0..steps {
        let b = gpu.alloc(4 * n as u64).unwrap();
        let groups = (n as u32).div_ceil(64);
        // SAFETY: the kernel guards its index with `n`, and both buffers hold `n` floats.
        unsafe {
            gpu.dispatch(
                SCALE,
                &[&a, &b],
                &[n as u32, 2.0f32.to_bits()],
                [groups, 1, 1],
            )
        }
        .unwrap();
        a = b; // the old `a` returns to the pool and is reused two steps later
    }
    f32s(&gpu.download(&a, 4 * n as u64).unwrap())
}

fn expected(n: usize, steps: usize) -> Vec<f32> {
    (0..n)
        .map(|i| {
            let mut v = i as f32 * 0.5;
            for _ in 0..steps {
                v = v * 2.0 + 1.0;
            }
            v
        })
        .collect()
}

#[test]
fn dependent_dispatches_in_one_submission() {
    let Some(gpu) = open(false) else { return };
    eprintln!("device: {:?}", gpu.info());
    assert_eq!(chain(&gpu, 1001, 7), expected(1001, 7));
    let t = gpu.last_timings();
    if gpu.info().timestamp_period_ns.is_some() {
        assert_eq!(t.len(), 1 + 7 + 1, "{t:?}");
        assert_eq!(t[1].name, "test_scale");
        assert!(t.iter().all(|t| t.gpu_ns >= 0.0));
    }
    // Steady state: a second run allocates nothing new.
    let before = gpu.memory_in_use();
    assert_eq!(chain(&gpu, 1001, 7), expected(1001, 7));
    assert_eq!(gpu.memory_in_use(), before);
}

#[test]
fn validation_layer_reports_nothing() {
    let Some(gpu) = open(true) else { return };
    assert_eq!(chain(&gpu, 333, 5), expected(333, 5));
    assert!(
        gpu.validation_messages().is_empty(),
        "{:#?}",
        gpu.validation_messages()
    );
}

#[test]
fn bad_calls_are_errors() {
    let Some(gpu) = open(false) else { return };
    let a = gpu.alloc(16).unwrap();
    // SAFETY: refused before recording (one buffer for a two-binding kernel).
    let r = unsafe { gpu.dispatch(SCALE, &[&a], &[1, 0], [1, 1, 1]) };
    assert!(matches!(r, Err(Error::Shape(_))));
    assert!(matches!(
        gpu.upload(&a, 250, &[0; 16]),
        Err(Error::Shape(_))
    ));
}

#[test]
fn device_choice_that_matches_nothing_is_unavailable() {
    let o = Options {
        device: Some("no such device xyz".into()),
        ..Options::default()
    };
    match Gpu::new(o) {
        Err(e) => assert!(e.is_unavailable(), "{e}"),
        Ok(_) => panic!("a device matched"),
    }
}

const SPIN: Kernel = Kernel {
    name: "test_spin",
    source: r"
        struct P { n: u32 }
        var<immediate> p: P;
        @group(0) @binding(0) var<storage, read_write> y: array<f32>;
        @compute @workgroup_size(64)
        fn main(@builtin(global_invocation_id) g: vec3<u32>) {
            // A xorshift chain: nothing a compiler can shorten or fold. llvmpipe stops any
            // shader loop after 65535 iterations, so long work takes many dispatches.
            var h = g.x + 1u;
            for (var i = 0u; i < p.n; i++) { h ^= h << 13u; h ^= h >> 17u; h ^= h << 5u; }
            y[g.x] = f32(h & 1023u);
        }
    ",
};

#[test]
fn a_submission_past_the_timeout_is_an_error_not_a_hang() {
    let Some(probe) = open(false) else { return };
    if probe.info().kind != gpu_vk::DeviceKind::Cpu {
        // A long spin on a real GPU could trip a driver watchdog; the CPU device is enough.
        eprintln!("SKIP: timeout test runs on a CPU device only");
        return;
    }
    drop(probe);
    let gpu = Gpu::new(Options {
        timeout_ms: Some(20),
        ..Options::default()
    })
    .unwrap();
    let y = gpu.alloc(4 * 64).unwrap();
    // About a second of work on lavapipe: 400 dependent dispatches of ~3 ms each.
    for _ in 0..400 {
        // SAFETY: 64 threads write y[0..64]; the loop is bounded by the immediate.
        unsafe { gpu.dispatch(SPIN, &[&y], &[60_000], [1, 1, 1]) }.unwrap();
    }
    let t0 = std::time::Instant::now();
    assert_eq!(gpu.flush(), Err(Error::Timeout(20)));
    assert!(t0.elapsed().as_millis() < 2_000, "{:?}", t0.elapsed());
    // The backend stays refused.
    assert!(matches!(gpu.alloc(16), Err(Error::Timeout(20))));
    let e = gpu_vk::backend_error(Error::Timeout(20));
    assert!(matches!(e, tensor::BackendError::DeviceLost(_)), "{e}");
}

#[test]
fn handles_are_send_and_sync() {
    fn check<T: Send + Sync>() {}
    check::<Gpu>();
    check::<gpu_vk::Buffer>();
    check::<gpu_vk::Vulkan>();
    check::<gpu_vk::VkTensor>();
}
