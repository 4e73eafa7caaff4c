//! Illumination correction that cannot make things worse (issue 19 items 2 and 4, issue 17
//! item 7): `build` with the correction against `build` without it, judged by the summary's
//! quality figure (the frames' disagreement in their overlaps as drawn, the rendered mosaic's
//! saturated and crushed pixels), on simulated lamp-lit surveys (strong lamp offset and
//! vignetting; dark, low-contrast frames; a camera tilted 35° forward) and on the real sets,
//! including the short sparus runs that used to come out a third to a half white.
//!
//! The two bounds every case holds, and why:
//! - clipping: the corrected mosaic's saturated (brightest channel ≥ 250) and crushed
//!   (≤ 5) fractions of the covered area are at most the uncorrected mosaic's plus
//!   [`CLIP_MARGIN`] = 1 % (the margin: the blend and 8-bit rounding move a few pixels
//!   across the thresholds either way; a correction that burns out a patch moves percents);
//! - agreement: where a correction is applied, the overlaps' median absolute difference as
//!   drawn is lower than without it, by at least [`AGREEMENT_GAIN`] = 3 % (the margin the
//!   decision asks of its own figure, the held-out log residual; less is within what 8-bit
//!   rounding and resampling move a median of a few grey levels), and the
//!   share of the overlaps left out of that figure as clipped grows by at most
//!   [`CLIP_MARGIN`] (burning the worst-agreeing places white would otherwise "improve" it).

use std::path::{Path, PathBuf};

use mosaicnav::gpu::GpuContext;
use mosaicnav::mosaic::MosaicConfig;
use mosaicnav::mosaic::build::{BuildOptions, BuildSummary, build, list_frames};
use mosaicnav::mosaic::render::{IlluminationConfig, RenderConfig};
use mosaicnav::progress::Quiet;
use mosaicnav::raster::GreyImage;
use mosaicnav::sim::{
    Effects, Flight, Intrinsics, Mount, Pattern, SurveyOptions, SurveySpec, VehicleParams,
    WorldSource, WorldSpec, run_survey,
};

use crate::common::{data, gpu};

/// The bound on extra clipped pixels, fraction of the covered area.
const CLIP_MARGIN: f64 = 0.01;
/// Smallest relative drop of the median overlap difference that counts as better.
const AGREEMENT_GAIN: f32 = 0.03;
/// How much worse than another measured form the decision may judge by the median (relative).
const DECISION_SLACK: f32 = 0.10;

fn scratch(name: &str) -> PathBuf {
    crate::common::scratch(&format!("illumination-{name}"))
}

fn build_into(
    ctx: &GpuContext,
    inputs: Vec<PathBuf>,
    out: &Path,
    illumination: bool,
) -> BuildSummary {
    let opts = BuildOptions {
        inputs,
        out: out.to_path_buf(),
        force: true,
        mosaic: MosaicConfig::default(),
        calib: None,
        altitude_m: None,
        render: RenderConfig::default(),
        illumination: illumination.then(IlluminationConfig::default),
        frame_memory: Default::default(),
        geotiff: None,
        tiles: None,
        raster: Default::default(),
    };
    let s = build(ctx, &opts, &Quiet).expect("build");
    let _ = std::fs::remove_dir_all(out);
    s
}

/// The same frames built with and without the correction.
fn with_and_without(
    ctx: &GpuContext,
    inputs: Vec<PathBuf>,
    name: &str,
) -> (BuildSummary, BuildSummary) {
    let dir = scratch(name);
    std::fs::create_dir_all(&dir).expect("scratch folder");
    let on = build_into(ctx, inputs.clone(), &dir.join("on"), true);
    let off = build_into(ctx, inputs, &dir.join("off"), false);
    let _ = std::fs::remove_dir_all(&dir);
    (on, off)
}

