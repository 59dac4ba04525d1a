//! The projection tables of a camera set-up and their file (`docs/network.md` section 4).

mod common;

use common::{small_config, small_pal};
use model::{GridName, Tables, ViewName};
use safetensors::SafeTensors;

#[test]
fn the_file_holds_exactly_the_views_and_grids_used() {
    let cfg = small_config(|v| v["grid_type"] = "cartesian".into());
    let t = Tables::build(&cfg, None).unwrap();
    assert_eq!(t.cart_dims, [[32, 32, 4], [16, 16, 2], [8, 8, 1]]);
    assert!(t.polar_dims.is_empty() && t.cross.is_empty());
    let bytes = t.to_safetensors().unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut names = st.names();
    names.sort();
    let mut want = Vec::new();
    for l in 0..3 {
        want.push(format!("er.cart.{l}.mask"));
        for i in 0..3 {
            want.push(format!("er.cart.{l}.{i}.positions"));
        }
    }
    want.sort();
    assert_eq!(names, want);
    let p = st.tensor("er.cart.1.2.positions").unwrap();
    assert_eq!(p.shape(), &[16 * 16 * 2, 2]);
    let meta = SafeTensors::read_metadata(&bytes).unwrap().1;
    let meta = meta.metadata().clone().unwrap();
    assert_eq!(meta["wrap.er"], "true");
    assert_eq!(meta["dims.cart.2"], "8,8,1");
    assert_eq!(meta["feature_size.er.0"], "8,16");
    assert_eq!(meta.len(), 1 + 3 + 3);
}

#[test]
fn dual_tables_have_both_views_and_the_cross_index() {
    let cfg = small_config(|v| {
        v["projection"] = "dual".into();
        v["raw"] = serde_json::json!({"width": 64, "height": 64});
    });
    let t = Tables::build(&cfg, Some(&small_pal())).unwrap();
    assert_eq!(t.polar_dims, [[16, 64, 4], [8, 32, 2], [4, 16, 1]]);
    assert!(!t.view(ViewName::Raw).unwrap().wrap);
    let raw = t.level(ViewName::Raw, GridName::Polar, 0).unwrap();
    let seen = raw.table.visible();
    assert!(
        seen > 0 && seen < raw.table.len(),
        "the PAL sees part of the grid: {seen}"
    );
    let bytes = t.to_safetensors().unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.len(), 2 * 2 * 3 * 4 + 3);
    let j = st.tensor("j.0").unwrap();
    assert_eq!(j.shape(), &[32 * 32 * 4]);
    let j: Vec<i32> = j
        .data()
        .chunks_exact(4)
        .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    assert!(j.iter().all(|&v| (-1..16 * 64 * 4).contains(&v)));
}

#[test]
fn camera_problems_are_errors() {
    let cfg = small_config(|v| {
        v["projection"] = "raw".into();
        v["raw"] = serde_json::json!({"width": 64, "height": 48});
    });
    assert_eq!(
        Tables::build(&cfg, None).unwrap_err().to_string(),
        "projection `raw` needs the raw camera's calibration"
    );
}

#[test]
fn a_calibration_of_another_size_is_resized_to_the_raw_view() {
    let cfg = small_config(|v| {
        v["projection"] = "raw".into();
        v["raw"] = serde_json::json!({"width": 64, "height": 48});
    });
    let pal = small_pal();
    let by_hand = model::RawCamera {
        model: pal.model.resized(64, 48).unwrap(),
        annulus: pal.annulus,
    };
    assert_eq!(
        Tables::build(&cfg, Some(&pal)).unwrap(),
        Tables::build(&cfg, Some(&by_hand)).unwrap()
    );
    let half = small_config(|v| {
        v["projection"] = "raw".into();
        v["raw"] = serde_json::json!({"width": 32, "height": 32});
    });
    let resized = pal.resized(32, 32).unwrap();
    assert_eq!(resized.annulus, pal.annulus.map(|a| a.map(|r| r / 2.0)));
    assert_eq!(
        Tables::build(&half, Some(&pal)).unwrap(),
        Tables::build(&half, Some(&resized)).unwrap()
    );
}

#[test]
fn writing_is_atomic() {
    let cfg = small_config(|_| {});
    let t = Tables::build(&cfg, None).unwrap();
    let dir = std::env::temp_dir().join(format!("model-tables-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("t.safetensors");
    t.write(&p).unwrap();
    assert_eq!(
        std::fs::read(&p).unwrap().len(),
        t.to_safetensors().unwrap().len()
    );
    assert_eq!(
        std::fs::read_dir(&dir).unwrap().count(),
        1,
        "no temporary file left"
    );
    let missing = dir.join("no/such/dir/t.safetensors");
    let e = t.write(&missing).unwrap_err().to_string();
    assert!(
        e.starts_with(&format!("{}: cannot write: ", missing.display())),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
