//! f16 storage ([`Storage::F16`]) on whatever device is there (lavapipe in CI): the tensors
//! that ops write hold IEEE halves (half the bytes, each value rounded to nearest even),
//! uploads stay exact f32, and an f16 buffer is refused on a device opened without it.

use decoder::Op;
use gpu_vk::{Gpu, Options, Storage, Vulkan};
use nn2d::{Activation, AddParams};
use tensor::{Backend, BackendError, DType, Shape};

fn open(storage: Storage) -> Option<Vulkan> {
    match Vulkan::with_options(Options {
        storage,
        ..Options::default()
    }) {
        Ok(v) => Some(v),
        Err(BackendError::Unavailable(why)) => {
            eprintln!("SKIP: no Vulkan device with {storage:?} storage ({why})");
            None
        }
        Err(e) => panic!("{e}"),
    }
}

/// Values that f16 rounds in each way: to nearest, ties to even, into subnormals, to zero,
/// and past the largest finite half (65504) to infinity.
const VALUES: [f32; 10] = [
    1.0 / 3.0,
    -2.5,
    1.0 + 1.0 / 2048.0,
    1.0 + 3.0 / 2048.0,
    65504.0,
    65520.0,
    6.0e-8,
    -1.0e-5,
    1.0e-9,
    0.0,
];

/// `a + b` with `b` a quarter of f16's spacing at 1: an f32 output keeps it, an f16 output
/// rounds it away; the output buffer is half the size.
#[test]
fn an_op_writes_halves_with_f16_storage() {
    let shape = Shape::new(&[3, 5, 4]).unwrap();
    let a = vec![1.0f32; shape.len()];
    let b = vec![1.0f32 / 4096.0; shape.len()];
    let op = Op::Add(AddParams {
        act: Activation::Identity,
    });
    for storage in [Storage::F32, Storage::F16] {
        let Some(mut vk) = open(storage) else { return };
        assert_eq!(vk.storage_roundoff(), storage.unit_roundoff());
        let (ta, tb) = (
            vk.upload_f32(shape, &a).unwrap(),
            vk.upload_f32(shape, &b).unwrap(),
        );
        let mut out = vk.alloc(DType::F32, shape).unwrap();
        op.run(&mut vk, &[&ta, &tb], &mut out).unwrap();
        let got = vk.to_vec_f32(&out).unwrap();
        let want = match storage {
            Storage::F32 => 1.0 + 1.0 / 4096.0,
            Storage::F16 => 1.0,
        };
        assert!(
            got.iter().all(|&v| v == want),
            "{storage:?}: {:?}",
            &got[..4]
        );
        assert_eq!(out.buffer().len(), (shape.len() * storage.bytes()) as u64);
        assert_eq!(ta.buffer().storage(), Storage::F32, "uploads stay f32");
    }
}

/// `write_f32` then `download_f32` of an f16 tensor is the host's round-to-nearest-even
/// conversion, value for value; of an uploaded tensor, the identity.
#[test]
fn f16_tensors_round_on_the_way_in() {
    let Some(mut vk) = open(Storage::F16) else {
        return;
    };
    let shape = Shape::new(&[VALUES.len()]).unwrap();
    let mut t = vk.alloc(DType::F32, shape).unwrap();
    vk.write_f32(&mut t, &VALUES).unwrap();
    let got = vk.to_vec_f32(&t).unwrap();
    let want: Vec<f32> = VALUES
        .iter()
        .map(|&v| half::f16::from_f32(v).to_f32())
        .collect();
    assert_eq!(got, want);
    assert_eq!(got[0], 0.333_251_95, "1/3 to the nearest half");
    assert_eq!(got[2], 1.0, "a tie rounds to the even half");
    assert_eq!(got[3], 1.0 + 2.0 / 1024.0, "a tie rounds to the even half");
    assert_eq!(got[5], f32::INFINITY, "past 65504 is infinite");
    assert_eq!(got[6], 5.960_464_5e-8, "the least subnormal half");
    let exact = vk.upload_f32(shape, &VALUES).unwrap();
    assert_eq!(vk.to_vec_f32(&exact).unwrap(), VALUES);
}

/// A device opened with f32 storage refuses f16 buffers with an error that says why.
#[test]
fn f16_buffers_need_a_device_opened_for_them() {
    let gpu = match Gpu::new(Options::default()) {
        Ok(g) => g,
        Err(e) if e.is_unavailable() => {
            eprintln!("SKIP: no Vulkan device: {e}");
            return;
        }
        Err(e) => panic!("{e}"),
    };
    let e = gpu.alloc_reals(16, Storage::F16).unwrap_err();
    assert!(e.is_unavailable(), "{e}");
    assert!(e.to_string().contains("f16"), "{e}");
    let b = gpu.alloc_reals(5, Storage::F32).unwrap();
    assert_eq!((b.len(), b.storage()), (20, Storage::F32));
}
