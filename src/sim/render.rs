//! Rendering camera frames of the world on the GPU (`shaders/render.wgsl`), and the CPU twin
//! [`render_reference`]. Both are fed the same host-built [`RenderParams`], so the twin tests
//! the kernel's arithmetic, not a second copy of the set-up.
//!
//! What a frame holds (see the shader's header for the formulas): the floor through the
//! plane-induced homography with trilinear mip filtering (area filtering), swaying algae,
//! optional motion blur, then the underwater optics: the vehicle lamp's beam and its
//! inverse-square fall-off, attenuation and backscatter (haze) growing with the path length
//! through the water, vignetting, and seeded sensor noise (shot + read).

use bytemuck::{Pod, Zeroable};
use nalgebra::{Vector2, Vector3};
use serde::Serialize;

use super::SimError;
use super::camera::{CameraPose, Intrinsics};
use super::world::{GpuWorld, LevelInfo, WorldImage, pack4, unpack4};
use crate::geometry::Homography;
use crate::gpu::encoder;
use crate::gpu::{Binding, GpuContext, GpuImage, Specializations, flag, groups_for};
use crate::raster::GreyImage;

const SHADER: &str = include_str!("../../shaders/render.wgsl");
const TILE: u32 = 16;
/// Rec. 601 luma, as `raster` (and OpenCV's grey conversion) uses.
const LUMA: [f32; 3] = [0.299, 0.587, 0.114];
/// Auto-exposure, as a camera's metering does: a mid-grey floor (albedo
/// `EXPOSURE_REFERENCE_ALBEDO`) at the image centre comes out at `EXPOSURE_TARGET` in green
/// (white objects near the centre may clip, as they do in real frames).
const EXPOSURE_TARGET: f64 = 0.6;
const EXPOSURE_REFERENCE_ALBEDO: f64 = 0.5;

/// The underwater optics and sensor. [`Effects::none`] renders pure reflectance (a crop of
/// the world when the camera looks straight down at one world pixel per frame pixel).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Effects {
    /// Light the floor by the vehicle's lamp and the water (false: albedo only).
    pub optics: bool,
    /// Beam attenuation coefficient β per channel (R, G, B), 1/m. Coastal water after Jerlov
    /// type 1–3: red is absorbed several times faster than green and blue.
    pub attenuation: [f64; 3],
    /// Backscatter ("haze") radiance per channel at infinite range, in output units
    /// (1 = saturation).
    pub haze: [f64; 3],
    /// Lamp position in the vehicle frame (m) and beam: intensity ∝ cos^n of the angle off
    /// the axis (n = 3: about 75° full width at half maximum, a wide-flood ROV lamp).
    pub lamp_offset: [f64; 3],
    /// Exponent n of the lamp's cos^n beam.
    pub lamp_exponent: f64,
    /// Vignetting: brightness × (1 − vignetting·ρ²), ρ = 1 at the image corners.
    pub vignetting: f64,
    /// Exposure multiplier over the auto-exposure (1 = mid-grey at the centre → 0.6).
    pub exposure: f64,
    /// Sensor noise: σ² = shot²·v + read² (v in [0, 1]); off when both are 0.
    pub shot_noise: f64,
    /// Read noise σ, in output units (1 = saturation).
    pub read_noise: f64,
    /// Motion blur: samples over the exposure time (1 = off) and the exposure, seconds.
    pub blur_samples: u32,
    /// Exposure time, s (the span the blur samples cover).
    pub exposure_time_s: f64,
    /// Algae sway: amplitude (m), period (s) and wavelength along the floor (m).
    pub sway_amplitude_m: f64,
    /// Algae sway period, s.
    pub sway_period_s: f64,
    /// Algae sway wavelength along the floor, m.
    pub sway_wavelength_m: f64,
}

impl Default for Effects {
    /// Turbid coastal water as in the paper's sea trial (depth 2–7 m, sand and algae).
    fn default() -> Self {
        Self {
            optics: true,
            attenuation: [0.45, 0.12, 0.15],
            haze: [0.02, 0.12, 0.14],
            lamp_offset: [0.35, 0.0, 0.15],
            lamp_exponent: 3.0,
            vignetting: 0.25,
            exposure: 1.0,
            shot_noise: 0.02,
            read_noise: 0.004,
            blur_samples: 1,
            exposure_time_s: 0.0,
            sway_amplitude_m: 0.015,
            sway_period_s: 4.0,
            sway_wavelength_m: 1.5,
        }
    }
}

