//! Reliability: what the program may replace, what bad files and numbers cost, and what it
//! never loses. Each test is named after a defect a user hit (the data-safety issue); they
//! run the release binary as a user would, except where a library call pins the same rule
//! more exactly (the lock held by another writer, the decoders' property test).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use mosaicnav::raster::PlanarRgb;
use mosaicnav::rng::SplitMix64;

use crate::common::{cli_peak_mib, gpu, mosaicnav_output as cli, scratch};

fn s(p: &Path) -> String {
    p.to_str().expect("utf-8 path").to_string()
}

/// Three overlapping 160×120 frames of one texture, written as PNGs into `dir`.
fn frames_into(dir: &Path) -> Vec<PathBuf> {
    std::fs::create_dir_all(dir).expect("dir");
    let (frames, _) = crate::render::synthetic_sequence(3, 160, 120);
    frames
        .iter()
        .enumerate()
        .map(|(k, f)| {
            let p = dir.join(format!("f{k}.png"));
            f.save_png(&p).expect("save");
            p
        })
        .collect()
}

/// A map that `build` made from three synthetic frames, once per test binary; tests copy it.
fn built_map() -> &'static Path {
    static MAP: OnceLock<PathBuf> = OnceLock::new();
    MAP.get_or_init(|| {
        let dir = scratch("safety-map");
        let frames = frames_into(&dir.join("frames"));
        let out = dir.join("map");
        let mut args = vec!["build".to_string()];
        args.extend(frames.iter().map(|p| s(p)));
        args.extend(["--out".into(), s(&out)]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let (ok, _, stderr) = cli(&args);
        assert!(ok, "the fixture build failed: {stderr}");
        out
    })
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("dir");
    for e in std::fs::read_dir(from).expect("read") {
        let e = e.expect("entry");
        std::fs::copy(e.path(), to.join(e.file_name())).expect("copy");
    }
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .expect("read")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn force_refuses_a_folder_holding_a_users_files_and_keeps_them() {
    let Some(_) = gpu() else { return };
    let dir = scratch("safety-force");
    let frames = frames_into(&dir.join("frames"));
    let f: Vec<String> = frames.iter().map(|p| s(p)).collect();
    // The reported case: `mkdir -p o/user; echo draft > o/user/thesis.txt; build --force`.
    let user = dir.join("o/user");
    std::fs::create_dir_all(&user).expect("dir");
    std::fs::write(user.join("thesis.txt"), "draft").expect("write");
    let (ok, _, stderr) = cli(&["build", &f[0], &f[1], "--out", &s(&user), "--force"]);
    assert!(!ok, "a folder of the user's was replaced");
    assert!(
        stderr.contains("map.json"),
        "the refusal says why: {stderr}"
    );
    assert_eq!(names(&user), ["thesis.txt"]);
    assert_eq!(
        std::fs::read_to_string(user.join("thesis.txt")).unwrap(),
        "draft"
    );

    // A real map of ours with one file of the user's added: refused, the file named.
    let map = dir.join("map");
    copy_dir(built_map(), &map);
    std::fs::write(map.join("notes.md"), "mine").expect("write");
    let before = std::fs::read(map.join("map.json")).expect("map.json");
    let (ok, _, stderr) = cli(&["build", &f[0], &f[1], "--out", &s(&map), "--force"]);
    assert!(!ok && stderr.contains("notes.md"), "{stderr}");
    assert_eq!(std::fs::read(map.join("map.json")).unwrap(), before);
    assert!(map.join("notes.md").exists());

    // Our map alone is replaced with --force, and nothing is left beside it.
    std::fs::remove_file(map.join("notes.md")).expect("rm");
    let (ok, stdout, stderr) = cli(&[
        "build",
        &f[0],
        &f[1],
        "--out",
        &s(&map),
        "--force",
        "--json",
    ]);
    assert!(ok, "{stderr}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("summary");
    assert_eq!(
        v["frames"], 2,
        "the new map (two frames) replaced the old (three)"
    );
    assert_eq!(names(&map), ["map.json", "mask.png", "mosaic.png"]);
    let hidden: Vec<String> = names(&dir)
        .into_iter()
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(hidden.is_empty(), "staging or lock left: {hidden:?}");
}

#[test]
fn force_never_removes_the_frames_of_the_run() {
    let Some(_) = gpu() else { return };
    let dir = scratch("safety-inputs");
    // `build o5 --out o5 --force`: the frames inside the map folder, next to a map of ours.
    let o5 = dir.join("o5");
    copy_dir(built_map(), &o5);
    let frames = frames_into(&o5);
    let (ok, _, stderr) = cli(&["build", &s(&o5), "--out", &s(&o5), "--force"]);
    assert!(!ok && stderr.contains("inside it"), "{stderr}");
    // And in a sub-folder of the map folder.
    let sub = dir.join("o6");
    copy_dir(built_map(), &sub);
    let inner = frames_into(&sub.join("frames"));
    let args: Vec<String> = ["build".to_string()]
        .into_iter()
        .chain(inner.iter().map(|p| s(p)))
        .chain(["--out".into(), s(&sub), "--force".into()])
        .collect();
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let (ok, _, stderr) = cli(&args);
    assert!(!ok, "{stderr}");
    for p in frames.iter().chain(&inner) {
        assert!(p.is_file(), "{} was lost", p.display());
    }
    assert!(o5.join("map.json").is_file() && sub.join("map.json").is_file());
}

#[test]
fn survey_force_keeps_files_it_did_not_write() {
    let Some(_) = gpu() else { return };
    let dir = scratch("safety-survey");
    let out = dir.join("survey");
    let small = [
        "survey",
        "--seed",
        "3",
        "--world-size",
        "512x512",
        "--size",
        "64x48",
        "--frames",
        "2",
        "--altitude",
        "0.6",
        "--out",
    ];
    let mut args = small.to_vec();
    let o = s(&out);
    args.push(&o);
    let (ok, _, stderr) = cli(&args);
    assert!(ok, "{stderr}");
    // Our survey is replaced with --force ...
    args.push("--force");
    let (ok, _, stderr) = cli(&args);
    assert!(ok, "{stderr}");
    // ... but not once a file of the user's is in it; and the world photograph given as
    // input may not be inside the output.
    std::fs::write(out.join("calibration-notes.txt"), "mine").expect("write");
    let (ok, _, stderr) = cli(&args);
    assert!(!ok && stderr.contains("calibration-notes.txt"), "{stderr}");
    assert!(out.join("calibration-notes.txt").exists() && out.join("truth.json").exists());
    std::fs::remove_file(out.join("calibration-notes.txt")).expect("rm");
    let world = out.join("world.png");
    let w = s(&world);
    let (ok, _, stderr) = cli(&[
        "survey",
        "--world",
        &w,
        "--size",
        "64x48",
        "--frames",
        "2",
        "--altitude",
        "0.6",
        "--out",
        &o,
        "--force",
    ]);
    assert!(!ok && stderr.contains("inside it"), "{stderr}");
    assert!(world.is_file());
}

#[test]
fn demo_refuses_an_output_folder_that_is_not_an_earlier_demo() {
    let Some(_) = gpu() else { return };
    let dir = scratch("safety-demo");
    // A user's camera.json where the demo writes its own, and a user's file in survey/.
    std::fs::create_dir_all(dir.join("survey")).expect("dir");
    std::fs::write(dir.join("camera.json"), "{\"mine\": true}").expect("write");
    let (ok, _, stderr) = cli(&["demo", "--out", &s(&dir), "--mission-seconds", "1"]);
    assert!(!ok, "the demo ran over a user's folder");
    assert!(stderr.contains("demo.json"), "{stderr}");
    assert_eq!(
        std::fs::read_to_string(dir.join("camera.json")).unwrap(),
        "{\"mine\": true}"
    );
    // With an earlier survey of ours in it but a foreign file beside the frames: refused.
    std::fs::remove_file(dir.join("camera.json")).expect("rm");
    std::fs::write(
        dir.join("survey/truth.json"),
        "{\"frames\": [], \"world_metres_per_pixel\": 0.005, \"camera\": {}}",
    )
    .expect("write");
    std::fs::write(dir.join("survey/diary.txt"), "mine").expect("write");
    let (ok, _, stderr) = cli(&["demo", "--out", &s(&dir), "--mission-seconds", "1"]);
    assert!(!ok && stderr.contains("diary.txt"), "{stderr}");
    assert!(dir.join("survey/diary.txt").exists());
}

#[test]
fn a_build_into_a_folder_another_run_is_writing_fails_clearly() {
    let Some(_) = gpu() else { return };
    let dir = scratch("safety-lock");
    let frames = frames_into(&dir.join("frames"));
    let out = dir.join("map");
    // Another writer holds the map folder (what a concurrent `build` does from begin to
    // commit).
    let held =
        mosaicnav::output::StagedDir::begin(&out, false, &mosaicnav::mosaic::map::MAP_OUTPUT, &[])
            .expect("the first writer");
    let (ok, _, stderr) = cli(&["build", &s(&frames[0]), &s(&frames[1]), "--out", &s(&out)]);
    assert!(!ok && stderr.contains("busy"), "{stderr}");
    drop(held);
    assert!(!out.exists(), "nothing was written by either");
    assert_eq!(names(&dir), ["frames"], "no staging or lock left behind");
}

/// Every file of `dir` with its bytes, sorted by name.
fn contents(dir: &Path) -> Vec<(String, Vec<u8>)> {
    names(dir)
        .into_iter()
        .map(|n| {
            let bytes = std::fs::read(dir.join(&n)).expect("read");
            (n, bytes)
        })
        .collect()
}

#[test]
fn a_commit_that_fails_keeps_the_old_output_and_leaves_no_staging_behind() {
    // Failures a commit meets as root too (no permission to take away): the staging folder
    // removed during the run (a clean-up of hidden folders), with and without an old output
    // to replace, and the old output replaced by a user's file during the run.
    use mosaicnav::mosaic::map::MAP_OUTPUT;
    use mosaicnav::output::StagedDir;
    let Some(_) = gpu() else { return };
    let dir = scratch("safety-rollback");
    let out = dir.join("map");
    copy_dir(built_map(), &out);
    let before = contents(&out);

    // With an old output: the exchange fails (nothing to exchange with), the fallback moves
    // the old output aside and then has nothing to move in; it must put the old one back.
    let staged = StagedDir::begin(&out, true, &MAP_OUTPUT, &[]).expect("begin");
    std::fs::write(staged.path().join("map.json"), "{}").expect("write");
    std::fs::remove_dir_all(staged.path()).expect("the staging folder goes");
    assert!(staged.commit().is_err(), "a commit of nothing succeeded");
    assert!(
        out.is_dir(),
        "the old output was not put back: {:?}",
        names(&dir)
    );
    assert_eq!(
        contents(&out),
        before,
        "the old output was not put back whole"
    );
    assert_eq!(
        names(&dir),
        ["map"],
        "staging, old output or lock left behind"
    );

    // Without one: nothing appears where the output was to go.
    let fresh = dir.join("fresh");
    let staged = StagedDir::begin(&fresh, false, &MAP_OUTPUT, &[]).expect("begin");
    std::fs::remove_dir_all(staged.path()).expect("the staging folder goes");
    assert!(staged.commit().is_err(), "a commit of nothing succeeded");
    assert!(!fresh.exists());
    assert_eq!(names(&dir), ["map"], "staging or lock left behind");

    // The old output replaced by a user's file during the run: refused at the commit, the
    // file untouched, the new output's staging removed.
    let staged = StagedDir::begin(&out, true, &MAP_OUTPUT, &[]).expect("begin");
    copy_dir(built_map(), staged.path());
    std::fs::remove_dir_all(&out).expect("rm");
    std::fs::write(&out, "the user's notes").expect("write");
    let err = staged.commit().expect_err("a user's file was replaced");
    assert!(err.to_string().contains("not a directory"), "{err}");
    assert_eq!(
        std::fs::read_to_string(&out).expect("read"),
        "the user's notes"
    );
    assert_eq!(names(&dir), ["map"], "staging or lock left behind");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A PNG file whose header declares `w × h` pixels and which holds almost nothing: what a
/// decompression bomb looks like to a reader that trusts headers.
fn png_claiming(path: &Path, w: u32, h: u32) {
    fn crc(bytes: &[u8]) -> u32 {
        let mut c = 0xFFFF_FFFFu32;
        for &b in bytes {
            c ^= u32::from(b);
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }
    fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
        out.extend((data.len() as u32).to_be_bytes());
        let mut body = kind.to_vec();
        body.extend(data);
        out.extend(&body);
        out.extend(crc(&body).to_be_bytes());
    }
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend(w.to_be_bytes());
    ihdr.extend(h.to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]); // 8-bit RGB
    chunk(&mut png, b"IHDR", &ihdr);
    // A zlib stream of a few zero rows: decoding would inflate it row after row.
    chunk(
        &mut png,
        b"IDAT",
        &[0x78, 0x9c, 0x63, 0x60, 0x18, 0x05, 0x00, 0x00],
    );
    chunk(&mut png, b"IEND", &[]);
    std::fs::write(path, png).expect("write");
}

#[test]
fn decompression_bombs_are_refused_from_the_header_with_little_memory() {
    let Some(_) = gpu() else { return };
    let dir = scratch("safety-bomb");
    std::fs::create_dir_all(&dir).expect("dir");
    let bomb = dir.join("bomb.png");
    png_claiming(&bomb, 20000, 20000);
    let frames = frames_into(&dir.join("frames"));
    let map = dir.join("map");
    copy_dir(built_map(), &map);
    // The map's mask replaced by the bomb: map.json declares a small mosaic.
    std::fs::copy(&bomb, map.join("mask.png")).expect("copy");
    let (b, f0, m) = (s(&bomb), s(&frames[0]), s(&map));
    let out = s(&dir.join("out"));
    let npy = s(&dir.join("dt.npy"));
    let cases: Vec<Vec<&str>> = vec![
        vec!["build", &f0, &b, "--out", &out],
        vec!["register", &b, &f0],
        vec!["distance", &b, "--out", &npy],
        vec!["distance", &b, "--out", &npy, "--cpu"],
        vec!["survey", "--world", &b, "--size", "64x48", "--out", &out],
        vec!["plan", "--mask", &b, "--from", "1,1", "--to", "2,2"],
        vec!["plan", "--map", &m, "--from", "1,1", "--to", "2,2"],
        vec!["localize", "--map", &m, &f0],
    ];
    // A refused bomb costs its header: the binary, its libraries and the message stay far
    // below 100 MiB (decoding this one would take 1.1 GiB as 8-bit RGB, 4.8 GiB as f32).
    const REFUSED_PEAK_MIB: f64 = 100.0;
    for args in &cases {
        let (ok, _, stderr, peak) = cli_peak_mib(args);
        assert!(!ok, "{args:?} accepted a 20000×20000 bomb");
        assert!(
            stderr.contains("20000×20000"),
            "{args:?}: the refusal names the size: {stderr}"
        );
        assert!(
            peak < REFUSED_PEAK_MIB,
            "{args:?} reached {peak:.0} MiB before refusing"
        );
    }
    assert!(!dir.join("out").exists() && !dir.join("dt.npy").exists());
}

#[test]
fn a_truncated_jpeg_is_an_error_not_a_grey_frame() {
    let dir = scratch("safety-jpeg");
    std::fs::create_dir_all(&dir).expect("dir");
    let (frames, _) = crate::render::synthetic_sequence(1, 160, 120);
    let f = &frames[0];
    let n = f.width * f.height;
    let rgb = image::RgbImage::from_fn(f.width as u32, f.height as u32, |x, y| {
        let i = y as usize * f.width + x as usize;
        let q = |c: usize| (f.data[c * n + i].clamp(0.0, 1.0) * 255.0) as u8;
        image::Rgb([q(0), q(1), q(2)])
    });
    let whole = dir.join("whole.jpg");
    rgb.save(&whole).expect("save jpeg");
    let bytes = std::fs::read(&whole).expect("read");
    assert!(
        mosaicnav::raster::load_grey(&whole).is_ok(),
        "the whole JPEG decodes"
    );
    // Cut to a third (the reported case), and just before its end-of-image marker.
    for keep in [bytes.len() / 3, bytes.len() - 2] {
        let cut = dir.join(format!("cut-{keep}.jpg"));
        std::fs::write(&cut, &bytes[..keep]).expect("write");
        let err = mosaicnav::raster::load_grey(&cut).expect_err("a truncated JPEG was accepted");
        assert!(err.to_string().contains("truncated"), "{err}");
    }
    // The other formats a user may hand us are refused when cut short too.
    let grey = image::DynamicImage::ImageRgb8(rgb).into_luma8();
    for ext in ["png", "tif", "pgm"] {
        let p = dir.join(format!("whole.{ext}"));
        grey.save(&p).expect("save");
        let bytes = std::fs::read(&p).expect("read");
        let cut = dir.join(format!("cut.{ext}"));
        std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).expect("write");
        assert!(
            mosaicnav::raster::load_grey(&cut).is_err(),
            "a truncated .{ext} was accepted"
        );
    }
    // And through the command line: no output, a clear message.
    let cut = s(&dir.join(format!("cut-{}.jpg", bytes.len() / 3)));
    let (ok, _, stderr) = cli(&["register", &cut, &s(&whole)]);
    assert!(!ok && stderr.contains("truncated"), "{stderr}");
}

#[test]
fn fifos_and_devices_are_refused_as_frames_without_hanging() {
    let dir = scratch("safety-fifo");
    std::fs::create_dir_all(&dir).expect("dir");
    let fifo = dir.join("frame.png");
    let c = std::ffi::CString::new(s(&fifo)).expect("path");
    // SAFETY: a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0, "mkfifo");
    let other = frames_into(&dir.join("frames"));
    let o = s(&other[0]);
    for bad in [s(&fifo), "/dev/zero".to_string()] {
        // Opening a FIFO with no writer would block for ever: the test would hang, not fail.
        let (ok, _, stderr) = cli(&["register", &bad, &o]);
        assert!(
            !ok && stderr.contains("not a regular file"),
            "{bad}: {stderr}"
        );
    }
    let (ok, _, stderr) = cli(&[
        "plan",
        "--cost",
        "/dev/zero",
        "--from",
        "0,0",
        "--to",
        "1,1",
    ]);
    assert!(!ok && stderr.contains("not a regular file"), "{stderr}");
}

#[test]
fn file_outputs_use_unique_temporaries_and_keep_user_files() {
    let dir = scratch("safety-files");
    std::fs::create_dir_all(&dir).expect("dir");
    let mask = dir.join("mask.png");
    let mut img = image::GrayImage::new(80, 60);
    for (x, y, p) in img.enumerate_pixels_mut() {
        p[0] = if (4..76).contains(&x) && (4..56).contains(&y) {
            255
        } else {
            0
        };
    }
    img.save(&mask).expect("save");
    let m = s(&mask);
    // `--out DIR` where DIR is a folder: refused, and no `DIR.tmp` is left.
    let folder = dir.join("grids");
    std::fs::create_dir(&folder).expect("dir");
    let (ok, _, stderr) = cli(&["distance", &m, "--out", &s(&folder), "--cpu"]);
    assert!(!ok && stderr.contains("not a regular file"), "{stderr}");
    // A missing folder: refused before work.
    let (ok, _, stderr) = cli(&["distance", &m, "--out", &s(&dir.join("no/dt.npy")), "--cpu"]);
    assert!(!ok && stderr.contains("does not exist"), "{stderr}");
    // The output may not be the input.
    let (ok, _, stderr) = cli(&["distance", &m, "--out", &m, "--cpu"]);
    assert!(!ok && stderr.contains("inputs"), "{stderr}");
    // A user's `X.tmp` is never touched by `--save-cost X`, and a user's file at X that is
    // not a grid is not replaced.
    let cost = dir.join("cost.npy");
    std::fs::write(dir.join("cost.npy.tmp"), "user's").expect("write");
    let c = s(&cost);
    let plan = [
        "plan",
        "--mask",
        &m,
        "--from",
        "20,20",
        "--to",
        "60,40",
        "--save-cost",
        &c,
    ];
    let (ok, _, stderr) = cli(&plan);
    assert!(ok, "{stderr}");
    let (ok, _, stderr) = cli(&plan);
    assert!(ok, "our own grid is replaced: {stderr}");
    std::fs::write(dir.join("thesis.npy"), "my thesis").expect("write");
    let t = s(&dir.join("thesis.npy"));
    let (ok, _, stderr) = cli(&[
        "plan",
        "--mask",
        &m,
        "--from",
        "20,20",
        "--to",
        "60,40",
        "--save-cost",
        &t,
    ]);
    assert!(!ok && stderr.contains("not a .npy"), "{stderr}");
    assert_eq!(
        std::fs::read_to_string(dir.join("thesis.npy")).unwrap(),
        "my thesis"
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("cost.npy.tmp")).unwrap(),
        "user's"
    );
    assert_eq!(
        names(&dir),
        [
            "cost.npy",
            "cost.npy.tmp",
            "grids",
            "mask.png",
            "thesis.npy"
        ],
        "only the outputs asked for were written"
    );
}

