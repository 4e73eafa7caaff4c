// Gaussian image pyramid: one level down.
//
// Each output pixel (x, y) is the separable [1 3 3 1]/8 filter over source pixels
// 2x-1 .. 2x+2 (and the same in y), so its centre lies at source coordinate 2x + 0.5:
// x_src = 2 x_dst + 0.5, the pixel-centre convention used for every level change.
// Borders replicate the edge pixel. The output is floor(w/2) × floor(h/2).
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

fn src_at(x: i32, y: i32) -> f32 {
    let cx = clamp(x, 0, i32(p.src_w) - 1);
    let cy = clamp(y, 0, i32(p.src_h) - 1);
    return src[u32(cy) * p.src_w + u32(cx)];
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
    var acc = 0.0;
    for (var j = 0; j < 4; j++) {
        var row = 0.0;
        for (var i = 0; i < 4; i++) {
            row += tap(i) * src_at(x0 + i, y0 + j);
        }
        acc += tap(j) * row;
    }
    dst[gid.y * p.dst_w + gid.x] = acc / 64.0;
}
