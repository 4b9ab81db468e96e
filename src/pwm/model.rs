//! The trained world model of one application: architecture ([`ModelConfig`]), the
//! three networks (GRU deep ensemble, recurrent conditional VAE, Gaussian
//! baseline), and the versioned artefact (`<name>.safetensors` weights +
//! `<name>.json` [`ModelMeta`]).

use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Tensor, nn};

use super::PwmError;
use super::data::Normalizer;
use super::nn::{StackedGru, StackedLinear};
use crate::traj::Spec;

/// Version of the artefact layout; bumped when the weights' names or shapes change.
pub const FORMAT_VERSION: u32 = 1;

/// Architecture and training hyper-parameters that shape the weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Ensemble members (deep ensemble, epistemic uncertainty).
    pub members: i64,
    /// GRU hidden size of each member.
    pub hidden: i64,
    /// GRU hidden size of the VAE's inference and generative recurrences.
    pub vae_hidden: i64,
    /// Latent dimension of z_t.
    pub latent: i64,
    /// Hidden width of the Gaussian baseline MLP.
    pub baseline_hidden: i64,
    /// Weight β of the KL term (reached at the end of the warm-up).
    pub beta: f64,
    /// Free bits: minimum KL (nats) per latent dimension before it is penalised.
    pub free_bits: f64,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            members: 5,
            hidden: 128,
            vae_hidden: 64,
            latent: 4,
            baseline_hidden: 128,
            beta: 1.0,
            free_bits: 0.05,
        }
    }
}

/// What training did (kept in the artefact's metadata).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainSummary {
    /// Training trajectories.
    pub trajectories: usize,
    /// Training transitions (steps).
    pub transitions: usize,
    /// Of which driven by the agent (the rest: random actions).
    pub agent_trajectories: usize,
    /// Epochs per phase.
    pub epochs: usize,
    /// Ensemble loss (masked MSE of normalised Δ, mean over members) per epoch.
    pub ensemble_loss: Vec<f64>,
    /// VAE loss (negative β-ELBO per step) per epoch.
    pub vae_loss: Vec<f64>,
    /// VAE KL term (nats per step, before free bits) per epoch.
    pub vae_kl: Vec<f64>,
    /// Baseline Gaussian negative log-likelihood per epoch.
    pub baseline_loss: Vec<f64>,
    /// 1-based epoch whose baseline weights were kept when a later epoch ended
    /// with a higher loss (`None`: the last epoch's weights).
    #[serde(default)]
    pub baseline_best_epoch: Option<usize>,
    /// Wall-clock seconds.
    pub wall_s: f64,
    /// Seed of data generation and training.
    pub seed: u64,
}

/// Metadata of a trained artefact (`<name>.json` next to `<name>.safetensors`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelMeta {
    /// [`FORMAT_VERSION`] of the writer.
    pub format_version: u32,
    /// Unique version string of this artefact, e.g. `pusher-stochastic-1765730000`.
    pub version: String,
    /// The application's spec at training time (dimensions are checked on load).
    pub spec: Spec,
    /// Trained on the stochastic variant of the simulator.
    pub stochastic: bool,
    /// Architecture.
    pub config: ModelConfig,
    /// Normalisation statistics of the training data.
    pub norm: Normalizer,
    /// Training record.
    pub training: TrainSummary,
    /// Creation time (Unix seconds).
    pub created_unix: u64,
    /// Post-hoc calibration maps of `p_success` (`alpaca pwm calibrate`), one per
    /// model kind and simulator variant; empty: forecasts are reported raw.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub calibration: Vec<super::calib::CalibrationMap>,
}

/// Deep ensemble of `M` GRU world models (stacked weights).
#[derive(Debug)]
pub(crate) struct Ensemble {
    pub gru: StackedGru,
    pub head: StackedLinear,
}

/// Recurrent conditional VAE: inference GRU q(z_t | s_0:t+1, a_0:t) and generative
/// GRU + head p(r_t+1 | s_0:t, a_0:t, z_t) of the residual the ensemble leaves.
#[derive(Debug)]
pub(crate) struct Vae {
    pub enc: StackedGru,
    pub enc_head: StackedLinear,
    pub dec: StackedGru,
    pub dec_h1: StackedLinear,
    pub dec_h2: StackedLinear,
}

/// Markovian Gaussian baseline: MLP(s_t, a_t, task) → mean and log-variance of Δ.
#[derive(Debug)]
pub(crate) struct Baseline {
    pub l1: StackedLinear,
    pub l2: StackedLinear,
    pub l3: StackedLinear,
}

/// All three networks in one var store.
pub(crate) struct Nets {
    pub vs: nn::VarStore,
    pub ens: Ensemble,
    pub vae: Vae,
    pub base: Baseline,
}

impl std::fmt::Debug for Nets {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Nets").finish_non_exhaustive()
    }
}

/// Clamp range of predicted log-variances (normalised units).
pub(crate) const LOGVAR_MIN: f64 = -12.0;
pub(crate) const LOGVAR_MAX: f64 = 3.0;

