//! Image types and file I/O. [`Image`] (owned) and [`ImageView`] (borrowed) hold one value
//! per pixel, row-major, for any value type; [`GreyImage`] is the f32 grey image matching
//! works on and [`PlanarRgb`] the f32 colour image, planar. Files are decoded from PNG,
//! JPEG, TIFF and PNM/PGM (8- or 16-bit, grey or colour) through the `image` crate.
//!
//! Values are linear in the file's code values, scaled to [0, 1] (8-bit: /255, 16-bit:
//! /65535). Grey from colour uses Rec. 601 luma weights, as OpenCV's `IMREAD_GRAYSCALE` does,
//! so results compare with the peers directly.
//!
//! (Named `raster` rather than `image` so it never shadows the `image` crate.)

use std::path::{Path, PathBuf};

/// Rec. 601 luma weights of R, G and B (what every grey image of a colour one uses).
pub const LUMA: [f32; 3] = [0.299, 0.587, 0.114];

/// Errors of image I/O.
#[derive(Debug, thiserror::Error)]
pub enum RasterError {
    /// The file could not be read (missing, not a regular file, too large, an I/O error).
    #[error("cannot read image {path}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The file's bytes are not an image the decoder reads.
    #[error("cannot decode image {path}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// The decoder's error.
        #[source]
        source: image::ImageError,
    },
    /// The file holds no bytes.
    #[error("cannot decode image {path}: the file is empty")]
    EmptyFile {
        /// The file.
        path: PathBuf,
    },
    /// A JPEG cut short (it would otherwise decode with its missing part grey).
    #[error(
        "cannot decode image {path}: the JPEG is truncated (it does not end with the \
         end-of-image marker)"
    )]
    TruncatedJpeg {
        /// The file.
        path: PathBuf,
    },
    /// The image decodes to no pixel.
    #[error("image {path} is empty ({width}×{height})")]
    Empty {
        /// The file.
        path: PathBuf,
        /// Its width, pixels.
        width: u32,
        /// Its height, pixels.
        height: u32,
    },
    /// The image is larger than [`ImageLimits`] allow for what it is read as.
    #[error("image {path} is {width}×{height}: {why}")]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Its width, pixels.
        width: u32,
        /// Its height, pixels.
        height: u32,
        /// Which limit it passes, in words.
        why: String,
    },
    /// The image could not be encoded or written.
    #[error("cannot write image {path}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The encoder's error.
        #[source]
        source: image::ImageError,
    },
    /// A frame's file changed size between two reads of one build.
    #[error(
        "image {path} is now {width}×{height}; it was {expected_w}×{expected_h} when the frames \
         were first read"
    )]
    Changed {
        /// The file.
        path: PathBuf,
        /// Its width now, pixels.
        width: usize,
        /// Its height now, pixels.
        height: usize,
        /// Its width at the first read, pixels.
        expected_w: usize,
        /// Its height at the first read, pixels.
        expected_h: usize,
    },
    /// A buffer whose length is not `width · height · channels`.
    #[error("image data of {got} values does not fill {width}×{height}×{channels}")]
    BadSize {
        /// Width, pixels.
        width: usize,
        /// Height, pixels.
        height: usize,
        /// Values per pixel.
        channels: usize,
        /// Values given.
        got: usize,
    },
}

/// The width and height of an image, pixels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct ImageSize {
    /// Columns, pixels.
    pub width: usize,
    /// Rows, pixels.
    pub height: usize,
}

impl ImageSize {
    /// A `width × height` size, pixels.
    pub const fn new(width: usize, height: usize) -> Self {
        Self { width, height }
    }

    /// `width · height`, `None` where that overflows `usize`.
    pub fn pixels(&self) -> Option<usize> {
        self.width.checked_mul(self.height)
    }
}

/// An owned image of one value per pixel, row-major: pixel `(x, y)` is
/// `data[y * width + x]`. The one image type of the crate, whatever the value: grey levels
/// ([`GreyImage`]), masks, distances, f64 working planes.
#[derive(Clone, Debug, PartialEq)]
pub struct Image<T> {
    /// Columns, pixels.
    pub width: usize,
    /// Rows, pixels.
    pub height: usize,
    /// `width · height` values, row-major.
    pub data: Vec<T>,
}