#[test]
fn numbers_are_validated_before_any_work() {
    let Some(_) = gpu() else { return };
    let dir = scratch("safety-numbers");
    let frames = frames_into(&dir.join("frames"));
    let f0 = s(&frames[0]);
    let out = s(&dir.join("out"));
    let survey = |extra: &[&str]| {
        let mut a = vec![
            "survey",
            "--seed",
            "1",
            "--world-size",
            "512x512",
            "--size",
            "64x48",
        ];
        a.extend(extra);
        cli(&a)
    };
    let (ok, _, stderr) = survey(&["--tilt", "NaN", "--out", &out]);
    assert!(!ok && stderr.contains("tilt"), "{stderr}");
    let (ok, _, stderr) = survey(&["--tilt", "95", "--out", &out]);
    assert!(!ok && stderr.contains("tilt"), "{stderr}");
    let (ok, _, stderr) = survey(&["--out", "/proc/mosaicnav-survey"]);
    assert!(!ok && stderr.contains("cannot write"), "{stderr}");
    // Refused before the geometry stage: no stage report was printed.
    let (ok, _, stderr) = cli(&[
        "build",
        &f0,
        &s(&frames[1]),
        "--out",
        &out,
        "--tile-size",
        "0",
    ]);
    assert!(
        !ok && stderr.contains("tile_size") && !stderr.contains("geometry"),
        "{stderr}"
    );
    // A negative number after a space is a number to refuse, not an unknown argument.
    let (ok, _, stderr) = cli(&[
        "plan", "--mask", &f0, "--from", "1,1", "--to", "2,2", "--scale", "-4",
    ]);
    assert!(!ok && !stderr.contains("unexpected argument"), "{stderr}");
    let (ok, _, stderr) = cli(&["build", &f0, "--out", &out, "--altitude", "-4"]);
    assert!(!ok && stderr.contains("altitude"), "{stderr}");
    // Costs the planner cannot represent: subnormal (a 3× longer path today) and huge
    // (sums overflow into "forbidden").
    for bad in [1e-320, 1e308] {
        let mut grid = mosaicnav::plan::Grid::new(8, 8, vec![1.0f64; 64]).expect("grid");
        grid.data[27] = bad;
        let p = dir.join(format!("cost-{bad:e}.npy"));
        mosaicnav::plan::npy::write_npy_f64(&p, &grid).expect("write");
        let (ok, _, stderr) = cli(&["plan", "--cost", &s(&p), "--from", "0,0", "--to", "7,7"]);
        assert!(
            !ok && stderr.contains("cannot represent"),
            "{bad:e}: {stderr}"
        );
    }
    assert!(!dir.join("out").exists());
}

