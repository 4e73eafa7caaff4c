//! Calibration files the way people have them, read into [`Intrinsics`]:
//! - our JSON (`{"width", "height", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"}`);
//! - ROS `sensor_msgs/CameraInfo` YAML as `camera_calibration` and `camera_info_manager`
//!   write it (`image_width`, `image_height`, `camera_matrix`, `distortion_model: plumb_bob`,
//!   `distortion_coefficients` k1 k2 p1 p2 k3, and the stereo fields, which must be those of
//!   a single camera);
//! - OpenCV's `cv::FileStorage` YAML (`%YAML:1.0`, `!!opencv-matrix`) and XML
//!   (`<opencv_storage>`, `type_id="opencv-matrix"`), as OpenCV's calibration sample writes
//!   them: `camera_matrix` and `distortion_coefficients` as matrices, `image_width` and
//!   `image_height`, and the sample's bookkeeping fields.
//!
//! The format is told by the content, not the file name. A field the format does not have is
//! an error (a misspelt `distortion_coeffs` would otherwise calibrate nothing), and so is a
//! distortion this camera model does not have (a rational or fisheye model): nothing is
//! dropped silently. The YAML and XML read are the subsets these writers produce (mappings by
//! indentation, flow sequences, plain and quoted scalars; elements with text), parsed here
//! rather than by a general parser: a dependency for two fixed layouts is not worth its build.

use std::collections::BTreeMap;
use std::path::Path;

use super::camera::{CameraError, Intrinsics};

/// A calibration file's format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CalibrationFormat {
    /// Our JSON.
    Json,
    /// ROS `camera_info` YAML.
    RosYaml,
    /// OpenCV `cv::FileStorage` YAML.
    OpenCvYaml,
    /// OpenCV `cv::FileStorage` XML.
    OpenCvXml,
}

impl CalibrationFormat {
    /// The format of `text`, from its first non-blank characters and tags.
    pub fn detect(text: &str) -> Self {
        let t = text.trim_start_matches('\u{feff}').trim_start();
        if t.starts_with('{') {
            CalibrationFormat::Json
        } else if t.starts_with('<') {
            CalibrationFormat::OpenCvXml
        } else if t.starts_with("%YAML:") || text.contains("opencv-matrix") {
            CalibrationFormat::OpenCvYaml
        } else {
            CalibrationFormat::RosYaml
        }
    }

    /// The format's name, for messages.
    pub fn name(&self) -> &'static str {
        match self {
            CalibrationFormat::Json => "JSON",
            CalibrationFormat::RosYaml => "ROS camera_info YAML",
            CalibrationFormat::OpenCvYaml => "OpenCV FileStorage YAML",
            CalibrationFormat::OpenCvXml => "OpenCV FileStorage XML",
        }
    }
}

/// A parsed value: a scalar, a sequence of scalars, or a mapping.
#[derive(Clone, Debug, PartialEq)]
enum Node {
    Scalar(String),
    Seq(Vec<String>),
    Map(BTreeMap<String, Node>),
}

/// The fields of ROS `camera_info` YAML.
const ROS_FIELDS: &[&str] = &[
    "image_width",
    "image_height",
    "camera_name",
    "camera_matrix",
    "distortion_model",
    "distortion_coefficients",
    "rectification_matrix",
    "projection_matrix",
];

/// The fields OpenCV's calibration sample (`samples/cpp/calibration.cpp`) and
/// `tutorial_camera_calibration` write.
const OPENCV_FIELDS: &[&str] = &[
    "calibration_time",
    "calibration_Time",
    "nframes",
    "nr_of_frames",
    "image_width",
    "image_height",
    "board_width",
    "board_height",
    "board_Width",
    "board_Height",
    "square_size",
    "square_Size",
    "aspectRatio",
    "fix_aspect_ratio",
    "flags",
    "flagValue",
    "fisheye_model",
    "camera_matrix",
    "distortion_coefficients",
    "avg_reprojection_error",
    "per_view_reprojection_errors",
    "extrinsic_parameters",
    "image_points",
    "grid_points",
];

