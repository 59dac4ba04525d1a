//! The WGSL kernels, each [`Kernel`] = `common.wgsl` + its own file (see `kernels/`).
//!
//! Every kernel has a line-by-line reference in the op-owning crates (`nn2d::reference`,
//! `decoder::reference`, `decoder::flosp::reference`); the file's header comment says what it
//! computes.

use crate::gpu::Kernel;

macro_rules! kernel {
    ($(#[$doc:meta])* $name:ident, $file:literal) => {
        $(#[$doc])*
        pub const $name: Kernel = Kernel {
            name: $file,
            source: concat!(include_str!("kernels/common.wgsl"), include_str!(concat!("kernels/", $file, ".wgsl"))),
        };
    };
}

/// A one-thread-per-item kernel: its file defines `each(i)`, `kernels/entry_1d.wgsl` the entry.
macro_rules! kernel_1d {
    ($(#[$doc:meta])* $name:ident, $file:literal) => {
        $(#[$doc])*
        pub const $name: Kernel = Kernel {
            name: $file,
            source: concat!(
                include_str!("kernels/common.wgsl"),
                include_str!(concat!("kernels/", $file, ".wgsl")),
                include_str!("kernels/entry_1d.wgsl"),
            ),
        };
    };
}

macro_rules! gemm {
    ($(#[$doc:meta])* $name:ident, $label:literal, $loader:literal, $tm:literal, $tn:literal) => {
        $(#[$doc])*
        pub const $name: Kernel = Kernel {
            name: $label,
            source: concat!(
                include_str!("kernels/common.wgsl"),
                "const TM: u32 = ", $tm, "u;\nconst TN: u32 = ", $tn, "u;\n",
                include_str!(concat!("kernels/", $loader, ".wgsl")),
                include_str!("kernels/gemm.wgsl"),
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

kernel_1d!(
    /// `kernels/add.wgsl`.
    ADD, "add"
);

kernel_1d!(
    /// `kernels/affine.wgsl`.
    AFFINE, "affine"
);

kernel_1d!(
    /// `kernels/argmax.wgsl`.
    ARGMAX, "argmax"
);

kernel_1d!(
    /// `kernels/cbam_spatial.wgsl`.
    CBAM_SPATIAL, "cbam_spatial"
);

kernel_1d!(
    /// `kernels/channel_stats.wgsl`.
    CHANNEL_STATS, "channel_stats"
);

kernel_1d!(
    /// `kernels/concat.wgsl`.
    CONCAT, "concat"
);

kernel_1d!(
    /// `kernels/conv_direct.wgsl`.
    CONV_DIRECT, "conv_direct"
);

kernel_1d!(
    /// `kernels/depthwise.wgsl`.
    DEPTHWISE, "depthwise"
);

kernel_1d!(
    /// `kernels/flosp.wgsl`.
    FLOSP, "flosp"
);

kernel_1d!(
    /// `kernels/gate.wgsl`.
    GATE, "gate"
);

kernel_1d!(
    /// `kernels/gather.wgsl`.
    GATHER, "gather"
);

kernel_1d!(
    /// `kernels/gn_apply.wgsl`.
    GN_APPLY, "gn_apply"
);

kernel!(
    /// `kernels/gn_combine.wgsl`.
    GN_COMBINE, "gn_combine"
);

kernel!(
    /// `kernels/gn_moments.wgsl`.
    GN_MOMENTS, "gn_moments"
);

kernel_1d!(
    /// `kernels/grad_energy.wgsl`.
    GRAD_ENERGY, "grad_energy"
);

kernel_1d!(
    /// `kernels/mlp_hidden.wgsl`.
    MLP_HIDDEN, "mlp_hidden"
);

kernel_1d!(
    /// `kernels/mlp_out.wgsl`.
    MLP_OUT, "mlp_out"
);

kernel!(
    /// `kernels/pool_final.wgsl`.
    POOL_FINAL, "pool_final"
);

kernel_1d!(
    /// `kernels/pool_partial.wgsl`.
    POOL_PARTIAL, "pool_partial"
);

kernel_1d!(
    /// `kernels/scale_channels.wgsl`.
    SCALE_CHANNELS, "scale_channels"
);

kernel_1d!(
    /// `kernels/scale_fusion.wgsl`.
    SCALE_FUSION, "scale_fusion"
);

kernel_1d!(
    /// `kernels/upsample.wgsl`.
    UPSAMPLE, "upsample"
);

/// Every kernel (the compile-everything test walks this).
pub const ALL: &[Kernel] = &[
    GEMM_WIDE,
    GEMM_NARROW,
    CONV_WIDE,
    CONV_NARROW,
    ADD,
    AFFINE,
    ARGMAX,
    CBAM_SPATIAL,
    CHANNEL_STATS,
    CONCAT,
    CONV_DIRECT,
    DEPTHWISE,
    FLOSP,
    GATE,
    GATHER,
    GN_APPLY,
    GN_COMBINE,
    GN_MOMENTS,
    GRAD_ENERGY,
    MLP_HIDDEN,
    MLP_OUT,
    POOL_FINAL,
    POOL_PARTIAL,
    SCALE_CHANNELS,
    SCALE_FUSION,
    UPSAMPLE,
];

#[cfg(test)]
mod tests {
    #[test]
    fn every_kernel_compiles_and_validates() {
        for k in super::ALL {
            let info =
                crate::shader::compile_wgsl(k.name, k.source).unwrap_or_else(|e| panic!("{e}"));
            assert!(
                info.push_size <= 128,
                "{}: {} push bytes",
                k.name,
                info.push_size
            );
        }
    }
}
