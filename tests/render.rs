//! Mosaic rendering and `build` (issue 4): the warp and blend kernels against their CPU twins,
//! tiling that leaves no trace, a simulated survey mosaicked back into its known world (with
//! and without lighting to correct), the real sequences (held to `build`'s quality figure,
//! with a misplaced control that must fail it), and bad input through the CLI.

use std::path::{Path, PathBuf};

use mosaicnav::geometry::{
    Correspondence, Homography, MotionModel, fit_model, image_corners, similarity, transfer,
};
use mosaicnav::gpu::encoder;
use mosaicnav::gpu::reference::pyramid::host_pyramid;
use mosaicnav::gpu::reference::warp::{resolve_reference, warp_reference};
use mosaicnav::gpu::warp::{
    BlendKernel, BlendRule, ResolveLayout, WarpKernel, WarpParams, accumulator_cells,
};
use mosaicnav::mosaic::MosaicConfig;
use mosaicnav::mosaic::build::{BuildOptions, BuildSummary, build};
use mosaicnav::mosaic::map::{Map, from_rows};
use mosaicnav::mosaic::render::quality::overlap_quality;
use mosaicnav::mosaic::render::{
    BlendMode, Canvas, IlluminationConfig, RenderConfig, RenderFrame, Renderer,
};
use mosaicnav::progress::Quiet;
use mosaicnav::raster::{GreyImage, PlanarRgb, load_grey, load_rgb};
use mosaicnav::sim::{
    Effects, Flight, Intrinsics, Mount, Pattern, SurveyOptions, SurveySpec, VehicleParams,
    WorldSource, WorldSpec, run_survey,
};

use crate::common::{data, gpu, mosaicnav_output as mosaicnav, texture};

fn scratch(name: &str) -> PathBuf {
    crate::common::scratch(&format!("render-{name}"))
}

fn rgb_texture(w: usize, h: usize, seed: u64) -> Vec<f32> {
    (0..3).flat_map(|c| texture(w, h, seed * 3 + c)).collect()
}

fn to_f32(h: &Homography) -> [[f32; 3]; 3] {
    std::array::from_fn(|r| std::array::from_fn(|c| h[(r, c)] as f32))
}

#[test]
fn warp_and_blend_kernels_match_their_cpu_twins() {
    let Some(ctx) = gpu() else { return };
    let (fw, fh) = (48u32, 36u32);
    let (tw, th) = (64u32, 56u32);
    let frames = [rgb_texture(48, 36, 1), rgb_texture(48, 36, 2)];
    // Tile → frame: one frame rotated and slightly magnified, one minified 2.6× (the area
    // filter's trilinear path) and projective. The twin decides per call from the pixels'
    // own footprints whether a plane's level may be sampled as itself, not from the host's
    // `exact_from`: a host that let the kernel skip the trilinear blend where lod is 1.3–1.5
    // (levels 0 and 1 here) would differ from it by tens of grey levels.
    let hs = [
        similarity(0.8, 0.3, 10.0, -6.0),
        Homography::new(2.6, 0.1, -40.0, -0.2, 2.4, -30.0, 0.002, 0.001, 1.0),
    ];
    let warp = WarpKernel::new(ctx).expect("warp kernel");
    let blend = BlendKernel::new(ctx).expect("blend kernel");
    let n = (tw * th) as usize;
    for rule in [
        BlendRule::LastIn,
        BlendRule::Average,
        BlendRule::Feather,
        BlendRule::Robust,
        BlendRule::MultiBand,
    ] {
        let bands = if rule == BlendRule::MultiBand { 4 } else { 1 };
        let cells = accumulator_cells(tw, th, bands) as usize;
        // The robust rule reads a reference: the twin's feather blend of the same frames.
        let reference: Vec<f32> = (0..4 * n)
            .map(|i| ((i * 7919) % 255) as f32 / 255.0)
            .collect();
        // One call per accumulator plane: plane 0 over the region, each coarser plane over
        // the cells near it (as mosaic::render draws a frame).
        let region = [2, 1, tw - 3, th];
        let calls = |h: &Homography| -> Vec<WarpParams> {
            let base = WarpParams {
                h_tile_to_frame: to_f32(h),
                region,
                tile_w: tw,
                tile_h: th,
                rule,
                bands,
                plane: 0,
                robust_scale: 0.1,
                has_reference: rule == BlendRule::Robust,
                border: 1.5,
            };
            let tile_box = region.map(f64::from);
            (0..base.planes())
                .map(|j| base.for_plane(j, tile_box))
                .collect()
        };
        let mut acc_cpu = vec![0.0f32; 4 * cells];
        for (f, h) in frames.iter().zip(&hs) {
            let pyr = host_pyramid(f, fw, fh, 8);
            for c in calls(h) {
                warp_reference(&pyr, &c, &reference, &mut acc_cpu);
            }
        }
        let cpu = resolve_reference(&acc_cpu, tw, th, bands);

        let acc = ctx
            .storage_buffer_init("test acc", &vec![0.0f32; 4 * cells])
            .expect("acc");
        let ref_buf = ctx
            .storage_buffer_init("test ref", &reference)
            .expect("ref");
        let out = ctx.storage_buffer("test out", 16 * n as u64).expect("out");
        let mut enc = encoder(ctx, "test warp");
        let mut keep = Vec::new();
        for (f, h) in frames.iter().zip(&hs) {
            let pyr = warp
                .upload_frame(ctx, &mut enc, f, fw, fh, 8)
                .expect("upload");
            for c in calls(h) {
                warp.record(ctx, &mut enc, &pyr, &c, &ref_buf, &acc)
                    .expect("warp");
            }
            keep.push(pyr);
        }
        blend
            .record(
                ctx,
                &mut enc,
                &acc,
                &out,
                tw,
                th,
                bands,
                ResolveLayout::Interleaved,
            )
            .expect("blend");
        let gpu_out: Vec<f32> = ctx
            .submit_and_read("test warp", enc, &[&out])
            .expect("readback")
            .remove(0);
        let mut worst = (0.0f32, 0usize);
        let mut covered = 0;
        for i in 0..4 * n {
            let d = (gpu_out[i] - cpu[i]).abs();
            if d > worst.0 {
                worst = (d, i);
            }
            if i % 4 == 3 && cpu[i] > 0.5 {
                covered += 1;
            }
        }
        let (x, y) = ((worst.1 / 4) % tw as usize, worst.1 / 4 / tw as usize);
        eprintln!(
            "{rule:?}: {covered} covered pixels, worst GPU−CPU difference {:.2e} grey levels at ({x}, {y})",
            worst.0 * 255.0
        );
        assert!(covered > n / 3, "{rule:?}: only {covered} pixels covered");
        // The same f32 formulas: only evaluation order and the GPU's fused multiply-adds
        // differ, a few ulps of each of the 16 bicubic taps and the blend weights. Measured on
        // lavapipe: 7.6e-5 grey levels (3e-7 of full scale); 1e-3 grey levels (4e-6, about 30
        // ulps at 1.0) leaves room for GPUs whose division and exp are the 2.5-ulp WGSL
        // allows, and still fails a wrong tap, weight or rounding (each is ≥ 1e-2 levels).
        assert!(
            worst.0 * 255.0 <= 1e-3,
            "{rule:?}: GPU and CPU twin differ by {:.3} grey levels at ({x}, {y})",
            worst.0 * 255.0
        );
    }
}