/// A borrowed image, laid out as [`Image`]. Its length is not checked when it is made: the
/// function it is handed to checks it and returns an error, so a wrong length never panics.
#[derive(Debug)]
pub struct ImageView<'a, T> {
    /// `width · height` values, row-major.
    pub data: &'a [T],
    /// Columns, pixels.
    pub width: usize,
    /// Rows, pixels.
    pub height: usize,
}

// Written out: a derive would ask `T: Copy`, yet a view is a reference whatever `T` is.
impl<T> Clone for ImageView<'_, T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T> Copy for ImageView<'_, T> {}

impl<'a, T> ImageView<'a, T> {
    /// Views `data` as a `width × height` image (its length is checked where it is used).
    pub fn new(width: usize, height: usize, data: &'a [T]) -> Self {
        Self {
            data,
            width,
            height,
        }
    }

    /// Its width and height.
    pub fn size(&self) -> ImageSize {
        ImageSize::new(self.width, self.height)
    }
}

impl<T> Image<T> {
    /// Wraps `data`, which must hold exactly `width · height` values.
    pub fn new(width: usize, height: usize, data: Vec<T>) -> Result<Self, RasterError> {
        if Some(data.len()) != width.checked_mul(height) {
            return Err(RasterError::BadSize {
                width,
                height,
                channels: 1,
                got: data.len(),
            });
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Its width and height.
    pub fn size(&self) -> ImageSize {
        ImageSize::new(self.width, self.height)
    }

    /// The whole image, borrowed.
    pub fn view(&self) -> ImageView<'_, T> {
        ImageView::new(self.width, self.height, &self.data)
    }

    /// Number of pixels (`data.len()`, `width · height` for a well-made image).
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// True when the image has no pixel.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
}

impl<T: Clone> Image<T> {
    /// A `width × height` image with every pixel `value`.
    pub fn filled(width: usize, height: usize, value: T) -> Self {
        Self {
            width,
            height,
            data: vec![value; width * height],
        }
    }
}

impl<T: Copy> Image<T> {
    /// The value at `(x, y)`; panics outside the image (callers index within their bounds).
    pub fn get(&self, x: usize, y: usize) -> T {
        self.data[y * self.width + x]
    }
}

/// A grey image, f32 in [0, 1].
pub type GreyImage = Image<f32>;

/// A borrowed grey image (values in any range; [0, 1] from a file).
pub type GreyView<'a> = ImageView<'a, f32>;

impl GreyImage {
    /// A binary mask of this image: 1 where the value is non-zero, 0 elsewhere (how mask files
    /// are read: any non-black pixel is set).
    pub fn to_mask(&self) -> Vec<u8> {
        self.data.iter().map(|&v| u8::from(v > 0.0)).collect()
    }

    /// Writes an 8-bit grey PNG (values clamped to [0, 1]).
    pub fn save_png(&self, path: &Path) -> Result<(), RasterError> {
        let bytes: Vec<u8> = self.data.iter().map(|&v| unit_to_u8(v)).collect();
        let img = image::GrayImage::from_raw(self.width as u32, self.height as u32, bytes).ok_or(
            RasterError::BadSize {
                width: self.width,
                height: self.height,
                channels: 1,
                got: self.data.len(),
            },
        )?;
        save_8bit_png(&img, path)
    }
}

/// A colour image, planar f32 RGB in [0, 1] (plane c at c·w·h).
#[derive(Clone, Debug, PartialEq)]
pub struct PlanarRgb {
    /// Columns, pixels.
    pub width: usize,
    /// Rows, pixels.
    pub height: usize,
    /// `3 · width · height` values: the R plane, then G, then B, each row-major.
    pub data: Vec<f32>,
}

impl PlanarRgb {
    /// Writes an 8-bit RGB PNG (values clamped to [0, 1]).
    pub fn save_png(&self, path: &Path) -> Result<(), RasterError> {
        let n = self.width * self.height;
        if self.data.len() != 3 * n {
            return Err(RasterError::BadSize {
                width: self.width,
                height: self.height,
                channels: 3,
                got: self.data.len(),
            });
        }
        let mut bytes = Vec::with_capacity(3 * n);
        for i in 0..n {
            bytes.extend([
                unit_to_u8(self.data[i]),
                unit_to_u8(self.data[n + i]),
                unit_to_u8(self.data[2 * n + i]),
            ]);
        }
        let img = image::RgbImage::from_raw(self.width as u32, self.height as u32, bytes).ok_or(
            RasterError::BadSize {
                width: self.width,
                height: self.height,
                channels: 3,
                got: self.data.len(),
            },
        )?;
        save_8bit_png(&img, path)
    }

