//! The one integration-test binary (wgpu links once). Each module is one area:
//! - `shaders`: every WGSL file parses, validates and stays within portable limits.
//! - `kernels`: every GPU kernel against its CPU twin.
//! - `raster`: image formats and depths, the adapter report and the no-adapter message.
//! - `registration`: accuracy on real data with true homographies, agreement with the peer
//!   (SIFT + MAGSAC++), real underwater pairs judged by the images themselves (the high-passed
//!   overlap's correlation, a reference every pair has), and bad input through the library
//!   and the CLI.
//! - `render`: warp and blend kernels against their twins, tiling, simulated surveys
//!   mosaicked back into their world, real sequences, and `build`'s bad input.
//! - `geotiff`: the map's GeoTIFF as GDAL reads it (size, tiles, overviews, alpha,
//!   geotransform, CRS, pixels against mosaic.png), on Earth with `--origin`, and BigTIFF.
//! - `map`: the rules a map folder must hold to load (sizes, scales, fields, JSON).
//! - `safety`: what `--force` and `demo` may replace, one writer per output, decompression
//!   bombs, truncated files, FIFOs, file outputs, numbers checked up front, and a bounded
//!   property test of every decoder and parser a user's file reaches.
//! - `illumination`: the correction against none on lamp-lit, dark and tilted simulated
//!   surveys, the short sparus runs and the real sets, by `build`'s quality figure.
//! - `sim`: the simulator's kernels against their twins, crop and area-filter rendering, survey
//!   truth against SIFT, bad survey input through the CLI.
//!
//! - `control`: the servo law's promised decay, auto-altitude, a closed-loop mission with
//!   perfect localization over a truth map, and bad mission input through the CLI.
//! - `nav`: localization on the mosaic on simulated runs with truth (accuracy, lost and found,
//!   bad input, the `localize` CLI), and real sparus frames held out of a built map against
//!   the vehicle's own navigation (poses.csv).
//! - `calibration`: OpenCV's calibration YAML and XML, written by OpenCV, and the
//!   five-coefficient undistortion against OpenCV's.
//! - `video`: builds and localization from H.264 and HEVC videos of simulated surveys against
//!   their frames, keyframes by overlap against the truth, damaged and empty videos.
//!
//! - `serve`: the operator's station: its JSON API (plans against the planner, watchers of
//!   a live mission, pause, stop, refusals, bad requests, path traversal, the default bind)
//!   and its page in headless Chromium through WebDriver.
//!
//! GPU, data and peer requirements never pass silently: see `common`.

mod calibration;
mod common;
mod control;
mod geotiff;
mod illumination;
mod kernels;
mod map;
mod mosaic;
mod nav;
mod plan;
mod raster;
mod registration;
mod render;
mod safety;
mod serve;
mod shaders;
mod sim;
mod video;
