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

/// The full WGSL of a kernel's own text: `common.wgsl` first; its `// @bindings` line
/// expanded (the storage declarations and the immediate block); and `entry_1d.wgsl` after
/// it when it defines `fn each(` (one thread per item, 256-thread workgroups).
pub fn compose(source: &str) -> String {
    let mut out = String::from(COMMON);
    for line in source.lines() {
        match line.strip_prefix("// @bindings ") {
            Some(spec) => interface(spec, &mut out),
            None => {
                out.push_str(line);
                out.push('\n');
            }
        }
    }
    if source.contains("fn each(") {
        out.push_str(ENTRY_1D);
    }
    out
}

/// A kernel's interface from its line `// @bindings r1 r2 .. -> w1 ..`: the storage arrays of
/// `@group(0)` numbered from 0 in that order, the names before `->` read-only and the others
/// read-write, `name:u32` an array of `u32` (else `f32`); then the immediate block
/// `var<immediate> p: P` of the kernel's `struct P`.
fn interface(spec: &str, out: &mut String) {
    use core::fmt::Write;
    let (reads, writes) = spec.split_once("->").unwrap_or((spec, ""));
    let mut binding = 0;
    for (names, access) in [(reads, "read"), (writes, "read_write")] {
        for name in names.split_whitespace() {
            let (name, element) = name.split_once(':').unwrap_or((name, "f32"));
            let _ = writeln!(
                out,
                "@group(0) @binding({binding}) var<storage, {access}> {name}: array<{element}>;"
            );
            binding += 1;
        }
    }
    out.push_str("var<immediate> p: P;\n");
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
    /// GEMM of a column-scaled `A` (the scale in the `gate` binding), 64 x 64 tiles.
    GEMM_SCALED_WIDE, "gemm_scaled_64x64", "gemm_scaled", 4, 4
);
gemm!(
    /// GEMM of a column-scaled `A`, 64 x 16 tiles.
    GEMM_SCALED_NARROW, "gemm_scaled_64x16", "gemm_scaled", 4, 1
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

    /// A `// @bindings` line becomes the numbered declarations and the immediate block.
    #[test]
    fn the_bindings_line_declares_the_interface() {
        let wgsl =
            compose("struct P { n: u32 }\n// @bindings x idx:u32 -> out\nfn each(i: u32) {}\n");
        let want = "struct P { n: u32 }\n\
            @group(0) @binding(0) var<storage, read> x: array<f32>;\n\
            @group(0) @binding(1) var<storage, read> idx: array<u32>;\n\
            @group(0) @binding(2) var<storage, read_write> out: array<f32>;\n\
            var<immediate> p: P;\nfn each(i: u32) {}\n";
        assert_eq!(wgsl, [COMMON, want, ENTRY_1D].concat());
    }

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
        assert!(kernels.len() >= 25, "{} kernels", kernels.len());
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
