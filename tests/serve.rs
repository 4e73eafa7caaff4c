//! The operator's station (`mosaicnav serve`): its JSON API without a browser (goal
//! validation, the plan against the library planner and `mosaicnav plan`, watchers of one
//! mission, a watcher leaving mid-mission, a second start refused, pause and stop, bad JSON,
//! path traversal, the default bind), then the page itself in headless Chromium driven
//! through WebDriver.
//!
//! The map is a truth map of a small procedural world (256 × 256 px at 2 cm, a 2.3 m disc,
//! a 160 × 120 camera at 1.5 m), the missions a few seconds of the simulator with perfect
//! localization.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use mosaicnav::control::{RouteConfig, RoutePlanner};
use mosaicnav::geometry::camera::Intrinsics;
use mosaicnav::mosaic::map::Map;
use mosaicnav::plan::planner::plan_on_map;
use mosaicnav::raster::ImageView;
use mosaicnav::serve::{DEFAULT_BIND, Server, Station, StationConfig};
use mosaicnav::sim::mission::{TruthMapSpec, truth_map};
use mosaicnav::sim::{WorldKernels, WorldSource, WorldSpec};

use crate::common::{gpu, gpu_arc, missing, mosaicnav_output, scratch};

const WORLD: WorldSpec = WorldSpec {
    seed: 8,
    width: 1024,
    height: 1024,
    metres_per_pixel: 0.005,
};

/// The vehicle's start on the map (its reference frame's centre), mosaic px.
fn start_of(addr: SocketAddr) -> [f64; 2] {
    let (s, _, b) = http(addr, "GET", "/api/map", None);
    assert_eq!(s, 200);
    serde_json::from_value(json_of(&b)["start"].clone()).expect("start")
}

fn map_dir() -> Option<&'static Path> {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    let ctx = gpu()?;
    Some(DIR.get_or_init(|| {
        let dir = scratch("serve-map");
        let world = WorldKernels::new(ctx)
            .expect("kernels")
            .generate(ctx, &WORLD)
            .expect("world");
        truth_map(
            ctx,
            &world,
            &TruthMapSpec {
                downsample: 4,
                centre_m: [2.56, 2.56],
                radius_m: 2.3,
                camera: Intrinsics::with_size(160, 120).expect("camera"),
                altitude_m: 1.5,
            },
            &dir,
            false,
        )
        .expect("truth map")
    }))
}

/// A station on `map` writing into a fresh folder, listening on a free loopback port.
fn server(map: &Path, name: &str) -> (Server, PathBuf) {
    let out = scratch(name);
    let station = Station::open(StationConfig {
        map_dir: map.to_path_buf(),
        world: WorldSource::Procedural(WORLD),
        out_dir: out.clone(),
    })
    .expect("station opens");
    let station = station.with_gpu(gpu_arc().expect("gpu"));
    let server = Server::start(station, SocketAddr::new(DEFAULT_BIND, 0)).expect("listens");
    (server, out)
}

/// One HTTP/1.1 request on its own connection: status, content type, body.
fn http(
    addr: SocketAddr,
    method: &str,
    target: &str,
    body: Option<&str>,
) -> (u16, String, Vec<u8>) {
    let (status, head, body) = http_raw(addr, method, target, body);
    let content_type = head
        .lines()
        .find_map(|l| {
            let (k, v) = l.split_once(':')?;
            k.eq_ignore_ascii_case("content-type")
                .then(|| v.trim().to_string())
        })
        .unwrap_or_default();
    (status, content_type, body)
}

/// The request's status, response head and (de-chunked) body.
fn http_raw(
    addr: SocketAddr,
    method: &str,
    target: &str,
    body: Option<&str>,
) -> (u16, String, Vec<u8>) {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let body = body.unwrap_or("");
    write!(
        s,
        "{method} {target} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    // Read the head, then exactly the body it announces (a WebDriver server may keep the
    // connection open whatever the request said).
    let mut r = BufReader::new(s);
    let mut head = String::new();
    loop {
        let mut l = String::new();
        r.read_line(&mut l).expect("response head");
        if l == "\r\n" || l.is_empty() {
            break;
        }
        head.push_str(&l);
    }
    let status: u16 = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("no status in '{head}'"));
    let lower = head.to_ascii_lowercase();
    let length = lower.lines().find_map(|l| {
        l.strip_prefix("content-length:")
            .and_then(|v| v.trim().parse::<usize>().ok())
    });
    let mut rest = Vec::new();
    if let Some(n) = length {
        rest.resize(n, 0);
        r.read_exact(&mut rest).expect("body");
    } else if lower.contains("transfer-encoding: chunked") {
        loop {
            let mut size = String::new();
            r.read_line(&mut size).expect("chunk size");
            let n = usize::from_str_radix(size.trim(), 16).expect("chunk size");
            let mut chunk = vec![0; n + 2];
            r.read_exact(&mut chunk).expect("chunk");
            if n == 0 {
                break;
            }
            rest.extend_from_slice(&chunk[..n]);
        }
    } else {
        r.read_to_end(&mut rest).expect("body");
    }
    (status, head, rest)
}

fn json_of(b: &[u8]) -> Value {
    serde_json::from_slice(b)
        .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(b)))
}

fn post(addr: SocketAddr, path: &str, body: &Value) -> (u16, Value) {
    let (s, _, b) = http(addr, "POST", path, Some(&body.to_string()));
    (s, json_of(&b))
}

/// A watcher of the event stream.
struct Watcher {
    lines: BufReader<TcpStream>,
}

