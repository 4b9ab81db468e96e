//! The one model registry of a process ([`ModelRegistry`]): where trained artefacts
//! live (`models.dir` in the settings, default `models/`), the world models loaded
//! from there (one cache, one mutex type), the ET-GOA calibration file, and the
//! versioned install that the HTTP training job and `alpaca pwm train` share.
//!
//! Layout under the models directory:
//! `<app>/pwm[-stochastic].{safetensors,json}` (the served world model),
//! `<app>/versions/<version>/pwm[-stochastic].*` (every installed version),
//! `<app>/etgoa-calibration.json` (the ET-GOA spread–skill calibration).
//!
//! **Many nodes** (issue 23): the artefacts live in one models directory shared
//! by every node (a volume); the served *version* lives in the database
//! (`served_models`). A registry given the store ([`ModelRegistry::share`])
//! records each install there (and announces it on the event log, topic
//! `apps/{app}/world-models`, kind `installed`); on a cluster node (`cluster.role`
//! `api` or `worker`) the registry also *pins* what the database says
//! ([`ModelRegistry::sync_served`], polled by [`run_sync`]): it loads
//! `<app>/versions/<version>/` and drops a cached model whose version is no longer
//! the served one, so a model installed on one node becomes the served version on
//! every node. A single `all` node does not pin: its served files stay what it
//! serves (so `alpaca pwm train` writing them still takes effect at once).

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

use parking_lot::Mutex;

use super::ServiceError;
use crate::app::Application;
use crate::competency::Calibration;
use crate::config::Settings;
use crate::pwm::{Forecaster, PwmError, WorldModel, artefact_paths};
use crate::store::Store;
use crate::traj::Spec;

/// A loaded world-model forecaster shared by every user (assessments, forecasts,
/// live sessions): `tch` tensors are `!Sync`, so one forecast runs at a time.
pub type SharedForecaster = Arc<Mutex<Forecaster>>;

/// Modification times of a served artefact's two files.
type ServedStamp = (Option<std::time::SystemTime>, Option<std::time::SystemTime>);

/// Trained artefacts: directory, loaded world models, calibration, installs.
pub struct ModelRegistry {
    dir: PathBuf,
    forecasters: Mutex<HashMap<(String, bool), SharedForecaster>>,
    /// The served files' stamps when each cached model was loaded.
    stamps: Mutex<HashMap<(String, bool), ServedStamp>>,
    /// The trainings in progress (one per application and variant).
    pub training: Arc<TrainingSlots>,
    /// The shared store installs are recorded in ([`ModelRegistry::share`]).
    shared: OnceLock<Store>,
    /// Whether the database's served versions are pinned (cluster nodes).
    pin: AtomicBool,
    /// `(app, stochastic)` → the served version the database names.
    pinned: Mutex<HashMap<(String, bool), String>>,
}

