//! mosaicnav: seafloor video mosaics built on the GPU, and navigation over them using the
//! mosaic as the only map — the system of Gracias, van der Zwaan, Bernardino and
//! Santos-Victor, "Results on Underwater Mosaic-based Navigation" (OCEANS 2002), rebuilt on
//! wgpu compute shaders.
//!
//! Stages, in the direction data flows (later modules use earlier ones, never the reverse):
//! - [`gpu`]: the one device, buffers, and one struct per compute kernel (`shaders/*.wgsl`).
//! - [`raster`]: image types and file I/O.
//! - [`geometry`]: motion models, normalized DLT, robust estimation, refinement (CPU, f64).
//! - [`matching`]: point selection, GPU area correlation, coarse-to-fine pairwise registration.
//! - [`mosaic`]: sequential motion, topology inference, global alignment (paper section II).
//! - [`plan`]: distance transform, cost map, Dijkstra and waypoints (paper section III-B).
//! - [`nav`]: localization on the mosaic: tracker, map matcher with spiral search, fusion with
//!   latency compensation, the two-rate localizer (paper section III-A).
//! - [`report`]: pictures (the planner's Fig. 3-like figure).
//! - [`demo`]: the stages built so far, on built-in data (`mosaicnav demo`).
//! - [`sim`]: the simulator (procedural seafloor, underwater camera, ROV dynamics, surveys
//!   with ground truth). It uses the stages above; none of them uses it.

pub mod demo;
pub mod geometry;
pub mod gpu;
pub mod matching;
pub mod mosaic;
pub mod nav;
pub mod output;
pub mod plan;
pub mod progress;
pub mod raster;
pub mod report;
pub mod sim;