    /// The grey image in all three channels (its luma is the grey image again: the weights
    /// sum to 1, to f32 rounding).
    pub fn from_grey(grey: &GreyImage) -> Self {
        let mut data = Vec::with_capacity(3 * grey.data.len());
        for _ in 0..3 {
            data.extend_from_slice(&grey.data);
        }
        Self {
            width: grey.width,
            height: grey.height,
            data,
        }
    }

    /// Luma (Rec. 601).
    pub fn to_grey(&self) -> GreyImage {
        let n = self.width * self.height;
        let data = (0..n)
            .map(|i| {
                LUMA[0] * self.data[i] + LUMA[1] * self.data[n + i] + LUMA[2] * self.data[2 * n + i]
            })
            .collect();
        GreyImage {
            width: self.width,
            height: self.height,
            data,
        }
    }
}

/// `(v.clamp(0, 1) · 255).round() as u8`, bit for bit, without `round`: on x86-64's baseline
/// (no SSE4.1) that is a libm call per value, and a 9.7 Mpix mosaic has 29 million of them.
/// Truncation is floor for x ≥ 0, and x − ⌊x⌋ is exact in f32 below 2^23, so comparing it with
/// ½ rounds half away from zero as `round` does. NaN gives 0, as the `as` cast does.
/// Writes an 8-bit image (grey or RGB) as PNG: what [`GreyImage::save_png`] and
/// [`PlanarRgb::save_png`] write after quantising, for canvases kept as 8 bits.
pub fn save_8bit_png<P>(
    img: &image::ImageBuffer<P, Vec<u8>>,
    path: &Path,
) -> Result<(), RasterError>
where
    P: image::Pixel<Subpixel = u8> + image::PixelWithColorType,
{
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|source| RasterError::Write {
            path: path.to_path_buf(),
            source,
        })
}

/// A value in [0, 1] as an 8-bit code: clamped, ×255, rounded half up (as `f32::round` on the
/// non-negative range, without its cost).
pub fn unit_to_u8(v: f32) -> u8 {
    let x = v.clamp(0.0, 1.0) * 255.0;
    let i = x as u32;
    (i + u32::from(x - i as f32 >= 0.5)) as u8
}

/// How large an image file may be for what it is read as. Sizes are checked from the file's
/// header before anything is decoded, so a small file that claims 20000 × 20000 pixels (a
/// decompression bomb) is refused at the cost of its header, not of gigabytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImageLimits {
    /// What the image is, for messages ("frame", "mask").
    pub what: &'static str,
    /// Widest image accepted, pixels.
    pub max_width: u32,
    /// Tallest image accepted, pixels.
    pub max_height: u32,
    /// Most pixels accepted (width × height).
    pub max_pixels: u64,
    /// Exactly this size, when the size is known beforehand (a map's rasters).
    pub exact: Option<(u32, u32)>,
    /// Largest file accepted, bytes.
    pub max_file_bytes: u64,
}