/// Prints both and checks the two bounds of the module notes; returns the form applied.
fn holds_the_bounds(name: &str, on: &BuildSummary, off: &BuildSummary) -> String {
    let ill = on.illumination.as_ref().expect("illumination report");
    let (q, q0) = (&on.quality, &off.quality);
    eprintln!(
        "{name}: applied {:?} ({}); overlap median |Δ| {:.2} → {:.2} grey levels, ghosting \
         {:.3} → {:.3}, overlap clipped {:.2} % → {:.2} %; saturated {:.2} % → {:.2} %, crushed {:.2} % → {:.2} %; held-out \
         log residual none {:.4}, gains {:.4}, fall-off {:.4}; fall-off {:.2}..{:.2}, gains \
         {:.2}..{:.2}; {} pairs",
        ill.applied,
        ill.reason,
        q0.median_abs_diff,
        q.median_abs_diff,
        q0.ghosting,
        q.ghosting,
        100.0 * q0.overlap_clipped,
        100.0 * q.overlap_clipped,
        100.0 * q0.saturated_fraction,
        100.0 * q.saturated_fraction,
        100.0 * q0.crushed_fraction,
        100.0 * q.crushed_fraction,
        ill.residual_none,
        ill.residual_gains,
        ill.residual_falloff,
        ill.falloff_min,
        ill.falloff_max,
        ill.gain_min,
        ill.gain_max,
        q.pairs.len(),
    );
    assert!(
        q.saturated_fraction <= q0.saturated_fraction + CLIP_MARGIN,
        "{name}: the correction saturates {:.2} % of the mosaic, {:.2} % without",
        100.0 * q.saturated_fraction,
        100.0 * q0.saturated_fraction
    );
    assert!(
        q.crushed_fraction <= q0.crushed_fraction + CLIP_MARGIN,
        "{name}: the correction crushes {:.2} % of the mosaic to black, {:.2} % without",
        100.0 * q.crushed_fraction,
        100.0 * q0.crushed_fraction
    );
    assert!(!q.pairs.is_empty(), "{name}: no overlap scored");
    assert!(
        q.overlap_clipped <= q0.overlap_clipped + CLIP_MARGIN as f32,
        "{name}: {:.2} % of the overlaps clipped as drawn, {:.2} % without",
        100.0 * q.overlap_clipped,
        100.0 * q0.overlap_clipped
    );
    if ill.applied != "none" {
        assert!(
            q.median_abs_diff <= (1.0 - AGREEMENT_GAIN) * q0.median_abs_diff,
            "{name}: {} applied but the overlaps agree no better ({:.2} → {:.2} grey levels)",
            ill.applied,
            q0.median_abs_diff,
            q.median_abs_diff
        );
    } else {
        // Nothing applied: the frames are drawn as without the correction.
        assert!(
            (q.median_abs_diff - q0.median_abs_diff).abs() < 1e-3,
            "{name}: no correction applied, yet the overlaps differ"
        );
    }
    ill.applied.clone()
}

/// A lawnmower of `frames` frames of 320×240 over a procedural floor, with `effects` and the
/// camera `tilt_deg` forward of straight down; returns the frame files.
fn lit_survey(
    ctx: &GpuContext,
    dir: &Path,
    effects: Effects,
    frames: usize,
    tilt_deg: f64,
) -> Vec<PathBuf> {
    let opts = SurveyOptions {
        world: WorldSource::Procedural(WorldSpec {
            seed: 23,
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
        mount: Mount {
            tilt: tilt_deg.to_radians(),
            ..Mount::default()
        },
        effects,
        vehicle: VehicleParams::default(),
        noise_seed: 3,
        out: dir.to_path_buf(),
        force: true,
    };
    run_survey(ctx, &opts, |_, _| {}).expect("survey");
    // The frames, not the world picture beside them.
    list_frames(&[dir.to_path_buf()])
        .expect("frames")
        .into_iter()
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("frame_"))
        })
        .collect()
}

fn simulated(name: &str, effects: Effects, frames: usize, tilt_deg: f64) -> Option<String> {
    let ctx = gpu()?;
    let dir = scratch(&format!("{name}-survey"));
    let inputs = lit_survey(ctx, &dir, effects, frames, tilt_deg);
    let (on, off) = with_and_without(ctx, inputs, name);
    let _ = std::fs::remove_dir_all(&dir);
    Some(holds_the_bounds(name, &on, &off))
}

#[test]
fn a_strong_offset_lamp_and_vignetting_are_corrected_without_clipping() {
    // The lamp 0.6 m to the side of a 1.5 m-high camera, a narrow beam (cos⁸) and strong
    // vignetting: one side of every frame several times brighter than the other.
    let effects = Effects {
        lamp_offset: [0.2, 0.6, 0.1],
        lamp_exponent: 8.0,
        vignetting: 0.5,
        ..Effects::default()
    };
    let Some(applied) = simulated("offset-lamp", effects, 10, 0.0) else {
        return;
    };
    // A fall-off this strong and this regular is what the model is for: leaving it in would be
    // the timid failure.
    assert_eq!(
        applied, "falloff+gains",
        "the strong fall-off was not corrected"
    );
}

