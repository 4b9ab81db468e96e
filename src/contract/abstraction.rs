//! Expert-proposed abstract trajectory features (report §4.4.1): the
//! [`AbstractFeature`] description an application returns from
//! `Application::abstract_features`, and [`abstract_values`], which turns an
//! application's raw per-step values (`Application::feature_values`) into
//! discrete *levels* (0 = the first level).
//!
//! A feature is binary (levels `no`, `yes`), categorical (named levels) or
//! continuous (a raw number cut into named bands by ascending thresholds). Every
//! level has a noun phrase, so a temporal-logic formula over the levels can be
//! read as English ("contact between the ball and the forearm never happens").
//! A feature also declares the state, task and action dimensions it reads
//! ([`AbstractFeature::reads`], e.g. `state.ball_x`, `task.target_x`): their
//! number is the feature's *contextual* score.

use serde::{Deserialize, Serialize};

use super::AppError;
use super::traj::{Spec, Trajectory};

/// One level of a categorical or banded continuous feature.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Level {
    /// Short identifier, used in proposition names (`ccw`, `near`).
    pub id: String,
    /// Noun phrase for English ("the shoulder turning counter-clockwise").
    pub phrase: String,
}

/// Kind of an abstract feature.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum FeatureKind {
    /// Raw value 0 (false) or 1 (true).
    Binary,
    /// Raw value is the index of one of `levels`.
    Categorical {
        /// The levels, in index order.
        levels: Vec<Level>,
    },
    /// Raw value is a number; level `i` is the band below `thresholds[i]` (the
    /// last level: at or above the last threshold).
    Continuous {
        /// Unit of the raw value (`m`, `m/s`).
        unit: String,
        /// Ascending band limits; `levels.len() == thresholds.len() + 1`.
        thresholds: Vec<f64>,
        /// The bands, lowest first.
        levels: Vec<Level>,
    },
}

/// An expert-proposed abstract feature of a trajectory step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct AbstractFeature {
    /// Machine name (an identifier: letters, digits, `_`).
    pub name: String,
    /// Noun phrase a sentence can use ("contact between the ball and the forearm",
    /// "the distance between the hand and the ball").
    pub description: String,
    /// Binary, categorical or continuous with bands.
    #[serde(flatten)]
    pub kind: FeatureKind,
    /// The state, task and action dimensions the feature reads, as
    /// `state.NAME`, `task.NAME` or `action.NAME` (the *contextual* score is their number).
    pub reads: Vec<String>,
}

impl AbstractFeature {
    /// A binary feature.
    pub fn binary(name: &str, description: &str, reads: &[&str]) -> Self {
        Self {
            name: name.into(),
            description: description.into(),
            kind: FeatureKind::Binary,
            reads: reads.iter().map(|s| s.to_string()).collect(),
        }
    }

    /// A categorical feature with `(id, phrase)` levels.
    pub fn categorical(
        name: &str,
        description: &str,
        levels: &[(&str, &str)],
        reads: &[&str],
    ) -> Self {
        Self {
            name: name.into(),
            description: description.into(),
            kind: FeatureKind::Categorical {
                levels: levels
                    .iter()
                    .map(|(id, phrase)| Level {
                        id: id.to_string(),
                        phrase: phrase.to_string(),
                    })
                    .collect(),
            },
            reads: reads.iter().map(|s| s.to_string()).collect(),
        }
    }

    /// A continuous feature cut at `thresholds` into bands named `ids`; the
    /// phrases are generated ("the hand–ball distance below 0.05 m").
    pub fn continuous(
        name: &str,
        description: &str,
        unit: &str,
        thresholds: &[f64],
        ids: &[&str],
        reads: &[&str],
    ) -> Self {
        let u = if unit.is_empty() {
            String::new()
        } else {
            format!(" {unit}")
        };
        let levels = ids
            .iter()
            .enumerate()
            .map(|(i, id)| {
                let range = if i == 0 {
                    format!("below {}{u}", thresholds[0])
                } else if i == thresholds.len() {
                    format!("above {}{u}", thresholds[i - 1])
                } else {
                    format!("between {} and {}{u}", thresholds[i - 1], thresholds[i])
                };
                Level {
                    id: id.to_string(),
                    phrase: format!("{description} {range}"),
                }
            })
            .collect();
        Self {
            name: name.into(),
            description: description.into(),
            kind: FeatureKind::Continuous {
                unit: unit.into(),
                thresholds: thresholds.to_vec(),
                levels,
            },
            reads: reads.iter().map(|s| s.to_string()).collect(),
        }
    }

