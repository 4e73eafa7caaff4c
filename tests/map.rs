//! A map folder's rules as `Map::load` holds them: a map a user edited, truncated or
//! assembled from two builds is refused with the rule it breaks named, never loaded with a
//! wrong size, scale or homography. Each case starts from a valid map (which must load) and
//! breaks one thing.

use std::path::Path;

use mosaicnav::geometry::Homography;
use mosaicnav::mosaic::map::{
    MAP_VERSION, Map, MapError, MapFile, MapFrame, ReferenceScale, to_rows, write_map,
    write_map_into_8bit,
};
use mosaicnav::raster::{GreyImage, PlanarRgb};
use mosaicnav::sim::Intrinsics;

use crate::common::{cli_peak_mib, scratch};

const W: usize = 40;
const H: usize = 30;

/// A small metric map of one frame, as `build` would write it.
fn write_valid(dir: &Path) {
    let mosaic = PlanarRgb {
        width: W,
        height: H,
        data: (0..3 * W * H).map(|i| (i % 255) as f32 / 255.0).collect(),
    };
    let mask = GreyImage::new(
        W,
        H,
        (0..W * H)
            .map(|i| if i % W < 20 { 1.0 } else { 0.0 })
            .collect(),
    )
    .expect("mask");
    let file = MapFile {
        version: MAP_VERSION,
        width: W as u32,
        height: H as u32,
        metres_per_pixel: Some(0.01),
        model: "similarity".into(),
        frame_width: 32,
        frame_height: 24,
        camera: Some(Intrinsics::with_size(32, 24).expect("camera")),
        h_mosaic_to_floor: Some(to_rows(&Homography::new(
            0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 1.0,
        ))),
        reference: ReferenceScale {
            frame: 0,
            scale: 1.0,
            altitude_m: Some(1.5),
        },
        frames: vec![MapFrame {
            path: "a.png".into(),
            status: "registered".into(),
            reason: None,
            h_frame_to_mosaic: Some(to_rows(&Homography::identity())),
            pose: None,
            inliers: 10,
            residual_px: 0.1,
            t: None,
        }],
        blend: "test".into(),
        model_selection: None,
        planar_fit: None,
        raster: mosaicnav::mosaic::map::MapRaster::Png,
    };
    write_map(dir, false, &file, &mosaic, &mask).expect("write map");
}

fn json(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("map.json")).expect("map.json"))
        .expect("JSON")
}

fn set_json(dir: &Path, v: &serde_json::Value) {
    std::fs::write(dir.join("map.json"), v.to_string()).expect("write map.json");
}