#[test]
fn dark_low_contrast_frames_are_not_crushed_or_burnt() {
    // Under-exposed (a third of the auto-exposure) in turbid, hazy water: dark frames whose
    // contrast is mostly haze, near the bottom of the 8-bit range.
    let effects = Effects {
        exposure: 0.35,
        attenuation: [0.8, 0.3, 0.35],
        haze: [0.03, 0.2, 0.22],
        ..Effects::default()
    };
    simulated("dark", effects, 10, 0.0);
}

#[test]
fn a_tilted_lamp_lit_camera_is_corrected_without_clipping() {
    // Camera 35° forward of straight down (an ROV's oblique camera), its lamp on the vehicle:
    // the far (top) part of each frame fades with range and off-axis angle.
    let effects = Effects {
        lamp_exponent: 4.0,
        vignetting: 0.4,
        ..Effects::default()
    };
    simulated("tilted", effects, 10, 35.0);
}

#[test]
fn short_sparus_runs_do_not_saturate() {
    // Issue 17 item 7: frames 1–4 came out 50.6 % white (32–53 % for 2–8 frames).
    let (Some(ctx), Some(dir)) = (gpu(), data("sparus")) else {
        return;
    };
    let all = list_frames(&[dir]).expect("sparus frames");
    for n in [2, 3, 4, 8] {
        let inputs: Vec<PathBuf> = all[..n].to_vec();
        let (on, off) = with_and_without(ctx, inputs, &format!("sparus-{n}"));
        holds_the_bounds(&format!("sparus 1–{n}"), &on, &off);
        // No more than 1 % of the covered area white in absolute terms either (without the
        // correction it is 0 %: the frames themselves hold no saturated patch).
        assert!(
            on.quality.saturated_fraction <= CLIP_MARGIN,
            "sparus 1–{n}: {:.1} % saturated",
            100.0 * on.quality.saturated_fraction
        );
    }
}

/// A real set: the correction's decision must be no worse by the quality figure than any
/// alternative the build measured (no correction, gains alone, fall-off and gains) by more
/// than [`DECISION_SLACK`]: the decision is taken on the held-out log residual, this judges
/// on the 8-bit median difference, and the two weigh places differently (on boat, gains
/// alone beat the fall-off by 4 % held out while the fall-off drew 5 % closer medians).
/// Today's failure, a correction several times worse or burning the mosaic white, is far
/// outside it.
fn real_set(set: &str) {
    let (Some(ctx), Some(dir)) = (gpu(), data(set)) else {
        return;
    };
    let (on, off) = with_and_without(ctx, vec![dir], set);
    holds_the_bounds(set, &on, &off);
    let ill = on.illumination.as_ref().expect("report");
    for c in &ill.candidates {
        eprintln!(
            "{set}: candidate {}: median |Δ| {:.2} grey levels, ghosting {:.3}, clipped {:.2} %",
            c.form,
            c.median_abs_diff,
            c.ghosting,
            100.0 * c.overlap_clipped
        );
        // A candidate that clips more of the overlaps is not comparable by its difference.
        if c.overlap_clipped > on.quality.overlap_clipped + CLIP_MARGIN as f32 {
            continue;
        }
        assert!(
            on.quality.median_abs_diff <= (1.0 + DECISION_SLACK) * c.median_abs_diff,
            "{set}: {} would have agreed better ({:.2} vs {:.2} grey levels applied as {})",
            c.form,
            c.median_abs_diff,
            on.quality.median_abs_diff,
            ill.applied
        );
    }
}

#[test]
fn sparus_is_no_worse_with_the_correction() {
    real_set("sparus");
}

#[test]
fn skerki6_is_no_worse_with_the_correction() {
    real_set("skerki6");
}

#[test]
fn boat_is_no_worse_with_the_correction() {
    real_set("boat");
}

#[test]
fn scene_pair_is_no_worse_with_the_correction() {
    real_set("scene-pair");
}

