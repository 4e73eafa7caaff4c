//! Where the stages get their grey frames ([`FrameSource`]): a slice in memory, files read on
//! demand ([`FrameFiles`]), or a build's [`FrameStore`], which keeps frames in memory up to a
//! byte budget and re-reads the rest from their files, so the memory a build needs is bounded
//! by that budget and not by the length of the dive (2,000 frames of 640 × 480 are 2.4 GB as
//! f32; a 1080p dive of 10,000 frames would be 80 GB).

use std::borrow::Cow;
use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use crate::raster::{GreyImage, RasterError};

/// Where the geometry, illumination and quality stages get their frames: in memory, or loaded
/// from files on demand so a survey of thousands of frames is never held in memory at once
/// (the sequential stage loads each frame once; non-consecutive pairs reload theirs through a
/// bounded device cache).
pub trait FrameSource {
    /// Number of frames.
    fn len(&self) -> usize;
    /// True when there is no frame.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Width and height of frame `index`, without decoding it where the format allows.
    fn size(&self, index: usize) -> Result<(usize, usize), RasterError>;
    /// Frame `index` as grey in [0, 1] (borrowed where it is held, read otherwise).
    fn load(&self, index: usize) -> Result<Cow<'_, GreyImage>, RasterError>;
}

impl FrameSource for [GreyImage] {
    fn len(&self) -> usize {
        <[GreyImage]>::len(self)
    }
    fn size(&self, index: usize) -> Result<(usize, usize), RasterError> {
        let f = &self[index];
        Ok((f.width, f.height))
    }
    fn load(&self, index: usize) -> Result<Cow<'_, GreyImage>, RasterError> {
        Ok(Cow::Borrowed(&self[index]))
    }
}

impl FrameSource for Vec<GreyImage> {
    fn len(&self) -> usize {
        self.as_slice().len()
    }
    fn size(&self, index: usize) -> Result<(usize, usize), RasterError> {
        self.as_slice().size(index)
    }
    fn load(&self, index: usize) -> Result<Cow<'_, GreyImage>, RasterError> {
        self.as_slice().load(index)
    }
}

/// Frames read from image files on demand (as grey, any format `raster` reads).
#[derive(Clone, Debug)]
pub struct FrameFiles {
    /// The frame files, in sequence order.
    pub paths: Vec<PathBuf>,
}

impl FrameSource for FrameFiles {
    fn len(&self) -> usize {
        self.paths.len()
    }
    fn size(&self, index: usize) -> Result<(usize, usize), RasterError> {
        let path = &self.paths[index];
        match image::image_dimensions(path) {
            Ok((w, h)) => Ok((w as usize, h as usize)),
            // Formats whose header the image crate cannot size without decoding (and
            // unreadable files, which then report their own error): decode.
            Err(_) => {
                let f = crate::raster::load_grey(path)?;
                Ok((f.width, f.height))
            }
        }
    }
    fn load(&self, index: usize) -> Result<Cow<'_, GreyImage>, RasterError> {
        Ok(Cow::Owned(crate::raster::load_grey(&self.paths[index])?))
    }
}

/// A build's grey frames, all of one size: those decoded in the load stage while they fitted
/// its budget stay in memory; the others are read from their files again when asked for,
/// through a cache of the most recently used (consecutive pairs, and the pairs of one frame,
/// come together, so most of a stage's requests hit it).
pub struct FrameStore {
    paths: Vec<PathBuf>,
    width: usize,
    height: usize,
    kept: Vec<Option<GreyImage>>,
    recent: Mutex<VecDeque<(usize, Arc<GreyImage>)>>,
    recent_capacity: usize,
    /// The most bytes the cache of re-read frames has held at once (for `build`'s report
    /// and the test that holds it to its budget).
    recent_peak_bytes: AtomicUsize,
}

impl FrameStore {
    /// `kept[k]`: frame k if it is kept in memory (`kept` as long as `paths`, every frame
    /// `width` × `height`); `recent_bytes`: the cache of re-read frames, at most.
    pub fn new(
        paths: Vec<PathBuf>,
        kept: Vec<Option<GreyImage>>,
        width: usize,
        height: usize,
        recent_bytes: usize,
    ) -> Self {
        debug_assert_eq!(paths.len(), kept.len());
        let frame_bytes = (width * height * std::mem::size_of::<f32>()).max(1);
        Self {
            paths,
            width,
            height,
            kept,
            recent: Mutex::new(VecDeque::new()),
            recent_capacity: (recent_bytes / frame_bytes).max(2),
            recent_peak_bytes: AtomicUsize::new(0),
        }
    }

