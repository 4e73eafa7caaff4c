// Colour Gaussian pyramid, one level down, on half-float RGB texels (the warp's frame
// pyramid: two words per texel, R | G << 16 and B, each an IEEE half; see warp.wgsl).
//
// The same filter as pyramid.wgsl, per channel: output texel (x, y) is the separable
// [1 3 3 1]/8 filter over source texels 2x-1 .. 2x+2 (and in y), edges replicated, so its
// centre lies at source coordinate 2x + 0.5. All levels live in one buffer, each at its
// texel offset; the source level is read and the next one written in one dispatch.
//
// Bindings (group 0): 0 params Params (read-only storage: see gpu::kernel::Binding::Params), 1 pyramid (vec2<u32> texels, read_write).

struct Params {
    src_offset: u32,
    src_w: u32,
    src_h: u32,
    dst_offset: u32,
    dst_w: u32,
    dst_h: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read> p: Params;
@group(0) @binding(1) var<storage, read_write> pyr: array<vec2<u32>>;

// IEEE half ↔ f32 by bits (as warp.wgsl; WGSL's pack2x16float needs a capability wgpu
// withholds on some lavapipe builds). Values are ≥ 0 and far below the half range.
fn half_to_f32(h: u32) -> f32 {
    let e = (h >> 10u) & 0x1fu;
    let m = h & 0x3ffu;
    let normal = bitcast<f32>(((h & 0x8000u) << 16u) | ((e + 112u) << 23u) | (m << 13u));
    return select(normal, f32(m) * 5.9604645e-8, e == 0u);
}

// f32 ≥ 0 → half, rounded to nearest, ties to even (what the host's twin does).
fn f32_to_half(v: f32) -> u32 {
    let b = bitcast<u32>(max(v, 0.0));
    let e = i32((b >> 23u) & 0xffu) - 112;
    // Normal halves: exponent and the top 10 mantissa bits, rounded on the 13 dropped; a
    // carry out of the mantissa correctly bumps the exponent.
    let kept = (u32(max(e, 1)) << 10u) | ((b >> 13u) & 0x3ffu);
    let rest = b & 0x1fffu;
    let up = select(0u, 1u, rest > 0x1000u || (rest == 0x1000u && (kept & 1u) == 1u));
    let normal = kept + up;
    // Below 2^-14: a subnormal half, m = v · 2^24 rounded to nearest even.
    let sub = u32(round(v * 16777216.0));
    return select(normal, sub, e < 1);
}

fn src_at(x: i32, y: i32) -> vec3<f32> {
    let cx = u32(clamp(x, 0, i32(p.src_w) - 1));
    let cy = u32(clamp(y, 0, i32(p.src_h) - 1));
    let t = pyr[p.src_offset + cy * p.src_w + cx];
    return vec3<f32>(half_to_f32(t.x & 0xffffu), half_to_f32(t.x >> 16u), half_to_f32(t.y & 0xffffu));
}

// Binomial taps 1, 3, 3, 1 (normalised by 8 per axis).
fn tap(i: i32) -> f32 {
    return select(3.0, 1.0, i == 0 || i == 3);
}

// One filter row over four texels, summed in the order of the one-texel kernel this
// replaced (so the levels are bit for bit what it made).
fn row_sum(t0: vec3<f32>, t1: vec3<f32>, t2: vec3<f32>, t3: vec3<f32>) -> vec3<f32> {
    var row = vec3<f32>(0.0);
    row += tap(0) * t0;
    row += tap(1) * t1;
    row += tap(2) * t2;
    row += tap(3) * t3;
    return row;
}

fn put(x: u32, y: u32, acc: vec3<f32>) {
    if (x < p.dst_w && y < p.dst_h) {
        let c = acc / 64.0;
        pyr[p.dst_offset + y * p.dst_w + x] = vec2<u32>(f32_to_half(c.x) | (f32_to_half(c.y) << 16u), f32_to_half(c.z));
    }
}

// Each invocation makes a 2 × 2 block of output texels, whose 4 × 4 footprints overlap in a
// 6 × 6 patch: 36 texel loads and conversions for four outputs instead of 64 (lavapipe is
// bound by storage loads and the half decoding).
@compute @workgroup_size(16, 16, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let ox = gid.x * 2u;
    let oy = gid.y * 2u;
    if (ox >= p.dst_w || oy >= p.dst_h) {
        return;
    }
    let x0 = i32(ox) * 2 - 1;
    let y0 = i32(oy) * 2 - 1;
    var a00 = vec3<f32>(0.0);
    var a10 = vec3<f32>(0.0);
    var a01 = vec3<f32>(0.0);
    var a11 = vec3<f32>(0.0);
    for (var r = 0; r < 6; r++) {
        let y = y0 + r;
        let t0 = src_at(x0, y);
        let t1 = src_at(x0 + 1, y);
        let t2 = src_at(x0 + 2, y);
        let t3 = src_at(x0 + 3, y);
        let t4 = src_at(x0 + 4, y);
        let t5 = src_at(x0 + 5, y);
        let left = row_sum(t0, t1, t2, t3);
        let right = row_sum(t2, t3, t4, t5);
        if (r < 4) {
            a00 += tap(r) * left;
            a10 += tap(r) * right;
        }
        if (r >= 2) {
            a01 += tap(r - 2) * left;
            a11 += tap(r - 2) * right;
        }
    }
    put(ox, oy, a00);
    put(ox + 1u, oy, a10);
    put(ox, oy + 1u, a01);
    put(ox + 1u, oy + 1u, a11);
}
