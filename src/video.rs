//! Video files as frame sequences, decoded by FFmpeg's `ffprobe` and `ffmpeg` executables run
//! as subprocesses (no linked library: the Debian `ffmpeg` package is all a machine needs,
//! and every codec it reads, H.264 and HEVC among them, works the same).
//!
//! [`probe`] reads the container's description (the first video stream's codec, size, rate
//! and listed frame count); [`VideoReader`] streams its frames as raw RGB (`rgb24`) through a
//! pipe, one frame in memory at a time, each with its presentation timestamp. The timestamps
//! come from ffmpeg's `showinfo` filter on stderr, frame by frame in output order, so a
//! variable-rate video keeps its real times; `-ss` with `-copyts` starts at `--start` without
//! shifting them. Frames are taken as stored (`-noautorotate`), so their size is the stream's.
//!
//! A truncated or corrupt video decodes as far as it can: the frames that decoded are
//! delivered, and [`DecodeReport`] says what was wrong (ffmpeg's error lines, and fewer
//! frames than the container lists). A file with no frame to give (empty, no video stream, a
//! container cut before its index) is an error naming why.

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::mpsc;

use serde::Serialize;

use crate::raster::{ImageLimits, PlanarRgb, RasterError};

/// File extensions taken as videos (everything else is an image file).
pub const VIDEO_EXTENSIONS: &[&str] = &[
    "mp4", "m4v", "mov", "mkv", "webm", "avi", "mts", "m2ts", "ts", "mpg", "mpeg", "wmv", "flv",
    "3gp", "h264", "264", "hevc", "h265", "265",
];

/// Whether `path` names a video by its extension ([`VIDEO_EXTENSIONS`], any case).
pub fn is_video(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| VIDEO_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

/// Most error lines of ffmpeg's kept for the report (a badly damaged file prints thousands).
const MAX_PROBLEM_LINES: usize = 8;

/// Errors of reading a video.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    /// `ffmpeg` or `ffprobe` could not be started.
    #[error(
        "cannot run `{tool}`: videos are decoded by FFmpeg's {tool}, which must be installed \
         and on PATH (Debian/Ubuntu: apt-get install ffmpeg)"
    )]
    ToolMissing {
        /// "ffmpeg" or "ffprobe".
        tool: &'static str,
        /// Why it could not be started.
        #[source]
        source: std::io::Error,
    },
    /// The file could not be read (missing, a folder, a FIFO or device).
    #[error("cannot read video {path}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The file holds no bytes.
    #[error("cannot read video {path}: the file is empty")]
    EmptyFile {
        /// The file.
        path: PathBuf,
    },
    /// ffprobe cannot read the file (not a video, a container cut short before its index).
    #[error("cannot read video {path}: {why}")]
    Unreadable {
        /// The file.
        path: PathBuf,
        /// ffprobe's message.
        why: String,
    },
    /// The file has no video stream.
    #[error("{path} holds no video stream ({what})")]
    NoVideoStream {
        /// The file.
        path: PathBuf,
        /// The streams it has, in words.
        what: String,
    },
    /// The video's frames are larger than a frame may be, or empty.
    #[error(transparent)]
    Size(#[from] RasterError),
    /// `--start` / `--end` are not a time range.
    #[error("bad time range: {0}")]
    BadRange(String),
    /// Nothing decoded in the range asked for.
    #[error("video {path}: no frame decoded: {why}")]
    NoFrames {
        /// The file.
        path: PathBuf,
        /// Why, in words (ffmpeg's errors, or the range against the duration).
        why: String,
    },
    /// ffmpeg could not encode frames into a video.
    #[error("cannot encode {path}: {why}")]
    Encode {
        /// The video being written.
        path: PathBuf,
        /// ffmpeg's message.
        why: String,
    },
    /// Reading ffmpeg's output failed.
    #[error("video {path}: reading the decoded frames from ffmpeg failed")]
    Pipe {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

/// Encodes the numbered image files `pattern` names (ffmpeg's `%05d` form, from 0) into the
/// H.264 video `out` at `fps`, as a survey camera records: 4:2:0 chroma at CRF 10 (high
/// quality, not lossless: decoding adds a grey level or two of codec noise). `out` must be a
/// path the caller may write (ffmpeg is told never to overwrite: a file there is an error).
pub fn encode_frames(pattern: &Path, fps: f64, out: &Path) -> Result<(), VideoError> {
    if !(fps.is_finite() && fps > 0.0) {
        return Err(VideoError::Encode {
            path: out.to_path_buf(),
            why: format!("frame rate {fps} must be > 0"),
        });
    }
    let result = Command::new("ffmpeg")
        .args([
            "-hide_banner",
            "-loglevel",
            "error",
            "-nostdin",
            "-n",
            "-framerate",
        ])
        .arg(format!("{fps}"))
        .arg("-i")
        .arg(pattern)
        .args(["-c:v", "libx264", "-crf", "10", "-pix_fmt", "yuv420p"])
        .arg(out)
        .stdin(Stdio::null())
        .output()
        .map_err(|source| VideoError::ToolMissing {
            tool: "ffmpeg",
            source,
        })?;
    if !result.status.success() {
        let why = String::from_utf8_lossy(&result.stderr);
        return Err(VideoError::Encode {
            path: out.to_path_buf(),
            why: why
                .lines()
                .take(MAX_PROBLEM_LINES)
                .collect::<Vec<_>>()
                .join("; "),
        });
    }
    Ok(())
}

/// The part of a video to read, seconds of its own timeline (presentation times).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct TimeRange {
    /// First time read (`None`: from the beginning).
    pub start_s: Option<f64>,
    /// Last time read (`None`: to the end).
    pub end_s: Option<f64>,
}

impl TimeRange {
    /// Refuses a negative or non-finite start, a non-finite end, and an end before the start.
    pub fn validate(&self) -> Result<(), VideoError> {
        if let Some(s) = self.start_s
            && !(s.is_finite() && s >= 0.0)
        {
            return Err(VideoError::BadRange(format!(
                "--start {s} s must be finite and ≥ 0"
            )));
        }
        if let Some(e) = self.end_s
            && !e.is_finite()
        {
            return Err(VideoError::BadRange(format!("--end {e} s must be finite")));
        }
        if let (Some(s), Some(e)) = (self.start_s, self.end_s)
            && e <= s
        {
            return Err(VideoError::BadRange(format!(
                "--end {e} s must be after --start {s} s"
            )));
        }
        Ok(())
    }

    /// Whether time `t` (seconds) is inside. A microsecond of slack: ffmpeg prints times
    /// rounded to microseconds.
    fn contains(&self, t: f64) -> bool {
        self.start_s.is_none_or(|s| t >= s - 1e-6) && self.end_s.is_none_or(|e| t <= e + 1e-6)
    }

    fn past_end(&self, t: f64) -> bool {
        self.end_s.is_some_and(|e| t > e + 1e-6)
    }
}

/// What ffprobe says of a video's first video stream.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct VideoInfo {
    /// The file.
    pub path: PathBuf,
    /// Codec name ("h264", "hevc", …).
    pub codec: String,
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Average frame rate, Hz, where the container says.
    pub frame_rate: Option<f64>,
    /// Duration, seconds, where the container says.
    pub duration_s: Option<f64>,
    /// Frames the container lists, where it does.
    pub listed_frames: Option<u64>,
}

