//! The map's GeoTIFF (`build --geotiff`, issue 21) as GDAL reads it: size, tiling, internal
//! overviews, alpha, compression and geotransform from `gdalinfo -json`, and pixels read back
//! by `gdal_translate` equal to mosaic.png and mask.png (level 0) and to their halving (the
//! first overview); a placement on Earth (`--origin`) as a transverse Mercator, and a forced
//! BigTIFF; the XYZ tiles (`--tiles`) of the same build against the mosaic, and the tile
//! folder's safety as an output of its own. GDAL's tools (`gdal-bin`, installed by `.ci/run`) are required: without them
//! these tests fail, they do not skip.

use std::path::{Path, PathBuf};
use std::process::Command;

use mosaicnav::geometry::Homography;
use mosaicnav::mosaic::MosaicConfig;
use mosaicnav::mosaic::build::{BuildOptions, build};
use mosaicnav::mosaic::geotiff::{GeoTiffOptions, GeoTiffWriter, Georef, Origin, halve_rgba};
use mosaicnav::mosaic::map::{MapFile, MapRaster, from_rows};
use mosaicnav::mosaic::render::{IlluminationConfig, RenderConfig};
use mosaicnav::progress::Quiet;
use mosaicnav::sim::{
    Effects, Flight, Intrinsics, Mount, Pattern, SurveyOptions, SurveySpec, VehicleParams,
    WorldSource, WorldSpec, run_survey,
};

use crate::common::{gpu, mosaicnav_output as mosaicnav};

/// Runs a GDAL tool; a missing tool fails the test with how to get it.
fn gdal(tool: &str, args: &[&str]) -> String {
    let out = Command::new(tool).args(args).output().unwrap_or_else(|e| {
        panic!("{tool} is needed to check the GeoTIFF ({e}): apt-get install gdal-bin")
    });
    assert!(
        out.status.success(),
        "{tool} {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn gdalinfo(path: &Path) -> serde_json::Value {
    let text = gdal("gdalinfo", &["-json", path.to_str().expect("utf-8 path")]);
    serde_json::from_str(&text).expect("gdalinfo -json parses")
}

/// `gdal_translate` of `tif` (overview `ovr`, or the full resolution) to a PNG: its RGBA.
fn read_back(tif: &Path, ovr: Option<usize>, png: &Path) -> (u32, u32, Vec<u8>) {
    let mut args = vec!["-q".to_string(), "-of".into(), "PNG".into()];
    if let Some(o) = ovr {
        args.extend(["-ovr".into(), o.to_string()]);
    }
    args.push(tif.display().to_string());
    args.push(png.display().to_string());
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    gdal("gdal_translate", &a);
    let img = image::open(png).expect("read-back PNG").to_rgba8();
    (img.width(), img.height(), img.into_raw())
}

fn as_f64s(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

/// The first difference between two RGBA buffers, by pixel, or `None`.
fn first_difference(a: &[u8], b: &[u8], w: u32) -> Option<(u32, u32, [u8; 4], [u8; 4])> {
    let i = a.chunks(4).zip(b.chunks(4)).position(|(p, q)| p != q)?;
    let px = |v: &[u8]| [v[4 * i], v[4 * i + 1], v[4 * i + 2], v[4 * i + 3]];
    Some((i as u32 % w, i as u32 / w, px(a), px(b)))
}

/// Checks zoom `z` of the XYZ folder `tiles` against the level's RGBA `rgba` (`w` × `h`):
/// each written tile is its 256 px block (edge tiles padded with transparent black), byte for
/// byte, and each tile not written is uncovered (every alpha 0). Returns the tiles written.
fn check_xyz_level(tiles: &Path, z: usize, rgba: &[u8], w: u32, h: u32) -> usize {
    let mut written = 0;
    for ty in 0..h.div_ceil(256) {
        for tx in 0..w.div_ceil(256) {
            let mut want = vec![0u8; 256 * 256 * 4];
            let n = (256.min(w - tx * 256) * 4) as usize;
            for y in 0..256.min(h - ty * 256) {
                let src = (((ty * 256 + y) * w + tx * 256) * 4) as usize;
                let dst = (y * 256 * 4) as usize;
                want[dst..dst + n].copy_from_slice(&rgba[src..src + n]);
            }
            let path = tiles.join(format!("{z}/{tx}/{ty}.png"));
            if path.exists() {
                let got = image::open(&path).expect("tile").to_rgba8();
                assert_eq!((got.width(), got.height()), (256, 256), "{path:?}");
                if let Some(d) = first_difference(got.as_raw(), &want, 256) {
                    panic!("tile {z}/{tx}/{ty} differs from the mosaic at {d:?}");
                }
                written += 1;
            } else {
                assert!(
                    want.chunks(4).all(|p| p[3] == 0),
                    "tile {z}/{tx}/{ty} is missing but the mosaic covers part of it"
                );
            }
        }
    }
    written
}

/// A simulated 8-frame lawnmower (320 × 240 frames, 1.5 m altitude) into `survey_dir`: its
/// frame files, in order.
fn survey_frames(ctx: &mosaicnav::gpu::GpuContext, survey_dir: &Path) -> Vec<PathBuf> {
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
            altitude: 1.5,
            forward_overlap: 0.7,
            side_overlap: 0.3,
            max_frames: Some(8),
            ..SurveySpec::default()
        },
        intrinsics: Intrinsics::with_size(320, 240).expect("intrinsics"),
        mount: Mount::default(),
        effects: Effects::default(),
        vehicle: VehicleParams::default(),
        noise_seed: 3,
        out: survey_dir.to_path_buf(),
        force: true,
    };
    run_survey(ctx, &opts, |_, _| {}).expect("survey");
    let mut inputs: Vec<PathBuf> = std::fs::read_dir(survey_dir)
        .expect("survey dir")
        .map(|e| e.expect("entry").path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("frame_"))
        })
        .collect();
    inputs.sort();
    inputs
}