impl ImageLimits {
    /// A video or camera frame: up to 16384 px a side and 64 Mpix (8K video is 33 Mpix).
    pub const FRAME: Self = Self {
        what: "frame",
        max_width: 16384,
        max_height: 16384,
        max_pixels: 64 << 20,
        exact: None,
        max_file_bytes: 1 << 30,
    };
    /// A mask or picture given on its own (`distance`, `plan --mask`): 16384 px a side.
    pub const MASK: Self = Self {
        what: "mask",
        max_width: 16384,
        max_height: 16384,
        max_pixels: 16384 * 16384,
        exact: None,
        max_file_bytes: 2 << 30,
    };

    /// A raster whose size is declared elsewhere (a map's mosaic.png and mask.png, by
    /// map.json): that size and no other, however large.
    pub fn exactly(what: &'static str, width: u32, height: u32) -> Self {
        Self {
            what,
            max_width: width,
            max_height: height,
            max_pixels: u64::from(width) * u64::from(height),
            exact: Some((width, height)),
            max_file_bytes: u64::MAX,
        }
    }

    /// Checks a `width × height` image read from `path` against the limits (a frame decoded
    /// from a video is held to the same limits as an image file).
    pub fn check(&self, path: &Path, width: u32, height: u32) -> Result<(), RasterError> {
        let too_large = |why: String| RasterError::TooLarge {
            path: path.to_path_buf(),
            width,
            height,
            why,
        };
        if let Some((w, h)) = self.exact {
            if (width, height) != (w, h) {
                return Err(too_large(format!("the {} must be {w}×{h}", self.what)));
            }
            return Ok(());
        }
        if width > self.max_width || height > self.max_height {
            return Err(too_large(format!(
                "a {} may be at most {}×{} pixels",
                self.what, self.max_width, self.max_height
            )));
        }
        if u64::from(width) * u64::from(height) > self.max_pixels {
            return Err(too_large(format!(
                "a {} may have at most {} Mpix",
                self.what,
                self.max_pixels >> 20
            )));
        }
        Ok(())
    }
}

fn decode_err(path: &Path, source: image::ImageError) -> RasterError {
    RasterError::Decode {
        path: path.to_path_buf(),
        source,
    }
}

fn read_err(path: &Path, source: std::io::Error) -> RasterError {
    RasterError::Read {
        path: path.to_path_buf(),
        source,
    }
}

fn check_regular_file(path: &Path, max_bytes: u64) -> Result<u64, RasterError> {
    crate::input::check_regular_file(path, max_bytes).map_err(|e| read_err(path, e))
}

/// The width and height a file's header declares, checked against `limits`, without decoding
/// its pixels.
pub fn image_size(path: &Path, limits: &ImageLimits) -> Result<(u32, u32), RasterError> {
    check_regular_file(path, limits.max_file_bytes)?;
    let reader = image::ImageReader::open(path)
        .map_err(|e| read_err(path, e))?
        .with_guessed_format()
        .map_err(|e| read_err(path, e))?;
    let (w, h) = reader.into_dimensions().map_err(|e| decode_err(path, e))?;
    if w == 0 || h == 0 {
        return Err(RasterError::Empty {
            path: path.to_path_buf(),
            width: w,
            height: h,
        });
    }
    limits.check(path, w, h)?;
    Ok((w, h))
}

/// A JPEG must end with its end-of-image marker (FF D9; zero padding after it is allowed): a
/// truncated file otherwise decodes "successfully", its missing part drawn as grey. The
/// marker cannot occur inside entropy-coded data (FF is always stuffed there).
fn check_jpeg_complete(path: &Path, bytes: &[u8]) -> Result<(), RasterError> {
    let end = bytes.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1);
    if end < 2 || bytes[end - 2..end] != [0xFF, 0xD9] {
        return Err(RasterError::TruncatedJpeg {
            path: path.to_path_buf(),
        });
    }
    Ok(())
}

