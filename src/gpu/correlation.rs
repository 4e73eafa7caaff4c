//! Batched area correlation on the device (`shaders/correlation.wgsl`): templates sampled
//! (cubic convolution) through a per-point estimate and normalised, ZNCC over search windows
//! for all points in one dispatch (strips of 8 positions in registers), sub-pixel peaks with a
//! distinctiveness measure. The CPU twins of the sampling, ZNCC and peak kernels are in
//! [`super::reference::correlation`].
//!
//! ZNCC (OpenCV's `TM_CCOEFF_NORMED`) at displacement d, template t (n = T² pixels, mean t̄):
//!   ncc(d) = Σ (t(k) − t̄) w(k+d) / ( ‖t − t̄‖ · sqrt(Σ w(k+d)² − (Σ w(k+d))²/n) ).
//! Only the peaks (8 floats per point) come back to the host.

use bytemuck::{Pod, Zeroable};

use super::kernel::encoder;
use super::{Binding, ComputeKernel, GpuContext, GpuError, GpuImage, groups_for};

const SHADER: &str = include_str!("../../shaders/correlation.wgsl");
/// Must match `STRIP` in the shader: positions per `zncc` invocation.
const STRIP: u32 = 8;
const GROUP: u32 = 64;
const MAX_GROUPS_PER_DIM: u32 = 65535;
/// Score the shader writes for a template without variance.
pub const FLAT_SCORE: f32 = -2.0;

/// Where one point's template comes from and where its window sits.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct PointGeom {
    /// Rows of H_BA (B pixel → A pixel at the levels in use), 4th column unused.
    pub h_ba: [[f32; 4]; 3],
    /// Window centre in B (integer pixel): the predicted position of the point.
    pub centre: [i32; 2],
    /// Padding to the WGSL struct's 16-byte alignment (zero).
    pub _pad: [i32; 2],
}

impl PointGeom {
    /// `h_ba` rounded to f32 rows, window centred on `centre` (B pixel).
    pub fn new(h_ba: &nalgebra::Matrix3<f64>, centre: [i32; 2]) -> Self {
        let r = |i: usize| {
            [
                h_ba[(i, 0)] as f32,
                h_ba[(i, 1)] as f32,
                h_ba[(i, 2)] as f32,
                0.0,
            ]
        };
        Self {
            h_ba: [r(0), r(1), r(2)],
            centre,
            _pad: [0; 2],
        }
    }
}

/// Template size T and window size W (both odd, W − T even): search radius (W − T)/2.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CorrelationShape {
    /// Template side T, pixels (odd).
    pub template: u32,
    /// Window side W, pixels (odd, W ≥ T).
    pub window: u32,
    /// Second-best peaks must lie farther than this (positions, Chebyshev) from the best.
    pub exclusion: u32,
}

impl CorrelationShape {
    /// Candidate positions per axis, `W − T + 1`.
    pub fn positions(&self) -> u32 {
        self.window - self.template + 1
    }
    /// Search radius `(W − T)/2`, pixels.
    pub fn radius(&self) -> u32 {
        (self.window - self.template) / 2
    }
}

