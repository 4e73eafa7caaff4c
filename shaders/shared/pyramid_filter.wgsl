// One Gaussian pyramid step, shared by the grey pyramid (pyramid.wgsl, Texel = f32) and the
// colour one (pyramid_rgba.wgsl, Texel = vec3<f32>).
//
// Output pixel (x, y) is the separable [1 3 3 1]/8 filter over source pixels 2x-1 .. 2x+2
// (and the same in y), so its centre lies at source coordinate 2x + 0.5. The includer
// defines `alias Texel`, `fn src_at(x: i32, y: i32) -> Texel` (edges replicated) and
// `fn put(x: u32, y: u32, acc: Texel)` (stores acc / 64 where (x, y) is inside the level).

// Binomial taps 1, 3, 3, 1 (normalised by 8 per axis).
fn tap(i: i32) -> f32 {
    return select(3.0, 1.0, i == 0 || i == 3);
}

// One filter row over four pixels, summed in the order of the one-pixel kernel this
// replaced (so the levels are bit for bit what it made).
fn row_sum(t0: Texel, t1: Texel, t2: Texel, t3: Texel) -> Texel {
    var row = Texel(0.0);
    row += tap(0) * t0;
    row += tap(1) * t1;
    row += tap(2) * t2;
    row += tap(3) * t3;
    return row;
}

// The 2 × 2 block of outputs with top-left (ox, oy): their 4 × 4 footprints overlap in a
// 6 × 6 patch, 36 loads for four outputs instead of 64 (lavapipe is bound by storage loads,
// and for the colour pyramid by the half decoding).
fn filter_block(ox: u32, oy: u32) {
    let x0 = i32(ox) * 2 - 1;
    let y0 = i32(oy) * 2 - 1;
    var a00 = Texel(0.0);
    var a10 = Texel(0.0);
    var a01 = Texel(0.0);
    var a11 = Texel(0.0);
    for (var r = 0; r < 6; r++) {
        let y = y0 + r;
        let t0 = src_at(x0, y);
        let t1 = src_at(x0 + 1, y);
        let t2 = src_at(x0 + 2, y);
        let t3 = src_at(x0 + 3, y);
        let t4 = src_at(x0 + 4, y);
        let t5 = src_at(x0 + 5, y);
        let left = row_sum(t0, t1, t2, t3);
        let right = row_sum(t2, t3, t4, t5);
        if (r < 4) {
            a00 += tap(r) * left;
            a10 += tap(r) * right;
        }
        if (r >= 2) {
            a01 += tap(r - 2) * left;
            a11 += tap(r - 2) * right;
        }
    }
    put(ox, oy, a00);
    put(ox + 1u, oy, a10);
    put(ox, oy + 1u, a01);
    put(ox + 1u, oy + 1u, a11);
}
