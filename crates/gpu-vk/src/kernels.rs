//! The WGSL kernels: each file directly in `kernels/` is one kernel, named by its file, used
//! at its dispatch as `wgsl!("name")` with no list to keep; `kernels/parts/` holds what
//! they share ([`compose`] puts it around a kernel's own text). The four GEMM tilings are
//! the constants below (the GEMM body with an operand loader).
//!
//! Every kernel has a line-by-line reference in the op-owning crates (`nn2d::reference`,
//! `decoder::reference`, `decoder::flosp::reference`); the file's header comment says what it
//! computes.

use crate::gpu::Kernel;

/// `kernels/parts/common.wgsl`: activations, the linear workgroup index.
const COMMON: &str = include_str!("kernels/parts/common.wgsl");
/// `kernels/parts/entry_1d.wgsl`: the entry point of a kernel that defines `fn each(i)`.
const ENTRY_1D: &str = include_str!("kernels/parts/entry_1d.wgsl");

/// The full WGSL of a kernel's own text: `common.wgsl` first, and `entry_1d.wgsl` after it
/// when it defines `fn each(` (one thread per item, 256-thread workgroups).
pub fn compose(source: &str) -> String {
    let entry = if source.contains("fn each(") {
        ENTRY_1D
    } else {
        ""
    };
    [COMMON, source, entry].concat()
}

/// The kernel of `kernels/NAME.wgsl`, `wgsl!("NAME")`.
macro_rules! wgsl {
    ($file:literal) => {
        $crate::gpu::Kernel {
            name: $file,
            source: include_str!(concat!("kernels/", $file, ".wgsl")),
        }
    };
}
pub(crate) use wgsl;

macro_rules! gemm {
    ($(#[$doc:meta])* $name:ident, $label:literal, $loader:literal, $tm:literal, $tn:literal) => {
        $(#[$doc])*
        pub const $name: Kernel = Kernel {
            name: $label,
            source: concat!(
                "const TM: u32 = ", $tm, "u;\nconst TN: u32 = ", $tn, "u;\n",
                include_str!(concat!("kernels/parts/", $loader, ".wgsl")),
                include_str!("kernels/parts/gemm.wgsl"),
            ),
        };
    };
}

gemm!(
    /// GEMM, 64 x 64 tiles (pointwise / linear / expert layers, many output channels).
    GEMM_WIDE, "gemm_64x64", "gemm_direct", 4, 4
);
gemm!(
    /// GEMM, 64 x 16 tiles (few output channels).
    GEMM_NARROW, "gemm_64x16", "gemm_direct", 4, 1
);
gemm!(
    /// Implicit-GEMM convolution (2D or 3D), 64 x 64 tiles.
    CONV_WIDE, "conv_gemm_64x64", "gemm_conv", 4, 4
);
gemm!(
    /// Implicit-GEMM convolution (2D or 3D), 64 x 16 tiles.
    CONV_NARROW, "conv_gemm_64x16", "gemm_conv", 4, 1
);

#[cfg(test)]
mod tests {
    use super::*;

    /// Every kernel file and the GEMM tilings compile and validate, within 128 push bytes.
    #[test]
    fn every_kernel_compiles_and_validates() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/src/kernels");
        let mut kernels: Vec<(String, String)> = [GEMM_WIDE, GEMM_NARROW, CONV_WIDE, CONV_NARROW]
            .iter()
            .map(|k| (k.name.to_string(), k.source.to_string()))
            .collect();
        for entry in std::fs::read_dir(dir).expect("the kernels folder") {
            let path = entry.expect("an entry").path();
            if path.extension().is_some_and(|e| e == "wgsl") {
                let name = path
                    .file_stem()
                    .expect("a name")
                    .to_string_lossy()
                    .into_owned();
                kernels.push((name, std::fs::read_to_string(&path).expect("readable")));
            }
        }
        assert!(kernels.len() >= 26, "{} kernels", kernels.len());
        for (name, source) in kernels {
            let name: &'static str = Box::leak(name.into_boxed_str());
            let info = crate::shader::compile_wgsl(name, &compose(&source))
                .unwrap_or_else(|e| panic!("{e}"));
            assert!(
                info.push_size <= 128,
                "{name}: {} push bytes",
                info.push_size
            );
        }
    }
}
