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

// One filter row over four pixels, summed in the order of the one-pixel kernel this
// replaced (so the levels are bit for bit what it made).
fn row_sum(t0: f32, t1: f32, t2: f32, t3: f32) -> f32 {
    var row = 0.0;
    row += tap(0) * t0;
    row += tap(1) * t1;
    row += tap(2) * t2;
    row += tap(3) * t3;
    return row;
}

fn put(x: u32, y: u32, acc: f32) {
    if (x < p.dst_w && y < p.dst_h) {
        dst[y * p.dst_w + x] = acc / 64.0;
    }
}

// Each invocation makes a 2 × 2 block of output pixels, whose 4 × 4 footprints overlap in a
// 6 × 6 patch: 36 loads for four outputs instead of 64.
@compute @workgroup_size(16, 16, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let ox = gid.x * 2u;
    let oy = gid.y * 2u;
    if (ox >= p.dst_w || oy >= p.dst_h) {
        return;
    }
    let x0 = i32(ox) * 2 - 1;
    let y0 = i32(oy) * 2 - 1;
    var a00 = 0.0;
    var a10 = 0.0;
    var a01 = 0.0;
    var a11 = 0.0;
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