impl ModelRegistry {
    /// The strategy model file of an application, `<models>/<app>/strategy.json`
    /// (what `alpaca strategies build --out` writes), if it exists and parses.
    pub fn strategy_model_file(
        &self,
        app: &str,
    ) -> Result<Option<crate::strategy::StrategyModel>, ServiceError> {
        let path = self.app_dir(app).join("strategy.json");
        if !path.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path)
            .map_err(|e| ServiceError::ModelUnavailable(format!("{}: {e}", path.display())))?;
        let m: crate::strategy::StrategyModel = serde_json::from_str(&text)
            .map_err(|e| ServiceError::ModelUnavailable(format!("{}: {e}", path.display())))?;
        if m.app != app {
            return Err(ServiceError::ModelUnavailable(format!(
                "{} is a model of `{}`",
                path.display(),
                m.app
            )));
        }
        Ok(Some(m))
    }

    /// A registry over `dir`.
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self {
            dir: dir.into(),
            forecasters: Mutex::new(HashMap::new()),
            stamps: Mutex::new(HashMap::new()),
            training: Arc::default(),
            shared: OnceLock::new(),
            pin: AtomicBool::new(false),
            pinned: Mutex::new(HashMap::new()),
        }
    }

    /// Records installs in `store` from now on and, with `pin` (cluster nodes),
    /// serves the versions the database names ([`ModelRegistry::sync_served`]).
    /// Only the first call's store counts.
    pub fn share(&self, store: Store, pin: bool) {
        let _ = self.shared.set(store);
        self.pin.store(pin, Ordering::SeqCst);
    }

    /// Reads the served versions from the database and pins them (no-op unless
    /// pinning): a changed version drops the cached model, so the next forecast
    /// loads it. Answers how many pins changed.
    pub async fn sync_served(&self) -> Result<usize, ServiceError> {
        let Some(store) = self.shared.get() else {
            return Ok(0);
        };
        if !self.pin.load(Ordering::SeqCst) {
            return Ok(0);
        }
        let rows = store.served_models().await?;
        let mut changed = Vec::new();
        {
            let mut pinned = self.pinned.lock();
            for r in rows {
                let stochastic = match r.artefact.as_str() {
                    a if a == crate::pwm::artefact_name(true) => true,
                    a if a == crate::pwm::artefact_name(false) => false,
                    _ => continue,
                };
                let key = (r.app, stochastic);
                if pinned.get(&key) != Some(&r.version) {
                    pinned.insert(key.clone(), r.version);
                    changed.push(key);
                }
            }
        }
        for (app, stochastic) in &changed {
            let version = self.pinned_version(app, *stochastic).unwrap_or_default();
            if self.served_dir(app, *stochastic) == self.app_dir(app) {
                // Said once per change, not on every forecast.
                tracing::warn!(app = %app, version = %version, "the served version's files are not in this node's models directory (is it the shared one?); serving <app>/ until they are");
            } else {
                tracing::info!(app = %app, stochastic, version = %version, "served world-model version changed; reloading on next use");
            }
            self.invalidate(app, *stochastic);
        }
        Ok(changed.len())
    }

    /// The served version the database pins for `(app, stochastic)`, if any.
    pub fn pinned_version(&self, app: &str, stochastic: bool) -> Option<String> {
        self.pinned
            .lock()
            .get(&(app.to_string(), stochastic))
            .cloned()
    }

    /// The directory the served artefact of `(app, stochastic)` is read from:
    /// the pinned version's when it exists there, else `<app>/`.
    fn served_dir(&self, app: &str, stochastic: bool) -> PathBuf {
        if let Some(v) = self.pinned_version(app, stochastic) {
            let vdir = self.app_dir(app).join("versions").join(&v);
            let (_, j) = artefact_paths(&vdir, crate::pwm::artefact_name(stochastic));
            if j.exists() {
                return vdir;
            }
        }
        self.app_dir(app)
    }

    /// The registry of a server: `settings.models.dir`.
    pub fn from_settings(settings: &Settings) -> Self {
        Self::new(settings.models.dir.clone())
    }

    /// The models directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The directory of one application's artefacts.
    pub fn app_dir(&self, app: &str) -> PathBuf {
        self.dir.join(app)
    }

    /// The served world model of `(app, stochastic)`, loaded on first use and then
    /// shared. Blocking (reads and parses the artefact): call it off the executor.
    #[tracing::instrument(skip(self, app), fields(app = %app.spec().app))]
    pub fn forecaster(
        &self,
        app: Arc<dyn Application>,
        stochastic: bool,
    ) -> Result<SharedForecaster, ServiceError> {
        let key = (app.spec().app.clone(), stochastic);
        // Many nodes, one shared models directory (issue 23): a version another
        // node installed replaced the served files, so their stamp changed and
        // the cached copy is dropped here.
        let dir = self.served_dir(&key.0, stochastic);
        let stamp = served_stamp(&dir, stochastic);
        let pinned = Some(dir).filter(|d| *d != self.app_dir(&key.0));
        let mut map = self.forecasters.lock();
        if let Some(f) = map.get(&key) {
            if self.stamps.lock().get(&key) == Some(&stamp) {
                return Ok(f.clone());
            }
            map.remove(&key);
        }
        let loaded = match &pinned {
            // The database's version (cluster nodes): exactly that artefact.
            Some(vdir) => WorldModel::load(vdir, crate::pwm::artefact_name(stochastic), app.spec())
                .and_then(|m| Forecaster::new(app, m)),
            None => Forecaster::load_default(app, &self.dir, stochastic),
        };
        let f = loaded.map_err(|e| match e {
            PwmError::Invalid(..) | PwmError::Model(_) => {
                ServiceError::ModelUnavailable(format!("world model unavailable: {e}"))
            }
            other => other.into(),
        })?;
        let f = Arc::new(Mutex::new(f));
        self.stamps.lock().insert(key.clone(), stamp);
        map.insert(key, f.clone());
        Ok(f)
    }

    /// Drops the loaded model of `(app, stochastic)` (a new version was installed):
    /// the next user loads the artefact again; forecasts in flight finish with the
    /// old model.
    pub fn invalidate(&self, app: &str, stochastic: bool) {
        self.forecasters
            .lock()
            .remove(&(app.to_string(), stochastic));
    }

    /// The stored ET-GOA calibration of `spec`'s application when it exists, parses
    /// and fits the spec (an unreadable one is logged and ignored).
    pub fn calibration(&self, spec: &Spec) -> Option<Calibration> {
        let path = Calibration::default_path(&self.dir, &spec.app);
        if !path.exists() {
            return None;
        }
        Calibration::read(&path)
            .map_err(
                |e| tracing::warn!(error = %format!("{e:#}"), "ignoring the ET-GOA calibration"),
            )
            .ok()
            .filter(|c| {
                c.app == spec.app && c.model_error.iter().all(|r| r.len() == spec.state.len())
            })
    }

    /// The metadata JSON of the served world model of `(app, stochastic)`, if any.
    pub fn served_meta(&self, app: &str, stochastic: bool) -> Option<serde_json::Value> {
        let (_, json) = artefact_paths(
            &self.served_dir(app, stochastic),
            crate::pwm::artefact_name(stochastic),
        );
        std::fs::read_to_string(json)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
    }

    /// Writes `model` as version `<app>/versions/<version>/<name>.*`, installs it as
    /// the served `<app>/<name>.*` (each file copied to a temporary name, then
    /// renamed over the old one, so a reader never sees half a file) and drops the
    /// cached copy; with a shared store, records the version as the served one
    /// (every cluster node then serves it) and announces it on the event log.
    /// Returns the version directory.
    #[tracing::instrument(skip(self, model), fields(version = %model.meta.version))]
    pub fn install(
        &self,
        app: &str,
        stochastic: bool,
        model: &WorldModel,
    ) -> Result<PathBuf, ServiceError> {
        let name = crate::pwm::artefact_name(stochastic);
        let app_dir = self.app_dir(app);
        let vdir = app_dir.join("versions").join(&model.meta.version);
        model.save(&vdir, name)?;
        let (vw, vj) = artefact_paths(&vdir, name);
        let (dw, dj) = artefact_paths(&app_dir, name);
        let io =
            |p: &Path, e: std::io::Error| ServiceError::Internal(format!("{}: {e}", p.display()));
        for (from, to) in [(&vw, &dw), (&vj, &dj)] {
            let tmp = to.with_extension("installing");
            std::fs::copy(from, &tmp).map_err(|e| io(&tmp, e))?;
            std::fs::rename(&tmp, to).map_err(|e| io(to, e))?;
        }
        if self.pin.load(Ordering::SeqCst) {
            self.pinned
                .lock()
                .insert((app.to_string(), stochastic), model.meta.version.clone());
        }
        self.invalidate(app, stochastic);
        if let Some(store) = self.shared.get() {
            self.record_install(store, app, name, &model.meta.version)?;
        }
        Ok(vdir)
    }

    /// Writes the served version to the database and the `installed` event to the
    /// log. `install` is blocking and may be called from any thread: the writes run
    /// on a short-lived thread of their own on the current runtime.
    fn record_install(
        &self,
        store: &Store,
        app: &str,
        artefact: &str,
        version: &str,
    ) -> Result<(), ServiceError> {
        let Ok(rt) = tokio::runtime::Handle::try_current() else {
            return Ok(());
        };
        let node = crate::store::node_name();
        std::thread::scope(|sc| {
            sc.spawn(|| {
                rt.block_on(async {
                    store
                        .set_served_model(app, artefact, version, &node)
                        .await?;
                    let data = serde_json::json!({"app": app, "artefact": artefact,
                                                  "version": version, "node": node});
                    store
                        .append_event(
                            &format!("apps/{app}/world-models"),
                            "installed",
                            &data,
                            &node,
                        )
                        .await?;
                    Ok::<(), crate::store::StoreError>(())
                })
            })
            .join()
            .map_err(|_| ServiceError::Internal("recording an install panicked".into()))?
            .map_err(ServiceError::from)
        })
    }
}

