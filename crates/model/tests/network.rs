//! The network with seeded random weights: the CPU backend (and the Vulkan backend where a
//! device exists) computes every golden stage as the reference oracle does (max relative
//! error 1e-4, argmax agreement >= 99.99%), for the switches of the paper's ablations.

mod common;

use common::{agreement, max_rel, random_input, small_config, small_pal};
use model::{ModelConfig, Network, Seam, Tables, Trace, Weights};
use tensor::{BackendError, Reference};

fn trace<B: Seam>(
    b: B,
    cfg: &ModelConfig,
    w: &Weights,
    t: &Tables,
    er: &[f32],
    raw: Option<&[f32]>,
) -> Trace {
    let mut net = Network::new(b, cfg, w, t).unwrap();
    net.run_traced(er, raw).unwrap()
}

/// Every stage of `got` within 1e-4 of `want`, labels agreeing on >= 99.99% of the voxels.
fn assert_close(what: &str, cfg: &ModelConfig, got: &Trace, want: &Trace) {
    assert_eq!(got.stages.len(), want.stages.len());
    for ((n, s, g), (n2, s2, w)) in got.stages.iter().zip(&want.stages) {
        assert_eq!((n, s), (n2, s2));
        let e = max_rel(g, w);
        assert!(e <= 1e-4, "{what}: stage {n} {s}: max rel err {e:.3e}");
    }
    let logits = want.stage("logits").unwrap();
    let a = agreement(&got.labels, &want.labels, logits, cfg.n_classes(), 1e-5);
    assert!(a >= 0.9999, "{what}: argmax agreement {a}");
}