/// Reads a calibration file in any of the formats (see the module).
pub fn load(path: &Path) -> Result<Intrinsics, CameraError> {
    // A calibration is a few hundred bytes (OpenCV's with image points, some hundred kB).
    let text =
        crate::input::read_text(path, 16 << 20).map_err(|source| CameraError::CalibrationRead {
            path: path.to_path_buf(),
            source,
        })?;
    let format = CalibrationFormat::detect(&text);
    let err = |why: String| CameraError::Calibration {
        path: path.to_path_buf(),
        why: format!("{} ({}): {why}", format.name(), path.display()),
    };
    let intr = match format {
        CalibrationFormat::Json => serde_json::from_str::<Intrinsics>(&text).map_err(|source| {
            CameraError::CalibrationJson {
                path: path.to_path_buf(),
                source,
            }
        })?,
        CalibrationFormat::RosYaml => from_ros(&parse_yaml(&text).map_err(err)?).map_err(err)?,
        CalibrationFormat::OpenCvYaml => {
            from_opencv(&parse_yaml(&text).map_err(err)?).map_err(err)?
        }
        CalibrationFormat::OpenCvXml => {
            from_opencv(&parse_xml(&text).map_err(err)?).map_err(err)?
        }
    };
    intr.validate().map_err(|e| CameraError::Calibration {
        path: path.to_path_buf(),
        why: e.to_string(),
    })?;
    Ok(intr)
}

fn check_fields(map: &BTreeMap<String, Node>, known: &[&str]) -> Result<(), String> {
    let unknown: Vec<&str> = map
        .keys()
        .map(String::as_str)
        .filter(|k| !known.contains(k))
        .collect();
    if unknown.is_empty() {
        Ok(())
    } else {
        Err(format!(
            "unknown field{} {} (this format has {})",
            if unknown.len() == 1 { "" } else { "s" },
            unknown.join(", "),
            known.join(", ")
        ))
    }
}

fn number(s: &str, what: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("{what}: '{s}' is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{what}: {s} is not finite"))
    }
}

fn size(map: &BTreeMap<String, Node>, key: &str) -> Result<u32, String> {
    match map.get(key) {
        Some(Node::Scalar(s)) => s
            .trim()
            .parse::<u32>()
            .map_err(|_| format!("{key}: '{s}' is not a whole number of pixels")),
        Some(_) => Err(format!("{key} must be a number")),
        None => Err(format!(
            "{key} is missing (the frame size the calibration is for)"
        )),
    }
}

/// A `rows × cols` matrix field (`{rows, cols, data}`, OpenCV's with `dt`), row-major.
fn matrix(map: &BTreeMap<String, Node>, key: &str, opencv: bool) -> Result<Vec<f64>, String> {
    let Some(node) = map.get(key) else {
        return Err(format!("{key} is missing"));
    };
    let Node::Map(m) = node else {
        return Err(format!("{key} must be a matrix (rows, cols, data)"));
    };
    let known: &[&str] = if opencv {
        &["rows", "cols", "dt", "data"]
    } else {
        &["rows", "cols", "data"]
    };
    check_fields(m, known).map_err(|e| format!("{key}: {e}"))?;
    let dim = |k: &str| -> Result<usize, String> {
        match m.get(k) {
            Some(Node::Scalar(s)) => s
                .trim()
                .parse()
                .map_err(|_| format!("{key}.{k}: '{s}' is not a whole number")),
            _ => Err(format!("{key}.{k} is missing")),
        }
    };
    let (rows, cols) = (dim("rows")?, dim("cols")?);
    let data: Vec<f64> = match m.get("data") {
        Some(Node::Seq(v)) => v
            .iter()
            .map(|s| number(s, &format!("{key}.data")))
            .collect::<Result<_, _>>()?,
        // XML holds the numbers as one whitespace-separated text.
        Some(Node::Scalar(s)) => s
            .split_whitespace()
            .map(|s| number(s, &format!("{key}.data")))
            .collect::<Result<_, _>>()?,
        _ => return Err(format!("{key}.data is missing")),
    };
    if data.len() != rows * cols {
        return Err(format!(
            "{key} is {rows}×{cols} but holds {} numbers",
            data.len()
        ));
    }
    Ok(data)
}

