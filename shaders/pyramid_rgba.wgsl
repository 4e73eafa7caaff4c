// Colour Gaussian pyramid, one level down, on half-float RGB texels (the warp's frame
// pyramid: two words per texel, R | G << 16 and B, each an IEEE half; see warp.wgsl).
//
// The same filter as pyramid.wgsl (shared/pyramid_filter.wgsl), per channel: output texel
// (x, y) is the separable [1 3 3 1]/8 filter over source texels 2x-1 .. 2x+2 (and in y),
// edges replicated, so its centre lies at source coordinate 2x + 0.5. All levels live in one
// buffer, each at its texel offset; the source level is read and the next one written in one
// dispatch.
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

alias Texel = vec3<f32>;

// #include "shared/half.wgsl"
// #include "shared/pyramid_filter.wgsl"

fn src_at(x: i32, y: i32) -> vec3<f32> {
    let cx = u32(clamp(x, 0, i32(p.src_w) - 1));
    let cy = u32(clamp(y, 0, i32(p.src_h) - 1));
    let t = pyr[p.src_offset + cy * p.src_w + cx];
    return vec3<f32>(half_to_f32(t.x & 0xffffu), half_to_f32(t.x >> 16u), half_to_f32(t.y & 0xffffu));
}

fn put(x: u32, y: u32, acc: vec3<f32>) {
    if (x < p.dst_w && y < p.dst_h) {
        let c = acc / 64.0;
        pyr[p.dst_offset + y * p.dst_w + x] = vec2<u32>(f32_to_half(c.x) | (f32_to_half(c.y) << 16u), f32_to_half(c.z));
    }
}

// Each invocation makes a 2 × 2 block of output texels (filter_block).
@compute @workgroup_size(16, 16, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let ox = gid.x * 2u;
    let oy = gid.y * 2u;
    if (ox >= p.dst_w || oy >= p.dst_h) {
        return;
    }
    filter_block(ox, oy);
}
