//! Video input (issue 21): a simulated survey encoded by ffmpeg (H.264 and HEVC) builds the
//! same map as its frames, keeps its timestamps, and localizes at them; keyframes chosen by
//! overlap match what the survey's truth implies; damaged, empty and stream-less files and a
//! missing ffmpeg are clear errors that lose nothing.

use std::path::{Path, PathBuf};
use std::process::Command;

use mosaicnav::geometry::{Homography, image_corners, transfer};
use mosaicnav::keyframes::{
    KeyframeError, KeyframeRule, VideoInput, build_from_video, overlap_with, select,
};
use mosaicnav::mosaic::MosaicConfig;
use mosaicnav::mosaic::build::{BuildOptions, build};
use mosaicnav::mosaic::map::{Map, from_rows};
use mosaicnav::progress::Quiet;
use mosaicnav::sim::{
    Effects, Flight, Intrinsics, Mount, Pattern, SurveyOptions, SurveySpec, VehicleParams,
    WorldSource, WorldSpec, run_survey,
};
use mosaicnav::video::{TimeRange, VideoError, VideoReader};

use crate::common::{ffmpeg, gpu, mosaicnav_output as mosaicnav};

/// The rate the surveys are encoded at, Hz.
const FPS: f64 = 10.0;

/// The survey's camera altitude, metres (the metric builds are given it).
const ALTITUDE_M: f64 = 1.5;

fn scratch(name: &str) -> PathBuf {
    crate::common::scratch(&format!("video-{name}"))
}

/// A simulated survey into `dir`: one lawnmower lane of `frames` 320×240 frames that overlap
/// by `overlap` along the track (a dense one is what a video camera records).
fn survey(ctx: &mosaicnav::gpu::GpuContext, dir: &Path, frames: usize, overlap: f64) {
    let opts = SurveyOptions {
        world: WorldSource::Procedural(WorldSpec {
            seed: 21,
            width: 1024,
            height: 1024,
            metres_per_pixel: 0.005,
        }),
        spec: SurveySpec {
            pattern: Pattern::Lawnmower,
            flight: Flight::Kinematic,
            altitude: ALTITUDE_M,
            forward_overlap: overlap,
            side_overlap: 0.3,
            max_frames: Some(frames),
            ..SurveySpec::default()
        },
        intrinsics: Intrinsics::with_size(320, 240).expect("intrinsics"),
        mount: Mount::default(),
        effects: Effects::default(),
        vehicle: VehicleParams::default(),
        noise_seed: 1,
        out: dir.to_path_buf(),
        force: true,
    };
    run_survey(ctx, &opts, |_, _| {}).expect("survey");
}

/// Encodes the survey's frames at [`FPS`] with `codec` (libx264 or libx265) into `out`, as a
/// camera would: 4:2:0 chroma, CRF 10 (high quality, not lossless).
fn encode(survey: &Path, codec: &str, out: &Path, faststart: bool) {
    let mut cmd = Command::new("ffmpeg");
    cmd.args([
        "-hide_banner",
        "-loglevel",
        "error",
        "-y",
        "-framerate",
        "10",
        "-i",
    ])
    .arg(survey.join("frame_%05d.png"))
    .args(["-c:v", codec, "-crf", "10", "-pix_fmt", "yuv420p"]);
    if codec == "libx265" {
        cmd.args(["-x265-params", "log-level=error"]);
    }
    if faststart {
        cmd.args(["-movflags", "+faststart"]);
    }
    let st = cmd.arg(out).status().expect("ffmpeg runs");
    assert!(st.success(), "ffmpeg could not encode with {codec}");
}

fn truth_homographies(dir: &Path) -> Vec<Homography> {
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).expect("truth"))
            .expect("parses");
    truth["frames"]
        .as_array()
        .expect("frames")
        .iter()
        .map(|f| {
            let rows: [[f64; 3]; 3] =
                serde_json::from_value(f["h_frame_to_world"].clone()).expect("3×3");
            from_rows(&rows)
        })
        .collect()
}

fn frame_files(dir: &Path, n: usize) -> Vec<PathBuf> {
    (0..n)
        .map(|k| dir.join(format!("frame_{k:05}.png")))
        .collect()
}

/// The build's options; `altitude_m` makes the map metric.
fn options(inputs: Vec<PathBuf>, out: PathBuf, altitude_m: Option<f64>) -> BuildOptions {
    BuildOptions {
        inputs,
        out,
        force: false,
        mosaic: MosaicConfig::default(),
        calib: None,
        altitude_m,
        render: Default::default(),
        illumination: None,
        frame_memory: Default::default(),
        geotiff: None,
        tiles: None,
        raster: Default::default(),
    }
}

