//! What the tests need from the machine, and how a missing piece is reported.
//!
//! A test that needs the GPU, `../shared/data`, the peers' Python or FFmpeg fails when that is
//! missing. Locally (never when `CI` is set) `MOSAICNAV_ALLOW_SKIP=1` turns that failure into
//! a skip that prints why; the default is to fail, because cargo hides the output of passing
//! tests and a quiet skip would read as a pass.

use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

use mosaicnav::gpu::GpuContext;
use mosaicnav::rng::SplitMix64;

fn may_skip() -> bool {
    std::env::var_os("CI").is_none() && std::env::var_os("MOSAICNAV_ALLOW_SKIP").is_some()
}

/// Fails (or, where allowed, skips) with `why`. Returns `None` when the caller should skip.
pub fn missing<T>(why: &str) -> Option<T> {
    if may_skip() {
        eprintln!("SKIPPED (MOSAICNAV_ALLOW_SKIP): {why}");
        None
    } else {
        panic!("{why} (set MOSAICNAV_ALLOW_SKIP=1 to skip locally)");
    }
}

/// The shared device, opened once for the whole binary; logs the adapter the first time.
pub fn gpu() -> Option<&'static GpuContext> {
    gpu_arc_ref().map(|c| &**c)
}

/// The same device, owned (the localizer shares it with its matcher thread).
pub fn gpu_arc() -> Option<Arc<GpuContext>> {
    gpu_arc_ref().cloned()
}

fn gpu_arc_ref() -> Option<&'static Arc<GpuContext>> {
    static CTX: OnceLock<Result<Arc<GpuContext>, String>> = OnceLock::new();
    let ctx = CTX.get_or_init(|| {
        let r = GpuContext::new().map_err(|e| e.to_string());
        if let Ok(c) = &r {
            eprintln!("tests run on GPU adapter: {}", c.describe());
        }
        r.map(Arc::new)
    });
    match ctx {
        Ok(c) => Some(c),
        Err(e) => missing(&format!("GPU tests need an adapter: {e}")),
    }
}

/// `../shared/data/<sub>`, the real image sets.
pub fn data(sub: &str) -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(sub);
    if p.is_dir() {
        Some(p)
    } else {
        missing(&format!(
            "this test needs the real image set {} (the ../shared folder beside the checkout)",
            p.display()
        ))
    }
}

/// The Python with OpenCV that `../shared/peers/setup.sh` made, and `peer.py`.
pub fn peer() -> Option<(PathBuf, PathBuf)> {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/peers/peer.py");
    let python = std::env::var_os("MOSAICNAV_PEER_PYTHON")
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME")
                .map(|h| PathBuf::from(h).join(".cache/mosaicnav-peers/bin/python"))
        });
    match python {
        Some(py) if py.exists() && script.exists() => Some((py, script)),
        _ => missing(
            "this test compares with the peer: run ../shared/peers/setup.sh (or set MOSAICNAV_PEER_PYTHON)",
        ),
    }
}

/// FFmpeg's `ffmpeg` and `ffprobe` executables (the video tests encode with one and
/// mosaicnav decodes with both): `.ci/run` installs Debian's `ffmpeg`.
pub fn ffmpeg() -> Option<()> {
    let runs = |tool: &str| {
        std::process::Command::new(tool)
            .arg("-version")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    if runs("ffmpeg") && runs("ffprobe") {
        Some(())
    } else {
        missing("this test needs FFmpeg's ffmpeg and ffprobe on PATH (apt-get install ffmpeg)")
    }
}

/// A smooth random texture in [0, 1]: white noise blurred by a few box passes, contrast
/// stretched. Smooth enough that bilinear/cubic sampling is meaningful, rich enough for ZNCC.
pub fn texture(w: usize, h: usize, seed: u64) -> Vec<f32> {
    let mut rng = SplitMix64::new(seed);
    let mut v: Vec<f64> = (0..w * h).map(|_| rng.next_f64()).collect();
    for _ in 0..3 {
        let mut out = vec![0.0; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut s = 0.0;
                let mut n = 0.0;
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let (xx, yy) = (x as i64 + dx, y as i64 + dy);
                        if xx >= 0 && yy >= 0 && (xx as usize) < w && (yy as usize) < h {
                            s += v[yy as usize * w + xx as usize];
                            n += 1.0;
                        }
                    }
                }
                out[y * w + x] = s / n;
            }
        }
        v = out;
    }
    let (lo, hi) = v
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
    v.iter().map(|x| ((x - lo) / (hi - lo)) as f32).collect()
}

/// A fresh scratch path under `target/test-scratch` (removed if left by an earlier run; its
/// parent exists, the path itself does not).
pub fn scratch(name: &str) -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("target/test-scratch")
        .join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&p);
    std::fs::create_dir_all(p.parent().expect("parent")).expect("scratch dir");
    p
}

