// Resolve a tile's accumulators into colour and the valid-region mask.
//
// Input cells of vec4 (Σw·R, Σw·G, Σw·B, Σw) in planes (see warp.wgsl and
// gpu::warp::BandPlane): plane 0 (G_0) is the tile itself; multi-band adds, for levels
// l = 1..=K, G_l (level l, band l's weights) and H_{l−1} (level l, band l−1's weights), each
// a grid of spacing 2^l with one cell of halo. A pixel is covered where G_0's Σw is positive.
// Output per tile pixel: (R, G, B, mask), mask 1 = some frame covered it; uncovered pixels
// are 0.
//
// Single band: the colour is G_0's (Σw·C)/(Σw).
// Multi-band: the mosaic is G_0 − E(H_0) + E(G_1) − E(H_1) + … + E(G_K), E the expansion to
// full resolution. `collapse` runs once per level from K down to 1 and folds it Burt &
// Adelson's way: R_l = G_l − H_{l−1} + E(R_{l+1}) on level l's grid (blends normalised, E
// bilinear from the next coarser grid), written over G_l's cells as (R, G, B, 1) where a frame
// reached the cell and 0 elsewhere; `main` then adds E(R_1) to G_0. G_l and H_{l−1} share
// their cells and coverage, so where one frame covers a pixel every difference is 0 and the
// pixel is that frame's level 0 exactly. Expansions leave out cells no frame reached and
// renormalise the others' weights (the warp's margin makes a covered pixel's cells covered;
// the renormalisation keeps a missing one from darkening it).
//
// Bindings (group 0): 0 params (read-only storage: see gpu::kernel::Binding::Params),
// 1 accumulator (`main`: read; `collapse`: read_write, coarse planes overwritten), 2 output
// (`main` only; layout by PLANAR).

// Whether the tile has multi-band planes (collapsed into G_1) to add.
override COLLAPSED: bool = false;
// Output layout: false, a vec4 (R, G, B, mask) per pixel (the robust blend's reference);
// true, four planes R, G, B, mask of tile_w × tile_h floats each, so the host copies the
// mosaic's planar rows as they are.
override PLANAR: bool = false;

struct Params {
    tile_w: u32,
    tile_h: u32,
    // Plane G_1 (holding R_1 after the collapse): offset (cells), width.
    g1_offset: u32,
    g1_w: u32,
}

struct CollapseParams {
    // G_l: offset, width, height; H_{l−1}: offset.
    g_offset: u32,
    g_w: u32,
    g_h: u32,
    h_offset: u32,
    // R_{l+1} (over G_{l+1}): offset, width; has_coarser = 0 at the coarsest level.
    r_offset: u32,
    r_w: u32,
    has_coarser: u32,
    _pad: u32,
}

@group(0) @binding(0) var<storage, read> p: Params;
@group(0) @binding(1) var<storage, read> acc: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

// Weighted blend of one cell: (w·C/Σw, w) where a frame reached it, (0, 0) otherwise.
fn tap(a: vec4<f32>, w: f32) -> vec4<f32> {
    return select(vec4<f32>(0.0), vec4<f32>(w * a.xyz / a.w, w), a.w > 0.0);
}

fn blend_of(a: vec4<f32>) -> vec3<f32> {
    return select(vec3<f32>(0.0), a.xyz / a.w, a.w > 0.0);
}

// The four cells around cell coordinates g of a plane (offset, width): the first cell's index
// and g's fraction past it.
struct Around {
    first: u32,
    f: vec2<f32>,
}

fn around(g: vec2<f32>, offset: u32, w: u32) -> Around {
    let a = floor(g);
    return Around(offset + u32(a.y) * w + u32(a.x), g - a);
}

// Renormalised bilinear blend of the four cells c00, c10 (next column), c01 (next row), c11
// at fraction f: the colour, 0 when no frame reached any of them.
fn expand4(c00: vec4<f32>, c10: vec4<f32>, c01: vec4<f32>, c11: vec4<f32>, f: vec2<f32>) -> vec3<f32> {
    let t = tap(c00, (1.0 - f.x) * (1.0 - f.y)) + tap(c10, f.x * (1.0 - f.y))
        + tap(c01, (1.0 - f.x) * f.y) + tap(c11, f.x * f.y);
    return select(vec3<f32>(0.0), t.xyz / t.w, t.w > 0.0);
}

@compute @workgroup_size(16, 16, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= p.tile_w || gid.y >= p.tile_h) {
        return;
    }
    let i = gid.y * p.tile_w + gid.x;
    let a0 = acc[i];
    let covered = a0.w > 0.0;
    var c = blend_of(a0);
    if (COLLAPSED) {
        // R_1's cell coordinates (halo 1) of the pixel centre.
        let n = around((vec2<f32>(gid.xy) + 0.5) * 0.5 + 0.5, p.g1_offset, p.g1_w);
        let r = n.first + p.g1_w;
        c += expand4(acc[n.first], acc[n.first + 1u], acc[r], acc[r + 1u], n.f);
    }
    let v = vec4<f32>(select(vec3<f32>(0.0), c, covered), select(0.0, 1.0, covered));
    if (PLANAR) {
        let n = p.tile_w * p.tile_h;
        out[i] = v.x;
        out[n + i] = v.y;
        out[2u * n + i] = v.z;
        out[3u * n + i] = v.w;
    } else {
        out[4u * i] = v.x;
        out[4u * i + 1u] = v.y;
        out[4u * i + 2u] = v.z;
        out[4u * i + 3u] = v.w;
    }
}

@group(0) @binding(0) var<storage, read> cp: CollapseParams;
@group(0) @binding(1) var<storage, read_write> planes: array<vec4<f32>>;

@compute @workgroup_size(16, 16, 1)
fn collapse(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= cp.g_w || gid.y >= cp.g_h) {
        return;
    }
    let i = cp.g_offset + gid.y * cp.g_w + gid.x;
    let g = planes[i];
    let h = planes[cp.h_offset + gid.y * cp.g_w + gid.x];
    var c = blend_of(g) - blend_of(h);
    if (cp.has_coarser != 0u) {
        // Cell (a, b) of level l (halo 1) sits at (a/2 + ¼, b/2 + ¼) of level l+1's cells.
        let n = around(vec2<f32>(gid.xy) * 0.5 + 0.25, cp.r_offset, cp.r_w);
        let r = n.first + cp.r_w;
        c += expand4(planes[n.first], planes[n.first + 1u], planes[r], planes[r + 1u], n.f);
    }
    planes[i] = select(vec4<f32>(0.0), vec4<f32>(c, 1.0), g.w > 0.0);
}
