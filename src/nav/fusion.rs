//! Fusion of the two processes: the tracker's frame-to-frame homographies cascaded over the
//! last successful mosaic match, with exact latency compensation.
//!
//! Every frame gets a [`FrameRecord`]: its time, the tracker's motion to the previous frame
//! (`h_k→k−1`) and the estimate `h_k→mosaic = h_k−1→mosaic · h_k→k−1`. A mosaic match for frame
//! `j` arrives while the camera is already at frame `k > j`; [`Fusion::anchor`] replaces frame
//! `j`'s estimate by the match and redoes the cascade `j+1 … k` from it, so the correction is
//! the one the match implies for now, not a stale one from `j`. A missing motion (tracker
//! lost) breaks the chain: frames after it stay unanchored until a match lands after the break.
//!
//! The error accumulated by tracking is measured at each match (the previous estimate of frame
//! `j` against the match, mean corner distance in mosaic pixels) and [`AdaptiveConfig`] turns
//! its growth rate into the next matching interval, which the paper suggests and leaves
//! undone: drift grows roughly linearly with the time since the last match, so the interval
//! that keeps it at `target_error_px` is `target / rate`.

use std::collections::VecDeque;

use crate::geometry::{Homography, mean_corner_error, normalize};

/// One frame of the fused history.
#[derive(Clone, Debug)]
pub struct FrameRecord {
    /// The frame's index since the localizer started.
    pub index: usize,
    /// Its time, seconds.
    pub t: f64,
    /// Tracker motion `h_k→k−1` (measured or the reused last reliable one); `None` when the
    /// tracker had nothing (first frame, lost).
    pub motion: Option<Homography>,
    /// Current estimate `h_k→mosaic`; `None` when no mosaic match reaches this frame.
    pub h: Option<Homography>,
    /// The frame whose mosaic match this estimate is cascaded from.
    pub anchor: Option<usize>,
}

/// What a mosaic match told about tracking.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AnchorReport {
    /// Mean corner distance (mosaic px) between the tracking estimate of the matched frame
    /// and the match: the error accumulated since the previous match. `None` when that frame
    /// had no estimate (initialization, after being lost).
    pub error_px: Option<f64>,
    /// Seconds between the previous anchor and the matched frame.
    pub elapsed_s: Option<f64>,
}

/// The fused history (a bounded window of recent frames).
#[derive(Clone, Debug)]
pub struct Fusion {
    records: VecDeque<FrameRecord>,
    next_index: usize,
    max_history: usize,
    frame_w: f64,
    frame_h: f64,
}

impl Fusion {
    /// `max_history`: frames kept for re-cascading (a match older than that is dropped).
    pub fn new(max_history: usize, frame_width: usize, frame_height: usize) -> Self {
        Self {
            records: VecDeque::new(),
            next_index: 0,
            max_history: max_history.max(2),
            frame_w: frame_width as f64,
            frame_h: frame_height as f64,
        }
    }

    /// Forgets all estimates (a new start); frame indices keep counting.
    pub fn reset(&mut self) {
        self.records.clear();
    }

    /// Appends frame `t` with the tracker's motion to the previous frame; returns its record.
    pub fn push(&mut self, t: f64, motion: Option<Homography>) -> &FrameRecord {
        let prev = self.records.back();
        let (h, anchor) = match (prev.and_then(|p| p.h.map(|h| (h, p.anchor))), motion) {
            (Some((hp, a)), Some(m)) => match normalize(&(hp * m)) {
                Some(h) => (Some(h), a),
                None => (None, None),
            },
            _ => (None, None),
        };
        let index = self.next_index;
        self.next_index += 1;
        self.records.push_back(FrameRecord {
            index,
            t,
            motion,
            h,
            anchor,
        });
        while self.records.len() > self.max_history {
            self.records.pop_front();
        }
        self.records.back().expect("just pushed")
    }

    /// Folds in the mosaic match `h_match` of frame `index` and re-cascades to now. `None`
    /// when that frame has left the history (the match is too old to use).
    pub fn anchor(&mut self, index: usize, h_match: &Homography) -> Option<AnchorReport> {
        let h_match = normalize(h_match)?;
        let first = self.records.front()?.index;
        let pos = index.checked_sub(first)?;
        if pos >= self.records.len() {
            return None;
        }
        let rec = &self.records[pos];
        let error_px = rec
            .h
            .map(|h| mean_corner_error(&h, &h_match, self.frame_w, self.frame_h));
        let elapsed_s = rec
            .anchor
            .and_then(|a| self.get(a))
            .map(|a| self.records[pos].t - a.t);
        let rec = &mut self.records[pos];
        rec.h = Some(h_match);
        rec.anchor = Some(index);
        for k in pos + 1..self.records.len() {
            // Results come in order, but never let an older match overwrite a newer one.
            if self.records[k].anchor.is_some_and(|a| a > index) {
                break;
            }
            let prev_h = self.records[k - 1].h;
            let rec = &mut self.records[k];
            match (prev_h, rec.motion) {
                (Some(hp), Some(m)) => {
                    rec.h = normalize(&(hp * m));
                    rec.anchor = rec.h.map(|_| index);
                }
                // The chain breaks here: later frames need a later match.
                _ => break,
            }
        }
        Some(AnchorReport {
            error_px,
            elapsed_s,
        })
    }