/// `[fx 0 cx; 0 fy cy; 0 0 1]` → (fx, fy, cx, cy); a skew or a last row other than (0 0 1)
/// is not this camera model.
fn camera_matrix(k: &[f64]) -> Result<(f64, f64, f64, f64), String> {
    if k.len() != 9 {
        return Err(format!(
            "camera_matrix must be 3×3, got {} numbers",
            k.len()
        ));
    }
    if k[1] != 0.0 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
        return Err(format!(
            "camera_matrix {k:?} is not [fx 0 cx; 0 fy cy; 0 0 1] (skew is not modelled)"
        ));
    }
    Ok((k[0], k[4], k[2], k[5]))
}

/// k1 k2 p1 p2 [k3 [k4 k5 k6 …]]: the plumb-bob five; further coefficients (the rational
/// and thin-prism models) are refused unless zero.
fn distortion(d: &[f64]) -> Result<[f64; 5], String> {
    if d.len() < 4 {
        return Err(format!(
            "distortion_coefficients must be k1 k2 p1 p2 [k3], got {} numbers",
            d.len()
        ));
    }
    if let Some(x) = d.iter().skip(5).find(|&&x| x != 0.0) {
        return Err(format!(
            "distortion_coefficients has {} numbers with a non-zero {x} past k3: the rational / \
             thin-prism models are not supported (k1 k2 p1 p2 k3 only)",
            d.len()
        ));
    }
    Ok([d[0], d[1], d[2], d[3], d.get(4).copied().unwrap_or(0.0)])
}

fn intrinsics(width: u32, height: u32, k: &[f64], d: &[f64]) -> Result<Intrinsics, String> {
    let (fx, fy, cx, cy) = camera_matrix(k)?;
    let [k1, k2, p1, p2, k3] = distortion(d)?;
    Ok(Intrinsics {
        width,
        height,
        fx,
        fy,
        cx,
        cy,
        k1,
        k2,
        p1,
        p2,
        k3,
    })
}

fn from_ros(node: &Node) -> Result<Intrinsics, String> {
    let Node::Map(m) = node else {
        return Err("expected a mapping of camera_info fields".into());
    };
    check_fields(m, ROS_FIELDS)?;
    match m.get("distortion_model") {
        Some(Node::Scalar(s)) if s == "plumb_bob" => {}
        None => {}
        Some(Node::Scalar(s)) => {
            return Err(format!(
                "distortion_model {s} is not supported (plumb_bob: k1 k2 p1 p2 k3)"
            ));
        }
        Some(_) => return Err("distortion_model must be a name".into()),
    }
    // A stereo camera's rectification rotates its image: not what this frame is.
    if m.contains_key("rectification_matrix") {
        let r = matrix(m, "rectification_matrix", false)?;
        let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        if r.len() != 9 || r.iter().zip(identity).any(|(a, b)| (a - b).abs() > 1e-9) {
            return Err(format!(
                "rectification_matrix {r:?} is not the identity: a stereo rectification is not \
                 modelled (give the unrectified monocular calibration)"
            ));
        }
    }
    if m.contains_key("projection_matrix") {
        let p = matrix(m, "projection_matrix", false)?;
        if p.len() != 12 {
            return Err(format!(
                "projection_matrix must be 3×4, got {} numbers",
                p.len()
            ));
        }
    }
    let d = if m.contains_key("distortion_coefficients") {
        matrix(m, "distortion_coefficients", false)?
    } else {
        vec![0.0; 5]
    };
    intrinsics(
        size(m, "image_width")?,
        size(m, "image_height")?,
        &matrix(m, "camera_matrix", false)?,
        &d,
    )
}