impl Effects {
    /// Pure reflectance: no optics, noise, blur or sway.
    pub fn none() -> Self {
        Self {
            optics: false,
            shot_noise: 0.0,
            read_noise: 0.0,
            blur_samples: 1,
            exposure_time_s: 0.0,
            sway_amplitude_m: 0.0,
            ..Self::default()
        }
    }

    /// Checks every effect is finite and in its range (`SimError::BadParameter` otherwise).
    pub fn validate(&self) -> Result<(), SimError> {
        let finite_nonneg = [
            ("attenuation R", self.attenuation[0]),
            ("attenuation G", self.attenuation[1]),
            ("attenuation B", self.attenuation[2]),
            ("haze R", self.haze[0]),
            ("haze G", self.haze[1]),
            ("haze B", self.haze[2]),
            ("lamp exponent", self.lamp_exponent),
            ("vignetting", self.vignetting),
            ("exposure", self.exposure),
            ("shot noise", self.shot_noise),
            ("read noise", self.read_noise),
            ("exposure time", self.exposure_time_s),
            ("sway amplitude", self.sway_amplitude_m),
        ];
        for (name, v) in finite_nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return Err(SimError::BadParameter {
                    name: name.into(),
                    value: v,
                    why: "must be finite and ≥ 0".into(),
                });
            }
        }
        for (name, v) in [
            ("sway period", self.sway_period_s),
            ("sway wavelength", self.sway_wavelength_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(SimError::BadParameter {
                    name: name.into(),
                    value: v,
                    why: "must be finite and > 0".into(),
                });
            }
        }
        if self.blur_samples == 0 || self.blur_samples > 64 {
            return Err(SimError::BadParameter {
                name: "blur samples".into(),
                value: f64::from(self.blur_samples),
                why: "must be 1 (off) to 64".into(),
            });
        }
        Ok(())
    }
}

/// One frame to render.
#[derive(Clone, Copy, Debug)]
pub struct FrameRequest<'a> {
    /// The camera's intrinsics (the frame's size and projection).
    pub intrinsics: &'a Intrinsics,
    /// The camera at the middle of the exposure.
    pub pose: CameraPose,
    /// The camera when the shutter opens and closes (motion blur); `None`: no blur.
    pub shutter: Option<(CameraPose, CameraPose)>,
    /// Lamp position and axis in the world frame; `None`: at the camera, along its axis.
    pub lamp: Option<(Vector3<f64>, Vector3<f64>)>,
    /// Time, seconds (algae sway).
    pub t: f64,
    /// Seed of this frame's sensor noise.
    pub noise_seed: u32,
    /// The optics and sensor to render with.
    pub effects: &'a Effects,
}

/// The kernel's uniform block (layout = `Params` in render.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct RenderParams {
    /// Frame pixels → world-texture pixels at the pose (rows of H, 4th column unused).
    pub h0: [[f32; 4]; 3],
    /// The same at the shutter's opening (motion blur; `h0` without blur).
    pub h_open: [[f32; 4]; 3],
    /// The same at the shutter's closing.
    pub h_close: [[f32; 4]; 3],
    /// Camera → world rotation, rows (4th column unused).
    pub rot: [[f32; 4]; 3],
    /// Camera centre in the world, metres (w unused).
    pub cam_pos: [f32; 4],
    /// Lamp position in the world, metres (w unused).
    pub lamp_pos: [f32; 4],
    /// Lamp axis in the world (xyz, unit) and the beam's cos^n exponent (w).
    pub lamp_axis: [f32; 4],
    /// Attenuation β per channel, 1/m (xyz) and the exposure gain (w).
    pub atten: [f32; 4],
    /// Backscatter radiance per channel (xyz) and the vignetting strength (w).
    pub haze: [f32; 4],
    /// `fx`, `fy`, `cx`, `cy` of the camera, pixels.
    pub intr: [f32; 4],
    /// Distortion `k1`, `k2`, then the shot and read noise levels.
    pub dist: [f32; 4],
    /// Floor sway: amplitude (world pixels), phase (radians), x and y wavenumbers (radians per
    /// world pixel).
    pub sway: [f32; 4],
    /// Frame width and height (pixels), world pyramid levels, blur samples.
    pub size: [u32; 4],
    /// Optics on, noise on, noise seed, distortion on (0/1 but the seed).
    pub flags: [u32; 4],
}

