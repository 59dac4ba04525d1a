//! Parity with the PyTorch reference: a golden model folder (`tests/data/net/{model}/`,
//! `docs/network.md` section 5: `config.json`, `weights.safetensors`, `golden.safetensors`,
//! `calib_results.txt` for raw views) and its check on any backend. The end-to-end tolerance:
//! max relative error `|a - b| / max(|b|, rms(b))` <= 1e-4 on every stage the graph makes
//! (`level.{l}` through the polar grid is composed into the step after it, whose stage
//! `in_proj.{l}` is compared in its place),
//! argmax agreement >= 99.99% of the voxels; on a backend that stores activations as IEEE
//! half, [`F16_STAGE_TOLERANCE`] and [`F16_MIN_AGREEMENT`].

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{Error, Result};
use crate::{ModelConfig, Network, RawCamera, Seam, Tables, Weights};

/// The end-to-end tolerance on every stage (max relative error).
pub const STAGE_TOLERANCE: f64 = 1e-4;
/// The least fraction of voxels whose labels must agree.
pub const MIN_AGREEMENT: f64 = 0.9999;
/// The stage tolerance on a backend that stores activations as f16
/// (`tensor::Backend::storage_roundoff` 2^-11), on the relative RMS error ([`rms_rel`]): the
/// roundings of some sixty stored tensors compound through the network (measured on the three
/// goldens on lavapipe: at most 4.3e-3, and 1.75e-2 in a decoder with top-k expert routing,
/// where a rounding can swap a voxel's experts).
pub const F16_STAGE_TOLERANCE: f64 = 3e-2;
/// [`MIN_AGREEMENT`] on a backend that stores activations as f16: voxels whose two best
/// logits are closer than the compounded rounding may swap (measured: 99.71-99.88%).
pub const F16_MIN_AGREEMENT: f64 = 0.995;

/// The error of one stage against the reference.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Metric {
    /// [`max_rel`]: every element (f32 storage).
    MaxRel,
    /// [`rms_rel`]: the stage as a whole (f16 storage, where a few voxels whose top-k
    /// experts swap under the rounding would dominate a maximum).
    RmsRel,
}

impl Metric {
    /// The error of `got` against `want`.
    pub fn error(self, got: &[f32], want: &[f32]) -> f64 {
        match self {
            Metric::MaxRel => max_rel(got, want),
            Metric::RmsRel => rms_rel(got, want),
        }
    }
}

/// What the end-to-end check holds a backend to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EndToEnd {
    /// How a stage's error is measured.
    pub metric: Metric,
    /// The largest error of any stage.
    pub stage_tolerance: f64,
    /// The least fraction of voxels whose labels agree.
    pub min_agreement: f64,
}

impl EndToEnd {
    /// The check for a backend whose stored tensors carry the unit roundoff `u`
    /// (`tensor::Backend::storage_roundoff`): [`max_rel`] within [`STAGE_TOLERANCE`] and
    /// [`MIN_AGREEMENT`] for `u = 0`, else [`rms_rel`] within [`F16_STAGE_TOLERANCE`] and
    /// [`F16_MIN_AGREEMENT`].
    pub fn for_roundoff(u: f64) -> Self {
        if u == 0.0 {
            EndToEnd {
                metric: Metric::MaxRel,
                stage_tolerance: STAGE_TOLERANCE,
                min_agreement: MIN_AGREEMENT,
            }
        } else {
            EndToEnd {
                metric: Metric::RmsRel,
                stage_tolerance: F16_STAGE_TOLERANCE,
                min_agreement: F16_MIN_AGREEMENT,
            }
        }
    }
}

/// One golden model: its configuration, tables, weights, and every stage the reference
/// computed for its fixed input.
pub struct Golden {
    /// The model's configuration.
    pub config: ModelConfig,
    /// The tables Rust builds for it (the same the reference sampled).
    pub tables: Tables,
    /// Its weights.
    pub weights: Weights,
    /// `name -> (shape, values)` of every `f32` stage.
    pub stages: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    /// The reference's labels `[X, Y, Z]`.
    pub labels: Vec<u8>,
}

/// The outcome of [`Golden::check`].
#[derive(Clone, Debug, PartialEq)]
pub struct GoldenReport {
    /// `(stage, error under [`GoldenReport::tolerance`]'s metric)` in name order.
    pub stages: Vec<(String, f64)>,
    /// The fraction of voxels whose labels agree.
    pub agreement: f64,
    /// Stages the reference has and the backend did not produce (or the other way round), or
    /// whose shapes differ.
    pub mismatched: Vec<String>,
    /// What this backend is held to ([`EndToEnd::for_roundoff`]).
    pub tolerance: EndToEnd,
}

impl GoldenReport {
    /// The worst stage and its error.
    pub fn worst(&self) -> (&str, f64) {
        self.stages
            .iter()
            .fold(("", 0.0), |w, (n, e)| if *e >= w.1 { (n, *e) } else { w })
    }

