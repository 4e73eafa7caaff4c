//! `mosaicnav serve`: the operator's station, a local HTTP server with one page (the mosaic
//! as a zoomable tiled view, goals clicked on it, the planned path drawn at once, the
//! mission started and watched live) and the JSON API the page uses, so that a vehicle's
//! own interface or a script can drive it too. The vehicle is the simulator's, flown by the
//! same code as `mosaicnav mission` ([`station`]); a live vehicle interface is not built.
//!
//! - [`station`]: the map, the planner, the mission thread and its control.
//! - [`tiles`]: the map's tile pyramid (mosaic, valid region, cost map) cut on the fly.
//! - [`events`]: the stream of mission states to every watcher (Server-Sent Events).
//! - this file: the HTTP layer: routing, bodies, status codes, the embedded page.
//!
//! The API (every body JSON; every error `{"error": "…"}` with a 4xx/5xx status):
//!
//! | request | answer |
//! | --- | --- |
//! | `GET /` | the page (its `/station.js` and `/station.css` are embedded in the binary) |
//! | `GET /api/map` | `{width, height, metres_per_pixel, tile_size, levels: [[w, h], …], start, camera, cost_scale, vehicle}` |
//! | `GET /api/tile?layer=mosaic\|valid\|cost&level=L&x=X&y=Y` | a PNG tile (level 0 = the mosaic's pixels) |
//! | `POST /api/plan` `{"goals": [[x, y], …]}` | 200 `{start, legs: [{goal, from, to, path_cost, length_px, length_m, path, waypoints}], length_m, path_cost}`, or 422 `{error, goal}`: the first refused goal (index) and the planner's reason |
//! | `GET /api/mission` | the status `{type: "status", phase: idle\|running\|paused\|stopping\|finished\|failed, mission, out, error, summary, watchers}` |
//! | `POST /api/mission/start` `{"goals": […], "pose": "vision"\|"truth"\|"drift", "duration_s": 420, "stop_when_done": true, "speed": 1, "latency_s": 1}` | 202 the status; 409 while a mission flies; 422 with the reason for bad goals or numbers |
//! | `POST /api/mission/pause`, `…/resume`, `…/stop` | 200 the status; 409 when there is nothing to pause, resume or stop |
//! | `GET /api/events` | `text/event-stream`: the status, then the current mission's events so far, then live: `started`, `state` (per frame: `t`, `truth` and `est` {centre, heading_deg, up_rad, footprint}, `error_m`, `ok`, `source`, `mosaic_match`, `goal`, `target`, `inside_valid`, `goals_reached`), `leg`, `docked`, `lost`, `found`, `status`, `finished` (with `summary` and `out`) or `failed` |
//!
//! Only these paths exist: nothing is served from the file system, and no parameter names a
//! file (missions are written into `mission-NNN` folders the station picks under its output
//! folder, never replacing anything). Unknown parameters and fields are refused (400), and
//! bodies over 1 MiB (413). The server binds to 127.0.0.1 unless told otherwise; there, a
//! request whose Host is not localhost, 127.0.0.1 or [::1] is refused (421), and a POST
//! must be `Content-Type: application/json` (415), so that another site open in the
//! operator's browser cannot drive the vehicle.

pub mod events;
pub mod station;
pub mod tiles;

use std::io::{Read, Write};
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::thread::JoinHandle;

use serde_json::{Value, json};

pub use station::{
    Leg, Phase, PlanRequest, PoseChoice, Route, StartRequest, Station, StationConfig, StationError,
    Status,
};

/// The address the server binds to unless told otherwise: this machine only.
pub const DEFAULT_BIND: IpAddr = IpAddr::V4(Ipv4Addr::LOCALHOST);

/// The largest request body read, bytes (a plan of thousands of goals fits).
pub const MAX_BODY: usize = 1 << 20;

/// Requests handled at once; more are answered 503 at once (each stream holds one).
pub const MAX_CONNECTIONS: usize = 64;

const INDEX_HTML: &str = include_str!("../../assets/station.html");
const STATION_JS: &str = include_str!("../../assets/station.js");
const STATION_CSS: &str = include_str!("../../assets/station.css");

