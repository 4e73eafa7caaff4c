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

// `fused`: `gradients` and `response` in one pass for radius ≤ FUSED_MAX_RADIUS, through
// workgroup memory: the image tile with its apron is read once, the products are formed once
// per tile pixel, and the box is summed separably (rows, then columns): about 2 + 3·2(2R+1)
// workgroup reads per pixel instead of 3 storage writes + 3(2R+1)² storage reads. The same
// values as the two passes up to the order of the additions.
const FUSED_MAX_RADIUS: u32 = 4u;
const FT: u32 = 16u;
// Image tile: FT + 2(R + 1) per side; products: FT + 2R per side; row sums: FT columns.
const IMG_SIDE: u32 = 26u;
const PROD_SIDE: u32 = 24u;
var<workgroup> t_img: array<f32, 676>;
var<workgroup> t_xx: array<f32, 576>;
var<workgroup> t_xy: array<f32, 576>;
var<workgroup> t_yy: array<f32, 576>;
var<workgroup> r_xx: array<f32, 384>;
var<workgroup> r_xy: array<f32, 384>;
var<workgroup> r_yy: array<f32, 384>;

@compute @workgroup_size(16, 16, 1)
fn fused(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let r = min(p.radius, FUSED_MAX_RADIUS);
    let ps = FT + 2u * r;
    let is = ps + 2u;
    let ox = i32(wg.x * FT) - i32(r) - 1;
    let oy = i32(wg.y * FT) - i32(r) - 1;
    let wi = i32(p.w);
    let hi = i32(p.h);
    for (var k = li; k < is * is; k += 256u) {
        let x = clamp(ox + i32(k % is), 0, wi - 1);
        let y = clamp(oy + i32(k / is), 0, hi - 1);
        t_img[k] = input[u32(y) * p.w + u32(x)];
    }
    workgroupBarrier();
    for (var k = li; k < ps * ps; k += 256u) {
        let i = k % ps;
        let j = k / ps;
        let gx = ox + 1 + i32(i);
        let gy = oy + 1 + i32(j);
        var ix = 0.0;
        var iy = 0.0;
        if (gx > 0 && gx + 1 < wi && gy > 0 && gy + 1 < hi) {
            let c = (j + 1u) * is + i + 1u;
            ix = 0.5 * (t_img[c + 1u] - t_img[c - 1u]);
            iy = 0.5 * (t_img[c + is] - t_img[c - is]);
        }
        t_xx[k] = ix * ix;
        t_xy[k] = ix * iy;
        t_yy[k] = iy * iy;
    }
    workgroupBarrier();
    for (var k = li; k < ps * FT; k += 256u) {
        let c = k % FT;
        let j = k / FT;
        var a = 0.0;
        var b = 0.0;
        var d = 0.0;
        for (var i = c; i <= c + 2u * r; i++) {
            a += t_xx[j * ps + i];
            b += t_xy[j * ps + i];
            d += t_yy[j * ps + i];
        }
        r_xx[k] = a;
        r_xy[k] = b;
        r_yy[k] = d;
    }
    workgroupBarrier();
    let lx = li % FT;
    let ly = li / FT;
    let x = wg.x * FT + lx;
    let y = wg.y * FT + ly;
    if (x >= p.w || y >= p.h) {
        return;
    }
    let i = y * p.w + x;
    if (x < r + 1u || y < r + 1u || x + r + 1u >= p.w || y + r + 1u >= p.h) {
        output[i] = 0.0;
        return;
    }
    var a = 0.0;
    var b = 0.0;
    var c = 0.0;
    for (var j = ly; j <= ly + 2u * r; j++) {
        a += r_xx[j * FT + lx];
        b += r_xy[j * FT + lx];
        c += r_yy[j * FT + lx];
    }
    let half_diff = 0.5 * (a - c);
    output[i] = 0.5 * (a + c) - sqrt(half_diff * half_diff + b * b);
}

