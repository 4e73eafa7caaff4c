//! The single error type of the geometry layer.
//!
//! Every variant carries the offending values so that a message alone is
//! enough to diagnose a failed fit from a log line.

use thiserror::Error;

/// Errors returned by fitting, refinement and sanity checks.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GeometryError {
    /// Fewer usable (positive-weight) correspondences than the model's minimal sample.
    #[error("{model} needs at least {needed} correspondences with positive weight, got {got}")]
    TooFewMatches {
        model: &'static str,
        needed: usize,
        got: usize,
    },
    /// The configuration does not determine the model (coincident or collinear
    /// points, singular result, ...).
    #[error("degenerate configuration for {model}: {reason}")]
    Degenerate { model: &'static str, reason: String },
    /// A NaN or infinity in user input.
    #[error("non-finite value in {what}: {value}")]
    NonFinite { what: String, value: f64 },
    /// A correspondence weight that is negative or non-finite.
    #[error("invalid weight {weight} at correspondence {index}: weights must be finite and >= 0")]
    InvalidWeight { index: usize, weight: f64 },
    /// A motion-model name that `MotionModel::from_str` does not know.
    #[error("unknown motion model {given:?}; valid names: {valid}")]
    UnknownModel { given: String, valid: &'static str },
    /// A scalar argument or configuration field outside its valid range.
    #[error("invalid parameter {name} = {value}: {reason}")]
    InvalidParameter {
        name: &'static str,
        value: f64,
        reason: &'static str,
    },
    /// A homography that is finite but physically implausible (see `check_homography`).
    #[error("implausible homography: {reason}")]
    Implausible { reason: String },
    /// Robust fitting drew only degenerate minimal samples.
    #[error(
        "no non-degenerate minimal sample for {model} found in {attempts} draws from {candidates} correspondences"
    )]
    NoValidSample {
        model: &'static str,
        attempts: usize,
        candidates: usize,
    },
    /// A numerical routine failed to produce a result.
    #[error("numerical failure in {stage}: {reason}")]
    Numerical { stage: &'static str, reason: String },
}
