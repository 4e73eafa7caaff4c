//! The simulator: GPU kernels against their CPU twins (world generation, mips, rendering),
//! rendering at a crop pose reproduces the crop, area filtering when the camera climbs, the
//! survey's truth against an independent measurement (SIFT, `peer.py register`), and bad
//! input through the CLI.

use std::path::Path;
use std::process::Command;

use nalgebra::{Vector2, Vector3};

use mosaicnav::geometry::{Homography, mean_corner_error};
use mosaicnav::sim::camera::body_to_world;
use mosaicnav::sim::world::{WorldImage, downsample_reference, generate_reference, unpack4};
use mosaicnav::sim::{
    CameraPose, Effects, Flight, FrameRequest, Intrinsics, Mount, Pattern, Renderer, SurveyOptions,
    SurveySpec, VehicleParams, WorldKernels, WorldSource, WorldSpec, render_reference, run_survey,
};

use crate::common::{gpu, mosaicnav_cli as mosaicnav, peer, scratch};

/// Per-channel differences, in 8-bit code values, between two packed RGBA8 images.
struct Diff {
    max: u32,
    mean: f64,
    over_1: usize,
    worst_at: usize,
}

fn diff_rgb(a: &[u32], b: &[u32]) -> Diff {
    assert_eq!(a.len(), b.len());
    let (mut max, mut sum, mut over_1, mut worst_at) = (0u32, 0u64, 0usize, 0usize);
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        for c in 0..3 {
            let d = ((x >> (8 * c)) & 0xff).abs_diff((y >> (8 * c)) & 0xff);
            sum += u64::from(d);
            if d > 1 {
                over_1 += 1;
            }
            if d > max {
                max = d;
                worst_at = i;
            }
        }
    }
    Diff {
        max,
        mean: sum as f64 / (3 * a.len()) as f64,
        over_1,
        worst_at,
    }
}

#[test]
fn world_generation_matches_its_cpu_twin_and_is_deterministic() {
    let Some(ctx) = gpu() else { return };
    let kernels = WorldKernels::new(ctx).expect("world kernels");
    let spec = WorldSpec::default();
    // A block far from the origin, so large coordinates are exercised too.
    let (x0, y0, w, h) = (2500, 3100, 160, 128);
    let buf = kernels
        .generate_block(ctx, &spec, x0, y0, w, h)
        .expect("generate");
    let mut gpu_texels: Vec<u32> = ctx.read_buffer(&buf).expect("read");
    gpu_texels.truncate((w * h) as usize);
    let cpu = generate_reference(&spec, x0, y0, w, h);
    let d = diff_rgb(&gpu_texels, &cpu);
    eprintln!(
        "world GPU vs CPU twin: max {} levels, mean {:.4}, {} channel values > 1 level of {}",
        d.max,
        d.mean,
        d.over_1,
        3 * w * h
    );
    // Same integer hashes and the same f32 formulas; only transcendental functions (sin,
    // cos, atan2) and fused multiply-adds differ by ulps, which moves a value across an
    // 8-bit rounding boundary now and then: ≤ 1 level, apart from at most 0.1 % of values
    // (soft object edges where a 1e-6 m difference moves the edge's smoothstep a little).
    assert!(
        d.over_1 * 1000 <= (3 * w * h) as usize && d.mean < 0.05,
        "world twin differs: max {} at texel {} (GPU {:08x}, CPU {:08x}), mean {:.4}, {} > 1",
        d.max,
        d.worst_at,
        gpu_texels[d.worst_at],
        cpu[d.worst_at],
        d.mean,
        d.over_1
    );
    // A textured floor, not noise or a flat colour: luma spread and some algae in a 5 m block.
    let luma: Vec<f64> = cpu
        .iter()
        .map(|t| {
            let v = unpack4(*t);
            f64::from(0.299 * v[0] + 0.587 * v[1] + 0.114 * v[2])
        })
        .collect();
    let mean = luma.iter().sum::<f64>() / luma.len() as f64;
    let sd = (luma.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / luma.len() as f64).sqrt();
    assert!(
        sd > 0.03 && (0.2..0.8).contains(&mean),
        "luma mean {mean:.3}, sd {sd:.3}"
    );
    let again = generate_reference(&spec, x0, y0, w, h);
    assert_eq!(cpu, again, "the same seed gives the same world");
    let other = generate_reference(&WorldSpec { seed: 2, ..spec }, x0, y0, w, h);
    assert!(
        diff_rgb(&cpu, &other).mean > 5.0,
        "another seed gives another world"
    );
}