/// The server could not start.
#[derive(Debug, thiserror::Error)]
#[error("cannot listen on {addr}: {why}")]
pub struct ServeError {
    /// The address asked.
    pub addr: SocketAddr,
    /// Why, in words.
    pub why: String,
}

/// A running server: the station behind an HTTP listener (see the module docs).
pub struct Server {
    http: Arc<tiny_http::Server>,
    addr: SocketAddr,
    station: Arc<Station>,
    accept: Option<JoinHandle<()>>,
}

impl Server {
    /// Listens on `addr` (port 0: any free port) and serves `station` from a thread.
    pub fn start(station: Station, addr: SocketAddr) -> Result<Self, ServeError> {
        let http = tiny_http::Server::http(addr).map_err(|e| ServeError {
            addr,
            why: e.to_string(),
        })?;
        let bound = http.server_addr().to_ip().ok_or_else(|| ServeError {
            addr,
            why: "the listener has no IP address".into(),
        })?;
        let http = Arc::new(http);
        let station = Arc::new(station);
        let accept = {
            let (http, station) = (http.clone(), station.clone());
            std::thread::spawn(move || accept_loop(&http, &station, bound))
        };
        Ok(Self {
            http,
            addr: bound,
            station,
            accept: Some(accept),
        })
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The station it serves.
    pub fn station(&self) -> &Arc<Station> {
        &self.station
    }

    /// Serves until the process ends.
    pub fn wait(mut self) {
        if let Some(a) = self.accept.take() {
            let _ = a.join();
        }
    }

    /// Stops listening, stops a flying mission (its record is written) and ends the streams.
    pub fn shut_down(mut self) {
        self.http.unblock();
        if let Some(a) = self.accept.take() {
            let _ = a.join();
        }
        self.station.shut_down();
    }
}

fn accept_loop(http: &tiny_http::Server, station: &Arc<Station>, addr: SocketAddr) {
    let active = Arc::new(AtomicUsize::new(0));
    for request in http.incoming_requests() {
        if active.load(Ordering::SeqCst) >= MAX_CONNECTIONS {
            let _ = request.respond(json_response(
                503,
                &json!({"error": format!("the station serves {MAX_CONNECTIONS} requests at once; try again")}),
            ));
            continue;
        }
        active.fetch_add(1, Ordering::SeqCst);
        let (station, active) = (station.clone(), active.clone());
        std::thread::spawn(move || {
            handle(request, &station, addr);
            active.fetch_sub(1, Ordering::SeqCst);
        });
    }
}

type Response = tiny_http::Response<std::io::Cursor<Vec<u8>>>;

fn header(name: &str, value: &str) -> tiny_http::Header {
    // Both are ASCII constants of ours, which `from_bytes` always accepts.
    tiny_http::Header::from_bytes(name.as_bytes(), value.as_bytes())
        .unwrap_or_else(|()| unreachable!("ASCII header {name}: {value}"))
}

fn bytes_response(status: u16, content_type: &str, body: Vec<u8>) -> Response {
    tiny_http::Response::from_data(body)
        .with_status_code(status)
        .with_header(header("Content-Type", content_type))
        .with_header(header("Cache-Control", "no-store"))
        .with_header(header("X-Content-Type-Options", "nosniff"))
}

fn json_response(status: u16, body: &Value) -> Response {
    bytes_response(status, "application/json", body.to_string().into_bytes())
}

fn error(status: u16, why: impl std::fmt::Display) -> Response {
    json_response(status, &json!({"error": why.to_string()}))
}

fn station_error(e: &StationError) -> Response {
    match e {
        StationError::Refused { why, goal } => {
            json_response(422, &json!({"error": why, "goal": goal}))
        }
        StationError::Conflict(why) => error(409, why),
        StationError::Unavailable(why) => error(503, why),
        StationError::Open(why) => error(500, why),
    }
}

/// `%XX` and `+` decoded; `None` for a bad escape or text that is not UTF-8.
fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'%' => {
                let hex = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
                out.push(u8::from_str_radix(hex, 16).ok()?);
                i += 3;
            }
            b'+' => {
                out.push(b' ');
                i += 1;
            }
            c => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8(out).ok()
}

