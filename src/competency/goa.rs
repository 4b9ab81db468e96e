//! Generalized Outcome Assessment (GOA), the FaMSeC outcome self-confidence factor
//! (Aitken, Israelsen, Conlon, Ahmed et al.).
//!
//! Two forms:
//! - [`goa_raw`], the scalar form on raw sample values with a threshold r*:
//!   UPM = Σ_{r_i ≥ r*} |r_i| / N, LPM = Σ_{r_i < r*} |r_i| / N;
//! - [`goa_ordinal`], the generalized form on ordered outcome bins 1..B (worst to
//!   best) with probabilities p_i and the lowest acceptable bin z*:
//!   LPM = Σ_{i<z*} (z*−i)·p_i, UPM = Σ_{i≥z*} (i−z*+1)·p_i.
//!
//! Both squash the partial moments with the logistic of the log ratio,
//! GOA = 2 / (1 + exp(−ln(UPM/LPM))) − 1, which equals (UPM − LPM)/(UPM + LPM)
//! and is computed in that stable form; GOA = 1 when LPM = 0 and −1 when UPM = 0
//! (LPM = 0 wins when both are zero: nothing fell short). The published code also
//! uses other squashings (a logistic with slope 0.3, tanh); we use this one only.
//!
//! Scores map to the [`Label`] ladder (very bad … very good).

use serde::{Deserialize, Serialize};

use super::CompetencyError;

/// Partial moments and the GOA score built from them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Goa {
    /// Upper partial moment (weight of favourable outcomes).
    pub upm: f64,
    /// Lower partial moment (weight of unfavourable outcomes).
    pub lpm: f64,
    /// The score in [−1, 1].
    pub score: f64,
}

/// The GOA squashing of the partial moments: 2/(1+exp(−ln(UPM/LPM)))−1 in its
/// stable form (UPM−LPM)/(UPM+LPM); 1 when LPM = 0, −1 when UPM = 0.
pub fn squash(upm: f64, lpm: f64) -> f64 {
    if lpm <= 0.0 {
        1.0
    } else if upm <= 0.0 {
        -1.0
    } else {
        ((upm - lpm) / (upm + lpm)).clamp(-1.0, 1.0)
    }
}

/// GOA on raw sample values with threshold `r_star` (the scalar FaMSeC form).
///
/// Errors on an empty sample or a non-finite value or threshold.
pub fn goa_raw(values: &[f64], r_star: f64) -> Result<Goa, CompetencyError> {
    if values.is_empty() {
        return Err(CompetencyError::field("samples", "no samples to assess"));
    }
    if !r_star.is_finite() {
        return Err(CompetencyError::field("threshold", "must be finite"));
    }
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(CompetencyError::field(
            format!("samples[{i}]"),
            "must be finite",
        ));
    }
    let n = values.len() as f64;
    let upm = values
        .iter()
        .filter(|&&r| r >= r_star)
        .map(|r| r.abs())
        .sum::<f64>()
        / n;
    let lpm = values
        .iter()
        .filter(|&&r| r < r_star)
        .map(|r| r.abs())
        .sum::<f64>()
        / n;
    Ok(Goa {
        upm,
        lpm,
        score: squash(upm, lpm),
    })
}

/// GOA on ordinal bins: `probs[i]` is the probability of bin i+1 (bins ordered
/// worst to best), `z_star` the 1-based lowest acceptable bin.
///
/// Probabilities must be finite, non-negative and sum to a positive value (they are
/// normalised); `z_star` must lie in 1..=B.
pub fn goa_ordinal(probs: &[f64], z_star: usize) -> Result<Goa, CompetencyError> {
    if probs.is_empty() {
        return Err(CompetencyError::field("bins", "no outcome bins"));
    }
    if z_star == 0 || z_star > probs.len() {
        return Err(CompetencyError::field(
            "z_star",
            format!("must be between 1 and {} (the number of bins)", probs.len()),
        ));
    }
    if let Some(i) = probs.iter().position(|p| !p.is_finite() || *p < 0.0) {
        return Err(CompetencyError::field(
            format!("bins[{i}]"),
            "must be a finite non-negative probability",
        ));
    }
    let total: f64 = probs.iter().sum();
    if total <= 0.0 {
        return Err(CompetencyError::field("bins", "probabilities sum to zero"));
    }
    let z = z_star as f64;
    let (mut upm, mut lpm) = (0.0, 0.0);
    for (idx, p) in probs.iter().enumerate() {
        let i = (idx + 1) as f64;
        let p = p / total;
        if idx + 1 < z_star {
            lpm += (z - i) * p;
        } else {
            upm += (i - z + 1.0) * p;
        }
    }
    Ok(Goa {
        upm,
        lpm,
        score: squash(upm, lpm),
    })
}

/// The label ladder for GOA scores.
///
/// | score          | label     |
/// |----------------|-----------|
/// | < −0.6         | very bad  |
/// | [−0.6, −0.2)   | bad       |
/// | [−0.2, 0.2]    | fair      |
/// | (0.2, 0.6]     | good      |
/// | > 0.6          | very good |
///
/// For a pass/fail outcome GOA = 2·P(success) − 1, so these cut points are
/// P(success) < 20 %, < 40 %, ≤ 60 %, ≤ 80 %, > 80 %.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, utoipa::ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Label {
    /// score < −0.6
    VeryBad,
    /// −0.6 ≤ score < −0.2
    Bad,
    /// −0.2 ≤ score ≤ 0.2
    Fair,
    /// 0.2 < score ≤ 0.6
    Good,
    /// score > 0.6
    VeryGood,
}

