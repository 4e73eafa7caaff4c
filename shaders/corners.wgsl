// Corner strength for point selection (Shi–Tomasi minimum eigenvalue) and per-cell maxima.
//
// `gradients`: central differences Ix = (I(x+1,y) − I(x−1,y))/2, Iy likewise, stored as the
//   three structure-tensor products Ix², IxIy, Iy² in planes of one buffer (plane k at k·w·h).
// `response`: over a (2R+1)² box, a = ΣIx², b = ΣIxIy, c = ΣIy²;
//   λmin = (a + c)/2 − sqrt(((a − c)/2)² + b²), the smaller eigenvalue of [[a, b], [b, c]]:
//   large only where the patch has gradient in two directions (a trackable point).
//   Pixels within R+1 of the border get 0.
// `cell_max`: one invocation per grid cell of `cell` × `cell` pixels: the largest response in
//   the cell (ignoring a `margin` at the image border) and where it is; ties keep the first
//   pixel in row-major order. Cells with no admissible pixel report response −1. Each cell
//   writes four floats: x, y (exact integers), response, 0.
//
// Bindings (group 0): 0 params Params (read-only storage: see gpu::kernel::Binding::Params), 1 input (image / products / response),
// 2 output (products / response / cells).

struct Params {
    w: u32,
    h: u32,
    radius: u32,
    cell: u32,
    cells_x: u32,
    cells_y: u32,
    margin: u32,
    _pad: u32,
}

@group(0) @binding(0) var<storage, read> p: Params;
@group(0) @binding(1) var<storage, read> input: array<f32>;
@group(0) @binding(2) var<storage, read_write> output: array<f32>;

fn img(x: u32, y: u32) -> f32 {
    return input[y * p.w + x];
}

@compute @workgroup_size(16, 16, 1)
fn gradients(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= p.w || gid.y >= p.h) {
        return;
    }
    let n = p.w * p.h;
    let i = gid.y * p.w + gid.x;
    var ix = 0.0;
    var iy = 0.0;
    if (gid.x > 0u && gid.x + 1u < p.w && gid.y > 0u && gid.y + 1u < p.h) {
        ix = 0.5 * (img(gid.x + 1u, gid.y) - img(gid.x - 1u, gid.y));
        iy = 0.5 * (img(gid.x, gid.y + 1u) - img(gid.x, gid.y - 1u));
    }
    output[i] = ix * ix;
    output[n + i] = ix * iy;
    output[2u * n + i] = iy * iy;
}

@compute @workgroup_size(16, 16, 1)
fn response(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= p.w || gid.y >= p.h) {
        return;
    }
    let n = p.w * p.h;
    let i = gid.y * p.w + gid.x;
    let r = p.radius;
    if (gid.x < r + 1u || gid.y < r + 1u || gid.x + r + 1u >= p.w || gid.y + r + 1u >= p.h) {
        output[i] = 0.0;
        return;
    }
    var a = 0.0;
    var b = 0.0;
    var c = 0.0;
    for (var y = gid.y - r; y <= gid.y + r; y++) {
        for (var x = gid.x - r; x <= gid.x + r; x++) {
            let k = y * p.w + x;
            a += input[k];
            b += input[n + k];
            c += input[2u * n + k];
        }
    }
    let half_diff = 0.5 * (a - c);
    output[i] = 0.5 * (a + c) - sqrt(half_diff * half_diff + b * b);
}

@compute @workgroup_size(64, 1, 1)
fn cell_max(@builtin(global_invocation_id) gid: vec3<u32>) {
    let id = gid.x;
    if (id >= p.cells_x * p.cells_y) {
        return;
    }
    let cx = id % p.cells_x;
    let cy = id / p.cells_x;
    let x0 = max(cx * p.cell, p.margin);
    let y0 = max(cy * p.cell, p.margin);
    let x1 = min((cx + 1u) * p.cell, p.w - min(p.margin, p.w));
    let y1 = min((cy + 1u) * p.cell, p.h - min(p.margin, p.h));
    var bx = 0u;
    var by = 0u;
    var best = -1.0;
    for (var y = y0; y < y1; y++) {
        for (var x = x0; x < x1; x++) {
            let v = input[y * p.w + x];
            if (v > best) {
                best = v;
                bx = x;
                by = y;
            }
        }
    }
    output[4u * id] = f32(bx);
    output[4u * id + 1u] = f32(by);
    output[4u * id + 2u] = best;
    output[4u * id + 3u] = 0.0;
}
