//! Where a strategy model for predictions comes from: the `strategy_model` of a
//! stored competency model (`competency_models.data`, issue 17's document), or,
//! without one, the file `<models>/<app>/strategy.json` (what `alpaca strategies
//! build --out` writes). None when neither exists: assessments and runs then make
//! no strategy predictions and say so.

use std::sync::Arc;

use serde_json::Value;

use crate::competency::model::CompetencyModel;

use super::{ModelRegistry, ServiceError};
use crate::store::Store;
use crate::strategy::StrategyModel;

/// A strategy model and the general statements of the competency model it came from.
#[derive(Clone)]
pub struct Resolved {
    /// The strategy model (None: no strategy predictions).
    pub strategy: Option<Arc<StrategyModel>>,
    /// The competency model's statements (empty without a competency model).
    pub statements: Vec<Value>,
    /// The competency model's id, when one was used.
    pub competency_model: Option<String>,
    /// The competency model itself, when one was used (coverage of its statements).
    pub model: Option<Arc<CompetencyModel>>,
    /// The file of a shipped competency model, when that was used (not in the store).
    pub shipped_file: Option<std::path::PathBuf>,
    /// Where the strategy model came from, in words.
    pub source: String,
}

/// The strategy model file of an application, if it exists and parses (see
/// [`ModelRegistry::strategy_model_file`]).
pub fn from_file(models: &ModelRegistry, app: &str) -> Result<Option<StrategyModel>, ServiceError> {
    models.strategy_model_file(app)
}

/// The shipped competency model of an application, `models/<app>/competency.json`
/// (an export document, checked like an import), if the file exists.
pub fn shipped_competency(
    models: &ModelRegistry,
    app: &str,
) -> Result<Option<CompetencyModel>, ServiceError> {
    competency_file(&models.app_dir(app).join("competency.json"), app)
}

/// A competency model document read from `path` (checked like an import), if
/// the file exists.
pub fn competency_file(
    path: &std::path::Path,
    app: &str,
) -> Result<Option<CompetencyModel>, ServiceError> {
    if !path.exists() {
        return Ok(None);
    }
    let bad = |e: String| ServiceError::ModelUnavailable(format!("{}: {e}", path.display()));
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let m: CompetencyModel = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    m.validate().map_err(|e| bad(e.to_string()))?;
    if m.app != app {
        return Err(bad(format!("a model of `{}`", m.app)));
    }
    Ok(Some(m))
}

/// Resolves `competency_model` (an id; `field` names it in errors) or, without one,
/// the application's latest finished competency model (`service::competency_models::load`),
/// else the shipped competency model `models/<app>/competency.json` ([`shipped_competency`]),
/// else the strategy file.
pub async fn resolve(
    store: &Store,
    models: &ModelRegistry,
    app: &str,
    competency_model: Option<&str>,
    field: &str,
) -> Result<Resolved, ServiceError> {
    let loaded = match super::competency_models::load(store, app, competency_model).await {
        Ok(m) => Some(m),
        Err(ServiceError::NotFound { .. }) if competency_model.is_none() => None,
        // The shipped model is named by its id too (a run that used it resumes).
        Err(ServiceError::NotFound { .. })
            if shipped_competency(models, app)?
                .is_some_and(|m| Some(m.id.as_str()) == competency_model) =>
        {
            None
        }
        Err(ServiceError::NotFound { id, .. }) => {
            return Err(ServiceError::field(
                field,
                format!("no finished competency model `{id}`"),
            ));
        }
        Err(ServiceError::InvalidField { reason, .. }) => {
            return Err(ServiceError::field(field, reason));
        }
        Err(e) => return Err(e),
    };
    let (loaded, shipped) = match loaded {
        Some(m) => (Some(m), false),
        None => match shipped_competency(models, app)? {
            Some(m) => (Some(m), true),
            None => (None, false),
        },
    };
    if let Some(m) = loaded {
        let id = m.id.clone();
        let strategy = m.strategy_model.clone().map(Arc::new);
        let statements = m
            .statements
            .iter()
            .filter_map(|s| serde_json::to_value(s).ok())
            .collect();
        return Ok(Resolved {
            strategy,
            statements,
            competency_model: Some(id.clone()),
            model: Some(Arc::new(m)),
            shipped_file: shipped.then(|| models.app_dir(app).join("competency.json")),
            source: if shipped {
                format!(
                    "shipped competency model {id} ({}/competency.json)",
                    models.app_dir(app).display()
                )
            } else {
                format!("competency model {id}")
            },
        });
    }
    let strategy = from_file(models, app)?.map(Arc::new);
    let source = if strategy.is_some() {
        format!("{}/strategy.json", models.app_dir(app).display())
    } else {
        "none: no competency model and no strategy.json, so no strategy predictions".into()
    };
    Ok(Resolved {
        strategy,
        statements: Vec::new(),
        competency_model: None,
        model: None,
        shipped_file: None,
        source,
    })
}
