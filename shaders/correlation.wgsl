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
// `zncc` bindings: 0 params ZnccParams (read-only storage: see gpu::kernel::Binding::Params), 1 image B, 2 templates, 3 window origins
//   (vec2<i32> per point), 4 scores out (n_points × P² f32). Workgroup (band, point): the
//   template and the window rows the band needs sit in workgroup memory; each invocation
//   computes a strip of 4 horizontally adjacent positions, so every window value loaded is
//   used 4 times and the template value once per 4 FMAs (what lavapipe's SIMD rewards).
// `find_peaks` bindings: 0 params PeakParams (read-only storage: see gpu::kernel::Binding::Params), 1 scores, 2 peaks out (8 words per point).

const FLAT_SCORE: f32 = -2.0;
// Workgroup memory: SHARED_FLOATS for template + window band, plus 64 vec2 for reductions:
// 3968·4 + 64·8 = 16384 bytes, the portable limit.
const SHARED_FLOATS: u32 = 3968u;
const GROUP: u32 = 64u;
const STRIP: u32 = 4u;

struct TemplateParams {
    src_w: u32,
    src_h: u32,
    t: u32,
    n_points: u32,
}

struct PointGeom {
    // Rows of H_BA (x, y, z used).
    h0: vec4<f32>,
    h1: vec4<f32>,
    h2: vec4<f32>,
    // Window centre c_i in B.
    centre: vec2<i32>,
    _pad: vec2<i32>,
}

