//! WGSL -> SPIR-V through naga, and the reflection that the pipeline is built from.
//!
//! Nothing here touches a device: a kernel's source is parsed, validated and translated once,
//! and its bindings, push-constant ("immediate") block size and workgroup size are read from
//! the module itself, so no layout is declared twice.

use crate::error::{Error, Result};
use std::format;
use std::string::{String, ToString};
use std::vec::Vec;

/// How a kernel uses one binding of group 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BindingKind {
    /// `var<storage, read>`.
    StorageRead,
    /// `var<storage, read_write>`.
    StorageReadWrite,
    /// `var<uniform>`.
    Uniform,
}

impl BindingKind {
    /// `true` when the kernel may write the buffer.
    pub fn writes(self) -> bool {
        self == BindingKind::StorageReadWrite
    }
}

/// What a compiled kernel needs from its host, read from the WGSL module.
#[derive(Debug, Clone)]
pub struct ShaderInfo {
    /// The kernel's name (for errors and timings).
    pub name: &'static str,
    /// SPIR-V words.
    pub spirv: Vec<u32>,
    /// The compute entry point's name.
    pub entry: String,
    /// Bindings of group 0, in binding order; binding numbers must be `0..n`.
    pub bindings: Vec<BindingKind>,
    /// Size in bytes of the `var<immediate>` block (0 when there is none).
    pub push_size: u32,
    /// `@workgroup_size`.
    pub workgroup_size: [u32; 3],
}

/// Parses, validates (naga's validator, all checks) and translates one WGSL compute kernel.
///
/// The module must have exactly one `@compute` entry point, its resources in `@group(0)` with
/// bindings numbered `0..n`, and at most one `var<immediate>` block.
pub fn compile_wgsl(name: &'static str, source: &str) -> Result<ShaderInfo> {
    use naga::valid::{Capabilities, ValidationFlags, Validator};

    let module = naga::front::wgsl::parse_str(source)
        .map_err(|e| Error::Shader(format!("{name}: {}", e.emit_to_string(source))))?;
    let info = Validator::new(
        ValidationFlags::all(),
        Capabilities::IMMEDIATES | Capabilities::SHADER_FLOAT16,
    )
    .validate(&module)
    .map_err(|e| Error::Shader(format!("{name}: {}", e.emit_to_string(source))))?;

    let entries: Vec<_> = module
        .entry_points
        .iter()
        .filter(|e| e.stage == naga::ShaderStage::Compute)
        .collect();
    let [entry] = entries.as_slice() else {
        return Err(Error::Shader(format!(
            "{name}: expected one @compute entry point"
        )));
    };

    let mut layouter = naga::proc::Layouter::default();
    layouter
        .update(module.to_ctx())
        .map_err(|e| Error::Shader(format!("{name}: {e}")))?;

    let mut bindings: Vec<(u32, BindingKind)> = Vec::new();
    let mut push_size = 0u32;
    for (_, var) in module.global_variables.iter() {
        match var.space {
            naga::AddressSpace::Storage { access } => {
                let kind = if access.contains(naga::StorageAccess::STORE) {
                    BindingKind::StorageReadWrite
                } else {
                    BindingKind::StorageRead
                };
                bindings.push((binding_of(name, var)?, kind));
            }
            naga::AddressSpace::Uniform => {
                bindings.push((binding_of(name, var)?, BindingKind::Uniform));
            }
            naga::AddressSpace::Immediate => {
                if push_size != 0 {
                    return Err(Error::Shader(format!(
                        "{name}: more than one immediate block"
                    )));
                }
                push_size = layouter[var.ty].size;
            }
            naga::AddressSpace::Handle => {
                return Err(Error::Shader(format!(
                    "{name}: textures/samplers are not supported"
                )));
            }
            _ => {}
        }
    }
    bindings.sort_by_key(|b| b.0);
    for (i, (b, _)) in bindings.iter().enumerate() {
        if *b as usize != i {
            return Err(Error::Shader(format!(
                "{name}: bindings must be numbered 0..n"
            )));
        }
    }

    let options = naga::back::spv::Options {
        lang_version: (1, 0),
        flags: naga::back::spv::WriterFlags::empty(),
        // Every loop of these kernels is bounded by an immediate; naga's injected loop
        // counters cost 2-3x on lavapipe.
        force_loop_bounding: false,
        // Compute kernels have no f16 inputs or outputs: without this, naga declares
        // `StorageInputOutput16` in every f16 module, a feature many GPUs lack.
        use_storage_input_output_16: false,
        ..Default::default()
    };
    let pipeline = naga::back::spv::PipelineOptions {
        shader_stage: naga::ShaderStage::Compute,
        entry_point: entry.name.clone(),
    };
    let spirv = naga::back::spv::write_vec(&module, &info, &options, Some(&pipeline))
        .map_err(|e| Error::Shader(format!("{name}: {e}")))?;

    Ok(ShaderInfo {
        name,
        spirv,
        entry: entry.name.clone(),
        bindings: bindings.into_iter().map(|b| b.1).collect(),
        push_size,
        workgroup_size: entry.workgroup_size,
    })
}

fn binding_of(name: &str, var: &naga::GlobalVariable) -> Result<u32> {
    match &var.binding {
        Some(rb) if rb.group == 0 => Ok(rb.binding),
        Some(_) => Err(Error::Shader(format!(
            "{name}: only @group(0) is supported"
        ))),
        None => Err(Error::Shader(format!(
            "{name}: resource {} has no binding",
            var.name.clone().unwrap_or_else(|| "?".to_string())
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reflects_bindings_immediates_and_workgroup() {
        let src = r"
            struct P { n: u32, a: f32 }
            var<immediate> p: P;
            @group(0) @binding(1) var<storage, read_write> y: array<f32>;
            @group(0) @binding(0) var<storage, read> x: array<f32>;
            @compute @workgroup_size(64, 2, 1)
            fn main(@builtin(global_invocation_id) g: vec3<u32>) {
                if g.x < p.n { y[g.x] = x[g.x] * p.a; }
            }
        ";
        let info = compile_wgsl("t", src).unwrap();
        assert_eq!(
            info.bindings,
            [BindingKind::StorageRead, BindingKind::StorageReadWrite]
        );
        assert_eq!(info.push_size, 8);
        assert_eq!(info.workgroup_size, [64, 2, 1]);
        assert_eq!(info.spirv[0], 0x0723_0203);
    }

    #[test]
    fn rejects_bad_source_with_its_name() {
        let e = compile_wgsl("broken", "fn main( {").unwrap_err();
        assert!(
            matches!(&e, Error::Shader(s) if s.starts_with("broken")),
            "{e}"
        );
    }
}