    /// Whether every stage is within the stage tolerance and the labels agree on at least
    /// the least agreement of [`GoldenReport::tolerance`].
    pub fn pass(&self) -> bool {
        self.mismatched.is_empty()
            && self
                .stages
                .iter()
                .all(|(_, e)| *e <= self.tolerance.stage_tolerance)
            && self.agreement >= self.tolerance.min_agreement
    }
}

/// Max relative error `|a - b| / max(|b|, rms(b))` of `got` against `want` (the end-to-end tolerance);
/// infinite when the lengths differ.
pub fn max_rel(got: &[f32], want: &[f32]) -> f64 {
    if got.len() != want.len() {
        return f64::INFINITY;
    }
    let rms =
        (want.iter().map(|&v| f64::from(v).powi(2)).sum::<f64>() / want.len().max(1) as f64).sqrt();
    got.iter()
        .zip(want)
        .map(|(&a, &b)| {
            let d = (f64::from(a) - f64::from(b)).abs();
            if d == 0.0 {
                0.0
            } else {
                d / f64::from(b).abs().max(rms)
            }
        })
        .fold(0.0, f64::max)
}

/// Relative RMS error `||a - b|| / ||b||` of `got` against `want` (0 when both are zero);
/// infinite when the lengths differ.
pub fn rms_rel(got: &[f32], want: &[f32]) -> f64 {
    if got.len() != want.len() {
        return f64::INFINITY;
    }
    let (d2, w2) = got.iter().zip(want).fold((0.0, 0.0), |(d2, w2), (&a, &b)| {
        let (a, b) = (f64::from(a), f64::from(b));
        (d2 + (a - b) * (a - b), w2 + b * b)
    });
    if d2 == 0.0 { 0.0 } else { (d2 / w2).sqrt() }
}

/// The fraction of voxels whose labels agree.
pub fn agreement(got: &[u8], want: &[u8]) -> f64 {
    if got.len() != want.len() || want.is_empty() {
        return 0.0;
    }
    got.iter().zip(want).filter(|(a, b)| a == b).count() as f64 / want.len() as f64
}

impl Golden {
    /// Loads the golden model folder `dir`; errors name the file.
    pub fn load(dir: &Path) -> Result<Self> {
        let config = ModelConfig::load(dir.join("config.json"))?;
        let calib = dir.join("calib_results.txt");
        let raw = match calib.exists() {
            true => Some(RawCamera {
                model: ocam::OcamModel::load(&calib).map_err(|e| Error::Input {
                    problem: format!("{}: {e}", calib.display()),
                })?,
                annulus: None,
            }),
            false => None,
        };
        let tables = Tables::build(&config, raw.as_ref())?;
        let weights = Weights::load(dir.join("weights.safetensors"), &config)?;
        let path = dir.join("golden.safetensors");
        let bad = |m: String| Error::Input {
            problem: format!("{}: {m}", path.display()),
        };
        let bytes = std::fs::read(&path).map_err(|e| bad(e.to_string()))?;
        let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
        let (mut stages, mut labels) = (BTreeMap::new(), Vec::new());
        for (name, t) in st.tensors() {
            match (name.as_str(), t.dtype()) {
                ("labels", safetensors::Dtype::U8) => labels = t.data().to_vec(),
                (_, safetensors::Dtype::F32) => {
                    let v = t
                        .data()
                        .chunks_exact(4)
                        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                        .collect();
                    stages.insert(name, (t.shape().to_vec(), v));
                }
                (_, d) => return Err(bad(format!("stage {name} is {d:?}, need F32 (labels U8)"))),
            }
        }
        Ok(Self {
            config,
            tables,
            weights,
            stages,
            labels,
        })
    }

    /// Runs the golden input through the network on `backend` and compares every stage;
    /// gives the backend back with the report.
    pub fn check<B: Seam>(&self, backend: B) -> Result<(GoldenReport, B)> {
        let tolerance = EndToEnd::for_roundoff(backend.storage_roundoff());
        let mut net = Network::new(backend, &self.config, &self.weights, &self.tables)?;
        let er = self.stages.get("input.er").map_or(&[][..], |s| &s.1[..]);
        let raw = self.stages.get("input.raw").map(|s| &s.1[..]);
        let trace = net.run_traced(er, raw)?;
        let mut mismatched: Vec<String> = self
            .stages
            .keys()
            .filter(|k| trace.stage(k).is_none() && !trace.folded.contains(k))
            .cloned()
            .collect();
        let mut stages = Vec::new();
        for (name, shape, got) in &trace.stages {
            match self.stages.get(name) {
                Some((want_shape, want)) if want_shape[..] == *shape.dims() => {
                    stages.push((name.clone(), tolerance.metric.error(got, want)));
                }
                _ => mismatched.push(name.clone()),
            }
        }
        stages.sort_by(|a, b| a.0.cmp(&b.0));
        let report = GoldenReport {
            stages,
            agreement: agreement(&trace.labels, &self.labels),
            mismatched,
            tolerance,
        };
        Ok((report, net.into_backend()))
    }
}