    /// Drops the current frame's estimate (the chain is known to be wrong): later frames stay
    /// unanchored until a match lands on or after this frame.
    pub fn break_chain(&mut self) {
        if let Some(r) = self.records.back_mut() {
            r.h = None;
            r.anchor = None;
        }
    }

    /// The newest frame's record.
    pub fn current(&self) -> Option<&FrameRecord> {
        self.records.back()
    }

    /// The record of frame `index`, `None` when it is not (or no longer) kept.
    pub fn get(&self, index: usize) -> Option<&FrameRecord> {
        let first = self.records.front()?.index;
        self.records.get(index.checked_sub(first)?)
    }
}

/// How the mosaic-matching interval adapts to the measured drift.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdaptiveConfig {
    /// Accumulated error (mosaic px, mean corner distance) to allow between matches.
    pub target_error_px: f64,
    /// Shortest interval between mosaic matches, seconds.
    pub min_interval_s: f64,
    /// Longest interval between mosaic matches, seconds.
    pub max_interval_s: f64,
    /// Largest change per match (factor), so one noisy measurement cannot swing it.
    pub max_step: f64,
}

impl Default for AdaptiveConfig {
    /// 1.5 px: half the 95th-percentile bound of 3 px, leaving the other half for the
    /// match's own error and the tracker's noise; 0.25–10 s around the paper's few seconds.
    fn default() -> Self {
        Self {
            target_error_px: 1.5,
            min_interval_s: 0.25,
            max_interval_s: 10.0,
            max_step: 2.0,
        }
    }
}

impl AdaptiveConfig {
    /// The next interval after a match measured `error_px` accumulated over `elapsed_s`.
    pub fn next_interval(&self, current_s: f64, error_px: f64, elapsed_s: f64) -> f64 {
        let step = self.max_step.max(1.0);
        let want = if !(elapsed_s > 0.0) || !error_px.is_finite() {
            current_s
        } else if !(error_px > 1e-9) {
            current_s * step
        } else {
            self.target_error_px * elapsed_s / error_px
        };
        want.clamp(current_s / step, current_s * step)
            .clamp(self.min_interval_s, self.max_interval_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::similarity;

    #[test]
    fn a_late_match_re_cascades_the_tracking_to_now() {
        let mut f = Fusion::new(100, 100, 80);
        // Truth: frame k's pixels sit 2 px right in frame k−1 (h_k→k−1); the tracker
        // measures 2.1 (drift).
        let m_meas = similarity(1.0, 0.0, 2.1, 0.0);
        f.push(0.0, None);
        assert!(f.anchor(0, &Homography::identity()).is_some());
        for k in 1..10 {
            f.push(k as f64 * 0.1, Some(m_meas));
        }
        let drifted = f.current().unwrap().h.unwrap();
        assert!((drifted[(0, 2)] - 18.9).abs() < 1e-9);
        // A match for frame 5 (computed earlier, arriving now): x = 10 exactly.
        let truth5 = similarity(1.0, 0.0, 10.0, 0.0);
        let rep = f.anchor(5, &truth5).unwrap();
        assert!((rep.error_px.unwrap() - 0.5).abs() < 1e-9, "{rep:?}");
        assert!((rep.elapsed_s.unwrap() - 0.5).abs() < 1e-9);
        let now = f.current().unwrap();
        // Re-cascaded: 10 + 4·2.1, not the stale 10 (nor the drifted 18.9).
        assert!((now.h.unwrap()[(0, 2)] - 18.4).abs() < 1e-9);
        assert_eq!(now.anchor, Some(5));
    }

    #[test]
    fn a_lost_tracker_breaks_the_chain() {
        let mut f = Fusion::new(100, 100, 80);
        f.push(0.0, None);
        f.anchor(0, &Homography::identity());
        f.push(0.1, Some(Homography::identity()));
        f.push(0.2, None);
        f.push(0.3, Some(Homography::identity()));
        assert!(f.current().unwrap().h.is_none());
        f.anchor(0, &similarity(1.0, 0.0, 1.0, 0.0));
        assert!(f.get(1).unwrap().h.is_some() && f.current().unwrap().h.is_none());
        f.anchor(2, &Homography::identity());
        assert!(f.current().unwrap().h.is_some());
        // Too old a match is dropped, not applied.
        let mut g = Fusion::new(3, 100, 80);
        for k in 0..5 {
            g.push(k as f64, None);
        }
        assert!(g.anchor(0, &Homography::identity()).is_none());
    }

    #[test]
    fn the_interval_follows_the_drift_rate() {
        let a = AdaptiveConfig::default();
        // 3 px in 2 s: 1.5 px/s, so 1 s keeps the error at 1.5 px.
        assert!((a.next_interval(2.0, 3.0, 2.0) - 1.0).abs() < 1e-12);
        // No drift: grows by at most the step.
        assert!((a.next_interval(2.0, 0.0, 2.0) - 4.0).abs() < 1e-12);
        // Huge drift: shrinks by at most the step, never below the minimum.
        assert!((a.next_interval(2.0, 100.0, 2.0) - 1.0).abs() < 1e-12);
        assert!((a.next_interval(0.3, 100.0, 2.0) - 0.25).abs() < 1e-12);
    }
}
