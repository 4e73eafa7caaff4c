//! mosaicnav: seafloor video mosaics built on the GPU, and navigation over them using the
//! mosaic as the only map — the system of Gracias, van der Zwaan, Bernardino and
//! Santos-Victor, "Results on Underwater Mosaic-based Navigation" (OCEANS 2002), rebuilt on
//! wgpu compute shaders.
//!
//! Stages, in the direction data flows (later modules use earlier ones, never the reverse):
//! - [`input`], [`raster`]: reading user files safely (regular files only, bounded); the
//!   image family ([`raster::Image`], [`raster::ImageView`]) and image file I/O, with sizes
//!   checked from headers before decoding.
//! - [`video`]: video files as frame sequences with their timestamps, decoded by the
//!   `ffmpeg` executable through a pipe, one frame in memory at a time.
//! - [`rng`]: the one seeded generator (SplitMix64) behind every random draw: robust
//!   sampling, simulated noise, and the tests' and benchmarks' data.
//! - [`output`], [`progress`], [`parallel`]: outputs written atomically that replace only
//!   what the program wrote (README's "Safety"); progress reporting of long stages; CPU work
//!   over the cores.
//! - [`gpu`]: the one device, buffers, and one struct per compute kernel (`shaders/*.wgsl`).
//! - [`geometry`]: motion models, normalized DLT, robust estimation, refinement, the
//!   calibrated camera and floor-induced homographies (CPU, f64).
//! - [`matching`]: point selection, GPU area correlation, coarse-to-fine pairwise registration.
//! - [`mosaic`]: sequential motion, topology inference, global alignment, camera poses over
//!   the floor plane (paper section II), and the map format.
//! - [`mosaic::render`], [`mosaic::build`]: GPU warp and blend into a tiled canvas,
//!   illumination correction, and `build` (frames → map directory, [`mosaic::map`]).
//! - [`plan`]: distance transform, cost map, Dijkstra and waypoints (paper section III-B).
//! - [`control`]: image and robot-to-camera Jacobians, the servo law and auto-altitude,
//!   thruster allocation, waypoint sequencing and docking (paper section IV).
//! - [`nav`]: localization on the mosaic: tracker, map matcher with spiral search, fusion with
//!   latency compensation, the two-rate localizer (paper section III-A).
//! - [`keyframes`]: the frames of a video a map is built from (tracked, kept at a target
//!   overlap) and `build` from a video.
//! - [`localize`]: a recorded sequence localized on a map, online against offline
//!   (`mosaicnav localize`).
//! - [`mission`]: what a vehicle runs: the mission spec, the route planned before the first
//!   frame, and the loop frame → pose source → controller → thrusters, written against
//!   camera, pose-source and thruster traits (paper sections IV and V).
//! - [`sim`]: the simulator (procedural seafloor, underwater camera, ROV dynamics, surveys
//!   with ground truth), and the vehicle the mission flies in simulation: it implements the
//!   mission's camera and thrusters and scores the run against its truth. It uses the stages
//!   above; none of them uses it.
//! - [`report`]: pictures and written records of results: the planner's Fig. 3-like figure,
//!   the localization plot, and a simulated mission's trajectories and Figs. 8–10.
//! - [`serve`]: the operator's station: a local web page and JSON API over a map, where
//!   goals are clicked and planned, and a simulated mission is started and watched live
//!   (`mosaicnav serve`).
//! - [`demo`]: the paper's whole system on built-in data, from nothing to results
//!   (`mosaicnav demo`).
//!
//! Every public item carries a doc saying what it is, with units and frames; the lint below
//! keeps it so (`clippy -D warnings` turns it into an error).

#![warn(missing_docs)]

pub mod control;
pub mod demo;
pub mod geometry;
pub mod gpu;
pub mod input;
pub mod keyframes;
pub mod localize;
pub mod matching;
pub mod mission;
pub mod mosaic;
pub mod nav;
pub mod output;
pub mod parallel;
pub mod plan;
pub mod progress;
pub mod raster;
pub mod report;
pub mod rng;
pub mod serve;
pub mod sim;
pub mod video;