impl Watcher {
    fn connect(addr: SocketAddr) -> Self {
        let mut s = TcpStream::connect(addr).expect("connect");
        s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
        write!(
            s,
            "GET /api/events HTTP/1.1\r\nHost: localhost\r\nAccept: text/event-stream\r\n\r\n"
        )
        .unwrap();
        let mut lines = BufReader::new(s);
        let mut head = String::new();
        loop {
            let mut l = String::new();
            lines.read_line(&mut l).expect("head");
            if l == "\r\n" || l.is_empty() {
                break;
            }
            head.push_str(&l);
        }
        assert!(head.starts_with("HTTP/1.1 200"), "{head}");
        assert!(head.contains("text/event-stream"), "{head}");
        Self { lines }
    }

    /// The next event (its JSON), skipping keep-alive comments.
    fn next(&mut self) -> Value {
        loop {
            let mut l = String::new();
            let n = self.lines.read_line(&mut l).expect("event line");
            assert!(n > 0, "the stream ended");
            if let Some(d) = l.strip_prefix("data: ") {
                return json_of(d.trim_end().as_bytes());
            }
        }
    }

    /// Events until one of `kind` (that one included), within `limit`.
    fn until(&mut self, kind: &str, limit: Duration) -> Vec<Value> {
        let t0 = Instant::now();
        let mut seen = Vec::new();
        loop {
            assert!(t0.elapsed() < limit, "no '{kind}' event within {limit:?}");
            let e = self.next();
            let done = e["type"] == kind;
            seen.push(e);
            if done {
                return seen;
            }
        }
    }
}

/// Path length of the library planner's path from `from` to `to` (cell centres joined,
/// mosaic px) and its cost: what the station must report for the same leg.
fn library_leg(map: &Map, from: [f64; 2], to: [f64; 2]) -> (f64, f64) {
    let mask = map.mask().unwrap().to_mask();
    let cfg = RouteConfig::default();
    let planner = RoutePlanner::new(
        ImageView::new(map.mask().unwrap().width, map.mask().unwrap().height, &mask),
        &cfg,
    )
    .unwrap();
    let p = plan_on_map(
        &planner.cost,
        (from[0], from[1]),
        (to[0], to[1]),
        &cfg.waypoints,
    )
    .unwrap();
    let len = p
        .path
        .windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum();
    (len, p.path_cost)
}

fn assert_close(got: f64, want: f64) {
    assert!(
        (got - want).abs() <= 1e-12 * want.abs().max(1.0),
        "{got} vs {want}"
    );
}

#[test]
fn the_plan_api_matches_the_planner_and_refuses_goals_off_the_valid_region_or_unreachable() {
    let Some(dir) = map_dir() else { return };
    let map = Map::load(dir).unwrap();
    let mpp = map.file.metres_per_pixel.unwrap();
    let (srv, _) = server(dir, "serve-plan-out");
    let addr = srv.addr();
    let start = start_of(addr);
    // The truth map's reference frame lies at the disc's centre.
    assert!(
        (start[0] - 128.0).abs() < 2.0 && (start[1] - 128.0).abs() < 2.0,
        "{start:?}"
    );
    let (s, head, _) = http_raw(addr, "GET", "/api/map", None);
    assert_eq!(s, 200);
    assert!(
        head.to_ascii_lowercase().contains("content-length:"),
        "{head}"
    );
    let goals = [[190.0, 120.0], [90.0, 170.0]];
    let (status, route) = post(addr, "/api/plan", &json!({"goals": goals}));
    assert_eq!(status, 200, "{route}");
    assert_eq!(route["start"], json!(start));
    let legs = route["legs"].as_array().unwrap();
    assert_eq!(legs.len(), 2);
    let mut from = start;
    let mut total = 0.0;
    for (leg, to) in legs.iter().zip(goals) {
        let (len_px, cost) = library_leg(&map, from, to);
        // The same Dijkstra on the same grid: equal but for the JSON's decimal text, which
        // serde_json's reader may take back a unit in the last place off (1e-12 relative).
        assert_close(leg["path_cost"].as_f64().unwrap(), cost);
        assert_close(leg["length_px"].as_f64().unwrap(), len_px);
        assert_close(leg["length_m"].as_f64().unwrap(), len_px * mpp);
        assert_eq!(
            leg["waypoints"].as_array().unwrap().last().unwrap(),
            &json!(to)
        );
        total += len_px * mpp;
        from = to;
    }
    assert!((route["length_m"].as_f64().unwrap() - total).abs() < 1e-9);
    // And `mosaicnav plan` prints the same cost for the first leg.
    let (ok, stdout, stderr) = mosaicnav_output(&[
        "plan",
        "--map",
        dir.to_str().unwrap(),
        "--from",
        &format!("{},{}", start[0], start[1]),
        "--to",
        "190,120",
        "--json",
    ]);
    assert!(ok, "{stderr}");
    let cli = json_of(stdout.trim().as_bytes());
    assert_eq!(cli["path_cost"], legs[0]["path_cost"]);
    assert_eq!(cli["path"], legs[0]["path"]);

    // Outside the disc (a corner of the mosaic), off the mosaic, not a number.
    let (s, e) = post(
        addr,
        "/api/plan",
        &json!({"goals": [[190.0, 120.0], [6.0, 6.0]]}),
    );
    assert_eq!(s, 422, "{e}");
    assert_eq!(e["goal"], 1);
    let why = e["error"].as_str().unwrap();
    assert!(
        why.contains("goal 2") && why.contains("outside the mosaic's valid region"),
        "{why}"
    );
    let (s, e) = post(addr, "/api/plan", &json!({"goals": [[-40.0, 10.0]]}));
    assert_eq!(s, 422, "{e}");
    assert!(
        e["error"]
            .as_str()
            .unwrap()
            .contains("off the 256×256 mosaic"),
        "{e}"
    );
    srv.shut_down();

    // Unreachable: the same map with a wall cut across its valid region east of the start.
    let walled = scratch("serve-walled-map");
    std::fs::create_dir_all(&walled).unwrap();
    for f in ["map.json", "mosaic.png"] {
        std::fs::copy(dir.join(f), walled.join(f)).unwrap();
    }
    let mut mask = image::open(dir.join("mask.png")).unwrap().to_luma8();
    for y in 0..mask.height() {
        for x in 160..180 {
            mask.put_pixel(x, y, image::Luma([0]));
        }
    }
    mask.save(walled.join("mask.png")).unwrap();
    let (srv, _) = server(&walled, "serve-walled-out");
    let (s, e) = post(
        srv.addr(),
        "/api/plan",
        &json!({"goals": [[120.0, 100.0], [210.0, 128.0]]}),
    );
    assert_eq!(s, 422, "{e}");
    assert_eq!(e["goal"], 1);
    let why = e["error"].as_str().unwrap();
    assert!(
        why.contains("unreachable") || why.contains("no path"),
        "{why}"
    );
    // A start request with it is refused the same way, before anything flies.
    let (s, e) = post(
        srv.addr(),
        "/api/mission/start",
        &json!({"goals": [[210.0, 128.0]], "pose": "truth"}),
    );
    assert_eq!(s, 422, "{e}");
    srv.shut_down();
}