/// The parameter block this file uploads, for the layout test (`tests/shaders.rs`).
pub(crate) const PARAM_LAYOUTS: &[crate::gpu::shader::ParamLayout] = &[crate::param_layout!(
    RenderParams,
    "render.wgsl",
    "Params",
    [
        h0, h_open, h_close, rot, cam_pos, lamp_pos, lamp_axis, atten, haze, intr, dist, sway,
        size, flags,
    ]
)];

fn rows(h: &Homography) -> [[f32; 4]; 3] {
    [0, 1, 2].map(|r| [h[(r, 0)] as f32, h[(r, 1)] as f32, h[(r, 2)] as f32, 0.0])
}

impl RenderParams {
    /// Builds the kernel's table for `req` over a world of `levels` at `metres_per_pixel`.
    pub fn new(req: &FrameRequest, levels: usize, metres_per_pixel: f64) -> Result<Self, SimError> {
        let intr = req.intrinsics;
        intr.validate()?;
        let fx = req.effects;
        fx.validate()?;
        let mpp = metres_per_pixel;
        let h0 = req.pose.h_frame_to_world(intr, mpp)?;
        let (h_open, h_close, samples) = match req.shutter {
            Some((a, b)) if fx.blur_samples > 1 => (
                a.h_frame_to_world(intr, mpp)?,
                b.h_frame_to_world(intr, mpp)?,
                fx.blur_samples,
            ),
            _ => (h0, h0, 1),
        };
        let cam = req.pose.position;
        let axis_default = req.pose.rotation * Vector3::new(0.0, 0.0, 1.0);
        let (lamp_pos, lamp_axis) = req.lamp.unwrap_or((cam, axis_default));
        let lamp_axis = lamp_axis.try_normalize(1e-12).unwrap_or(axis_default);
        // Auto-exposure (see EXPOSURE_TARGET).
        let gain = if fx.optics {
            let centre = h0 * Vector3::new(intr.cx, intr.cy, 1.0);
            let pt = Vector3::new(centre.x / centre.z * mpp, centre.y / centre.z * mpp, 0.0);
            let r_cam = (pt - cam).norm();
            let to_lamp = lamp_pos - pt;
            let r_lamp = to_lamp.norm().max(1e-3);
            let cos_inc = (-to_lamp.z / r_lamp).max(1e-3);
            let cos_beam = (-to_lamp / r_lamp).dot(&lamp_axis).max(1e-3);
            let e = cos_beam.powf(fx.lamp_exponent) * cos_inc / (r_lamp * r_lamp);
            let direct = e * (-fx.attenuation[1] * (r_lamp + r_cam)).exp();
            let haze = fx.haze[1] * (1.0 - (-fx.attenuation[1] * r_cam).exp());
            ((EXPOSURE_TARGET - haze).max(0.05 * EXPOSURE_TARGET)
                / (EXPOSURE_REFERENCE_ALBEDO * direct))
                * fx.exposure
        } else {
            1.0
        };
        let r = req.pose.rotation.matrix();
        let rot = [0, 1, 2].map(|i| [r[(i, 0)] as f32, r[(i, 1)] as f32, r[(i, 2)] as f32, 0.0]);
        let sway_on = fx.sway_amplitude_m > 0.0;
        let k = std::f64::consts::TAU / fx.sway_wavelength_m * mpp;
        let phase =
            (std::f64::consts::TAU * req.t / fx.sway_period_s).rem_euclid(std::f64::consts::TAU);
        let noise_on = fx.shot_noise > 0.0 || fx.read_noise > 0.0;
        Ok(Self {
            h0: rows(&h0),
            h_open: rows(&h_open),
            h_close: rows(&h_close),
            rot,
            cam_pos: [cam.x as f32, cam.y as f32, cam.z as f32, 0.0],
            lamp_pos: [lamp_pos.x as f32, lamp_pos.y as f32, lamp_pos.z as f32, 0.0],
            lamp_axis: [
                lamp_axis.x as f32,
                lamp_axis.y as f32,
                lamp_axis.z as f32,
                fx.lamp_exponent as f32,
            ],
            atten: [
                fx.attenuation[0] as f32,
                fx.attenuation[1] as f32,
                fx.attenuation[2] as f32,
                gain as f32,
            ],
            haze: [
                fx.haze[0] as f32,
                fx.haze[1] as f32,
                fx.haze[2] as f32,
                fx.vignetting as f32,
            ],
            intr: [
                intr.fx as f32,
                intr.fy as f32,
                intr.cx as f32,
                intr.cy as f32,
            ],
            dist: [
                intr.k1 as f32,
                intr.k2 as f32,
                fx.shot_noise as f32,
                fx.read_noise as f32,
            ],
            sway: [
                if sway_on {
                    (fx.sway_amplitude_m / mpp) as f32
                } else {
                    0.0
                },
                phase as f32,
                (0.6 * k) as f32,
                (0.8 * k) as f32,
            ],
            size: [intr.width, intr.height, levels as u32, samples],
            flags: [
                u32::from(fx.optics),
                u32::from(noise_on),
                req.noise_seed,
                u32::from(intr.has_distortion()),
            ],
        })
    }
}