fn tool_missing(tool: &'static str) -> impl FnOnce(std::io::Error) -> VideoError {
    move |source| VideoError::ToolMissing { tool, source }
}

/// "30000/1001" → 29.97; `None` for "0/0" or anything else.
fn rational(v: Option<&serde_json::Value>) -> Option<f64> {
    let s = v?.as_str()?;
    let (n, d) = s.split_once('/')?;
    let (n, d): (f64, f64) = (n.trim().parse().ok()?, d.trim().parse().ok()?);
    let r = n / d;
    (r.is_finite() && r > 0.0).then_some(r)
}

fn number<T: std::str::FromStr>(v: Option<&serde_json::Value>) -> Option<T> {
    match v? {
        serde_json::Value::String(s) => s.trim().parse().ok(),
        serde_json::Value::Number(n) => n.to_string().parse().ok(),
        _ => None,
    }
}

/// Checks `path` is a non-empty regular file (a FIFO or device would hang ffprobe).
fn check_file(path: &Path) -> Result<(), VideoError> {
    let len =
        crate::input::check_regular_file(path, u64::MAX).map_err(|source| VideoError::Read {
            path: path.to_path_buf(),
            source,
        })?;
    if len == 0 {
        return Err(VideoError::EmptyFile {
            path: path.to_path_buf(),
        });
    }
    Ok(())
}

