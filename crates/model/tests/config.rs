//! Configuration files: the presets load, every problem is one error naming the file (or
//! preset) and the problem.

mod common;

use model::{GridName, ModelConfig, ViewName};

fn write(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("model-config-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// The tiny preset's JSON with `edit` applied, as a file; returns the error of loading it.
fn load_err(name: &str, edit: impl FnOnce(&mut serde_json::Value)) -> (String, String) {
    let mut v: serde_json::Value =
        serde_json::from_str(include_str!("../../../configs/tiny.json")).unwrap();
    edit(&mut v);
    let p = write(name, &v.to_string());
    let e = ModelConfig::load(&p).unwrap_err().to_string();
    (p.display().to_string(), e)
}

#[test]
fn presets_load_and_match_the_files() {
    for name in ModelConfig::preset_names() {
        let c = ModelConfig::preset(name).unwrap();
        assert_eq!(c.name, name);
        let path = format!("{}/../../configs/{name}.json", env!("CARGO_MANIFEST_DIR"));
        assert_eq!(ModelConfig::load(&path).unwrap(), c);
        assert_eq!(ModelConfig::from_arg(name).unwrap(), c);
        assert_eq!(ModelConfig::from_arg(&path).unwrap(), c);
        // The JSON written back parses to the same configuration.
        assert_eq!(
            ModelConfig::from_json(&c.to_json(), "round trip").unwrap(),
            c
        );
    }
    let tiny = ModelConfig::preset("tiny").unwrap();
    assert_eq!(tiny.n_classes(), 11);
    assert_eq!(tiny.views(), [ViewName::Er]);
    assert_eq!(tiny.grids(), [GridName::Cart, GridName::Polar]);
    let taps = tiny.taps().unwrap();
    assert_eq!(taps.channels, [24, 32, 48]);
    assert_eq!(tiny.polar_grid().unwrap().dims(), [32, 128, 8]);
    let q = ModelConfig::preset("paper-quadocc").unwrap();
    assert_eq!(q.views(), [ViewName::Er, ViewName::Raw]);
    assert_eq!(q.n_classes(), 7);
}

#[test]
fn unknown_preset_and_missing_file() {
    assert_eq!(
        ModelConfig::preset("huge").unwrap_err().to_string(),
        "no preset `huge` (presets: tiny, paper-h3o, paper-quadocc)"
    );
    let e = ModelConfig::load("/nonexistent/x.json")
        .unwrap_err()
        .to_string();
    assert_eq!(
        e,
        "/nonexistent/x.json: cannot read: No such file or directory (os error 2)"
    );
}

#[test]
fn unknown_keys_are_errors() {
    let (p, e) = load_err("unknown.json", |v| v["dropout"] = 0.1.into());
    assert!(
        e.starts_with(&format!(
            "{p}: invalid config: unknown field `dropout`, expected one of"
        )),
        "{e}"
    );
    let (p, e) = load_err("unknown-nested.json", |v| {
        v["amoe"]["temperature"] = 2.into()
    });
    assert!(
        e.starts_with(&format!("{p}: invalid config: unknown field `temperature`")),
        "{e}"
    );
    let (p, e) = load_err("bad-enum.json", |v| v["grid_type"] = "spherical".into());
    assert!(
        e.starts_with(&format!("{p}: invalid config: unknown variant `spherical`")),
        "{e}"
    );
    let (p, e) = load_err("no-amoe.json", |v| {
        v.as_object_mut().unwrap().remove("amoe");
    });
    assert!(
        e.starts_with(&format!("{p}: invalid config: missing field `amoe`")),
        "{e}"
    );
    let p = write("not-json.json", "{\"name\": ");
    let e = ModelConfig::load(&p).unwrap_err().to_string();
    assert!(
        e.starts_with(&format!("{}: invalid config: EOF", p.display())),
        "{e}"
    );
}

#[test]
fn exposure_is_optional() {
    let tiny: serde_json::Value =
        serde_json::from_str(include_str!("../../../configs/tiny.json")).unwrap();
    let with = |value: Option<&str>| {
        let mut v = tiny.clone();
        match value {
            Some(e) => v["exposure"] = e.into(),
            None => {
                v.as_object_mut().unwrap().remove("exposure");
            }
        }
        ModelConfig::from_json(&v.to_string(), "test")
    };
    assert_eq!(with(None).unwrap().exposure, model::Exposure::Fixed);
    assert_eq!(
        with(Some("fixed")).unwrap().exposure,
        model::Exposure::Fixed
    );
    assert_eq!(with(Some("auto")).unwrap().exposure, model::Exposure::Auto);
    let e = with(Some("bright")).unwrap_err().to_string();
    assert!(e.contains("unknown variant `bright`"), "{e}");
}

#[test]
fn inconsistent_configs_are_errors() {
    type Edit = Box<dyn FnOnce(&mut serde_json::Value)>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "width.json",
            Box::new(|v| v["er"]["width"] = 392.into()),
            "er.width 392 is not a positive multiple of 16",
        ),
        (
            "dual.json",
            Box::new(|v| v["projection"] = "dual".into()),
            "projection `dual` needs a `raw` entry",
        ),
        (
            "levels.json",
            Box::new(|v| v["grid"]["levels"] = 2.into()),
            "grid.levels is 2, must be 3 (the decoder has three levels)",
        ),
        (
            "groups.json",
            Box::new(|v| v["gn_groups"] = 5.into()),
            "gn_groups 5 does not divide the decoder width 24 at scale 4",
        ),
        (
            "taps.json",
            Box::new(|v| v["encoder"]["stages"][3]["stride"] = 1.into()),
            "encoder stages must reach the taps 4, 8 and 16 (block strides: 2, 4, 4, 8, 8, 8, 8)",
        ),
        (
            "deep.json",
            Box::new(|v| v["encoder"]["stages"][0]["stride"] = 2.into()),
            "encoder block 5 reaches stride 32; the deepest tap is 16",
        ),
        (
            "kernel.json",
            Box::new(|v| v["encoder"]["stages"][1]["kernel"] = 4.into()),
            "encoder.stages[1].kernel 4 must be odd",
        ),
        (
            "scale.json",
            Box::new(|v| v["scales"] = serde_json::json!([4, 32])),
            "scales[1] = 32 is not one of 4, 8, 16",
        ),
        (
            "voxel.json",
            Box::new(|v| v["grid"]["voxel"] = 0.3.into()),
            "grid dims [85, 85, 10] do not halve twice (each must be a multiple of 4)",
        ),
        (
            "topk.json",
            Box::new(|v| v["amoe"]["experts"] = 1.into()),
            "amoe.gate `topk` routes to 2 experts but there are 1",
        ),
        (
            "polar.json",
            Box::new(|v| v["polar"]["phi_bins"] = 90.into()),
            "polar grid dims [32, 90, 8] do not halve twice (each must be a multiple of 4)",
        ),
    ];
    for (name, edit, want) in cases {
        let (p, e) = if name == "topk.json" {
            load_err(name, |v| {
                v["amoe"]["gate"] = "topk".into();
                edit(v);
            })
        } else {
            load_err(name, edit)
        };
        assert_eq!(e, format!("{p}: {want}"));
    }
    // A preset's origin is named too.
    let e = ModelConfig::from_json("{}", "preset `x`")
        .unwrap_err()
        .to_string();
    assert_eq!(
        e,
        "preset `x`: invalid config: missing field `name` at line 1 column 2"
    );
}

