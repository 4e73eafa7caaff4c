//! Every GPU kernel against its plain CPU twin, on seeded random textures.
//!
//! Tolerances: the kernels compute in f32 and the twins in f64. Image values are in [0, 1], so
//! a few f32 roundings per output give ~1e-6; the bounds below leave an order of magnitude.

use mosaicnav::geometry::{Homography, similarity};
use mosaicnav::gpu::GpuImage;
use mosaicnav::gpu::corners::{CornerKernel, CornerParams};
use mosaicnav::gpu::correlation::{CorrelationKernel, CorrelationShape, PointGeom};
use mosaicnav::gpu::pyramid::PyramidKernel;
use mosaicnav::gpu::reference::corners::{cell_maxima_reference, response_reference};
use mosaicnav::gpu::reference::correlation::{
    peaks_reference, templates_reference, zncc_reference,
};
use mosaicnav::gpu::reference::pyramid::downsample_reference;
use mosaicnav::raster::{GreyImage, GreyView};
use mosaicnav::rng::SplitMix64;

use crate::common::{gpu, texture};

#[test]
fn pyramid_matches_cpu_twin() {
    let Some(ctx) = gpu() else { return };
    let (w, h) = (97usize, 75usize);
    let img = texture(w, h, 1);
    let kernel = PyramidKernel::new(ctx).unwrap();
    let base = GpuImage::upload(ctx, "test", &img, w as u32, h as u32).unwrap();
    let pyr = kernel.build(ctx, base, 3, 8).unwrap();
    assert_eq!(pyr.levels.len(), 3);
    let mut want = GreyImage::new(w, h, img.clone()).unwrap();
    for level in &pyr.levels[1..] {
        want = downsample_reference(want.view());
        let (ww, wh) = (want.width, want.height);
        assert_eq!((level.width as usize, level.height as usize), (ww, wh));
        let got = level.download(ctx).unwrap();
        let worst = got
            .iter()
            .zip(&want.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        // Sixteen products summed in f32 per pixel: ≤ ~1e-6 expected.
        assert!(
            worst < 1e-5,
            "pyramid level {ww}×{wh}: max |gpu − cpu| = {worst}"
        );
    }
}

#[test]
fn corner_cell_maxima_match_cpu_twin() {
    let Some(ctx) = gpu() else { return };
    let (w, h) = (120usize, 90usize);
    let img = texture(w, h, 2);
    let kernel = CornerKernel::new(ctx).unwrap();
    let gimg = GpuImage::upload(ctx, "test", &img, w as u32, h as u32).unwrap();
    // Radius 2 runs the register-strip kernel, 1 and 3 the workgroup-memory one.
    for radius in [2u32, 1, 3] {
        let params = CornerParams {
            radius,
            cell: 16,
            margin: 5,
        };
        let (cells, cx, cy) = kernel.cell_maxima(ctx, &gimg, params).unwrap();
        assert_eq!((cx, cy), (8, 6));
        let response = response_reference(GreyView::new(w, h, &img), radius as usize);
        let want = cell_maxima_reference(response.view(), params);
        assert_eq!(cells.len(), want.len());
        for (i, (g, c)) in cells.iter().zip(&want).enumerate() {
            // λmin of sums of (2r+1)² squared f32 gradients: relative 1e-4 covers the f32
            // rounding.
            let tol = 1e-4 * c.response.abs().max(1e-3);
            assert!(
                (g.response - c.response).abs() <= tol,
                "radius {radius}, cell {i}: gpu {g:?} vs cpu {c:?}"
            );
            if (g.x, g.y) != (c.x, c.y) {
                // Only a near-tie may move the argmax.
                let alt = response.data[g.y as usize * w + g.x as usize];
                assert!(
                    (alt - c.response).abs() <= tol,
                    "radius {radius}, cell {i}: argmax moved without a tie: {g:?} vs {c:?}"
                );
            }
        }
    }
}

fn random_geoms(rng: &mut SplitMix64, n: usize, w: f64, h: f64, reach: f64) -> Vec<PointGeom> {
    (0..n)
        .map(|_| {
            let h_ba: Homography = similarity(
                0.8 + 0.4 * rng.next_f64(),
                (rng.next_f64() - 0.5) * 1.0,
                (rng.next_f64() - 0.5) * 6.0,
                (rng.next_f64() - 0.5) * 6.0,
            );
            let cx = reach + rng.next_f64() * (w - 2.0 * reach);
            let cy = reach + rng.next_f64() * (h - 2.0 * reach);
            PointGeom::new(&h_ba, [cx as i32, cy as i32])
        })
        .collect()
}

#[test]
fn correlation_kernels_match_cpu_twins() {
    let Some(ctx) = gpu() else { return };
    let (w, h) = (160usize, 128usize);
    let a = texture(w, h, 3);
    let b = texture(w, h, 4);
    let kernel = CorrelationKernel::new(ctx).unwrap();
    let ga = GpuImage::upload(ctx, "a", &a, w as u32, h as u32).unwrap();
    let gb = GpuImage::upload(ctx, "b", &b, w as u32, h as u32).unwrap();
    let mut rng = SplitMix64::new(5);
    // Two shapes: a small registration window and the benchmark's 21-in-61 (two bands).
    for shape in [
        CorrelationShape {
            template: 11,
            window: 19,
            exclusion: 2,
        },
        CorrelationShape {
            template: 21,
            window: 61,
            exclusion: 2,
        },
    ] {
        let reach = f64::from(shape.window) / 2.0 + 2.0;
        let geoms = random_geoms(&mut rng, 37, w as f64, h as f64, reach);
        let run = kernel.correlate(ctx, &ga, &gb, &geoms, shape).unwrap();

        let t_gpu = run.templates(ctx, shape).unwrap();
        let t_cpu = templates_reference(GreyView::new(w, h, &a), &geoms, shape.template);
        let worst_t = t_gpu
            .iter()
            .zip(&t_cpu)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        // 16 cubic taps in f32 on values in [0, 1]: ~1e-6.
        assert!(worst_t < 1e-4, "{shape:?}: templates differ by {worst_t}");

        // Scores from the same (GPU) templates, so only the correlation is compared.
        let centres: Vec<[i32; 2]> = geoms.iter().map(|g| g.centre).collect();
        let s_gpu = run.scores(ctx, shape).unwrap();
        let s_cpu = zncc_reference(GreyView::new(w, h, &b), &t_gpu, &centres, shape);
        assert_eq!(s_gpu.len(), s_cpu.len());
        let (worst_s, at) = s_gpu
            .iter()
            .zip(&s_cpu)
            .enumerate()
            .map(|(i, (x, y))| ((x - y).abs(), i))
            .fold((0.0f32, 0), |m, v| if v.0 > m.0 { v } else { m });
        assert!(
            worst_s < 1e-4,
            "{shape:?}: scores differ by {worst_s} at {at}"
        );

        // Peaks from the GPU's own scores: the same arithmetic, so 0.01 px is generous.
        let p_cpu = peaks_reference(&s_gpu, shape.positions() as usize, shape.exclusion as usize);
        for (i, (g, c)) in run.peaks.iter().zip(&p_cpu).enumerate() {
            assert!(
                (g.dx - c.dx).abs() < 0.01 && (g.dy - c.dy).abs() < 0.01,
                "{shape:?} point {i}: gpu peak {g:?} vs cpu {c:?}"
            );
            assert_eq!(
                (g.score, g.second, g.flat, g.at_border),
                (c.score, c.second, c.flat, c.at_border)
            );
        }
    }
}

#[test]
fn correlation_finds_a_known_shift() {
    let Some(ctx) = gpu() else { return };
    let (w, h) = (128usize, 128usize);
    let a = texture(w, h, 6);
    // B is A shifted by (+3, −2) pixels: B(x, y) = A(x − 3, y + 2).
    let (sx, sy) = (3i64, -2i64);
    let b: Vec<f32> = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as i64 - sx, (i / w) as i64 - sy);
            a[(y.clamp(0, h as i64 - 1) as usize) * w + x.clamp(0, w as i64 - 1) as usize]
        })
        .collect();
    let kernel = CorrelationKernel::new(ctx).unwrap();
    let ga = GpuImage::upload(ctx, "a", &a, w as u32, h as u32).unwrap();
    let gb = GpuImage::upload(ctx, "b", &b, w as u32, h as u32).unwrap();
    let shape = CorrelationShape {
        template: 15,
        window: 29,
        exclusion: 2,
    };
    let geoms: Vec<PointGeom> = (0..16)
        .map(|k| {
            PointGeom::new(
                &Homography::identity(),
                [30 + 20 * (k % 4), 30 + 20 * (k / 4)],
            )
        })
        .collect();
    let run = kernel.correlate(ctx, &ga, &gb, &geoms, shape).unwrap();
    for p in &run.peaks {
        // An exact integer shift: the best position is exact; the parabola through its
        // neighbours adds what the correlation surface's asymmetry gives (the ±1 lags are
        // correlated over different windows). On this smooth texture the peak is wide and
        // that is up to ~0.1 px per point; it is zero-mean over points, so it averages out.
        assert!(
            (p.dx - 3.0).abs() < 0.15 && (p.dy + 2.0).abs() < 0.15,
            "peak {p:?}"
        );
        assert!(p.score > 0.9999, "score {p:?}");
        assert!(
            p.second < 0.9,
            "a random texture has no second peak this good: {p:?}"
        );
    }
}

#[test]
fn flat_template_is_flagged_not_matched() {
    let Some(ctx) = gpu() else { return };
    let (w, h) = (64usize, 64usize);
    let a = vec![0.5f32; w * h];
    let b = texture(w, h, 7);
    let kernel = CorrelationKernel::new(ctx).unwrap();
    let ga = GpuImage::upload(ctx, "a", &a, w as u32, h as u32).unwrap();
    let gb = GpuImage::upload(ctx, "b", &b, w as u32, h as u32).unwrap();
    let shape = CorrelationShape {
        template: 11,
        window: 17,
        exclusion: 2,
    };
    let run = kernel
        .correlate(
            ctx,
            &ga,
            &gb,
            &[PointGeom::new(&Homography::identity(), [32, 32])],
            shape,
        )
        .unwrap();
    assert!(run.peaks[0].flat, "{:?}", run.peaks[0]);
}
