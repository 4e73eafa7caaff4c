// Warp one frame into one canvas tile and accumulate it by the blend rule.
//
// Every invocation owns one tile pixel (x, y) of the region [x0, x1) × [y0, y1), so no two
// invocations write the same accumulator and no atomics are needed; frames are dispatched
// one after another, which makes "last in" the last frame drawn.
//
// Sampling. `h` maps tile pixels to frame pixels (x_f ~ H x_t, pixel centres at integers).
// The frame arrives as its Gaussian pyramid (level l: x_full = (x_l + 0.5)·2^l − 0.5), one
// texel = two words of IEEE half floats (R | G << 16, B), level l at texel offset levels[l].x.
// Lavapipe is bound by storage loads, each word a load per lane: half floats take a
// bilinear tap from 16 words (f32 RGBA) to 8, at 11 significant bits (0.12 grey level at 1.0,
// far inside the 1 grey level the twins are held to). Where the frame is minified the level of detail
// is lod = log2(ρ), ρ the longer of the two columns of the Jacobian of H (how many frame
// pixels one tile pixel spans): trilinear sampling between the two nearest levels is the area
// filter. Bilinear inside a level, edges clamped.
//
// Weights. Frame pixels within `border` of an edge are left out (decoded video often has a
// black or white first/last line). The feather weight is the product of the normalised
// distances to the (cropped) edges, wf = min(u+½−b, w−½−b−u)/(w/2−b) · (the same in v) ∈
// (0, 1], floored at WF_MIN so edge pixels still count.
//
// Accumulator cells of vec4 (Σw·R, Σw·G, Σw·B, Σw), one plane per band (gpu::warp::
// band_planes): plane 0 is the tile at full resolution, a plane of level l ≥ 1 a grid of
// spacing 2^l tile pixels with a cell of halo on every side, so a dispatch covers cells, not
// pixels. No coverage plane: plane 0's Σw is > 0 exactly where a frame was drawn (its weight
// is at least WF_MIN^16, a normal f32), which is what the resolve tests.
// Modes:
//   0 last-in:   band 0 = (R, G, B, 1), overwritten.
//   1 average:   band 0 += (R, G, B, 1).
//   2 feather:   band 0 += wf·(R, G, B, 1).
//   3 robust:    band 0 += wf·ρ(r)·(R, G, B, 1), ρ(r) = 1/(1 + (r/s)²) (Cauchy), r the largest
//                channel difference to `reference` (the previous pass's result), s = scale;
//                without a reference (first pass) it is feather.
//   4 multiband: one dispatch per plane: plane G_k adds S(k) (S(l) the sample at level
//                max(l, lod)) on the grid of level k, plane H_k adds S(k+1) on the grid of
//                level k+1, both with band k's weight wf^p_k; the resolve sums the expanded
//                G planes and subtracts the H planes, so band k is S(k) − S(k+1) (see
//                gpu::warp::BandPlane: where one frame covers a pixel the sum telescopes back
//                to its level 0). The coarsest band feathers smoothly (p = 1), finer bands
//                ever more sharply (p doubles per band, at most 16), so fine detail switches
//                frames over a few pixels and low frequencies over the whole overlap (Burt &
//                Adelson's rule). One sample per cell and the levels shrinking by 4 make the
//                bands cost about 5/3 of one full-resolution pass, not one pass each.
//
// Bindings (group 0): 0 params Params (read-only storage: see gpu::kernel::Binding::Params) (with the level table: texel offset, width, height),
// 1 frame pyramid (vec2<u32> texels of half floats), 2 reference (vec4 per tile pixel; robust passes),
// 3 accumulator.

