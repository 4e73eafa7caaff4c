//! Motion models (translation ⊂ similarity ⊂ affine ⊂ projective) and the
//! weighted point correspondences they are fitted to.
//!
//! Every model is represented as a 3×3 [`Homography`](super::Homography)
//! `x_dst ~ H x_src` in pixel coordinates (x right, y down, origin at the
//! centre of the top-left pixel):
//!
//! | model       | DOF | minimal sample | H                                   |
//! |-------------|-----|----------------|-------------------------------------|
//! | translation | 2   | 1              | `[[1,0,tx],[0,1,ty],[0,0,1]]`        |
//! | similarity  | 4   | 2              | `[[a,-b,tx],[b,a,ty],[0,0,1]]`       |
//! | affine      | 6   | 3              | `[[a,b,tx],[c,d,ty],[0,0,1]]`        |
//! | projective  | 8   | 4              | general, `h33 = 1`                   |

use std::fmt;
use std::str::FromStr;

use nalgebra::Point2;
use serde::{Deserialize, Serialize};

use super::GeometryError;

/// Names accepted by [`MotionModel::from_str`], quoted in its error message.
pub const VALID_MODEL_NAMES: &str = "translation, similarity, affine, homography, projective";

/// A planar motion model. `Projective` is called "homography" in names and
/// configuration files ("projective" is accepted as an alias).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MotionModel {
    /// Pure shift, 2 DOF.
    Translation,
    /// Rotation + isotropic scale + shift, 4 DOF.
    Similarity,
    /// General linear map + shift, 6 DOF.
    Affine,
    /// Full plane projective transform, 8 DOF.
    #[serde(rename = "homography", alias = "projective")]
    Projective,
}

impl MotionModel {
    /// All models, from the most to the least constrained.
    pub const ALL: [MotionModel; 4] = [
        MotionModel::Translation,
        MotionModel::Similarity,
        MotionModel::Affine,
        MotionModel::Projective,
    ];

    /// Degrees of freedom: 2, 4, 6, 8.
    pub fn dof(self) -> usize {
        match self {
            MotionModel::Translation => 2,
            MotionModel::Similarity => 4,
            MotionModel::Affine => 6,
            MotionModel::Projective => 8,
        }
    }

    /// Minimal number of correspondences that determine the model
    /// (each gives two equations): `dof / 2` = 1, 2, 3, 4.
    pub fn min_samples(self) -> usize {
        self.dof() / 2
    }

    /// Canonical lowercase name ("translation", "similarity", "affine", "homography").
    pub fn name(self) -> &'static str {
        match self {
            MotionModel::Translation => "translation",
            MotionModel::Similarity => "similarity",
            MotionModel::Affine => "affine",
            MotionModel::Projective => "homography",
        }
    }
}

impl fmt::Display for MotionModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for MotionModel {
    type Err = GeometryError;

    /// Case-insensitive, surrounding whitespace ignored.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "translation" => Ok(MotionModel::Translation),
            "similarity" => Ok(MotionModel::Similarity),
            "affine" => Ok(MotionModel::Affine),
            "homography" | "projective" => Ok(MotionModel::Projective),
            _ => Err(GeometryError::UnknownModel {
                given: s.to_string(),
                valid: VALID_MODEL_NAMES,
            }),
        }
    }
}

/// A point match `src → dst` in pixels with a least-squares weight.
///
/// The weight multiplies the squared residual of this match in every
/// least-squares fit (`fit_model`, `refine_lm`); it must be finite and ≥ 0.
/// A zero-weight match is ignored: never sampled, scored or counted as inlier.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correspondence {
    /// The point in the source image, pixels.
    pub src: Point2<f64>,
    /// Its match in the destination image, pixels.
    pub dst: Point2<f64>,
    /// Its weight (≥ 0; 0 ignores it).
    pub weight: f64,
}

impl Correspondence {
    /// Match with the default weight 1.
    pub fn new(src: Point2<f64>, dst: Point2<f64>) -> Self {
        Self {
            src,
            dst,
            weight: 1.0,
        }
    }

