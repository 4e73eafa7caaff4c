//! Minimal NumPy `.npy` reader/writer for 2-D float grids (exchange with NumPy/SciPy tools).
//!
//! Layout (format version 1.0, <https://numpy.org/doc/stable/reference/generated/numpy.lib.format.html>):
//!
//! ```text
//! b"\x93NUMPY" | major=1 | minor=0 | u16 LE header_len | header | data
//! header = "{'descr': '<f4', 'fortran_order': False, 'shape': (rows, cols), }"
//!          + spaces + "\n", so that 10 + header_len is a multiple of 64
//! data   = rows · cols little-endian values, C (row-major) order
//! ```
//!
//! Writing produces version 1.0 with `'<f4'` ([`write_npy_f32`]) or `'<f8'`
//! ([`write_npy_f64`]). Reading accepts versions 1.0, 2.0 and 3.0 (2.0/3.0 only widen the
//! header length to u32 LE; NumPy picks them for huge headers) and dtypes `'<f4'`/`'<f8'`,
//! 2-D C-order arrays only; anything else (wrong magic, big-endian or other dtypes, Fortran
//! order, other dimensionality, truncated or oversized data) is a [`PlanError::Npy`] with the
//! offending value.

use std::path::Path;

use super::{Grid, PlanError, cell_count};

/// The 6-byte magic string that starts every `.npy` file.
const MAGIC: &[u8; 6] = b"\x93NUMPY";
/// Magic + version (2 bytes) + v1 header length (2 bytes).
const PREAMBLE_V1: usize = 10;
/// Magic + version + v2/v3 header length (4 bytes).
const PREAMBLE_V2: usize = 12;
/// NumPy aligns the start of the data to this many bytes.
const ALIGN: usize = 64;

/// A 2-D array read from a `.npy` file, in its stored precision.
#[derive(Debug, Clone, PartialEq)]
pub enum NpyArray {
    /// A `<f4` array.
    F32(Grid<f32>),
    /// A `<f8` array.
    F64(Grid<f64>),
}

impl NpyArray {
    /// The array widened to `f64` (lossless for `f32`).
    pub fn into_f64(self) -> Grid<f64> {
        match self {
            NpyArray::F64(g) => g,
            NpyArray::F32(g) => Grid {
                width: g.width,
                height: g.height,
                data: g.data.into_iter().map(f64::from).collect(),
            },
        }
    }

    /// The array as `f32` (`f64` values are rounded to nearest).
    pub fn into_f32(self) -> Grid<f32> {
        match self {
            NpyArray::F32(g) => g,
            NpyArray::F64(g) => Grid {
                width: g.width,
                height: g.height,
                data: g.data.into_iter().map(|v| v as f32).collect(),
            },
        }
    }
}

fn npy_err(msg: String) -> PlanError {
    PlanError::Npy(msg)
}

/// Header + data for a `rows × cols` grid with `descr` and `bytes_per_value`.
fn encode(descr: &str, width: usize, height: usize, body: &[u8]) -> Vec<u8> {
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({height}, {width}), }}");
    // Pad with spaces so preamble + header (incl. the final newline) is a multiple of 64.
    let unpadded = PREAMBLE_V1 + header.len() + 1;
    let padding = (ALIGN - unpadded % ALIGN) % ALIGN;
    header.push_str(&" ".repeat(padding));
    header.push('\n');
    let mut out = Vec::with_capacity(PREAMBLE_V1 + header.len() + body.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    // The header of a 2-D array is < 200 bytes, far below u16::MAX.
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(body);
    out
}

/// Encodes a grid as a version 1.0 `'<f4'` `.npy` byte buffer, shape `(height, width)`.
pub fn encode_npy_f32(grid: &Grid<f32>) -> Result<Vec<u8>, PlanError> {
    super::check_len(grid.width, grid.height, grid.data.len())?;
    let body: Vec<u8> = grid.data.iter().flat_map(|v| v.to_le_bytes()).collect();
    Ok(encode("<f4", grid.width, grid.height, &body))
}

/// Encodes a grid as a version 1.0 `'<f8'` `.npy` byte buffer, shape `(height, width)`.
pub fn encode_npy_f64(grid: &Grid<f64>) -> Result<Vec<u8>, PlanError> {
    super::check_len(grid.width, grid.height, grid.data.len())?;
    let body: Vec<u8> = grid.data.iter().flat_map(|v| v.to_le_bytes()).collect();
    Ok(encode("<f8", grid.width, grid.height, &body))
}

