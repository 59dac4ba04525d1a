//! Parameter counts per part of the network (the paper's Tables 8-9), from the expected
//! `state_dict` of a configuration: learnt parameters only (BatchNorm running statistics are
//! buffers, not parameters): `sum over tensors of prod(shape)`, the count PyTorch's
//! `parameters()` gives. Conventions: the crate docs'.

use core::fmt;

use crate::config::{ModelConfig, ViewName};
use crate::weights::{Part, expected_tensors};

/// Learnt parameters per part.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ParamCounts {
    /// The 2D encoder (backbone + UNet decoder + heads) of each view.
    pub encoders: Vec<(ViewName, usize)>,
    /// GDC.
    pub gdc: usize,
    /// Softmax scale fusion.
    pub scale_fusion: usize,
    /// Dual-projection fusion.
    pub dual: usize,
    /// Polar-to-Cartesian align + reduce.
    pub polar_to_cart: usize,
    /// DWLite3D.
    pub dwlite3d: usize,
    /// AMoE-3D (all levels).
    pub amoe: usize,
    /// The segmentation head.
    pub head: usize,
    /// The auxiliary heads (training only).
    pub aux: usize,
}

impl ParamCounts {
    /// The counts of `config`.
    pub fn of(config: &ModelConfig) -> Self {
        let mut c = Self {
            encoders: config.views().into_iter().map(|v| (v, 0)).collect(),
            ..Self::default()
        };
        for t in expected_tensors(config).into_iter().filter(|t| t.learnable) {
            let n = t.len();
            match t.part {
                Part::Encoder(v) => {
                    if let Some(e) = c.encoders.iter_mut().find(|(w, _)| *w == v) {
                        e.1 += n;
                    }
                }
                Part::Gdc => c.gdc += n,
                Part::ScaleFusion => c.scale_fusion += n,
                Part::Dual => c.dual += n,
                Part::PolarToCart => c.polar_to_cart += n,
                Part::DwLite3d => c.dwlite3d += n,
                Part::Amoe => c.amoe += n,
                Part::Head => c.head += n,
                Part::Aux => c.aux += n,
            }
        }
        c
    }

    /// Parameters used at inference (everything but the aux heads).
    pub fn inference(&self) -> usize {
        self.encoders.iter().map(|(_, n)| n).sum::<usize>()
            + self.gdc
            + self.scale_fusion
            + self.dual
            + self.polar_to_cart
            + self.dwlite3d
            + self.amoe
            + self.head
    }

    /// All parameters, aux heads included (what training holds).
    pub fn training(&self) -> usize {
        self.inference() + self.aux
    }
}

impl fmt::Display for ParamCounts {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let row = |f: &mut fmt::Formatter<'_>, name: &str, n: usize| {
            writeln!(f, "{name:<28} {n:>12} {:>9.3}", n as f64 / 1e6)
        };
        writeln!(f, "{:<28} {:>12} {:>9}", "part", "params", "M")?;
        for (v, n) in &self.encoders {
            row(f, &format!("2D encoder ({})", v.as_str()), *n)?;
        }
        row(f, "GDC", self.gdc)?;
        row(f, "scale fusion", self.scale_fusion)?;
        row(f, "dual projection", self.dual)?;
        row(f, "polar-to-Cartesian", self.polar_to_cart)?;
        row(f, "DWLite3D", self.dwlite3d)?;
        row(f, "AMoE-3D", self.amoe)?;
        row(f, "head", self.head)?;
        row(f, "aux heads (training only)", self.aux)?;
        row(f, "total (inference)", self.inference())?;
        write!(
            f,
            "{:<28} {:>12} {:>9.3}",
            "total (training)",
            self.training(),
            self.training() as f64 / 1e6
        )
    }
}