/// The first video stream of `path`, from ffprobe, its frame size checked against
/// [`ImageLimits::FRAME`].
pub fn probe(path: &Path) -> Result<VideoInfo, VideoError> {
    check_file(path)?;
    let out = Command::new("ffprobe")
        .args(["-v", "error", "-show_entries"])
        .arg(
            "stream=index,codec_type,codec_name,width,height,avg_frame_rate,r_frame_rate,\
             nb_frames:format=duration",
        )
        .args(["-of", "json"])
        .arg(path)
        .stdin(Stdio::null())
        .output()
        .map_err(tool_missing("ffprobe"))?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    let unreadable = |why: String| VideoError::Unreadable {
        path: path.to_path_buf(),
        why,
    };
    if !out.status.success() {
        let why = stderr.lines().last().unwrap_or("ffprobe failed").trim();
        return Err(unreadable(format!(
            "it is not a video ffprobe reads, or it is truncated or corrupt (ffprobe: {why})"
        )));
    }
    let json: serde_json::Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| unreadable(format!("ffprobe's description does not parse: {e}")))?;
    let streams = json["streams"].as_array().cloned().unwrap_or_default();
    let Some(v) = streams.iter().find(|s| s["codec_type"] == "video") else {
        let kinds: Vec<&str> = streams
            .iter()
            .filter_map(|s| s["codec_type"].as_str())
            .collect();
        let what = if kinds.is_empty() {
            "no streams at all".to_string()
        } else {
            format!("only {}", kinds.join(", "))
        };
        return Err(VideoError::NoVideoStream {
            path: path.to_path_buf(),
            what,
        });
    };
    let width: u32 = number(v.get("width")).unwrap_or(0);
    let height: u32 = number(v.get("height")).unwrap_or(0);
    if width == 0 || height == 0 {
        return Err(RasterError::Empty {
            path: path.to_path_buf(),
            width,
            height,
        }
        .into());
    }
    ImageLimits::FRAME.check(path, width, height)?;
    Ok(VideoInfo {
        path: path.to_path_buf(),
        codec: v["codec_name"].as_str().unwrap_or("unknown").to_string(),
        width,
        height,
        frame_rate: rational(v.get("avg_frame_rate")).or(rational(v.get("r_frame_rate"))),
        duration_s: number(json["format"].get("duration")),
        listed_frames: number(v.get("nb_frames")).filter(|&n: &u64| n > 0),
    })
}

/// One decoded frame.
#[derive(Clone, Debug)]
pub struct VideoFrame {
    /// Its place among the frames delivered from the range (0-based).
    pub number: usize,
    /// Presentation time, seconds of the video's timeline.
    pub t: f64,
    /// The pixels, planar RGB in [0, 1] (8-bit code values / 255, as an 8-bit PNG reads).
    pub rgb: PlanarRgb,
}

/// How a decode ended.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct DecodeReport {
    /// Frames delivered (inside the range).
    pub frames: usize,
    /// Frames the container lists (the whole video), where it does.
    pub listed_frames: Option<u64>,
    /// The reading stopped at the range's end, before the end of the file.
    pub stopped_at_end_of_range: bool,
    /// What went wrong, when something did: the video is truncated or corrupt, and only the
    /// frames that decoded were delivered.
    pub damaged: Option<String>,
}

/// What the stderr reader hands over: each frame's time (`None`: ffmpeg had none).
type Times = mpsc::Receiver<Option<f64>>;

/// Streams the frames of a video from an `ffmpeg` subprocess: one frame's bytes in memory at
/// a time.
pub struct VideoReader {
    info: VideoInfo,
    range: TimeRange,
    child: Option<Child>,
    stdout: Option<ChildStdout>,
    times: Option<Times>,
    errors: Option<std::thread::JoinHandle<Vec<String>>>,
    buf: Vec<u8>,
    delivered: usize,
    decoded: usize,
    stopped: bool,
    cut_short: bool,
}

/// The time in a `showinfo` line ("… n: 3 pts: 3072 pts_time:0.3 …"): `Some(None)` when it
/// is a frame line without a time (NOPTS), `None` when it is not a frame line.
fn showinfo_time(line: &str) -> Option<Option<f64>> {
    if !line.contains("Parsed_showinfo") {
        return None;
    }
    let rest = &line[line.find("pts_time:")? + "pts_time:".len()..];
    let value = rest.split_whitespace().next().unwrap_or("");
    Some(value.parse::<f64>().ok().filter(|t| t.is_finite()))
}