/// Writes through a unique temporary file beside `path` ([`crate::output::write_file`]): a
/// crash never leaves a half-written grid, no other file is touched, and an existing `path`
/// is replaced only if it is a `.npy` file.
fn write_file(path: &Path, bytes: &[u8]) -> Result<(), PlanError> {
    Ok(crate::output::write_file(
        path,
        bytes,
        crate::output::FileKind::Npy,
        &[],
    )?)
}

/// Writes `grid` as a 2-D little-endian float32 `.npy` file.
pub fn write_npy_f32(path: impl AsRef<Path>, grid: &Grid<f32>) -> Result<(), PlanError> {
    write_file(path.as_ref(), &encode_npy_f32(grid)?)
}

/// Writes `grid` as a 2-D little-endian float64 `.npy` file.
pub fn write_npy_f64(path: impl AsRef<Path>, grid: &Grid<f64>) -> Result<(), PlanError> {
    write_file(path.as_ref(), &encode_npy_f64(grid)?)
}

/// Reads a 2-D `'<f4'` or `'<f8'` `.npy` file.
pub fn read_npy(path: impl AsRef<Path>) -> Result<NpyArray, PlanError> {
    let path = path.as_ref();
    // A grid of 2^16 × 2^16 float64 cells, 32 GiB: larger than any planner grid.
    let bytes = crate::input::read_file(path, 32 << 30).map_err(|source| PlanError::Io {
        path: path.display().to_string(),
        source,
    })?;
    decode_npy(&bytes)
}

/// Parses a `.npy` byte buffer (see the module docs for what is accepted).
pub fn decode_npy(bytes: &[u8]) -> Result<NpyArray, PlanError> {
    if bytes.len() < PREAMBLE_V1 || &bytes[..6] != MAGIC {
        let shown = &bytes[..bytes.len().min(6)];
        return Err(npy_err(format!(
            "bad magic {shown:?}, expected b\"\\x93NUMPY\" followed by a version and header"
        )));
    }
    let (major, minor) = (bytes[6], bytes[7]);
    let (header_len, start) = match (major, minor) {
        (1, 0) => (
            u16::from_le_bytes([bytes[8], bytes[9]]) as usize,
            PREAMBLE_V1,
        ),
        (2, 0) | (3, 0) => {
            if bytes.len() < PREAMBLE_V2 {
                return Err(npy_err(format!(
                    "truncated preamble: {} bytes",
                    bytes.len()
                )));
            }
            let len = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
            (len as usize, PREAMBLE_V2)
        }
        _ => {
            return Err(npy_err(format!(
                "unsupported format version {major}.{minor} (1.0, 2.0, 3.0 accepted)"
            )));
        }
    };
    let data_start = start
        .checked_add(header_len)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| {
            npy_err(format!(
                "header length {header_len} runs past the end of the {}-byte file",
                bytes.len()
            ))
        })?;
    let header = std::str::from_utf8(&bytes[start..data_start])
        .map_err(|e| npy_err(format!("header is not UTF-8: {e}")))?;
    let h = parse_header(header)?;
    let value_size = match h.descr.as_str() {
        "<f4" => 4,
        "<f8" => 8,
        other => {
            return Err(npy_err(format!(
                "dtype '{other}' not supported (only '<f4' and '<f8')"
            )));
        }
    };
    if h.fortran_order {
        return Err(npy_err(
            "fortran_order True not supported (C order only)".to_string(),
        ));
    }
    let [rows, cols] = h.shape[..] else {
        return Err(npy_err(format!(
            "shape {:?} is {}-D, expected 2-D (rows, cols)",
            h.shape,
            h.shape.len()
        )));
    };
    let n = cell_count(cols, rows)?;
    let expected = n
        .checked_mul(value_size)
        .ok_or_else(|| npy_err(format!("shape ({rows}, {cols}) is too large")))?;
    let body = &bytes[data_start..];
    if body.len() != expected {
        let what = if body.len() < expected {
            "truncated"
        } else {
            "trailing bytes after"
        };
        return Err(npy_err(format!(
            "{what} data: shape ({rows}, {cols}) of {} needs {expected} bytes, file has {}",
            h.descr,
            body.len()
        )));
    }
    Ok(if value_size == 4 {
        let data = body
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        NpyArray::F32(Grid::from_cells(cols, rows, data)?)
    } else {
        let data = body
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
            .collect();
        NpyArray::F64(Grid::from_cells(cols, rows, data)?)
    })
}