/// Frames of `w × h` cut from one texture by known similarities (steps of 0.4 frame
/// widths, a slight turn), as an in-memory sequence.
pub fn synthetic_sequence(k: usize, w: usize, h: usize) -> (Vec<PlanarRgb>, Vec<Homography>) {
    synthetic_sequence_step(k, w, h, 0.4)
}

fn synthetic_sequence_step(
    k: usize,
    w: usize,
    h: usize,
    step: f64,
) -> (Vec<PlanarRgb>, Vec<Homography>) {
    let (ww, wh) = (w * 25 / 8, h * 10 / 3);
    let world = rgb_texture(ww, wh, 5);
    let step = step * w as f64;
    let mut frames = Vec::new();
    let mut hs = Vec::new();
    for i in 0..k {
        // Frame → world (= canvas here).
        let (fx, fy) = (w as f64 / 64.0, h as f64 / 48.0);
        let hf = similarity(
            1.0,
            0.05 * i as f64,
            20.0 * fx + step * i as f64,
            30.0 * fy + 0.36 * step * i as f64,
        );
        let mut data = vec![0.0f32; 3 * w * h];
        for y in 0..h {
            for x in 0..w {
                let p = transfer(&hf, &nalgebra::Point2::new(x as f64, y as f64)).expect("p");
                let (xi, yi) = (p.x.round() as usize, p.y.round() as usize);
                for c in 0..3 {
                    data[c * w * h + y * w + x] = world[c * ww * wh + yi * ww + xi];
                }
            }
        }
        frames.push(PlanarRgb {
            width: w,
            height: h,
            data,
        });
        hs.push(hf);
    }
    (frames, hs)
}

#[test]
fn a_tiled_canvas_renders_exactly_as_one_tile() {
    let Some(ctx) = gpu() else { return };
    let (w, h) = (64, 48);
    let (frames, hs) = synthetic_sequence(5, w, h);
    // The frames span about x 20..190, y 30..115. Multi-band frames also fill the halo cells
    // of tiles within `WarpParams::halo_reach` (74 px for 5 bands), so the canvas reaches
    // well past that: its far tiles must stay unallocated.
    let canvas = Canvas {
        width: 320,
        height: 200,
        h_mosaic_to_canvas: Homography::identity(),
    };
    let draw: Vec<RenderFrame> = hs
        .iter()
        .enumerate()
        .map(|(index, h)| RenderFrame {
            index,
            h_frame_to_canvas: *h,
        })
        .collect();
    let renderer = Renderer::new(ctx).expect("renderer");
    for blend in [BlendMode::MultiBand, BlendMode::Robust] {
        let mut results = Vec::new();
        for tile_size in [2048, 32] {
            let cfg = RenderConfig {
                blend,
                tile_size,
                ..RenderConfig::default()
            };
            let mut load = |k: usize| Ok(frames[k].clone());
            let r = renderer
                .render(ctx, &canvas, &draw, w, h, &mut load, None, &cfg, &Quiet)
                .expect("render");
            results.push(r);
        }
        let (one, tiled) = (&results[0], &results[1]);
        assert_eq!(one.tiles_total, 1);
        assert!(tiled.tiles_total > 20 && tiled.tiles_used < tiled.tiles_total);
        let worst = one
            .mosaic
            .data
            .iter()
            .zip(&tiled.mosaic.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        // Same arithmetic per pixel; only the f32 rounding of the tile-shifted homography
        // differs (≪ 1e-3 grey levels).
        assert!(worst < 1e-4, "{blend:?}: tiled differs by {worst}");
        assert_eq!(one.mask, tiled.mask, "{blend:?}: masks differ");
        let covered = one.mask.data.iter().filter(|&&v| v > 0.5).count();
        assert!(covered > 5 * w * h / 2, "{covered} covered pixels");
    }
}

#[test]
fn the_robust_blend_rejects_a_fish_that_one_frame_saw() {
    let Some(ctx) = gpu() else { return };
    // Five frames 0.08 frame widths apart: the middle is seen by all five.
    let (w, h) = (64, 48);
    let (clean, hs) = synthetic_sequence_step(5, w, h, 0.08);
    let mut frames = clean.clone();
    // A bright "fish" in the middle frame only, 10 × 10 px at its centre.
    let (fx0, fy0) = (27, 19);
    for c in 0..3 {
        for y in fy0..fy0 + 10 {
            for x in fx0..fx0 + 10 {
                frames[2].data[c * w * h + y * w + x] = 1.0;
            }
        }
    }
    let canvas = Canvas {
        width: 150,
        height: 110,
        h_mosaic_to_canvas: Homography::identity(),
    };
    let draw: Vec<RenderFrame> = hs
        .iter()
        .enumerate()
        .map(|(index, h)| RenderFrame {
            index,
            h_frame_to_canvas: *h,
        })
        .collect();
    let renderer = Renderer::new(ctx).expect("renderer");
    let render = |blend: BlendMode, src: &[PlanarRgb]| {
        let cfg = RenderConfig {
            blend,
            ..RenderConfig::default()
        };
        let mut load = |k: usize| Ok(src[k].clone());
        renderer
            .render(ctx, &canvas, &draw, w, h, &mut load, None, &cfg, &Quiet)
            .expect("render")
    };
    let truth = render(BlendMode::Average, &clean);
    // Mean absolute difference to the fish-free mosaic over the fish's footprint.
    let fish_error = |r: &mosaicnav::mosaic::render::Rendered| {
        let (cw, ch) = (canvas.width as usize, canvas.height as usize);
        let mut sum = 0.0;
        let mut n = 0;
        for y in fy0..fy0 + 10 {
            for x in fx0..fx0 + 10 {
                let p = transfer(&hs[2], &nalgebra::Point2::new(x as f64, y as f64)).expect("p");
                let i = p.y.round() as usize * cw + p.x.round() as usize;
                for c in 0..3 {
                    sum += f64::from(
                        (r.mosaic.data[c * cw * ch + i] - truth.mosaic.data[c * cw * ch + i]).abs(),
                    );
                    n += 1;
                }
            }
        }
        255.0 * sum / f64::from(n)
    };
    let average = fish_error(&render(BlendMode::Average, &frames));
    let robust = fish_error(&render(BlendMode::Robust, &frames));
    eprintln!(
        "fish seen by 1 of 5 frames: average leaves {average:.1} grey levels, robust {robust:.2}"
    );
    // The average keeps a fifth of the fish (tens of grey levels); the reweighted mean must
    // take it out to within 3 grey levels of the fish-free mosaic.
    assert!(
        average > 15.0,
        "the fish barely shows in the average ({average:.1})"
    );
    assert!(
        robust <= 3.0,
        "robust blend leaves {robust:.2} grey levels of the fish"
    );
}

/// A simulated survey into `dir`: a small lawnmower of `frames` 320×240 frames.
fn survey(ctx: &mosaicnav::gpu::GpuContext, dir: &Path, effects: Effects, frames: usize) {
    let opts = SurveyOptions {
        world: WorldSource::Procedural(WorldSpec {
            seed: 11,
            width: 1024,
            height: 1024,
            metres_per_pixel: 0.005,
        }),
        spec: SurveySpec {
            pattern: Pattern::Lawnmower,
            flight: Flight::Kinematic,
            altitude: 1.5,
            forward_overlap: 0.7,
            side_overlap: 0.3,
            max_frames: Some(frames),
            ..SurveySpec::default()
        },
        intrinsics: Intrinsics::with_size(320, 240).expect("intrinsics"),
        mount: Mount::default(),
        effects,
        vehicle: VehicleParams::default(),
        noise_seed: 1,
        out: dir.to_path_buf(),
        force: true,
    };
    run_survey(ctx, &opts, |_, _| {}).expect("survey");
}

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).expect("json")).expect("parses")
}