/// The modification times (weights, metadata) of the artefact of variant
/// `stochastic` in `dir`, `None` where a file is missing: what identifies the
/// served version on disk.
fn served_stamp(dir: &Path, stochastic: bool) -> ServedStamp {
    let (w, j) = artefact_paths(dir, crate::pwm::artefact_name(stochastic));
    let m = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    (m(&w), m(&j))
}

/// Pins the database's served versions every `period` until `shutdown` turns true
/// (cluster nodes; [`ModelRegistry::sync_served`]). Errors are logged.
pub async fn run_sync(
    models: Arc<ModelRegistry>,
    period: std::time::Duration,
    mut shutdown: tokio::sync::watch::Receiver<bool>,
) {
    loop {
        if let Err(e) = models.sync_served().await {
            tracing::warn!(error = %e, "reading the served model versions failed");
        }
        tokio::select! {
            _ = tokio::time::sleep(period) => {}
            _ = shutdown.changed() => {}
        }
        if *shutdown.borrow() {
            return;
        }
    }
}

/// The (application, stochastic) pairs with a training in progress.
#[derive(Default)]
pub struct TrainingSlots(Mutex<HashSet<(String, bool)>>);

/// The right to train `(app, stochastic)`; released when dropped, however the
/// training ends.
pub struct TrainingClaim {
    slots: Arc<TrainingSlots>,
    key: (String, bool),
}