struct Header {
    descr: String,
    fortran_order: bool,
    shape: Vec<usize>,
}

/// Parses the Python-literal header dict. Only the three standard keys are accepted, with a
/// string, a bool and a tuple of integers respectively.
fn parse_header(text: &str) -> Result<Header, PlanError> {
    let t = text.trim_end_matches(['\n', ' ', '\0']).trim();
    let inner = t
        .strip_prefix('{')
        .and_then(|s| s.strip_suffix('}'))
        .ok_or_else(|| npy_err(format!("header {t:?} is not a {{...}} dict")))?;
    let mut p = Parser { s: inner, pos: 0 };
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    loop {
        p.skip_ws();
        if p.done() {
            break;
        }
        let key = p.string()?;
        p.skip_ws();
        p.expect(':')?;
        p.skip_ws();
        match key.as_str() {
            "descr" => descr = Some(p.string()?),
            "fortran_order" => fortran = Some(p.boolean()?),
            "shape" => shape = Some(p.tuple()?),
            other => return Err(npy_err(format!("unexpected header key {other:?}"))),
        }
        p.skip_ws();
        if p.done() {
            break;
        }
        p.expect(',')?;
    }
    match (descr, fortran, shape) {
        (Some(descr), Some(fortran_order), Some(shape)) => Ok(Header {
            descr,
            fortran_order,
            shape,
        }),
        _ => Err(npy_err(format!(
            "header {t:?} lacks one of 'descr', 'fortran_order', 'shape'"
        ))),
    }
}

struct Parser<'a> {
    s: &'a str,
    pos: usize,
}