/// Each frame's corners in the map's reference frame (H_ref⁻¹ · H_k): the geometry, free of
/// where each build put its canvas.
fn corners_in_reference(map: &Map) -> Vec<Option<Vec<nalgebra::Point2<f64>>>> {
    let hs: Vec<Option<Homography>> = map
        .file
        .frames
        .iter()
        .map(|f| f.h_frame_to_mosaic.as_ref().map(from_rows))
        .collect();
    let href_inv = hs[map.file.reference.frame]
        .expect("reference placed")
        .try_inverse()
        .expect("invertible");
    let (w, h) = (map.file.frame_width as f64, map.file.frame_height as f64);
    hs.iter()
        .map(|hk| {
            hk.map(|hk| {
                image_corners(w, h)
                    .iter()
                    .map(|c| transfer(&(href_inv * hk), c).expect("finite"))
                    .collect()
            })
        })
        .collect()
}

/// The largest distance between the frames' corners as two builds place them in their
/// reference frame, pixels.
fn chain_difference(
    a: &[Option<Vec<nalgebra::Point2<f64>>>],
    b: &[Option<Vec<nalgebra::Point2<f64>>>],
) -> f64 {
    let mut worst = 0.0f64;
    for (a, b) in a.iter().zip(b) {
        let (a, b) = (a.as_ref().expect("placed"), b.as_ref().expect("placed"));
        for (p, q) in a.iter().zip(b) {
            worst = worst.max((p - q).norm());
        }
    }
    worst
}

/// The largest distance between frame k's corners placed in frame k − 1 by two maps,
/// pixels, over every consecutive pair.
fn worst_pair_difference(a: &Map, b: &Map) -> f64 {
    let hs = |m: &Map| -> Vec<Homography> {
        m.file
            .frames
            .iter()
            .map(|f| from_rows(f.h_frame_to_mosaic.as_ref().expect("placed")))
            .collect()
    };
    let (ha, hb) = (hs(a), hs(b));
    let (w, h) = (a.file.frame_width as f64, a.file.frame_height as f64);
    let mut worst = 0.0f64;
    for k in 1..ha.len().min(hb.len()) {
        let ra = ha[k - 1].try_inverse().expect("invertible") * ha[k];
        let rb = hb[k - 1].try_inverse().expect("invertible") * hb[k];
        for c in image_corners(w, h) {
            let d = transfer(&ra, &c).expect("finite") - transfer(&rb, &c).expect("finite");
            worst = worst.max(d.norm());
        }
    }
    worst
}