fn check(cfg: &ModelConfig, raw_cam: Option<model::RawCamera>) {
    let tables = Tables::build(cfg, raw_cam.as_ref()).unwrap();
    let w = Weights::random(cfg, 7);
    let er_len = (cfg.er.width * cfg.er.height * 3) as usize;
    let er = if cfg.views().contains(&model::ViewName::Er) {
        random_input(er_len, 1)
    } else {
        Vec::new()
    };
    let raw = cfg
        .image_size(model::ViewName::Raw)
        .filter(|_| cfg.views().contains(&model::ViewName::Raw))
        .map(|[w, h]| random_input((w * h * 3) as usize, 2));
    let want = trace(Reference, cfg, &w, &tables, &er, raw.as_deref());
    // The stages are really there and not degenerate.
    let logits = want.stage("logits").unwrap();
    assert!(logits.iter().any(|&v| v != 0.0) && logits.iter().all(|v| v.is_finite()));
    let got = trace(
        cpu::Cpu::new().unwrap(),
        cfg,
        &w,
        &tables,
        &er,
        raw.as_deref(),
    );
    assert_close(&format!("{} cpu", cfg.name), cfg, &got, &want);
    match gpu_vk::Vulkan::new() {
        Ok(vk) => {
            let got = trace(vk, cfg, &w, &tables, &er, raw.as_deref());
            assert_close(&format!("{} vulkan", cfg.name), cfg, &got, &want);
        }
        Err(BackendError::Unavailable(why)) => eprintln!("SKIP vulkan: {why}"),
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn oneocc_bigrid_er_matches_the_reference() {
    check(&small_config(|_| {}), None);
}

#[test]
fn q0_monoscene_baseline_matches_the_reference() {
    let cfg = small_config(|v| {
        v["name"] = "q0".into();
        v["grid_type"] = "cartesian".into();
        v["sampling"] = "nearest".into();
        v["fusion"] = "sum".into();
        v["gdc"] = false.into();
        v["amoe"] = serde_json::Value::Null;
        v["aux_heads"] = false.into();
    });
    check(&cfg, None);
}

#[test]
fn polar_only_with_uniform_and_topk_gates_matches_the_reference() {
    for gate in ["uniform", "topk"] {
        let cfg = small_config(|v| {
            v["name"] = format!("polar-{gate}").into();
            v["grid_type"] = "polar".into();
            v["amoe"]["gate"] = gate.into();
            v["scales"] = serde_json::json!([16, 4]);
        });
        check(&cfg, None);
    }
}

/// Through the polar grid the graph composes the align conv, the reduce conv (bi-grid) and the
/// decoder's `in_proj` into one step: its `in_proj.{l}` stage is the three convs taken one
/// after the other in `f64` on the graph's own lifted volumes, and `level.{l}` is reported
/// as folded; on the Cartesian grid `level.{l}` stays a stage.
#[test]
fn the_composed_polar_to_cartesian_step_is_its_three_convs() {
    for grid in ["bigrid", "polar", "cartesian"] {
        let cfg = small_config(|v| v["grid_type"] = grid.into());
        let tables = Tables::build(&cfg, None).unwrap();
        let w = Weights::random(&cfg, 11);
        let er = random_input((cfg.er.width * cfg.er.height * 3) as usize, 4);
        let t = trace(cpu::Cpu::new().unwrap(), &cfg, &w, &tables, &er, None);
        if grid == "cartesian" {
            assert!(t.folded.is_empty() && t.stage("level.0").is_some());
            assert!(t.stage("in_proj.0").is_none());
            continue;
        }
        let c = cfg.features;
        // `x W^T + b` of a torch 1x1 conv `p` (`[cout, cin, 1, 1, 1]`) on one voxel
        let conv = |p: &str, x: &[f64]| -> Vec<f64> {
            let (wt, b) = (
                w.get(&format!("{p}.weight")).unwrap(),
                w.get(&format!("{p}.bias")).unwrap(),
            );
            let cin = x.len();
            (0..b.len())
                .map(|o| {
                    f64::from(b[o])
                        + (0..cin)
                            .map(|i| f64::from(wt[o * cin + i]) * x[i])
                            .sum::<f64>()
                })
                .collect()
        };
        for l in 0..3 {
            assert!(
                t.folded.contains(&format!("level.{l}"))
                    && t.stage(&format!("level.{l}")).is_none()
            );
            let polar = t.stage(&format!("lift.er.polar.{l}")).unwrap();
            let cart = t.stage(&format!("lift.er.cart.{l}"));
            let cross = &tables.cross[l];
            let n = cross.cart_dims().iter().product::<usize>();
            let mut want = Vec::new();
            for v in 0..n {
                let gathered: Vec<f64> = match cross.get(v) {
                    Some(pv) => polar[pv * c..(pv + 1) * c]
                        .iter()
                        .map(|&x| f64::from(x))
                        .collect(),
                    None => vec![0.0; c],
                };
                let aligned = conv(&format!("p2c.{l}.align"), &gathered);
                let level = match cart {
                    Some(cv) => {
                        let mut both: Vec<f64> = cv[v * c..(v + 1) * c]
                            .iter()
                            .map(|&x| f64::from(x))
                            .collect();
                        both.extend(aligned);
                        conv(&format!("p2c.{l}.reduce"), &both)
                    }
                    None => aligned,
                };
                want.extend(
                    conv(&format!("decoder3d.in_proj.{l}"), &level)
                        .into_iter()
                        .map(|x| x as f32),
                );
            }
            let got = t.stage(&format!("in_proj.{l}")).unwrap();
            let e = max_rel(got, &want);
            assert!(e <= 1e-5, "{grid} level {l}: max rel err {e:.3e}");
        }
    }
}

/// The PAL projections: dual (a 60-degree ER strip and the raw annulus, QuadOcc classes) and
/// raw only.
#[test]
fn dual_and_raw_only_projections_with_a_pal_match_the_reference() {
    for projection in ["dual", "raw"] {
        let cfg = small_config(|v| {
            v["name"] = projection.into();
            v["projection"] = projection.into();
            v["raw"] = serde_json::json!({"width": 64, "height": 64});
            if projection == "dual" {
                v["er"]["elevation_deg"] = serde_json::json!([-50.0, 10.0]);
                v["classes"] = "quadocc".into();
            }
        });
        check(&cfg, Some(small_pal()));
    }
}

#[test]
fn a_frame_is_repeatable_and_inputs_are_checked() {
    let cfg = small_config(|_| {});
    let tables = Tables::build(&cfg, None).unwrap();
    let w = Weights::random(&cfg, 3);
    let mut net = Network::new(cpu::Cpu::new().unwrap(), &cfg, &w, &tables).unwrap();
    let er = random_input(64 * 32 * 3, 5);
    let a = net.run(&er, None).unwrap();
    let la = net.logits().unwrap();
    let other = random_input(64 * 32 * 3, 6);
    net.run(&other, None).unwrap();
    let b = net.run(&er, None).unwrap();
    assert_eq!(a, b);
    assert_eq!(la, net.logits().unwrap());
    assert_eq!(a.len(), 32 * 32 * 4);
    assert_eq!(net.logits_shape().dims(), &[32, 32, 4, 11]);
    let (c, times) = net.run_timed(&er, None).unwrap();
    assert_eq!(a, c);
    assert!(times.total >= times.enc2d && times.enc2d > 0.0);
    let e = net.run(&er[1..], None).unwrap_err();
    assert_eq!(
        e.to_string(),
        "er input has 6143 values, need 6144 ([32, 64, 3])"
    );
    let e = net.run(&er, Some(&er)).unwrap_err();
    assert_eq!(
        e.to_string(),
        "the projection of config `small` reads no raw image"
    );
}

#[test]
fn normalisation_is_imagenet() {
    let x = model::normalise_rgb(&[0, 128, 255, 255, 0, 0], model::Exposure::Fixed);
    let want = [
        -0.485 / 0.229,
        (128.0 / 255.0 - 0.456) / 0.224,
        (1.0 - 0.406) / 0.225,
        (1.0 - 0.485) / 0.229,
        -0.456 / 0.224,
        -0.406 / 0.225,
    ];
    for (a, b) in x.iter().zip(want) {
        assert!((a - b as f32).abs() < 1e-6);
    }
}

#[test]
fn auto_exposure_scales_the_mean_luma_to_the_target() {
    // Two pixels, luma 0.299*20 + 0.587*40 + 0.114*10 = 30.60 and 0.299*60 = 17.94: mean 24.27,
    // gain 110 / 24.27 = 4.5323...
    let rgb = [20u8, 40, 10, 60, 0, 0];
    let g = model::exposure_gain(&rgb);
    assert!((f64::from(g) - 110.0 / 24.27).abs() < 1e-6, "{g}");
    let x = model::normalise_rgb(&rgb, model::Exposure::Auto);
    for (i, (&v, &xi)) in rgb.iter().zip(&x).enumerate() {
        let c = i % 3;
        let want = ((f64::from(v) * 110.0 / 24.27).min(255.0) / 255.0
            - f64::from(model::IMAGENET_MEAN[c]))
            / f64::from(model::IMAGENET_STD[c]);
        assert!((f64::from(xi) - want).abs() < 1e-5, "{i}: {xi} vs {want}");
    }
    // Clamped at both ends: black gets the top gain, white the bottom one.
    assert_eq!(model::exposure_gain(&[0; 30]), 16.0);
    assert_eq!(model::exposure_gain(&[255; 30]), 0.5);
    // A white image is darkened to half grey: 0.5 * 255 / 255 = 0.5.
    let w = model::normalise_rgb(&[255; 3], model::Exposure::Auto);
    assert!((w[0] - (0.5 - 0.485) / 0.229).abs() < 1e-6);
}

#[test]
fn the_shape_only_plan_is_the_built_networks_workspace() {
    let pal = small_pal();
    for (cfg, raw) in [
        (ModelConfig::preset("tiny").unwrap(), None),
        (
            small_config(|v| {
                v["projection"] = serde_json::json!("dual");
                v["raw"] = serde_json::json!({"width": 64, "height": 64});
            }),
            Some(pal),
        ),
    ] {
        let tables = Tables::build(&cfg, raw.as_ref()).unwrap();
        let w = Weights::random(&cfg, 1);
        let plan = model::Workspace::plan(&cfg, &w, &tables).unwrap();
        let net = Network::new(cpu::Cpu::new().unwrap(), &cfg, &w, &tables).unwrap();
        assert_eq!(plan, net.workspace(), "{}", cfg.name);
        assert!(plan.activations > 0 && plan.total() > plan.activations);
    }
}
