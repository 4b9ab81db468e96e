//! Competency: general statements, GOA, Surprise Index, ET-GOA, reliability mechanism.
//!
//! (Being built; see docs/ARCHITECTURE.md.)

pub mod cli;
