//! Where a strategy model for predictions comes from: the `strategy_model` of a
//! stored competency model (`competency_models.data`, issue 17's document), or,
//! without one, the file `<models>/<app>/strategy.json` (what `alpaca strategies
//! build --out` writes). None when neither exists: assessments and runs then make
//! no strategy predictions and say so.

use std::sync::Arc;

use serde_json::Value;

use super::{ModelRegistry, ServiceError};
use crate::store::{RecordKind, Store, StoreError};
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
    /// Where the strategy model came from, in words.
    pub source: String,
}

/// The strategy model file of an application, if it exists and parses.
pub fn from_file(models: &ModelRegistry, app: &str) -> Result<Option<StrategyModel>, ServiceError> {
    let path = models.app_dir(app).join("strategy.json");
    if !path.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path)
        .map_err(|e| ServiceError::ModelUnavailable(format!("{}: {e}", path.display())))?;
    let m: StrategyModel = serde_json::from_str(&text)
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

/// Resolves `competency_model` (an id; `field` names it in errors) or, without one,
/// the application's latest stored competency model, else the strategy file.
pub async fn resolve(
    store: &Store,
    models: &ModelRegistry,
    app: &str,
    competency_model: Option<&str>,
    field: &str,
) -> Result<Resolved, ServiceError> {
    let rec = match competency_model {
        Some(id) => match store.get_record(RecordKind::Model, id).await {
            Ok(r) => Some(r),
            Err(StoreError::NotFound { .. }) => {
                return Err(ServiceError::field(
                    field,
                    format!("no competency model `{id}`"),
                ));
            }
            Err(e) => return Err(e.into()),
        },
        None => {
            store
                .latest_record(RecordKind::Model, &crate::store::RecordFilter::app(app))
                .await?
        }
    };
    if let Some(r) = rec {
        if r.app != app {
            return Err(ServiceError::field(
                field,
                format!("competency model `{}` is of `{}`, not `{app}`", r.id, r.app),
            ));
        }
        let strategy = match r.data.get("strategy_model") {
            Some(v) if !v.is_null() => Some(Arc::new(
                serde_json::from_value::<StrategyModel>(v.clone()).map_err(|e| {
                    ServiceError::field(field, format!("its strategy_model does not parse: {e}"))
                })?,
            )),
            _ => None,
        };
        let statements = r
            .data
            .get("statements")
            .and_then(Value::as_array)
            .cloned()
            .unwrap_or_default();
        return Ok(Resolved {
            strategy,
            statements,
            competency_model: Some(r.id.clone()),
            source: format!("competency model {}", r.id),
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
        source,
    })
}