#[test]
fn every_committed_config_loads_and_switches_what_its_name_says() {
    let root = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."));
    let mut seen = 0;
    for dir in ["configs", "configs/ablations", "models/tiny"] {
        for entry in std::fs::read_dir(root.join(dir)).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "json") {
                let c = ModelConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
                let stem = path.file_stem().unwrap().to_string_lossy().into_owned();
                match stem.as_str() {
                    "k1" | "k2" | "k8" => {
                        assert_eq!(c.amoe.unwrap().experts.to_string(), stem[1..], "{stem}")
                    }
                    "grid-cartesian" => assert_eq!(c.grids(), [GridName::Cart]),
                    "grid-polar" => assert_eq!(c.grids(), [GridName::Polar]),
                    "q0-tiny" => {
                        assert!(c.amoe.is_none() && !c.gdc && c.grids() == [GridName::Cart]);
                        assert_eq!(c.exposure, model::Exposure::Auto);
                    }
                    "res128" => assert_eq!(c.cartesian_grid().unwrap().dims(), [128, 128, 16]),
                    "exposure-fixed" => assert_eq!(c.exposure, model::Exposure::Fixed),
                    "tiny" | "config" => {
                        assert_eq!(c.exposure, model::Exposure::Auto, "{}", path.display())
                    }
                    _ => {}
                }
                seen += 1;
            }
        }
    }
    assert!(seen >= 15, "{seen} configs");
}