#[test]
fn world_pyramid_matches_its_cpu_twin() {
    let Some(ctx) = gpu() else { return };
    let kernels = WorldKernels::new(ctx).expect("world kernels");
    let spec = WorldSpec {
        seed: 11,
        width: 300,
        height: 226,
        metres_per_pixel: 0.005,
    };
    let world = kernels.generate(ctx, &spec).expect("generate");
    let got = world.download(ctx).expect("download");
    let want = WorldImage::from_base(300, 226, got.texels[0].clone(), 0.005).expect("cpu mips");
    assert_eq!(got.levels, want.levels);
    for l in 1..got.levels.len() {
        // Each step against the twin fed the device's own level above (a 1-level rounding
        // difference would otherwise compound down the pyramid).
        let step = downsample_reference(&got.texels[l - 1], got.levels[l - 1], got.levels[l]);
        let d = diff_rgb(&got.texels[l], &step);
        // The mean of four 8-bit values is exact in f32 (a multiple of 1/4 of 1/255); only
        // the device's unpack (v/255) and pack rounding may move a tie: ≤ 1 level.
        assert!(d.max <= 1, "level {l}: max diff {} levels", d.max);
        let alpha_max = got.texels[l]
            .iter()
            .zip(&step)
            .map(|(a, b)| (a >> 24).abs_diff(b >> 24))
            .max()
            .unwrap_or(0);
        assert!(
            alpha_max <= 1,
            "level {l}: algae density differs by {alpha_max}"
        );
    }
}

/// A camera looking straight down whose frame pixel (0, 0) sees world pixel (ox, oy) and
/// whose frame axes are the world's, at `scale` world pixels per frame pixel.
fn crop_pose(intr: &Intrinsics, mpp: f64, ox: f64, oy: f64, scale: f64) -> CameraPose {
    // Heading −90°: camera x = vehicle starboard = world +X, camera y = world +Y.
    let alt = intr.fx * mpp * scale;
    CameraPose::looking_down(
        (ox + scale * intr.cx) * mpp,
        (oy + scale * intr.cy) * mpp,
        alt,
        -std::f64::consts::FRAC_PI_2,
    )
}

