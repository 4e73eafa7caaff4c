//! Calibration files (issue 21): OpenCV's own `cv::FileStorage` YAML and XML, written by the
//! peers' OpenCV, read into the same camera; and the five-coefficient undistortion against
//! `cv2.undistortPoints` (iterated to convergence) and `cv2.projectPoints` on a grid over the frame.

use std::process::Command;

use mosaicnav::geometry::camera::Intrinsics;
use nalgebra::Vector2;

use crate::common::peer;

/// Writes cv.yml and cv.xml into argv[1] and prints, for a grid of distorted pixels,
/// OpenCV's undistorted pixels and those distorted again by projectPoints, as JSON.
const SCRIPT: &str = r#"
import sys, json
import numpy as np, cv2
out = sys.argv[1]
K = np.array([[500.5, 0, 320.25], [0, 501.5, 240.75], [0, 0, 1]])
D = np.array([-0.2, 0.05, 0.001, -0.002, 0.01]).reshape(5, 1)
for ext in ("yml", "xml"):
    fs = cv2.FileStorage(f"{out}/cv.{ext}", cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", D)
    fs.write("avg_reprojection_error", 0.31)
    fs.release()
pts = np.array([[x, y] for y in np.linspace(0, 479, 7) for x in np.linspace(0, 639, 9)],
               dtype=np.float64).reshape(-1, 1, 2)
crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
und = cv2.undistortPoints(pts, K, D, None, None, K, crit).reshape(-1, 2)
norm = cv2.undistortPoints(pts, K, D, None, None, None, crit).reshape(-1, 2)
obj = np.hstack([norm, np.ones((len(norm), 1))])
again, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), K, D)
json.dump({"points": pts.reshape(-1, 2).tolist(), "undistorted": und.tolist(),
           "redistorted": again.reshape(-1, 2).tolist()}, sys.stdout)
"#;

#[test]
fn opencv_calibration_files_and_undistortion_agree_with_opencv() {
    let Some((python, _)) = peer() else { return };
    let dir = crate::common::scratch("calibration-opencv");
    std::fs::create_dir_all(&dir).expect("scratch");
    let out = Command::new(&python)
        .args(["-c", SCRIPT])
        .arg(&dir)
        .output()
        .expect("the peer's Python runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let expected = Intrinsics {
        width: 640,
        height: 480,
        fx: 500.5,
        fy: 501.5,
        cx: 320.25,
        cy: 240.75,
        k1: -0.2,
        k2: 0.05,
        p1: 0.001,
        p2: -0.002,
        k3: 0.01,
    };
    for name in ["cv.yml", "cv.xml"] {
        let intr = Intrinsics::load(&dir.join(name))
            .unwrap_or_else(|e| panic!("{name}: {e} ({:?})", std::error::Error::source(&e)));
        assert_eq!(intr, expected, "{name}");
    }
    let pts = |key: &str| -> Vec<Vector2<f64>> {
        v[key]
            .as_array()
            .expect("points")
            .iter()
            .map(|p| Vector2::new(p[0].as_f64().expect("x"), p[1].as_f64().expect("y")))
            .collect()
    };
    let (points, undistorted, redistorted) =
        (pts("points"), pts("undistorted"), pts("redistorted"));
    let mut worst_undistort = 0.0f64;
    let mut worst_distort = 0.0f64;
    for ((p, u), r) in points.iter().zip(&undistorted).zip(&redistorted) {
        worst_undistort = worst_undistort.max((expected.undistort(*p) - u).norm());
        worst_distort = worst_distort.max((expected.distort(*u) - r).norm());
    }
    // 1e-6 px: both iterate the same fixed point to convergence (OpenCV to 1e-15 in
    // normalized units, ours 20 steps), so what is left is rounding and the stop.
    assert!(
        worst_undistort < 1e-6,
        "undistort differs from OpenCV by {worst_undistort:e} px"
    );
    // The forward model is closed-form on both sides: 1e-9 px is f64 rounding.
    assert!(
        worst_distort < 1e-9,
        "distort differs from OpenCV by {worst_distort:e} px"
    );
    // The grid's corners do move (the test is not of the identity).
    let moved = points
        .iter()
        .zip(&undistorted)
        .map(|(p, u)| (p - u).norm())
        .fold(0.0f64, f64::max);
    assert!(moved > 20.0, "{moved}");
    std::fs::remove_dir_all(&dir).ok();
}