    /// Number of levels (binary: 2).
    pub fn n_levels(&self) -> usize {
        match &self.kind {
            FeatureKind::Binary => 2,
            FeatureKind::Categorical { levels } | FeatureKind::Continuous { levels, .. } => {
                levels.len()
            }
        }
    }

    /// The level of a raw value (binary: > 0.5 is level 1; categorical: the
    /// rounded index, clamped; continuous: its band). Non-finite raw values
    /// map to level 0.
    pub fn level_of(&self, raw: f64) -> u8 {
        if !raw.is_finite() {
            return 0;
        }
        match &self.kind {
            FeatureKind::Binary => u8::from(raw > 0.5),
            FeatureKind::Categorical { levels } => {
                raw.round().clamp(0.0, (levels.len().max(1) - 1) as f64) as u8
            }
            FeatureKind::Continuous { thresholds, .. } => {
                thresholds.iter().take_while(|t| raw >= **t).count() as u8
            }
        }
    }

    /// Identifier of level `l` (binary: `no`/`yes`).
    pub fn level_id(&self, l: usize) -> String {
        match &self.kind {
            FeatureKind::Binary => if l == 0 { "no" } else { "yes" }.to_string(),
            FeatureKind::Categorical { levels } | FeatureKind::Continuous { levels, .. } => levels
                .get(l)
                .map_or_else(|| l.to_string(), |v| v.id.clone()),
        }
    }

    /// Noun phrase of level `l` (binary level 1: the description; level 0: "no …").
    pub fn level_phrase(&self, l: usize) -> String {
        match &self.kind {
            FeatureKind::Binary => {
                if l == 0 {
                    format!("no {}", self.description)
                } else {
                    self.description.clone()
                }
            }
            FeatureKind::Categorical { levels } | FeatureKind::Continuous { levels, .. } => levels
                .get(l)
                .map_or_else(|| format!("{} {l}", self.description), |v| v.phrase.clone()),
        }
    }

    /// Kind as a word: `binary`, `categorical`, `continuous`.
    pub fn kind_name(&self) -> &'static str {
        match self.kind {
            FeatureKind::Binary => "binary",
            FeatureKind::Categorical { .. } => "categorical",
            FeatureKind::Continuous { .. } => "continuous",
        }
    }

    /// Number of state/task/action dimensions read (the *contextual* score).
    pub fn contextual(&self) -> usize {
        self.reads.len()
    }

    /// Checks the declaration: an identifier name, a description, levels that
    /// match the thresholds (ascending), at most 255 levels, and `reads` naming
    /// existing dimensions of `spec`, without repeats.
    pub fn validate(&self, spec: &Spec) -> Result<(), AppError> {
        let field = |m: String| AppError::field(format!("features.{}", self.name), m);
        let mut cs = self.name.chars();
        if !matches!(cs.next(), Some(c) if c.is_ascii_alphabetic() || c == '_')
            || !cs.all(|c| c.is_ascii_alphanumeric() || c == '_')
        {
            return Err(field("name must be an identifier".into()));
        }
        if self.description.trim().is_empty() {
            return Err(field("empty description".into()));
        }
        match &self.kind {
            FeatureKind::Binary => {}
            FeatureKind::Categorical { levels } => {
                if levels.len() < 2 || levels.len() > 255 {
                    return Err(field("a categorical feature needs 2–255 levels".into()));
                }
            }
            FeatureKind::Continuous {
                thresholds, levels, ..
            } => {
                if levels.len() != thresholds.len() + 1 || levels.len() > 255 {
                    return Err(field("levels must be one more than thresholds".into()));
                }
                if thresholds.windows(2).any(|w| w[0] >= w[1])
                    || thresholds.iter().any(|t| !t.is_finite())
                {
                    return Err(field("thresholds must be finite and ascending".into()));
                }
            }
        }
        for (i, r) in self.reads.iter().enumerate() {
            let (part, name) = r
                .split_once('.')
                .ok_or_else(|| field(format!("reads `{r}`: expected state.NAME")))?;
            let dims = match part {
                "state" => &spec.state,
                "task" => &spec.task,
                "action" => &spec.action,
                _ => return Err(field(format!("reads `{r}`: unknown part `{part}`"))),
            };
            if !dims.iter().any(|d| d.name == name) {
                return Err(field(format!("reads `{r}`: no such dimension")));
            }
            if self.reads[..i].contains(r) {
                return Err(field(format!("reads `{r}` twice")));
            }
        }
        Ok(())
    }
}