#[test]
fn bad_requests_get_clear_4xx_answers_and_no_file_is_ever_served() {
    let Some(dir) = map_dir() else { return };
    let (srv, _) = server(dir, "serve-bad-out");
    let addr = srv.addr();
    for (body, needle) in [
        ("{\"goals\": [[1, 2]", "bad JSON"),
        ("not json", "bad JSON"),
        ("{\"goals\": [[1, 2]], \"out\": \"/etc\"}", "unknown field"),
        ("{\"goals\": [[1, \"x\"]]}", "bad JSON"),
        ("", "bad JSON"),
    ] {
        for path in ["/api/plan", "/api/mission/start"] {
            let (s, _, b) = http(addr, "POST", path, Some(body));
            let e = json_of(&b);
            assert_eq!(s, 400, "{path} {body}: {e}");
            assert!(
                e["error"].as_str().unwrap().contains(needle),
                "{path} {body}: {e}"
            );
        }
    }
    let (s, e) = post(addr, "/api/mission/start", &json!({"goals": []}));
    assert_eq!(s, 422, "{e}");
    let (s, e) = post(
        addr,
        "/api/mission/start",
        &json!({"goals": [[150.0, 128.0]], "speed": -1}),
    );
    assert_eq!(s, 422, "{e}");
    let (s, e) = post(addr, "/api/mission/stop", &json!({}));
    assert_eq!(s, 409, "nothing to stop: {e}");
    let big = format!("{{\"goals\": [{}]}}", vec!["[1, 2]"; 200_000].join(","));
    let (s, _, _) = http(addr, "POST", "/api/plan", Some(&big));
    assert_eq!(s, 413);
    // Traversal in the path and in every parameter: refused, and no file's content comes back.
    for target in [
        "/../../../../etc/passwd",
        "/station.js/../../Cargo.toml",
        "/%2e%2e/%2e%2e/Cargo.toml",
        "/assets/station.js",
        "/api/tile/../../../Cargo.toml",
        "/api/tile?layer=../../../../etc/passwd&level=0&x=0&y=0",
        "/api/tile?layer=mosaic&level=..%2f..&x=0&y=0",
        "/api/tile?layer=mosaic&level=0&x=0&y=0&file=/etc/passwd",
        "/api/tile?layer=mosaic&level=0&x=0&y=0&path=..%2FCargo.toml",
        "/api/map?path=../../Cargo.toml",
        "/api/events?file=/etc/passwd",
        "/api/tile?layer=mosaic&level=9&x=0&y=0",
        "/api/tile?layer=mosaic&level=0&x=99&y=0",
    ] {
        let (s, _, b) = http(addr, "GET", target, None);
        let text = String::from_utf8_lossy(&b);
        assert!((400..500).contains(&s), "{target}: {s} {text}");
        assert!(
            !text.contains("[package]") && !text.contains("root:"),
            "{target}: {text}"
        );
        assert!(json_of(&b)["error"].is_string(), "{target}: {text}");
    }
    let (s, _, _) = http(addr, "DELETE", "/api/plan", None);
    assert_eq!(s, 405);
    // Another site's page in the operator's browser: a plain-text POST, a foreign Host.
    let mut raw = TcpStream::connect(addr).unwrap();
    write!(raw, "POST /api/mission/stop HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\nContent-Type: text/plain\r\nContent-Length: 2\r\n\r\n{{}}").unwrap();
    let mut answer = String::new();
    raw.read_to_string(&mut answer).unwrap();
    assert!(answer.starts_with("HTTP/1.1 415"), "{answer}");
    let mut raw = TcpStream::connect(addr).unwrap();
    write!(
        raw,
        "GET /api/map HTTP/1.1\r\nHost: evil.example:{}\r\nConnection: close\r\n\r\n",
        addr.port()
    )
    .unwrap();
    let mut answer = String::new();
    raw.read_to_string(&mut answer).unwrap();
    assert!(answer.starts_with("HTTP/1.1 421"), "{answer}");
    // Still serving, and a tile is a PNG of the asked part of the mosaic.
    let (s, ct, b) = http(addr, "GET", "/api/tile?layer=mosaic&level=0&x=0&y=0", None);
    assert_eq!((s, ct.as_str()), (200, "image/png"));
    let tile = image::load_from_memory(&b).unwrap().to_rgb8();
    assert_eq!(tile.dimensions(), (256, 256));
    let map = Map::load(dir).unwrap();
    let n = map.mosaic().unwrap().width * map.mosaic().unwrap().height;
    let (x, y) = (77usize, 140usize);
    let want =
        (map.mosaic().unwrap().data[n + y * map.mosaic().unwrap().width + x] * 255.0).round();
    // ±1 grey level: the tile is the mosaic's own 8-bit value (rounding of the f32 copy).
    assert!((f32::from(tile.get_pixel(x as u32, y as u32)[1]) - want).abs() <= 1.0);
    for layer in ["valid", "cost"] {
        let (s, ct, _) = http(
            addr,
            "GET",
            &format!("/api/tile?layer={layer}&level=0&x=0&y=0"),
            None,
        );
        assert_eq!((s, ct.as_str()), (200, "image/png"), "{layer}");
    }
    let (s, ct, page) = http(addr, "GET", "/", None);
    assert_eq!((s, ct.as_str()), (200, "text/html; charset=utf-8"));
    assert!(String::from_utf8_lossy(&page).contains("/station.js"));
    srv.shut_down();
}