/// Six 160 × 120 frames of a smooth floor, the camera sliding 30 px along x under a lamp
/// whose hot spot is the frame's centre, with per-frame gains, `exposure` times brighter,
/// as an 8-bit camera records them (rounded to 1/255, clipped at 255).
fn lamp_lit(exposure: f64) -> IllumSequence {
    let (w, h) = (160usize, 120usize);
    let floor = |x: f64, y: f64| {
        0.45 + 0.15 * (x * 0.05).sin() * (y * 0.07).cos() + 0.1 * (x * 0.013 + y * 0.021).sin()
    };
    let gains = [1.0, 1.05, 0.95, 1.0, 1.1, 0.9];
    let mut frames = Vec::new();
    let mut hs = Vec::new();
    for (k, gain) in gains.iter().enumerate() {
        let ox = 30.0 * k as f64;
        let data = (0..w * h)
            .map(|p| {
                let (x, y) = ((p % w) as f64, (p / w) as f64);
                let v = floor(x + ox, y) * lamp(x, y) * gain * exposure;
                ((v.min(1.0) * 255.0).round() / 255.0) as f32
            })
            .collect();
        frames.push(GreyImage::new(w, h, data).expect("frame"));
        hs.push(Some(mosaicnav::geometry::similarity(1.0, 0.0, ox, 0.0)));
    }
    let pairs = (0..gains.len() - 1).map(|k| (k, k + 1)).collect();
    (frames, hs, pairs)
}

type IllumSequence = (
    Vec<GreyImage>,
    Vec<Option<mosaicnav::geometry::Homography>>,
    Vec<(usize, usize)>,
);

/// The lamp: brightest at the frame's centre, a third of that in the corners.
fn lamp(x: f64, y: f64) -> f64 {
    let (u, v) = ((x - 79.5) / 160.0, (y - 59.5) / 120.0);
    1.0 / (1.0 + 4.0 * (u * u + v * v))
}

#[test]
fn a_saturated_hot_spot_does_not_bias_the_falloff_or_the_gains() {
    // The same lamp-lit sequence exposed so that nothing clips, and 3 times brighter so that
    // the lamp's hot spot saturates (255: 29 % of the pixels, all within the hot spot). Clipped
    // pixels say nothing about the light (their ratio is 1 whatever the fall-off), so the
    // fit leaves them out (`IlluminationConfig::max_value`); were they in, the hot spot
    // would look flat and the fall-off shallower. What the clipped sequence's fit must
    // still see: the fall-off's shape and the gains of the unclipped one, up to a common
    // factor, where there are samples (the corners and edges, outside the hot spot).
    use mosaicnav::mosaic::render::illumination::{Form, estimate};
    let cfg = IlluminationConfig::default();
    let (clean, hs, pairs) = lamp_lit(1.0);
    let (clipped, _, _) = lamp_lit(3.0);
    let saturated = clipped
        .iter()
        .flat_map(|f| &f.data)
        .filter(|&&v| v >= 1.0)
        .count() as f64
        / (clipped.len() * 160 * 120) as f64;
    let never = clean
        .iter()
        .flat_map(|f| &f.data)
        .all(|&v| v < 250.0 / 255.0);
    assert!(never, "the clean sequence clips");
    let a = estimate(&clean, &hs, &pairs, &cfg).expect("estimate");
    let b = estimate(&clipped, &hs, &pairs, &cfg).expect("estimate");
    let (fa, fb) = (
        a.candidate(Form::FalloffAndGains),
        b.candidate(Form::FalloffAndGains),
    );
    // Fall-off: L_b / L_a over the pixels outside the hot spot (where the lamp is below 0.7
    // of its peak: no pixel of any frame clips there), against its median.
    let ratios: Vec<f64> = (0..160 * 120)
        .filter(|&p| lamp((p % 160) as f64, (p / 160) as f64) < 0.7)
        .map(|p| f64::from(fb.falloff[p] / fa.falloff[p]))
        .collect();
    let mut sorted = ratios.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let falloff_dev = ratios
        .iter()
        .map(|r| (r / median - 1.0).abs())
        .fold(0.0, f64::max);
    // Gains: g_b / g_a, against its geometric mean (the common factor is the exposure).
    let g: Vec<f64> = fa
        .gains
        .iter()
        .zip(&fb.gains)
        .map(|(ga, gb)| f64::from(gb / ga).ln())
        .collect();
    let mean = g.iter().sum::<f64>() / g.len() as f64;
    let gain_dev = g
        .iter()
        .map(|l| (l - mean).exp() - 1.0)
        .fold(0.0f64, |m, d| m.max(d.abs()));
    eprintln!(
        "saturated {:.1} % of the pixels; fall-off outside the hot spot within {:.2} % of the \
         clean fit's shape, gains within {:.2} %; fall-off range clean {:?}, clipped {:?}; {} \
         against {} samples; chosen {:?} / {:?}",
        100.0 * saturated,
        100.0 * falloff_dev,
        100.0 * gain_dev,
        fa.falloff_range,
        fb.falloff_range,
        fb.samples,
        fa.samples,
        a.chosen,
        b.chosen
    );
    assert!(saturated > 0.2, "the hot spot must clip: {saturated}");
    // Measured: 3.5 % and 0.04 % (the fit has 970 samples instead of 2100, and this lamp is
    // no polynomial, so its shape moves a little with where the samples are); with the
    // clipped pixels let into the fit (max_value = ∞) 26 % and 2.1 %.
    assert!(
        falloff_dev < 0.08,
        "fall-off bent by {:.2} %",
        100.0 * falloff_dev
    );
    assert!(gain_dev < 0.005, "gains off by {:.2} %", 100.0 * gain_dev);
    assert_eq!(b.chosen, Form::FalloffAndGains, "{}", b.reason);
}