struct ZnccParams {
    img_w: u32,
    img_h: u32,
    t: u32,
    win: u32,
    n_pos: u32,
    band_rows: u32,
    n_points: u32,
    _pad: u32,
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

@compute @workgroup_size(64, 1, 1)
fn sample_templates(@builtin(global_invocation_id) gid: vec3<u32>) {
    let per = tp.t * tp.t;
    let idx = gid.x + gid.y * 65535u * 64u;
    if (idx >= tp.n_points * per) {
        return;
    }
    let i = idx / per;
    let k = idx % per;
    let half = i32(tp.t / 2u);
    let g = geoms[i];
    let q = vec3<f32>(f32(g.centre.x + i32(k % tp.t) - half), f32(g.centre.y + i32(k / tp.t) - half), 1.0);
    let a = vec3<f32>(dot(g.h0.xyz, q), dot(g.h1.xyz, q), dot(g.h2.xyz, q));
    templates_out[idx] = sample_a(a.x / a.z, a.y / a.z);
}

@group(0) @binding(0) var<storage, read> zp: ZnccParams;
@group(0) @binding(1) var<storage, read> img_b: array<f32>;
@group(0) @binding(2) var<storage, read> templates_in: array<f32>;
@group(0) @binding(3) var<storage, read> origins: array<vec2<i32>>;
@group(0) @binding(4) var<storage, read_write> scores_out: array<f32>;

var<workgroup> sh: array<f32, SHARED_FLOATS>;
var<workgroup> red: array<vec2<f32>, GROUP>;

@compute @workgroup_size(64, 1, 1)
fn zncc(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let point = wid.y;
    let band = wid.x;
    let t = zp.t;
    let n_t = t * t;
    let win = zp.win;
    let n_pos = zp.n_pos;

    // 1. Template into workgroup memory, with its sum and sum of squares.
    var part = vec2<f32>(0.0, 0.0);
    for (var k = lid; k < n_t; k += GROUP) {
        let v = templates_in[point * n_t + k];
        sh[k] = v;
        part += vec2<f32>(v, v * v);
    }
    red[lid] = part;
    workgroupBarrier();
    for (var s = GROUP / 2u; s > 0u; s = s / 2u) {
        if (lid < s) {
            red[lid] += red[lid + s];
        }
        workgroupBarrier();
    }
    let n = f32(n_t);
    let mean = red[0].x / n;
    let var_sum = max(red[0].y - red[0].x * mean, 0.0);
    // A template with (numerically) no variance cannot be matched.
    let flat = var_sum <= 1e-9 * n;
    let inv_norm = select(inverseSqrt(var_sum), 0.0, flat);
    workgroupBarrier();
    for (var k = lid; k < n_t; k += GROUP) {
        sh[k] = (sh[k] - mean) * inv_norm;
    }

    // 2. The window rows this band needs. Values are shifted by the template mean: ZNCC is
    //    shift invariant, and the shift keeps Σw² − (Σw)²/n from cancelling in f32.
    let row0 = band * zp.band_rows;
    let rows = min(zp.band_rows, n_pos - row0);
    let win_rows = rows + t - 1u;
    let origin = origins[point];
    let iw = i32(zp.img_w);
    let ih = i32(zp.img_h);
    for (var k = lid; k < win_rows * win; k += GROUP) {
        let wy = clamp(origin.y + i32(row0 + k / win), 0, ih - 1);
        let wx = clamp(origin.x + i32(k % win), 0, iw - 1);
        sh[n_t + k] = img_b[u32(wy * iw + wx)] - mean;
    }
    workgroupBarrier();

    // 3. Strips of 4 positions.
    let strips_per_row = (n_pos + STRIP - 1u) / STRIP;
    for (var s = lid; s < rows * strips_per_row; s += GROUP) {
        let py = s / strips_per_row;
        let px = (s % strips_per_row) * STRIP;
        var acc = vec4<f32>(0.0);
        // Σw and Σw² over the template footprint: tracked for position px only, then slid.
        var s0 = 0.0;
        var q0 = 0.0;
        var slide_sum = vec3<f32>(0.0);
        var slide_sq = vec3<f32>(0.0);
        for (var r = 0u; r < t; r++) {
            let base = n_t + (py + r) * win + px;
            var w0 = sh[base];
            var w1 = sh[base + 1u];
            var w2 = sh[base + 2u];
            let first = vec3<f32>(w0, w1, w2);
            let trow = r * t;
            for (var c = 0u; c < t; c++) {
                let tv = sh[trow + c];
                let w3 = sh[base + c + 3u];
                acc += tv * vec4<f32>(w0, w1, w2, w3);
                s0 += w0;
                q0 += w0 * w0;
                w0 = w1;
                w1 = w2;
                w2 = w3;
            }
            // Now w0, w1, w2 hold the row's values at columns px+t .. px+t+2: positions
            // px+1..px+3 gain those and lose the first three of position px.
            let last = vec3<f32>(w0, w1, w2);
            slide_sum += last - first;
            slide_sq += last * last - first * first;
        }
        let sums = vec4<f32>(s0, s0 + slide_sum.x, s0 + slide_sum.x + slide_sum.y, s0 + slide_sum.x + slide_sum.y + slide_sum.z);
        let sqs = vec4<f32>(q0, q0 + slide_sq.x, q0 + slide_sq.x + slide_sq.y, q0 + slide_sq.x + slide_sq.y + slide_sq.z);
        let den = sqs - sums * sums / n;
        let out_base = (point * n_pos + row0 + py) * n_pos + px;
        for (var k = 0u; k < STRIP; k++) {
            if (px + k < n_pos) {
                var score = 0.0;
                if (flat) {
                    score = FLAT_SCORE;
                } else if (den[k] > 1e-9 * n) {
                    score = clamp(acc[k] * inverseSqrt(den[k]), -1.0, 1.0);
                }
                scores_out[out_base + k] = score;
            }
        }
    }
}

@group(0) @binding(0) var<storage, read> pp: PeakParams;
@group(0) @binding(1) var<storage, read> scores_in: array<f32>;
@group(0) @binding(2) var<storage, read_write> peaks_out: array<f32>;

var<workgroup> best_v: array<f32, GROUP>;
var<workgroup> best_i: array<u32, GROUP>;

// Largest value (lowest index on ties) over the workgroup's candidates.
fn reduce_best(lid: u32) {
    for (var s = GROUP / 2u; s > 0u; s = s / 2u) {
        if (lid < s) {
            let ov = best_v[lid + s];
            let oi = best_i[lid + s];
            if (ov > best_v[lid] || (ov == best_v[lid] && oi < best_i[lid])) {
                best_v[lid] = ov;
                best_i[lid] = oi;
            }
        }
        workgroupBarrier();
    }
}

fn score_at(base: u32, x: i32, y: i32) -> f32 {
    return scores_in[base + u32(y) * pp.n_pos + u32(x)];
}

// Peak of each point's score surface: the best position (ties → lowest index), a parabola
// through it and its neighbours in x and in y for the sub-pixel offset, and the best local
// maximum farther than `exclusion` positions (Chebyshev) from it, for distinctiveness.
// Output per point (8 floats): dx, dy (sub-pixel displacement from the window centre),
// best score, second score (−1 when none), flags (bit 0: flat template, bit 1: peak on the
// surface border, so the true peak may lie outside the window), 3 zeros.
@compute @workgroup_size(64, 1, 1)
fn find_peaks(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let point = wid.x + wid.y * 65535u;
    if (point >= pp.n_points) {
        return;
    }
    let np = pp.n_pos;
    let total = np * np;
    let base = point * total;
    var bv = -3.0;
    var bi = 0u;
    for (var k = lid; k < total; k += GROUP) {
        let v = scores_in[base + k];
        if (v > bv) {
            bv = v;
            bi = k;
        }
    }
    best_v[lid] = bv;
    best_i[lid] = bi;
    workgroupBarrier();
    reduce_best(lid);
    let best = best_v[0];
    let bidx = best_i[0];
    workgroupBarrier();
    let bx = i32(bidx % np);
    let by = i32(bidx / np);
    let last = i32(np) - 1;
    let excl = i32(pp.exclusion);

    // Second-best local maximum outside the exclusion zone.
    var sv = -1.0;
    var si = 0u;
    for (var k = lid; k < total; k += GROUP) {
        let x = i32(k % np);
        let y = i32(k / np);
        if (max(abs(x - bx), abs(y - by)) <= excl) {
            continue;
        }
        let v = scores_in[base + k];
        if (v <= sv) {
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
            si = k;
        }
    }
    best_v[lid] = sv;
    best_i[lid] = si;
    workgroupBarrier();
    reduce_best(lid);

    if (lid == 0u) {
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
        peaks_out[o + 3u] = best_v[0];
        peaks_out[o + 4u] = f32(flags);
        peaks_out[o + 5u] = 0.0;
        peaks_out[o + 6u] = 0.0;
        peaks_out[o + 7u] = 0.0;
    }
}