impl<'a> Parser<'a> {
    fn rest(&self) -> &'a str {
        &self.s[self.pos..]
    }
    fn done(&self) -> bool {
        self.pos >= self.s.len()
    }
    fn skip_ws(&mut self) {
        let r = self.rest();
        self.pos += r.len() - r.trim_start().len();
    }
    fn expect(&mut self, c: char) -> Result<(), PlanError> {
        if self.rest().starts_with(c) {
            self.pos += c.len_utf8();
            Ok(())
        } else {
            Err(npy_err(format!(
                "expected {c:?} in header at {:?}",
                self.rest()
            )))
        }
    }
    fn string(&mut self) -> Result<String, PlanError> {
        let r = self.rest();
        let quote = r
            .chars()
            .next()
            .filter(|&c| c == '\'' || c == '"')
            .ok_or_else(|| npy_err(format!("expected a quoted string in header at {r:?}")))?;
        let body = &r[1..];
        let end = body
            .find(quote)
            .ok_or_else(|| npy_err(format!("unterminated string in header at {r:?}")))?;
        let out = body[..end].to_string();
        self.pos += 1 + end + 1;
        Ok(out)
    }
    fn boolean(&mut self) -> Result<bool, PlanError> {
        for (word, v) in [("True", true), ("False", false)] {
            if self.rest().starts_with(word) {
                self.pos += word.len();
                return Ok(v);
            }
        }
        Err(npy_err(format!(
            "expected True or False in header at {:?}",
            self.rest()
        )))
    }
    fn tuple(&mut self) -> Result<Vec<usize>, PlanError> {
        self.expect('(')?;
        let r = self.rest();
        let end = r
            .find(')')
            .ok_or_else(|| npy_err(format!("unterminated shape tuple at {r:?}")))?;
        let inside = &r[..end];
        self.pos += end + 1;
        inside
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(|s| {
                s.trim_end_matches('L')
                    .parse::<usize>()
                    .map_err(|_| npy_err(format!("shape entry {s:?} is not a dimension")))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f32_round_trip_and_header_layout() {
        let g = Grid::new(3, 2, vec![0.0f32, 1.5, -2.25, 1e20, f32::MIN_POSITIVE, 7.0]).unwrap();
        let bytes = encode_npy_f32(&g).unwrap();
        let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + header_len) % 64, 0);
        let header = std::str::from_utf8(&bytes[10..10 + header_len]).unwrap();
        assert!(header.starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }"));
        assert!(header.ends_with('\n'));
        assert_eq!(bytes.len(), 10 + header_len + 6 * 4);
        assert_eq!(decode_npy(&bytes).unwrap(), NpyArray::F32(g.clone()));

        let dir = std::env::temp_dir().join(format!("plan_npy_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("g.npy");
        write_npy_f32(&p, &g).unwrap();
        assert_eq!(read_npy(&p).unwrap().into_f32(), g);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn f64_round_trip() {
        let g = Grid::new(1, 3, vec![0.1f64, f64::INFINITY, -3.0]).unwrap();
        let bytes = encode_npy_f64(&g).unwrap();
        assert_eq!(decode_npy(&bytes).unwrap().into_f64(), g);
    }

    /// Bytes NumPy 1.x/2.x writes for `np.save(f, np.array([[1, 2]], '<f8'))`, built by hand
    /// (different spacing than ours: no space inside the tuple tail).
    #[test]
    fn reads_numpy_style_header() {
        let mut h = "{'descr': '<f8', 'fortran_order': False, 'shape': (1, 2), }".to_string();
        while !(10 + h.len() + 1).is_multiple_of(64) {
            h.push(' ');
        }
        h.push('\n');
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(h.len() as u16).to_le_bytes());
        b.extend_from_slice(h.as_bytes());
        b.extend_from_slice(&1.0f64.to_le_bytes());
        b.extend_from_slice(&2.0f64.to_le_bytes());
        let g = decode_npy(&b).unwrap().into_f64();
        assert_eq!((g.width, g.height, g.data), (2, 1, vec![1.0, 2.0]));
    }

    fn with_header(header: &str, body_len: usize) -> Vec<u8> {
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(header.len() as u16).to_le_bytes());
        b.extend_from_slice(header.as_bytes());
        b.extend(std::iter::repeat_n(0u8, body_len));
        b
    }

    fn expect_err(bytes: &[u8], needle: &str) {
        match decode_npy(bytes) {
            Err(PlanError::Npy(msg)) => assert!(msg.contains(needle), "{msg:?} lacks {needle:?}"),
            other => panic!("expected Npy error containing {needle:?}, got {other:?}"),
        }
    }

    #[test]
    fn rejects_bad_files() {
        expect_err(b"\x93NUMPX\x01\x00\x00\x00", "magic");
        expect_err(b"PK", "magic");
        let mut v = with_header(
            "{'descr': '<f4', 'fortran_order': False, 'shape': (1, 1), }\n",
            4,
        );
        v[6] = 4;
        expect_err(&v, "version 4.0");
        expect_err(
            &with_header(
                "{'descr': '<f4', 'fortran_order': True, 'shape': (2, 2), }\n",
                16,
            ),
            "fortran_order",
        );
        expect_err(
            &with_header(
                "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 2, 2), }\n",
                32,
            ),
            "3-D",
        );
        expect_err(
            &with_header(
                "{'descr': '<f4', 'fortran_order': False, 'shape': (4,), }\n",
                16,
            ),
            "1-D",
        );
        expect_err(
            &with_header(
                "{'descr': '>f4', 'fortran_order': False, 'shape': (1, 1), }\n",
                4,
            ),
            "'>f4'",
        );
        expect_err(
            &with_header(
                "{'descr': '<i4', 'fortran_order': False, 'shape': (1, 1), }\n",
                4,
            ),
            "'<i4'",
        );
        expect_err(
            &with_header(
                "{'descr': '<f4', 'fortran_order': False, 'shape': (3, 3), }\n",
                35,
            ),
            "truncated",
        );
        expect_err(
            &with_header(
                "{'descr': '<f4', 'fortran_order': False, 'shape': (1, 1), }\n",
                5,
            ),
            "trailing",
        );
        expect_err(
            &with_header("{'descr': '<f4', 'shape': (1, 1), }\n", 4),
            "lacks",
        );
        expect_err(&with_header("not a dict\n", 0), "dict");
        // Header length pointing past the end of the file.
        let mut v = with_header("{}\n", 0);
        v[8] = 200;
        expect_err(&v, "past the end");
    }
}