/// `inputs` built into `map_dir` with the altitude (a metric map) and `--geotiff` (and
/// `--tiles` when given), the render's tiles (128 px) smaller than the TIFF's (256 px) so
/// each TIFF tile is assembled from several; the raster is `auto` (a PNG map at this size).
fn build_with_geotiff(
    ctx: &mosaicnav::gpu::GpuContext,
    inputs: Vec<PathBuf>,
    map_dir: &Path,
    tiles: Option<PathBuf>,
) -> mosaicnav::mosaic::build::BuildSummary {
    build(
        ctx,
        &BuildOptions {
            inputs,
            out: map_dir.to_path_buf(),
            force: false,
            mosaic: MosaicConfig::default(),
            calib: None,
            altitude_m: Some(1.5),
            render: RenderConfig {
                tile_size: 128,
                ..RenderConfig::default()
            },
            illumination: Some(IlluminationConfig::default()),
            frame_memory: Default::default(),
            geotiff: Some(GeoTiffOptions::default()),
            tiles,
            raster: Default::default(),
        },
        &Quiet,
    )
    .expect("build")
}

/// A simulated 8-frame survey built with the altitude (a metric map) and `--geotiff`, the
/// render's tiles (128 px) smaller than the TIFF's (256 px) so each TIFF tile is assembled
/// from several: the GeoTIFF must say what map.json says and hold what the PNGs hold.
#[test]
fn a_built_maps_geotiff_opens_in_gdal_with_its_tiles_overviews_geotransform_and_pixels() {
    let Some(ctx) = gpu() else { return };
    let dir = crate::common::scratch("geotiff-build");
    let survey_dir = dir.join("survey");
    let inputs = survey_frames(ctx, &survey_dir);
    let map_dir = dir.join("map");
    let summary = build_with_geotiff(ctx, inputs, &map_dir, Some(dir.join("tiles")));
    let report = summary.geotiff.expect("the summary reports the GeoTIFF");
    let tif = map_dir.join("mosaic.tif");
    assert_eq!(report.path, tif);
    assert!(!report.bigtiff, "a small map is a classic TIFF");
    let file = MapFile::read(&map_dir).expect("map.json");
    let (w, h) = (file.width, file.height);
    // The survey spans well over one 256 px tile each way, so the file has overviews.
    assert!(w > 512 && h > 256, "map {w}×{h} too small to test tiling");

    let info = gdalinfo(&tif);
    assert_eq!(as_f64s(&info["size"]), vec![f64::from(w), f64::from(h)]);
    let bands = info["bands"].as_array().expect("bands");
    assert_eq!(bands.len(), 4, "RGB and alpha");
    assert_eq!(bands[3]["colorInterpretation"], "Alpha");
    for b in bands {
        assert_eq!(b["type"], "Byte");
        assert_eq!(as_f64s(&b["block"]), vec![256.0, 256.0], "256 px tiles");
    }
    assert_eq!(
        info["metadata"]["IMAGE_STRUCTURE"]["COMPRESSION"], "DEFLATE",
        "{info}"
    );
    // Overviews: each level half the last (rounded up), to the first within one tile.
    let mut want = Vec::new();
    let (mut ow, mut oh) = (w, h);
    while ow > 256 || oh > 256 {
        (ow, oh) = (ow.div_ceil(2), oh.div_ceil(2));
        want.push(vec![f64::from(ow), f64::from(oh)]);
    }
    let got: Vec<Vec<f64>> = bands[0]["overviews"]
        .as_array()
        .expect("overviews")
        .iter()
        .map(|o| as_f64s(&o["size"]))
        .collect();
    assert_eq!(got, want, "overview sizes");

    // Geotransform: raster corner (−½, −½ in mosaic pixels) through h_mosaic_to_floor, with
    // easting = floor Y and northing = floor X. Within a micrometre: f64 arithmetic on
    // metre-sized numbers, printed by GDAL with 17 significant digits.
    let m2f: Homography = from_rows(file.h_mosaic_to_floor.as_ref().expect("metric map"));
    let floor = |x: f64, y: f64| {
        let s = m2f[(2, 0)] * x + m2f[(2, 1)] * y + m2f[(2, 2)];
        (
            (m2f[(0, 0)] * x + m2f[(0, 1)] * y + m2f[(0, 2)]) / s,
            (m2f[(1, 0)] * x + m2f[(1, 1)] * y + m2f[(1, 2)]) / s,
        )
    };
    let gt = as_f64s(&info["geoTransform"]);
    for (x, y) in [(-0.5, -0.5), (100.5, -0.5), (-0.5, 80.5), (300.0, 200.0)] {
        let (fx, fy) = floor(x, y);
        let (i, j) = (x + 0.5, y + 0.5);
        let (e, n) = (gt[0] + gt[1] * i + gt[2] * j, gt[3] + gt[4] * i + gt[5] * j);
        assert!(
            (e - fy).abs() < 1e-6 && (n - fx).abs() < 1e-6,
            "pixel ({x}, {y}): GDAL puts it at E {e}, N {n}; the floor is X {fx}, Y {fy}"
        );
    }
    let wkt = info["coordinateSystem"]["wkt"].as_str().expect("a CRS");
    assert!(
        wkt.starts_with("ENGCRS") || wkt.starts_with("LOCAL_CS"),
        "a local engineering CRS: {wkt}"
    );
    assert!(wkt.contains("metre"), "in metres: {wkt}");

    // Pixels: level 0 equals mosaic.png (RGB) and mask.png (alpha), byte for byte.
    let mosaic = image::open(map_dir.join("mosaic.png"))
        .expect("mosaic.png")
        .to_rgb8();
    let mask = image::open(map_dir.join("mask.png"))
        .expect("mask.png")
        .to_luma8();
    let mut rgba = Vec::with_capacity(4 * (w * h) as usize);
    for (p, m) in mosaic.pixels().zip(mask.pixels()) {
        rgba.extend_from_slice(&[p[0], p[1], p[2], m[0]]);
    }
    let (gw, gh, level0) = read_back(&tif, None, &dir.join("level0.png"));
    assert_eq!((gw, gh), (w, h));
    if let Some(d) = first_difference(&level0, &rgba, w) {
        panic!("GeoTIFF level 0 differs from mosaic.png + mask.png at {d:?}");
    }
    // The first overview is the halving of level 0 (the 2 × 2 rounded mean, alpha alike).
    let half = halve_rgba(&rgba, w as usize, w as usize, h as usize);
    let (ow, oh, level1) = read_back(&tif, Some(0), &dir.join("level1.png"));
    assert_eq!((ow, oh), (w.div_ceil(2), h.div_ceil(2)));
    if let Some(d) = first_difference(&level1, &half, ow) {
        panic!("GeoTIFF overview 1 differs from the halved mosaic at {d:?}");
    }

    // The XYZ tiles (`--tiles`): the top zoom is mosaic.png + mask.png tile by tile, the one
    // below it the same halving as the GeoTIFF's first overview, byte for byte; a tile not
    // written is one no frame reached.
    let tiles_dir = dir.join("tiles");
    let xyz = summary.tiles.expect("the summary reports the tiles");
    assert_eq!(xyz.dir, tiles_dir);
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(tiles_dir.join("tiles.json")).expect("tiles.json"),
    )
    .expect("tiles.json parses");
    assert_eq!(meta["max_zoom"].as_u64(), Some(want.len() as u64), "{meta}");
    assert_eq!(meta["tile"].as_u64(), Some(256));
    let top = check_xyz_level(&tiles_dir, want.len(), &rgba, w, h);
    let below = check_xyz_level(&tiles_dir, want.len() - 1, &half, ow, oh);
    assert!(top > 1 && below >= 1, "{top} and {below} tiles written");
    assert!(xyz.tiles >= (top + below) as u64);
    // The tile folder is an output of its own: refused where it holds a user's file (even
    // with --force), where it is or sits inside the map folder; ours is ours to replace.
    let user = dir.join("user");
    std::fs::create_dir_all(&user).expect("user folder");
    std::fs::write(user.join("notes.txt"), "mine").expect("user file");
    let frame0 = survey_dir.join("frame_00000.png");
    for (out, tiles, force) in [
        (dir.join("other"), user.clone(), true),
        (dir.join("other"), dir.join("other"), true),
        (dir.join("other"), dir.join("other").join("tiles"), true),
        (dir.join("other"), tiles_dir.clone(), false),
    ] {
        let mut args = vec![
            "build".to_string(),
            frame0.display().to_string(),
            "--out".into(),
            out.display().to_string(),
            "--tiles".into(),
            tiles.display().to_string(),
        ];
        if force {
            args.push("--force".into());
        }
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let (ok, _, err) = mosaicnav(&a);
        assert!(!ok, "build --out {out:?} --tiles {tiles:?} was not refused");
        assert!(!err.contains("panicked"), "{err}");
    }
    assert_eq!(
        std::fs::read_to_string(user.join("notes.txt")).expect("the user's file is kept"),
        "mine"
    );
    mosaicnav::output::check_replaceable(
        &tiles_dir,
        true,
        &mosaicnav::mosaic::xyz::XYZ_OUTPUT,
        &[],
    )
    .expect("our tile folder is ours to replace");

    // --force recognises a map holding mosaic.tif as ours; --origin needs a metric map, and
    // --geotiff; both are refused before any work.
    let (ok, _, err) = mosaicnav(&[
        "build",
        survey_dir.join("frame_00000.png").to_str().expect("utf-8"),
        "--out",
        dir.join("other").to_str().expect("utf-8"),
        "--origin",
        "40,3",
    ]);
    assert!(!ok && err.contains("--geotiff"), "{err}");
    let (ok, _, err) = mosaicnav(&[
        "build",
        survey_dir.join("frame_00000.png").to_str().expect("utf-8"),
        "--out",
        dir.join("other").to_str().expect("utf-8"),
        "--geotiff",
        "--origin",
        "40,3",
    ]);
    assert!(!ok && err.contains("--calib or --altitude"), "{err}");
    let (ok, _, err) = mosaicnav(&[
        "build",
        survey_dir.join("frame_00000.png").to_str().expect("utf-8"),
        "--out",
        dir.join("other").to_str().expect("utf-8"),
        "--geotiff",
        "--altitude",
        "1.5",
        "--origin",
        "95,3",
    ]);
    assert!(!ok && err.contains("latitude"), "{err}");
    mosaicnav::output::check_replaceable(&map_dir, true, &mosaicnav::mosaic::map::MAP_OUTPUT, &[])
        .expect("a map with mosaic.tif is ours to replace");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The file names in `dir`, sorted.
