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

@compute @workgroup_size(16, 16, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= p.dst_w || gid.y >= p.dst_h) {
        return;
    }
    let x0 = i32(gid.x) * 2 - 1;
    let y0 = i32(gid.y) * 2 - 1;
    var acc = vec3<f32>(0.0);
    for (var j = 0; j < 4; j++) {
        var row = vec3<f32>(0.0);
        for (var i = 0; i < 4; i++) {
            row += tap(i) * src_at(x0 + i, y0 + j);
        }
        acc += tap(j) * row;
    }
    let c = acc / 64.0;
    pyr[p.dst_offset + gid.y * p.dst_w + gid.x] = vec2<u32>(f32_to_half(c.x) | (f32_to_half(c.y) << 16u), f32_to_half(c.z));
}