#[test]
fn a_fov_crop_is_the_config_of_the_forward_columns() {
    let tiny = ModelConfig::preset("tiny").unwrap();
    assert!(
        !tiny.to_json().contains("azimuth_deg"),
        "a full turn is not written"
    );
    // 90 of 360 degrees of 384 columns, centred on column 192 (forward).
    let (c90, first) = tiny.crop_fov(90.0).unwrap();
    assert_eq!((c90.er.width, first), (96, 144));
    let [a0, a1] = c90.er.azimuth_deg;
    assert!(
        (a0 + 45.0).abs() < 1e-9 && (a1 - 45.0).abs() < 1e-9,
        "{a0} {a1}"
    );
    assert_eq!(ModelConfig::from_json(&c90.to_json(), "crop").unwrap(), c90);
    assert_eq!(tiny.crop_fov(360.0).unwrap(), (tiny.clone(), 0));
    for (fov, message) in [
        (100.0, "not a whole number of columns"),
        (22.5, "not a multiple of 16"),
        (400.0, "wider than the image"),
    ] {
        let e = tiny.crop_fov(fov).unwrap_err().to_string();
        assert!(e.contains(message), "{fov}: {e}");
    }
    // Its tables do not wrap, its feature maps are a quarter as wide, and a voxel it sees is
    // seen by the panorama `first` columns further right.
    let full = model::Tables::build(&tiny, None).unwrap();
    let crop = model::Tables::build(&c90, None).unwrap();
    assert!(full.views[0].wrap && !crop.views[0].wrap);
    for (f, c) in full.views[0]
        .feature_sizes
        .iter()
        .zip(&crop.views[0].feature_sizes)
    {
        assert_eq!((c[0], 4 * c[1]), (f[0], f[1]));
    }
    for ((_, full_levels), (_, crop_levels)) in full.views[0].grids.iter().zip(&crop.views[0].grids)
    {
        for (lf, lc) in full_levels.iter().zip(crop_levels) {
            let (tf, tc) = (&lf.table, &lc.table);
            let ratio = tc.visible() as f64 / tf.visible() as f64;
            assert!((0.2..0.3).contains(&ratio), "{ratio}");
            for n in 0..tc.mask().len() {
                if tc.mask()[n] {
                    assert!(tf.mask()[n]);
                    let shift = tf.positions()[n].x - f64::from(first) - tc.positions()[n].x;
                    assert!(shift.abs() < 1e-9, "{shift}");
                    assert_eq!(tf.positions()[n].y, tc.positions()[n].y);
                }
            }
        }
    }
    // The weights carry over to the crop and to nothing else.
    let w = model::Weights::random(&tiny, 1);
    let wc = w.for_crop(&c90).unwrap();
    assert_eq!(wc.config(), &c90);
    assert_eq!(
        wc.get("decoder3d.head.weight").unwrap(),
        w.get("decoder3d.head.weight").unwrap()
    );
    let mut other = c90.clone();
    other.aux_heads = !other.aux_heads;
    let e = w.for_crop(&other).unwrap_err().to_string();
    assert!(e.contains("is not a FoV crop of `tiny`"), "{e}");
}

