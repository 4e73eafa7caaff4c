// Area correlation: templates sampled through the current estimate, batched zero-mean
// normalised cross-correlation (ZNCC) over search windows, and sub-pixel peaks.
//
// Geometry (all in the pixel coordinates of one pyramid level, x right, y down, pixel centres
// at integers). Point i has a window centre c_i (integer pixel of image B) where the estimate
// predicts it. Its template is T × T with half size h = (T − 1)/2; template pixel (u, v),
// u, v ∈ [−h, h], is A sampled (cubic convolution) at H_BA · (c_i + (u, v)), H_BA being the estimate
// B → A (per point, so several hypotheses can share one dispatch). The window is the
// W × W block of B with top-left c_i − (r + h), r = (W − T)/2 the search radius, and the
// score surface has P × P positions, P = W − T + 1; position (r, r) is zero displacement.
//
// ZNCC at displacement d, with t' the template minus its mean, divided by its norm:
//   ncc(d) = Σ t'(k) w(k + d) / sqrt(Σ w(k + d)² − (Σ w(k + d))² / n),   n = T²,
// which is OpenCV's TM_CCOEFF_NORMED. Flat windows (zero variance) score 0; a flat template
// scores FLAT_SCORE everywhere so the peak pass can flag it.
//
// `sample_templates` bindings: 0 params TemplateParams (read-only storage: see gpu::kernel::Binding::Params), 1 image A, 2 per-point PointGeom,
//   3 templates out (n_points × T² f32). One invocation per template pixel.
// `normalize_templates` bindings: 0 params NormParams, 1 templates, 2 normalised templates out
//   (n_points × T²), 3 (mean, flat) out per point. One invocation per point.
// `zncc` bindings: 0 params ZnccParams, 1 image B, 2 normalised templates, 3 (mean, flat) per
//   point, 4 window origins (vec2<i32> per point), 5 scores out (n_points × P² f32). One
//   invocation per strip of 8 horizontally adjacent positions.
// `find_peaks` bindings: 0 params PeakParams, 1 scores, 2 peaks out (8 words per point). One
//   invocation per point.

const FLAT_SCORE: f32 = -2.0;
const STRIP: u32 = 8u;

struct TemplateParams {
    src_w: u32,
    src_h: u32,
    t: u32,
    n_points: u32,
}

struct PointGeom {
    // Rows of H_BA (x, y, z used).
    h_ba: array<vec4<f32>, 3>,
    // Window centre c_i in B.
    centre: vec2<i32>,
    _pad: vec2<i32>,
}

struct NormParams {
    t: u32,
    n_points: u32,
    _pad0: u32,
    _pad1: u32,
}