fn decode(path: &Path, limits: &ImageLimits) -> Result<image::DynamicImage, RasterError> {
    let (w, h) = image_size(path, limits)?;
    let bytes =
        crate::input::read_file(path, limits.max_file_bytes).map_err(|e| read_err(path, e))?;
    if bytes.is_empty() {
        return Err(RasterError::EmptyFile {
            path: path.to_path_buf(),
        });
    }
    let mut reader = image::ImageReader::new(std::io::Cursor::new(&bytes))
        .with_guessed_format()
        .map_err(|e| read_err(path, e))?;
    if reader.format() == Some(image::ImageFormat::Jpeg) {
        check_jpeg_complete(path, &bytes)?;
    }
    // The decoder's own limits: the size checked above (a header the first read saw, in
    // case the file changed) and an allocation bound of that many 16-bit RGBA pixels.
    let mut l = image::Limits::default();
    l.max_image_width = Some(w);
    l.max_image_height = Some(h);
    l.max_alloc = Some(u64::from(w) * u64::from(h) * 8 + (64 << 20));
    reader.limits(l);
    let img = reader.decode().map_err(|e| decode_err(path, e))?;
    if img.width() == 0 || img.height() == 0 {
        return Err(RasterError::Empty {
            path: path.to_path_buf(),
            width: img.width(),
            height: img.height(),
        });
    }
    Ok(img)
}

/// A grey file's own values as f32 in [0, 1]; `None` for colour (or grey with alpha), whose
/// grey is the luma of its f32 RGB.
fn stored_grey(img: &image::DynamicImage) -> Option<Vec<f32>> {
    match img {
        image::DynamicImage::ImageLuma8(g) => {
            Some(g.iter().map(|&v| f32::from(v) / 255.0).collect())
        }
        image::DynamicImage::ImageLuma16(g) => {
            Some(g.iter().map(|&v| f32::from(v) / 65535.0).collect())
        }
        _ => None,
    }
}

/// Loads any supported file as grey f32 (colour is converted to luma), within the limits of
/// a frame ([`ImageLimits::FRAME`]).
pub fn load_grey(path: &Path) -> Result<GreyImage, RasterError> {
    load_grey_within(path, &ImageLimits::FRAME)
}

/// [`load_grey`] within `limits`.
pub fn load_grey_within(path: &Path, limits: &ImageLimits) -> Result<GreyImage, RasterError> {
    let img = decode(path, limits)?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    let data = stored_grey(&img).unwrap_or_else(|| {
        img.into_rgb32f()
            .pixels()
            .map(|p| LUMA[0] * p[0] + LUMA[1] * p[1] + LUMA[2] * p[2])
            .collect()
    });
    GreyImage::new(w, h, data)
}

/// [`load_grey`] and [`load_rgb`] of one file from one decode (the same values as the two
/// calls give).
pub fn load_grey_and_rgb(path: &Path) -> Result<(GreyImage, PlanarRgb), RasterError> {
    let img = decode(path, &ImageLimits::FRAME)?;
    let rgb = rgb_planes(&img);
    let (w, h) = (img.width() as usize, img.height() as usize);
    let data = stored_grey(&img).unwrap_or_else(|| {
        let n = w * h;
        (0..n)
            .map(|i| {
                LUMA[0] * rgb.data[i] + LUMA[1] * rgb.data[n + i] + LUMA[2] * rgb.data[2 * n + i]
            })
            .collect()
    });
    Ok((GreyImage::new(w, h, data)?, rgb))
}

/// Loads any supported file as planar RGB f32 (grey files give three equal planes), within
/// the limits of a frame.
pub fn load_rgb(path: &Path) -> Result<PlanarRgb, RasterError> {
    load_rgb_within(path, &ImageLimits::FRAME)
}

/// [`load_rgb`] within `limits`.
pub fn load_rgb_within(path: &Path, limits: &ImageLimits) -> Result<PlanarRgb, RasterError> {
    Ok(rgb_planes(&decode(path, limits)?))
}

/// Grey u8 → f32 as the image crate expands grey to RGB (not plain v / 255 in its last
/// bit), taken from the crate itself once so the grey byte path agrees with it bit for bit.
fn grey_unit_table() -> &'static [f32; 256] {
    static TABLE: std::sync::OnceLock<[f32; 256]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let ramp = image::GrayImage::from_fn(256, 1, |x, _| image::Luma([x as u8]));
        let f = image::DynamicImage::ImageLuma8(ramp).to_rgb32f();
        std::array::from_fn(|v| f.get_pixel(v as u32, 0)[0])
    })
}