struct Params {
    // Tile pixels → frame pixels, rows of H (w component unused).
    h0: vec4<f32>,
    h1: vec4<f32>,
    h2: vec4<f32>,
    // Cells of the band's plane to process: x0, y0, x1, y1 (end exclusive).
    region: vec4<u32>,
    frame_w: u32,
    frame_h: u32,
    levels: u32,
    robust_scale: f32,
    // Frame pixels this close to an edge are not used (video borders are often black).
    border: f32,
    // The plane this dispatch adds to (gpu::warp::BandPlane): Gaussian level `level`, cell
    // (a, b) samples tile pixel ((a − halo + ½)·2^level − ½, (b − halo + ½)·2^level − ½) and
    // is cell plane_offset + b·plane_w + a of the accumulator.
    level: u32,
    halo: u32,
    plane_offset: u32,
    plane_w: u32,
    // Tile pixels per ρ a cell may lie past the frame's edge and still take its edge-clamped
    // colour: 0 at level 0, 3 cells for a coarser plane, so that every cell the resolve's
    // bilinear collapse reaches from a covered pixel is covered too (gpu::warp::
    // COARSE_MARGIN_CELLS).
    margin: f32,
    // Multi-band: the plane's band weight is wf^(2^weight_log2).
    weight_log2: u32,
    // Spelled out so the host struct has it too: level_table is 16-byte aligned.
    _pad: u32,
    // Level l: texel offset, width, height, 0.
    level_table: array<vec4<u32>, 8>,
}

// The blend rule and whether a robust reference exists are pipeline constants, not
// parameters: lavapipe executes every side of a branch under a lane mask, so a rule read from
// the parameter block would cost all the rules' sampling (see gpu::ComputeKernel::
// specialized; last-in and feather ran 2-3x faster specialised). The plane's offset and width
// place the cell, and the host turns the band into weight_log2, so neither the tile's size
// nor the band count is a parameter either.
override MODE: u32 = 0u;
override HAS_REFERENCE: bool = false;
// Whether S(max(lod, level)) may be sampled as the level itself: the host checked
// lod ≤ level over the dispatch's pixels (a frame drawn at or above its own resolution has
// lod 0 everywhere), so the trilinear blend there has weight 0 on the next level. Lavapipe
// would compute that next level anyway (both sides of a branch run), so the check halves the
// sampling where frames are not minified. The result is the same as without it.
override EXACT: bool = false;

const WF_MIN: f32 = 0.02;
const MODE_LAST: u32 = 0u;
const MODE_AVERAGE: u32 = 1u;
const MODE_FEATHER: u32 = 2u;
const MODE_ROBUST: u32 = 3u;
const MODE_MULTIBAND: u32 = 4u;

@group(0) @binding(0) var<storage, read> p: Params;
@group(0) @binding(1) var<storage, read> pyr: array<vec2<u32>>;
@group(0) @binding(2) var<storage, read> reference: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> acc: array<vec4<f32>>;

fn to_frame(x: f32, y: f32) -> vec3<f32> {
    let q = vec3<f32>(x, y, 1.0);
    return vec3<f32>(dot(p.h0.xyz, q), dot(p.h1.xyz, q), dot(p.h2.xyz, q));
}

// #include "shared/half.wgsl"

fn texel(i: u32) -> vec3<f32> {
    let t = pyr[i];
    return vec3<f32>(half_to_f32(t.x & 0xffffu), half_to_f32(t.x >> 16u), half_to_f32(t.y & 0xffffu));
}

// Bilinear sample of level l at full-resolution frame coordinates (u, v).
fn sample_level(l: u32, u: f32, v: f32) -> vec3<f32> {
    let e = p.level_table[l];
    let w = e.y;
    let h = e.z;
    let s = 1.0 / f32(1u << l);
    let xc = clamp((u + 0.5) * s - 0.5, 0.0, f32(w - 1u));
    let yc = clamp((v + 0.5) * s - 0.5, 0.0, f32(h - 1u));
    let x0 = u32(max(min(i32(floor(xc)), i32(w) - 2), 0));
    let y0 = u32(max(min(i32(floor(yc)), i32(h) - 2), 0));
    let x1 = min(x0 + 1u, w - 1u);
    let y1 = min(y0 + 1u, h - 1u);
    let fx = clamp(xc - f32(x0), 0.0, 1.0);
    let fy = clamp(yc - f32(y0), 0.0, 1.0);
    let r0 = e.x + y0 * w;
    let r1 = e.x + y1 * w;
    let a = mix(texel(r0 + x0), texel(r0 + x1), fx);
    let b = mix(texel(r1 + x0), texel(r1 + x1), fx);
    return mix(a, b, fy);
}

