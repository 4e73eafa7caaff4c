// Camera rendering: one frame pixel per invocation, looking the floor up in the world's mip
// pyramid through the homography the floor plane induces, then the underwater optics.
//
// For frame pixel x (x right, y down, (0, 0) the top-left pixel's centre):
// 1. undistort (fixed-point iteration of x_d = x_u (1 + k1 r² + k2 r⁴)) when k1 or k2 ≠ 0;
// 2. world pixel w = H x_u (homography, frame → world pixels); the level of detail is
//    lod = log2(max(|∂w/∂x|, |∂w/∂y|)), the footprint's longer side in world pixels, and the
//    colour is the trilinear (bilinear within, linear across two levels) mip sample: an area
//    filter, so a climbing camera does not alias. With motion blur, w runs from H_open x to
//    H_close x over `blur_samples` samples. Algae (world alpha) sway: w moves by
//    A·alpha·(sin(φ + kx·w), cos(φ + ky·w)) before the colour lookup;
// 3. optics (when `effects` ≠ 0), per channel c, with P the floor point (metres), r_cam and
//    r_lamp its distances to camera and lamp, ρ² the squared radius from the principal point
//    over the half-diagonal's:
//      E      = cos^n(angle off the lamp axis) · cos(incidence) / r_lamp²
//      L_c    = albedo_c · gain · E · exp(−β_c (r_lamp + r_cam)) + haze_c · (1 − exp(−β_c r_cam))
//      v_c    = L_c · max(0, 1 − vignetting · ρ²)  +  N(0, shot²·v_c + read²)
//    (gain: the host's auto-exposure; noise: Box–Muller on an integer hash of pixel, channel
//    and frame seed);
// 4. output packed RGBA8 (alpha 255) and grey f32 = Rec. 601 luma of the quantized RGB.
//
// The CPU twin `render_reference` (src/sim/render.rs) mirrors this file.
//
// Bindings (group 0): 0 params Params (read-only storage: see gpu::kernel::Binding::Params), 1 level table (vec4<u32> w, h, offset, in_base),
// 2 world base, 3 world mips (packed RGBA8), 4 out RGBA8 (u32), 5 out grey (f32).

struct Params {
    // Rows of the 3×3 homographies (w unused): centre of the exposure, shutter open, close.
    h0: array<vec4<f32>, 3>,
    h_open: array<vec4<f32>, 3>,
    h_close: array<vec4<f32>, 3>,
    // Rows of the camera → world rotation.
    rot: array<vec4<f32>, 3>,
    cam_pos: vec4<f32>,   // metres, world frame
    lamp_pos: vec4<f32>,  // metres, world frame
    lamp_axis: vec4<f32>, // unit, world frame; w = beam exponent n
    atten: vec4<f32>,     // β per channel (1/m); w = exposure gain
    haze: vec4<f32>,      // haze (backscatter) colour; w = vignetting
    intr: vec4<f32>,      // fx, fy, cx, cy
    dist: vec4<f32>,      // k1, k2, shot-noise σ at v = 1, read-noise σ
    sway: vec4<f32>,      // amplitude (world px), phase φ (rad), kx, ky (rad per world px)
    size: vec4<u32>,      // width, height, levels, blur samples
    flags: vec4<u32>,     // effects on, noise on, noise seed, undistort on
}

@group(0) @binding(0) var<storage, read> p: Params;
@group(0) @binding(1) var<storage, read> levels: array<vec4<u32>>;
@group(0) @binding(2) var<storage, read> base: array<u32>;
@group(0) @binding(3) var<storage, read> mips: array<u32>;
@group(0) @binding(4) var<storage, read_write> out_rgba: array<u32>;
@group(0) @binding(5) var<storage, read_write> out_grey: array<f32>;

// Which stages run are pipeline constants (the host sets them from the same flags it writes
// into Params, which the shader no longer reads for this): lavapipe executes both sides of
// every branch, so a render without blur, sway or optics paid for all of them (see
// gpu::ComputeKernel::specialized).
override BLUR: bool = false;
override SWAY: bool = false;
override UNDISTORT: bool = false;
override OPTICS: bool = false;
override NOISE: bool = false;

const TAU: f32 = 6.2831853;
const UNDISTORT_ITERATIONS: i32 = 8;

// #include "shared/pcg.wgsl"

fn texel(l: u32, x: i32, y: i32) -> vec4<f32> {
    let info = levels[l];
    let cx = u32(clamp(x, 0, i32(info.x) - 1));
    let cy = u32(clamp(y, 0, i32(info.y) - 1));
    let i = info.z + cy * info.x + cx;
    if (info.w == 1u) {
        return unpack4x8unorm(base[i]);
    }
    return unpack4x8unorm(mips[i]);
}

// Bilinear sample of level l at level-0 world pixel w (edges replicated).
fn bilinear(l: u32, w: vec2<f32>) -> vec4<f32> {
    let s = f32(1u << l);
    let q = (w + vec2<f32>(0.5)) / s - vec2<f32>(0.5);
    let i = floor(q);
    let f = q - i;
    let x = i32(i.x);
    let y = i32(i.y);
    let top = mix(texel(l, x, y), texel(l, x + 1, y), f.x);
    let bottom = mix(texel(l, x, y + 1), texel(l, x + 1, y + 1), f.x);
    return mix(top, bottom, f.y);
}