#[test]
fn the_server_binds_to_loopback_unless_told_and_needs_the_simulated_vehicle() {
    let Some(dir) = map_dir() else { return };
    assert!(DEFAULT_BIND.is_loopback());
    let out = scratch("serve-cli-out");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_mosaicnav"))
        .args([
            "serve",
            "--map",
            dir.to_str().unwrap(),
            "--sim",
            "--seed",
            "8",
        ])
        .args([
            "--world-size",
            "1024x1024",
            "--port",
            "0",
            "--out",
            out.to_str().unwrap(),
        ])
        .env("XDG_RUNTIME_DIR", "/tmp")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("serve runs");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .expect("the address line");
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("http://"))
        .unwrap_or_else(|| panic!("no address in '{line}'"));
    let addr: SocketAddr = url
        .trim_start_matches("http://")
        .trim_end_matches('/')
        .parse()
        .unwrap();
    assert!(addr.ip().is_loopback(), "default bind {addr}");
    let (s, _, b) = http(addr, "GET", "/api/map", None);
    let _ = child.kill();
    let _ = child.wait();
    assert_eq!(s, 200);
    assert_eq!(json_of(&b)["width"], 256);
    let (ok, _, stderr) = mosaicnav_output(&[
        "serve",
        "--map",
        dir.to_str().unwrap(),
        "--seed",
        "8",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!ok && stderr.contains("--sim"), "{stderr}");
}

#[test]
fn watchers_see_one_mission_live_a_leaving_watcher_does_not_stop_it_and_a_second_start_is_refused()
{
    let Some(dir) = map_dir() else { return };
    let (srv, out) = server(dir, "serve-mission-out");
    let addr = srv.addr();
    // A folder the station did not write, where its first mission would go: left alone.
    std::fs::create_dir_all(out.join("mission-001")).unwrap();
    std::fs::write(out.join("mission-001/notes.txt"), "mine").unwrap();
    let mut a = Watcher::connect(addr);
    let mut b = Watcher::connect(addr);
    assert_eq!(a.next()["phase"], "idle");
    assert_eq!(b.next()["phase"], "idle");
    // 0.44 m east, then back near the start: a few seconds of docking at 5× real time.
    let goals = json!([[150.0, 128.0], [132.0, 140.0]]);
    let start = json!({"goals": goals, "pose": "truth", "duration_s": 60, "speed": 5});
    let (s, st) = post(addr, "/api/mission/start", &start);
    assert_eq!(s, 202, "{st}");
    assert_eq!(st["phase"], "running");
    let (s, e) = post(addr, "/api/mission/start", &start);
    assert_eq!(s, 409, "{e}");
    assert!(
        e["error"].as_str().unwrap().contains("still running"),
        "{e}"
    );
    // B watches a little, then goes away mid-mission.
    let seen_b = b.until("state", Duration::from_secs(60));
    assert!(seen_b.iter().any(|e| e["type"] == "started"));
    drop(b);
    let events = a.until("finished", Duration::from_secs(90));
    let states: Vec<&Value> = events.iter().filter(|e| e["type"] == "state").collect();
    assert!(states.len() > 20, "{} states", states.len());
    assert!(
        states
            .windows(2)
            .all(|w| w[1]["t"].as_f64() > w[0]["t"].as_f64())
    );
    assert_eq!(states[0]["t"], 0.0);
    let first = states[0]["truth"]["centre"].as_array().unwrap().clone();
    let last = states.last().unwrap()["truth"]["centre"]
        .as_array()
        .unwrap()
        .clone();
    let moved = (last[0].as_f64().unwrap() - first[0].as_f64().unwrap())
        .hypot(last[1].as_f64().unwrap() - first[1].as_f64().unwrap());
    assert!(moved > 5.0, "the vehicle moved {moved} px");
    assert_eq!(states[0]["truth"]["footprint"].as_array().unwrap().len(), 4);
    assert!(
        states.iter().all(|s| s["est"]["centre"].is_array()),
        "truth pose: always an estimate"
    );
    let docked: Vec<&Value> = events.iter().filter(|e| e["type"] == "docked").collect();
    assert_eq!(docked.len(), 2, "both goals docked");
    assert!(docked.iter().all(|d| d["record"]["reached"] == true));
    let fin = events.last().unwrap();
    assert_eq!(fin["summary"]["goals_reached"], 2);
    let written = PathBuf::from(fin["out"].as_str().unwrap());
    assert_eq!(
        written,
        out.join("mission-002"),
        "the foreign mission-001 is not replaced"
    );
    assert_eq!(
        std::fs::read_to_string(out.join("mission-001/notes.txt")).unwrap(),
        "mine"
    );
    for f in mosaicnav::report::mission::OUTPUT_FILES {
        assert!(written.join(f).is_file(), "{f} written");
    }
    let summary = json_of(&std::fs::read(written.join("summary.json")).unwrap());
    assert_eq!(summary, fin["summary"]);
    // A watcher joining now gets the whole mission from its start.
    let mut c = Watcher::connect(addr);
    assert_eq!(c.next()["phase"], "finished");
    let replay = c.until("finished", Duration::from_secs(10));
    assert_eq!(
        replay.iter().filter(|e| e["type"] == "state").count(),
        states.len()
    );

    // Pause holds the simulated time; stop ends the mission and it is written.
    let slow = json!({"goals": [[190.0, 120.0]], "pose": "truth", "duration_s": 300, "speed": 1});
    let (s, st) = post(addr, "/api/mission/start", &slow);
    assert_eq!(s, 202, "{st}");
    c.until("state", Duration::from_secs(30));
    let (s, st) = post(addr, "/api/mission/pause", &json!({}));
    assert_eq!((s, st["phase"].as_str()), (200, Some("paused")), "{st}");
    let t_paused = c
        .until("status", Duration::from_secs(10))
        .iter()
        .filter(|e| e["type"] == "state")
        .filter_map(|e| e["t"].as_f64())
        .fold(0.0, f64::max);
    std::thread::sleep(Duration::from_millis(800));
    let (_, _, now) = http(addr, "GET", "/api/mission", None);
    assert_eq!(json_of(&now)["phase"], "paused");
    let (s, _) = post(addr, "/api/mission/resume", &json!({}));
    assert_eq!(s, 200);
    let after = c.until("state", Duration::from_secs(10));
    let t_next = after.last().unwrap()["t"].as_f64().unwrap();
    // One frame (0.1 s) at most between the last state before the pause and the first after:
    // the 0.8 s held did not advance the simulated time.
    assert!(
        t_next - t_paused <= 0.1 + 1e-9,
        "paused at {t_paused} s, went on at {t_next} s"
    );
    let (s, _) = post(addr, "/api/mission/stop", &json!({}));
    assert_eq!(s, 200);
    let end = c.until("finished", Duration::from_secs(60));
    let fin = end.last().unwrap();
    assert_eq!(fin["out"], json!(out.join("mission-003")));
    assert!(
        fin["summary"]["duration_s"].as_f64().unwrap() < 60.0,
        "stopped early: {fin}"
    );
    srv.shut_down();
}