/// The peak of one point's score surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Peak {
    /// Sub-pixel displacement from the window centre, B pixels.
    pub dx: f32,
    /// Sub-pixel displacement in y, B pixels.
    pub dy: f32,
    /// ZNCC score of the best position, in [−1, 1] (`FLAT_SCORE` for a flat template).
    pub score: f32,
    /// Best local maximum outside the exclusion zone (−1 when none).
    pub second: f32,
    /// The template had no variance.
    pub flat: bool,
    /// The peak lies on the border of the score surface: the true one may be outside.
    pub at_border: bool,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct TemplateParams {
    src_w: u32,
    src_h: u32,
    t: u32,
    n_points: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct NormParams {
    t: u32,
    n_points: u32,
    _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ZnccParams {
    img_w: u32,
    img_h: u32,
    t: u32,
    n_pos: u32,
    n_points: u32,
    _pad: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct PeakParams {
    n_pos: u32,
    n_points: u32,
    exclusion: u32,
    _pad: u32,
}

/// The parameter blocks (and the per-point table) this file uploads, for the layout test
/// (`tests/shaders.rs`).
pub(crate) const PARAM_LAYOUTS: &[super::shader::ParamLayout] = &[
    crate::param_layout!(
        PointGeom,
        "correlation.wgsl",
        "PointGeom",
        [h_ba, centre, _pad]
    ),
    crate::param_layout!(
        TemplateParams,
        "correlation.wgsl",
        "TemplateParams",
        [src_w, src_h, t, n_points]
    ),
    crate::param_layout!(
        NormParams,
        "correlation.wgsl",
        "NormParams",
        [t, n_points, _pad]
    ),
    crate::param_layout!(
        ZnccParams,
        "correlation.wgsl",
        "ZnccParams",
        [img_w, img_h, t, n_pos, n_points, _pad]
    ),
    crate::param_layout!(
        PeakParams,
        "correlation.wgsl",
        "PeakParams",
        [n_pos, n_points, exclusion, _pad]
    ),
];

/// The four correlation kernels.
pub struct CorrelationKernel {
    templates: ComputeKernel,
    normalize: ComputeKernel,
    zncc: ComputeKernel,
    peaks: ComputeKernel,
}

/// Device buffers of one correlation call, kept when a caller wants the score surfaces.
pub struct CorrelationRun {
    /// Per point, in the order of its geometry.
    pub peaks: Vec<Peak>,
    scores: wgpu::Buffer,
    templates: wgpu::Buffer,
}

impl CorrelationKernel {
    /// Builds the template, score and peak pipelines.
    pub fn new(ctx: &GpuContext) -> Result<Self, GpuError> {
        use Binding::*;
        Ok(Self {
            templates: ComputeKernel::new(
                ctx,
                "correlation.templates",
                SHADER,
                "sample_templates",
                &[Params, StorageRead, StorageRead, StorageReadWrite],
            )?,
            normalize: ComputeKernel::new(
                ctx,
                "correlation.normalize",
                SHADER,
                "normalize_templates",
                &[Params, StorageRead, StorageReadWrite, StorageReadWrite],
            )?,
            zncc: ComputeKernel::new(
                ctx,
                "correlation.zncc",
                SHADER,
                "zncc",
                &[
                    Params,
                    StorageRead,
                    StorageRead,
                    StorageRead,
                    StorageRead,
                    StorageReadWrite,
                ],
            )?,
            peaks: ComputeKernel::new(
                ctx,
                "correlation.peaks",
                SHADER,
                "find_peaks",
                &[Params, StorageRead, StorageReadWrite],
            )?,
        })
    }

    fn check_shape(shape: CorrelationShape) -> Result<(), GpuError> {
        let (t, w) = (shape.template, shape.window);
        if t < 3 || t % 2 == 0 || w < t || (w - t) % 2 != 0 {
            return Err(GpuError::BadSize {
                what: format!(
                    "correlation shape (template {t}, window {w}): both odd, window ≥ template, template ≥ 3"
                ),
                expected: 0,
                got: 0,
            });
        }
        Ok(())
    }

    /// Correlates every point: templates from `a` through each point's H_BA, windows in `b`.
    pub fn correlate(
        &self,
        ctx: &GpuContext,
        a: &GpuImage,
        b: &GpuImage,
        geoms: &[PointGeom],
        shape: CorrelationShape,
    ) -> Result<CorrelationRun, GpuError> {
        Self::check_shape(shape)?;
        let n = geoms.len() as u32;
        let t = shape.template;
        let n_pos = shape.positions();
        if n == 0 {
            return Ok(CorrelationRun {
                peaks: Vec::new(),
                scores: ctx.storage_buffer("correlation scores", 16)?,
                templates: ctx.storage_buffer("correlation templates", 16)?,
            });
        }
        if n > MAX_GROUPS_PER_DIM {
            return Err(GpuError::BadSize {
                what: format!("correlation batch (at most {MAX_GROUPS_PER_DIM} points)"),
                expected: MAX_GROUPS_PER_DIM as usize,
                got: n as usize,
            });
        }
        let r = shape.radius() as i32;
        let half = (t / 2) as i32;
        let origins: Vec<[i32; 2]> = geoms
            .iter()
            .map(|g| [g.centre[0] - r - half, g.centre[1] - r - half])
            .collect();

        let geom_buf = ctx.storage_buffer_init("correlation geoms", geoms)?;
        let origin_buf = ctx.storage_buffer_init("correlation origins", &origins)?;
        let templates =
            ctx.storage_buffer("correlation templates", u64::from(n) * u64::from(t * t) * 4)?;
        let scores = ctx.storage_buffer(
            "correlation scores",
            u64::from(n) * u64::from(n_pos * n_pos) * 4,
        )?;
        let peaks_buf = ctx.storage_buffer("correlation peaks", u64::from(n) * 32)?;
        let tparams = ctx.params_buffer(
            "correlation template params",
            &TemplateParams {
                src_w: a.width,
                src_h: a.height,
                t,
                n_points: n,
            },
        )?;
        let normalized = ctx.storage_buffer(
            "correlation normalised templates",
            u64::from(n) * u64::from(t * t) * 4,
        )?;
        let stats = ctx.storage_buffer("correlation template stats", u64::from(n) * 8)?;
        let nparams = ctx.params_buffer(
            "correlation normalise params",
            &NormParams {
                t,
                n_points: n,
                _pad: [0; 2],
            },
        )?;
        let zparams = ctx.params_buffer(
            "correlation zncc params",
            &ZnccParams {
                img_w: b.width,
                img_h: b.height,
                t,
                n_pos,
                n_points: n,
                _pad: [0; 3],
            },
        )?;
        let pparams = ctx.params_buffer(
            "correlation peak params",
            &PeakParams {
                n_pos,
                n_points: n,
                exclusion: shape.exclusion,
                _pad: 0,
            },
        )?;

        let mut enc = encoder(ctx, "correlation");
        let bg = self
            .templates
            .bind(ctx, &[&tparams, &a.buffer, &geom_buf, &templates])?;
        // One invocation per template pixel, groups of 8 × 8 (see the shader).
        let side = t.div_ceil(8);
        self.templates.record(&mut enc, &bg, (side, side, n));
        let bg = self
            .normalize
            .bind(ctx, &[&nparams, &templates, &normalized, &stats])?;
        self.normalize
            .record(&mut enc, &bg, spread(groups_for(n, GROUP)));
        let bg = self.zncc.bind(
            ctx,
            &[
                &zparams,
                &b.buffer,
                &normalized,
                &stats,
                &origin_buf,
                &scores,
            ],
        )?;
        let strips = n_pos.div_ceil(STRIP);
        let invocations = u64::from(n) * u64::from(n_pos * strips);
        let zgroups = u32::try_from(invocations.div_ceil(u64::from(GROUP))).map_err(|_| {
            GpuError::BadSize {
                what: "correlation batch (points × positions)".into(),
                expected: (u64::from(MAX_GROUPS_PER_DIM) * u64::from(MAX_GROUPS_PER_DIM)) as usize,
                got: invocations as usize,
            }
        })?;
        self.zncc.record(&mut enc, &bg, spread(zgroups));
        let bg = self.peaks.bind(ctx, &[&pparams, &scores, &peaks_buf])?;
        self.peaks
            .record(&mut enc, &bg, spread(groups_for(n, GROUP)));
        let raw: Vec<f32> = ctx
            .submit_and_read("correlation", enc, &[&peaks_buf])?
            .remove(0);
        let peaks = raw
            .chunks_exact(8)
            .take(n as usize)
            .map(|p| {
                let flags = p[4] as u32;
                Peak {
                    dx: p[0],
                    dy: p[1],
                    score: p[2],
                    second: p[3],
                    flat: flags & 1 != 0,
                    at_border: flags & 2 != 0,
                }
            })
            .collect();
        Ok(CorrelationRun {
            peaks,
            scores,
            templates,
        })
    }
}

/// Workgroups of a 1-D dispatch over (x, y): the shaders index `gid.x + gid.y · 65535 · 64`.
fn spread(groups: u32) -> (u32, u32, u32) {
    (
        groups.min(MAX_GROUPS_PER_DIM),
        groups.div_ceil(MAX_GROUPS_PER_DIM),
        1,
    )
}

impl CorrelationRun {
    /// The score surfaces (n_points × P × P), for tests and diagnostics.
    pub fn scores(&self, ctx: &GpuContext, shape: CorrelationShape) -> Result<Vec<f32>, GpuError> {
        let p = shape.positions() as usize;
        let mut v: Vec<f32> = ctx.read_buffer(&self.scores)?;
        v.truncate(self.peaks.len() * p * p);
        Ok(v)
    }

    /// The sampled templates (n_points × T²), for tests and diagnostics.
    pub fn templates(
        &self,
        ctx: &GpuContext,
        shape: CorrelationShape,
    ) -> Result<Vec<f32>, GpuError> {
        let t = shape.template as usize;
        let mut v: Vec<f32> = ctx.read_buffer(&self.templates)?;
        v.truncate(self.peaks.len() * t * t);
        Ok(v)
    }
}