impl Label {
    /// The label of a GOA score (see the table on [`Label`]).
    pub fn of(score: f64) -> Label {
        if score < -0.6 {
            Label::VeryBad
        } else if score < -0.2 {
            Label::Bad
        } else if score <= 0.2 {
            Label::Fair
        } else if score <= 0.6 {
            Label::Good
        } else {
            Label::VeryGood
        }
    }

    /// English words ("very good").
    pub fn as_str(self) -> &'static str {
        match self {
            Label::VeryBad => "very bad",
            Label::Bad => "bad",
            Label::Fair => "fair",
            Label::Good => "good",
            Label::VeryGood => "very good",
        }
    }
}

impl std::fmt::Display for Label {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn x(values: &[f64]) -> f64 {
        goa_raw(values, 0.0).unwrap().score
    }

    #[test]
    fn raw_form_golden_values() {
        let tol = 1e-12;
        assert!((x(&[10.0]) - 1.0).abs() < tol);
        assert!((x(&[-10.0]) + 1.0).abs() < tol);
        assert!((x(&[-5.0, 25.0]) - 2.0 / 3.0).abs() < tol);
        assert!((x(&[-25.0, 5.0]) + 2.0 / 3.0).abs() < tol);
        assert!(x(&[-10.0, 10.0]).abs() < tol);
        assert!((x(&[-10.0, 10.0, 10.0, 10.0]) - 0.5).abs() < tol);
        assert!((x(&[10.0, -10.0, -10.0, -10.0]) + 0.5).abs() < tol);
    }

    #[test]
    fn stable_squash_equals_the_published_logistic_form() {
        for (u, l) in [(0.3_f64, 0.7_f64), (2.0, 0.01), (1e-3, 5.0), (1.0, 1.0)] {
            let published = 2.0 / (1.0 + (-(u / l).ln()).exp()) - 1.0;
            assert!((squash(u, l) - published).abs() < 1e-12, "{u} {l}");
        }
    }

    #[test]
    fn raw_form_uses_the_threshold() {
        // With r* = 12 the 10s fall short.
        let g = goa_raw(&[10.0, 20.0], 12.0).unwrap();
        assert!((g.upm - 10.0).abs() < 1e-12 && (g.lpm - 5.0).abs() < 1e-12);
        assert!((g.score - 1.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn raw_form_rejects_bad_input() {
        assert!(goa_raw(&[], 0.0).is_err());
        assert!(goa_raw(&[1.0, f64::NAN], 0.0).is_err());
        assert!(goa_raw(&[1.0], f64::INFINITY).is_err());
    }

    #[test]
    fn ordinal_form_pass_fail_is_two_p_minus_one() {
        for p in [0.0, 0.1, 0.52, 0.9, 1.0] {
            let g = goa_ordinal(&[1.0 - p, p], 2).unwrap();
            assert!(
                (g.score - (2.0 * p - 1.0)).abs() < 1e-12,
                "p={p}: {}",
                g.score
            );
        }
    }

    #[test]
    fn ordinal_form_weights_distance_from_the_acceptable_bin() {
        // Bins 1..4, z* = 3: LPM = 2·p1 + 1·p2, UPM = 1·p3 + 2·p4.
        let g = goa_ordinal(&[0.1, 0.2, 0.3, 0.4], 3).unwrap();
        assert!((g.lpm - 0.4).abs() < 1e-12);
        assert!((g.upm - 1.1).abs() < 1e-12);
        assert!((g.score - 0.7 / 1.5).abs() < 1e-12);
        // All mass acceptable → 1; all mass unacceptable → −1.
        assert_eq!(goa_ordinal(&[0.0, 0.0, 0.5, 0.5], 3).unwrap().score, 1.0);
        assert_eq!(goa_ordinal(&[0.5, 0.5, 0.0, 0.0], 3).unwrap().score, -1.0);
        // z* = 1: nothing can fall short.
        assert_eq!(goa_ordinal(&[0.9, 0.1], 1).unwrap().score, 1.0);
        // Unnormalised counts give the same score.
        let c = goa_ordinal(&[1.0, 2.0, 3.0, 4.0], 3).unwrap();
        assert!((c.score - g.score).abs() < 1e-12);
    }

    #[test]
    fn ordinal_form_rejects_bad_input() {
        assert!(goa_ordinal(&[], 1).is_err());
        assert!(goa_ordinal(&[0.5, 0.5], 0).is_err());
        assert!(goa_ordinal(&[0.5, 0.5], 3).is_err());
        assert!(goa_ordinal(&[0.5, -0.1], 1).is_err());
        assert!(goa_ordinal(&[0.0, 0.0], 1).is_err());
    }

    #[test]
    fn label_ladder() {
        assert_eq!(Label::of(-1.0), Label::VeryBad);
        assert_eq!(Label::of(-0.6), Label::Bad);
        assert_eq!(Label::of(-0.2), Label::Fair);
        assert_eq!(Label::of(0.0), Label::Fair);
        assert_eq!(Label::of(0.2), Label::Fair);
        assert_eq!(Label::of(0.21), Label::Good);
        assert_eq!(Label::of(0.6), Label::Good);
        assert_eq!(Label::of(0.61), Label::VeryGood);
        assert_eq!(Label::of(1.0), Label::VeryGood);
        assert_eq!(Label::VeryGood.to_string(), "very good");
    }
}