    /// Bytes of the frames held in memory for good.
    pub fn kept_bytes(&self) -> usize {
        self.kept
            .iter()
            .flatten()
            .map(|f| f.data.len() * std::mem::size_of::<f32>())
            .sum()
    }

    /// The most bytes the cache of re-read frames has held at once: at most the budget, or
    /// two frames where the budget holds fewer (a pair must fit).
    pub fn recent_peak_bytes(&self) -> usize {
        self.recent_peak_bytes.load(Ordering::Relaxed)
    }

    /// Frames held in memory for good (the rest are re-read).
    pub fn kept_count(&self) -> usize {
        self.kept.iter().filter(|k| k.is_some()).count()
    }

    fn recent(&self) -> std::sync::MutexGuard<'_, VecDeque<(usize, Arc<GreyImage>)>> {
        // A panic elsewhere while holding the lock leaves the cache consistent (entries are
        // whole frames), so a poisoned lock is used as it is.
        self.recent.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl FrameSource for FrameStore {
    fn len(&self) -> usize {
        self.paths.len()
    }
    fn size(&self, _index: usize) -> Result<(usize, usize), RasterError> {
        Ok((self.width, self.height))
    }
    fn load(&self, index: usize) -> Result<Cow<'_, GreyImage>, RasterError> {
        if let Some(frame) = &self.kept[index] {
            return Ok(Cow::Borrowed(frame));
        }
        {
            let mut recent = self.recent();
            if let Some(at) = recent.iter().position(|(k, _)| *k == index) {
                let entry = recent.remove(at).expect("position is in range");
                let frame = GreyImage::clone(&entry.1);
                recent.push_back(entry);
                return Ok(Cow::Owned(frame));
            }
        }
        // Decoded outside the lock: the stages ask from several threads.
        let path = &self.paths[index];
        let frame = crate::raster::load_grey(path)?;
        if (frame.width, frame.height) != (self.width, self.height) {
            return Err(RasterError::Changed {
                path: path.clone(),
                width: frame.width,
                height: frame.height,
                expected_w: self.width,
                expected_h: self.height,
            });
        }
        let mut recent = self.recent();
        if !recent.iter().any(|(k, _)| *k == index) {
            if recent.len() >= self.recent_capacity {
                recent.pop_front();
            }
            recent.push_back((index, Arc::new(frame.clone())));
            let held = recent
                .iter()
                .map(|(_, f)| f.data.len() * std::mem::size_of::<f32>())
                .sum();
            self.recent_peak_bytes.fetch_max(held, Ordering::Relaxed);
        }
        Ok(Cow::Owned(frame))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_frames(dir: &std::path::Path, n: usize) -> Vec<PathBuf> {
        (0..n)
            .map(|k| {
                let data: Vec<f32> = (0..12 * 8)
                    .map(|p| ((p * 7 + k * 13) % 256) as f32 / 255.0)
                    .collect();
                let img = GreyImage::new(12, 8, data).unwrap();
                let path = dir.join(format!("f{k}.png"));
                img.save_png(&path).unwrap();
                path
            })
            .collect()
    }

    #[test]
    fn a_store_gives_kept_and_re_read_frames_alike_and_refuses_a_frame_that_changed_size() {
        let dir =
            std::env::temp_dir().join(format!("mosaicnav-frame-store-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let paths = write_frames(&dir, 5);
        let files = FrameFiles {
            paths: paths.clone(),
        };
        let decoded: Vec<GreyImage> = (0..5)
            .map(|k| files.load(k).unwrap().into_owned())
            .collect();
        // Frames 0 and 1 kept; 2, 3, 4 re-read through a cache of two frames, so asking for
        // them in turn evicts and re-reads.
        let kept = (0..5)
            .map(|k| (k < 2).then(|| decoded[k].clone()))
            .collect();
        let store = FrameStore::new(paths.clone(), kept, 12, 8, 2 * 12 * 8 * 4);
        assert_eq!(store.kept_count(), 2);
        for round in 0..2 {
            for k in [0, 2, 3, 4, 2, 1, 4] {
                assert_eq!(
                    store.load(k).unwrap().as_ref(),
                    &decoded[k],
                    "frame {k}, round {round}"
                );
            }
        }
        assert_eq!(
            store.recent().len(),
            2,
            "the cache holds at most its capacity"
        );
        // A file replaced by one of another size is an error, not a wrongly sized frame.
        let other = GreyImage::filled(6, 4, 0.5);
        other.save_png(&paths[3]).unwrap();
        store.recent().clear();
        assert!(matches!(
            store.load(3),
            Err(RasterError::Changed {
                width: 6,
                height: 4,
                ..
            })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