// ---------------------------------------------------------------------------------------
// The page in a real browser.

/// A WebDriver session on a headless Chromium (Debian's `chromium` and `chromium-driver`).
struct Browser {
    driver: std::process::Child,
    base: SocketAddr,
    session: String,
}

impl Browser {
    fn start() -> Option<Self> {
        let (chrome, driver) = ("/usr/bin/chromium", "/usr/bin/chromedriver");
        if !(Path::new(chrome).exists() && Path::new(driver).exists()) {
            return missing(
                "the browser test needs chromium and chromium-driver (apt-get install chromium chromium-driver)",
            );
        }
        let port = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
            l.local_addr().unwrap().port()
        };
        use std::os::unix::process::CommandExt;
        // Its own process group, so that the browser it starts ends with it (see Drop).
        let child = std::process::Command::new(driver)
            .process_group(0)
            .arg(format!("--port={port}"))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("chromedriver runs");
        let base = SocketAddr::from(([127, 0, 0, 1], port));
        let t0 = Instant::now();
        while TcpStream::connect(base).is_err() {
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "chromedriver did not listen"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        let profile = scratch("serve-chromium-profile");
        std::fs::create_dir_all(&profile).unwrap();
        let caps = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {
                "binary": chrome,
                "args": ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                    "--no-first-run", "--disable-background-networking",
                    "--disable-component-update", "--disable-sync",
                    "--disable-dev-shm-usage", "--window-size=1200,800",
                    "--force-device-scale-factor=1",
                    format!("--user-data-dir={}", profile.display())],
            },
        }}});
        let mut b = Self {
            driver: child,
            base,
            session: String::new(),
        };
        let r = b.call("POST", "/session", &caps);
        b.session = r["sessionId"]
            .as_str()
            .unwrap_or_else(|| panic!("no session: {r}"))
            .to_string();
        Some(b)
    }

    fn call(&self, method: &str, path: &str, body: &Value) -> Value {
        let (_, _, b) = http(self.base, method, path, Some(&body.to_string()));
        let v = json_of(&b);
        assert!(v["value"]["error"].is_null(), "{method} {path}: {v}");
        v["value"].clone()
    }

    fn cmd(&self, method: &str, what: &str, body: &Value) -> Value {
        self.call(method, &format!("/session/{}/{what}", self.session), body)
    }

    fn js(&self, script: &str) -> Value {
        self.cmd(
            "POST",
            "execute/sync",
            &json!({"script": script, "args": []}),
        )
    }

    /// Waits until `script` returns true.
    fn wait_for(&self, script: &str, limit: Duration) {
        let t0 = Instant::now();
        while self.js(script) != json!(true) {
            assert!(t0.elapsed() < limit, "not true within {limit:?}: {script}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// A real left click (pointer down and up) at viewport pixel `p`.
    fn click(&self, p: [f64; 2]) {
        let actions = json!({"actions": [{"type": "pointer", "id": "mouse",
        "parameters": {"pointerType": "mouse"},
        "actions": [
            {"type": "pointerMove", "duration": 0, "x": p[0].round() as i64, "y": p[1].round() as i64, "origin": "viewport"},
            {"type": "pointerDown", "button": 0},
            {"type": "pointerUp", "button": 0},
        ]}]});
        self.cmd("POST", "actions", &actions);
        self.cmd("DELETE", "actions", &json!({}));
    }

    fn pointer(&self, actions: Value) {
        let actions = json!({"actions": [{"type": "pointer", "id": "mouse",
            "parameters": {"pointerType": "mouse"}, "actions": actions}]});
        self.cmd("POST", "actions", &actions);
        self.cmd("DELETE", "actions", &json!({}));
    }

    /// A left-button drag from `a` to `b` (viewport pixels), in a few moves.
    fn drag(&self, a: [f64; 2], b: [f64; 2]) {
        let at = |p: [f64; 2]| json!({"type": "pointerMove", "duration": 50, "x": p[0].round() as i64, "y": p[1].round() as i64, "origin": "viewport"});
        let mid = |t: f64| [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t];
        self.pointer(json!([
            at(a),
            {"type": "pointerDown", "button": 0},
            at(mid(0.3)),
            at(mid(0.7)),
            at(b),
            {"type": "pointerUp", "button": 0},
        ]));
    }

    /// A right click at `p`.
    fn right_click(&self, p: [f64; 2]) {
        self.pointer(json!([
            {"type": "pointerMove", "duration": 0, "x": p[0].round() as i64, "y": p[1].round() as i64, "origin": "viewport"},
            {"type": "pointerDown", "button": 2},
            {"type": "pointerUp", "button": 2},
        ]));
    }

    /// A WebDriver element click on the element `css` selects.
    fn click_element(&self, css: &str) {
        let e = self.cmd(
            "POST",
            "element",
            &json!({"using": "css selector", "value": css}),
        );
        let id = e
            .as_object()
            .and_then(|o| o.values().next())
            .and_then(Value::as_str)
            .unwrap_or_else(|| panic!("no element {css}: {e}"))
            .to_string();
        self.cmd("POST", &format!("element/{id}/click"), &json!({}));
    }

    /// The viewport pixel where the page draws mosaic pixel `m`.
    fn screen_of(&self, m: [f64; 2]) -> [f64; 2] {
        let v = self.js(&format!("return station.screenOf([{}, {}]);", m[0], m[1]));
        [v[0].as_f64().unwrap(), v[1].as_f64().unwrap()]
    }

    fn screenshot(&self) -> image::RgbImage {
        let b64 = self.cmd("GET", "screenshot", &json!({}));
        let png = base64_decode(b64.as_str().expect("base64 screenshot"));
        image::load_from_memory(&png).expect("PNG").to_rgb8()
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if !self.session.is_empty() {
            let _ = http(
                self.base,
                "DELETE",
                &format!("/session/{}", self.session),
                None,
            );
        }
        // The driver and the browser it started, by the group id of the driver we spawned.
        if let Ok(pid) = i32::try_from(self.driver.id()) {
            // SAFETY: kill(2) on a process group we created; no memory is involved.
            unsafe {
                libc::kill(-pid, libc::SIGKILL);
            }
        }
        let _ = self.driver.wait();
    }
}

fn base64_decode(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    };
    let bytes: Vec<u8> = s
        .bytes()
        .filter(|&c| c != b'=' && !c.is_ascii_whitespace())
        .collect();
    let mut out = Vec::with_capacity(bytes.len() * 3 / 4);
    for chunk in bytes.chunks(4) {
        let v: Vec<u32> = chunk.iter().map(|&c| u32::from(val(c))).collect();
        let n = v
            .iter()
            .enumerate()
            .fold(0u32, |acc, (i, &x)| acc | (x << (18 - 6 * i)));
        for k in 0..chunk.len() - 1 {
            out.push((n >> (16 - 8 * k)) as u8);
        }
    }
    out
}

/// Pearson correlation of two equally long series.
fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    sab / (saa * sbb).sqrt()
}

