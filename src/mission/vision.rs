//! The vision localizer ([`crate::nav::Localizer`]) as the mission's pose source: the one a
//! vehicle runs. It sees frames and nothing else.

use std::sync::Arc;

use super::{MissionError, PoseSource};
use crate::gpu::GpuContext;
use crate::mosaic::map::Map;
use crate::nav::{Estimate, Localizer, LocalizerConfig, LocalizerStats, MatchScheduling, Prior};
use crate::raster::GreyImage;

/// The two-rate localizer: image-to-image tracking on every frame, image-to-mosaic matching
/// at its own rate with its latency. A simulated mission is deterministic because the
/// localizer's map matches are scheduled in simulated time ([`MatchScheduling::Simulated`]):
/// a match asked for at `t` is folded in at `t + latency`, as the paper's 3 s matches were.
pub struct VisionPoseSource {
    localizer: Localizer,
    /// A failed start (a prior outside the mosaic) is reported at the next frame.
    start_error: Option<String>,
}

impl VisionPoseSource {
    /// A pose source localizing on `map` with settings `cfg`.
    pub fn new(
        ctx: Arc<GpuContext>,
        map: Arc<Map>,
        cfg: LocalizerConfig,
    ) -> Result<Self, MissionError> {
        let localizer = Localizer::new(ctx, map, cfg).map_err(|e| MissionError::Source {
            t: 0.0,
            why: e.to_string(),
        })?;
        Ok(Self {
            localizer,
            start_error: None,
        })
    }

    /// The paper's schedule: a mosaic match every 5 s, with a latency of `latency_s`
    /// simulated seconds.
    pub fn paper_config(latency_s: f64) -> LocalizerConfig {
        LocalizerConfig {
            match_every_s: 5.0,
            adaptive: false,
            scheduling: MatchScheduling::Simulated { latency_s },
            ..LocalizerConfig::default()
        }
    }

    /// The localizer's counters so far.
    pub fn stats(&self) -> LocalizerStats {
        self.localizer.stats()
    }
}

impl PoseSource for VisionPoseSource {
    fn name(&self) -> String {
        "vision (nav::Localizer: tracking + mosaic matching)".into()
    }

    fn start(&mut self, prior: &Prior) {
        self.start_error = self.localizer.start(*prior).err().map(|e| e.to_string());
    }

    fn push(&mut self, t: f64, frame: &GreyImage) -> Result<Estimate, MissionError> {
        if let Some(why) = self.start_error.take() {
            return Err(MissionError::Source { t, why });
        }
        self.localizer
            .push(t, frame)
            .map_err(|e| MissionError::Source {
                t,
                why: e.to_string(),
            })
    }
}