impl VideoReader {
    /// Probes `path` and starts decoding the frames in `range`.
    pub fn open(path: &Path, range: TimeRange) -> Result<Self, VideoError> {
        range.validate()?;
        let info = probe(path)?;
        let mut cmd = Command::new("ffmpeg");
        cmd.args([
            "-hide_banner",
            "-nostdin",
            "-nostats",
            "-loglevel",
            "level+info",
        ]);
        if let Some(s) = range.start_s {
            // Input seeking is exact when transcoding (frames before `s` are decoded and
            // dropped); -copyts keeps the file's own times instead of restarting at 0.
            cmd.args(["-ss", &format!("{s}"), "-copyts"]);
        }
        cmd.arg("-noautorotate")
            .arg("-i")
            .arg(path)
            .args(["-map", "0:v:0", "-an", "-sn", "-dn"])
            // Every decoded frame once, none duplicated or dropped to make a constant rate.
            .args(["-fps_mode", "passthrough", "-vf", "showinfo"])
            .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "pipe:1"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        log::debug!("decoding {}: {cmd:?}", path.display());
        let mut child = cmd.spawn().map_err(tool_missing("ffmpeg"))?;
        let stdout = child.stdout.take();
        let stderr = child.stderr.take();
        let (tx, rx) = mpsc::channel();
        // ffmpeg's stderr is drained all along (a full pipe would stall the decode): frame
        // times go to the reader, error lines are kept for the report.
        let errors = stderr.map(|stderr| {
            std::thread::spawn(move || {
                let mut kept = Vec::new();
                let mut total = 0usize;
                let mut reader = BufReader::new(stderr);
                let mut line = Vec::new();
                while reader.read_until(b'\n', &mut line).is_ok_and(|n| n > 0) {
                    let text = String::from_utf8_lossy(&line);
                    if let Some(t) = showinfo_time(&text) {
                        let _ = tx.send(t);
                    } else if text.contains("[error]") || text.contains("[fatal]") {
                        total += 1;
                        if kept.len() < MAX_PROBLEM_LINES {
                            // "[h264 @ 0x55…] [error] msg" → "msg".
                            let msg = text.rsplit("] ").next().unwrap_or(&text).trim();
                            kept.push(msg.to_string());
                        }
                    }
                    line.clear();
                }
                if total > kept.len() {
                    kept.push(format!("… {} more error lines", total - kept.len()));
                }
                kept
            })
        });
        let frame_bytes = 3 * info.width as usize * info.height as usize;
        Ok(Self {
            info,
            range,
            child: Some(child),
            stdout,
            times: Some(rx),
            errors,
            buf: vec![0; frame_bytes],
            delivered: 0,
            decoded: 0,
            stopped: false,
            cut_short: false,
        })
    }

    /// The video's description.
    pub fn info(&self) -> &VideoInfo {
        &self.info
    }

    /// Reads one frame's bytes; `false` at the end of the stream (a frame cut short there is
    /// counted as damage).
    fn read_frame_bytes(&mut self) -> Result<bool, VideoError> {
        let Some(stdout) = self.stdout.as_mut() else {
            return Ok(false);
        };
        let mut filled = 0;
        while filled < self.buf.len() {
            match stdout.read(&mut self.buf[filled..]) {
                Ok(0) => break,
                Ok(n) => filled += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(source) => {
                    return Err(VideoError::Pipe {
                        path: self.info.path.clone(),
                        source,
                    });
                }
            }
        }
        if filled == self.buf.len() {
            return Ok(true);
        }
        self.cut_short = filled > 0;
        self.stdout = None;
        Ok(false)
    }

    /// The next frame of the range, `None` at its end (or the file's).
    pub fn next_frame(&mut self) -> Result<Option<VideoFrame>, VideoError> {
        while !self.stopped && self.read_frame_bytes()? {
            let k = self.decoded;
            self.decoded += 1;
            // The frame's line was written before its bytes; a missing time (NOPTS, or the
            // filter's line lost) falls back to the frame's place at the nominal rate.
            let t = self
                .times
                .as_ref()
                .and_then(|rx| rx.recv().ok().flatten())
                .unwrap_or_else(|| {
                    self.range.start_s.unwrap_or(0.0)
                        + k as f64 / self.info.frame_rate.unwrap_or(1.0)
                });
            if self.range.past_end(t) {
                self.stopped = true;
                break;
            }
            if !self.range.contains(t) {
                continue;
            }
            let n = self.buf.len() / 3;
            let mut data = vec![0.0f32; 3 * n];
            for (i, p) in self.buf.chunks_exact(3).enumerate() {
                // The image crate's 8-bit → f32 (v / 255), so a frame reads as its PNG would.
                data[i] = f32::from(p[0]) / 255.0;
                data[n + i] = f32::from(p[1]) / 255.0;
                data[2 * n + i] = f32::from(p[2]) / 255.0;
            }
            let number = self.delivered;
            self.delivered += 1;
            return Ok(Some(VideoFrame {
                number,
                t,
                rgb: PlanarRgb {
                    width: self.info.width as usize,
                    height: self.info.height as usize,
                    data,
                },
            }));
        }
        Ok(None)
    }