fn from_opencv(node: &Node) -> Result<Intrinsics, String> {
    let Node::Map(m) = node else {
        return Err("expected a mapping of fields".into());
    };
    check_fields(m, OPENCV_FIELDS)?;
    if let Some(Node::Scalar(s)) = m.get("fisheye_model")
        && s.trim() != "0"
    {
        return Err("a fisheye calibration (fisheye_model 1) is not this camera model".into());
    }
    let d = if m.contains_key("distortion_coefficients") {
        matrix(m, "distortion_coefficients", true)?
    } else {
        vec![0.0; 5]
    };
    intrinsics(
        size(m, "image_width")?,
        size(m, "image_height")?,
        &matrix(m, "camera_matrix", true)?,
        &d,
    )
}

/// A scalar without its quotes.
fn unquote(s: &str) -> String {
    let s = s.trim();
    for q in ['"', '\''] {
        if s.len() >= 2 && s.starts_with(q) && s.ends_with(q) {
            return s[1..s.len() - 1].to_string();
        }
    }
    s.to_string()
}

/// A line without its comment (`#` at the start or after a blank, outside quotes).
fn strip_comment(line: &str) -> &str {
    let mut quote: Option<char> = None;
    let mut prev = ' ';
    for (i, c) in line.char_indices() {
        match quote {
            Some(q) if c == q => quote = None,
            Some(_) => {}
            None if c == '"' || c == '\'' => quote = Some(c),
            None if c == '#' && prev.is_whitespace() => return &line[..i],
            None => {}
        }
        prev = c;
    }
    line
}

/// The subset of YAML the two writers produce: nested mappings by indentation, flow
/// sequences (possibly over several lines), scalars; `%YAML` / `---` markers and `!!tags`.
fn parse_yaml(text: &str) -> Result<Node, String> {
    let mut lines: Vec<(usize, usize, String)> = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let line = strip_comment(raw.trim_start_matches('\u{feff}'));
        let body = line.trim_end();
        let trimmed = body.trim_start();
        if trimmed.is_empty() || trimmed.starts_with('%') || trimmed == "---" || trimmed == "..." {
            continue;
        }
        if body.contains('\t') {
            return Err(format!("line {}: YAML indentation must be spaces", n + 1));
        }
        lines.push((n + 1, body.len() - trimmed.len(), trimmed.to_string()));
    }
    let mut pos = 0;
    let node = yaml_block(&lines, &mut pos, 0)?;
    if let Some((n, _, _)) = lines.get(pos) {
        return Err(format!("line {n}: unexpected indentation"));
    }
    Ok(node)
}

fn yaml_block(
    lines: &[(usize, usize, String)],
    pos: &mut usize,
    indent: usize,
) -> Result<Node, String> {
    let mut map = BTreeMap::new();
    while let Some((n, ind, text)) = lines.get(*pos) {
        if *ind < indent {
            break;
        }
        if *ind > indent {
            return Err(format!("line {n}: unexpected indentation"));
        }
        if text.starts_with("- ") || text == "-" {
            return Err(format!(
                "line {n}: block sequences are not part of a calibration file"
            ));
        }
        let Some((key, rest)) = text.split_once(':') else {
            return Err(format!("line {n}: expected 'key: value', got '{text}'"));
        };
        let key = unquote(key);
        let mut rest = rest.trim().to_string();
        // A tag ("!!opencv-matrix", "!<tag:…>") says what the mapping is: the fields tell.
        if rest.starts_with('!') {
            rest = rest
                .split_once(char::is_whitespace)
                .map_or(String::new(), |(_, r)| r.trim().to_string());
        }
        *pos += 1;
        let value = if rest.is_empty() {
            match lines.get(*pos) {
                Some((_, ind2, _)) if *ind2 > indent => yaml_block(lines, pos, *ind2)?,
                _ => Node::Scalar(String::new()),
            }
        } else if rest.starts_with('[') {
            // A flow sequence may go on over the following lines until its ']'.
            let mut seq = rest.clone();
            while !seq.trim_end().ends_with(']') {
                let Some((_, _, more)) = lines.get(*pos) else {
                    return Err(format!("line {n}: the sequence of {key} is not closed"));
                };
                seq.push(' ');
                seq.push_str(more);
                *pos += 1;
            }
            let inner = seq.trim();
            let inner = &inner[1..inner.len() - 1];
            Node::Seq(
                inner
                    .split(',')
                    .map(unquote)
                    .filter(|s| !s.is_empty())
                    .collect(),
            )
        } else if rest.starts_with('{') {
            return Err(format!(
                "line {n}: flow mappings are not part of a calibration file"
            ));
        } else {
            Node::Scalar(unquote(&rest))
        };
        if map.insert(key.clone(), value).is_some() {
            return Err(format!("line {n}: {key} is given twice"));
        }
    }
    Ok(Node::Map(map))
}

