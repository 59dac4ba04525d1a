//! `.npy` reading and writing against files written by NumPy.

use proptest::prelude::*;
use voxel::LabelVolume;
use voxel::npy::{self, Array2, NpyError};

const LABEL_64: &[u8] = include_bytes!("../../../tests/data/voxel/label_64x64x8.npy");
const LABEL_V2: &[u8] = include_bytes!("../../../tests/data/voxel/label_v2_4x5x6.npy");
const FORTRAN: &[u8] = include_bytes!("../../../tests/data/voxel/fortran_4x5x6.npy");
const INT16: &[u8] = include_bytes!("../../../tests/data/voxel/int16_4x5x6.npy");
const DEPTH_F4: &[u8] = include_bytes!("../../../tests/data/voxel/depth_f4_3x4.npy");
const DEPTH_U2: &[u8] = include_bytes!("../../../tests/data/voxel/depth_u2_3x4.npy");

#[test]
fn numpy_files_read_with_the_right_shape_and_values() {
    let v = npy::read_label_volume(LABEL_64).unwrap();
    assert_eq!(v.dims(), [64, 64, 8]);
    // NumPy wrote ((7 i + 3 j + k) % 11) with [0, 0, 0] = 255, C order.
    assert_eq!(v.get([0, 0, 0]), Some(255));
    assert_eq!(v.get([1, 2, 3]), Some(((7 + 6 + 3) % 11) as u8));
    assert_eq!(v.get([63, 63, 7]), Some(((7 * 63 + 3 * 63 + 7) % 11) as u8));
    let v2 = npy::read_label_volume(LABEL_V2).unwrap();
    assert_eq!(v2.dims(), [4, 5, 6]);
    assert_eq!(v2.as_slice()[119], (119 % 11) as u8);
    let d = npy::read_f32_2d(DEPTH_F4).unwrap();
    assert_eq!((d.rows, d.cols), (3, 4));
    assert_eq!(d.data[5], 5.0 * 0.5 + 0.25);
    let u = npy::read_u16_2d(DEPTH_U2).unwrap();
    assert_eq!(u.data[11], 11_000);
}

#[test]
fn written_files_are_byte_identical_to_numpys() {
    // NumPy's np.save of the same arrays: same header, same padding, same data.
    let v = npy::read_label_volume(LABEL_64).unwrap();
    assert_eq!(npy::write_label_volume(&v), LABEL_64);
    let d = npy::read_f32_2d(DEPTH_F4).unwrap();
    assert_eq!(npy::write_f32_2d(&d), DEPTH_F4);
    let u = npy::read_u16_2d(DEPTH_U2).unwrap();
    assert_eq!(npy::write_u16_2d(&u), DEPTH_U2);
}

#[test]
fn other_dtypes_orders_and_ranks_are_refused() {
    assert_eq!(npy::read_label_volume(FORTRAN), Err(NpyError::FortranOrder));
    assert!(matches!(
        npy::read_label_volume(INT16),
        Err(NpyError::WrongDtype { .. })
    ));
    assert!(matches!(
        npy::read_label_volume(DEPTH_F4),
        Err(NpyError::WrongDtype { .. })
    ));
    assert_eq!(
        npy::read_f32_2d(LABEL_V2).unwrap_err().to_string(),
        "dtype \"|u1\", expected \"<f4\""
    );
    let flat = npy::write_f32_2d(&Array2 {
        rows: 1,
        cols: 3,
        data: vec![1.0; 3],
    });
    assert!(npy::read_label_volume(&flat).is_err());
    let rank2 = npy::write_u16_2d(&Array2 {
        rows: 2,
        cols: 2,
        data: vec![0; 4],
    });
    assert!(matches!(
        npy::read_f32_2d(&rank2),
        Err(NpyError::WrongDtype { .. })
    ));
}

/// Replaces the header text of a v1.0 file (keeping the data).
fn with_header(file: &[u8], header: &str) -> Vec<u8> {
    let len = u16::from_le_bytes([file[8], file[9]]) as usize;
    let mut out = file[..8].to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(&file[10 + len..]);
    out
}

#[test]
fn lying_headers_are_refused_without_allocating() {
    let huge = with_header(
        LABEL_64,
        "{'descr': '|u1', 'fortran_order': False, 'shape': (100000, 100000, 100000), }\n",
    );
    assert_eq!(
        npy::read_label_volume(&huge),
        Err(NpyError::DataLength {
            expected: 1_000_000_000_000_000,
            found: 32768
        })
    );
    let overflow = with_header(
        LABEL_64,
        "{'descr': '|u1', 'fortran_order': False, 'shape': (18446744073709551615, 2, 2), }\n",
    );
    assert_eq!(
        npy::read_label_volume(&overflow),
        Err(NpyError::ShapeOverflow)
    );
    let short = with_header(
        LABEL_64,
        "{'descr': '|u1', 'fortran_order': False, 'shape': (64, 64, 4), }\n",
    );
    assert!(matches!(
        npy::read_label_volume(&short),
        Err(NpyError::DataLength { .. })
    ));
    let extra_key = with_header(
        LABEL_64,
        "{'descr': '|u1', 'fortran_order': False, 'shape': (64, 64, 8), 'x': 1}\n",
    );
    assert!(matches!(
        npy::read_label_volume(&extra_key),
        Err(NpyError::BadHeader(_))
    ));
    let missing = with_header(LABEL_64, "{'descr': '|u1', 'shape': (64, 64, 8), }\n");
    assert!(matches!(
        npy::read_label_volume(&missing),
        Err(NpyError::BadHeader(_))
    ));
    let mut v3 = LABEL_64.to_vec();
    v3[6] = 3;
    assert_eq!(
        npy::read_label_volume(&v3),
        Err(NpyError::UnsupportedVersion(3, 0))
    );
    assert_eq!(
        npy::read_label_volume(b"PK\x03\x04zip"),
        Err(NpyError::BadMagic)
    );
    // Key order and quoting style do not matter.
    let reordered = with_header(
        LABEL_64,
        "{\"shape\": (64, 64, 8), \"fortran_order\": False, \"descr\": \"|u1\"}\n",
    );
    assert_eq!(
        npy::read_label_volume(&reordered).unwrap(),
        npy::read_label_volume(LABEL_64).unwrap()
    );
}

