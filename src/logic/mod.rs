//! Temporal logic (LTLf/SLTL): formulas, parser/printer, bit-parallel evaluation, learners, English rendering.
//!
//! (Being built; see docs/ARCHITECTURE.md.)

pub mod cli;