fn names_in(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .expect("map folder")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// `mosaicnav build FRAMES --out OUT --altitude 1.5 --tile-size 128 --json EXTRA…`: its summary.
fn build_json(frames: &[PathBuf], out: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args: Vec<String> = vec!["build".into()];
    args.extend(frames.iter().map(|p| p.display().to_string()));
    for a in ["--out", out.to_str().expect("utf-8"), "--altitude", "1.5"] {
        args.push(a.into());
    }
    // Render tiles smaller than the TIFF's, as in the test above: each TIFF tile is assembled.
    args.extend(["--tile-size".into(), "128".into(), "--json".into()]);
    args.extend(extra.iter().map(|s| s.to_string()));
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    let (ok, stdout, stderr) = mosaicnav(&a);
    assert!(ok, "build {extra:?} failed: {stderr}");
    serde_json::from_str(&stdout).expect("build --json prints one JSON summary")
}

/// `--raster tiff` (issue 21): the same survey built as a PNG map and as a tiff map. The tiff
/// map's folder is map.json and mosaic.tif alone, map.json says `raster: "tiff"` and is
/// otherwise the PNG map's, mosaic.tif's RGBA (read back by GDAL) is mosaic.png + mask.png
/// byte for byte, its XYZ tiles likewise, and the summary's quality figures and coverage are
/// the PNG build's exactly (the same pixels counted by the same code, so no tolerance).
/// `--force` replaces a tiff map with a tiff map, and a PNG map with a tiff map without
/// leaving its PNGs behind (and back).
#[test]
fn a_tiff_map_is_its_geotiff_alone_and_holds_the_png_maps_pixels() {
    let Some(ctx) = gpu() else { return };
    let dir = crate::common::scratch("raster-tiff");
    let frames = survey_frames(ctx, &dir.join("survey"));
    let (png_dir, tiff_dir, tiles_dir) = (dir.join("png"), dir.join("tiff"), dir.join("tiles"));
    let png = build_json(&frames, &png_dir, &["--raster", "png"]);
    let tiff = build_json(
        &frames,
        &tiff_dir,
        &[
            "--raster",
            "tiff",
            "--tiles",
            tiles_dir.to_str().expect("utf-8"),
        ],
    );
    assert_eq!(png["raster"], "png");
    assert_eq!(png["raster_setting"], "png");
    assert_eq!(tiff["raster"], "tiff");
    assert!(
        png["geotiff"].is_null(),
        "a PNG map without --geotiff has no GeoTIFF"
    );
    assert_eq!(names_in(&png_dir), ["map.json", "mask.png", "mosaic.png"]);
    assert_eq!(names_in(&tiff_dir), ["map.json", "mosaic.tif"]);
    let png_file = MapFile::read(&png_dir).expect("png map.json");
    let mut tiff_file = MapFile::read(&tiff_dir).expect("tiff map.json");
    assert_eq!(png_file.raster, MapRaster::Png);
    assert_eq!(tiff_file.raster, MapRaster::Tiff);
    // Everything else in map.json is the PNG build's: the same geometry, so the same pixels
    // are expected below.
    tiff_file.raster = MapRaster::Png;
    assert_eq!(tiff_file, png_file, "map.json differs beyond its raster");
    let (w, h) = (png_file.width, png_file.height);

    // The summary's figures: the same counts of the same pixels, equal to the last bit.
    for key in ["coverage", "width", "height", "tiles_used"] {
        assert_eq!(png[key], tiff[key], "{key}");
    }
    for key in [
        "median_abs_diff",
        "ghosting",
        "overlap_clipped",
        "saturated_fraction",
        "crushed_fraction",
        "pairs",
    ] {
        assert_eq!(png["quality"][key], tiff["quality"][key], "quality.{key}");
    }
    let coverage = tiff["coverage"].as_f64().expect("coverage");
    assert!(coverage > 0.3 && coverage <= 1.0, "coverage {coverage}");

    // Pixels: mosaic.tif's level 0 is mosaic.png (RGB) + mask.png (alpha), byte for byte.
    let mosaic = image::open(png_dir.join("mosaic.png"))
        .expect("mosaic.png")
        .to_rgb8();
    let mask = image::open(png_dir.join("mask.png"))
        .expect("mask.png")
        .to_luma8();
    let mut rgba = Vec::with_capacity(4 * (w * h) as usize);
    for (p, m) in mosaic.pixels().zip(mask.pixels()) {
        rgba.extend_from_slice(&[p[0], p[1], p[2], m[0]]);
    }
    let tif = tiff_dir.join("mosaic.tif");
    assert_eq!(tiff["geotiff"]["path"], tif.to_str().expect("utf-8"));
    let (gw, gh, level0) = read_back(&tif, None, &dir.join("level0.png"));
    assert_eq!((gw, gh), (w, h));
    if let Some(d) = first_difference(&level0, &rgba, w) {
        panic!("the tiff map's level 0 differs from the PNG map's mosaic + mask at {d:?}");
    }
    // Placed as --geotiff places a metric map: in floor metres.
    assert_eq!(tiff["geotiff"]["crs"], "local");
    // --tiles beside a tiff map: the top zoom is the same pixels.
    let max_zoom = tiff["tiles"]["max_zoom"].as_u64().expect("max_zoom") as usize;
    assert!(check_xyz_level(&tiles_dir, max_zoom, &rgba, w, h) > 0);

    // The tiff map loads back read a window at a time, with the PNG map's pixels (to f32
    // rounding of the same 8-bit codes).
    {
        use mosaicnav::mosaic::map::{Map, MapPixels};
        let p = Map::load(&png_dir).expect("the png map loads");
        let t = Map::load(&tiff_dir).expect("the tiff map loads");
        assert!(matches!(t.pixels(), MapPixels::Tiled(_)), "tiled");
        let (w, h) = (p.width(), p.height());
        let a = p.grey_window(0, 0, w, h).expect("png pixels");
        let b = t.grey_window(0, 0, w, h).expect("tiff pixels");
        let worst = a
            .data
            .iter()
            .zip(&b.data)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(worst <= 1e-6, "the tiff map reads {worst} from the png map");
    }

    // --force: a tiff map over a tiff map; a tiff map over a PNG map leaves no PNG behind;
    // and a PNG map over a tiff map no GeoTIFF.
    let again = build_json(&frames, &tiff_dir, &["--raster", "tiff", "--force"]);
    assert_eq!(again["raster"], "tiff");
    assert_eq!(names_in(&tiff_dir), ["map.json", "mosaic.tif"]);
    build_json(&frames, &png_dir, &["--raster", "tiff", "--force"]);
    assert_eq!(names_in(&png_dir), ["map.json", "mosaic.tif"]);
    assert_eq!(
        MapFile::read(&png_dir).expect("map.json").raster,
        MapRaster::Tiff
    );
    let back = build_json(&frames, &png_dir, &["--force"]);
    assert_eq!(
        (&back["raster"], &back["raster_setting"]),
        (&"png".into(), &"auto".into())
    );
    assert_eq!(names_in(&png_dir), ["map.json", "mask.png", "mosaic.png"]);

    // --origin places the GeoTIFF: refused before any work without --geotiff or
    // --raster tiff, taken with --raster tiff alone.
    let one = frames[0].to_str().expect("utf-8");
    let other = dir.join("other");
    let other = other.to_str().expect("utf-8");
    let (ok, _, err) = mosaicnav(&["build", one, "--out", other, "--origin", "40,3"]);
    assert!(!ok && err.contains("--raster tiff"), "{err}");
    let (ok, _, err) = mosaicnav(&[
        "build", one, "--out", other, "--raster", "tiff", "--origin", "40,3",
    ]);
    assert!(!ok && err.contains("--calib or --altitude"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A GeoTIFF placed on Earth (`--origin 42.1,-8.8,30`) and forced to BigTIFF, written through
/// the writer alone: GDAL reads a BigTIFF, a transverse Mercator on WGS 84 centred on the
/// origin, the floor turned by the heading, and the pixels put.
#[test]
fn a_geotiff_placed_on_earth_reads_as_a_transverse_mercator_and_bigtiff_opens() {
    let dir = crate::common::scratch("geotiff-earth");
    std::fs::create_dir_all(&dir).expect("scratch");
    let (w, h) = (600u32, 400u32);
    // 2 cm pixels, floor X = 0.02 x − 3, Y = 0.02 y + 1.
    let m2f = Homography::new(0.02, 0.0, -3.0, 0.0, 0.02, 1.0, 0.0, 0.0, 1.0);
    let origin: Origin = "42.1,-8.8,30".parse().expect("origin");
    let georef = Georef::of_map(Some(&m2f), Some(origin)).expect("affine");
    let tif = dir.join("earth.tif");
    let mut writer = GeoTiffWriter::create(&tif, w, h, 256, georef, Some(true)).expect("create");
    let mut rgba = vec![0u8; (4 * w * h) as usize];
    for (i, px) in rgba.chunks_exact_mut(4).enumerate() {
        let (x, y) = (i as u32 % w, i as u32 / w);
        // The right third uncovered (alpha 0, black), as no frame reached it.
        if x < 400 {
            px.copy_from_slice(&[(x / 3) as u8, (y / 2) as u8, ((x + y) % 251) as u8, 255]);
        }
    }
    // Blocks of 200 px; the rightmost column of blocks never comes.
    for by in 0..2u32 {
        for bx in 0..2u32 {
            let (x0, y0) = (bx * 200, by * 200);
            let mut part = Vec::new();
            for y in y0..y0 + 200 {
                let at = (4 * (y * w + x0)) as usize;
                part.extend_from_slice(&rgba[at..at + 800]);
            }
            writer.put_rgba(x0 as usize, y0 as usize, 200, 200, &part);
        }
    }
    let report = writer.finish().expect("finish");
    assert!(report.bigtiff);
    let head = std::fs::read(&tif).expect("tif");
    assert_eq!(&head[..4], b"II+\0", "a BigTIFF header");

    let info = gdalinfo(&tif);
    assert_eq!(as_f64s(&info["size"]), vec![600.0, 400.0]);
    let wkt = info["coordinateSystem"]["wkt"].as_str().expect("a CRS");
    assert!(wkt.contains("Transverse Mercator"), "{wkt}");
    assert!(wkt.contains("WGS 84"), "{wkt}");
    assert!(
        wkt.contains("42.1") && wkt.contains("-8.8"),
        "centred on the origin: {wkt}"
    );
    // Heading 30°: E = X sin 30° + Y cos 30°, N = X cos 30° − Y sin 30°, at the raster corner.
    let (s, c) = 30f64.to_radians().sin_cos();
    let (fx, fy) = (0.02 * -0.5 - 3.0, 0.02 * -0.5 + 1.0);
    let want = [
        fx * s + fy * c,
        0.02 * s,
        0.02 * c,
        fx * c - fy * s,
        0.02 * c,
        -0.02 * s,
    ];
    let gt = as_f64s(&info["geoTransform"]);
    for (g, w) in gt.iter().zip(want) {
        assert!(
            (g - w).abs() < 1e-9,
            "geotransform {gt:?}, expected {want:?}"
        );
    }
    // The floor origin (mosaic pixel (150, −50), off the raster but on its plane) is the
    // origin's latitude and longitude: through GDAL's own transform, to 1e-7° (1 cm).
    let pixel_of_origin = ["150.5", "-49.5"];
    let out = Command::new("gdaltransform")
        .args(["-t_srs", "+proj=longlat +datum=WGS84", "-output_xy"])
        .arg(&tif)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .and_then(|mut child| {
            use std::io::Write;
            let mut stdin = child.stdin.take().expect("stdin");
            writeln!(stdin, "{} {}", pixel_of_origin[0], pixel_of_origin[1])?;
            drop(stdin);
            child.wait_with_output()
        })
        .expect("gdaltransform (gdal-bin) runs");
    let text = String::from_utf8_lossy(&out.stdout);
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|t| t.parse().expect("number"))
        .collect();
    // A PROJ longlat string: longitude, then latitude.
    assert!(
        (v[0] - -8.8).abs() < 1e-7 && (v[1] - 42.1).abs() < 1e-7,
        "the floor origin lands at {text}"
    );
    let (gw, gh, back) = read_back(&tif, None, &dir.join("earth.png"));
    assert_eq!((gw, gh), (w, h));
    if let Some(d) = first_difference(&back, &rgba, w) {
        panic!("BigTIFF pixels differ at {d:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The same built map read back two ways, decoded whole from its PNGs and a window at a time
/// from its `mosaic.tif` (what `Map::load` does for maps too large for memory or a PNG): the
/// same grey pixels, the same mask, and the survey's frames localized offline on each land on
/// the same homographies.
#[test]
fn a_map_read_from_its_tiff_a_window_at_a_time_holds_and_localizes_as_its_pngs() {
    use mosaicnav::mosaic::map::{Map, MapPixels};
    use mosaicnav::nav::{Localizer, LocalizerConfig, Prior};
    use std::sync::Arc;
    let Some(ctx) = crate::common::gpu_arc() else {
        return;
    };
    let dir = crate::common::scratch("geotiff-tiled-reader");
    let inputs = survey_frames(&ctx, &dir.join("survey"));
    let map_dir = dir.join("map");
    build_with_geotiff(&ctx, inputs.clone(), &map_dir, None);
    let whole = Arc::new(Map::load(&map_dir).expect("the map in memory"));
    let tiled = Arc::new(Map::load_tiled(&map_dir).expect("the map from its TIFF"));
    assert!(matches!(whole.pixels(), MapPixels::InMemory { .. }));
    assert!(matches!(tiled.pixels(), MapPixels::Tiled(_)));
    let (w, h) = (whole.width(), whole.height());
    assert_eq!((tiled.width(), tiled.height()), (w, h));
    assert!(tiled.levels() > 1, "the TIFF has overviews");

    // Both convert the same 8-bit codes with the same weights: equal to f32 rounding (1e-6;
    // one code step is 4e-3).
    for &(x0, y0, ww, hh) in &[
        (0, 0, w, h),
        (w / 3, h / 5, 300, 200),
        (w - 37, h - 19, 37, 19),
    ] {
        let a = whole.grey_window(x0, y0, ww, hh).expect("window in memory");
        let b = tiled
            .grey_window(x0, y0, ww, hh)
            .expect("window from tiles");
        let worst = a
            .data
            .iter()
            .zip(&b.data)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0f32, f32::max);
        assert!(
            worst <= 1e-6,
            "window {ww}×{hh} at ({x0}, {y0}) differs by {worst}"
        );
    }
    assert!(
        whole.grey_window(w - 10, 0, 11, 5).is_err(),
        "a window off the map is refused"
    );
    assert_eq!(
        whole.mask_bytes().expect("mask"),
        tiled.mask_bytes().expect("alpha")
    );
    let mut points = 0;
    for y in (0..h).step_by(7) {
        for x in (0..w).step_by(7) {
            let (fx, fy) = (x as f64, y as f64);
            assert_eq!(whole.covered(fx, fy), tiled.covered(fx, fy), "({x}, {y})");
            points += usize::from(whole.covered(fx, fy));
        }
    }
    assert!(points > 1000, "only {points} covered points compared");

    // Figures: a region drawn at more than one display pixel per map pixel reads level 0,
    // the same pixels; the whole map drawn small reads an overview, each pixel the mean of
    // those below it where the in-memory view samples one of them: close, not equal.
    use mosaicnav::report::draw::MosaicView;
    let region = Some([
        w as f64 * 0.3,
        h as f64 * 0.3,
        w as f64 * 0.3 + 100.0,
        h as f64 * 0.3 + 80.0,
    ]);
    let a = MosaicView::of_map(&whole, region, 300).expect("view in memory");
    let b = MosaicView::of_map(&tiled, region, 300).expect("view from tiles");
    assert_eq!((a.origin, a.zoom), (b.origin, b.zoom));
    assert!(a.img == b.img, "a level-0 view differs");
    let a = MosaicView::of_map(&whole, None, 128).expect("whole view in memory");
    let b = MosaicView::of_map(&tiled, None, 128).expect("whole view from overviews");
    assert_eq!(a.img.dimensions(), b.img.dimensions());
    assert!((a.zoom - b.zoom).abs() < 1e-12 && a.origin == b.origin);
    let mean_diff = a
        .img
        .as_raw()
        .iter()
        .zip(b.img.as_raw())
        .map(|(p, q)| f64::from(p.abs_diff(*q)))
        .sum::<f64>()
        / a.img.as_raw().len() as f64;
    // A smooth seafloor texture: the mean of a few pixels and one of them differ by a few
    // grey levels on average (2.2 measured); 12 leaves room for other textures.
    eprintln!(
        "whole-map view from the overviews: {mean_diff:.2} grey levels from the in-memory one"
    );
    assert!(
        mean_diff < 12.0,
        "overview view differs by {mean_diff:.1} grey levels on average"
    );

    let first = whole.file.frames[0]
        .h_frame_to_mosaic
        .map(|r| mosaicnav::mosaic::map::from_rows(&r))
        .expect("frame 0 registered");
    let c = mosaicnav::geometry::transfer(&first, &nalgebra::Point2::new(159.5, 119.5))
        .expect("frame 0's centre");
    let prior = Prior {
        centre_px: [c.x + 8.0, c.y - 8.0],
        radius_px: 30.0,
        heading_rad: Some(first[(1, 0)].atan2(first[(0, 0)])),
        scale: None,
    };
    let mut compared = 0;
    let mut runs: Vec<Vec<Option<[f64; 2]>>> = Vec::new();
    for map in [&whole, &tiled] {
        let mut loc = Localizer::new(
            Arc::clone(&ctx),
            Arc::clone(map),
            LocalizerConfig::offline(),
        )
        .expect("localizer");
        loc.start(prior).expect("prior");
        let mut centres = Vec::new();
        for (k, p) in inputs.iter().enumerate() {
            let frame = mosaicnav::raster::load_grey(p).expect("frame");
            let e = loc.push(k as f64 * 0.5, &frame).expect("push");
            centres.push(e.centre_px.filter(|_| e.ok));
        }
        runs.push(centres);
    }
    for (k, (a, b)) in runs[0].iter().zip(&runs[1]).enumerate() {
        // The same pixels through the same kernels: the same outcome, and the same answer to
        // well under a thousandth of a pixel.
        match (a, b) {
            (Some(a), Some(b)) => {
                let d = (a[0] - b[0]).hypot(a[1] - b[1]);
                assert!(
                    d <= 1e-3,
                    "frame {k}: {a:?} in memory, {b:?} tiled ({d} px)"
                );
                compared += 1;
            }
            (None, None) => {}
            _ => panic!("frame {k}: {a:?} in memory but {b:?} tiled"),
        }
    }
    // The lawnmower's turn may lose a frame on both; most must be compared.
    assert!(
        compared * 4 >= inputs.len() * 3,
        "only {compared} of {} frames localized on both: {runs:?}",
        inputs.len()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