#[test]
fn rendering_at_a_crop_pose_reproduces_the_crop_and_climbing_averages_areas() {
    let Some(ctx) = gpu() else { return };
    let kernels = WorldKernels::new(ctx).expect("world kernels");
    let spec = WorldSpec {
        seed: 5,
        width: 512,
        height: 512,
        metres_per_pixel: 0.005,
    };
    let world = kernels.generate(ctx, &spec).expect("generate");
    let host = world.download(ctx).expect("download");
    let renderer = Renderer::new(ctx).expect("renderer");
    let intr = Intrinsics::with_size(96, 80).expect("intrinsics");
    let none = Effects::none();
    let (ox, oy) = (123.0, 201.0);
    let pose = crop_pose(&intr, 0.005, ox, oy, 1.0);
    let req = FrameRequest {
        intrinsics: &intr,
        pose,
        shutter: None,
        lamp: None,
        t: 0.0,
        noise_seed: 0,
        effects: &none,
    };
    let frame = renderer.render(ctx, &world, &req).expect("render");
    let crop: Vec<u32> = (0..intr.height as usize)
        .flat_map(|y| {
            let row = (oy as usize + y) * 512 + ox as usize;
            host.texels[0][row..row + intr.width as usize].to_vec()
        })
        .collect();
    let strip = |v: &[u32]| v.iter().map(|t| t & 0x00ff_ffff).collect::<Vec<u32>>();
    let d = diff_rgb(&strip(&frame.rgba), &strip(&crop));
    eprintln!(
        "crop pose: GPU vs world crop max {} levels, mean {:.4}",
        d.max, d.mean
    );
    // One frame pixel = one world pixel at integer positions: bilinear weights are 0/1 and
    // the level of detail is log2(1) = 0, so the crop comes back exactly (1 level allowed
    // for f32 rounding of the homography built from the pose).
    assert!(
        d.max <= 1,
        "crop differs by up to {} levels at {}",
        d.max,
        d.worst_at
    );
    let twin = render_reference(&host, &req).expect("twin");
    assert!(diff_rgb(&twin.rgba, &frame.rgba).max <= 1);

    // Climbing to 4 world pixels per frame pixel: the frame must be the 4×4 area average
    // (no aliasing), here exactly level 2 of the pyramid. Frame pixel (0, 0) sees world
    // pixel 4j + 1.5, the centre of a level-2 texel.
    let (jx, jy) = (20.0, 30.0);
    let pose4 = crop_pose(&intr, 0.005, 4.0 * jx + 1.5, 4.0 * jy + 1.5, 4.0);
    let req4 = FrameRequest { pose: pose4, ..req };
    let f4 = renderer.render(ctx, &world, &req4).expect("render");
    let mut max = 0u32;
    let base = &host.texels[0];
    for y in 0..intr.height as usize {
        for x in 0..intr.width as usize {
            for c in 0..3 {
                let mut s = 0.0;
                for dy in 0..4 {
                    for dx in 0..4 {
                        let t =
                            base[(4 * (jy as usize + y) + dy) * 512 + 4 * (jx as usize + x) + dx];
                        s += f64::from((t >> (8 * c)) & 0xff);
                    }
                }
                let got = (f4.rgba[y * intr.width as usize + x] >> (8 * c)) & 0xff;
                max = max.max(got.abs_diff((s / 16.0).round() as u32));
            }
        }
    }
    eprintln!("4× altitude: frame vs 4×4 area average of the world: max {max} levels");
    // Two levels of 8-bit rounding in the pyramid (level 1, then level 2): ≤ 1 level each.
    assert!(
        max <= 2,
        "area-filtered frame differs from the area average by {max} levels"
    );
}

#[test]
fn rendering_matches_its_cpu_twin_with_every_effect() {
    let Some(ctx) = gpu() else { return };
    let kernels = WorldKernels::new(ctx).expect("world kernels");
    let spec = WorldSpec {
        seed: 9,
        width: 640,
        height: 640,
        metres_per_pixel: 0.005,
    };
    let world = kernels.generate(ctx, &spec).expect("generate");
    let host = world.download(ctx).expect("download");
    let renderer = Renderer::new(ctx).expect("renderer");
    let mut intr = Intrinsics::with_size(128, 96).expect("intrinsics");
    intr.k1 = -0.12;
    intr.k2 = 0.02;
    // Tilted forward 20°, panned 10°, rolled 3° and pitched 2° by the waves, 1.4 m up:
    // the footprint (and the mip level) changes across the frame.
    let mount = Mount {
        tilt: 20f64.to_radians(),
        pan: 10f64.to_radians(),
        ..Mount::default()
    };
    let r = body_to_world(0.05, 0.035, 0.7);
    let pos = Vector3::new(1.2, 1.4, -1.6);
    let pose = mount.camera_pose(pos, r);
    let open = mount.camera_pose(pos - Vector3::new(0.01, 0.004, 0.0), r);
    let close = mount.camera_pose(pos + Vector3::new(0.01, 0.004, 0.0), r);
    let effects = Effects {
        blur_samples: 4,
        exposure_time_s: 0.02,
        ..Effects::default()
    };
    let req = FrameRequest {
        intrinsics: &intr,
        pose,
        shutter: Some((open, close)),
        lamp: Some((
            pos + r * Vector3::new(0.35, 0.0, 0.15),
            pose.rotation * Vector3::z(),
        )),
        t: 1.3,
        noise_seed: 77,
        effects: &effects,
    };
    let g = renderer.render(ctx, &world, &req).expect("render");
    let c = render_reference(&host, &req).expect("twin");
    let d = diff_rgb(&g.rgba, &c.rgba);
    let grey_max = g
        .grey
        .data
        .iter()
        .zip(&c.grey.data)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    eprintln!(
        "render GPU vs CPU twin (all effects): max {} levels, mean {:.4}, grey max {:.4}",
        d.max, d.mean, grey_max
    );
    // The same table, the same f32 formulas: differences are ulps of exp/log/pow/sin that
    // can flip an 8-bit rounding: ≤ 1 grey level everywhere.
    assert!(
        d.max <= 1,
        "render twin differs by up to {} levels at pixel {}",
        d.max,
        d.worst_at
    );
    // The frame is neither black nor saturated (auto-exposure works with every effect on).
    let mean = g.grey.data.iter().sum::<f32>() / g.grey.data.len() as f32;
    assert!((0.15..0.85).contains(&mean), "mean grey {mean}");
    // floor_point is the inverse of the camera's projection: the floor point a pixel sees
    // (the centre, and a corner where the lens distortion moves it by pixels) projects back
    // through the pose, the pinhole and the distortion onto that pixel. Within 1e-4 px: the
    // undistortion's 8 fixed-point steps each cut the error about tenfold at this corner
    // (k1·r² ≈ 0.05), ~1e-6 px; a wrong rotation, sign or distortion term misses by pixels.
    for px in [Vector2::new(64.0, 48.0), Vector2::new(4.0, 90.0)] {
        let p = mosaicnav::sim::render::floor_point(&intr, &pose, px).expect("on the floor");
        let c = pose.rotation.inverse() * (p - pose.position);
        assert!(
            c.z > 1.0,
            "{px:?}: the floor point is {c:?} in the camera frame"
        );
        let u = Vector2::new(intr.fx * c.x / c.z + intr.cx, intr.fy * c.y / c.z + intr.cy);
        let back = intr.distort(u);
        assert!(
            (back - px).norm() < 1e-4,
            "{px:?} sees {p:?}, which projects to {back:?}"
        );
    }
}