impl Nets {
    /// Fresh networks for `spec`, initialised from `seed` (members get different inits).
    pub fn new(spec: &Spec, cfg: &ModelConfig, seed: u64) -> Self {
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let root = vs.root();
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
        let s = spec.state.len() as i64;
        let i = s + spec.action.len() as i64 + spec.task.len() as i64;
        let (m, h, hv, z, hb) = (
            cfg.members,
            cfg.hidden,
            cfg.vae_hidden,
            cfg.latent,
            cfg.baseline_hidden,
        );
        let ens = Ensemble {
            gru: StackedGru::new(&root / "ens" / "gru", &mut rng, m, i, h),
            head: StackedLinear::new(&root / "ens" / "head", &mut rng, m, h, s),
        };
        let vae = Vae {
            enc: StackedGru::new(&root / "vae" / "enc", &mut rng, 1, i + s, hv),
            enc_head: StackedLinear::new(&root / "vae" / "enc_head", &mut rng, 1, hv, 2 * z),
            dec: StackedGru::new(&root / "vae" / "dec", &mut rng, 1, i, hv),
            dec_h1: StackedLinear::new(&root / "vae" / "dec_h1", &mut rng, 1, hv + z, hv),
            dec_h2: StackedLinear::new(&root / "vae" / "dec_h2", &mut rng, 1, hv, 2 * s),
        };
        let base = Baseline {
            l1: StackedLinear::new(&root / "base" / "l1", &mut rng, 1, i, hb),
            l2: StackedLinear::new(&root / "base" / "l2", &mut rng, 1, hb, hb),
            l3: StackedLinear::new(&root / "base" / "l3", &mut rng, 1, hb, 2 * s),
        };
        // The output head of the ensemble starts near zero so members begin at "no change".
        tch::no_grad(|| {
            let _ = ens.head.w.shallow_clone().g_mul_scalar_(0.1);
        });
        Self { vs, ens, vae, base }
    }

    /// Decoder head: `[.., Hv]` hidden and `[.., Z]` latent → (mean, logvar) of the residual.
    pub fn vae_head(&self, h: &Tensor, z: &Tensor) -> (Tensor, Tensor) {
        let hz = Tensor::cat(&[h, z], -1);
        let o = self
            .vae
            .dec_h2
            .forward(&self.vae.dec_h1.forward(&hz).tanh());
        let c = o.chunk(2, -1);
        (c[0].shallow_clone(), c[1].clamp(LOGVAR_MIN, LOGVAR_MAX))
    }

    /// Baseline: `[1, B, I]` normalised input → (mean, logvar) of normalised Δ.
    pub fn baseline(&self, x: &Tensor) -> (Tensor, Tensor) {
        let o = self
            .base
            .l3
            .forward(&self.base.l2.forward(&self.base.l1.forward(x).relu()).relu());
        let c = o.chunk(2, -1);
        (c[0].shallow_clone(), c[1].clamp(LOGVAR_MIN, LOGVAR_MAX))
    }
}

/// A trained world model: weights plus metadata.
#[derive(Debug)]
pub struct WorldModel {
    /// Metadata (spec, architecture, normalisation, training record).
    pub meta: ModelMeta,
    pub(crate) nets: Nets,
}

/// Paths of an artefact: `dir/<name>.safetensors` and `dir/<name>.json`.
pub fn artefact_paths(dir: &Path, name: &str) -> (PathBuf, PathBuf) {
    (
        dir.join(format!("{name}.safetensors")),
        dir.join(format!("{name}.json")),
    )
}

/// The default artefact name for a variant: `pwm` or `pwm-stochastic`.
pub fn artefact_name(stochastic: bool) -> &'static str {
    if stochastic { "pwm-stochastic" } else { "pwm" }
}

impl WorldModel {
    /// Writes `dir/<name>.safetensors` and `dir/<name>.json` (directories created).
    pub fn save(&self, dir: &Path, name: &str) -> Result<(), PwmError> {
        std::fs::create_dir_all(dir)
            .map_err(|e| PwmError::Io(format!("{}: {e}", dir.display())))?;
        let (w, j) = artefact_paths(dir, name);
        self.nets
            .vs
            .save(&w)
            .map_err(|e| PwmError::Io(format!("{}: {e}", w.display())))?;
        let json = serde_json::to_string_pretty(&self.meta)
            .map_err(|e| PwmError::Io(format!("metadata: {e}")))?;
        std::fs::write(&j, json).map_err(|e| PwmError::Io(format!("{}: {e}", j.display())))?;
        Ok(())
    }

    /// Loads an artefact and checks that it fits `spec` (same dimensions).
    pub fn load(dir: &Path, name: &str, spec: &Spec) -> Result<Self, PwmError> {
        let (w, j) = artefact_paths(dir, name);
        let text = std::fs::read_to_string(&j)
            .map_err(|e| PwmError::Model(format!("{}: {e}", j.display())))?;
        let meta: ModelMeta = serde_json::from_str(&text)
            .map_err(|e| PwmError::Model(format!("{}: {e}", j.display())))?;
        if meta.format_version != FORMAT_VERSION {
            return Err(PwmError::Model(format!(
                "{}: format version {} (expected {FORMAT_VERSION}); retrain with `alpaca pwm train`",
                j.display(),
                meta.format_version
            )));
        }
        let dims = |s: &Spec| (s.state.len(), s.action.len(), s.task.len());
        if meta.spec.app != spec.app || dims(&meta.spec) != dims(spec) {
            return Err(PwmError::Model(format!(
                "{}: trained for `{}` {:?}, the application is `{}` {:?}; retrain",
                j.display(),
                meta.spec.app,
                dims(&meta.spec),
                spec.app,
                dims(spec)
            )));
        }
        let mut nets = Nets::new(spec, &meta.config, 0);
        nets.vs
            .load(&w)
            .map_err(|e| PwmError::Model(format!("{}: {e}", w.display())))?;
        Ok(Self { meta, nets })
    }
}
