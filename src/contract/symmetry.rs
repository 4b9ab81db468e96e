//! Candidate behaviour symmetries (report §4.4.2, property 3 "relevant"): an
//! application names transformations of its trajectories that *might* leave the
//! agent's behaviour unchanged (a rotation of the pen, a translation of the
//! flight), and applies them ([`Application::transform_trajectory`]). The
//! strategy pipeline decides which are symmetries with a discriminator and scores
//! each abstract feature by its invariance under them.
//!
//! [`Application::transform_trajectory`]: super::Application::transform_trajectory

use serde::{Deserialize, Serialize};

/// A transformation an application offers as a possible symmetry.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct SymmetryCandidate {
    /// Identifier (`rotate_90`, `translate_xy`).
    pub name: String,
    /// What it does, in words ("rotate the pen a quarter turn counter-clockwise
    /// about the shoulder").
    pub description: String,
}

impl SymmetryCandidate {
    /// A candidate from its name and description.
    pub fn new(name: &str, description: &str) -> Self {
        Self {
            name: name.into(),
            description: description.into(),
        }
    }
}