fn read_truth(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("truth.json")).expect("truth.json");
    serde_json::from_str(&text).expect("truth.json parses")
}

/// OpenCV's SIFT (as `peer.py register` runs it: `SIFT_create` with its default
/// `enable_precise_upscale = false`) doubles the image with `INTER_LINEAR` resizing, which puts
/// the doubled image's pixel 2i at original x = i − ¼, then reports a keypoint found at doubled
/// position p as p/2: every keypoint comes out ¼ px right of and below where it is in the
/// pixel-centre convention (opencv/opencv#23123; the precise upscale, which maps 2i to i, was
/// added for it and left off by default). A homography fitted to such keypoints is
/// `T(b)·H·T(−b)`, b = (¼, ¼), which frame to frame (H near the identity) is H again, but
/// from a frame to the world the frame is turned against (H's linear part A far from I)
/// moves every point by (I − A)·b, up to 0.7 px at 180°. Measured on this survey without
/// effects: (I − A)·b predicts the whole 0.5–0.7 px difference to within 0.03 px, and SIFT
/// with the precise upscale agrees with the truth to 0.01–0.06 px. This undoes it: the
/// peer's homography in the pixel-centre convention.
fn sift_in_pixel_centre_convention(h_sift: &Homography) -> Homography {
    const B: f64 = 0.25;
    let t = |d: f64| Homography::new(1.0, 0.0, d, 0.0, 1.0, d, 0.0, 0.0, 1.0);
    t(-B) * h_sift * t(B)
}

fn matrix(v: &serde_json::Value) -> Homography {
    let vals: Vec<f64> = v
        .as_array()
        .expect("rows")
        .iter()
        .flat_map(|r| {
            r.as_array()
                .expect("row")
                .iter()
                .map(|x| x.as_f64().expect("number"))
        })
        .collect();
    Homography::from_row_slice(&vals)
}