impl Drop for TrainingClaim {
    fn drop(&mut self) {
        self.slots.0.lock().remove(&self.key);
    }
}

impl TrainingSlots {
    /// Claims `(app, stochastic)`, or a conflict when a training of it is running.
    pub fn claim(
        self: &Arc<Self>,
        app: &str,
        stochastic: bool,
    ) -> Result<TrainingClaim, ServiceError> {
        let key = (app.to_string(), stochastic);
        if !self.0.lock().insert(key.clone()) {
            return Err(ServiceError::Conflict(format!(
                "a training job for `{app}` ({}) is already running",
                if stochastic {
                    "stochastic"
                } else {
                    "deterministic"
                }
            )));
        }
        Ok(TrainingClaim {
            slots: self.clone(),
            key,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_version_installed_by_another_node_replaces_the_cached_model() {
        let dir = tempfile::tempdir().unwrap();
        let app_dir = dir.path().join("pusher");
        std::fs::create_dir_all(&app_dir).unwrap();
        for f in ["pwm-stochastic.json", "pwm-stochastic.safetensors"] {
            std::fs::copy(Path::new("models/pusher").join(f), app_dir.join(f)).unwrap();
        }
        let app = crate::app::get("pusher").unwrap();
        let node_b = ModelRegistry::new(dir.path());
        let a = node_b.forecaster(app.clone(), true).unwrap();
        let again = node_b.forecaster(app.clone(), true).unwrap();
        assert!(
            Arc::ptr_eq(&a, &again),
            "cached while the files are unchanged"
        );
        // "Node A" installs: the served metadata file is replaced (temp + rename).
        let json = app_dir.join("pwm-stochastic.json");
        let tmp = app_dir.join("pwm-stochastic.installing");
        std::fs::copy(&json, &tmp).unwrap();
        let later = std::time::SystemTime::now() + std::time::Duration::from_secs(5);
        std::fs::File::options()
            .write(true)
            .open(&tmp)
            .unwrap()
            .set_modified(later)
            .unwrap();
        std::fs::rename(&tmp, &json).unwrap();
        let after = node_b.forecaster(app, true).unwrap();
        assert!(
            !Arc::ptr_eq(&a, &after),
            "reloaded after another node's install"
        );
    }
}
