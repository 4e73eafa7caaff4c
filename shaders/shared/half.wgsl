// IEEE half ↔ f32 by bits, for the warp's frame pyramid (pyramid_rgba.wgsl writes it,
// warp.wgsl reads it). WGSL's pack2x16float / unpack2x16float need a capability wgpu withholds
// on lavapipe builds without native f16. The pyramid never holds negative, infinite or NaN
// values, nor any needing more than a subnormal, and it stays far below the half range.

// IEEE half (low 16 bits of h) → f32.
fn half_to_f32(h: u32) -> f32 {
    let e = (h >> 10u) & 0x1fu;
    let m = h & 0x3ffu;
    let normal = bitcast<f32>(((h & 0x8000u) << 16u) | ((e + 112u) << 23u) | (m << 13u));
    return select(normal, f32(m) * 5.9604645e-8, e == 0u);
}

// f32 ≥ 0 → half, rounded to nearest, ties to even (what the host's twin does).
fn f32_to_half(v: f32) -> u32 {
    let b = bitcast<u32>(max(v, 0.0));
    let e = i32((b >> 23u) & 0xffu) - 112;
    // Normal halves: exponent and the top 10 mantissa bits, rounded on the 13 dropped; a
    // carry out of the mantissa correctly bumps the exponent.
    let kept = (u32(max(e, 1)) << 10u) | ((b >> 13u) & 0x3ffu);
    let rest = b & 0x1fffu;
    let up = select(0u, 1u, rest > 0x1000u || (rest == 0x1000u && (kept & 1u) == 1u));
    let normal = kept + up;
    // Below 2^-14: a subnormal half, m = v · 2^24 rounded to nearest even.
    let sub = u32(round(v * 16777216.0));
    return select(normal, sub, e < 1);
}