/// Discrete per-step levels of a trajectory: `rows[t][f]` is feature `f`'s level
/// during control step `t` (from state `t` to state `t + 1`), one row per action.
///
/// `raw` is what `Application::feature_values` returned for the trajectory; an
/// error names the application when its row count or width is wrong.
pub fn abstract_values(
    features: &[AbstractFeature],
    raw: &[Vec<f64>],
    trajectory: &Trajectory,
) -> Result<Vec<Vec<u8>>, AppError> {
    if raw.len() != trajectory.actions.len() {
        return Err(AppError::Internal(format!(
            "`{}` returned {} feature rows for {} steps",
            trajectory.app,
            raw.len(),
            trajectory.actions.len()
        )));
    }
    raw.iter()
        .map(|row| {
            if row.len() != features.len() {
                return Err(AppError::Internal(format!(
                    "`{}` returned {} feature values for {} features",
                    trajectory.app,
                    row.len(),
                    features.len()
                )));
            }
            Ok(row
                .iter()
                .zip(features)
                .map(|(x, f)| f.level_of(*x))
                .collect())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contract::Dim;

    fn spec() -> Spec {
        Spec {
            app: "t".into(),
            state: vec![Dim::new("x", "m", 0.0, 1.0, "x")],
            action: vec![Dim::new("u", "1", 0.0, 1.0, "u")],
            task: vec![Dim::new("g", "m", 0.0, 1.0, "g")],
            dt: 0.1,
            horizon: 10,
        }
    }

    #[test]
    fn levels_of_each_kind() {
        let c = AbstractFeature::continuous(
            "d",
            "the distance",
            "m",
            &[0.1, 0.5],
            &["near", "mid", "far"],
            &["state.x", "task.g"],
        );
        assert_eq!(c.level_of(0.05), 0);
        assert_eq!(c.level_of(0.1), 1);
        assert_eq!(c.level_of(0.7), 2);
        assert_eq!(c.level_phrase(1), "the distance between 0.1 and 0.5 m");
        assert_eq!(c.contextual(), 2);
        c.validate(&spec()).unwrap();
        let b = AbstractFeature::binary("on", "thrust", &["action.u"]);
        assert_eq!((b.level_of(0.0), b.level_of(1.0)), (0, 1));
        b.validate(&spec()).unwrap();
        let k = AbstractFeature::categorical("k", "k", &[("a", "A"), ("b", "B")], &[]);
        assert_eq!(k.level_of(7.0), 1);
        assert_eq!(k.level_of(f64::NAN), 0);
    }

    #[test]
    fn validate_names_the_bad_part() {
        let bad = AbstractFeature::binary("on", "thrust", &["state.nope"]);
        let e = bad.validate(&spec()).unwrap_err().to_string();
        assert!(e.contains("features.on") && e.contains("state.nope"), "{e}");
        let twice = AbstractFeature::binary("on", "thrust", &["state.x", "state.x"]);
        assert!(twice.validate(&spec()).is_err());
        let bad_name = AbstractFeature::binary("1x", "thrust", &[]);
        assert!(bad_name.validate(&spec()).is_err());
    }
}