/// A wave-rocked loop survey's truth against SIFT: frame to frame, and with `on_the_world`
/// each frame on the world picture too.
fn survey_against_sift(on_the_world: bool) {
    let (Some(ctx), Some((py, script))) = (gpu(), peer()) else {
        return;
    };
    // One folder per variant: the two tests run at once in one process.
    let out = scratch(if on_the_world {
        "survey-sift-world"
    } else {
        "survey-sift"
    });
    let mut vehicle = VehicleParams::default();
    // Waves rock the vehicle so consecutive frames differ by a real perspective change.
    vehicle.waves = Some(mosaicnav::sim::vehicle::Waves {
        roll_moment_nm: 1.5,
        pitch_moment_nm: 1.5,
        period_s: 3.0,
    });
    let opts = SurveyOptions {
        world: WorldSource::Procedural(WorldSpec {
            seed: 3,
            width: 1024,
            height: 1024,
            metres_per_pixel: 0.005,
        }),
        spec: SurveySpec {
            pattern: Pattern::Loop,
            flight: Flight::Vehicle,
            altitude: 1.5,
            forward_overlap: 0.8,
            speed: 0.4,
            max_frames: Some(7),
            ..SurveySpec::default()
        },
        intrinsics: Intrinsics::with_size(320, 240).expect("intrinsics"),
        mount: Mount::default(),
        // Every optical effect and the sensor noise, but no algae sway: swaying algae is
        // moving content that breaks the planar, static model on purpose (as in the paper's
        // trial), and SIFT features on it bias the peer by up to ~1 px; the sway has its own
        // test (`algae_sway_moves_only_the_algae`).
        effects: Effects {
            sway_amplitude_m: 0.0,
            ..Effects::default()
        },
        vehicle,
        noise_seed: 1,
        out: out.clone(),
        force: false,
    };
    let summary = run_survey(ctx, &opts, |_, _| {}).expect("survey");
    assert_eq!(summary.frames, 7);
    let truth = read_truth(&out);
    assert!(out.join("world.png").is_file());
    assert_eq!(truth["world_metres_per_pixel"].as_f64(), Some(0.005));
    let frames = truth["frames"].as_array().expect("frames");
    let mut errors = Vec::new();
    for k in 1..frames.len() {
        let (a, b) = (&frames[k - 1], &frames[k]);
        let h_a = matrix(&a["h_frame_to_world"]);
        let h_b = matrix(&b["h_frame_to_world"]);
        let h_true = h_b.try_inverse().expect("invertible") * h_a;
        let pa = out.join(a["path"].as_str().expect("path"));
        let pb = out.join(b["path"].as_str().expect("path"));
        let res = Command::new(&py)
            .arg(&script)
            .args(["--repeat", "0", "register"])
            .arg(&pa)
            .arg(&pb)
            .args(["--model", "homography"])
            .output()
            .expect("peer runs");
        assert!(
            res.status.success(),
            "peer failed: {}",
            String::from_utf8_lossy(&res.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&res.stdout).expect("peer JSON");
        assert!(!v["h"].is_null(), "SIFT found no homography for {k}: {v}");
        let h_sift = sift_in_pixel_centre_convention(&matrix(&v["h"]));
        let err = mean_corner_error(&h_sift, &h_true, 320.0, 240.0);
        eprintln!(
            "frames {}→{k}: SIFT vs truth mean corner distance {err:.3} px ({} inliers of {})",
            k - 1,
            v["inliers"],
            v["matches"]
        );
        errors.push(err);
    }
    // The bound: the truth is what an independent method measures, to 1 px at the
    // corners (SIFT on noisy, hazy 320×240 frames is good to a few tenths of a pixel; a wrong
    // axis or a wrong rotation is far more).
    for (k, e) in errors.iter().enumerate() {
        assert!(*e < 1.0, "pair {k}: {e:.3} px ≥ 1 px");
    }
    if !on_the_world {
        let _ = std::fs::remove_dir_all(&out);
        return;
    }
    // Frame-to-frame homographies cancel an error every frame shares (half a pixel in the
    // pixel-centre convention, an offset of the world; the peer's own quarter pixel, undone by
    // `sift_in_pixel_centre_convention`, is one), so each frame is also registered on
    // the world picture itself (the albedo the frames were rendered from), and the truth's
    // `h_frame_to_world` must put the frame's centre and corners where SIFT does: each frame
    // within 1 px (as above), and their mean displacement, which averages SIFT's noise over
    // 7 frames × 5 points but keeps a shared convention error whole, within 0.25 px (half of
    // the half pixel it is there to catch).
    let world_png = out.join("world.png");
    let (w, h) = (320.0, 240.0);
    let points = [
        (0.0, 0.0),
        (w - 1.0, 0.0),
        (0.0, h - 1.0),
        (w - 1.0, h - 1.0),
        ((w - 1.0) / 2.0, (h - 1.0) / 2.0),
    ];
    let mut mean_shift = Vector2::zeros();
    let mut compared = 0;
    for (k, f) in frames.iter().enumerate() {
        let h_true = matrix(&f["h_frame_to_world"]);
        let pf = out.join(f["path"].as_str().expect("path"));
        let res = Command::new(&py)
            .arg(&script)
            .args(["--repeat", "0", "register"])
            .arg(&pf)
            .arg(&world_png)
            .args(["--model", "homography"])
            .output()
            .expect("peer runs");
        assert!(
            res.status.success(),
            "{}",
            String::from_utf8_lossy(&res.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&res.stdout).expect("peer JSON");
        assert!(
            !v["h"].is_null(),
            "SIFT did not find frame {k} on the world: {v}"
        );
        let h_sift = sift_in_pixel_centre_convention(&matrix(&v["h"]));
        let mut frame_err = 0.0;
        for &(x, y) in &points {
            let p = Vector3::new(x, y, 1.0);
            let (a, b) = (h_sift * p, h_true * p);
            let d = Vector2::new(a.x / a.z - b.x / b.z, a.y / a.z - b.y / b.z);
            frame_err += d.norm() / points.len() as f64;
            mean_shift += d;
        }
        eprintln!(
            "frame {k} on the world: SIFT vs truth {frame_err:.3} px ({} inliers of {})",
            v["inliers"], v["matches"]
        );
        assert!(
            frame_err < 1.0,
            "frame {k}: {frame_err:.3} px from SIFT on the world"
        );
        compared += 1;
    }
    assert_eq!(compared, frames.len());
    mean_shift /= (compared * points.len()) as f64;
    eprintln!(
        "mean displacement truth → SIFT on the world: ({:.3}, {:.3}) px",
        mean_shift.x, mean_shift.y
    );
    assert!(
        mean_shift.norm() < 0.25,
        "the truth is shifted by ({:.3}, {:.3}) px against the world",
        mean_shift.x,
        mean_shift.y
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn survey_truth_agrees_with_sift_on_the_rendered_frames() {
    survey_against_sift(false);
}

/// Was ignored at 0.66–0.83 px per frame, a shared (0.58, 0.30) px: that was the peer's
/// quarter-pixel keypoint convention (`sift_in_pixel_centre_convention`), not the truth.
#[test]
fn survey_truth_puts_each_frame_where_sift_finds_it_on_the_world() {
    survey_against_sift(true);
}

/// `--sway` sets the algae's amplitude and the truth records it (0 holds them still, as a
/// test of a mosaicker's accuracy must when it is not about non-rigid scenes); without it
/// the renderer's default sways.
#[test]
fn survey_cli_sway_sets_the_amplitude_the_truth_records() {
    let dir = scratch("survey-sway");
    std::fs::create_dir_all(&dir).expect("dir");
    for (sway, want) in [(Some("0"), 0.0), (Some("0.004"), 0.004), (None, 0.015)] {
        let out = dir.join(format!("s{}", sway.unwrap_or("default")));
        let o = out.to_str().expect("utf-8");
        let mut args = vec![
            "survey",
            "--seed",
            "1",
            "--world-size",
            "1024x1024",
            "--altitude",
            "1",
            "--size",
            "160x120",
            "--frames",
            "2",
            "--out",
            o,
        ];
        if let Some(s) = sway {
            args.extend(["--sway", s]);
        }
        let (ok, stderr) = mosaicnav(&args);
        assert!(ok, "{args:?}: {stderr}");
        let got = read_truth(&out)["effects"]["sway_amplitude_m"]
            .as_f64()
            .expect("sway");
        assert_eq!(got, want, "{sway:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn survey_cli_rejects_bad_input_clearly() {
    let dir = scratch("survey-bad");
    std::fs::create_dir_all(&dir).expect("dir");
    let out = dir.join("out");
    let o = out.to_str().expect("utf-8");
    let text = dir.join("not-an-image.png");
    std::fs::write(&text, "hello").expect("write");
    let full = dir.join("full");
    std::fs::create_dir_all(&full).expect("dir");
    std::fs::write(full.join("keep.txt"), "x").expect("write");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["--seed", "1", "--size", "0x10"], "frame size"),
        (vec!["--seed", "1", "--size", "640"], "WxH"),
        (vec!["--seed", "1", "--size", "axb"], "whole number"),
        (vec!["--seed", "1", "--world-size", "5x5"], "world size"),
        (vec!["--seed", "1", "--altitude", "-1"], "altitude"),
        (vec!["--seed", "1", "--altitude", "0"], "altitude"),
        (vec!["--seed", "1", "--pattern", "spiral"], "pattern"),
        (vec!["--world", "/nonexistent/floor.png"], "cannot read"),
        (
            vec!["--world", text.to_str().expect("utf-8")],
            "cannot decode",
        ),
        (
            vec!["--seed", "1", "--forward-overlap", "1.5"],
            "forward overlap",
        ),
        (vec!["--seed", "1", "--sway", "-0.01"], "sway"),
        (vec!["--seed", "1", "--sway", "NaN"], "sway"),
    ];
    for (args, want) in cases {
        let mut all = vec!["survey", "--out", o];
        all.extend(&args);
        let (ok, stderr) = mosaicnav(&all);
        assert!(!ok, "{args:?} succeeded");
        assert!(
            stderr.contains(want),
            "{args:?}: stderr should mention '{want}': {stderr}"
        );
        assert!(!out.exists(), "{args:?} left an output directory");
    }
    let (ok, stderr) = mosaicnav(&[
        "survey",
        "--seed",
        "1",
        "--out",
        full.to_str().expect("utf-8"),
    ]);
    assert!(!ok && stderr.contains("not empty"), "{stderr}");
    assert!(
        full.join("keep.txt").exists(),
        "a refused directory is left alone"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn algae_sway_moves_only_the_algae() {
    let Some(ctx) = gpu() else { return };
    let kernels = WorldKernels::new(ctx).expect("world kernels");
    let spec = WorldSpec {
        seed: 3,
        width: 1024,
        height: 1024,
        metres_per_pixel: 0.005,
    };
    let world = kernels.generate(ctx, &spec).expect("generate");
    let host = world.download(ctx).expect("download");
    let intr = Intrinsics::with_size(128, 128).expect("intrinsics");
    let alpha = |x: usize, y: usize| host.texels[0][y * 1024 + x] >> 24;
    // A crop holding both bare floor and algae (seed 3 has a patch in its upper right).
    let (ox, oy) = (0..1024 - 128)
        .step_by(64)
        .flat_map(|y| (0..1024 - 128).step_by(64).map(move |x| (x, y)))
        .find(|&(x, y)| {
            let n = (0..128)
                .flat_map(|j| (0..128).map(move |i| (i, j)))
                .filter(|&(i, j)| alpha(x + i, y + j) > 0)
                .count();
            (128 * 128 / 5..128 * 128 * 4 / 5).contains(&n)
        })
        .expect("seed 3's world has a region that is part algae, part bare floor");
    let renderer = Renderer::new(ctx).expect("renderer");
    let sway = Effects {
        sway_amplitude_m: 0.02,
        ..Effects::none()
    };
    let pose = crop_pose(&intr, 0.005, ox as f64, oy as f64, 1.0);
    let at = |t: f64| {
        let req = FrameRequest {
            intrinsics: &intr,
            pose,
            shutter: None,
            lamp: None,
            t,
            noise_seed: 0,
            effects: &sway,
        };
        renderer.render(ctx, &world, &req).expect("render")
    };
    let (a, b) = (at(0.0), at(1.0));
    let (mut bare_changed, mut algae_changed, mut algae) = (0, 0, 0);
    for j in 0..128 {
        for i in 0..128 {
            let k = j * 128 + i;
            if alpha(ox + i, oy + j) == 0 {
                bare_changed += usize::from(a.rgba[k] != b.rgba[k]);
            } else {
                algae += 1;
                algae_changed += usize::from(a.rgba[k] != b.rgba[k]);
            }
        }
    }
    eprintln!("sway: {algae_changed} of {algae} algae pixels changed, {bare_changed} bare");
    // Bare floor has zero algae density, so its displacement is exactly zero.
    assert_eq!(bare_changed, 0, "bare floor moved");
    // A 2 cm sway (4 px) over textured algae changes most of it between t = 0 and 1 s.
    assert!(
        algae_changed * 2 > algae,
        "only {algae_changed} of {algae} algae pixels moved"
    );
}