/// A rendered frame on the host: packed RGBA8 (R in the low byte) and its grey (luma).
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Columns, pixels.
    pub width: u32,
    /// Rows, pixels.
    pub height: u32,
    /// Packed RGBA8, one u32 per pixel, R in the low byte, row-major.
    pub rgba: Vec<u32>,
    /// The frame's luma.
    pub grey: GreyImage,
}

impl Frame {
    /// Writes the frame as an 8-bit RGB PNG.
    pub fn save_png(&self, path: &std::path::Path) -> Result<(), SimError> {
        save_rgba_png(path, self.width, self.height, &self.rgba)
    }
}

/// Writes packed RGBA8 texels as an 8-bit RGB PNG.
pub fn save_rgba_png(
    path: &std::path::Path,
    width: u32,
    height: u32,
    texels: &[u32],
) -> Result<(), SimError> {
    let bytes: Vec<u8> = texels
        .iter()
        .flat_map(|t| [*t as u8, (*t >> 8) as u8, (*t >> 16) as u8])
        .collect();
    let img = image::RgbImage::from_raw(width, height, bytes).ok_or_else(|| SimError::BadSize {
        what: "image to save".into(),
        width: width as usize,
        height: height as usize,
        why: format!("got {} texels", texels.len()),
    })?;
    img.save(path).map_err(|source| SimError::ImageWrite {
        path: path.to_path_buf(),
        source,
    })
}

/// The render kernel, specialised per set of stages (blur, sway, undistortion, optics,
/// noise: WGSL override constants, see [`crate::gpu::ComputeKernel::specialized`]) and built
/// the first time a set is asked for; a run uses one or two.
pub struct Renderer {
    variants: Specializations<u8>,
}

/// A frame resident on the device (what the navigation stages consume without readback).
pub struct GpuFrame {
    /// Packed RGBA8 pixels, one u32 each, R in the low byte, row-major.
    pub rgba: wgpu::Buffer,
    /// The frame's luma, as the matching kernels read it.
    pub grey: GpuImage,
}

impl RenderParams {
    /// Which of render.wgsl's stages these parameters switch on, as a bit set: blur, sway,
    /// undistortion, optics, noise (the shader's override constants, in that order).
    fn stages(&self) -> u8 {
        u8::from(self.size[3] > 1)
            | u8::from(self.sway[0] > 0.0) << 1
            | u8::from(self.flags[3] != 0) << 2
            | u8::from(self.flags[0] != 0) << 3
            | u8::from(self.flags[1] != 0) << 4
    }
}