/// The query's `name=value` pairs, decoded, each name at most once and among `allowed`.
fn query(q: &str, allowed: &[&str]) -> Result<Vec<(String, String)>, String> {
    let mut out: Vec<(String, String)> = Vec::new();
    for part in q.split('&').filter(|p| !p.is_empty()) {
        let (k, v) = part.split_once('=').unwrap_or((part, ""));
        let (k, v) = (
            percent_decode(k).ok_or("a query parameter has a bad %-escape")?,
            percent_decode(v).ok_or("a query parameter has a bad %-escape")?,
        );
        if !allowed.contains(&k.as_str()) {
            return Err(format!(
                "unknown parameter '{k}' (this endpoint takes {})",
                allowed.join(", ")
            ));
        }
        if out.iter().any(|(n, _)| *n == k) {
            return Err(format!("parameter '{k}' given twice"));
        }
        out.push((k, v));
    }
    Ok(out)
}

fn tile(q: &str, station: &Station) -> Response {
    let params = match query(q, &["layer", "level", "x", "y"]) {
        Ok(p) => p,
        Err(e) => return error(400, e),
    };
    let get = |name: &str| {
        params
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    };
    let Some(layer) = get("layer").map_or(Some(tiles::Layer::Mosaic), tiles::Layer::parse) else {
        return error(400, "layer must be mosaic, valid or cost");
    };
    let mut n = [0usize; 3];
    for (slot, name) in n.iter_mut().zip(["level", "x", "y"]) {
        match get(name).map(str::parse::<usize>) {
            Some(Ok(v)) => *slot = v,
            Some(Err(_)) => return error(400, format!("{name} must be a whole number ≥ 0")),
            None => return error(400, format!("{name} is required")),
        }
    }
    match station.tiler().tile(layer, n[0], n[1], n[2]) {
        Ok(png) => bytes_response(200, "image/png", png),
        Err(e @ tiles::TileError::OutOfRange { .. }) => error(404, e),
        Err(e) => error(500, e),
    }
}

/// The request's body as `T`, or the 4xx answer.
fn body<T: serde::de::DeserializeOwned>(request: &mut tiny_http::Request) -> Result<T, Response> {
    let mut buf = Vec::new();
    request
        .as_reader()
        .take(MAX_BODY as u64 + 1)
        .read_to_end(&mut buf)
        .map_err(|e| error(400, format!("reading the body: {e}")))?;
    if buf.len() > MAX_BODY {
        return Err(error(413, format!("the body is over {MAX_BODY} bytes")));
    }
    serde_json::from_slice(&buf).map_err(|e| error(400, format!("bad JSON: {e}")))
}

fn status_json(s: &Status) -> Value {
    serde_json::to_value(s).unwrap_or_else(|e| json!({"error": e.to_string()}))
}

/// Whether the request's Host names this machine, as a page loaded from the server itself
/// does. On a loopback listener anything else is refused: a web page elsewhere that makes
/// its own name resolve to 127.0.0.1 (DNS rebinding) must not drive the vehicle.
fn host_allowed(request: &tiny_http::Request, addr: SocketAddr) -> bool {
    if !addr.ip().is_loopback() {
        return true;
    }
    let Some(host) = request
        .headers()
        .iter()
        .find(|h| h.field.equiv("Host"))
        .map(|h| h.value.as_str().to_ascii_lowercase())
    else {
        return false;
    };
    let port = format!(":{}", addr.port());
    let name = host.strip_suffix(&port).unwrap_or(&host);
    matches!(name, "localhost" | "127.0.0.1" | "[::1]")
}

/// Whether a POST says its body is JSON. A page of another site can send a form or a
/// `text/plain` POST here without asking, but not an `application/json` one (the browser
/// asks first, and nothing here answers that question): this keeps other sites from
/// starting or stopping a mission in the operator's browser.
fn json_body(request: &tiny_http::Request) -> bool {
    request
        .headers()
        .iter()
        .find(|h| h.field.equiv("Content-Type"))
        .is_some_and(|h| {
            let v = h.value.as_str().to_ascii_lowercase();
            v == "application/json" || v.starts_with("application/json;")
        })
}