#[test]
fn in_a_browser_the_page_shows_the_mosaic_plans_clicked_goals_and_shows_the_mission_live() {
    let Some(dir) = map_dir() else { return };
    let Some(browser) = Browser::start() else {
        return;
    };
    let map = Map::load(dir).unwrap();
    let (srv, _) = server(dir, "serve-browser-out");
    browser.cmd(
        "POST",
        "url",
        &json!({"url": format!("http://{}/", srv.addr())}),
    );
    browser.wait_for(
        "return window.station !== undefined && station.ready();",
        Duration::from_secs(30),
    );
    browser.wait_for(
        "return station.tilesPending() === 0 && station.state.tiles.size > 0;",
        Duration::from_secs(30),
    );
    std::thread::sleep(Duration::from_millis(300));

    // The mosaic is drawn: over points of the valid region (no veil there), the screenshot's
    // green channel follows the mosaic's.
    let shot = browser.screenshot();
    let right = browser.js("return document.getElementById('view').getBoundingClientRect().right;");
    let right = right.as_f64().unwrap();
    let start = start_of(srv.addr());
    let (mut seen, mut want) = (Vec::new(), Vec::new());
    let n = map.mosaic().unwrap().width * map.mosaic().unwrap().height;
    for gy in 0..20 {
        for gx in 0..20 {
            let m = [40.0 + gx as f64 * 9.0, 40.0 + gy as f64 * 9.0];
            // Inside the disc (no veil), away from the start's marker.
            let from_start = (m[0] - start[0]).hypot(m[1] - start[1]);
            if (m[0] - 128.0).hypot(m[1] - 128.0) > 100.0 || from_start < 6.0 {
                continue;
            }
            let q = browser_point(&shot, &browser.screen_of(m), right);
            let Some(px) = q else { continue };
            seen.push(f64::from(px[1]));
            let (x, y) = (m[0] as usize, m[1] as usize);
            want.push(f64::from(
                map.mosaic().unwrap().data[n + y * map.mosaic().unwrap().width + x],
            ));
        }
    }
    assert!(seen.len() > 200, "{} sample points on screen", seen.len());
    let spread = seen.iter().cloned().fold(f64::MIN, f64::max)
        - seen.iter().cloned().fold(f64::MAX, f64::min);
    assert!(
        spread > 30.0,
        "the view is not blank: green spans {spread} levels"
    );
    let r = correlation(&seen, &want);
    // The view shows the mosaic scaled (about 3 screen px per mosaic px, bilinear): its
    // texture at these points must follow the mosaic's, not merely be non-blank.
    assert!(r > 0.8, "screenshot vs mosaic correlation {r}");

    // A click outside the valid region is refused on the page, with the planner's reason.
    browser.click(browser.screen_of([8.0, 8.0]));
    browser.wait_for(
        "return !document.getElementById('refusal').hidden;",
        Duration::from_secs(10),
    );
    let refusal = browser.js("return document.getElementById('refusal').textContent;");
    assert!(
        refusal
            .as_str()
            .unwrap()
            .contains("outside the mosaic's valid region"),
        "{refusal}"
    );
    assert_eq!(browser.js("return station.state.goals.length;"), json!(0));

    // Two goals clicked: the path appears with the planner's length.
    let goals = [[150.0, 128.0], [132.0, 140.0]];
    for (i, g) in goals.iter().enumerate() {
        browser.click(browser.screen_of(*g));
        browser.wait_for(&format!("return station.state.goals.length === {} && station.state.route !== null && station.state.route.legs.length === {};", i + 1, i + 1), Duration::from_secs(10));
    }
    let clicked = browser.js("return station.state.goals;");
    let clicked: Vec<[f64; 2]> = serde_json::from_value(clicked).unwrap();
    // A click lands within a screen pixel of its target: under half a mosaic pixel here,
    // rounded to the nearest mosaic pixel by the page.
    for (c, g) in clicked.iter().zip(goals) {
        assert!(
            (c[0] - g[0]).abs() <= 1.0 && (c[1] - g[1]).abs() <= 1.0,
            "{c:?} vs {g:?}"
        );
    }
    let mpp = map.file.metres_per_pixel.unwrap();
    let start = start_of(srv.addr());
    let want_m = library_leg(&map, start, clicked[0]).0 * mpp
        + library_leg(&map, clicked[0], clicked[1]).0 * mpp;
    let shown =
        browser.js("return Number(document.getElementById('plan-length').dataset.lengthM);");
    // The page shows the API's number, read back by JavaScript: 1e-12 relative (see above).
    assert_close(shown.as_f64().unwrap(), want_m);
    let text = browser.js("return document.getElementById('plan-length').textContent;");
    assert!(
        text.as_str().unwrap().contains(&format!("{want_m:.2} m")),
        "{text}"
    );
    assert_eq!(
        browser.js("return document.getElementById('refusal').hidden;"),
        json!(true)
    );

    // A third goal dragged to a new place is planned there; deleted with a right click, the
    // route is the two goals' again.
    browser.click(browser.screen_of([110.0, 110.0]));
    browser.wait_for(
        "return station.state.goals.length === 3 && station.state.route.legs.length === 3;",
        Duration::from_secs(10),
    );
    browser.drag(
        browser.screen_of([110.0, 110.0]),
        browser.screen_of([100.0, 150.0]),
    );
    browser.wait_for("const g = station.state.goals[2]; return Math.abs(g[0] - 100) <= 1 && Math.abs(g[1] - 150) <= 1 && station.state.route.legs[2].to[1] === g[1];", Duration::from_secs(10));
    let dragged: [f64; 2] =
        serde_json::from_value(browser.js("return station.state.goals[2];")).unwrap();
    let leg3 = browser.js("return station.state.route.legs[2].length_m;");
    assert_close(
        leg3.as_f64().unwrap(),
        library_leg(&map, clicked[1], dragged).0 * mpp,
    );
    browser.right_click(browser.screen_of(dragged));
    browser.wait_for(
        "return station.state.goals.length === 2;",
        Duration::from_secs(10),
    );
    let shown =
        browser.js("return Number(document.getElementById('plan-length').dataset.lengthM);");
    assert_close(shown.as_f64().unwrap(), want_m);

    // A short simulated mission: the live position moves and a goal is reached.
    browser.js("document.getElementById('pose').value = 'truth'; document.getElementById('speed').value = '5'; document.getElementById('duration').value = '60'; return true;");
    browser.click_element("#start");
    browser.wait_for(
        "return station.state.live.states > 5;",
        Duration::from_secs(60),
    );
    browser.wait_for(
        "const l = station.state.live; if (!l.first || !l.last) return false; const a = l.first.truth.centre, b = l.last.truth.centre; return Math.hypot(a[0] - b[0], a[1] - b[1]) > 5;",
        Duration::from_secs(60),
    );
    browser.wait_for(
        "return station.state.live.reached.size >= 1;",
        Duration::from_secs(90),
    );
    let _ = std::fs::create_dir_all(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/test-scratch"),
    );
    browser
        .screenshot()
        .save(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/test-scratch/station.png"))
        .unwrap();
    browser.wait_for(
        "return station.state.phase === 'finished';",
        Duration::from_secs(90),
    );
    srv.shut_down();
}

/// The screenshot's pixel at viewport point `p`, when it lies on the map view (left of
/// `right`, where the side panel begins).
fn browser_point(shot: &image::RgbImage, p: &[f64; 2], right: f64) -> Option<[u8; 3]> {
    let (x, y) = (p[0].floor(), p[1].floor());
    (x >= 0.0 && y >= 0.0 && x < right && y < f64::from(shot.height()))
        .then(|| shot.get_pixel(x as u32, y as u32).0)
}

/// The station's tiles of a tiled map (read from its mosaic.tif's own overviews) are those
/// of the same map in memory (built by halving its PNGs), every layer, level and tile, pixel
/// for pixel: the two pyramids are the same rounded 2 × 2 means of the same bytes.
#[test]
fn a_tiled_maps_station_tiles_are_those_of_its_pngs() {
    use mosaicnav::mosaic::map::{MapFile, MapPixels, write_map};
    use mosaicnav::plan::cost::{CostConfig, build_cost_map};
    use mosaicnav::raster::{GreyImage, PlanarRgb};
    use mosaicnav::serve::tiles::{Layer, Tiler};
    let (w, h) = (700usize, 530usize);
    let root = scratch("serve-tiled-tiles");
    std::fs::create_dir_all(&root).expect("scratch");
    let png_dir = root.join("png");
    let tex = crate::common::texture(w, h, 5);
    let mosaic = PlanarRgb {
        width: w,
        height: h,
        data: (0..3)
            .flat_map(|c| {
                tex.iter()
                    .map(move |&v| (v * (0.6 + 0.2 * c as f32)).min(1.0))
            })
            .collect(),
    };
    // Covered: a disc, so every level has covered, uncovered and mixed pixels.
    let mask = GreyImage::new(
        w,
        h,
        (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64 - 350.0, (i / w) as f64 - 260.0);
                if x.hypot(y) < 240.0 { 1.0 } else { 0.0 }
            })
            .collect(),
    )
    .expect("mask");
    let file = MapFile {
        frame_width: 160,
        frame_height: 120,
        ..MapFile::image_only(w as u32, h as u32)
    };
    write_map(&png_dir, false, &file, &mosaic, &mask).expect("png map");
    let tiled_dir = root.join("tiled");
    crate::common::tiled_copy(&png_dir, &tiled_dir);
    let png = Map::load(&png_dir).expect("png map loads");
    let tiled = Map::load(&tiled_dir).expect("tiled map loads");
    assert!(matches!(tiled.pixels(), MapPixels::Tiled(_)));
    let valid = png.valid_mask().expect("mask");
    let cost = build_cost_map(ImageView::new(w, h, &valid), None, &CostConfig::default())
        .expect("cost map");
    let (a, b) = (Tiler::of_map(&png, &cost), Tiler::of_map(&tiled, &cost));
    assert_eq!(a.levels(), b.levels());
    assert!(
        a.levels() >= 3,
        "{} levels: the test needs overviews",
        a.levels()
    );
    let mut compared = 0;
    for level in 0..a.levels() {
        assert_eq!(a.level_size(level), b.level_size(level), "level {level}");
        let (lw, lh) = a.level_size(level).expect("level");
        for ty in 0..lh.div_ceil(256) {
            for tx in 0..lw.div_ceil(256) {
                for layer in [Layer::Mosaic, Layer::Valid, Layer::Cost] {
                    let pa = image::load_from_memory(&a.tile(layer, level, tx, ty).expect("tile"))
                        .expect("png")
                        .to_rgba8();
                    let pb = image::load_from_memory(&b.tile(layer, level, tx, ty).expect("tile"))
                        .expect("png")
                        .to_rgba8();
                    assert!(
                        pa == pb,
                        "{layer:?} tile {tx},{ty} of level {level} differs"
                    );
                    compared += 1;
                }
            }
        }
    }
    assert!(compared >= 3 * 8, "only {compared} tiles compared");
    assert!(
        b.tile(Layer::Mosaic, b.levels(), 0, 0).is_err(),
        "past the pyramid"
    );
    let _ = std::fs::remove_dir_all(&root);
}