#[test]
fn every_truncation_is_refused() {
    for end in 0..LABEL_V2.len() {
        assert!(
            npy::read_label_volume(&LABEL_V2[..end]).is_err(),
            "prefix of {end} bytes accepted"
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(3000))]

    #[test]
    fn random_edits_never_panic(edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8)) {
        let mut bytes = LABEL_V2.to_vec();
        for (at, b) in &edits {
            let i = at.index(bytes.len());
            bytes[i] = *b;
        }
        let _ = npy::read_label_volume(&bytes);
        let _ = npy::read_f32_2d(&bytes);
    }

    #[test]
    fn write_read_round_trip(nx in 1usize..9, ny in 1usize..9, nz in 1usize..9, seed in any::<u8>()) {
        let data: Vec<u8> = (0..nx * ny * nz).map(|i| (i as u8).wrapping_mul(31).wrapping_add(seed)).collect();
        let v = LabelVolume::from_vec([nx, ny, nz], data).unwrap();
        let bytes = npy::write_label_volume(&v);
        prop_assert_eq!((10 + u16::from_le_bytes([bytes[8], bytes[9]]) as usize) % 64, 0);
        prop_assert_eq!(npy::read_label_volume(&bytes).unwrap(), v);
    }
}

/// `npy::load` reads the header first and then only the data it declares (+1 byte): a 64x64x8
/// volume followed by up to 1 GiB in a pipe is refused once the writer has put at most the file
/// plus 256 KiB into it (its count; the pipe buffers 64 KiB), and the correct file still loads; a header
/// claiming more than `MAX_HEADER_BYTES` is refused before it is read.
#[cfg(unix)]
#[test]
fn load_reads_the_declared_bytes_and_no_more() {
    use std::io::Write;
    use std::sync::atomic::{AtomicUsize, Ordering};
    let dir = std::env::temp_dir().join(format!("voxel-npy-load-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let good = dir.join("good.npy");
    std::fs::write(&good, LABEL_64).unwrap();
    assert_eq!(
        npy::load(&good, npy::read_label_volume).unwrap(),
        npy::read_label_volume(LABEL_64).unwrap()
    );

    let fifo = dir.join("endless.npy");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap();
    assert!(made.success());
    static WRITTEN: AtomicUsize = AtomicUsize::new(0);
    let path = fifo.clone();
    let writer = std::thread::spawn(move || {
        let mut f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
        let chunk = vec![0u8; 4096];
        if f.write_all(LABEL_64).is_err() {
            return;
        }
        WRITTEN.fetch_add(LABEL_64.len(), Ordering::Relaxed);
        while WRITTEN.load(Ordering::Relaxed) < 1 << 30 && f.write_all(&chunk).is_ok() {
            WRITTEN.fetch_add(chunk.len(), Ordering::Relaxed);
        }
    });
    let e = npy::load(&fifo, npy::read_label_volume).unwrap_err();
    assert!(e.message.contains("holds more (lying header)"), "{e}");
    writer.join().unwrap();
    let written = WRITTEN.load(Ordering::Relaxed);
    assert!(
        written < LABEL_64.len() + (256 << 10),
        "{written} bytes written"
    );

    let mut big = LABEL_64[..8].to_vec();
    big[6] = 2;
    big.extend_from_slice(&(1u32 << 20).to_le_bytes());
    let claims = dir.join("claims.npy");
    std::fs::write(&claims, &big).unwrap();
    assert_eq!(
        npy::load(&claims, npy::read_label_volume)
            .unwrap_err()
            .message,
        "the .npy header claims 1048588 bytes, above the limit 65536"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn f32_arrays_of_any_rank_are_written_as_numpy_writes_them() {
    // NumPy's own bytes for a 3x4 float32 array: the rank-generic writer matches them exactly.
    let depth = npy::read_f32_2d(DEPTH_F4).unwrap();
    assert_eq!(npy::write_f32(&[3, 4], &depth.data).unwrap(), DEPTH_F4);
    // Rank 4 (per-voxel class probabilities [X, Y, Z, C]): the header and the data round-trip.
    let data: Vec<f32> = (0..2 * 3 * 4 * 5).map(|i| i as f32 * 0.25 - 3.0).collect();
    let bytes = npy::write_f32(&[2, 3, 4, 5], &data).unwrap();
    let (header, body) = npy::parse(&bytes).unwrap();
    assert_eq!(
        (header.descr.as_str(), header.shape),
        ("<f4", vec![2, 3, 4, 5])
    );
    assert!(!header.fortran_order);
    let back: Vec<f32> = body
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    assert_eq!(back, data);
    assert_eq!(
        npy::write_f32(&[2, 3], &[0.0; 5]),
        Err(NpyError::DataLength {
            expected: 24,
            found: 20
        })
    );
    assert_eq!(
        npy::write_f32(&[usize::MAX, 2], &[]),
        Err(NpyError::ShapeOverflow)
    );
}
