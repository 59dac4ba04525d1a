//! Weights files: the expected keys, one error listing every misfit, the `config` metadata,
//! malformed files, BatchNorm folding.

mod common;

use std::collections::HashMap;

use common::small_config;
use model::{ModelConfig, Network, Tables, Weights, expected_tensors};
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

/// Rewrites the safetensors `bytes`: `edit` gets `(name, dtype, shape, data)` of every tensor
/// and the metadata.
fn rewrite(
    bytes: &[u8],
    edit: impl FnOnce(&mut Vec<(String, Dtype, Vec<usize>, Vec<u8>)>, &mut HashMap<String, String>),
) -> Vec<u8> {
    let st = SafeTensors::deserialize(bytes).unwrap();
    let mut meta = SafeTensors::read_metadata(bytes)
        .unwrap()
        .1
        .metadata()
        .clone()
        .unwrap_or_default();
    let mut list: Vec<_> = st
        .tensors()
        .into_iter()
        .map(|(n, t)| (n, t.dtype(), t.shape().to_vec(), t.data().to_vec()))
        .collect();
    edit(&mut list, &mut meta);
    let views: Vec<(String, TensorView<'_>)> = list
        .iter()
        .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    safetensors::serialize(views, Some(meta)).unwrap()
}

/// `bytes` refused as weights of `cfg`, from a file named as `start` begins; the message.
fn refused_with(bytes: &[u8], cfg: &ModelConfig, start: &str) -> String {
    let file = start.split(':').next().unwrap_or_default();
    let e = Weights::from_bytes(bytes, file, cfg)
        .unwrap_err()
        .to_string();
    assert!(e.starts_with(start), "{e}");
    e
}

#[test]
fn random_weights_round_trip_and_cover_every_key() {
    let cfg = small_config(|_| {});
    let w = Weights::random(&cfg, 11);
    let bytes = w.to_safetensors().unwrap();
    let back = Weights::from_bytes(&bytes, "w.safetensors", &cfg).unwrap();
    assert_eq!(back, w);
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let specs = expected_tensors(&cfg);
    assert_eq!(st.len(), specs.len());
    for s in &specs {
        assert_eq!(
            st.tensor(&s.name).unwrap().shape(),
            &s.shape[..],
            "{}",
            s.name
        );
    }
    // Spot checks of the key names and PyTorch shapes of docs/network.md section 3.
    let shape = |n: &str| specs.iter().find(|s| s.name == n).map(|s| s.shape.clone());
    let expected: [(&str, Option<&[usize]>); 18] = [
        ("encoders.er.stem.conv.weight", Some(&[8, 3, 3, 3][..])),
        ("encoders.er.blocks.0.expand.conv.weight", None),
        (
            "encoders.er.blocks.1.expand.conv.weight",
            Some(&[32, 8, 1, 1][..]),
        ),
        (
            "encoders.er.blocks.1.dw.conv.weight",
            Some(&[32, 1, 3, 3][..]),
        ),
        (
            "encoders.er.blocks.1.se.reduce.weight",
            Some(&[2, 32, 1, 1][..]),
        ),
        (
            "encoders.er.decoder.1.conv.weight",
            Some(&[16, 24 + 16, 3, 3][..]),
        ),
        ("encoders.er.heads.2.proj.weight", Some(&[8, 24, 1, 1][..])),
        ("gdc.er.0.weight", Some(&[2, 8][..])),
        ("lift.er.polar.2.weight", Some(&[3, 8][..])),
        ("p2c.1.reduce.weight", Some(&[8, 16, 1, 1, 1][..])),
        ("decoder3d.down.1.pw.weight", Some(&[16, 12, 1, 1, 1][..])),
        ("decoder3d.amoe.0.ca.fc1.weight", Some(&[2, 8, 1, 1, 1][..])),
        (
            "decoder3d.amoe.0.sa.conv.weight",
            Some(&[1, 2, 7, 7, 7][..]),
        ),
        ("decoder3d.amoe.2.gate.weight", Some(&[4, 1, 3, 3, 3][..])),
        (
            "decoder3d.amoe.1.experts.3.fc2.weight",
            Some(&[12, 16, 1, 1, 1][..]),
        ),
        ("decoder3d.head.weight", Some(&[11, 8, 1, 1, 1][..])),
        ("decoder3d.aux.2.weight", Some(&[11, 16, 1, 1, 1][..])),
        ("decoder3d.dec.2.dw.weight", None),
    ];
    for (name, dims) in expected {
        assert_eq!(shape(name).as_deref(), dims, "{name}");
    }
}

#[test]
fn every_misfit_is_listed_in_one_error() {
    let cfg = small_config(|_| {});
    let bytes = Weights::random(&cfg, 1).to_safetensors().unwrap();
    let bad = rewrite(&bytes, |list, _| {
        list.retain(|(n, ..)| n != "decoder3d.head.bias" && n != "gdc.er.1.weight");
        list.push((
            "decoder3d.extra.weight".into(),
            Dtype::F32,
            vec![1],
            vec![0; 4],
        ));
        list.push((
            "encoders.er.blocks.0.dw.bn.num_batches_tracked".into(),
            Dtype::I64,
            vec![],
            vec![0; 8],
        ));
        for (n, d, s, b) in list.iter_mut() {
            if n == "p2c.0.align.weight" {
                *s = vec![8, 8];
            }
            if n == "decoder3d.up.0.bias" {
                *d = Dtype::I32;
            }
            if n == "lift.er.cart.0.bias" {
                *d = Dtype::F64;
                *s = vec![3];
                *b = vec![0; 24];
            }
        }
    });
    let e = Weights::from_bytes(&bad, "bad.safetensors", &cfg).unwrap_err();
    assert_eq!(
        e.to_string(),
        "bad.safetensors: weights do not fit config `small`: 2 missing (gdc.er.1.weight [2, 8], \
         decoder3d.head.bias [11]); 1 unexpected (decoder3d.extra.weight); 3 mis-shaped \
         (lift.er.cart.0.bias is F64 instead of F32, p2c.0.align.weight is [8, 8] instead of \
         [8, 8, 1, 1, 1], decoder3d.up.0.bias is I32 instead of F32)"
    );
    // `num_batches_tracked` alone is accepted.
    let ok = rewrite(&bytes, |list, _| {
        list.push((
            "encoders.er.stem.bn.num_batches_tracked".into(),
            Dtype::I64,
            vec![],
            vec![0; 8],
        ));
    });
    Weights::from_bytes(&ok, "ok.safetensors", &cfg).unwrap();
}

#[test]
fn weights_of_another_config_are_refused() {
    let a = small_config(|v| v["name"] = "a".into());
    let b = small_config(|v| {
        v["name"] = "b".into();
        v["gdc"] = false.into();
        v["amoe"]["experts"] = 2.into();
    });
    let bytes = Weights::random(&a, 1).to_safetensors().unwrap();
    let e = Weights::from_bytes(&bytes, "a.safetensors", &b).unwrap_err();
    assert_eq!(
        e.to_string(),
        "a.safetensors: weights were exported for config `a`, which differs from `b` in: \
         amoe, gdc"
    );
    // Only the name differs: the same network.
    let renamed = small_config(|v| v["name"] = "renamed".into());
    Weights::from_bytes(&bytes, "a.safetensors", &renamed).unwrap();
    // Metadata that is not a config.
    let junk = rewrite(&bytes, |_, meta| {
        meta.insert("config".into(), "{\"name\": 1}".into());
    });
    refused_with(
        &junk,
        &a,
        "j.safetensors: the `config` metadata is not a valid config: invalid type",
    );
    // Without metadata the tensors decide.
    let bare = rewrite(&bytes, |_, meta| meta.clear());
    Weights::from_bytes(&bare, "bare.safetensors", &a).unwrap();
    // A network refuses weights checked against another configuration.
    let w = Weights::from_bytes(&bytes, "a.safetensors", &renamed).unwrap();
    let t = Tables::build(&a, None).unwrap();
    let e = Network::new(tensor::Reference, &a, &w, &t).err().unwrap();
    assert_eq!(
        e.to_string(),
        "the weights were checked against config `renamed`, not `a`"
    );
}

#[test]
fn malformed_files_are_errors_naming_the_file() {
    let cfg = ModelConfig::preset("tiny").unwrap();
    let e = Weights::load("/nonexistent/w.safetensors", &cfg).unwrap_err();
    assert_eq!(
        e.to_string(),
        "/nonexistent/w.safetensors: cannot read: No such file or directory (os error 2)"
    );
    let e = Weights::from_bytes(b"abc", "short.safetensors", &cfg).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("short.safetensors: not a safetensors file: "),
        "{e}"
    );
    // A header length past the end of the file.
    let mut huge = 1_000_000u64.to_le_bytes().to_vec();
    huge.extend_from_slice(b"{}");
    let e = Weights::from_bytes(&huge, "huge.safetensors", &cfg).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("huge.safetensors: not a safetensors file: "),
        "{e}"
    );
    // Tensor offsets past the end of the data.
    let small = small_config(|_| {});
    let mut bytes = Weights::random(&small, 1).to_safetensors().unwrap();
    bytes.truncate(bytes.len() - 4);
    let e = Weights::from_bytes(&bytes, "cut.safetensors", &small).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("cut.safetensors: not a safetensors file: "),
        "{e}"
    );
}

