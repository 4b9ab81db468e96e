//! The vocabulary of the feature engine: its options ([`FeatureConfig`],
//! [`Comparisons`]) and the description of one feature column ([`FeatureInfo`],
//! [`FeatureKind`]).

use serde::{Deserialize, Serialize};

/// Which distance comparisons become binary features.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Comparisons {
    /// None.
    None,
    /// Pairs of distances that share an element (the default).
    #[default]
    Anchored,
    /// All pairs of distances (quadratic in the number of distances).
    All,
}

/// Options of the feature engine.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FeatureConfig {
    /// Which distance comparisons to generate.
    pub comparisons: Comparisons,
    /// Generate angles (bearings, headings, relative angles).
    pub angles: bool,
    /// Generate coordinates of point views.
    pub coordinates: bool,
    /// Derive `closest to` / `furthest from` elements from role groups.
    pub role_groups: bool,
    /// Drop constant and exactly duplicated columns.
    pub dedup: bool,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        Self {
            comparisons: Comparisons::Anchored,
            angles: true,
            coordinates: true,
            role_groups: true,
            dedup: true,
        }
    }
}

/// What a feature measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureKind {
    /// A non-geometric observable.
    Observable,
    /// A radius, length or magnitude.
    Size,
    /// A coordinate of a point.
    Coordinate,
    /// A distance between two views.
    Distance,
    /// An angle (bearing, heading, elevation, relative angle).
    Angle,
    /// A binary comparison between two distances.
    Comparison,
    /// A feature supplied directly as a column (synthetic data, benchmarks).
    Column,
    /// A hidden experience feature learned from the trajectories (§4.5.2).
    Hidden,
}

/// Name, unit and provenance of one feature column.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FeatureInfo {
    /// Readable, unique name, e.g. `Distance(target center, ball center)`.
    pub name: String,
    /// Unit (`m`, `deg`, an observable's unit, empty for binary features).
    pub unit: String,
    /// What it measures.
    pub kind: FeatureKind,
    /// A 0/1 feature (bit-packed) rather than a continuous one.
    pub binary: bool,
    /// For binary features: how to say it is false (`Distance(a, b) >= Distance(c, d)`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub negation: Option<String>,
    /// Names of dropped features whose column equals this one exactly.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub aliases: Vec<String>,
}

impl FeatureInfo {
    /// A continuous feature.
    pub fn continuous(name: impl Into<String>, unit: impl Into<String>, kind: FeatureKind) -> Self {
        Self {
            name: name.into(),
            unit: unit.into(),
            kind,
            binary: false,
            negation: None,
            aliases: Vec::new(),
        }
    }

    /// A binary feature; `negation` defaults to `not <name>`.
    pub fn binary(name: impl Into<String>, negation: Option<String>, kind: FeatureKind) -> Self {
        Self {
            name: name.into(),
            unit: String::new(),
            kind,
            binary: true,
            negation,
            aliases: Vec::new(),
        }
    }

    /// How to say that this binary feature is false.
    pub fn negated_name(&self) -> String {
        self.negation
            .clone()
            .unwrap_or_else(|| format!("not {}", self.name))
    }
}