/// The station opens on a tiled copy of its metric map (planning on the TIFF's alpha, tiles
/// from its overviews) and serves the PNG map's tiles.
#[test]
fn the_station_opens_on_a_tiled_map() {
    use mosaicnav::serve::tiles::Layer;
    let Some(dir) = map_dir() else { return };
    let root = scratch("serve-tiled-station");
    std::fs::create_dir_all(&root).expect("scratch");
    let tiled = root.join("map");
    crate::common::tiled_copy(dir, &tiled);
    let open = |map: &Path, out: &str| {
        Station::open(StationConfig {
            map_dir: map.to_path_buf(),
            world: WorldSource::Procedural(WORLD),
            out_dir: root.join(out),
        })
        .expect("station opens")
    };
    let (a, b) = (open(dir, "out-png"), open(&tiled, "out-tiled"));
    assert_eq!(a.tiler().levels(), b.tiler().levels());
    for layer in [Layer::Mosaic, Layer::Valid, Layer::Cost] {
        let pa = image::load_from_memory(&a.tiler().tile(layer, 0, 0, 0).expect("tile"))
            .expect("png")
            .to_rgba8();
        let pb = image::load_from_memory(&b.tiler().tile(layer, 0, 0, 0).expect("tile"))
            .expect("png")
            .to_rgba8();
        assert!(pa == pb, "{layer:?}: the tiled station's tile differs");
    }
    let _ = std::fs::remove_dir_all(&root);
}
