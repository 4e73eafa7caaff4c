// Resolve a tile's accumulators into colour and the valid-region mask.
//
// Input planes of vec4 (see warp.wgsl): for band k < bands (Σw·R, Σw·G, Σw·B, Σw); a pixel
// is covered where the last band's Σw is positive. Output per tile pixel: (R, G, B, mask), mask 1 = some frame covered it.
// The colour is Σ_k (Σw·C)_k / (Σw)_k: the blend of each band, bands summed (one band for
// every mode but multi-band). Uncovered pixels are 0.
//
// Bindings (group 0): 0 params Params (read-only storage: see gpu::kernel::Binding::Params), 1 accumulator (read), 2 output (read_write).

struct Params {
    tile_w: u32,
    tile_h: u32,
    bands: u32,
    _pad: u32,
}

@group(0) @binding(0) var<storage, read> p: Params;
@group(0) @binding(1) var<storage, read> acc: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> out: array<vec4<f32>>;

@compute @workgroup_size(16, 16, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= p.tile_w || gid.y >= p.tile_h) {
        return;
    }
    let n = p.tile_w * p.tile_h;
    let i = gid.y * p.tile_w + gid.x;
    let covered = acc[(p.bands - 1u) * n + i].w > 0.0;
    var c = vec3<f32>(0.0);
    if (covered) {
        for (var k = 0u; k < p.bands; k++) {
            let a = acc[k * n + i];
            if (a.w > 0.0) {
                c += a.xyz / a.w;
            }
        }
    }
    out[i] = vec4<f32>(c, select(0.0, 1.0, covered));
}
