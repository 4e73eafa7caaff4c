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
        /// The model's name.
        model: &'static str,
        /// Its minimal sample size.
        needed: usize,
        /// Positive-weight correspondences given.
        got: usize,
    },
    /// The configuration does not determine the model (coincident or collinear
    /// points, singular result, ...).
    #[error("degenerate configuration for {model}: {reason}")]
    Degenerate {
        /// The model's name.
        model: &'static str,
        /// What is degenerate, in words.
        reason: String,
    },
    /// A NaN or infinity in user input.
    #[error("non-finite value in {what}: {value}")]
    NonFinite {
        /// What held it.
        what: String,
        /// The value.
        value: f64,
    },
    /// A correspondence weight that is negative or non-finite.
    #[error("invalid weight {weight} at correspondence {index}: weights must be finite and >= 0")]
    InvalidWeight {
        /// The correspondence's index.
        index: usize,
        /// Its weight.
        weight: f64,
    },
    /// A motion-model name that `MotionModel::from_str` does not know.
    #[error("unknown motion model {given:?}; valid names: {valid}")]
    UnknownModel {
        /// The name given.
        given: String,
        /// The valid names.
        valid: &'static str,
    },
    /// A scalar argument or configuration field outside its valid range.
    #[error("invalid parameter {name} = {value}: {reason}")]
    InvalidParameter {
        /// The parameter's name.
        name: &'static str,
        /// Its value.
        value: f64,
        /// Why it is refused.
        reason: &'static str,
    },
    /// A homography that is finite but physically implausible (see `check_homography`).
    #[error("implausible homography: {reason}")]
    Implausible {
        /// What is implausible, with the figures.
        reason: String,
    },
    /// Robust fitting drew only degenerate minimal samples.
    #[error(
        "no non-degenerate minimal sample for {model} found in {attempts} draws from {candidates} correspondences"
    )]
    NoValidSample {
        /// The model's name.
        model: &'static str,
        /// Samples drawn.
        attempts: usize,
        /// Correspondences drawn from.
        candidates: usize,
    },
    /// A numerical routine failed to produce a result.
    #[error("numerical failure in {stage}: {reason}")]
    Numerical {
        /// The routine that failed.
        stage: &'static str,
        /// Why, in words.
        reason: String,
    },
}