#[test]
fn maps_that_break_a_rule_are_refused_by_name() {
    let root = scratch("map-rules");
    std::fs::create_dir_all(&root).expect("scratch");
    let control = root.join("valid");
    write_valid(&control);
    let map = Map::load(&control).expect("the valid map loads");
    assert_eq!(
        (map.mosaic().unwrap().width, map.mosaic().unwrap().height),
        (W, H)
    );

    type Break = Box<dyn Fn(&Path)>;
    let edit = |f: fn(&mut serde_json::Value)| -> Break {
        Box::new(move |dir: &Path| {
            let mut v = json(dir);
            f(&mut v);
            set_json(dir, &v);
        })
    };
    let other_png = |name: &'static str, w: usize, h: usize| -> Break {
        Box::new(move |dir: &Path| {
            let p = dir.join(name);
            std::fs::remove_file(&p).expect("remove");
            if name == "mask.png" {
                GreyImage::filled(w, h, 1.0).save_png(&p).expect("png");
            } else {
                PlanarRgb {
                    width: w,
                    height: h,
                    data: vec![0.5; 3 * w * h],
                }
                .save_png(&p)
                .expect("png");
            }
        })
    };
    // (what breaks, how, words the error must hold)
    let cases: Vec<(&str, Break, &[&str])> = vec![
        (
            "map.json declares another size than mosaic.png",
            edit(|v| v["width"] = (W + 1).into()),
            &["mosaic", "41×30"],
        ),
        (
            "mosaic.png from another build",
            other_png("mosaic.png", W, H + 2),
            &["mosaic", "40×30"],
        ),
        (
            "mask.png from another build",
            other_png("mask.png", W + 2, H),
            &["mask", "40×30"],
        ),
        (
            "a zero-sized mosaic",
            edit(|v| v["height"] = 0.into()),
            &["40×0"],
        ),
        (
            "negative metres per pixel",
            edit(|v| v["metres_per_pixel"] = (-0.01).into()),
            &["metres_per_pixel"],
        ),
        (
            "zero metres per pixel",
            edit(|v| v["metres_per_pixel"] = 0.0.into()),
            &["metres_per_pixel"],
        ),
        (
            "a zero reference scale",
            edit(|v| v["reference"]["scale"] = 0.0.into()),
            &["reference scale"],
        ),
        (
            "a negative reference scale",
            edit(|v| v["reference"]["scale"] = (-1.0).into()),
            &["reference scale"],
        ),
        (
            "a camera with a negative focal length",
            edit(|v| v["camera"]["fx"] = (-10.0).into()),
            &["inconsistent", "fx"],
        ),
        (
            "a homography with a string in it",
            edit(|v| v["frames"][0]["h_frame_to_mosaic"][0][0] = "x".into()),
            &["map.json"],
        ),
        (
            "a homography with a row missing",
            edit(|v| {
                v["frames"][0]["h_frame_to_mosaic"]
                    .as_array_mut()
                    .expect("rows")
                    .pop();
            }),
            &["map.json"],
        ),
        (
            "no version",
            edit(|v| {
                v.as_object_mut().expect("object").remove("version");
            }),
            &["version"],
        ),
        (
            "another version",
            edit(|v| v["version"] = (MAP_VERSION + 1).into()),
            &["version"],
        ),
        (
            "no reference (a missing field)",
            edit(|v| {
                v.as_object_mut().expect("object").remove("reference");
            }),
            &["reference"],
        ),
        (
            "no frames (a missing field)",
            edit(|v| {
                v.as_object_mut().expect("object").remove("frames");
            }),
            &["frames"],
        ),
        (
            "truncated map.json",
            Box::new(|dir: &Path| {
                let text = std::fs::read_to_string(dir.join("map.json")).expect("read");
                std::fs::write(dir.join("map.json"), &text[..text.len() / 2]).expect("write");
            }),
            &["not json"],
        ),
        (
            // JSON holds no NaN or infinity; a literal past f64's range is the nearest a file
            // comes to a non-finite homography, and must not load as one.
            "an overflowing number in a homography",
            Box::new(|dir: &Path| {
                let text = std::fs::read_to_string(dir.join("map.json")).expect("read");
                let mut v = json(dir);
                v["frames"][0]["h_frame_to_mosaic"][0][0] = 12345.678.into();
                let edited = v.to_string().replace("12345.678", "1e999");
                assert_ne!(edited, text);
                std::fs::write(dir.join("map.json"), edited).expect("write");
            }),
            &["map.json"],
        ),
        (
            "no mask.png",
            Box::new(|dir: &Path| std::fs::remove_file(dir.join("mask.png")).expect("rm")),
            &["mask.png"],
        ),
        (
            "a tiled map without its mosaic.tif",
            edit(|v| v["raster"] = "tiff".into()),
            &["mosaic.tif", "missing"],
        ),
        (
            "a tiled map's mosaic.tif cut in half",
            Box::new(|dir: &Path| {
                crate::common::tiled_copy(dir, dir);
                let p = dir.join("mosaic.tif");
                let bytes = std::fs::read(&p).expect("read");
                std::fs::write(&p, &bytes[..bytes.len() / 2]).expect("write");
            }),
            &["mosaic.tif"],
        ),
        (
            "a tiled map's mosaic.tif of another size",
            Box::new(|dir: &Path| {
                crate::common::tiled_copy(dir, dir);
                let mut v = json(dir);
                v["width"] = (W - 4).into();
                set_json(dir, &v);
            }),
            &["mosaic.tif", "40×30", "36×30"],
        ),
        (
            "a tiled map whose mosaic.tif is a PNG",
            Box::new(|dir: &Path| {
                write_valid(&dir.join("other"));
                crate::common::tiled_copy(dir, dir);
                std::fs::copy(dir.join("other").join("mosaic.png"), dir.join("mosaic.tif"))
                    .expect("copy");
            }),
            &["mosaic.tif"],
        ),
    ];
    let mut refused = 0;
    for (k, (what, break_it, words)) in cases.iter().enumerate() {
        let dir = root.join(format!("case-{k}"));
        write_valid(&dir);
        break_it(&dir);
        match Map::load(&dir) {
            Ok(_) => panic!("{what}: the map loaded"),
            Err(e) => {
                // The whole chain, as the CLI prints it: a parse error's detail is the cause.
                let mut msg = e.to_string();
                let mut cause = std::error::Error::source(&e);
                while let Some(c) = cause {
                    msg.push_str(&format!(": {c}"));
                    cause = std::error::Error::source(c);
                }
                eprintln!("{what}: {msg}");
                for w in *words {
                    assert!(
                        msg.to_lowercase().contains(&w.to_lowercase()),
                        "{what}: {w:?} not in {msg:?}"
                    );
                }
                if matches!(e, MapError::Inconsistent { .. } | MapError::NotAMap { .. }) {
                    assert!(msg.contains(&*dir.to_string_lossy()), "{what}: {msg}");
                }
                refused += 1;
            }
        }
    }
    assert_eq!(refused, cases.len());
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn plan_on_a_map_folder_keeps_to_its_covered_region() {
    // `plan --map` reads the map's mask (README): the path runs from the start to the goal
    // through covered pixels only (the mask covers x < 20 of the 40 × 30 mosaic).
    let root = scratch("map-plan");
    std::fs::create_dir_all(&root).expect("scratch");
    let dir = root.join("map");
    write_valid(&dir);
    let map = Map::load(&dir).expect("map");
    let plan = |dir: &Path| {
        std::process::Command::new(env!("CARGO_BIN_EXE_mosaicnav"))
            .args(["plan", "--map"])
            .arg(dir)
            .args(["--from", "4,4", "--to", "15,25", "--json"])
            .env("XDG_RUNTIME_DIR", std::env::temp_dir())
            .output()
            .expect("the binary runs")
    };
    let out = plan(&dir);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "plan --map failed: {stderr}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let path: Vec<[f64; 2]> = serde_json::from_value(v["path"].clone()).expect("path points");
    assert!(path.len() >= 2, "{v}");
    // Cell centres of the planning grid: within one cell of the asked-for ends.
    let cell = v["grid"]["scale"].as_f64().expect("grid scale");
    let near = |p: [f64; 2], q: [f64; 2]| (p[0] - q[0]).hypot(p[1] - q[1]) <= cell;
    assert!(near(path[0], [4.0, 4.0]), "starts at {:?}", path[0]);
    assert!(
        near(path[path.len() - 1], [15.0, 25.0]),
        "ends at {:?}",
        path.last()
    );
    for p in &path {
        assert!(
            map.covered(p[0], p[1]),
            "{p:?} is outside the covered region"
        );
    }
    assert!(v["path_cost"].as_f64().is_some_and(|c| c > 0.0), "{v}");
    // A goal outside the covered region is refused, not planned to.
    let off = std::process::Command::new(env!("CARGO_BIN_EXE_mosaicnav"))
        .args(["plan", "--map"])
        .arg(&dir)
        .args(["--from", "4,4", "--to", "35,25", "--json"])
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .output()
        .expect("the binary runs");
    let stderr = String::from_utf8_lossy(&off.stderr);
    assert!(!off.status.success() && off.stdout.is_empty(), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let _ = std::fs::remove_dir_all(&root);
}

/// A map larger than the image crate's default decode allocation (512 MiB: 13,600² RGB is
/// 529 MiB) loads, whole, in `Map::load` and in `plan --map`: the map's rasters are held to
/// the size map.json declares and to what this machine can hold, not to a fixed cap (a
/// guard: a reader left at the crate's default limits refuses this map).
#[test]
fn a_map_past_the_image_crates_default_decode_limit_loads_and_plans() {
    const N: u32 = 13_600;
    assert!(
        u64::from(N) * u64::from(N) * 3 > 512 << 20,
        "not past the old limit"
    );
    let root = scratch("map-large");
    std::fs::create_dir_all(&root).expect("scratch");
    write_valid(&root.join("small"));
    let mut file = MapFile::read(&root.join("small")).expect("map.json");
    file.width = N;
    file.height = N;
    let inside = |v: u32| (N / 4..3 * N / 4).contains(&v);
    let dir = root.join("large");
    std::fs::create_dir_all(&dir).expect("map folder");
    {
        let mosaic = image::RgbImage::from_fn(N, N, |x, y| {
            image::Rgb([(x % 256) as u8, (y % 256) as u8, 128])
        });
        // Covered: the centred square of half the side.
        let mask = image::GrayImage::from_fn(N, N, |x, y| {
            image::Luma([if inside(x) && inside(y) { 255 } else { 0 }])
        });
        write_map_into_8bit(&dir, &file, &mosaic, &mask).expect("write the large map");
    }
    {
        let map = Map::load(&dir).expect("a map past 512 MiB loads");
        assert_eq!(
            (map.mosaic().unwrap().width, map.mosaic().unwrap().height),
            (N as usize, N as usize)
        );
        let c = f64::from(N) / 2.0;
        assert!(map.covered(c, c) && !map.covered(10.0, 10.0));
        // Pixel (300, 7) of the pattern: red 300 mod 256 = 44, green 7, as f32 codes / 255
        // (within 1e-6: the conversion's last bit; one code step is 4e-3).
        let n = (N * N) as usize;
        let at = 7 * N as usize + 300;
        assert!((map.mosaic().unwrap().data[at] - 44.0 / 255.0).abs() < 1e-6);
        assert!((map.mosaic().unwrap().data[n + at] - 7.0 / 255.0).abs() < 1e-6);
    }
    let (from, to) = (format!("{0},{0}", N / 2), format!("{0},{0}", N / 2 + 2000));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_mosaicnav"))
        .args(["plan", "--map"])
        .arg(&dir)
        .args(["--from", &from, "--to", &to, "--json"])
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .output()
        .expect("the binary runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "plan --map on the large map: {stderr}"
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let path: Vec<[f64; 2]> = serde_json::from_value(v["path"].clone()).expect("path points");
    // Within one planning cell of the goal.
    let cell = v["grid"]["scale"].as_f64().expect("grid scale");
    let end = path.last().expect("a path");
    let goal = f64::from(N / 2 + 2000);
    assert!(
        (end[0] - goal).hypot(end[1] - goal) <= cell,
        "ends at {end:?}"
    );
    let _ = std::fs::remove_dir_all(&root);
}

/// A 20,000 × 20,000 map held as one tiled `mosaic.tif` (map.json `raster: "tiff"`, no PNGs):
/// `localize` finds five frames cut from it where they were cut, and its peak memory is that
/// of the tiles around them, the device and the frames: the map whole would be 9.6 GB as
/// `Map::load` decodes a PNG map, 1.6 GB even as 8-bit RGBA. The covered part is one
/// textured 1,536 px square far from the origin, so the file is small and quick to write:
/// what is measured is that nothing reads the map's whole area.
#[test]
fn a_20k_map_read_from_its_tiff_localizes_in_the_memory_of_the_tiles_in_use() {
    use mosaicnav::mosaic::geotiff::{GeoTiffWriter, Georef, TIFF_TILE};
    use mosaicnav::mosaic::map::{MOSAIC_TIF, MapPixels, MapRaster};
    const N: u32 = 20_000;
    const PATCH: usize = 1536;
    const AT: usize = 12_032;
    const FW: usize = 320;
    const FH: usize = 240;
    let root = scratch("map-20k-tiled");
    let dir = root.join("map");
    std::fs::create_dir_all(&dir).expect("map folder");
    let texture = crate::common::texture(PATCH, PATCH, 77);
    let code = |x: usize, y: usize| mosaicnav::raster::unit_to_u8(texture[y * PATCH + x]);
    {
        let mut tif =
            GeoTiffWriter::create(&dir.join(MOSAIC_TIF), N, N, TIFF_TILE, Georef::None, None)
                .expect("mosaic.tif");
        let t = TIFF_TILE as usize;
        for ty in (0..PATCH).step_by(t) {
            for tx in (0..PATCH).step_by(t) {
                let mut rgba = Vec::with_capacity(t * t * 4);
                for y in ty..ty + t {
                    for x in tx..tx + t {
                        let g = code(x, y);
                        rgba.extend_from_slice(&[g, g, g, 255]);
                    }
                }
                tif.put_rgba(AT + tx, AT + ty, t, t, &rgba);
            }
        }
        tif.finish().expect("finish mosaic.tif");
    }
    // The five frames, cut 45 px apart along a diagonal of the patch.
    let cuts: Vec<(usize, usize)> = (0..5).map(|k| (300 + 45 * k, 400 + 30 * k)).collect();
    let mut frames = Vec::new();
    for (k, &(x0, y0)) in cuts.iter().enumerate() {
        let img = image::GrayImage::from_fn(FW as u32, FH as u32, |x, y| {
            image::Luma([code(x0 + x as usize, y0 + y as usize)])
        });
        let p = root.join(format!("frame_{k}.png"));
        img.save(&p).expect("frame");
        frames.push(p);
    }
    let (x0, y0) = ((AT + cuts[0].0) as f64, (AT + cuts[0].1) as f64);
    let file = MapFile {
        frame_width: FW as u32,
        frame_height: FH as u32,
        frames: vec![MapFrame {
            path: "frame_0.png".into(),
            status: "registered".into(),
            reason: None,
            h_frame_to_mosaic: Some(to_rows(&Homography::new(
                1.0, 0.0, x0, 0.0, 1.0, y0, 0.0, 0.0, 1.0,
            ))),
            pose: None,
            inliers: 100,
            residual_px: 0.0,
            t: None,
        }],
        raster: MapRaster::Tiff,
        ..MapFile::image_only(N, N)
    };
    std::fs::write(
        dir.join("map.json"),
        serde_json::to_string_pretty(&file).expect("json"),
    )
    .expect("map.json");
    let map = Map::load(&dir).expect("the 20k map loads");
    assert!(
        matches!(map.pixels(), MapPixels::Tiled(_)),
        "read a window at a time"
    );
    let c = (AT + PATCH / 2) as f64;
    assert!(map.covered(c, c) && !map.covered(100.0, 100.0));

    let prior = format!("{},{},0", x0 + 159.5 + 9.0, y0 + 119.5 - 7.0);
    let mut args = vec!["localize", "--map", dir.to_str().expect("utf-8")];
    let names: Vec<&str> = frames.iter().map(|p| p.to_str().expect("utf-8")).collect();
    args.extend(&names);
    args.extend([
        "--prior",
        &prior,
        "--prior-radius",
        "40",
        "--offline",
        "--json",
    ]);
    let (ok, stdout, stderr, peak) = cli_peak_mib(&args);
    assert!(ok, "localize on the 20k map: {stderr}");
    let mut found = 0;
    for (line, &(cx, cy)) in stdout.lines().zip(&cuts) {
        let v: serde_json::Value = serde_json::from_str(line).expect("a JSON line");
        assert_eq!(v["ok"], true, "{line}");
        let got: [f64; 2] = serde_json::from_value(v["centre_px"].clone()).expect("centre");
        let want = [(AT + cx) as f64 + 159.5, (AT + cy) as f64 + 119.5];
        // An exact cut of the map's own pixels: the fit's own error is hundredths of a pixel;
        // a quarter pixel leaves room for its sub-pixel bias on a smooth texture.
        let d = (got[0] - want[0]).hypot(got[1] - want[1]);
        assert!(
            d <= 0.25,
            "frame at {want:?} found at {got:?} ({d:.3} px off)"
        );
        found += 1;
    }
    assert_eq!(found, cuts.len(), "every frame localized: {stdout}");
    eprintln!("localize on a {N}×{N} tiled map: peak {peak:.0} MiB");
    // The device, lavapipe's threads, the frames and 64 MiB of tiles: a few hundred MiB. A
    // gigabyte is less than the 8-bit RGBA map alone (1.6 GB), so any whole-map read fails it.
    assert!(peak < 1024.0, "peak {peak:.0} MiB");

    // plan --map plans over the covered square, the mask read from the TIFF's alpha a band
    // of rows at a time.
    let (from, to) = (
        format!("{0},{0}", AT + 200),
        format!("{},{}", AT + 1300, AT + 900),
    );
    let (ok, stdout, stderr, peak) = cli_peak_mib(&[
        "plan",
        "--map",
        dir.to_str().expect("utf-8"),
        "--from",
        &from,
        "--to",
        &to,
        "--json",
    ]);
    assert!(ok, "plan --map on the 20k map: {stderr}");
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    let path: Vec<[f64; 2]> = serde_json::from_value(v["path"].clone()).expect("path points");
    let cell = v["grid"]["scale"].as_f64().expect("grid scale");
    let end = path.last().expect("a path");
    let goal = [(AT + 1300) as f64, (AT + 900) as f64];
    assert!(
        (end[0] - goal[0]).hypot(end[1] - goal[1]) <= cell,
        "ends at {end:?}"
    );
    eprintln!("plan --map on a {N}×{N} tiled map: peak {peak:.0} MiB");
    if std::env::var_os("KEEP_SCRATCH").is_none() {
        let _ = std::fs::remove_dir_all(&root);
    }
}
