//! Conditions (report §4.5–4.6): geometric experience features generated from
//! scenes, interpretable CART decision trees over them, and the leaf statements
//! "If [condition] then [label] with [performance]".
//!
//! Start from [`FeatureMatrix::from_scenes`] (features of many scenes),
//! [`Tree::fit`] (a depth/leaf-limited tree), [`Tree::statements`] (one sentence per
//! leaf) and [`tree_svg`] (a Figure-13-style drawing). [`dataset`] turns episode
//! files (JSON lines of trajectories) into scenes and labels. Hidden experience
//! features (§4.5.2, [`learn_hidden`]) are learned from the trajectories' states
//! and actions and appended to the matrix as `Hidden 1`, `Hidden 2` ….

pub mod cli;
pub mod dataset;
mod features;
pub mod geometry;
mod hidden;
mod matrix_io;
mod statements;
mod svg;
mod synthetic;
mod tree;

pub use features::{
    BitColumns, Column, Comparisons, FeatureConfig, FeatureInfo, FeatureKind, FeatureMatrix,
    FeatureSchema, normalise_layouts,
};
pub use hidden::{
    HiddenComponent, HiddenConfig, HiddenFeatures, TrajectoryView, learn_hidden, pearson,
};
pub use matrix_io::{MatrixFormat, read_binary, write_matrix};
pub use statements::{Condition, Statement, format_quantity};
pub use svg::tree_svg;
pub use svg::{path_to, tree_svg_highlight};
pub use synthetic::{SyntheticSpec, planted_matrix};
pub use tree::{
    Criterion, LeafPerformance, Node, Performance, Split, Target, Tree, TreeParams, wilson,
};

/// Errors of the conditions module; `field` names the offending input.
#[derive(Debug, thiserror::Error)]
pub enum ConditionsError {
    /// An input field is invalid.
    #[error("invalid {field}: {message}")]
    InvalidField {
        /// The field, e.g. `max_depth`, `label`, `episodes`.
        field: String,
        /// What is wrong with it.
        message: String,
    },
    /// Reading or writing a file failed.
    #[error("{0}")]
    Io(String),
}

impl ConditionsError {
    /// Shorthand for [`ConditionsError::InvalidField`].
    pub fn field(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::InvalidField {
            field: field.into(),
            message: message.into(),
        }
    }
}