/// Planar RGB f32 of a decoded file. 8-bit RGB and grey (most survey video) are converted
/// straight from their bytes, bit for bit as `to_rgb32f` gives them, without its
/// interleaved f32 copy (a 1080p frame's 25 MB, mostly page faults); the rest go through it.
fn rgb_planes(img: &image::DynamicImage) -> PlanarRgb {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let n = w * h;
    let mut data = vec![0.0f32; 3 * n];
    let (r, rest) = data.split_at_mut(n);
    let (g, b) = rest.split_at_mut(n);
    match img {
        image::DynamicImage::ImageRgb8(px) => {
            // What the crate's RGB → RGB f32 cast does per channel.
            let unit = |v: u8| f32::from(v) / 255.0;
            for (i, p) in px.as_raw().chunks_exact(3).enumerate() {
                r[i] = unit(p[0]);
                g[i] = unit(p[1]);
                b[i] = unit(p[2]);
            }
        }
        image::DynamicImage::ImageLuma8(px) => {
            let table = grey_unit_table();
            for (i, &v) in px.as_raw().iter().enumerate() {
                let v = table[usize::from(v)];
                r[i] = v;
                g[i] = v;
                b[i] = v;
            }
        }
        other => {
            for (i, p) in other.to_rgb32f().pixels().enumerate() {
                r[i] = p[0];
                g[i] = p[1];
                b[i] = p[2];
            }
        }
    }
    PlanarRgb {
        width: w,
        height: h,
        data,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The quantiser must agree with `round` everywhere, including every f32 within a few
    /// ulps of the half-way points, where `x + 0.5` rounding would not.
    #[test]
    fn unit_to_u8_rounds_exactly_as_round() {
        let reference = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
        let mut checked = 0;
        for k in 0..=255u32 {
            let half = (k as f32 + 0.5) / 255.0;
            let mut v = half;
            for _ in 0..64 {
                v = f32::from_bits(v.to_bits() - 1);
            }
            for _ in 0..128 {
                assert_eq!(unit_to_u8(v), reference(v), "v = {v:e}");
                v = f32::from_bits(v.to_bits() + 1);
                checked += 1;
            }
        }
        for i in 0..=100_000u32 {
            let v = i as f32 / 100_000.0 * 1.2 - 0.1;
            assert_eq!(unit_to_u8(v), reference(v), "v = {v:e}");
        }
        for v in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -0.0, 1.0, 0.0] {
            assert_eq!(unit_to_u8(v), reference(v), "v = {v:e}");
        }
        assert_eq!(checked, 256 * 128);
    }

    /// The byte paths must give bit for bit what the general conversion gives, or frames
    /// would render differently by file format.
    #[test]
    fn byte_paths_match_the_general_conversion_exactly() {
        let (w, h) = (23u32, 17u32);
        let byte = |x: u32, y: u32, c: u32| ((x * 37 + y * 101 + c * 59) % 256) as u8;
        let rgb = image::RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([byte(x, y, 0), byte(x, y, 1), byte(x, y, 2)])
        });
        let grey = image::GrayImage::from_fn(w, h, |x, y| image::Luma([byte(x, y, 0)]));
        for img in [
            image::DynamicImage::ImageRgb8(rgb),
            image::DynamicImage::ImageLuma8(grey),
        ] {
            let fast = rgb_planes(&img);
            let n = (w * h) as usize;
            let slow = img.to_rgb32f();
            assert_eq!((fast.width, fast.height), (w as usize, h as usize));
            for (i, p) in slow.pixels().enumerate() {
                for c in 0..3 {
                    assert_eq!(
                        fast.data[c * n + i].to_bits(),
                        p[c].to_bits(),
                        "pixel {i} channel {c}"
                    );
                }
            }
        }
    }
}