impl Renderer {
    /// The renderer with its kernel variants (compiled on first use).
    pub fn new(_ctx: &GpuContext) -> Result<Self, SimError> {
        Ok(Self {
            variants: Specializations::new(
                "render",
                SHADER,
                "render",
                &[
                    Binding::Params,
                    Binding::StorageRead,
                    Binding::StorageRead,
                    Binding::StorageRead,
                    Binding::StorageReadWrite,
                    Binding::StorageReadWrite,
                ],
            ),
        })
    }

    /// Renders `req` into device buffers.
    pub fn render_device(
        &self,
        ctx: &GpuContext,
        world: &GpuWorld,
        req: &FrameRequest,
    ) -> Result<GpuFrame, SimError> {
        let params = RenderParams::new(req, world.levels.len(), world.metres_per_pixel)?;
        let (w, h) = (req.intrinsics.width, req.intrinsics.height);
        let n = u64::from(w) * u64::from(h) * 4;
        let ubuf = ctx.params_buffer("render params", &params)?;
        let rgba = ctx.storage_buffer("render rgba", n)?;
        let grey = ctx.storage_buffer("render grey", n)?;
        let kernel = self.variants.get(ctx, params.stages(), |stages| {
            let on = |bit: u8| flag(stages & (1 << bit) != 0);
            vec![
                ("BLUR", on(0)),
                ("SWAY", on(1)),
                ("UNDISTORT", on(2)),
                ("OPTICS", on(3)),
                ("NOISE", on(4)),
            ]
        })?;
        let bg = kernel.bind(
            ctx,
            &[
                &ubuf,
                &world.level_table,
                &world.base,
                &world.mips,
                &rgba,
                &grey,
            ],
        )?;
        let mut enc = encoder(ctx, "render");
        kernel.record(&mut enc, &bg, (groups_for(w, TILE), groups_for(h, TILE), 1));
        ctx.submit_and_wait("render", enc)?;
        Ok(GpuFrame {
            rgba,
            grey: GpuImage {
                buffer: grey,
                width: w,
                height: h,
            },
        })
    }

    /// Renders `req` and reads the frame back.
    pub fn render(
        &self,
        ctx: &GpuContext,
        world: &GpuWorld,
        req: &FrameRequest,
    ) -> Result<Frame, SimError> {
        let f = self.render_device(ctx, world, req)?;
        let n = req.intrinsics.width as usize * req.intrinsics.height as usize;
        let mut bufs: Vec<Vec<u32>> = ctx.read_buffers(&[&f.rgba, &f.grey.buffer])?;
        let mut rgba = std::mem::take(&mut bufs[0]);
        rgba.truncate(n);
        let grey: Vec<f32> = bufs[1][..n].iter().map(|b| f32::from_bits(*b)).collect();
        Ok(Frame {
            width: f.grey.width,
            height: f.grey.height,
            rgba,
            grey: GreyImage::new(n / f.grey.height as usize, f.grey.height as usize, grey)?,
        })
    }
}

// ---------------------------------------------------------------------------------------
// CPU twin (reference, slow): render.wgsl line by line in f32.

fn pcg(v: u32) -> u32 {
    let state = v.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277_803_737);
    (word >> 22) ^ word
}

fn mix4(a: [f32; 4], b: [f32; 4], t: f32) -> [f32; 4] {
    [0, 1, 2, 3].map(|k| a[k] * (1.0 - t) + b[k] * t)
}

struct Twin<'a> {
    p: &'a RenderParams,
    levels: &'a [LevelInfo],
    texels: &'a [Vec<u32>],
}