    /// Match with an explicit weight.
    pub fn weighted(src: Point2<f64>, dst: Point2<f64>, weight: f64) -> Self {
        Self { src, dst, weight }
    }
}

impl Default for Correspondence {
    fn default() -> Self {
        Self::new(Point2::origin(), Point2::origin())
    }
}

/// Checks finiteness and weights and returns the number of positive-weight
/// matches, which must reach the model's minimal sample size.
pub(crate) fn validate_matches(
    model: MotionModel,
    m: &[Correspondence],
) -> Result<usize, GeometryError> {
    for (i, c) in m.iter().enumerate() {
        let coords = [
            ("src.x", c.src.x),
            ("src.y", c.src.y),
            ("dst.x", c.dst.x),
            ("dst.y", c.dst.y),
        ];
        for (what, value) in coords {
            if !value.is_finite() {
                return Err(GeometryError::NonFinite {
                    what: format!("correspondence {i} {what}"),
                    value,
                });
            }
        }
        if !(c.weight.is_finite() && c.weight >= 0.0) {
            return Err(GeometryError::InvalidWeight {
                index: i,
                weight: c.weight,
            });
        }
    }
    let got = m.iter().filter(|c| c.weight > 0.0).count();
    let needed = model.min_samples();
    if got < needed {
        return Err(GeometryError::TooFewMatches {
            model: model.name(),
            needed,
            got,
        });
    }
    Ok(got)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dof_samples_names() {
        let expect = [
            (MotionModel::Translation, 2, 1, "translation"),
            (MotionModel::Similarity, 4, 2, "similarity"),
            (MotionModel::Affine, 6, 3, "affine"),
            (MotionModel::Projective, 8, 4, "homography"),
        ];
        for (m, dof, s, name) in expect {
            assert_eq!(m.dof(), dof);
            assert_eq!(m.min_samples(), s);
            assert_eq!(m.name(), name);
            assert_eq!(m.to_string(), name);
            assert_eq!(name.parse::<MotionModel>().unwrap(), m);
        }
    }

    #[test]
    fn from_str_aliases_and_errors() {
        assert_eq!(
            "projective".parse::<MotionModel>().unwrap(),
            MotionModel::Projective
        );
        assert_eq!(
            " Affine ".parse::<MotionModel>().unwrap(),
            MotionModel::Affine
        );
        let err = "perspective".parse::<MotionModel>().unwrap_err();
        assert!(matches!(err, GeometryError::UnknownModel { .. }));
        let msg = err.to_string();
        assert!(msg.contains("perspective"), "{msg}");
        for name in [
            "translation",
            "similarity",
            "affine",
            "homography",
            "projective",
        ] {
            assert!(msg.contains(name), "{msg} lacks {name}");
        }
        assert!("".parse::<MotionModel>().is_err());
    }

    #[test]
    fn validation_errors() {
        let p = Point2::new(1.0, 2.0);
        let ok = Correspondence::new(p, p);
        assert_eq!(
            validate_matches(MotionModel::Translation, &[ok]).unwrap(),
            1
        );
        let e = validate_matches(MotionModel::Similarity, &[ok]).unwrap_err();
        assert_eq!(
            e,
            GeometryError::TooFewMatches {
                model: "similarity",
                needed: 2,
                got: 1
            }
        );
        let nan = Correspondence::new(Point2::new(f64::NAN, 0.0), p);
        assert!(matches!(
            validate_matches(MotionModel::Translation, &[nan]),
            Err(GeometryError::NonFinite { .. })
        ));
        let neg = Correspondence::weighted(p, p, -1.0);
        assert!(matches!(
            validate_matches(MotionModel::Translation, &[neg]),
            Err(GeometryError::InvalidWeight { index: 0, .. })
        ));
        let zero = Correspondence::weighted(p, p, 0.0);
        assert!(matches!(
            validate_matches(MotionModel::Translation, &[zero]),
            Err(GeometryError::TooFewMatches { got: 0, .. })
        ));
    }
}
