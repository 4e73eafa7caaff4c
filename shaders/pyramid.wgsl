// Gaussian image pyramid: one level down.
//
// Each output pixel (x, y) is the separable [1 3 3 1]/8 filter over source pixels
// 2x-1 .. 2x+2 (and the same in y), so its centre lies at source coordinate 2x + 0.5:
// x_src = 2 x_dst + 0.5, the pixel-centre convention used for every level change.
// Borders replicate the edge pixel. The output is floor(w/2) × floor(h/2). The filter itself
// is shared with the colour pyramid (shared/pyramid_filter.wgsl).
//
// Bindings (group 0): 0 params Params (read-only storage: see gpu::kernel::Binding::Params), 1 source f32 image, 2 destination f32 image.

struct Params {
    src_w: u32,
    src_h: u32,
    dst_w: u32,
    dst_h: u32,
}

@group(0) @binding(0) var<storage, read> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

alias Texel = f32;

// #include "shared/pyramid_filter.wgsl"

fn src_at(x: i32, y: i32) -> f32 {
    let cx = clamp(x, 0, i32(p.src_w) - 1);
    let cy = clamp(y, 0, i32(p.src_h) - 1);
    return src[u32(cy) * p.src_w + u32(cx)];
}

fn put(x: u32, y: u32, acc: f32) {
    if (x < p.dst_w && y < p.dst_h) {
        dst[y * p.dst_w + x] = acc / 64.0;
    }
}

// Each invocation makes a 2 × 2 block of output pixels (filter_block).
@compute @workgroup_size(16, 16, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let ox = gid.x * 2u;
    let oy = gid.y * 2u;
    if (ox >= p.dst_w || oy >= p.dst_h) {
        return;
    }
    filter_block(ox, oy);
}