/// The absurd sizes of the hostile-input survey (each used to grow to gigabytes or abort with
/// "capacity overflow"): refused by `validate` at once, one line naming the field, the value and
/// the ceiling; every committed config stays far below `largest_activation_bytes`'s limit.
#[test]
fn sizes_beyond_the_limits_are_refused_before_anything_is_built() {
    type Edit = Box<dyn FnOnce(&mut serde_json::Value)>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "repeats.json",
            Box::new(|v| v["encoder"]["stages"][1]["repeats"] = 1_000_000_000u64.into()),
            "encoder.stages[1].repeats = 1000000000 exceeds the limit 64",
        ),
        (
            "voxel.json",
            Box::new(|v| v["grid"]["voxel"] = 1e-4.into()),
            "grid [-12.8, -12.8, -2.0]..[12.8, 12.8, 1.2] at voxel 0.0001 m has 2.097e15 voxels, \
             above the limit 16777216",
        ),
        (
            "bounds.json",
            Box::new(|v| {
                v["grid"]["min"] = serde_json::json!([-20000.0, -20000.0, -2.0]);
                v["grid"]["max"] = serde_json::json!([20000.0, 20000.0, 1.2]);
            }),
            "grid [-20000.0, -20000.0, -2.0]..[20000.0, 20000.0, 1.2] at voxel 0.4 m has 8.000e10 \
             voxels, above the limit 16777216",
        ),
        (
            "rho.json",
            Box::new(|v| v["polar"]["rho_bins"] = 1_000_000_000u64.into()),
            "polar.rho_bins = 1000000000 exceeds the limit 4096",
        ),
        (
            "polar.json",
            Box::new(|v| {
                v["polar"]["rho_bins"] = 4096.into();
                v["polar"]["phi_bins"] = 4096.into();
            }),
            "polar grid 4096 x 4096 x 8 has 1.342e8 voxels, above the limit 16777216",
        ),
        (
            "features.json",
            Box::new(|v| v["features"] = 1_000_000_000u64.into()),
            "features = 1000000000 exceeds the limit 4096",
        ),
        (
            "channels.json",
            Box::new(|v| v["encoder"]["stages"][0]["channels"] = 1_000_000_000u64.into()),
            "encoder.stages[0].channels = 1000000000 exceeds the limit 4096",
        ),
        (
            "decoder3d.json",
            Box::new(|v| v["decoder3d"][0] = 1_000_000_000u64.into()),
            "decoder3d[0] = 1000000000 exceeds the limit 4096",
        ),
        (
            "se.json",
            Box::new(|v| v["encoder"]["se_ratio"] = 1e300.into()),
            "encoder.se_ratio = 1e300 exceeds the limit 1",
        ),
        (
            "kernel.json",
            Box::new(|v| v["encoder"]["stages"][1]["kernel"] = 999_999_999u64.into()),
            "encoder.stages[1].kernel = 999999999 exceeds the limit 31",
        ),
        (
            "experts.json",
            Box::new(|v| v["amoe"]["experts"] = 1_000_000_000u64.into()),
            "amoe.experts = 1000000000 exceeds the limit 64",
        ),
        (
            "side.json",
            Box::new(|v| v["er"]["width"] = 65536.into()),
            "er.width = 65536 exceeds the limit 8192",
        ),
        (
            "activation.json",
            Box::new(|v| {
                v["er"]["width"] = 8192.into();
                v["er"]["height"] = 4096.into();
                v["encoder"]["stem"] = 1024.into();
            }),
            "the network's largest activation would be 34359738368 bytes (32.0 GiB), above the \
             limit 4294967296 (4 GiB)",
        ),
    ];
    for (name, edit, want) in cases {
        let (p, e) = load_err(name, edit);
        assert_eq!(e, format!("{p}: {want}"));
    }
    for name in ModelConfig::preset_names() {
        let c = ModelConfig::preset(name).unwrap();
        let voxels = c.cartesian_grid().unwrap().dims().iter().product::<usize>() as u64;
        let bytes = c.largest_activation_bytes(voxels);
        assert!(
            bytes < model::limits::ACTIVATION_BYTES / 8,
            "{name}: {bytes}"
        );
    }
}

/// A config file above `MAX_CONFIG_BYTES` (here a valid config padded with 1 MiB of spaces)
/// and `/dev/zero` are refused naming the file, without reading them whole.
#[test]
fn config_files_are_capped() {
    let padded = format!(
        "{}{}",
        include_str!("../../../configs/tiny.json"),
        " ".repeat(1 << 20)
    );
    let p = write("padded.json", &padded);
    assert_eq!(
        ModelConfig::load(&p).unwrap_err().to_string(),
        format!(
            "{}: larger than the limit of 1048576 bytes for a config",
            p.display()
        )
    );
    let e = ModelConfig::load("/dev/zero").unwrap_err().to_string();
    assert!(e.starts_with("/dev/zero: "), "{e}");
}