/// Answers one request (see the module docs for the routes).
fn handle(mut request: tiny_http::Request, station: &Station, addr: SocketAddr) {
    let url = request.url().to_string();
    let (path, q) = url.split_once('?').unwrap_or((url.as_str(), ""));
    let method = request.method().clone();
    let response = if !host_allowed(&request, addr) {
        Some(error(
            421,
            format!(
                "this station answers only to localhost, 127.0.0.1 or [::1] (port {})",
                addr.port()
            ),
        ))
    } else if method == tiny_http::Method::Post && !json_body(&request) {
        Some(error(
            415,
            "a POST body must be JSON, sent as Content-Type: application/json",
        ))
    } else if !q.is_empty() && path != "/api/tile" {
        // Only the tile endpoint takes parameters; anything else given one is told so.
        Some(error(400, format!("{path} takes no parameters")))
    } else {
        route(&mut request, &method, path, q, station)
    };
    let Some(response) = response else {
        return events_stream(request, station);
    };
    // A client that went away before its answer costs nothing more.
    let _ = request.respond(response);
}

/// The answer to a request with a valid query, or `None` for the event stream (answered on
/// the raw connection).
fn route(
    request: &mut tiny_http::Request,
    method: &tiny_http::Method,
    path: &str,
    q: &str,
    station: &Station,
) -> Option<Response> {
    use tiny_http::Method::{Get, Head, Post};
    Some(match (method, path) {
        (Get | Head, "/" | "/index.html") => {
            bytes_response(200, "text/html; charset=utf-8", INDEX_HTML.into())
        }
        (Get | Head, "/station.js") => {
            bytes_response(200, "text/javascript; charset=utf-8", STATION_JS.into())
        }
        (Get | Head, "/station.css") => {
            bytes_response(200, "text/css; charset=utf-8", STATION_CSS.into())
        }
        (Get, "/api/map") => json_response(200, &station.map_info()),
        (Get, "/api/tile") => tile(q, station),
        (Post, "/api/plan") => match body::<PlanRequest>(request) {
            Ok(r) => match station.plan(&r.goals) {
                Ok(route) => json_response(200, &serde_json::to_value(route).unwrap_or_default()),
                Err(e) => station_error(&e),
            },
            Err(resp) => resp,
        },
        (Get, "/api/mission") => json_response(200, &status_json(&station.status())),
        (Post, "/api/mission/start") => match body::<StartRequest>(request) {
            Ok(r) => match station.start(&r) {
                Ok(s) => json_response(202, &status_json(&s)),
                Err(e) => station_error(&e),
            },
            Err(resp) => resp,
        },
        (Post, "/api/mission/pause") => reply(station.pause(true)),
        (Post, "/api/mission/resume") => reply(station.pause(false)),
        (Post, "/api/mission/stop") => reply(station.stop()),
        (Get, "/api/events") => return None,
        (
            _,
            "/"
            | "/index.html"
            | "/station.js"
            | "/station.css"
            | "/api/map"
            | "/api/tile"
            | "/api/plan"
            | "/api/mission"
            | "/api/mission/start"
            | "/api/mission/pause"
            | "/api/mission/resume"
            | "/api/mission/stop"
            | "/api/events",
        ) => error(405, format!("{method} is not allowed on {path}")),
        _ => error(404, format!("no such page or endpoint: {path}")),
    })
}

fn reply(r: Result<Status, StationError>) -> Response {
    match r {
        Ok(s) => json_response(200, &status_json(&s)),
        Err(e) => station_error(&e),
    }
}

/// The SSE stream: written on the raw connection (closed at its end), so that each event
/// leaves at once rather than when a chunk buffer fills.
fn events_stream(request: tiny_http::Request, station: &Station) {
    let first = serde_json::to_string(&station.status()).unwrap_or_default();
    let events = station.hub().subscribe();
    let mut out = request.into_writer();
    let head = "HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nCache-Control: no-store\r\n\
                Connection: close\r\nX-Content-Type-Options: nosniff\r\n\r\n";
    if out.write_all(head.as_bytes()).is_err() {
        return;
    }
    events::stream(&mut out, &first, events);
}