/// `Weights::load` reads the header, then exactly the data it declares: a file with bytes after
/// the data (a 3 GiB file whose header is a small model's used to be read whole), a cut file, a
/// header length above the limit and `/dev/zero` are refused naming the file; the exact file loads.
#[test]
fn load_checks_the_header_against_the_file_before_reading_it() {
    let small = small_config(|_| {});
    let bytes = Weights::random(&small, 1).to_safetensors().unwrap();
    let dir = std::env::temp_dir().join(format!("model-weights-load-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = |name: &str, b: &[u8]| {
        let p = dir.join(name);
        std::fs::write(&p, b).unwrap();
        p
    };
    let exact = file("exact.safetensors", &bytes);
    Weights::load(&exact, &small).unwrap();
    let header = u64::from_le_bytes(bytes[..8].try_into().unwrap());
    let data = bytes.len() as u64 - 8 - header;
    let longer = file("longer.safetensors", &[&bytes[..], &[0u8; 4096]].concat());
    assert_eq!(
        Weights::load(&longer, &small).unwrap_err().to_string(),
        format!(
            "{}: the header's tensors end at data byte {data} but the file holds more (truncated or \
             lying header)",
            longer.display()
        )
    );
    let cut = file("cut.safetensors", &bytes[..bytes.len() - 4]);
    assert_eq!(
        Weights::load(&cut, &small).unwrap_err().to_string(),
        format!(
            "{}: the header's tensors end at data byte {data} but the file holds {} (truncated or \
             lying header)",
            cut.display(),
            data - 4
        )
    );
    let mut claims = (1u64 << 40).to_le_bytes().to_vec();
    claims.extend_from_slice(b"{}");
    let claims = file("claims.safetensors", &claims);
    assert_eq!(
        Weights::load(&claims, &small).unwrap_err().to_string(),
        format!(
            "{}: not a safetensors file: the header claims 1099511627776 bytes, above the limit \
             16777216",
            claims.display()
        )
    );
    let e = Weights::load("/dev/zero", &small).unwrap_err().to_string();
    assert!(
        e.starts_with("/dev/zero: not a safetensors file: header: "),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn batch_norm_folds_into_the_conv() {
    let cfg = small_config(|_| {});
    let w = Weights::random(&cfg, 5);
    let p = "encoders.er.stem";
    let (folded, shift) = w
        .conv_bn(&format!("{p}.conv"), &format!("{p}.bn"), 8)
        .unwrap();
    let conv = w.get(&format!("{p}.conv.weight")).unwrap();
    let g = w.get(&format!("{p}.bn.weight")).unwrap();
    let b = w.get(&format!("{p}.bn.bias")).unwrap();
    let m = w.get(&format!("{p}.bn.running_mean")).unwrap();
    let v = w.get(&format!("{p}.bn.running_var")).unwrap();
    for o in 0..8 {
        let s = f64::from(g[o]) / (f64::from(v[o]) + 1e-5).sqrt();
        for i in 0..27 {
            let want = f64::from(conv[o * 27 + i]) * s;
            assert!((f64::from(folded[o * 27 + i]) - want).abs() <= 1e-6 * want.abs().max(1e-3));
        }
        let want = f64::from(b[o]) - f64::from(m[o]) * s;
        assert!((f64::from(shift[o]) - want).abs() <= 1e-6);
    }
}

/// Meaning, not only syntax: a NaN or infinite weight and a negative BatchNorm variance (which
/// used to give an all-empty volume with exit 0) are refused, naming the tensor and the element.
#[test]
fn non_finite_weights_and_negative_variances_are_refused() {
    let small = small_config(|_| {});
    let bytes = Weights::random(&small, 1).to_safetensors().unwrap();
    let var = expected_tensors(&small)
        .into_iter()
        .find(|s| s.name.ends_with(".running_var"))
        .unwrap()
        .name;
    let head = "decoder3d.head.weight";
    let edited = rewrite(&bytes, |list, _| {
        for (name, _, _, data) in list.iter_mut() {
            if *name == head {
                data[8..12].copy_from_slice(&f32::NAN.to_le_bytes());
            }
            if *name == var {
                data[4..8].copy_from_slice(&(-0.5f32).to_le_bytes());
            }
        }
    });
    let e = refused_with(
        &edited,
        &small,
        "bad.safetensors: weights do not fit config `",
    );
    for part in [
        "2 with bad values (".to_string(),
        format!("{head} holds NaN at element 2"),
        format!("{var} holds the negative variance -0.5 at element 1"),
    ] {
        assert!(e.contains(&part), "{part} not in {e}");
    }
}
