//! Conditions: geometric experience features from scenes, hidden features, interpretable decision trees.
//!
//! (Being built; see docs/ARCHITECTURE.md.)

pub mod cli;