impl Twin<'_> {
    fn texel(&self, l: usize, x: i32, y: i32) -> [f32; 4] {
        let info = self.levels[l];
        let cx = x.clamp(0, info.width as i32 - 1) as usize;
        let cy = y.clamp(0, info.height as i32 - 1) as usize;
        unpack4(self.texels[l][cy * info.width as usize + cx])
    }

    fn bilinear(&self, l: usize, w: [f32; 2]) -> [f32; 4] {
        let s = (1u32 << l) as f32;
        let q = [(w[0] + 0.5) / s - 0.5, (w[1] + 0.5) / s - 0.5];
        let i = [q[0].floor(), q[1].floor()];
        let f = [q[0] - i[0], q[1] - i[1]];
        let (x, y) = (i[0] as i32, i[1] as i32);
        let top = mix4(self.texel(l, x, y), self.texel(l, x + 1, y), f[0]);
        let bottom = mix4(self.texel(l, x, y + 1), self.texel(l, x + 1, y + 1), f[0]);
        mix4(top, bottom, f[1])
    }

    fn trilinear(&self, w: [f32; 2], lod: f32) -> [f32; 4] {
        let top = (self.p.size[2] - 1) as f32;
        let l = lod.clamp(0.0, top);
        let l0 = l.floor();
        let fr = l - l0;
        let c0 = self.bilinear(l0 as usize, w);
        if fr <= 0.0 {
            return c0;
        }
        mix4(c0, self.bilinear(l0 as usize + 1, w), fr)
    }

    fn floor_at(&self, w: [f32; 2], lod: f32) -> [f32; 3] {
        let s = self.p.sway;
        let mut q = w;
        if s[0] > 0.0 {
            let a = self.trilinear(w, lod)[3];
            let ph = s[1] + s[2] * w[0] + s[3] * w[1];
            q = [w[0] + s[0] * a * ph.sin(), w[1] + s[0] * a * ph.cos()];
        }
        let c = self.trilinear(q, lod);
        [c[0], c[1], c[2]]
    }
}

fn apply(h: &[[f32; 4]; 3], x: [f32; 2]) -> [f32; 3] {
    let d = |r: &[f32; 4]| r[0] * x[0] + r[1] * x[1] + r[2];
    [d(&h[0]), d(&h[1]), d(&h[2])]
}

