// Exact Euclidean distance transform, one separable 1-D pass per dispatch
// (Felzenszwalb & Huttenlocher lower envelope of parabolas). GPU twin of
// src/plan/distance.rs (`lower_envelope_1d`); same semantics as SciPy
// ndimage.distance_transform_edt(mask > 0): distance to the nearest zero mask pixel,
// pixels outside the image are NOT zeros.
//
// For a line f (length n) each pass computes   g(q) = min_p [ (q - p)^2 + f(p) ]
// Parabolas rooted at p < q intersect at  s = ((f(q) + q^2) - (f(p) + p^2)) / (2q - 2p).
// Samples f >= INF_THRESHOLD (0.5e20) are "infinite" and skipped (never enter the envelope),
// so no inf - inf NaN and no 1e20 + q^2 - 1e20 cancellation; a line with no finite sample
// is written as INF_SENTINEL (1e20).
//
// Bindings (all group 0):
//   binding 0  params (storage) Params { width: u32, height: u32, pass_kind: u32, output_sqrt: u32 }
//                               (16 bytes). pass_kind 0 = columns, 1 = rows.
//                               output_sqrt != 0: write sqrt(g) (final distances) instead of g.
//   binding 1  storage, read    src:     array<f32>, width*height, row-major (y*width + x)
//   binding 2  storage, rw      dst:     array<f32>, width*height, row-major
//   binding 3  storage, rw      scratch: array<u32>, >= 2*width*height elements (8*w*h bytes):
//                               envelope roots v at [k*lines + line], envelope boundaries z
//                               (f32 bit patterns) at [width*height + k*lines + line].
//                               Interleaved by line so neighbouring invocations touch
//                               neighbouring words. No cap on line length.
//
// Dispatch: one invocation per line. workgroup_size 64;
//   columns pass: dispatch_workgroups(ceil(width / 64), 1, 1)
//   rows pass:    dispatch_workgroups(ceil(height / 64), 1, 1)
// Sequence: upload src0[i] = 0.0 where mask[i] == 0, 1e20 otherwise;
//   pass A: Params{w, h, 0, 0}, src = src0, dst = tmp       (squared distances over columns)
//   pass B: Params{w, h, 1, 1}, src = tmp,  dst = out       (rows, sqrt -> pixels)
// Use two parameter buffers / bind groups (one per pass) so both passes can be recorded in one
// command encoder; the scratch buffer may be shared (passes are ordered by the usage scope).
// If the mask has no zero pixel, every output is sqrt(1e20) = 1e10: check on the CPU first
// (the Rust twin returns PlanError::NoBackground).
//
// Precision: f32. Squared distances and q^2 are integers, exact below 2^24 (lines up to 4096
// and squared distances up to 16.7e6); beyond that rounding is ~1 ulp of f32, i.e. errors well
// below 1e-3 px for mosaics up to ~16k px.

struct Params {
    width: u32,
    height: u32,
    pass_kind: u32,
    output_sqrt: u32,
}

const WORKGROUP: u32 = 64u;
const PASS_COLUMNS: u32 = 0u;
const INF_SENTINEL: f32 = 1e20;
const INF_THRESHOLD: f32 = 0.5e20;
// Left boundary of the first envelope parabola: "minus infinity" without using inf, which
// WGSL constant expressions reject.
const NEG_BIG: f32 = -1e30;

@group(0) @binding(0) var<storage, read> params: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;
@group(0) @binding(3) var<storage, read_write> scratch: array<u32>;

@compute @workgroup_size(WORKGROUP, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let width = params.width;
    let height = params.height;
    let columns = params.pass_kind == PASS_COLUMNS;
    // lines = number of independent 1-D problems, n = their length.
    let lines = select(height, width, columns);
    let n = select(width, height, columns);
    let line = gid.x;
    if (line >= lines) {
        return;
    }
    // Element q of this line sits at base + q * stride in the row-major image.
    let base = select(line * width, line, columns);
    let stride = select(1u, width, columns);
    let z_base = width * height;

    // Build the lower envelope; k = number of parabolas in it.
    var k = 0u;
    for (var q = 0u; q < n; q = q + 1u) {
        let fq = src[base + q * stride];
        if (fq >= INF_THRESHOLD) {
            continue;
        }
        let qf = f32(q);
        let hq = fq + qf * qf;
        var s = NEG_BIG;
        loop {
            if (k == 0u) {
                break;
            }
            let p = scratch[(k - 1u) * lines + line];
            let pf = f32(p);
            let fp = src[base + p * stride];
            s = (hq - (fp + pf * pf)) / (2.0 * (qf - pf));
            let zk = bitcast<f32>(scratch[z_base + (k - 1u) * lines + line]);
            // z[0] = NEG_BIG, so the first parabola is never removed.
            if (s <= zk) {
                k = k - 1u;
            } else {
                break;
            }
        }
        scratch[k * lines + line] = q;
        let zq = select(s, NEG_BIG, k == 0u);
        scratch[z_base + k * lines + line] = bitcast<u32>(zq);
        k = k + 1u;
    }

    if (k == 0u) {
        let fill = select(INF_SENTINEL, sqrt(INF_SENTINEL), params.output_sqrt != 0u);
        for (var q = 0u; q < n; q = q + 1u) {
            dst[base + q * stride] = fill;
        }
        return;
    }

    // Read back the envelope: advance j while the next parabola starts at or left of q.
    var j = 0u;
    var vj = scratch[line];
    var fvj = src[base + vj * stride];
    for (var q = 0u; q < n; q = q + 1u) {
        let qf = f32(q);
        loop {
            if (j + 1u >= k) {
                break;
            }
            let znext = bitcast<f32>(scratch[z_base + (j + 1u) * lines + line]);
            if (znext > qf) {
                break;
            }
            j = j + 1u;
            vj = scratch[j * lines + line];
            fvj = src[base + vj * stride];
        }
        let d = qf - f32(vj);
        let g = d * d + fvj;
        dst[base + q * stride] = select(g, sqrt(g), params.output_sqrt != 0u);
    }
}