#[test]
fn h264_and_hevc_videos_build_the_frames_geometry_at_their_timestamps() {
    let Some(ctx) = gpu() else { return };
    let Some(()) = ffmpeg() else { return };
    let dir = scratch("geometry");
    let n = 14;
    survey(ctx, &dir.join("survey"), n, 0.8);
    let frames = build(
        ctx,
        &options(
            frame_files(&dir.join("survey"), n),
            dir.join("map-frames"),
            None,
        ),
        &Quiet,
    )
    .expect("build from frames");
    assert_eq!(frames.frames_used, n, "every frame drawn from the files");
    let reference = corners_in_reference(&Map::load(&dir.join("map-frames")).expect("loads"));
    for (codec, ext) in [("libx264", "mp4"), ("libx265", "mkv")] {
        let video = dir.join(format!("survey-{codec}.{ext}"));
        encode(&dir.join("survey"), codec, &video, false);
        let out = dir.join(format!("map-{codec}"));
        let input = VideoInput {
            range: TimeRange::default(),
            rule: KeyframeRule::Every(1),
        };
        let opts = options(vec![video.clone()], out.clone(), None);
        let s = build_from_video(ctx, &opts, &input, &Quiet)
            .unwrap_or_else(|e| panic!("build from {codec}: {e}"));
        assert_eq!(
            (s.video.frames.decoded, s.video.frames.kept),
            (n, n),
            "{codec}"
        );
        assert_eq!(s.video.decode.damaged, None, "{codec}");
        assert_eq!(s.build.frames_used, n, "{codec}");
        // The keyframe files were scratch: the map holds its three files only.
        let mut entries: Vec<String> = std::fs::read_dir(&out)
            .expect("map")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        entries.sort();
        assert_eq!(entries, ["map.json", "mask.png", "mosaic.png"], "{codec}");
        let map = Map::load(&out).expect("video map loads");
        for (k, f) in map.file.frames.iter().enumerate() {
            assert_eq!(f.path, video.display().to_string(), "{codec} frame {k}");
            // ffmpeg prints times to the microsecond: 1 µs is rounding.
            let t = f.t.expect("a video frame has its time");
            assert!(
                (t - k as f64 / FPS).abs() < 1e-6,
                "{codec} frame {k} at {t} s"
            );
        }
        assert_eq!(map.file.reference.frame, {
            let m = Map::load(&dir.join("map-frames")).expect("loads");
            m.file.reference.frame
        });
        // Same geometry as from the frames. Each frame against its predecessor: within
        // 0.5 px at the corners, the bound (measured 0.15 px: the codec's noise, a
        // grey level or two, moves each registration by hundredths of a pixel). Against the
        // reference frame those differences add up along the chain: 1 px over the 13 pairs
        // (measured 0.55 px at the far end; the frames' own build moves as much for a
        // ±2-level rounding of its input, so this is the registration's noise, not the video
        // path's). Both builds are without a scale: the metric stage's pose fit would add
        // its own sensitivity to the comparison.
        let video_corners = corners_in_reference(&map);
        let frames_map = Map::load(&dir.join("map-frames")).expect("loads");
        let (worst_pair, worst_chain) = (
            worst_pair_difference(&frames_map, &map),
            chain_difference(&reference, &video_corners),
        );
        eprintln!(
            "{codec}: corners within {worst_pair:.3} px pair by pair, {worst_chain:.3} px from \
             the reference frame, of the frames' build"
        );
        assert!(
            worst_pair < 0.5,
            "{codec}: a pair differs by {worst_pair:.3} px"
        );
        assert!(
            worst_chain < 1.0,
            "{codec}: the chain differs by {worst_chain:.3} px"
        );
    }

    // The CLI's default for a video: keyframes at 60 % overlap, here into a metric map.
    let video = dir.join("survey-libx264.mp4");
    let metric = dir.join("map-metric");
    let (ok, stdout, stderr) = mosaicnav(&[
        "build",
        video.to_str().expect("utf-8"),
        "--out",
        metric.to_str().expect("utf-8"),
        "--altitude",
        "1.5",
        "--json",
    ]);
    assert!(ok, "build from the video failed: {stderr}");
    let summary: serde_json::Value = serde_json::from_str(&stdout).expect("one JSON summary");
    let counts = &summary["video"]["frames"];
    assert_eq!(summary["video"]["rule"], "overlap 0.6");
    assert_eq!(
        (counts["decoded"].as_u64(), counts["tracked"].as_u64()),
        (Some(n as u64), Some(n as u64))
    );
    let kept = counts["kept"].as_u64().expect("kept");
    // 80 % overlap a frame: every second frame falls under 60 %, and the last is kept.
    assert!(kept >= 2 && kept < n as u64, "{kept} of {n} kept");
    assert_eq!(summary["frames"].as_u64(), Some(kept));
    assert!(
        stderr.contains(&format!("{n} frames decoded, {n} tracked, {kept} kept")),
        "{stderr}"
    );

    // `localize` on the video: every frame at its own timestamp, through the CLI, and the
    // estimate as a TUM trajectory.
    let tum = dir.join("estimate.tum");
    let (ok, stdout, stderr) = mosaicnav(&[
        "localize",
        "--map",
        metric.to_str().expect("utf-8"),
        video.to_str().expect("utf-8"),
        "--offline",
        "--json",
        "--tum",
        tum.to_str().expect("utf-8"),
    ]);
    assert!(ok, "localize on the video failed: {stderr}");
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object a line"))
        .collect();
    assert_eq!(lines.len(), n, "one estimate per frame");
    let mut localized = Vec::new();
    for (k, l) in lines.iter().enumerate() {
        let t = l["t"].as_f64().expect("t");
        assert!((t - k as f64 / FPS).abs() < 1e-6, "frame {k} at {t} s");
        if l["ok"] == true {
            localized.push(t);
        }
    }
    // The lane's end turn (the frame turns by tens of degrees a frame there) may cost the
    // matcher a frame or two; the video's frames are otherwise all placed (13 of 14 here).
    assert!(
        localized.len() + 2 >= n,
        "{} of {n} localized",
        localized.len()
    );
    let rows: Vec<Vec<f64>> = std::fs::read_to_string(&tum)
        .expect("tum written")
        .lines()
        .map(|l| l.split(' ').map(|v| v.parse().expect("a number")).collect())
        .collect();
    assert_eq!(
        rows.len(),
        localized.len(),
        "one TUM row per localized frame"
    );
    for (r, t) in rows.iter().zip(&localized) {
        assert_eq!(r.len(), 8, "t x y z qx qy qz qw");
        assert!(
            (r[0] - t).abs() < 1e-6,
            "TUM row at {} s, frame at {t} s",
            r[0]
        );
        // The camera flies level at the survey's altitude (Z down: −1.5 m). 5 cm: the
        // metric stage's altitude from each frame's scale, 3 % of the altitude.
        assert!(
            (r[3] + ALTITUDE_M).abs() < 0.05,
            "TUM row {t} s: z {} m",
            r[3]
        );
        let q = (r[4] * r[4] + r[5] * r[5] + r[6] * r[6] + r[7] * r[7]).sqrt();
        assert!((q - 1.0).abs() < 1e-6, "TUM row {t} s: |q| = {q}");
    }
    // --start/--end: the frames from 0.45 s to 0.95 s are those at 0.5 … 0.9 s.
    let (ok, stdout, stderr) = mosaicnav(&[
        "localize",
        "--map",
        metric.to_str().expect("utf-8"),
        video.to_str().expect("utf-8"),
        "--offline",
        "--json",
        "--start",
        "0.45",
        "--end",
        "0.95",
    ]);
    assert!(ok, "{stderr}");
    let times: Vec<f64> = stdout
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).expect("json")["t"]
                .as_f64()
                .expect("t")
        })
        .collect();
    let expected = [0.5, 0.6, 0.7, 0.8, 0.9];
    assert_eq!(times.len(), expected.len(), "{times:?}");
    for (t, e) in times.iter().zip(expected) {
        assert!((t - e).abs() < 1e-6, "{times:?}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// The keyframes the rule keeps when the motion is known exactly (the survey's truth): the
/// count the tracked selection must come near.
fn kept_by_truth(hs: &[Homography], target: f64, w: usize, h: usize) -> usize {
    let mut last = 0;
    let mut kept = 1;
    for k in 1..hs.len() {
        let to_last = hs[last].try_inverse().expect("invertible") * hs[k];
        if overlap_with(&to_last, w, h) < target {
            last = k;
            kept += 1;
        }
    }
    // The rule keeps the last frame of the range too.
    if last != hs.len() - 1 {
        kept += 1;
    }
    kept
}

#[test]
fn keyframes_by_overlap_keep_what_the_truth_implies() {
    let Some(ctx) = gpu() else { return };
    let Some(()) = ffmpeg() else { return };
    let dir = scratch("keyframes");
    let n = 40;
    // 95 % forward overlap: a video's dense frames (each moves 5 % of the frame on).
    survey(ctx, &dir.join("survey"), n, 0.95);
    let video = dir.join("survey.mp4");
    encode(&dir.join("survey"), "libx264", &video, false);
    let before = std::fs::read(&video).expect("video");
    let truth = truth_homographies(&dir.join("survey"));
    for target in [0.6, 0.8] {
        let expected = kept_by_truth(&truth, target, 320, 240);
        let mut reader = VideoReader::open(&video, TimeRange::default()).expect("opens");
        let mut times = Vec::new();
        let counts = select(
            ctx,
            &mut reader,
            KeyframeRule::Overlap(target),
            &Quiet,
            |f| {
                times.push(f.t);
                Ok(())
            },
        )
        .expect("selection");
        let report = reader.finish().expect("decode ends");
        assert_eq!(report.damaged, None);
        assert_eq!((counts.decoded, counts.tracked), (n, n));
        assert_eq!(counts.kept, times.len());
        // ±20 % of what the target implies, the bound: the tracker's motion drifts
        // from the truth by a fraction of a pixel a frame, which moves a crossing by a frame.
        let err = (counts.kept as f64 - expected as f64).abs() / expected as f64;
        assert!(
            err <= 0.2,
            "overlap {target}: kept {} frames, the truth implies {expected}",
            counts.kept
        );
        // Kept frames keep their times, the first and last of the video among them.
        assert_eq!(times.first().copied(), Some(0.0));
        assert!((times.last().expect("kept") - (n - 1) as f64 / FPS).abs() < 1e-6);
        for t in &times {
            let k = t * FPS;
            assert!((k - k.round()).abs() < 1e-5, "time {t} s is not a frame's");
        }
        eprintln!(
            "overlap {target}: {} decoded, {} tracked, {} kept (truth: {expected})",
            counts.decoded, counts.tracked, counts.kept
        );
    }
    // Every N: frames 0, N, 2N, … untracked.
    let mut reader = VideoReader::open(&video, TimeRange::default()).expect("opens");
    let mut numbers = Vec::new();
    let counts = select(ctx, &mut reader, KeyframeRule::Every(7), &Quiet, |f| {
        numbers.push(f.number);
        Ok(())
    })
    .expect("selection");
    reader.finish().expect("decode ends");
    assert_eq!(counts.tracked, 0);
    assert_eq!(numbers, [0, 7, 14, 21, 28, 35]);
    assert_eq!(
        std::fs::read(&video).expect("video"),
        before,
        "the video was changed"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn damaged_empty_and_streamless_videos_are_clear_errors_that_lose_nothing() {
    let Some(ctx) = gpu() else { return };
    let Some(()) = ffmpeg() else { return };
    let dir = scratch("damaged");
    let n = 12;
    survey(ctx, &dir.join("survey"), n, 0.8);
    let every = VideoInput {
        range: TimeRange::default(),
        rule: KeyframeRule::Every(1),
    };
    let refused = |video: &Path, what: &str| {
        let out = dir.join("map-refused");
        let before = std::fs::read(video).expect("input");
        let e = build_from_video(
            ctx,
            &options(vec![video.to_path_buf()], out.clone(), None),
            &every,
            &Quiet,
        )
        .expect_err("refused");
        let msg = format!("{e}");
        assert!(msg.contains(what), "{}: {msg}", video.display());
        assert!(!out.exists(), "a refused build left {}", out.display());
        assert_eq!(std::fs::read(video).expect("input"), before);
        e
    };

    // Zero-length file.
    let empty = dir.join("empty.mp4");
    std::fs::write(&empty, b"").expect("write");
    assert!(matches!(
        refused(&empty, "the file is empty"),
        KeyframeError::Video(VideoError::EmptyFile { .. })
    ));
    // Audio only: no video stream.
    let audio = dir.join("audio.mp4");
    let st = Command::new("ffmpeg")
        .args([
            "-hide_banner",
            "-loglevel",
            "error",
            "-y",
            "-f",
            "lavfi",
            "-i",
            "sine=d=1",
        ])
        .arg(&audio)
        .status()
        .expect("ffmpeg");
    assert!(st.success());
    refused(&audio, "no video stream (only audio)");
    // An mp4 cut before its index (ffmpeg writes the index at the end): nothing decodable.
    let whole = dir.join("whole.mp4");
    encode(&dir.join("survey"), "libx264", &whole, false);
    let bytes = std::fs::read(&whole).expect("video");
    let cut = dir.join("cut.mp4");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    refused(&cut, "truncated or corrupt");

    // An mp4 with its index first, cut: the frames before the cut build, reported damaged.
    let faststart = dir.join("faststart.mp4");
    encode(&dir.join("survey"), "libx264", &faststart, true);
    let bytes = std::fs::read(&faststart).expect("video");
    let truncated = dir.join("truncated.mp4");
    std::fs::write(&truncated, &bytes[..bytes.len() * 3 / 5]).expect("write");
    let out = dir.join("map-truncated");
    let s = build_from_video(
        ctx,
        &options(vec![truncated.clone()], out.clone(), None),
        &every,
        &Quiet,
    )
    .expect("the decodable frames build");
    let damaged = s.video.decode.damaged.clone().expect("reported damaged");
    assert!(damaged.contains("truncated or corrupt"), "{damaged}");
    assert!(
        s.video.frames.decoded >= 2 && s.video.frames.decoded < n,
        "{} frames decoded of {n}",
        s.video.frames.decoded
    );
    assert_eq!(s.video.decode.listed_frames, Some(n as u64));
    assert!(Map::load(&out).is_ok());
    assert_eq!(
        std::fs::read(&truncated).expect("input").len(),
        bytes.len() * 3 / 5
    );
    // A TUM trajectory needs metres: refused on this map (built without a scale) before any
    // work, and nothing written.
    let tum = dir.join("refused.tum");
    let (ok, _, stderr) = mosaicnav(&[
        "localize",
        "--map",
        out.to_str().expect("utf-8"),
        truncated.to_str().expect("utf-8"),
        "--tum",
        tum.to_str().expect("utf-8"),
    ]);
    assert!(!ok && stderr.contains("the map is not metric"), "{stderr}");
    assert!(!tum.exists());
    // The CLI says so on stderr.
    let (ok, _, stderr) = mosaicnav(&[
        "build",
        truncated.to_str().expect("utf-8"),
        "--out",
        dir.join("map-cli").to_str().expect("utf-8"),
        "--every",
        "1",
    ]);
    assert!(ok, "{stderr}");
    assert!(
        stderr.contains("warning: the video is truncated or corrupt"),
        "{stderr}"
    );
    assert!(stderr.contains("frames decoded"), "{stderr}");
    // --tiles from a video: the tile folder is written beside the map, and refused (before
    // any work, nothing written) where it is the map folder.
    let tiles = dir.join("tiles-video");
    let (ok, _, stderr) = mosaicnav(&[
        "build",
        truncated.to_str().expect("utf-8"),
        "--out",
        dir.join("map-tiles").to_str().expect("utf-8"),
        "--every",
        "1",
        "--tiles",
        tiles.to_str().expect("utf-8"),
    ]);
    assert!(ok, "{stderr}");
    assert!(tiles.join("tiles.json").is_file() && tiles.join("0/0/0.png").is_file());
    let same = dir.join("map-same");
    let (ok, _, stderr) = mosaicnav(&[
        "build",
        truncated.to_str().expect("utf-8"),
        "--out",
        same.to_str().expect("utf-8"),
        "--every",
        "1",
        "--tiles",
        same.to_str().expect("utf-8"),
    ]);
    assert!(!ok && !stderr.contains("panicked"), "{stderr}");
    assert!(!same.exists(), "a refused build wrote {}", same.display());

    // Logging: -v shows mosaicnav's debug notes (the ffmpeg command), -q hides them, and
    // RUST_LOG overrides -q.
    let localize = |flag: &str, rust_log: Option<&str>| -> String {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_mosaicnav"));
        cmd.args([flag, "localize", "--map"])
            .arg(&out)
            .arg(&truncated)
            .args(["--end", "0.1"])
            .env("XDG_RUNTIME_DIR", "/tmp")
            .env_remove("RUST_LOG");
        if let Some(l) = rust_log {
            cmd.env("RUST_LOG", l);
        }
        let o = cmd.output().expect("runs");
        let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(o.status.success(), "{flag} {rust_log:?}: {stderr}");
        stderr
    };
    let note = "[DEBUG mosaicnav::video] decoding";
    assert!(
        localize("-v", None).contains(note),
        "-v shows the debug notes"
    );
    assert!(!localize("-q", None).contains("DEBUG"), "-q hides them");
    assert!(
        localize("-q", Some("mosaicnav=debug")).contains(note),
        "RUST_LOG overrides -q"
    );

    // Video flags on image files, two videos, a bad range: refused before any work.
    let frame = dir.join("survey/frame_00000.png");
    for (args, what) in [
        (
            vec!["build", frame.to_str().expect("utf-8"), "--every", "2"],
            "--every applies to a video input only",
        ),
        (
            vec![
                "build",
                faststart.to_str().expect("utf-8"),
                whole.to_str().expect("utf-8"),
            ],
            "give one video, alone",
        ),
        (
            vec![
                "build",
                faststart.to_str().expect("utf-8"),
                "--start",
                "2",
                "--end",
                "1",
            ],
            "must be after --start",
        ),
        (
            vec![
                "build",
                faststart.to_str().expect("utf-8"),
                "--overlap",
                "1.5",
            ],
            "strictly between 0 and 1",
        ),
    ] {
        let out = dir.join("map-flags");
        let mut a = args.clone();
        a.extend(["--out", out.to_str().expect("utf-8")]);
        let (ok, _, stderr) = mosaicnav(&a);
        assert!(!ok && stderr.contains(what), "{a:?}: {stderr}");
        assert!(!out.exists());
    }

    // No ffmpeg on PATH: a clear error naming what to install, no panic.
    let out = Command::new(env!("CARGO_BIN_EXE_mosaicnav"))
        .args(["build", faststart.to_str().expect("utf-8"), "--out"])
        .arg(dir.join("map-no-ffmpeg"))
        .env("PATH", dir.join("no-such-bin"))
        .output()
        .expect("runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(
        stderr.contains("cannot run `ffprobe`") && stderr.contains("apt-get install ffmpeg"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
