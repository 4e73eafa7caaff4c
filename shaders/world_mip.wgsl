// World mip pyramid: level l+1 is the 2×2 box average (an area filter) of level l, so a
// level-(l+1) texel centre sits at x_l = 2 x_{l+1} + 0.5. Texels are packed RGBA8 (u32).
// Level 0 lives in `base`, levels ≥ 1 in `mips`, each level at its texel offset. Odd sizes:
// the output is floor(w/2) × floor(h/2), the last row/column of odd sources is dropped.
//
// Bindings (group 0): 0 params MipParams (read-only storage: see gpu::kernel::Binding::Params), 1 base (read), 2 mips (read_write).

struct MipParams {
    src_w: u32,
    src_h: u32,
    dst_w: u32,
    dst_h: u32,
    src_offset: u32,
    dst_offset: u32,
    // 1 when the source level is level 0 (in `base`), 0 when it is in `mips`.
    src_in_base: u32,
    _pad: u32,
}

@group(0) @binding(0) var<storage, read> m: MipParams;
@group(0) @binding(1) var<storage, read> base: array<u32>;
@group(0) @binding(2) var<storage, read_write> mips: array<u32>;

fn src_at(x: u32, y: u32) -> vec4<f32> {
    let i = m.src_offset + y * m.src_w + x;
    if (m.src_in_base == 1u) {
        return unpack4x8unorm(base[i]);
    }
    return unpack4x8unorm(mips[i]);
}

@compute @workgroup_size(16, 16, 1)
fn downsample(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= m.dst_w || gid.y >= m.dst_h) {
        return;
    }
    let x = 2u * gid.x;
    let y = 2u * gid.y;
    let s = src_at(x, y) + src_at(x + 1u, y) + src_at(x, y + 1u) + src_at(x + 1u, y + 1u);
    mips[m.dst_offset + gid.y * m.dst_w + gid.x] = pack4x8unorm(s * 0.25);
}