/// Bounded property test of every decoder and parser a user's file reaches: valid files,
/// mutated at random (bytes flipped, cut short, spliced), must give `Ok` or a clear `Err`,
/// never a panic or a hang. 120 mutants per format with a fixed seed; a case that panics is
/// saved under the scratch folder so that it becomes a regression test.
#[test]
fn decoders_and_parsers_never_panic_on_mutated_files() {
    let dir = scratch("safety-fuzz");
    std::fs::create_dir_all(&dir).expect("dir");
    let (frames, _) = crate::render::synthetic_sequence(1, 48, 40);
    let f: &PlanarRgb = &frames[0];
    let png = dir.join("seed.png");
    f.save_png(&png).expect("png");
    let rgb = image::open(&png).expect("open").into_rgb8();
    let mut seeds: Vec<(&str, Vec<u8>)> = vec![("png", std::fs::read(&png).expect("read"))];
    for ext in ["jpg", "tif", "pgm"] {
        let p = dir.join(format!("seed.{ext}"));
        if ext == "pgm" {
            image::DynamicImage::ImageRgb8(rgb.clone())
                .into_luma8()
                .save(&p)
                .expect("save");
        } else {
            rgb.save(&p).expect("save");
        }
        seeds.push((ext, std::fs::read(&p).expect("read")));
    }
    let npy = dir.join("seed.npy");
    let grid = mosaicnav::plan::Grid::new(5, 4, (0..20).map(f64::from).collect()).expect("grid");
    mosaicnav::plan::npy::write_npy_f64(&npy, &grid).expect("npy");
    seeds.push(("npy", std::fs::read(&npy).expect("read")));
    let cam = mosaicnav::geometry::camera::Intrinsics::with_size(48, 40).expect("camera");
    seeds.push(("camera.json", serde_json::to_vec(&cam).expect("json")));

    let mut rng = SplitMix64::new(0x5afe_f00d);
    let mut cases = 0;
    for (ext, seed) in &seeds {
        for k in 0..120 {
            let mut b = seed.clone();
            match rng.next_u64() % 4 {
                0 => {
                    for _ in 0..1 + rng.next_u64() % 8 {
                        let i = (rng.next_u64() % b.len() as u64) as usize;
                        b[i] = rng.next_u64() as u8;
                    }
                }
                1 => b.truncate((rng.next_u64() % b.len() as u64) as usize),
                2 => {
                    let i = (rng.next_u64() % b.len() as u64) as usize;
                    let j = (rng.next_u64() % b.len() as u64) as usize;
                    let piece: Vec<u8> = b[i.min(j)..i.max(j)].to_vec();
                    b.splice(j..j, piece);
                }
                _ => {
                    // Header fields are where sizes live: hit the first 64 bytes.
                    let i = (rng.next_u64() % b.len().min(64) as u64) as usize;
                    b[i] = [0x00, 0xFF, 0x7F, 0x80][(rng.next_u64() % 4) as usize];
                }
            }
            let p = dir.join(format!("case-{k}.{ext}"));
            std::fs::write(&p, &b).expect("write");
            let result = std::panic::catch_unwind(|| match *ext {
                "npy" => mosaicnav::plan::npy::read_npy(&p)
                    .map(|_| ())
                    .map_err(|e| e.to_string()),
                "camera.json" => mosaicnav::geometry::camera::Intrinsics::load(&p)
                    .map(|_| ())
                    .map_err(|e| e.to_string()),
                _ => mosaicnav::raster::load_grey(&p)
                    .map(|_| ())
                    .map_err(|e| e.to_string()),
            });
            match result {
                Ok(Ok(())) => {}
                Ok(Err(msg)) => assert!(!msg.is_empty(), "an error without a message"),
                Err(_) => {
                    let keep = dir.join(format!("panic-{k}.{ext}"));
                    std::fs::write(&keep, &b).expect("keep");
                    panic!("the {ext} reader panicked on {}", keep.display());
                }
            }
            std::fs::remove_file(&p).expect("rm");
            cases += 1;
        }
    }
    assert_eq!(cases, 120 * seeds.len(), "every mutant was tried");

    // map.json: the parser behind every command that takes --map.
    let Some(_) = gpu() else { return };
    let text = std::fs::read_to_string(built_map().join("map.json")).expect("map.json");
    let map_dir = dir.join("map");
    copy_dir(built_map(), &map_dir);
    for k in 0..60 {
        let mut b = text.clone().into_bytes();
        let i = (rng.next_u64() % b.len() as u64) as usize;
        match k % 3 {
            0 => b.truncate(i),
            1 => b[i] = b"0-9e{}[]\",:"[(rng.next_u64() % 11) as usize],
            _ => b.splice(i..i, b"1e999".iter().copied()).for_each(drop),
        }
        std::fs::write(map_dir.join("map.json"), &b).expect("write");
        let r =
            std::panic::catch_unwind(|| mosaicnav::mosaic::map::Map::load(&map_dir).map(|_| ()));
        assert!(r.is_ok(), "Map::load panicked on mutant {k}");
    }
}

#[test]
fn priors_that_are_not_homographies_are_refused_before_any_work() {
    let dir = scratch("safety-prior");
    let frames = frames_into(&dir);
    let (a, b) = (s(&frames[0]), s(&frames[1]));
    for (prior, expect) in [
        ("1,0,0,0,1,0,0,0", "9 comma-separated"),
        ("1,0,0,0,1,0,0,0,1,0", "9 comma-separated"),
        ("1,0,NaN,0,1,0,0,0,1", "non-finite"),
        ("1,0,inf,0,1,0,0,0,1", "non-finite"),
        ("1,,0,0,1,0,0,0,1", "not a number"),
        ("0,0,0,0,0,0,0,0,0", "singular"),
        ("1,2,3,2,4,6,0,0,1", "singular"),
        ("1e300,0,0,0,1e300,0,0,0,1e300", ""),
    ] {
        let (ok, _, stderr) = cli(&["register", &a, &b, "--prior", prior]);
        if expect.is_empty() {
            // A large but regular prior is a prior (the identity scaled): it must not fail
            // for its size alone.
            assert!(!stderr.contains("singular"), "{prior}: {stderr}");
        } else {
            assert!(!ok && stderr.contains(expect), "{prior}: {stderr}");
        }
    }
}
