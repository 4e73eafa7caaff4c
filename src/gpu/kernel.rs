//! [`ComputeKernel`]: a compute pipeline and its bind-group layout, built once from one WGSL
//! file (its shared includes pasted in by [`super::shader::compose`]); calls create only bind
//! groups and record dispatches. [`Specializations`]: one entry
//! point's pipelines per set of override constants, each built on first use.

use std::sync::{Arc, Mutex};

use super::{GpuContext, GpuError};

/// How a kernel sees one binding of group 0 (bindings are numbered in order).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Binding {
    /// The call's small parameter block ([`GpuContext::params_buffer`]): a read-only storage
    /// buffer, not a uniform buffer. Lavapipe inlines the values of uniforms that steer
    /// branches and loops into the shader and JIT-compiles a new variant for every distinct
    /// set of values: a frame pose, a search radius or a crop size per call meant an LLVM
    /// compile per call (a 20 s mission took 58 s with Mesa's shader cache off against 4.9 s
    /// with it warm, and the cache grew by thousands of entries an hour). Storage buffers are
    /// never inlined; on a hardware GPU the difference is nil for a few dozen bytes.
    Params,
    /// A read-only storage buffer.
    StorageRead,
    /// A read-write storage buffer.
    StorageReadWrite,
}

/// One WGSL entry point, compiled once.
pub struct ComputeKernel {
    /// The kernel's name, for messages and profiles.
    pub label: &'static str,
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
    bindings: Vec<Binding>,
}

impl ComputeKernel {
    /// Compiles `entry` of `source` with the given group-0 bindings.
    pub fn new(
        ctx: &GpuContext,
        label: &'static str,
        source: &str,
        entry: &str,
        bindings: &[Binding],
    ) -> Result<Self, GpuError> {
        Self::specialized(ctx, label, source, entry, bindings, &[])
    }

    /// As [`ComputeKernel::new`], with values for the shader's pipeline-overridable
    /// constants (`override` in WGSL).
    ///
    /// Why kernels are specialised rather than branching on a parameter: lavapipe runs a
    /// shader as SIMD lanes and executes *both* sides of every `if` under a lane mask, even
    /// when the condition is the same for every lane, and every loop until its last lane is
    /// done. A mode switch read from a buffer therefore costs the sum of all its modes (a
    /// probe on this box: a store-only path took 7.5 ms alone and 262 ms inside a shader with
    /// seven other 8-sample modes beside it). A constant condition is folded when the
    /// pipeline is built, so only the chosen mode's code is left. On a hardware GPU uniform
    /// branches are cheap, and specialising costs nothing there either.
    pub fn specialized(
        ctx: &GpuContext,
        label: &'static str,
        source: &str,
        entry: &str,
        bindings: &[Binding],
        constants: &[(&str, f64)],
    ) -> Result<Self, GpuError> {
        let t = super::profile::start();
        let source = super::shader::compose(source).map_err(|message| GpuError::Shader {
            what: label.to_string(),
            message,
        })?;
        let module = ctx.shader_module(label, &source)?;
        let out = ctx
            .scoped(label, || {
                let entries: Vec<wgpu::BindGroupLayoutEntry> = bindings
                    .iter()
                    .enumerate()
                    .map(|(i, b)| wgpu::BindGroupLayoutEntry {
                        binding: i as u32,
                        visibility: wgpu::ShaderStages::COMPUTE,
                        ty: match b {
                            Binding::Params | Binding::StorageRead => wgpu::BindingType::Buffer {
                                ty: wgpu::BufferBindingType::Storage { read_only: true },
                                has_dynamic_offset: false,
                                min_binding_size: None,
                            },
                            Binding::StorageReadWrite => wgpu::BindingType::Buffer {
                                ty: wgpu::BufferBindingType::Storage { read_only: false },
                                has_dynamic_offset: false,
                                min_binding_size: None,
                            },
                        },
                        count: None,
                    })
                    .collect();
                let layout =
                    ctx.device
                        .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                            label: Some(label),
                            entries: &entries,
                        });
                let pipeline_layout =
                    ctx.device
                        .create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                            label: Some(label),
                            bind_group_layouts: &[Some(&layout)],
                            immediate_size: 0,
                        });
                let pipeline =
                    ctx.device
                        .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                            label: Some(label),
                            layout: Some(&pipeline_layout),
                            module: &module,
                            entry_point: Some(entry),
                            compilation_options: wgpu::PipelineCompilationOptions {
                                constants,
                                ..Default::default()
                            },
                            cache: None,
                        });
                (pipeline, layout)
            })
            .map(|(pipeline, layout)| Self {
                label,
                pipeline,
                layout,
                bindings: bindings.to_vec(),
            });
        super::profile::add(&format!("pipeline {label}"), t);
        out
    }

    /// Binds `buffers` (in binding order) for one call.
    pub fn bind(
        &self,
        ctx: &GpuContext,
        buffers: &[&wgpu::Buffer],
    ) -> Result<wgpu::BindGroup, GpuError> {
        if buffers.len() != self.bindings.len() {
            return Err(GpuError::BadSize {
                what: format!("{} bindings", self.label),
                expected: self.bindings.len(),
                got: buffers.len(),
            });
        }
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
        ctx.scoped(self.label, || {
            ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(self.label),
                layout: &self.layout,
                entries: &entries,
            })
        })
    }

    /// Records one dispatch of this kernel into `encoder`.
    pub fn record(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        bind_group: &wgpu::BindGroup,
        groups: (u32, u32, u32),
    ) {
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some(self.label),
            timestamp_writes: None,
        });
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, bind_group, &[]);
        pass.dispatch_workgroups(groups.0, groups.1, groups.2);
    }
}

/// One WGSL entry point specialised per key (its override constants), each pipeline built
/// the first time its key is asked for: see [`ComputeKernel::specialized`] for why kernels
/// are specialised rather than branching. A run asks for a handful of keys.
pub struct Specializations<K> {
    label: &'static str,
    source: &'static str,
    entry: &'static str,
    bindings: Vec<Binding>,
    built: Mutex<Vec<(K, Arc<ComputeKernel>)>>,
}

impl<K: PartialEq + Copy> Specializations<K> {
    /// Variants of entry point `entry` of WGSL `source` with `bindings`, each compiled when its key
    /// is first asked for.
    pub fn new(
        label: &'static str,
        source: &'static str,
        entry: &'static str,
        bindings: &[Binding],
    ) -> Self {
        Self {
            label,
            source,
            entry,
            bindings: bindings.to_vec(),
            built: Mutex::new(Vec::new()),
        }
    }

    /// The pipeline for `key`, built with `constants(key)` on first use.
    pub fn get(
        &self,
        ctx: &GpuContext,
        key: K,
        constants: impl FnOnce(K) -> Vec<(&'static str, f64)>,
    ) -> Result<Arc<ComputeKernel>, GpuError> {
        let mut built = self.built.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, k)) = built.iter().find(|(b, _)| *b == key) {
            return Ok(k.clone());
        }
        let kernel = Arc::new(ComputeKernel::specialized(
            ctx,
            self.label,
            self.source,
            self.entry,
            &self.bindings,
            &constants(key),
        )?);
        built.push((key, kernel.clone()));
        Ok(kernel)
    }
}

/// A boolean `override` constant's value (WGSL takes pipeline constants as f64).
pub fn flag(on: bool) -> f64 {
    if on { 1.0 } else { 0.0 }
}

/// A fresh command encoder labelled for `what`.
pub fn encoder(ctx: &GpuContext, what: &str) -> wgpu::CommandEncoder {
    ctx.device
        .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(what) })
}