struct ZnccParams {
    img_w: u32,
    img_h: u32,
    t: u32,
    n_pos: u32,
    n_points: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

struct PeakParams {
    n_pos: u32,
    n_points: u32,
    exclusion: u32,
    _pad: u32,
}

@group(0) @binding(0) var<storage, read> tp: TemplateParams;
@group(0) @binding(1) var<storage, read> src_a: array<f32>;
@group(0) @binding(2) var<storage, read> geoms: array<PointGeom>;
@group(0) @binding(3) var<storage, read_write> templates_out: array<f32>;

fn a_at(x: i32, y: i32) -> f32 {
    let cx = clamp(x, 0, i32(tp.src_w) - 1);
    let cy = clamp(y, 0, i32(tp.src_h) - 1);
    return src_a[u32(cy) * tp.src_w + u32(cx)];
}

// Keys' cubic convolution kernel weights (a = −0.5, Catmull–Rom) for the four taps around a
// sample at fractional offset f. Bilinear interpolation shifts the phase of fine texture by
// an amount that depends on f, which biases sub-pixel matches by tenths of a pixel; the cubic
// kernel's phase error is an order of magnitude smaller.
fn cubic_weights(f: f32) -> vec4<f32> {
    let f2 = f * f;
    let f3 = f2 * f;
    return vec4<f32>(
        -0.5 * f3 + f2 - 0.5 * f,
        1.5 * f3 - 2.5 * f2 + 1.0,
        -1.5 * f3 + 2.0 * f2 + 0.5 * f,
        0.5 * f3 - 0.5 * f2,
    );
}

fn sample_a(x: f32, y: f32) -> f32 {
    let fx = floor(x);
    let fy = floor(y);
    let wx = cubic_weights(x - fx);
    let wy = cubic_weights(y - fy);
    let x0 = i32(fx) - 1;
    let y0 = i32(fy) - 1;
    var acc = 0.0;
    for (var j = 0; j < 4; j++) {
        let row = vec4<f32>(a_at(x0, y0 + j), a_at(x0 + 1, y0 + j), a_at(x0 + 2, y0 + j), a_at(x0 + 3, y0 + j));
        acc += wy[j] * dot(wx, row);
    }
    return acc;
}

// Dispatched as (⌈T/8⌉, ⌈T/8⌉, points) groups of 8 × 8: template pixel (u, v) of point z, so
// no invocation divides (lavapipe runs an integer division lane by lane).
@compute @workgroup_size(8, 8, 1)
fn sample_templates(@builtin(global_invocation_id) gid: vec3<u32>) {
    let t = tp.t;
    if (gid.x >= t || gid.y >= t || gid.z >= tp.n_points) {
        return;
    }
    let i = gid.z;
    let half = i32(t / 2u);
    let g = geoms[i];
    let q = vec3<f32>(f32(g.centre.x + i32(gid.x) - half), f32(g.centre.y + i32(gid.y) - half), 1.0);
    let a = vec3<f32>(dot(g.h_ba[0].xyz, q), dot(g.h_ba[1].xyz, q), dot(g.h_ba[2].xyz, q));
    templates_out[(i * t + gid.y) * t + gid.x] = sample_a(a.x / a.z, a.y / a.z);
}

@group(0) @binding(0) var<storage, read> np_: NormParams;
@group(0) @binding(1) var<storage, read> raw_templates: array<f32>;
@group(0) @binding(2) var<storage, read_write> norm_templates: array<f32>;
@group(0) @binding(3) var<storage, read_write> stats_out: array<vec2<f32>>;

// One invocation per point: the template minus its mean, divided by its norm, and
// (mean, flat) for the correlation pass.
@compute @workgroup_size(64, 1, 1)
fn normalize_templates(@builtin(global_invocation_id) gid: vec3<u32>) {
    let point = gid.x + gid.y * 65535u * 64u;
    if (point >= np_.n_points) {
        return;
    }
    let n_t = np_.t * np_.t;
    let base = point * n_t;
    var sum = 0.0;
    for (var k = 0u; k < n_t; k++) {
        sum += raw_templates[base + k];
    }
    let n = f32(n_t);
    let mean = sum / n;
    // Two passes: the centred sum of squares does not cancel in f32.
    var var_sum = 0.0;
    for (var k = 0u; k < n_t; k++) {
        let d = raw_templates[base + k] - mean;
        var_sum += d * d;
    }
    // A template with (numerically) no variance cannot be matched.
    let flat = var_sum <= 1e-9 * n;
    let inv_norm = select(inverseSqrt(var_sum), 0.0, flat);
    for (var k = 0u; k < n_t; k++) {
        norm_templates[base + k] = (raw_templates[base + k] - mean) * inv_norm;
    }
    stats_out[point] = vec2<f32>(mean, select(0.0, 1.0, flat));
}

@group(0) @binding(0) var<storage, read> zp: ZnccParams;
@group(0) @binding(1) var<storage, read> img_b: array<f32>;
@group(0) @binding(2) var<storage, read> templates_in: array<f32>;
@group(0) @binding(3) var<storage, read> stats_in: array<vec2<f32>>;
@group(0) @binding(4) var<storage, read> origins: array<vec2<i32>>;
@group(0) @binding(5) var<storage, read_write> scores_out: array<f32>;

// One invocation per (point, row of positions, strip of STRIP = 8 positions), all in
// registers: per template row, the window row slides through eight shift registers, so each
// window value loaded feeds eight FMAs and each template value loaded eight more. Lavapipe
// runs invocations as SIMD lanes and every per-lane load is a gather; an earlier kernel that
// staged the template and window in workgroup memory paid for those stores, barriers and a
// reduction per point, with only 14 of 64 lanes busy on a 7 × 7 search, and ran at a tenth
// of this speed.
//
// Window values are shifted by the template mean: ZNCC is shift invariant, and the shift keeps
// Σw² − (Σw)²/n from cancelling in f32. Σw and Σw² are tracked for the strip's first position
// and slid to the others (positions k gain the row's columns t..t+k−1 and lose 0..k−1).
@compute @workgroup_size(64, 1, 1)
fn zncc(@builtin(global_invocation_id) gid: vec3<u32>) {
    let idx = gid.x + gid.y * 65535u * 64u;
    let n_pos = zp.n_pos;
    let strips = (n_pos + STRIP - 1u) / STRIP;
    let per_point = n_pos * strips;
    if (idx >= zp.n_points * per_point) {
        return;
    }
    let point = idx / per_point;
    let rem = idx % per_point;
    let py = rem / strips;
    let px = (rem % strips) * STRIP;
    let t = zp.t;
    let n = f32(t * t);
    let st = stats_in[point];
    let mean = st.x;
    let flat = st.y > 0.5;
    let origin = origins[point];
    let iw = i32(zp.img_w);
    let last_x = iw - 1;
    let last_y = i32(zp.img_h) - 1;
    let x0 = origin.x + i32(px);

    var acc_lo = vec4<f32>(0.0);
    var acc_hi = vec4<f32>(0.0);
    var s0 = 0.0;
    var q0 = 0.0;
    var slide_sum_lo = vec4<f32>(0.0);
    var slide_sum_hi = vec3<f32>(0.0);
    var slide_sq_lo = vec4<f32>(0.0);
    var slide_sq_hi = vec3<f32>(0.0);
    for (var r = 0u; r < t; r++) {
        let row = clamp(origin.y + i32(py + r), 0, last_y) * iw;
        var w0 = img_b[row + clamp(x0, 0, last_x)] - mean;
        var w1 = img_b[row + clamp(x0 + 1, 0, last_x)] - mean;
        var w2 = img_b[row + clamp(x0 + 2, 0, last_x)] - mean;
        var w3 = img_b[row + clamp(x0 + 3, 0, last_x)] - mean;
        var w4 = img_b[row + clamp(x0 + 4, 0, last_x)] - mean;
        var w5 = img_b[row + clamp(x0 + 5, 0, last_x)] - mean;
        var w6 = img_b[row + clamp(x0 + 6, 0, last_x)] - mean;
        let first_lo = vec4<f32>(w0, w1, w2, w3);
        let first_hi = vec3<f32>(w4, w5, w6);
        let trow = (point * t + r) * t;
        for (var c = 0u; c < t; c++) {
            let tv = templates_in[trow + c];
            let w7 = img_b[row + clamp(x0 + i32(c) + 7, 0, last_x)] - mean;
            acc_lo += tv * vec4<f32>(w0, w1, w2, w3);
            acc_hi += tv * vec4<f32>(w4, w5, w6, w7);
            s0 += w0;
            q0 += w0 * w0;
            w0 = w1;
            w1 = w2;
            w2 = w3;
            w3 = w4;
            w4 = w5;
            w5 = w6;
            w6 = w7;
        }
        // w0..w6 now hold the row's columns t..t+6 (relative to the strip).
        let last_lo = vec4<f32>(w0, w1, w2, w3);
        let last_hi = vec3<f32>(w4, w5, w6);
        slide_sum_lo += last_lo - first_lo;
        slide_sum_hi += last_hi - first_hi;
        slide_sq_lo += last_lo * last_lo - first_lo * first_lo;
        slide_sq_hi += last_hi * last_hi - first_hi * first_hi;
    }
    // Position k's sums: the first position's plus the slides of positions 0..k−1.
    let d = slide_sum_lo;
    let e = slide_sum_hi;
    let sums_lo = vec4<f32>(s0, s0 + d.x, s0 + d.x + d.y, s0 + d.x + d.y + d.z);
    let s4 = sums_lo.w + d.w;
    let sums_hi = vec4<f32>(s4, s4 + e.x, s4 + e.x + e.y, s4 + e.x + e.y + e.z);
    let f = slide_sq_lo;
    let g = slide_sq_hi;
    let sqs_lo = vec4<f32>(q0, q0 + f.x, q0 + f.x + f.y, q0 + f.x + f.y + f.z);
    let q4 = sqs_lo.w + f.w;
    let sqs_hi = vec4<f32>(q4, q4 + g.x, q4 + g.x + g.y, q4 + g.x + g.y + g.z);
    let den_lo = sqs_lo - sums_lo * sums_lo / n;
    let den_hi = sqs_hi - sums_hi * sums_hi / n;
    let tiny = 1e-9 * n;
    let ok_lo = den_lo > vec4<f32>(tiny);
    let ok_hi = den_hi > vec4<f32>(tiny);
    let score_lo = select(vec4<f32>(0.0), clamp(acc_lo * inverseSqrt(max(den_lo, vec4<f32>(tiny))), vec4<f32>(-1.0), vec4<f32>(1.0)), ok_lo);
    let score_hi = select(vec4<f32>(0.0), clamp(acc_hi * inverseSqrt(max(den_hi, vec4<f32>(tiny))), vec4<f32>(-1.0), vec4<f32>(1.0)), ok_hi);
    let out_lo = select(score_lo, vec4<f32>(FLAT_SCORE), flat);
    let out_hi = select(score_hi, vec4<f32>(FLAT_SCORE), flat);
    let out_base = (point * n_pos + py) * n_pos + px;
    for (var k = 0u; k < 4u; k++) {
        if (px + k < n_pos) {
            scores_out[out_base + k] = out_lo[k];
        }
        if (px + 4u + k < n_pos) {
            scores_out[out_base + 4u + k] = out_hi[k];
        }
    }
}

@group(0) @binding(0) var<storage, read> pp: PeakParams;
@group(0) @binding(1) var<storage, read> scores_in: array<f32>;
@group(0) @binding(2) var<storage, read_write> peaks_out: array<f32>;

fn score_at(base: u32, x: i32, y: i32) -> f32 {
    return scores_in[base + u32(y) * pp.n_pos + u32(x)];
}

// Peak of each point's score surface, one invocation per point (a 7 × 7 surface is too small
// to share out: a workgroup per point spent more on its two reductions than on the scan):
// the best position (ties → lowest index), a parabola through it and its neighbours in x and
// in y for the sub-pixel offset, and the best local maximum farther than `exclusion`
// positions (Chebyshev) from it, for distinctiveness.
// Output per point (8 floats): dx, dy (sub-pixel displacement from the window centre),
// best score, second score (−1 when none), flags (bit 0: flat template, bit 1: peak on the
// surface border, so the true peak may lie outside the window), 3 zeros.
@compute @workgroup_size(64, 1, 1)
fn find_peaks(@builtin(global_invocation_id) gid: vec3<u32>) {
    let point = gid.x + gid.y * 65535u * 64u;
    if (point >= pp.n_points) {
        return;
    }
    let np = pp.n_pos;
    let base = point * np * np;
    // Row-major scans in nested loops: no per-position division.
    var best = scores_in[base];
    var bx = 0;
    var by = 0;
    let last = i32(np) - 1;
    for (var y = 0; y <= last; y++) {
        for (var x = 0; x <= last; x++) {
            let v = score_at(base, x, y);
            if (v > best) {
                best = v;
                bx = x;
                by = y;
            }
        }
    }
    let excl = i32(pp.exclusion);

    // Second-best local maximum outside the exclusion zone.
    var sv = -1.0;
    for (var y = 0; y <= last; y++) {
        for (var x = 0; x <= last; x++) {
            let v = score_at(base, x, y);
            if (max(abs(x - bx), abs(y - by)) <= excl || v <= sv) {
                continue;
            }
            var is_max = true;
            for (var dy = -1; dy <= 1; dy++) {
                for (var dx = -1; dx <= 1; dx++) {
                    let nx = x + dx;
                    let ny = y + dy;
                    if ((dx != 0 || dy != 0) && nx >= 0 && ny >= 0 && nx <= last && ny <= last) {
                        if (score_at(base, nx, ny) > v) {
                            is_max = false;
                        }
                    }
                }
            }
            if (is_max) {
                sv = v;
            }
        }
    }

    var flags = 0u;
    if (best <= FLAT_SCORE) {
        flags |= 1u;
    }
    var fx = f32(bx);
    var fy = f32(by);
    if (bx > 0 && bx < last) {
        let a = score_at(base, bx - 1, by);
        let c = score_at(base, bx + 1, by);
        let d = a - 2.0 * best + c;
        if (d < 0.0) {
            fx += 0.5 * (a - c) / d;
        }
    } else {
        flags |= 2u;
    }
    if (by > 0 && by < last) {
        let a = score_at(base, bx, by - 1);
        let c = score_at(base, bx, by + 1);
        let d = a - 2.0 * best + c;
        if (d < 0.0) {
            fy += 0.5 * (a - c) / d;
        }
    } else {
        flags |= 2u;
    }
    let centre = f32(np / 2u);
    let o = point * 8u;
    peaks_out[o] = fx - centre;
    peaks_out[o + 1u] = fy - centre;
    peaks_out[o + 2u] = best;
    peaks_out[o + 3u] = sv;
    peaks_out[o + 4u] = f32(flags);
    peaks_out[o + 5u] = 0.0;
    peaks_out[o + 6u] = 0.0;
    peaks_out[o + 7u] = 0.0;
}