fn json_matrix(v: &serde_json::Value) -> Homography {
    let rows: [[f64; 3]; 3] = serde_json::from_value(v.clone()).expect("3×3");
    from_rows(&rows)
}

/// The global transform mosaic → world: least squares (similarity) over every placed frame's
/// corners, taken through the map's `h_frame_to_mosaic` and the survey's truth.
fn mosaic_to_world(map: &Map, truth_frames: &[serde_json::Value]) -> Homography {
    let (fw, fh) = (map.file.frame_width as f64, map.file.frame_height as f64);
    let mut corr = Vec::new();
    for (mf, tf) in map.file.frames.iter().zip(truth_frames) {
        let Some(h) = mf.h_frame_to_mosaic.as_ref().map(from_rows) else {
            continue;
        };
        let t = json_matrix(&tf["h_frame_to_world"]);
        for c in image_corners(fw, fh) {
            corr.push(Correspondence::new(
                transfer(&h, &c).expect("mosaic"),
                transfer(&t, &c).expect("world"),
            ));
        }
    }
    fit_model(MotionModel::Similarity, &corr).expect("global fit")
}

/// Channel `c` of the world picture at world pixel (x, y), bilinear; `None` outside it.
fn world_sample(world: &PlanarRgb, c: usize, x: f64, y: f64) -> Option<f64> {
    let (ww, wh) = (world.width, world.height);
    if !(x >= 0.0 && y >= 0.0 && x <= (ww - 1) as f64 && y <= (wh - 1) as f64) {
        return None;
    }
    let (x0, y0) = ((x as usize).min(ww - 2), (y as usize).min(wh - 2));
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let t = |xx: usize, yy: usize| f64::from(world.data[c * ww * wh + yy * ww + xx]);
    let a = t(x0, y0) * (1.0 - fx) + t(x0 + 1, y0) * fx;
    let b = t(x0, y0 + 1) * (1.0 - fx) + t(x0 + 1, y0 + 1) * fx;
    Some(a * (1.0 - fy) + b * fy)
}

/// Builds the survey in `dir` into `dir/map` and compares it with the world: returns the
/// mean absolute error (grey levels, all channels) over covered pixels at least `margin`
/// frame pixels from every frame edge, after the best-fitting similarity mosaic → world
/// and (when `fit_gain`) the best per-channel gain.
fn build_and_compare(
    ctx: &mosaicnav::gpu::GpuContext,
    dir: &Path,
    blend: BlendMode,
    illumination: bool,
    fit_gain: bool,
) -> (f64, usize, BuildSummary) {
    let truth = read_json(&dir.join("truth.json"));
    let frames = truth["frames"].as_array().expect("frames");
    let inputs: Vec<PathBuf> = frames
        .iter()
        .map(|f| dir.join(f["path"].as_str().expect("path")))
        .collect();
    let out = dir.join(format!("map-{}-{illumination}", blend.name()));
    let opts = BuildOptions {
        inputs,
        out: out.clone(),
        force: true,
        mosaic: MosaicConfig::default(),
        calib: None,
        altitude_m: None,
        render: RenderConfig {
            blend,
            ..RenderConfig::default()
        },
        illumination: illumination.then(IlluminationConfig::default),
        frame_memory: Default::default(),
        geotiff: None,
        tiles: None,
        raster: Default::default(),
    };
    let summary = build(ctx, &opts, &Quiet).expect("build");
    let map = Map::load(&out).expect("map loads");
    let world = load_rgb(&dir.join("world.png")).expect("world");
    let (fw, fh) = (map.file.frame_width as f64, map.file.frame_height as f64);
    let g = mosaic_to_world(&map, frames);
    let to_frame: Vec<Homography> = map
        .file
        .frames
        .iter()
        .filter_map(|mf| mf.h_frame_to_mosaic.as_ref().map(from_rows))
        .map(|h| h.try_inverse().expect("invertible"))
        .collect();
    let margin = 6.0;
    let (mw, mh) = (map.mosaic().unwrap().width, map.mosaic().unwrap().height);
    let bilinear = |c: usize, x: f64, y: f64| world_sample(&world, c, x, y);
    let mut pairs: Vec<([f64; 3], [f64; 3])> = Vec::new();
    for y in 0..mh {
        for x in 0..mw {
            if map.mask().unwrap().data[y * mw + x] < 0.5 {
                continue;
            }
            let p = nalgebra::Point2::new(x as f64, y as f64);
            // Away from seams: no frame edge within `margin` frame pixels.
            let near_edge = to_frame.iter().any(|hi| {
                let q = transfer(hi, &p).expect("frame");
                let d = (q.x + 0.5)
                    .min(fw - 0.5 - q.x)
                    .min(q.y + 0.5)
                    .min(fh - 0.5 - q.y);
                d.abs() < margin
            });
            if near_edge {
                continue;
            }
            let wp = transfer(&g, &p).expect("world");
            let Some(ref_rgb) = (0..3)
                .map(|c| bilinear(c, wp.x, wp.y))
                .collect::<Option<Vec<f64>>>()
            else {
                continue;
            };
            let m: [f64; 3] = std::array::from_fn(|c| {
                f64::from(map.mosaic().unwrap().data[c * mw * mh + y * mw + x])
            });
            pairs.push((m, [ref_rgb[0], ref_rgb[1], ref_rgb[2]]));
        }
    }
    let gains: [f64; 3] = std::array::from_fn(|c| {
        if !fit_gain {
            return 1.0;
        }
        let (num, den) = pairs.iter().fold((0.0, 0.0), |(a, b), (m, r)| {
            (a + m[c] * r[c], b + r[c] * r[c])
        });
        num / den
    });
    let mae = pairs
        .iter()
        .map(|(m, r)| (0..3).map(|c| (m[c] - gains[c] * r[c]).abs()).sum::<f64>() / 3.0)
        .sum::<f64>()
        / pairs.len().max(1) as f64
        * 255.0;
    (mae, pairs.len(), summary)
}

