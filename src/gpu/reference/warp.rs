//! CPU twins of the warp and blend kernels (`shaders/warp.wgsl`, `shaders/blend.wgsl`):
//! per-pixel sampling, weights and accumulation in plain loops, and the multi-band resolve as
//! a straight collapse of the planes, so the shaders' specialisations and cell layout are
//! held to one readable statement of the arithmetic.

use super::pyramid::HostPyramid;
use crate::gpu::warp::{
    BlendRule, EXACT_SLACK, WF_MIN, WarpParams, band_planes, coarse_margin, weight_log2,
};

/// Per-pixel tile → frame mapping of cell (cx, cy) of `params`' plane, as warp.wgsl takes it:
/// the frame position (u, v) and ρ, the longer Jacobian column (frame pixels per tile pixel);
/// `None` behind the camera.
fn footprint(params: &WarpParams, cx: u32, cy: u32) -> Option<(f32, f32, f32)> {
    let m = &params.h_tile_to_frame;
    let (xf, yf) = params.target().tile_xy(cx, cy);
    let q: [f32; 3] = std::array::from_fn(|r| m[r][0] * xf + m[r][1] * yf + m[r][2]);
    if q[2] <= 0.0 {
        return None;
    }
    let (u, v) = (q[0] / q[2], q[1] / q[2]);
    let dx = (
        (m[0][0] - u * m[2][0]) / q[2],
        (m[1][0] - v * m[2][0]) / q[2],
    );
    let dy = (
        (m[0][1] - u * m[2][1]) / q[2],
        (m[1][1] - v * m[2][1]) / q[2],
    );
    let rho = (dx.0 * dx.0 + dx.1 * dx.1)
        .sqrt()
        .max((dy.0 * dy.0 + dy.1 * dy.1).sqrt());
    Some((u, v, rho))
}

/// Whether the call may sample its plane's level l as itself, decided here from the rule the
/// shader documents and not from the host's bound (`exact_from`, `variant_of`), so a wrong
/// level choice there makes kernel and twin differ: every cell of the call's region is
/// mapped into the frame (none behind the camera) with lod = log2 ρ ≤ l + `EXACT_SLACK`,
/// where a trilinear sample would put a weight of at most `EXACT_SLACK` on level l + 1.
/// Per cell, not on the host's 9 × 9 grid: the host's grid, taken 0.1 % larger, can only
/// say "not exact" where this says "exact", and then only for a region whose largest lod is
/// within log2(1.001) ≈ 0.0014 of the bound.
fn exact_by_rule(params: &WarpParams) -> bool {
    let plane = params.target();
    let [x0, y0, x1, y1] = params.region;
    let bound = plane.log2 as f32 + EXACT_SLACK as f32;
    (y0..y1.min(plane.h)).all(|cy| {
        (x0..x1.min(plane.w)).all(|cx| {
            footprint(params, cx, cy)
                .is_some_and(|(_, _, rho)| rho.max(1e-6).log2().max(0.0) <= bound)
        })
    })
}

fn sample_level_ref(p: &HostPyramid, l: usize, u: f32, v: f32) -> [f32; 4] {
    let e = p.table[l];
    let (w, h) = (e[1] as usize, e[2] as usize);
    let s = 1.0 / (1u32 << l) as f32;
    let xc = ((u + 0.5) * s - 0.5).clamp(0.0, (w - 1) as f32);
    let yc = ((v + 0.5) * s - 0.5).clamp(0.0, (h - 1) as f32);
    let x0 = (xc.floor() as i64).min(w as i64 - 2).max(0) as usize;
    let y0 = (yc.floor() as i64).min(h as i64 - 2).max(0) as usize;
    let x1 = (x0 + 1).min(w - 1);
    let y1 = (y0 + 1).min(h - 1);
    let fx = (xc - x0 as f32).clamp(0.0, 1.0);
    let fy = (yc - y0 as f32).clamp(0.0, 1.0);
    let t = |x: usize, y: usize| p.data[e[0] as usize + y * w + x];
    std::array::from_fn(|c| {
        let a = t(x0, y0)[c] + (t(x1, y0)[c] - t(x0, y0)[c]) * fx;
        let b = t(x0, y1)[c] + (t(x1, y1)[c] - t(x0, y1)[c]) * fx;
        a + (b - a) * fy
    })
}