// `strip_r2`: the same response as `fused` for radius 2 (the point selector's), with no
//   workgroup memory. One invocation owns one column x and a strip of STRIP_ROWS output rows;
//   it walks down the image rows y0 − 3 .. y0 + STRIP_ROWS + 2 keeping three rows of seven
//   values (x − 3 .. x + 3) and the last five row sums of the tensor products in registers.
//   Why: on lavapipe every workgroup-memory or storage access is a load per lane, and
//   `fused` makes about 69 of them per pixel; this makes about 10 (7 per row, 22 rows per 16
//   outputs). The sums run in `fused`'s order (products left to right, rows top to bottom),
//   so the two agree to rounding. Products next to the image border are not zeroed here as
//   `fused` does: every output pixel that would read one is within radius + 1 of the border
//   and written 0 either way.
const STRIP_ROWS: u32 = 16u;

fn row7(y: i32, x: i32) -> array<f32, 7> {
    let wi = i32(p.w);
    let cy = u32(clamp(y, 0, i32(p.h) - 1));
    var r: array<f32, 7>;
    r[0] = input[cy * p.w + u32(clamp(x - 3, 0, wi - 1))];
    r[1] = input[cy * p.w + u32(clamp(x - 2, 0, wi - 1))];
    r[2] = input[cy * p.w + u32(clamp(x - 1, 0, wi - 1))];
    r[3] = input[cy * p.w + u32(clamp(x, 0, wi - 1))];
    r[4] = input[cy * p.w + u32(clamp(x + 1, 0, wi - 1))];
    r[5] = input[cy * p.w + u32(clamp(x + 2, 0, wi - 1))];
    r[6] = input[cy * p.w + u32(clamp(x + 3, 0, wi - 1))];
    return r;
}

// (Ix², IxIy, Iy²) from the left, right, up and down neighbours.
fn tensor(l: f32, r: f32, u: f32, d: f32) -> vec3<f32> {
    let ix = 0.5 * (r - l);
    let iy = 0.5 * (d - u);
    return vec3<f32>(ix * ix, ix * iy, iy * iy);
}

// Σ over x − 2 .. x + 2 of the products on the centre row c (u above, d below).
fn row_sum(u: array<f32, 7>, c: array<f32, 7>, d: array<f32, 7>) -> vec3<f32> {
    var s = vec3<f32>(0.0) + tensor(c[0], c[2], u[1], d[1]);
    s += tensor(c[1], c[3], u[2], d[2]);
    s += tensor(c[2], c[4], u[3], d[3]);
    s += tensor(c[3], c[5], u[4], d[4]);
    s += tensor(c[4], c[6], u[5], d[5]);
    return s;
}

@compute @workgroup_size(64, 1, 1)
fn strip_r2(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y0 = gid.y * STRIP_ROWS;
    let xi = i32(x);
    var up = row7(i32(y0) - 3, xi);
    var mid = row7(i32(y0) - 2, xi);
    var q0 = vec3<f32>(0.0);
    var q1 = vec3<f32>(0.0);
    var q2 = vec3<f32>(0.0);
    var q3 = vec3<f32>(0.0);
    var q4 = vec3<f32>(0.0);
    // Iteration it loads row y0 − 1 + it, sums the products of row y0 − 2 + it, and from
    // it = 4 on writes output row y0 + it − 4 (whose box is rows y0 + it − 6 .. y0 + it − 2).
    for (var it = 0u; it < STRIP_ROWS + 4u; it++) {
        let down = row7(i32(y0) - 1 + i32(it), xi);
        q0 = q1;
        q1 = q2;
        q2 = q3;
        q3 = q4;
        q4 = row_sum(up, mid, down);
        up = mid;
        mid = down;
        let y = y0 + it - 4u;
        if (it >= 4u && x < p.w && y < p.h) {
            let box = vec3<f32>(0.0) + q0 + q1 + q2 + q3 + q4;
            var v = 0.0;
            if (x >= 3u && y >= 3u && x + 3u < p.w && y + 3u < p.h) {
                let half_diff = 0.5 * (box.x - box.z);
                v = 0.5 * (box.x + box.z) - sqrt(half_diff * half_diff + box.y * box.y);
            }
            output[y * p.w + x] = v;
        }
    }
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
