//! Probabilistic world models: GRU deep ensemble (epistemic), recurrent conditional VAE (aleatoric), Gaussian baseline, training and closed-loop forecasting.
//!
//! (Being built; see docs/ARCHITECTURE.md.)

pub mod cli;