/// The subset of XML `cv::FileStorage` writes: `<opencv_storage>` holding elements whose
/// content is text or further elements (attributes ignored but for the matrix's type).
fn parse_xml(text: &str) -> Result<Node, String> {
    let mut rest = text.trim_start_matches('\u{feff}').trim_start();
    // The declaration and comments carry nothing here.
    loop {
        if let Some(r) = rest.strip_prefix("<?") {
            rest = r
                .split_once("?>")
                .ok_or("unterminated <? declaration")?
                .1
                .trim_start();
        } else if let Some(r) = rest.strip_prefix("<!--") {
            rest = r
                .split_once("-->")
                .ok_or("unterminated comment")?
                .1
                .trim_start();
        } else {
            break;
        }
    }
    let (name, node, after) = xml_element(rest)?;
    if name != "opencv_storage" {
        return Err(format!(
            "the root element is <{name}>, not <opencv_storage>"
        ));
    }
    if !after.trim().is_empty() {
        return Err("text after </opencv_storage>".into());
    }
    Ok(node)
}

/// One element at the start of `s`: its name, its content and what follows it.
fn xml_element(s: &str) -> Result<(String, Node, &str), String> {
    let s = s.trim_start();
    let s = s.strip_prefix('<').ok_or("expected an element")?;
    let end = s.find('>').ok_or("unterminated tag")?;
    let tag = &s[..end];
    let name = tag.split_whitespace().next().unwrap_or("").to_string();
    if name.is_empty() || name.starts_with('/') {
        return Err(format!("unexpected tag <{tag}>"));
    }
    let mut body = &s[end + 1..];
    if tag.ends_with('/') {
        return Ok((
            name.trim_end_matches('/').to_string(),
            Node::Scalar(String::new()),
            body,
        ));
    }
    let close = format!("</{name}>");
    let mut children = BTreeMap::new();
    let mut text = String::new();
    loop {
        let t = body.trim_start();
        if let Some(after) = t.strip_prefix(close.as_str()) {
            let node = if children.is_empty() {
                Node::Scalar(unquote(&text))
            } else {
                if !text.trim().is_empty() {
                    return Err(format!("<{name}> mixes text and elements"));
                }
                Node::Map(children)
            };
            return Ok((name, node, after));
        }
        if let Some(r) = t.strip_prefix("<!--") {
            body = r.split_once("-->").ok_or("unterminated comment")?.1;
        } else if t.starts_with('<') {
            let (child, node, after) = xml_element(t)?;
            if children.insert(child.clone(), node).is_some() {
                return Err(format!("<{child}> is given twice in <{name}>"));
            }
            body = after;
        } else if t.is_empty() {
            return Err(format!("<{name}> is not closed"));
        } else {
            let stop = t.find('<').unwrap_or(t.len());
            text.push_str(&t[..stop]);
            text.push(' ');
            body = &t[stop..];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load_text(name: &str, text: &str) -> Result<Intrinsics, CameraError> {
        let p = std::env::temp_dir().join(format!("mosaicnav-calib-{}-{name}", std::process::id()));
        std::fs::write(&p, text).unwrap();
        let r = load(&p);
        std::fs::remove_file(&p).unwrap();
        r
    }

    const ROS: &str = "image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [500.5, 0, 320.25, 0, 501.5, 240.75, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.2, 0.05, 0.001, -0.002,
         0.01]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [500.5, 0, 320.25, 0, 0, 501.5, 240.75, 0, 0, 0, 1, 0]
";

    const OPENCV_XML: &str = r#"<?xml version="1.0"?>
<opencv_storage>
<calibration_time>"Fri 18 Dec 2026"</calibration_time>
<image_width>640</image_width>
<image_height>480</image_height>
<camera_matrix type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    5.005e+02 0. 3.2025e+02 0. 5.015e+02 2.4075e+02 0. 0. 1.</data></camera_matrix>
<distortion_coefficients type_id="opencv-matrix">
  <rows>5</rows>
  <cols>1</cols>
  <dt>d</dt>
  <data>
    -2.0e-01 5.0e-02 1.0e-03 -2.0e-03 1.0e-02</data></distortion_coefficients>
<avg_reprojection_error>0.31</avg_reprojection_error>
</opencv_storage>
"#;

    const OPENCV_YAML: &str = "%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 5.005e+02, 0., 3.2025e+02, 0., 5.015e+02, 2.4075e+02, 0., 0.,
       1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -2.0e-01, 5.0e-02, 1.0e-03, -2.0e-03, 1.0e-02 ]
";

    #[test]
    fn ros_and_opencv_files_give_the_same_camera() {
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
        assert_eq!(CalibrationFormat::detect(ROS), CalibrationFormat::RosYaml);
        assert_eq!(
            CalibrationFormat::detect(OPENCV_XML),
            CalibrationFormat::OpenCvXml
        );
        assert_eq!(
            CalibrationFormat::detect(OPENCV_YAML),
            CalibrationFormat::OpenCvYaml
        );
        assert_eq!(load_text("ros.yaml", ROS).unwrap(), expected);
        assert_eq!(load_text("cv.xml", OPENCV_XML).unwrap(), expected);
        assert_eq!(load_text("cv.yml", OPENCV_YAML).unwrap(), expected);
        let json = serde_json::to_string(&expected).unwrap();
        assert_eq!(load_text("c.json", &json).unwrap(), expected);
    }

    #[test]
    fn unknown_fields_and_unmodelled_distortion_are_errors() {
        let bad = [
            (ROS.replace("camera_name", "camera_nam"), "unknown field camera_nam"),
            (
                ROS.replace("plumb_bob", "rational_polynomial"),
                "rational_polynomial is not supported",
            ),
            (
                ROS.replace("data: [1, 0, 0, 0, 1, 0, 0, 0, 1]", "data: [1, 0, 0, 0, 0.9, 0.1, 0, 0, 1]"),
                "not the identity",
            ),
            (ROS.replace("rows: 1\n  cols: 5", "rows: 1\n  cols: 6"), "holds 5 numbers"),
            (ROS.replace("image_width: 640\n", ""), "image_width is missing"),
            (
                OPENCV_XML.replace("avg_reprojection_error", "my_error"),
                "unknown field my_error",
            ),
            (OPENCV_YAML.replace("dt: d\n   data: [ -2", "df: d\n   data: [ -2"), "unknown field df"),
            (
                OPENCV_YAML.replace("rows: 5", "rows: 8").replace(
                    "1.0e-02 ]",
                    "1.0e-02, 0.0, 0.3, 0.0 ]",
                ),
                "rational / thin-prism",
            ),
            (OPENCV_XML.replace("</opencv_storage>", ""), "not closed"),
            (
                r#"{"width": 640, "height": 480, "fx": 500, "fy": 500, "cx": 320, "cy": 240, "k4": 0.1}"#
                    .to_string(),
                "unknown field `k4`",
            ),
        ];
        for (text, what) in bad {
            let e = load_text("bad", &text).expect_err(what).to_string();
            let chain = format!(
                "{e} {:?}",
                std::error::Error::source(&load_text("bad", &text).unwrap_err())
            );
            assert!(chain.contains(what), "{what}: {chain}");
        }
    }
}
