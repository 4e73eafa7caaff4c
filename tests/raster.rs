//! Image input: every format and depth a user may hand us decodes to the same grey values,
//! including the real TIFFs of `../shared/data/skerki6` (whose tags are out of order), and
//! `mosaicnav info` reports the adapter or says how to get one.

use std::process::Command;

use mosaicnav::raster;

use crate::common::{data, gpu};

fn tmp_dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("mosaicnav-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn formats_and_depths_decode_to_the_same_grey() {
    let dir = tmp_dir("formats");
    let (w, h) = (23u32, 17u32);
    let grey8 =
        image::GrayImage::from_fn(w, h, |x, y| image::Luma([((x * 11 + y * 7) % 256) as u8]));
    let want: Vec<f32> = grey8.pixels().map(|p| f32::from(p[0]) / 255.0).collect();
    let grey16 = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(w, h, |x, y| {
        image::Luma([u16::from(grey8.get_pixel(x, y)[0]) * 257])
    });
    let rgb8 = image::RgbImage::from_fn(w, h, |x, y| {
        let v = grey8.get_pixel(x, y)[0];
        image::Rgb([v, v, v])
    });
    type Writer<'a> = Box<dyn Fn(&std::path::Path) + 'a>;
    let cases: Vec<(&str, Writer)> = vec![
        ("png8.png", Box::new(|p| grey8.save(p).unwrap())),
        ("png16.png", Box::new(|p| grey16.save(p).unwrap())),
        ("rgb.png", Box::new(|p| rgb8.save(p).unwrap())),
        ("grey.pgm", Box::new(|p| grey8.save(p).unwrap())),
        ("grey.tif", Box::new(|p| grey8.save(p).unwrap())),
        ("grey16.tif", Box::new(|p| grey16.save(p).unwrap())),
        ("rgb.tif", Box::new(|p| rgb8.save(p).unwrap())),
    ];
    for (name, write) in cases {
        let p = dir.join(name);
        write(&p);
        let img = raster::load_grey(&p).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!((img.width, img.height), (w as usize, h as usize), "{name}");
        // Lossless formats: exact up to the luma weights' rounding (< 1e-5 of full scale).
        let worst = img
            .data
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "{name}: max difference {worst}");
    }
    // JPEG is lossy: a smooth image survives within a few code values.
    let p = dir.join("rgb.jpg");
    let smooth = image::RgbImage::from_fn(w, h, |x, _| {
        image::Rgb([(x * 8) as u8, (x * 8) as u8, (x * 8) as u8])
    });
    smooth.save(&p).unwrap();
    let img = raster::load_grey(&p).unwrap();
    let worst = img
        .data
        .iter()
        .enumerate()
        .map(|(i, v)| (v - ((i as u32 % w) * 8) as f32 / 255.0).abs())
        .fold(0.0f32, f32::max);
    assert!(
        worst < 12.0 / 255.0,
        "jpeg: max difference {} code values",
        worst * 255.0
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn skerki_tiffs_with_unsorted_tags_decode() {
    let Some(dir) = data("skerki6") else { return };
    for k in 1..=6 {
        let img = raster::load_grey(&dir.join(format!("img_{k}.tif"))).unwrap();
        assert_eq!((img.width, img.height), (576, 384));
        let mean = img.data.iter().sum::<f32>() / img.data.len() as f32;
        // Real seafloor frames: neither black nor saturated.
        assert!(mean > 0.1 && mean < 0.9, "img_{k}: mean {mean}");
    }
}

#[test]
fn info_reports_the_adapter_as_json() {
    let Some(ctx) = gpu() else { return };
    let out = Command::new(env!("CARGO_BIN_EXE_mosaicnav"))
        .args(["info", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["name"], ctx.report().name);
    for key in ["backend", "device_type", "driver"] {
        assert!(v[key].is_string(), "missing {key}: {v}");
    }
    assert_eq!(
        v["limits"]["max_compute_workgroup_storage_size"], 16384,
        "default limits in use: {v}"
    );
}

#[test]
fn no_adapter_says_how_to_get_lavapipe() {
    // Point the Vulkan loader at no driver at all and forbid other backends.
    let out = Command::new(env!("CARGO_BIN_EXE_mosaicnav"))
        .arg("info")
        .env("WGPU_BACKEND", "vulkan")
        .env("VK_ICD_FILENAMES", "/nonexistent/icd.json")
        .env("VK_DRIVER_FILES", "/nonexistent/icd.json")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "info succeeded without a driver");
    assert!(
        err.contains("mesa-vulkan-drivers"),
        "the error must say how to get lavapipe: {err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}
