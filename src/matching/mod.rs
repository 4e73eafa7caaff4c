//! Matching: where do well-textured patches of image A appear in image B?
//!
//! - [`points`]: well-textured points spread over an image (GPU corner strength + cell maxima).
//! - [`initializer`]: a global rotation/scale/translation guess for pairs with no prior
//!   (Fourier–Mellin at a coarse level).
//! - [`register`]: pairwise registration coarse to fine: at each pyramid level, templates
//!   sampled through the current estimate are correlated on the GPU in small windows, and a
//!   motion model is fitted robustly on the CPU; the finest level decides.

pub mod initializer;
pub mod points;
pub mod register;

use crate::geometry::GeometryError;
use crate::gpu::GpuError;

pub use points::{PointConfig, select_points};
pub use register::{LevelReport, Registrar, Registration, RegistrationConfig};

/// Errors of the matching layer. `NotRegistered` is the honest "no answer" (textureless
/// images, no overlap, too few consistent matches): never a made-up homography.
#[derive(Debug, thiserror::Error)]
pub enum MatchError {
    /// A device error.
    #[error(transparent)]
    Gpu(#[from] GpuError),
    /// A fit or a homography check failed.
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    /// An image below the registration's smallest size.
    #[error(
        "image {which} is {width}×{height}: too small, registration needs at least {min}×{min} pixels"
    )]
    ImageTooSmall {
        /// Which image ("A" or "B").
        which: &'static str,
        /// Its width, pixels.
        width: usize,
        /// Its height, pixels.
        height: usize,
        /// The smallest side accepted, pixels.
        min: usize,
    },
    /// The prior homography is not finite or not invertible.
    #[error("bad prior homography: {reason}")]
    BadPrior {
        /// What is wrong, in words.
        reason: String,
    },
    /// No answer: no overlap, too little texture or too few consistent matches.
    #[error("not registered: {reason}")]
    NotRegistered {
        /// Why, in words with the figures.
        reason: String,
    },
}
