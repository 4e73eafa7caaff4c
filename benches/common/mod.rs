//! What the benchmarks share: medians, the project root, and where the peers' Python is.

// Each benchmark uses its own subset.
#![allow(dead_code)]

use std::path::PathBuf;

/// Median of a sample (upper median for even counts).
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The checkout's root (where `../shared` is found).
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The Python that `../shared/peers/setup.sh` made (or `MOSAICNAV_PEER_PYTHON`).
pub fn peer_python() -> PathBuf {
    std::env::var_os("MOSAICNAV_PEER_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(std::env::var_os("HOME").expect("HOME"))
                .join(".cache/mosaicnav-peers/bin/python")
        })
}
