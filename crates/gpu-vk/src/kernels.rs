//! The WGSL kernels: each file directly in `kernels/` is one kernel, named by its file, used
//! at its dispatch as `wgsl!("name")` with no list to keep; `kernels/parts/` holds what
//! they share ([`compose`] puts it around a kernel's own text). The four GEMM tilings are
//! the constants below (the GEMM body with an operand loader).
//!
//! Every kernel has a line-by-line reference in the op-owning crates (`nn2d::reference`,
//! `decoder::reference`, `decoder::flosp::reference`); the file's header comment says what it
//! computes.

use crate::gpu::Kernel;
use std::format;
use std::string::String;

/// `kernels/parts/common.wgsl`: activations, the linear workgroup index.
const COMMON: &str = include_str!("kernels/parts/common.wgsl");
/// `kernels/parts/entry_1d.wgsl`: the entry point of a kernel that defines `fn each(i)`.
const ENTRY_1D: &str = include_str!("kernels/parts/entry_1d.wgsl");

/// The full WGSL of a kernel's own text with every real-valued binding stored as `f32`.
pub fn compose(source: &str) -> String {
    compose_with(source, 0).expect("an all-f32 interface has no misfit bindings")
}

/// The full WGSL of a kernel's own text: `enable f16;` when `half` is not 0, `common.wgsl`;
/// its `// @bindings` line expanded (the storage declarations and the immediate block); and
/// `entry_1d.wgsl` after it when it defines `fn each(` (one thread per item, 256-thread
/// workgroups).
///
/// Bit `i` of `half` stores binding `i` as `f16` (the buffer bound there holds halves);
/// kernels read every real-valued binding as `f32(name[i])` and write it as
/// `name[i] = name_t(v)`, so one text serves both. A bit on a `u32` binding, or past the
/// bindings, is an error naming the binding.
pub fn compose_with(source: &str, half: u32) -> Result<String, String> {
    let mut out = String::new();
    if half != 0 {
        out.push_str("enable f16;\n");
    }
    out.push_str(COMMON);
    let mut declared = 0;
    for line in source.lines() {
        match line.strip_prefix("// @bindings ") {
            Some(spec) => declared = interface(spec, half, &mut out)?,
            None => {
                out.push_str(line);
                out.push('\n');
            }
        }
    }
    if declared < 32 && half >> declared != 0 {
        let past = 31 - half.leading_zeros();
        return Err(format!(
            "f16 storage asked for binding {past}, the kernel has {declared}"
        ));
    }
    if source.contains("fn each(") {
        out.push_str(ENTRY_1D);
    }
    Ok(out)
}

/// A kernel's interface from its line `// @bindings r1 r2 .. -> w1 ..`: the storage arrays of
/// `@group(0)` numbered from 0 in that order, the names before `->` read-only and the others
/// read-write, `name:u32` an array of `u32`, else real-valued (`f32`, or `f16` where its bit
/// of `half` is set) with the alias `name_t` of its element type; then the immediate block
/// `var<immediate> p: P` of the kernel's `struct P`. Returns the number of bindings.
fn interface(spec: &str, half: u32, out: &mut String) -> Result<u32, String> {
    use core::fmt::Write;
    let (reads, writes) = spec.split_once("->").unwrap_or((spec, ""));
    let mut binding = 0u32;
    for (names, access) in [(reads, "read"), (writes, "read_write")] {
        for name in names.split_whitespace() {
            let is_half = binding < 32 && half & (1 << binding) != 0;
            let (name, element) = match name.split_once(':') {
                Some((name, element)) if is_half => {
                    return Err(format!(
                        "binding {binding} `{name}` holds {element}, not reals stored as f16"
                    ));
                }
                Some(typed) => typed,
                None => {
                    let element = if is_half { "f16" } else { "f32" };
                    let _ = writeln!(out, "alias {name}_t = {element};");
                    (name, element)
                }
            };
            let _ = writeln!(
                out,
                "@group(0) @binding({binding}) var<storage, {access}> {name}: array<{element}>;"
            );
            binding += 1;
        }
    }
    out.push_str("var<immediate> p: P;\n");
    Ok(binding)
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
            alias x_t = f32;\n\
            @group(0) @binding(0) var<storage, read> x: array<f32>;\n\
            @group(0) @binding(1) var<storage, read> idx: array<u32>;\n\
            alias out_t = f32;\n\
            @group(0) @binding(2) var<storage, read_write> out: array<f32>;\n\
            var<immediate> p: P;\nfn each(i: u32) {}\n";
        assert_eq!(wgsl, [COMMON, want, ENTRY_1D].concat());
    }

    /// Bit `i` set for each real-valued binding `i` of a kernel's `// @bindings` line.
    fn real_bindings(source: &str) -> u32 {
        let spec = source
            .lines()
            .find_map(|l| l.strip_prefix("// @bindings "))
            .expect("a bindings line");
        spec.split_whitespace()
            .filter(|n| *n != "->")
            .enumerate()
            .filter(|(_, n)| !n.contains(':'))
            .fold(0, |m, (i, _)| m | 1 << i)
    }

    /// f16 storage declares the binding as `array<f16>` and its alias as `f16`; a bit on a
    /// `u32` binding or past the last binding is refused, naming it.
    #[test]
    fn half_bindings_are_declared_and_misfits_refused() {
        let src = "struct P { n: u32 }\n// @bindings x idx:u32 -> out\nfn each(i: u32) {}\n";
        let wgsl = compose_with(src, 0b100).unwrap();
        assert!(wgsl.starts_with("enable f16;\n"));
        assert!(wgsl.contains("alias x_t = f32;"));
        assert!(wgsl.contains("alias out_t = f16;"));
        assert!(wgsl.contains("var<storage, read_write> out: array<f16>;"));
        let e = compose_with(src, 0b010).unwrap_err();
        assert!(e.contains("`idx` holds u32"), "{e}");
        let e = compose_with(src, 0b1000).unwrap_err();
        assert!(e.contains("binding 3, the kernel has 3"), "{e}");
        assert_eq!(real_bindings(src), 0b101);
    }

    /// Every kernel file and the GEMM tilings compile and validate, within 128 push bytes,
    /// with every real-valued binding stored as f32 and again as f16 (so that each read is
    /// converted to f32 and each write to the binding's type).
    #[test]
    fn every_kernel_compiles_and_validates() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/src/kernels");
        let mut kernels: Vec<(String, String)> = [
            GEMM_WIDE,
            GEMM_NARROW,
            GEMM_SCALED_WIDE,
            GEMM_SCALED_NARROW,
            CONV_WIDE,
            CONV_NARROW,
        ]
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
        assert!(kernels.len() >= 27, "{} kernels", kernels.len());
        for (name, source) in kernels {
            let name: &'static str = Box::leak(name.into_boxed_str());
            for half in [0, real_bindings(&source)] {
                let wgsl = compose_with(&source, half).unwrap_or_else(|e| panic!("{name}: {e}"));
                let info = crate::shader::compile_wgsl(name, &wgsl)
                    .unwrap_or_else(|e| panic!("half {half:#b}: {e}"));
                assert!(
                    info.push_size <= 128,
                    "{name}: {} push bytes",
                    info.push_size
                );
            }
        }
    }
}