// RGB at level of detail `lod` (fractional): trilinear between the two nearest levels.
fn sample_rgb(lod: f32, u: f32, v: f32) -> vec3<f32> {
    let l = clamp(lod, 0.0, f32(p.levels - 1u));
    let la = u32(floor(l));
    let lb = min(la + 1u, p.levels - 1u);
    let t = l - f32(la);
    let a = sample_level(la, u, v);
    if (t <= 0.0 || la == lb) {
        return a;
    }
    return mix(a, sample_level(lb, u, v), t);
}

// S(max(lod, l)): level l itself where the host found it exact (EXACT), else trilinear.
fn sample_at(l: u32, lod: f32, u: f32, v: f32) -> vec3<f32> {
    if (EXACT) {
        return sample_level(l, u, v);
    }
    return sample_rgb(max(lod, f32(l)), u, v);
}

@compute @workgroup_size(16, 16, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let a = p.region.x + gid.x;
    let b = p.region.y + gid.y;
    if (a >= p.region.z || b >= p.region.w) {
        return;
    }
    let scale = f32(1u << p.level);
    let halo = f32(p.halo);
    let q = to_frame((f32(a) - halo + 0.5) * scale - 0.5, (f32(b) - halo + 0.5) * scale - 0.5);
    if (q.z <= 0.0) {
        return;
    }
    let u = q.x / q.z;
    let v = q.y / q.z;
    // Jacobian columns by the exact projective derivative at this pixel.
    let dx = (vec2<f32>(p.h0.x, p.h1.x) - vec2<f32>(u, v) * p.h2.x) / q.z;
    let dy = (vec2<f32>(p.h0.y, p.h1.y) - vec2<f32>(u, v) * p.h2.y) / q.z;
    let rho = max(length(dx), length(dy));
    let fw = f32(p.frame_w);
    let fh = f32(p.frame_h);
    let bd = p.border;
    let mg = p.margin * rho;
    if (u < bd - 0.5 - mg || v < bd - 0.5 - mg || u > fw - 0.5 - bd + mg || v > fh - 0.5 - bd + mg) {
        return;
    }
    let lod = max(log2(max(rho, 1e-6)), 0.0);
    let ex = min(u + 0.5 - bd, fw - 0.5 - bd - u) / (0.5 * fw - bd);
    let ey = min(v + 0.5 - bd, fh - 0.5 - bd - v) / (0.5 * fh - bd);
    let wf = max(clamp(ex, 0.0, 1.0) * clamp(ey, 0.0, 1.0), WF_MIN);

    let i = p.plane_offset + b * p.plane_w + a;

    if (MODE == MODE_MULTIBAND) {
        // One plane per dispatch, on its own grid: S(level), weighted by the plane's band.
        let c = sample_at(p.level, lod, u, v);
        let w1 = wf;
        let w2 = w1 * w1;
        let w4 = w2 * w2;
        let w8 = w4 * w4;
        let w16 = w8 * w8;
        let w = power_weight(p.weight_log2, w1, w2, w4, w8, w16);
        acc[i] += vec4<f32>(w * c, w);
    } else {
        // Single-band rules: band 0, whose plane is the tile, so i is also the tile pixel.
        single_band(i, lod, u, v, wf);
    }
}

// wf^(2^e) from the precomputed squares, without a branch or an indexed array.
fn power_weight(e: u32, w1: f32, w2: f32, w4: f32, w8: f32, w16: f32) -> f32 {
    var w = w1;
    w = select(w, w2, e == 1u);
    w = select(w, w4, e == 2u);
    w = select(w, w8, e == 3u);
    w = select(w, w16, e == 4u);
    return w;
}

// Every rule but multi-band: one sample, one accumulator.
fn single_band(i: u32, lod: f32, u: f32, v: f32, wf: f32) {
    let c = sample_at(0u, lod, u, v);
    if (MODE == MODE_LAST) {
        acc[i] = vec4<f32>(c, 1.0);
    } else if (MODE == MODE_AVERAGE) {
        acc[i] += vec4<f32>(c, 1.0);
    } else if (MODE == MODE_ROBUST && HAS_REFERENCE) {
        let d = abs(c - reference[i].xyz);
        let e = max(d.x, max(d.y, d.z)) / p.robust_scale;
        let w = wf / (1.0 + e * e);
        acc[i] += vec4<f32>(w * c, w);
    } else {
        acc[i] += vec4<f32>(wf * c, wf);
    }
}