fn sample_rgb_ref(p: &HostPyramid, lod: f32, u: f32, v: f32) -> [f32; 3] {
    let levels = p.table.len();
    let l = lod.clamp(0.0, (levels - 1) as f32);
    let la = l.floor() as usize;
    let lb = (la + 1).min(levels - 1);
    let t = l - la as f32;
    let a = sample_level_ref(p, la, u, v);
    if t <= 0.0 || la == lb {
        return [a[0], a[1], a[2]];
    }
    let b = sample_level_ref(p, lb, u, v);
    std::array::from_fn(|c| a[c] + (b[c] - a[c]) * t)
}

/// CPU twin of [`crate::gpu::warp::WarpKernel::record`]: adds `frame` to `acc` (the tile's cells, vec4s
/// flattened, laid out by [`band_planes`]) by `params`' rule; `reference` is a vec4 per tile
/// pixel, flattened.
pub fn warp_reference(
    frame: &HostPyramid,
    params: &WarpParams,
    reference: &[f32],
    acc: &mut [f32],
) {
    let tw = params.tile_w as usize;
    let plane = params.target();
    let (fw, fh) = (frame.width as f32, frame.height as f32);
    let [x0, y0, x1, y1] = params.region;
    let b = params
        .border
        .clamp(0.0, 0.25 * frame.width.min(frame.height) as f32);
    let exact = exact_by_rule(params);
    let margin = coarse_margin(&plane);
    let e = weight_log2(params, &plane);
    for cy in y0..y1.min(plane.h) {
        for cx in x0..x1.min(plane.w) {
            let Some((u, v, rho)) = footprint(params, cx, cy) else {
                continue;
            };
            let mg = margin * rho;
            if u < b - 0.5 - mg
                || v < b - 0.5 - mg
                || u > fw - 0.5 - b + mg
                || v > fh - 0.5 - b + mg
            {
                continue;
            }
            let lod = rho.max(1e-6).log2().max(0.0);
            let ex = (u + 0.5 - b).min(fw - 0.5 - b - u) / (0.5 * fw - b);
            let ey = (v + 0.5 - b).min(fh - 0.5 - b - v) / (0.5 * fh - b);
            let wf = (ex.clamp(0.0, 1.0) * ey.clamp(0.0, 1.0)).max(WF_MIN);
            let i = (plane.offset + cy * plane.w + cx) as usize;
            // S(max(lod, l)) as the shader takes it: level l itself where the call's variant
            // says it is exact.
            let sample_at = |l: u32| -> [f32; 3] {
                if exact {
                    let s = sample_level_ref(frame, l as usize, u, v);
                    [s[0], s[1], s[2]]
                } else {
                    sample_rgb_ref(frame, lod.max(l as f32), u, v)
                }
            };
            let add = |acc: &mut [f32], c: [f32; 3], w: f32| {
                for ch in 0..3 {
                    acc[4 * i + ch] += w * c[ch];
                }
                acc[4 * i + 3] += w;
            };
            match params.rule {
                BlendRule::MultiBand => {
                    // wf^(2^e) by squaring, as the shader does.
                    let mut w = wf;
                    for _ in 0..e {
                        w *= w;
                    }
                    add(acc, sample_at(plane.log2), w);
                }
                BlendRule::LastIn => {
                    let c = sample_at(0);
                    acc[4 * i..4 * i + 4].copy_from_slice(&[c[0], c[1], c[2], 1.0]);
                }
                BlendRule::Average => add(acc, sample_at(0), 1.0),
                BlendRule::Robust if params.has_reference => {
                    let c = sample_at(0);
                    let r = 4 * (cy as usize * tw + cx as usize);
                    let d = (0..3)
                        .map(|ch| (c[ch] - reference[r + ch]).abs())
                        .fold(0.0f32, f32::max);
                    let e = d / params.robust_scale.max(1e-6);
                    add(acc, c, wf / (1.0 + e * e));
                }
                BlendRule::Feather | BlendRule::Robust => add(acc, sample_at(0), wf),
            }
        }
    }
}