#[test]
fn build_illumination_forces_the_form_and_the_summary_says_which_and_why() {
    // A narrow offset lamp, as in the first case: the rule corrects it; forcing gains alone
    // or nothing must override the rule, and the summary must say what was applied and
    // what the rule would have done.
    let Some(ctx) = gpu() else { return };
    let dir = scratch("forced");
    let effects = Effects {
        lamp_offset: [0.2, 0.6, 0.1],
        lamp_exponent: 8.0,
        vignetting: 0.5,
        ..Effects::default()
    };
    let inputs: Vec<String> = lit_survey(ctx, &dir.join("survey"), effects, 6, 0.0)
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    let out = dir.join("map").display().to_string();
    let run = |extra: &[&str]| {
        let mut a: Vec<&str> = vec!["build", "--out", &out, "--force"];
        a.extend(inputs.iter().map(String::as_str));
        a.extend_from_slice(extra);
        crate::common::mosaicnav_output(&a)
    };
    let json = |extra: &[&str]| -> serde_json::Value {
        let mut e = extra.to_vec();
        e.push("--json");
        let (ok, stdout, stderr) = run(&e);
        assert!(ok, "{extra:?}: {stderr}");
        serde_json::from_str(&stdout).expect("summary JSON")
    };
    let auto = json(&[]);
    assert_eq!(auto["illumination_setting"], "auto");
    let rule = auto["illumination"]["applied"]
        .as_str()
        .expect("applied")
        .to_string();
    assert_eq!(rule, "falloff+gains", "{}", auto["illumination"]["reason"]);
    // The relief figure (issue 19) reaches the summary and map.json: a flat floor, no warning.
    let map: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("map").join("map.json")).unwrap())
            .unwrap();
    for (what, fit) in [
        ("summary", &auto["planar_fit"]),
        ("map.json", &map["planar_fit"]),
    ] {
        let median = fit["median_px"].as_f64().unwrap_or(f64::NAN);
        // At or under the 1-px inlier threshold on a plane, 0.5 px allowed for noise.
        assert!(median <= 1.5 && fit["warning"].is_null(), "{what}: {fit}");
    }
    assert!(
        auto["relief_warning"].is_null(),
        "{}",
        auto["relief_warning"]
    );
    let gains = json(&["--illumination", "gains"]);
    assert_eq!(gains["illumination_setting"], "gains");
    assert_eq!(gains["illumination"]["applied"], "gains");
    let reason = gains["illumination"]["reason"].as_str().expect("reason");
    assert!(
        reason.starts_with("gains as asked") && reason.contains("would have applied falloff+gains"),
        "{reason}"
    );
    // none: not estimated at all, as --no-illumination.
    for flag in [&["--illumination", "none"][..], &["--no-illumination"][..]] {
        let s = json(flag);
        assert_eq!(s["illumination_setting"], "none", "{flag:?}");
        assert!(s["illumination"].is_null(), "{flag:?}");
    }
    // The summary line names the form, the setting and the reason.
    let (ok, stdout, stderr) = run(&["--illumination", "full"]);
    assert!(ok, "{stderr}");
    assert!(
        stdout.contains("illumination: falloff+gains (falloff+gains): falloff+gains as asked"),
        "{stdout}"
    );
    // The conflicting pair and an unknown form are refused before any work.
    for (extra, expect) in [
        (
            &["--no-illumination", "--illumination", "gains"][..],
            "cannot be used with",
        ),
        (&["--illumination", "lamp"][..], "invalid value"),
    ] {
        let (ok, _, stderr) = run(extra);
        assert!(!ok && stderr.contains(expect), "{extra:?}: {stderr}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