/// Runs the `mosaicnav` binary with no input: whether it succeeded, its stdout and its
/// stderr (which must never show a panic, whatever the input).
pub fn mosaicnav_output(args: &[&str]) -> (bool, String, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_mosaicnav"))
        .args(args)
        .env("XDG_RUNTIME_DIR", "/tmp")
        .stdin(std::process::Stdio::null())
        .output()
        .expect("the binary runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "panic on {args:?}: {stderr}");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr,
    )
}

/// Runs the `mosaicnav` binary: whether it succeeded, and its stderr (which must never show
/// a panic, whatever the input).
pub fn mosaicnav_cli(args: &[&str]) -> (bool, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_mosaicnav"))
        .args(args)
        .output()
        .expect("the binary runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "panic on {args:?}: {stderr}");
    (out.status.success(), stderr)
}

/// Runs the binary with `MOSAICNAV_PROFILE=1` and reads back the peak resident memory it
/// reports for itself (VmHWM of its own address space; a parent's `wait4` rusage would count
/// the test process's pages too, since Linux carries the pre-exec peak over). Returns
/// success, stdout, stderr and the peak in MiB.
pub fn cli_peak_mib(args: &[&str]) -> (bool, String, String, f64) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_mosaicnav"))
        .args(args)
        .env("XDG_RUNTIME_DIR", "/tmp")
        .env("MOSAICNAV_PROFILE", "1")
        .stdin(std::process::Stdio::null())
        .output()
        .expect("the binary runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "panic on {args:?}: {stderr}");
    let peak = stderr
        .lines()
        .find_map(|l| l.strip_prefix("profile peak memory (VmHWM): "))
        .and_then(|v| v.trim_end_matches(" MiB").parse::<f64>().ok())
        .unwrap_or_else(|| panic!("{args:?} reported no peak memory: {stderr}"));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    (out.status.success(), stdout, stderr, peak)
}

/// A copy of the map at `src` as a tiled map (map.json `raster: "tiff"`, one mosaic.tif
/// holding the mosaic and, as alpha, the mask; no PNGs), at `dst` (which may be `src`:
/// its PNGs are then removed).
pub fn tiled_copy(src: &std::path::Path, dst: &std::path::Path) {
    use mosaicnav::mosaic::geotiff::{GeoTiffWriter, Georef, TIFF_TILE};
    use mosaicnav::mosaic::map::{MAP_JSON, MOSAIC_TIF, MapRaster};
    use mosaicnav::raster::unit_to_u8;
    let map = mosaicnav::mosaic::map::Map::load(src).expect("the map");
    std::fs::create_dir_all(dst).expect("tiled map folder");
    let (w, h) = (map.width(), map.height());
    let (mosaic, mask) = (
        map.mosaic().expect("in memory"),
        map.mask().expect("in memory"),
    );
    let n = w * h;
    let mut rgba = Vec::with_capacity(4 * n);
    for i in 0..n {
        rgba.extend_from_slice(&[
            unit_to_u8(mosaic.data[i]),
            unit_to_u8(mosaic.data[n + i]),
            unit_to_u8(mosaic.data[2 * n + i]),
            unit_to_u8(mask.data[i]),
        ]);
    }
    let mut tif = GeoTiffWriter::create(
        &dst.join(MOSAIC_TIF),
        w as u32,
        h as u32,
        TIFF_TILE,
        Georef::None,
        None,
    )
    .expect("mosaic.tif");
    tif.put_rgba(0, 0, w, h, &rgba);
    tif.finish().expect("finish mosaic.tif");
    let mut file = map.file.clone();
    file.raster = MapRaster::Tiff;
    std::fs::write(
        dst.join(MAP_JSON),
        serde_json::to_string_pretty(&file).expect("json"),
    )
    .expect("map.json");
    if src == dst {
        for f in ["mosaic.png", "mask.png"] {
            std::fs::remove_file(dst.join(f)).expect("remove a PNG");
        }
    }
}

/// Runs `mosaicnav` with `args` (a `survey … --out dir`), then reads the survey's
/// `truth.json`: each frame's path and its true frame → world homography.
pub fn survey_with_truth(
    dir: &std::path::Path,
    args: &[&str],
) -> (Vec<String>, Vec<mosaicnav::geometry::Homography>) {
    let (ok, _, stderr) = mosaicnav_output(args);
    assert!(ok, "{args:?}: {stderr}");
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap();
    let (mut paths, mut homographies) = (Vec::new(), Vec::new());
    for f in truth["frames"].as_array().expect("frames") {
        paths.push(
            dir.join(f["path"].as_str().expect("path"))
                .display()
                .to_string(),
        );
        let rows = f["h_frame_to_world"].as_array().expect("rows");
        homographies.push(mosaicnav::geometry::Homography::from_fn(|i, j| {
            rows[i][j].as_f64().expect("number")
        }));
    }
    (paths, homographies)
}