#[test]
fn a_simulated_survey_is_mosaicked_back_into_its_world() {
    let Some(ctx) = gpu() else { return };
    let dir = scratch("survey-flat");
    survey(ctx, &dir, Effects::none(), 14);
    for blend in [BlendMode::MultiBand, BlendMode::Feather] {
        let (mae, n, s) = build_and_compare(ctx, &dir, blend, true, false);
        eprintln!(
            "{}: {}×{} mosaic, {} frames, {n} pixels compared, MAE {mae:.2} grey levels; stages {:?}",
            blend.name(),
            s.width,
            s.height,
            s.frames_used,
            s.stages
                .iter()
                .map(|st| (st.stage.as_str(), (st.seconds * 1000.0).round() / 1000.0))
                .collect::<Vec<_>>()
        );
        assert_eq!(s.frames_used, 14, "{:?}", s.dropped);
        assert!(n > 50_000, "only {n} pixels away from seams");
        // The bound: ≤ 3 grey levels mean absolute error away from seams. What is
        // left is resampling (the survey's and ours) and sub-pixel geometry error.
        assert!(mae <= 3.0, "{}: MAE {mae:.2} grey levels > 3", blend.name());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_lamp_and_vignetting_fall_off_is_corrected() {
    let Some(ctx) = gpu() else { return };
    let dir = scratch("survey-lit");
    // Lamp cone and vignetting, clear water (no attenuation, no haze: the fall-off is then
    // purely multiplicative, the model the correction assumes), no noise.
    let lit = Effects {
        attenuation: [0.0; 3],
        haze: [0.0; 3],
        vignetting: 0.3,
        ..Effects::none()
    };
    let lit = Effects {
        optics: true,
        ..lit
    };
    survey(ctx, &dir, lit, 14);
    let (raw, _, _) = build_and_compare(ctx, &dir, BlendMode::MultiBand, false, true);
    let (corrected, _, s) = build_and_compare(ctx, &dir, BlendMode::MultiBand, true, true);
    let ill = s.illumination.expect("illumination report");
    eprintln!(
        "lit survey: MAE against the world (after a gain per channel) {raw:.2} grey levels \
         uncorrected, {corrected:.2} corrected; fall-off {:.3}..{:.3}, gains {:.3}..{:.3}, {} samples",
        ill.falloff_min, ill.falloff_max, ill.gain_min, ill.gain_max, ill.samples
    );
    // A lamp cone plus 30 % vignetting darkens the corners to well under 60 % of the
    // centre: the estimate must see a strong fall-off...
    assert!(
        ill.falloff_max / ill.falloff_min > 1.6,
        "fall-off range {:.3}..{:.3} too flat",
        ill.falloff_min,
        ill.falloff_max
    );
    // ...and removing it must bring the mosaic back to the reflectance as closely as an unlit
    // survey comes (≤ 3 grey levels, the bound; the fall-off here is exactly
    // multiplicative and fixed in the frame, so nothing but resampling should remain), at
    // least 5× closer than without the correction.
    assert!(
        corrected * 5.0 <= raw,
        "correction {raw:.2} → {corrected:.2}: not 5× better"
    );
    assert!(corrected <= 3.0, "corrected MAE {corrected:.2} > 3");
    let _ = std::fs::remove_dir_all(&dir);
}

/// What a real set's built mosaic must hold, by `build`'s quality figure (see
/// `mosaic::render::quality`), with the reason for each number at the call.
struct RealSetBounds {
    /// The overlaps' median absolute difference as drawn, grey levels.
    median_abs_diff: f32,
    /// The overlaps' gradient disagreement (0: edges coincide, 1: unrelated).
    ghosting: f32,
}

/// Saturated (burnt white) or crushed (black) share of the covered mosaic a real set may
/// have: the frames themselves hold well under it (sparus none, skerki6's darkest corners a
/// fraction of a percent), and the margin for the blend's and 8-bit rounding's moves.
const CLIPPED_AT_MOST: f64 = 0.01;
/// A wrong placement for the quality figure's control: every other frame moved this far in
/// the mosaic, mosaic pixels (a registration error a user would see as a doubled edge).
const MISPLACED_PX: f64 = 2.0;

fn real_set_builds(set: &str, bounds: RealSetBounds) {
    let (Some(ctx), Some(dir)) = (gpu(), data(set)) else {
        return;
    };
    let out = scratch(&format!("real-{set}"));
    let opts = BuildOptions {
        inputs: vec![dir],
        out: out.clone(),
        force: false,
        mosaic: MosaicConfig::default(),
        calib: None,
        altitude_m: None,
        render: RenderConfig::default(),
        illumination: Some(IlluminationConfig::default()),
        frame_memory: Default::default(),
        geotiff: None,
        tiles: None,
        raster: Default::default(),
    };
    let s = build(ctx, &opts, &Quiet).expect("build");
    eprintln!(
        "{set}: {}×{} px, {} of {} frames drawn ({} duplicates), coverage {:.1} %, illumination {:?}, stages {:?}",
        s.width,
        s.height,
        s.frames_used,
        s.frames,
        s.duplicates,
        100.0 * s.coverage,
        s.illumination,
        s.stages
            .iter()
            .map(|st| (st.stage.as_str(), (st.seconds * 1000.0).round() / 1000.0))
            .collect::<Vec<_>>()
    );
    assert_eq!(
        s.components, 1,
        "{set} splits into {} components",
        s.components
    );
    assert!(s.dropped.is_empty(), "{set}: dropped {:?}", s.dropped);
    assert_eq!(s.frames_used + s.duplicates, s.frames);
    let map = Map::load(&out).expect("map loads");
    // The mask is exactly the union of the footprints: every frame's centre is covered, and
    // the covered fraction is the summary's.
    let (fw, fh) = (map.file.frame_width as f64, map.file.frame_height as f64);
    for (k, f) in map.file.frames.iter().enumerate() {
        let h = from_rows(f.h_frame_to_mosaic.as_ref().expect("placed"));
        let c = transfer(
            &h,
            &nalgebra::Point2::new((fw - 1.0) / 2.0, (fh - 1.0) / 2.0),
        )
        .expect("centre");
        assert!(
            map.covered(c.x, c.y),
            "{set}: frame {k}'s centre is not covered"
        );
    }
    // A sequence along a path leaves the bounding box partly empty, but most of it is data.
    assert!(
        s.coverage > 0.5 && s.coverage < 1.0,
        "{set}: coverage {:.3}",
        s.coverage
    );

    // The quality figure, and that it can fail: the same overlaps scored from the map's own
    // homographies (uncorrected), then with every other frame misplaced by MISPLACED_PX.
    let q = &s.quality;
    let grey: Vec<GreyImage> = map
        .file
        .frames
        .iter()
        .map(|f| load_grey(Path::new(&f.path)).expect("frame"))
        .collect();
    let hs: Vec<Option<Homography>> = map
        .file
        .frames
        .iter()
        .map(|f| f.h_frame_to_mosaic.as_ref().map(from_rows))
        .collect();
    let misplaced_hs: Vec<Option<Homography>> = hs
        .iter()
        .enumerate()
        .map(|(k, h)| h.map(|h| similarity(1.0, 0.0, MISPLACED_PX * (k % 2) as f64, 0.0) * h))
        .collect();
    let pairs: Vec<(usize, usize)> = q.pairs.iter().map(|p| (p.i, p.j)).collect();
    let border = f64::from(RenderConfig::default().border_px);
    let placed = overlap_quality(&grey, &hs, &pairs, None, border).expect("quality");
    let misplaced = overlap_quality(&grey, &misplaced_hs, &pairs, None, border).expect("quality");
    eprintln!(
        "{set}: quality as built: median |Δ| {:.2} grey levels, ghosting {:.3}, overlap clipped \
         {:.2} %, saturated {:.2} %, crushed {:.2} % over {} pairs; uncorrected {:.2} / {:.3}, \
         every other frame {MISPLACED_PX} px off {:.2} / {:.3}",
        q.median_abs_diff,
        q.ghosting,
        100.0 * q.overlap_clipped,
        100.0 * q.saturated_fraction,
        100.0 * q.crushed_fraction,
        q.pairs.len(),
        placed.median_abs_diff,
        placed.ghosting,
        misplaced.median_abs_diff,
        misplaced.ghosting,
    );
    // Every overlap the geometry found is scored: the figure is not of a lucky few.
    assert_eq!(
        placed.pairs_scored,
        pairs.len(),
        "{set}: scored pairs changed"
    );
    assert!(
        pairs.len() + 1 >= s.frames_used,
        "{set}: {} pairs",
        pairs.len()
    );
    assert!(
        misplaced.ghosting > bounds.ghosting,
        "{set}: frames {MISPLACED_PX} px off still pass the ghosting bound ({:.3} ≤ {:.3}): it proves nothing",
        misplaced.ghosting,
        bounds.ghosting
    );
    assert!(
        q.ghosting <= bounds.ghosting,
        "{set}: ghosting {:.3} > {:.3}",
        q.ghosting,
        bounds.ghosting
    );
    assert!(
        q.median_abs_diff <= bounds.median_abs_diff,
        "{set}: overlaps differ by {:.2} grey levels (median) > {:.2}",
        q.median_abs_diff,
        bounds.median_abs_diff
    );
    assert!(
        q.saturated_fraction <= CLIPPED_AT_MOST && q.crushed_fraction <= CLIPPED_AT_MOST,
        "{set}: {:.2} % saturated, {:.2} % crushed",
        100.0 * q.saturated_fraction,
        100.0 * q.crushed_fraction
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn sparus_builds_into_one_map() {
    real_set_builds(
        "sparus",
        // Measured: 2.55 grey levels and ghosting 0.487 as built; uncorrected 3.95 / 0.471,
        // every other frame 2 px off 4.30 / 0.695. Both bounds fail the misplaced mosaic, and
        // the difference bound the uncorrected one too (the correction's gain is held).
        RealSetBounds {
            median_abs_diff: 3.0,
            ghosting: 0.55,
        },
    );
}

#[test]
fn skerki6_builds_into_one_map() {
    real_set_builds(
        "skerki6",
        // Measured: 5.81 grey levels and ghosting 0.832 as built; uncorrected 11.37 / 0.809,
        // every other frame 2 px off 11.54 / 0.870. Low texture under a lamp leaves little
        // gradient agreement even aligned, so the ghosting bound sits between aligned and
        // misplaced (the control asserts the misplaced side); the difference bound holds the
        // illumination correction's halving, with 1.2 grey levels of room.
        RealSetBounds {
            median_abs_diff: 7.0,
            ghosting: 0.85,
        },
    );
}

#[test]
fn build_cli_refuses_bad_input_and_loses_nothing() {
    let Some(ctx) = gpu() else { return };
    let dir = scratch("cli");
    std::fs::create_dir_all(&dir).expect("dir");
    // Four frames of a small sequence, and a black one (unregistrable) in the middle.
    let (fw, fh) = (160, 120);
    let (frames, _) = synthetic_sequence(4, fw, fh);
    let mut paths = Vec::new();
    for (k, f) in frames.iter().enumerate() {
        let p = dir.join(format!("f{k}.png"));
        f.save_png(&p).expect("save");
        paths.push(p);
    }
    let black = dir.join("f1b.png");
    PlanarRgb {
        width: fw,
        height: fh,
        data: vec![0.0; 3 * fw * fh],
    }
    .save_png(&black)
    .expect("save");
    let _ = ctx;
    let s = |p: &Path| p.to_str().expect("utf-8").to_string();
    let mut seq: Vec<String> = paths.iter().map(|p| s(p)).collect();
    seq.insert(2, s(&black));
    let out = dir.join("map");
    let mut args: Vec<&str> = vec!["build"];
    args.extend(seq.iter().map(String::as_str));
    let o = s(&out);
    args.extend(["--out", &o, "--json"]);
    let (ok, stdout, stderr) = mosaicnav(&args);
    assert!(ok, "build failed: {stderr}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("JSON summary");
    // The black frame is reported by index and name, with the reason; the rest is drawn.
    assert!(
        stderr.contains("dropped frame 2") && stderr.contains("f1b.png"),
        "{stderr}"
    );
    assert_eq!(v["dropped"][0]["index"], 2, "{v}");
    assert_eq!(v["frames_used"], 4, "{v}");
    assert!(v["stages"].as_array().is_some_and(|a| a.len() >= 5), "{v}");
    let map_json = std::fs::read_to_string(out.join("map.json")).expect("map.json");

    // An existing map is refused without --force, and kept as it was.
    let (ok, _, stderr) = mosaicnav(&args);
    assert!(!ok && stderr.contains("--force"), "{stderr}");
    assert_eq!(
        std::fs::read_to_string(out.join("map.json")).expect("kept"),
        map_json
    );

    // An output folder that cannot be created (its parent is a file): refused before work.
    let file = dir.join("a-file");
    std::fs::write(&file, "x").expect("write");
    let bad_out = s(&file.join("map"));
    let (ok, _, stderr) = mosaicnav(&["build", &seq[0], &seq[1], "--out", &bad_out]);
    assert!(!ok && stderr.contains("cannot be used"), "{stderr}");

    // A parent folder nobody may write in, root included (CI runs as root, so a chmod-ed
    // folder would prove nothing there): /proc refuses new entries to every user.
    let (ok, _, stderr) = mosaicnav(&["build", &seq[0], &seq[1], "--out", "/proc/mosaicnav-map"]);
    assert!(!ok && stderr.contains("cannot write"), "{stderr}");
    assert!(!Path::new("/proc/mosaicnav-map").exists());

    // Other bad input, each named clearly, none leaving a map or a staging folder behind.
    let text = dir.join("text.png");
    std::fs::write(&text, "not an image").expect("write");
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).expect("dir");
    let small = dir.join("small.png");
    PlanarRgb {
        width: 32,
        height: 48,
        data: vec![0.5; 3 * 32 * 48],
    }
    .save_png(&small)
    .expect("save");
    let new_out = s(&dir.join("new-map"));
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec![s(&dir.join("missing.png"))], "no such file"),
        (vec![s(&text)], "cannot decode"),
        (vec![s(&empty)], "no image files"),
        (vec![seq[0].clone(), s(&small)], "same size"),
        (
            vec![
                seq[0].clone(),
                seq[1].clone(),
                "--blend".into(),
                "median-ish".into(),
            ],
            "blend",
        ),
        (
            vec![seq[0].clone(), "--model".into(), "translation".into()],
            "translation",
        ),
        (
            vec![seq[0].clone(), "--altitude".into(), "-2".into()],
            "altitude",
        ),
        (
            vec![seq[0].clone(), "--calib".into(), s(&text)],
            "calibration",
        ),
    ];
    for (extra, expect) in cases {
        let mut a: Vec<&str> = vec!["build", "--out", &new_out];
        a.extend(extra.iter().map(String::as_str));
        let (ok, _, stderr) = mosaicnav(&a);
        assert!(!ok, "{extra:?} was accepted");
        assert!(
            stderr.to_lowercase().contains(expect),
            "{extra:?}: expected {expect:?} in: {stderr}"
        );
        assert!(!dir.join("new-map").exists(), "{extra:?} left a map");
    }
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .expect("dir")
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "staging left behind: {leftovers:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn tiles_are_freed_after_their_last_frame_so_device_memory_follows_the_strip_not_its_length() {
    let Some(ctx) = gpu() else { return };
    let (w, h) = (64usize, 48usize);
    let texture = rgb_texture(w, h, 9);
    let frame = PlanarRgb {
        width: w,
        height: h,
        data: texture,
    };
    let renderer = Renderer::new(ctx).expect("renderer");
    // A strip flown left to right, half a frame per step, over canvases cut into 32 px tiles:
    // a tile is finished once the strip has moved on past it (and past the halo that
    // multi-band frames reach).
    let strip = |k: usize, blend: BlendMode, tile_size: u32| {
        let canvas = Canvas {
            width: ((k - 1) * w / 2 + w + 8) as u32,
            height: (h + 8) as u32,
            h_mosaic_to_canvas: Homography::identity(),
        };
        let draw: Vec<RenderFrame> = (0..k)
            .map(|index| RenderFrame {
                index,
                h_frame_to_canvas: similarity(1.0, 0.0, 4.0 + (index * w / 2) as f64, 4.0),
            })
            .collect();
        let cfg = RenderConfig {
            blend,
            tile_size,
            ..RenderConfig::default()
        };
        let mut load = |_: usize| Ok(frame.clone());
        renderer
            .render(ctx, &canvas, &draw, w, h, &mut load, None, &cfg, &Quiet)
            .expect("render")
    };
    for blend in [BlendMode::Feather, BlendMode::MultiBand] {
        let (short, long) = (strip(8, blend, 32), strip(32, blend, 32));
        let bands = long.bands;
        let per_tile = accumulator_cells(32, 32, bands) * 16;
        eprintln!(
            "{blend:?}: peak device bytes {} for 8 frames, {} for 32 ({} tiles used, {per_tile} bytes each)",
            short.device_bytes, long.device_bytes, long.tiles_used
        );
        // Held at once: the tiles around the frame being drawn, the same for any length.
        assert!(
            long.device_bytes <= short.device_bytes,
            "{blend:?}: the peak grows with the strip's length"
        );
        assert!(
            long.device_bytes * 3 < long.tiles_used as u64 * per_tile,
            "{blend:?}: {} bytes at the peak for {} tiles of {per_tile}: tiles are not freed",
            long.device_bytes,
            long.tiles_used
        );
        // Freeing tiles early changes nothing drawn: the same as one tile holding it all.
        let one = strip(32, blend, 2048);
        assert_eq!(one.tiles_total, 1);
        let worst = one
            .mosaic
            .data
            .iter()
            .zip(&long.mosaic.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        // As `a_tiled_canvas_renders_exactly_as_one_tile`: only the f32 rounding of the
        // tile-shifted homography differs (≪ 1e-3 grey levels).
        assert!(worst < 1e-4, "{blend:?}: tiled differs by {worst}");
        assert_eq!(one.mask, long.mask, "{blend:?}: masks differ");
    }
}

#[test]
fn a_canvas_bigger_than_the_tile_budget_is_drawn_in_batches_with_the_same_pixels() {
    let Some(ctx) = gpu() else { return };
    let (w, h) = (64usize, 48usize);
    let frames: Vec<PlanarRgb> = (0..3)
        .map(|seed| PlanarRgb {
            width: w,
            height: h,
            data: rgb_texture(w, h, 20 + seed),
        })
        .collect();
    let renderer = Renderer::new(ctx).expect("renderer");
    // A lawnmower of three lanes of six frames, the lanes a third of a frame apart (the
    // middle one flown back), over 32 px tiles: a lane's tiles are still reached by the
    // next lane, so unbatched the whole canvas is live at the end of each lane.
    let mut draw = Vec::new();
    for lane in 0..3usize {
        for step in 0..6usize {
            let along = if lane == 1 { 5 - step } else { step };
            draw.push(RenderFrame {
                index: draw.len(),
                h_frame_to_canvas: similarity(
                    1.0,
                    0.02 * lane as f64,
                    6.0 + (along * w / 2) as f64,
                    6.0 + (lane * h * 2 / 3) as f64,
                ),
            });
        }
    }
    let canvas = Canvas {
        width: (5 * w / 2 + w + 16) as u32,
        height: (2 * h * 2 / 3 + h + 16) as u32,
        h_mosaic_to_canvas: Homography::identity(),
    };
    for blend in [BlendMode::MultiBand, BlendMode::Robust] {
        let run = |tile_memory: u64| {
            let cfg = RenderConfig {
                blend,
                tile_size: 32,
                tile_memory,
                ..RenderConfig::default()
            };
            let mut loads = 0usize;
            let mut load = |k: usize| {
                loads += 1;
                Ok(frames[k % 3].clone())
            };
            let out = renderer
                .render(ctx, &canvas, &draw, w, h, &mut load, None, &cfg, &Quiet)
                .expect("render");
            (out, loads)
        };
        let (whole, whole_loads) = run(u64::MAX);
        let per_tile = accumulator_cells(32, 32, whole.bands) * 16
            + if whole.passes > 1 { 32 * 32 * 16 } else { 0 };
        // Room for three of the canvas's 32 tiles.
        let budget = 3 * per_tile;
        let (batched, batched_loads) = run(budget);
        eprintln!(
            "{blend:?}: {} tiles used; unbatched peak {} bytes, 1 batch, {whole_loads} loads; \
             budget {budget}: peak {} bytes, {} batches, {batched_loads} loads",
            whole.tiles_used, whole.device_bytes, batched.device_bytes, batched.batches
        );
        assert_eq!(whole.batches, 1);
        assert_eq!(
            whole_loads,
            draw.len() * whole.passes,
            "{blend:?}: one load a frame and pass"
        );
        assert!(
            whole.device_bytes > budget,
            "{blend:?}: the case must need more than the budget unbatched ({} bytes)",
            whole.device_bytes
        );
        assert!(
            batched.device_bytes <= budget,
            "{blend:?}: {} bytes held against a budget of {budget}",
            batched.device_bytes
        );
        assert!(batched.batches > 1);
        assert_eq!(
            batched.frame_loads, batched_loads,
            "{blend:?}: loads reported as made"
        );
        assert!(
            batched_loads > whole_loads,
            "{blend:?}: batches read their frames again"
        );
        assert_eq!(batched.tiles_used, whole.tiles_used);
        // Each tile sees the same frames in the same order with the same homography: the
        // same floats, not merely close ones.
        assert_eq!(
            batched.mosaic.data, whole.mosaic.data,
            "{blend:?}: pixels differ"
        );
        assert_eq!(batched.mask, whole.mask, "{blend:?}: masks differ");
    }
}

#[test]
fn a_build_that_keeps_no_frame_in_memory_writes_the_same_map() {
    let (Some(ctx), Some(dir)) = (gpu(), data("sparus")) else {
        return;
    };
    let mut frames: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("sparus")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .collect();
    frames.sort();
    frames.truncate(8);
    assert_eq!(frames.len(), 8, "sparus has at least 8 frames");
    let run = |name: &str, frame_memory| {
        let out = scratch(name);
        let opts = BuildOptions {
            inputs: frames.clone(),
            out: out.clone(),
            force: false,
            mosaic: MosaicConfig::default(),
            calib: None,
            altitude_m: None,
            render: RenderConfig::default(),
            illumination: Some(IlluminationConfig::default()),
            frame_memory,
            geotiff: None,
            tiles: None,
            raster: Default::default(),
        };
        let s = build(ctx, &opts, &Quiet).expect("build");
        (s, out)
    };
    let (kept, kept_out) = run("memory-all-kept", Default::default());
    // Nothing kept: every grey frame is read again through a two-frame cache each time a
    // stage needs it, and every colour frame again for the render.
    let streamed_memory = mosaicnav::mosaic::build::FrameMemory {
        keep_grey_bytes: 0,
        recent_grey_bytes: 0,
        keep_colour_bytes: 0,
    };
    let (streamed, streamed_out) = run("memory-none-kept", streamed_memory);
    assert_eq!(kept.frames_used, 8, "all 8 frames placed");
    for file in ["mosaic.png", "mask.png", "map.json"] {
        let a = std::fs::read(kept_out.join(file)).expect("kept output");
        let b = std::fs::read(streamed_out.join(file)).expect("streamed output");
        assert!(a == b, "{file} differs when the frames are read again");
    }
    let figures =
        |s: &BuildSummary| serde_json::json!([s.quality, s.illumination, s.coverage, s.components]);
    assert_eq!(figures(&kept), figures(&streamed));
    let _ = std::fs::remove_dir_all(&kept_out);
    let _ = std::fs::remove_dir_all(&streamed_out);
}

/// One straight lane flown with the camera panned 90°, so the strip runs along the frames'
/// (and the mosaic's) x axis: 18 frames of 320 × 240 over a 2816 × 640 world make a map about
/// 2 360 px wide, past the renderer's largest tile (2048 px, the side whose multi-band
/// accumulators fit a 128 MiB binding), with the seam between the two tiles at x = 2048.
fn wide_strip_survey(ctx: &mosaicnav::gpu::GpuContext, dir: &Path) {
    let opts = SurveyOptions {
        world: WorldSource::Procedural(WorldSpec {
            seed: 11,
            width: 2816,
            height: 640,
            metres_per_pixel: 0.005,
        }),
        spec: SurveySpec {
            pattern: Pattern::Lawnmower,
            flight: Flight::Kinematic,
            altitude: 1.5,
            forward_overlap: 0.5,
            side_overlap: 0.3,
            ..SurveySpec::default()
        },
        intrinsics: Intrinsics::with_size(320, 240).expect("intrinsics"),
        mount: Mount {
            pan: std::f64::consts::FRAC_PI_2,
            ..Mount::default()
        },
        effects: Effects::none(),
        vehicle: VehicleParams::default(),
        noise_seed: 1,
        out: dir.to_path_buf(),
        force: true,
    };
    run_survey(ctx, &opts, |_, _| {}).expect("survey");
}

#[test]
fn a_map_wider_than_one_tile_meets_the_world_across_the_tile_seam() {
    let Some(ctx) = gpu() else { return };
    let dir = scratch("wide-strip");
    wide_strip_survey(ctx, &dir);
    let truth = read_json(&dir.join("truth.json"));
    let frames = truth["frames"].as_array().expect("frames");
    let out = dir.join("map");
    let opts = BuildOptions {
        inputs: frames
            .iter()
            .map(|f| dir.join(f["path"].as_str().expect("path")))
            .collect(),
        out: out.clone(),
        force: false,
        mosaic: MosaicConfig::default(),
        calib: None,
        altitude_m: None,
        render: RenderConfig::default(),
        illumination: Some(IlluminationConfig::default()),
        frame_memory: Default::default(),
        geotiff: None,
        tiles: None,
        raster: Default::default(),
    };
    let s = build(ctx, &opts, &Quiet).expect("build");
    assert_eq!(s.frames_used, frames.len(), "{:?}", s.dropped);
    const SEAM: usize = 2048;
    assert_eq!(s.tile_size, SEAM as u32, "the default tile side");
    assert!(
        s.width as usize > SEAM + 256 && s.tiles_used >= 2,
        "{}×{} px in {} tiles: the map does not reach past one tile",
        s.width,
        s.height,
        s.tiles_used
    );
    // The independent reference: the world picture the frames were rendered from, through
    // the truth (mosaic → world by the least-squares similarity over the frames' corners).
    let map = Map::load(&out).expect("map loads");
    let world = load_rgb(&dir.join("world.png")).expect("world");
    let g = mosaic_to_world(&map, frames);
    let (mw, mh) = (map.mosaic().unwrap().width, map.mosaic().unwrap().height);
    let covered = |x: usize, y: usize| map.mask().unwrap().data[y * mw + x] > 0.5;
    // Mean absolute difference to the world (grey levels, all channels) over the covered
    // pixels of columns x0..x1, and how many were compared.
    let mae = |x0: usize, x1: usize| -> (f64, usize) {
        let (mut sum, mut n) = (0.0, 0usize);
        for y in 0..mh {
            for x in x0..x1 {
                if !covered(x, y) {
                    continue;
                }
                let wp = transfer(&g, &nalgebra::Point2::new(x as f64, y as f64)).expect("world");
                let Some(r) = (0..3)
                    .map(|c| world_sample(&world, c, wp.x, wp.y))
                    .collect::<Option<Vec<f64>>>()
                else {
                    continue;
                };
                let m = |c: usize| f64::from(map.mosaic().unwrap().data[c * mw * mh + y * mw + x]);
                sum += (0..3).map(|c| (m(c) - r[c]).abs()).sum::<f64>() / 3.0 * 255.0;
                n += 1;
            }
        }
        (sum / n.max(1) as f64, n)
    };
    let regions = [
        ("tile 0 away from the seam", 256, SEAM - 128),
        ("the 32 columns left of the seam", SEAM - 32, SEAM),
        ("the seam's two columns", SEAM - 1, SEAM + 1),
        ("the 32 columns right of the seam", SEAM, SEAM + 32),
        ("tile 1", SEAM, mw - 32),
    ];
    for (name, x0, x1) in regions {
        let (e, n) = mae(x0, x1);
        eprintln!(
            "{name} (x {x0}..{x1}): MAE {e:.3} grey levels against the world over {n} pixels"
        );
        // Every region is compared over nearly all of its rows (the strip is 240 px high,
        // its frames' edges a few pixels ragged).
        assert!(
            n >= (x1 - x0) * 200,
            "{name}: only {n} covered pixels compared"
        );
        // Measured 0.3–0.6 grey levels everywhere (resampling, twice, and sub-pixel
        // geometry). A tile drawn one pixel off its neighbour adds the world's mean
        // difference between neighbouring pixels, 3.6 grey levels here, half a pixel about
        // half of it: 1.5 grey levels fails a shift of about 0.3 px and more.
        assert!(e <= 1.5, "{name}: MAE {e:.2} grey levels > 1.5");
    }
    // No gap: every row the strip covers a few pixels either side of the seam is covered
    // across it, column by column.
    let mut rows = 0;
    for y in 0..mh {
        if covered(SEAM - 8, y) && covered(SEAM + 8, y) {
            rows += 1;
            let hole = (SEAM - 8..=SEAM + 8).find(|&x| !covered(x, y));
            assert!(
                hole.is_none(),
                "row {y}: a hole at x = {hole:?} in the seam"
            );
        }
    }
    assert!(rows >= 200, "only {rows} rows cross the seam");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_build_holds_no_more_frames_in_memory_than_its_budgets() {
    let Some(ctx) = gpu() else { return };
    let dir = scratch("memory-budget");
    const FRAMES: usize = 14;
    survey(ctx, &dir, Effects::none(), FRAMES);
    let truth = read_json(&dir.join("truth.json"));
    let inputs: Vec<PathBuf> = truth["frames"]
        .as_array()
        .expect("frames")
        .iter()
        .map(|f| dir.join(f["path"].as_str().expect("path")))
        .collect();
    assert_eq!(inputs.len(), FRAMES);
    // 320 × 240 frames: a grey frame (f32) is 307 200 bytes, a colour one three times that.
    let grey = 320 * 240 * 4;
    let colour = 3 * grey;
    let run = |name: &str, frame_memory| {
        let opts = BuildOptions {
            inputs: inputs.clone(),
            out: dir.join(name),
            force: false,
            mosaic: MosaicConfig::default(),
            calib: None,
            altitude_m: None,
            render: RenderConfig::default(),
            illumination: Some(IlluminationConfig::default()),
            frame_memory,
            geotiff: None,
            tiles: None,
            raster: Default::default(),
        };
        build(ctx, &opts, &Quiet).expect("build")
    };
    // Budgets of a few frames for a build of 14: the load stage may keep 3 grey and 2 colour
    // frames, the cache of grey frames read again 4.
    let tight = mosaicnav::mosaic::build::FrameMemory {
        keep_grey_bytes: 3 * grey,
        recent_grey_bytes: 4 * grey,
        keep_colour_bytes: 2 * colour,
    };
    let s = run("map-tight", tight);
    let held = s.frame_memory_held;
    eprintln!("tight budgets: held {held:?} (grey frame {grey} bytes, colour {colour})");
    assert_eq!(s.frames_used, FRAMES, "{:?}", s.dropped);
    assert!(
        held.kept_grey_bytes <= tight.keep_grey_bytes,
        "kept {} grey bytes over a budget of {}",
        held.kept_grey_bytes,
        tight.keep_grey_bytes
    );
    assert!(
        held.recent_grey_peak_bytes <= tight.recent_grey_bytes,
        "the cache of re-read frames held {} bytes over a budget of {}",
        held.recent_grey_peak_bytes,
        tight.recent_grey_bytes
    );
    assert!(
        held.kept_colour_bytes <= tight.keep_colour_bytes,
        "kept {} colour bytes over a budget of {}",
        held.kept_colour_bytes,
        tight.keep_colour_bytes
    );
    // The budgets were used, not avoided: the 11 frames not kept were read again through
    // the cache, at least two of them held at once (a pair).
    assert!(
        held.recent_grey_peak_bytes >= 2 * grey,
        "the cache held only {} bytes: were the frames read again?",
        held.recent_grey_peak_bytes
    );
    // The control: with the default budgets (hundreds of MiB) the same build keeps every
    // frame, so these figures are what the store holds, not a constant.
    let d = run("map-default", Default::default()).frame_memory_held;
    eprintln!("default budgets: held {d:?}");
    assert_eq!(d.kept_grey_bytes, FRAMES * grey);
    assert_eq!(d.kept_colour_bytes, FRAMES * colour);
    let _ = std::fs::remove_dir_all(&dir);
}