fn gauss(h: u32) -> f32 {
    let h2 = pcg(h);
    let u1 = ((h >> 8) as f32 + 0.5) / 16_777_216.0;
    let u2 = (h2 >> 8) as f32 / 16_777_216.0;
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// CPU twin of the render kernel over a host copy of the world pyramid.
pub fn render_reference(world: &WorldImage, req: &FrameRequest) -> Result<Frame, SimError> {
    let p = RenderParams::new(req, world.levels.len(), world.metres_per_pixel)?;
    Ok(render_reference_params(world, &p))
}

/// The twin on an already-built parameter block.
pub fn render_reference_params(world: &WorldImage, p: &RenderParams) -> Frame {
    let twin = Twin {
        p,
        levels: &world.levels,
        texels: &world.texels,
    };
    let (width, height) = (p.size[0], p.size[1]);
    let [fx, fy, cx, cy] = p.intr;
    let mut rgba = vec![0u32; width as usize * height as usize];
    let mut grey = vec![0f32; rgba.len()];
    for gy in 0..height {
        for gx in 0..width {
            let mut xu = [gx as f32, gy as f32];
            if p.flags[3] != 0 {
                let d = [(xu[0] - cx) / fx, (xu[1] - cy) / fy];
                let mut u = d;
                for _ in 0..super::camera::UNDISTORT_ITERATIONS {
                    let r2 = u[0] * u[0] + u[1] * u[1];
                    let k = 1.0 + p.dist[0] * r2 + p.dist[1] * r2 * r2;
                    u = [d[0] / k, d[1] / k];
                }
                xu = [u[0] * fx + cx, u[1] * fy + cy];
            }
            let hw = apply(&p.h0, xu);
            let w0 = [hw[0] / hw[2], hw[1] / hw[2]];
            let jx = [
                (p.h0[0][0] - w0[0] * p.h0[2][0]) / hw[2],
                (p.h0[1][0] - w0[1] * p.h0[2][0]) / hw[2],
            ];
            let jy = [
                (p.h0[0][1] - w0[0] * p.h0[2][1]) / hw[2],
                (p.h0[1][1] - w0[1] * p.h0[2][1]) / hw[2],
            ];
            let len = |v: [f32; 2]| (v[0] * v[0] + v[1] * v[1]).sqrt();
            let lod = len(jx).max(len(jy)).max(1e-6).log2();
            let n = p.size[3].max(1);
            let albedo = if n == 1 {
                twin.floor_at(w0, lod)
            } else {
                let mut acc = [0f32; 3];
                for s in 0..n {
                    let a = (s as f32 + 0.5) / n as f32;
                    let wa = apply(&p.h_open, xu);
                    let wb = apply(&p.h_close, xu);
                    let (xa, ya) = (wa[0] / wa[2], wa[1] / wa[2]);
                    let (xb, yb) = (wb[0] / wb[2], wb[1] / wb[2]);
                    let w = [xa * (1.0 - a) + xb * a, ya * (1.0 - a) + yb * a];
                    let c = twin.floor_at(w, lod);
                    for k in 0..3 {
                        acc[k] += c[k];
                    }
                }
                acc.map(|v| v / n as f32)
            };
            let mut v = albedo;
            let idx = gy * width + gx;
            if p.flags[0] != 0 {
                let ray_c = [(xu[0] - cx) / fx, (xu[1] - cy) / fy, 1.0];
                let dot3 = |r: &[f32; 4], v: [f32; 3]| r[0] * v[0] + r[1] * v[1] + r[2] * v[2];
                let ray = [
                    dot3(&p.rot[0], ray_c),
                    dot3(&p.rot[1], ray_c),
                    dot3(&p.rot[2], ray_c),
                ];
                let t = -p.cam_pos[2] / ray[2];
                let pt = [0, 1, 2].map(|k| p.cam_pos[k] + t * ray[k]);
                let r_cam = t * (ray[0] * ray[0] + ray[1] * ray[1] + ray[2] * ray[2]).sqrt();
                let to_lamp = [0, 1, 2].map(|k| p.lamp_pos[k] - pt[k]);
                let r_lamp =
                    (to_lamp[0] * to_lamp[0] + to_lamp[1] * to_lamp[1] + to_lamp[2] * to_lamp[2])
                        .sqrt();
                let cos_inc = (-to_lamp[2] / r_lamp).max(0.0);
                let cos_beam = (-(to_lamp[0] / r_lamp) * p.lamp_axis[0]
                    - (to_lamp[1] / r_lamp) * p.lamp_axis[1]
                    - (to_lamp[2] / r_lamp) * p.lamp_axis[2])
                    .max(0.0);
                let e = cos_beam.powf(p.lamp_axis[3]) * cos_inc / (r_lamp * r_lamp);
                let dx = xu[0] - cx;
                let dy = xu[1] - cy;
                let rho2 = (dx * dx + dy * dy) / (cx * cx + cy * cy);
                let vig = (1.0 - p.haze[3] * rho2).max(0.0);
                for k in 0..3 {
                    let beta = p.atten[k];
                    let direct = albedo[k] * p.atten[3] * e * (-beta * (r_lamp + r_cam)).exp();
                    let haze = p.haze[k] * (1.0 - (-beta * r_cam).exp());
                    v[k] = (direct + haze) * vig;
                }
            }
            if p.flags[1] != 0 {
                let h = pcg(idx ^ pcg(p.flags[2]));
                for (k, vk) in v.iter_mut().enumerate() {
                    let s = (p.dist[2] * p.dist[2] * vk.max(0.0) + p.dist[3] * p.dist[3]).sqrt();
                    *vk += s * gauss(pcg(h.wrapping_add(k as u32 + 1)));
                }
            }
            let packed = pack4([v[0], v[1], v[2], 1.0]);
            rgba[idx as usize] = packed;
            let q = unpack4(packed);
            grey[idx as usize] = LUMA[0] * q[0] + LUMA[1] * q[1] + LUMA[2] * q[2];
        }
    }
    Frame {
        width,
        height,
        rgba,
        grey: GreyImage {
            width: width as usize,
            height: height as usize,
            data: grey,
        },
    }
}

/// The floor point (world, metres) seen by frame pixel `px` (distorted), or `None` when the
/// ray misses the floor.
pub fn floor_point(intr: &Intrinsics, pose: &CameraPose, px: Vector2<f64>) -> Option<Vector3<f64>> {
    let u = intr.undistort(px);
    let ray_c = Vector3::new((u.x - intr.cx) / intr.fx, (u.y - intr.cy) / intr.fy, 1.0);
    let ray = pose.rotation * ray_c;
    if !(ray.z > 0.0) {
        return None;
    }
    let t = -pose.position.z / ray.z;
    Some(pose.position + t * ray)
}