fn trilinear(w: vec2<f32>, lod: f32) -> vec4<f32> {
    let top = f32(p.size.z - 1u);
    let l = clamp(lod, 0.0, top);
    let l0 = floor(l);
    let fr = l - l0;
    let c0 = bilinear(u32(l0), w);
    if (fr <= 0.0) {
        return c0;
    }
    return mix(c0, bilinear(u32(l0) + 1u, w), fr);
}

fn apply(h: array<vec4<f32>, 3>, x: vec2<f32>) -> vec3<f32> {
    let v = vec3<f32>(x, 1.0);
    return vec3<f32>(dot(h[0].xyz, v), dot(h[1].xyz, v), dot(h[2].xyz, v));
}

// The floor colour seen at world pixel w, after the algae sway.
fn floor_at(w: vec2<f32>, lod: f32) -> vec3<f32> {
    var q = w;
    if (SWAY) {
        let a = trilinear(w, lod).w;
        let ph = p.sway.y + p.sway.z * w.x + p.sway.w * w.y;
        q = w + p.sway.x * a * vec2<f32>(sin(ph), cos(ph));
    }
    return trilinear(q, lod).xyz;
}

fn gauss(h: u32) -> f32 {
    let h2 = pcg(h);
    let u1 = (f32(h >> 8u) + 0.5) / 16777216.0;
    let u2 = f32(h2 >> 8u) / 16777216.0;
    return sqrt(-2.0 * log(u1)) * cos(TAU * u2);
}

@compute @workgroup_size(16, 16, 1)
fn render(@builtin(global_invocation_id) gid: vec3<u32>) {
    let width = p.size.x;
    let height = p.size.y;
    if (gid.x >= width || gid.y >= height) {
        return;
    }
    let fx = p.intr.x;
    let fy = p.intr.y;
    let cx = p.intr.z;
    let cy = p.intr.w;
    var xu = vec2<f32>(f32(gid.x), f32(gid.y));
    if (UNDISTORT) {
        let d = vec2<f32>((xu.x - cx) / fx, (xu.y - cy) / fy);
        var u = d;
        for (var k = 0; k < UNDISTORT_ITERATIONS; k++) {
            let r2 = dot(u, u);
            u = d / (1.0 + p.dist.x * r2 + p.dist.y * r2 * r2);
        }
        xu = vec2<f32>(u.x * fx + cx, u.y * fy + cy);
    }
    // Footprint: the Jacobian columns of w = H x at x_u.
    let hw = apply(p.h0, xu);
    let w0 = hw.xy / hw.z;
    let jx = (vec2<f32>(p.h0[0].x, p.h0[1].x) - w0 * p.h0[2].x) / hw.z;
    let jy = (vec2<f32>(p.h0[0].y, p.h0[1].y) - w0 * p.h0[2].y) / hw.z;
    let lod = log2(max(max(length(jx), length(jy)), 1e-6));
    var albedo = vec3<f32>(0.0);
    let n = max(p.size.w, 1u);
    if (!BLUR) {
        albedo = floor_at(w0, lod);
    } else {
        for (var s = 0u; s < n; s++) {
            let a = (f32(s) + 0.5) / f32(n);
            let wa = apply(p.h_open, xu);
            let wb = apply(p.h_close, xu);
            let w = mix(wa.xy / wa.z, wb.xy / wb.z, a);
            albedo += floor_at(w, lod);
        }
        albedo = albedo / f32(n);
    }
    var v = albedo;
    let idx = gid.y * width + gid.x;
    if (OPTICS) {
        let ray_c = vec3<f32>((xu.x - cx) / fx, (xu.y - cy) / fy, 1.0);
        let ray = vec3<f32>(dot(p.rot[0].xyz, ray_c), dot(p.rot[1].xyz, ray_c), dot(p.rot[2].xyz, ray_c));
        let t = -p.cam_pos.z / ray.z;
        let pt = p.cam_pos.xyz + t * ray;
        let r_cam = t * length(ray);
        let to_lamp = p.lamp_pos.xyz - pt;
        let r_lamp = length(to_lamp);
        let cos_inc = max(0.0, -to_lamp.z / r_lamp);
        let cos_beam = max(0.0, dot(-to_lamp / r_lamp, p.lamp_axis.xyz));
        let e = pow(cos_beam, p.lamp_axis.w) * cos_inc / (r_lamp * r_lamp);
        let beta = p.atten.xyz;
        let direct = albedo * p.atten.w * e * exp(-beta * (r_lamp + r_cam));
        let haze = p.haze.xyz * (vec3<f32>(1.0) - exp(-beta * r_cam));
        let dx = xu.x - cx;
        let dy = xu.y - cy;
        let rho2 = (dx * dx + dy * dy) / (cx * cx + cy * cy);
        v = (direct + haze) * max(0.0, 1.0 - p.haze.w * rho2);
    }
    if (NOISE) {
        let h = pcg(idx ^ pcg(p.flags.z));
        let sx = sqrt(p.dist.z * p.dist.z * max(v.x, 0.0) + p.dist.w * p.dist.w);
        let sy = sqrt(p.dist.z * p.dist.z * max(v.y, 0.0) + p.dist.w * p.dist.w);
        let sz = sqrt(p.dist.z * p.dist.z * max(v.z, 0.0) + p.dist.w * p.dist.w);
        v = v + vec3<f32>(sx * gauss(pcg(h + 1u)), sy * gauss(pcg(h + 2u)), sz * gauss(pcg(h + 3u)));
    }
    let packed = pack4x8unorm(vec4<f32>(v, 1.0));
    out_rgba[idx] = packed;
    let q = unpack4x8unorm(packed);
    out_grey[idx] = 0.299 * q.x + 0.587 * q.y + 0.114 * q.z;
}
