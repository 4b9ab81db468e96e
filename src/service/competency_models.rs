//! General competency models (report §4.6) as a use case: build one from an
//! application's trajectories (a job on the HTTP API, a command on the CLI),
//! store it with its statements, list, page, export and import them.
//!
//! Start from [`load`] (a stored model by id, or an application's latest one).

use super::ServiceError;
use crate::competency::model::CompetencyModel;
use crate::store::{JsonRecord, RecordFilter, RecordKind, Store, StoreError};

/// Status of a model (and of its statements) once its build finished.
pub const READY: &str = "ready";
/// Status while a build runs (hidden from listings; removed when the build fails).
pub const BUILDING: &str = "building";

/// Parses a stored model row.
pub fn from_record(rec: &JsonRecord) -> Result<CompetencyModel, ServiceError> {
    serde_json::from_value(rec.data.clone()).map_err(|e| {
        ServiceError::Internal(format!(
            "stored competency model {} is unreadable: {e}",
            rec.id
        ))
    })
}

/// The stored, finished model `id` of `app`, or (without `id`) the application's
/// most recent finished model. A model of another application is an invalid
/// `model_id`; an unknown id, or one whose build has not finished (or was
/// interrupted), is not found.
#[tracing::instrument(skip(store))]
pub async fn load(
    store: &Store,
    app: &str,
    id: Option<&str>,
) -> Result<CompetencyModel, ServiceError> {
    let rec = match id {
        Some(id) => {
            let rec = store
                .get_record(RecordKind::Model, id)
                .await
                .map_err(|e| not_found(e, id))?;
            if rec.app != app {
                return Err(ServiceError::field(
                    "model_id",
                    format!(
                        "competency model `{id}` belongs to application `{}`, not `{app}`",
                        rec.app
                    ),
                ));
            }
            if rec.status != READY {
                return Err(ServiceError::NotFound {
                    what: "competency model",
                    id: id.to_string(),
                });
            }
            rec
        }
        None => store
            .latest_record(RecordKind::Model, &RecordFilter::app(app).status(READY))
            .await?
            .ok_or_else(|| ServiceError::NotFound {
                what: "competency model",
                id: format!("(latest of `{app}`)"),
            })?,
    };
    from_record(&rec)
}

fn not_found(e: StoreError, id: &str) -> ServiceError {
    match e {
        StoreError::NotFound { .. } => ServiceError::NotFound {
            what: "competency model",
            id: id.to_string(),
        },
        other => other.into(),
    }
}