/// CPU twin of [`crate::gpu::warp::BlendKernel::record`]: a vec4 (R, G, B, mask) per pixel, flattened.
pub fn resolve_reference(acc: &[f32], tile_w: u32, tile_h: u32, bands: u32) -> Vec<f32> {
    let planes = band_planes(tile_w, tile_h, bands);
    let mut acc = acc.to_vec();
    let cell = |acc: &[f32], i: u32| -> [f32; 4] {
        let i = 4 * i as usize;
        [acc[i], acc[i + 1], acc[i + 2], acc[i + 3]]
    };
    let blend_of = |a: [f32; 4]| -> [f32; 3] {
        if a[3] > 0.0 {
            [a[0] / a[3], a[1] / a[3], a[2] / a[3]]
        } else {
            [0.0; 3]
        }
    };
    // Renormalised bilinear expansion of a collapsed plane at its cell coordinates (gx, gy).
    let expand = |acc: &[f32], offset: u32, w: u32, gx: f32, gy: f32| -> [f32; 3] {
        let (ax, ay) = (gx.floor(), gy.floor());
        let (fx, fy) = (gx - ax, gy - ay);
        let r0 = offset + ay as u32 * w + ax as u32;
        let r1 = r0 + w;
        let mut t = [0.0f32; 4];
        for (i, wt) in [
            (r0, (1.0 - fx) * (1.0 - fy)),
            (r0 + 1, fx * (1.0 - fy)),
            (r1, (1.0 - fx) * fy),
            (r1 + 1, fx * fy),
        ] {
            let a = cell(acc, i);
            if a[3] > 0.0 {
                for ch in 0..3 {
                    t[ch] += wt * a[ch] / a[3];
                }
                t[3] += wt;
            }
        }
        blend_of(t)
    };
    for l in (1..bands as usize).rev() {
        let (g, h) = (planes[2 * l], planes[2 * l - 1]);
        let coarser = planes.get(2 * l + 2).copied();
        for b in 0..g.h {
            for a in 0..g.w {
                let i = g.offset + b * g.w + a;
                let gv = cell(&acc, i);
                let hv = cell(&acc, h.offset + b * g.w + a);
                let (gb, hb) = (blend_of(gv), blend_of(hv));
                let mut c: [f32; 3] = std::array::from_fn(|ch| gb[ch] - hb[ch]);
                if let Some(r) = coarser {
                    let e = expand(
                        &acc,
                        r.offset,
                        r.w,
                        a as f32 * 0.5 + 0.25,
                        b as f32 * 0.5 + 0.25,
                    );
                    for ch in 0..3 {
                        c[ch] += e[ch];
                    }
                }
                let o = 4 * i as usize;
                let v = if gv[3] > 0.0 {
                    [c[0], c[1], c[2], 1.0]
                } else {
                    [0.0; 4]
                };
                acc[o..o + 4].copy_from_slice(&v);
            }
        }
    }
    let n = (tile_w * tile_h) as usize;
    let mut out = vec![0.0f32; 4 * n];
    for y in 0..tile_h {
        for x in 0..tile_w {
            let i = y * tile_w + x;
            let a0 = cell(&acc, i);
            if a0[3] <= 0.0 {
                continue;
            }
            let mut c = blend_of(a0);
            if let Some(g1) = planes.get(2) {
                let e = expand(
                    &acc,
                    g1.offset,
                    g1.w,
                    (x as f32 + 0.5) * 0.5 + 0.5,
                    (y as f32 + 0.5) * 0.5 + 0.5,
                );
                for ch in 0..3 {
                    c[ch] += e[ch];
                }
            }
            let o = 4 * i as usize;
            out[o..o + 3].copy_from_slice(&c);
            out[o + 3] = 1.0;
        }
    }
    out
}