    /// Ends the decode (stopping ffmpeg if the range ended first) and says how it went; an
    /// error when no frame at all was delivered.
    pub fn finish(mut self) -> Result<DecodeReport, VideoError> {
        let stopped = self.stopped || self.stdout.is_some();
        let status = self.child.take().and_then(|mut c| {
            if stopped {
                let _ = c.kill();
            }
            c.wait().ok()
        });
        self.stdout = None;
        self.times = None;
        let errors = self
            .errors
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        let mut damage = Vec::new();
        if !stopped {
            if let Some(listed) = self.info.listed_frames
                && self.range == TimeRange::default()
                && (self.decoded as u64) < listed
            {
                damage.push(format!(
                    "decoded {} of the {listed} frames the container lists",
                    self.decoded
                ));
            }
            if self.cut_short {
                damage.push("the last frame was cut short".into());
            }
            if status.is_some_and(|s| !s.success()) && errors.is_empty() {
                damage.push("ffmpeg exited with an error".into());
            }
            if !errors.is_empty() {
                damage.push(format!("ffmpeg: {}", errors.join("; ")));
            }
        }
        let damaged = (!damage.is_empty())
            .then(|| format!("the video is truncated or corrupt: {}", damage.join("; ")));
        if self.delivered == 0 {
            let why = match (&damaged, self.range.start_s, self.range.end_s) {
                (Some(d), _, _) => d.clone(),
                (None, s, e) if s.is_some() || e.is_some() => format!(
                    "none between {} and {} (the video is {})",
                    s.map_or("the start".into(), |s| format!("{s} s")),
                    e.map_or("the end".into(), |e| format!("{e} s")),
                    self.info
                        .duration_s
                        .map_or("of unknown length".into(), |d| format!("{d:.3} s long"))
                ),
                _ => "the video stream holds no decodable frame".into(),
            };
            return Err(VideoError::NoFrames {
                path: self.info.path.clone(),
                why,
            });
        }
        Ok(DecodeReport {
            frames: self.delivered,
            listed_frames: self.info.listed_frames,
            stopped_at_end_of_range: stopped,
            damaged,
        })
    }
}

impl Drop for VideoReader {
    /// A reader dropped mid-stream stops its ffmpeg (no orphan decoding on).
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn showinfo_lines_give_the_frame_times_and_nothing_else() {
        let line = "[Parsed_showinfo_0 @ 0x5614] [info] n:   2 pts:  12288 pts_time:1.2     \
                    pos:     3851 fmt:yuv420p";
        assert_eq!(showinfo_time(line), Some(Some(1.2)));
        let nopts = "[Parsed_showinfo_0 @ 0x1] [info] n: 0 pts: NOPTS pts_time:NOPTS pos: 1";
        assert_eq!(showinfo_time(nopts), Some(None));
        // The filter's set-up line names no frame time.
        assert_eq!(
            showinfo_time("[Parsed_showinfo_0 @ 0x1] [info] config in time_base: 1/10240"),
            None
        );
        assert_eq!(showinfo_time("[h264 @ 0x1] [error] pts_time:3"), None);
    }

    #[test]
    fn ranges_are_checked_and_contain_their_ends() {
        let r = TimeRange {
            start_s: Some(1.0),
            end_s: Some(2.0),
        };
        r.validate().unwrap();
        assert!(r.contains(1.0) && r.contains(2.0) && !r.contains(2.1) && !r.contains(0.9));
        for bad in [
            (Some(-1.0), None),
            (Some(f64::NAN), None),
            (None, Some(f64::INFINITY)),
            (Some(2.0), Some(2.0)),
        ] {
            let r = TimeRange {
                start_s: bad.0,
                end_s: bad.1,
            };
            assert!(
                matches!(r.validate(), Err(VideoError::BadRange(_))),
                "{bad:?}"
            );
        }
        assert_eq!(rational(Some(&"30000/1001".into())), Some(30000.0 / 1001.0));
        assert_eq!(rational(Some(&"0/0".into())), None);
        assert!(is_video(Path::new("DIVE.MP4")) && !is_video(Path::new("frame.png")));
    }
}
