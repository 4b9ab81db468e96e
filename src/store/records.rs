//! Generic JSON documents: competency models, statements and assessments share one
//! column layout (`id, app, model_id, run_id, trajectory_id, status, data,
//! created_at, updated_at`), so one set of helpers serves all three. The owning
//! modules (`competency`, `vv`) decide what `data` holds; the links are foreign keys
//! (a statement dies with its model, an assessment with its trajectory or run).
//!
//! ```ignore
//! let id = store.insert_record(RecordKind::Statement, NewRecord::new("pusher", &doc).model(&model_id)).await?;
//! let all = store.list_records(RecordKind::Statement, &RecordFilter::app("pusher").model(&model_id), 100).await?;
//! ```

use serde::Serialize;
use serde_json::Value;

use super::backend::Affected;
use super::{DbRow, Store, StoreError, StoreResult, new_id, now_micros, rfc3339};

/// Which table a record lives in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RecordKind {
    /// `competency_models` (`model_id` = the model it was rebuilt from, if any).
    Model,
    /// `statements` (`model_id` = the model that produced it).
    Statement,
    /// `assessments` (`model_id`, `trajectory_id`, `run_id` as applicable).
    Assessment,
    /// `strategy_models` (strategy builds, `service::strategies`; no links).
    StrategyModel,
}

impl RecordKind {
    fn table(self) -> &'static str {
        match self {
            RecordKind::Model => "competency_models",
            RecordKind::Statement => "statements",
            RecordKind::Assessment => "assessments",
            RecordKind::StrategyModel => "strategy_models",
        }
    }
    fn what(self) -> &'static str {
        match self {
            RecordKind::Model => "competency model",
            RecordKind::Statement => "statement",
            RecordKind::Assessment => "assessment",
            RecordKind::StrategyModel => "strategy model",
        }
    }
}

/// A record to insert (builder style: `NewRecord::new(app, &data).model(id)`).
#[derive(Clone, Debug)]
pub struct NewRecord<'a> {
    /// Application id.
    pub app: &'a str,
    /// Linked competency model.
    pub model_id: Option<&'a str>,
    /// Linked run.
    pub run_id: Option<&'a str>,
    /// Linked trajectory.
    pub trajectory_id: Option<&'a str>,
    /// Status (default `ready`).
    pub status: &'a str,
    /// The document.
    pub data: &'a Value,
    /// Explicit id (default: a fresh UUID).
    pub id: Option<&'a str>,
}

impl<'a> NewRecord<'a> {
    /// A record of `app` holding `data`, status `ready`, no links.
    pub fn new(app: &'a str, data: &'a Value) -> Self {
        NewRecord {
            app,
            model_id: None,
            run_id: None,
            trajectory_id: None,
            status: "ready",
            data,
            id: None,
        }
    }
    /// Links a competency model.
    pub fn model(mut self, id: &'a str) -> Self {
        self.model_id = Some(id);
        self
    }
    /// Links a run.
    pub fn run(mut self, id: &'a str) -> Self {
        self.run_id = Some(id);
        self
    }
    /// Links a trajectory.
    pub fn trajectory(mut self, id: &'a str) -> Self {
        self.trajectory_id = Some(id);
        self
    }
    /// Sets the status.
    pub fn status(mut self, status: &'a str) -> Self {
        self.status = status;
        self
    }
    /// Uses this id instead of a fresh one.
    pub fn with_id(mut self, id: &'a str) -> Self {
        self.id = Some(id);
        self
    }
}

/// A stored record.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct JsonRecord {
    /// Store id.
    pub id: String,
    /// Application id.
    pub app: String,
    /// Linked competency model.
    pub model_id: Option<String>,
    /// Linked run.
    pub run_id: Option<String>,
    /// Linked trajectory.
    pub trajectory_id: Option<String>,
    /// Status.
    pub status: String,
    /// The document.
    #[schema(value_type = Object)]
    pub data: Value,
    /// Created (RFC 3339).
    pub created_at: String,
    /// Last updated (RFC 3339).
    pub updated_at: String,
}

/// Filter for [`Store::list_records`]; unset fields match everything.
#[derive(Clone, Debug, Default)]
pub struct RecordFilter<'a> {
    /// Application id.
    pub app: Option<&'a str>,
    /// Linked model.
    pub model_id: Option<&'a str>,
    /// Linked run.
    pub run_id: Option<&'a str>,
    /// Linked trajectory.
    pub trajectory_id: Option<&'a str>,
    /// Status.
    pub status: Option<&'a str>,
}

impl<'a> RecordFilter<'a> {
    /// Records of one application.
    pub fn app(app: &'a str) -> Self {
        RecordFilter {
            app: Some(app),
            ..Default::default()
        }
    }
    /// Also filter by model.
    pub fn model(mut self, id: &'a str) -> Self {
        self.model_id = Some(id);
        self
    }
    /// Also filter by run.
    pub fn run(mut self, id: &'a str) -> Self {
        self.run_id = Some(id);
        self
    }
    /// Also filter by trajectory.
    pub fn trajectory(mut self, id: &'a str) -> Self {
        self.trajectory_id = Some(id);
        self
    }
    /// Also filter by status.
    pub fn status(mut self, s: &'a str) -> Self {
        self.status = Some(s);
        self
    }
}

fn row_to_record(r: &DbRow) -> StoreResult<JsonRecord> {
    Ok(JsonRecord {
        id: r.try_get("id")?,
        app: r.try_get("app")?,
        model_id: r.try_get("model_id")?,
        run_id: r.try_get("run_id")?,
        trajectory_id: r.try_get("trajectory_id")?,
        status: r.try_get("status")?,
        data: serde_json::from_str(&r.try_get::<String, _>("data")?)?,
        created_at: rfc3339(r.try_get("created_at")?),
        updated_at: rfc3339(r.try_get("updated_at")?),
    })
}

impl Store {
    /// Inserts a record; returns its id.
    pub async fn insert_record(&self, kind: RecordKind, rec: NewRecord<'_>) -> StoreResult<String> {
        // One statement shared with `insert_records`; exactly one id comes back.
        let mut ids = self
            .insert_records(kind, std::slice::from_ref(&rec))
            .await?;
        Ok(ids.swap_remove(0))
    }

    /// Inserts many records in one transaction; ids in order.
    pub async fn insert_records(
        &self,
        kind: RecordKind,
        recs: &[NewRecord<'_>],
    ) -> StoreResult<Vec<String>> {
        let mut ids = Vec::with_capacity(recs.len());
        with_pool!(self, p => {
        let mut tx = p.begin().await?;
        for rec in recs {
            let id = rec.id.map(str::to_string).unwrap_or_else(new_id);
            let now = now_micros();
            sqlx::query(&format!(
                "INSERT INTO {} (id, app, model_id, run_id, trajectory_id, status, data, created_at, updated_at) \
                 VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $8)",
                kind.table()
            ))
            .bind(&id)
            .bind(rec.app)
            .bind(rec.model_id)
            .bind(rec.run_id)
            .bind(rec.trajectory_id)
            .bind(rec.status)
            .bind(serde_json::to_string(rec.data)?)
            .bind(now)
            .execute(&mut *tx)
            .await?;
            ids.push(id);
        }
        tx.commit().await?;
        });
        Ok(ids)
    }

    /// Updates a record's status and/or document.
    pub async fn update_record(
        &self,
        kind: RecordKind,
        id: &str,
        status: Option<&str>,
        data: Option<&Value>,
    ) -> StoreResult<()> {
        let data = data.map(serde_json::to_string).transpose()?;
        let done = with_pool!(self, p => Affected::from(sqlx::query(&format!(
            "UPDATE {} SET status = COALESCE($1, status), data = COALESCE($2, data), updated_at = $3 WHERE id = $4",
            kind.table()
        ))
        .bind(status)
        .bind(data)
        .bind(now_micros())
        .bind(id)
        .execute(p)
        .await?));
        if done.rows_affected() == 0 {
            return Err(StoreError::NotFound {
                what: kind.what(),
                id: id.into(),
            });
        }
        Ok(())
    }

    /// One record, or NotFound.
    pub async fn get_record(&self, kind: RecordKind, id: &str) -> StoreResult<JsonRecord> {
        let row = with_pool!(self, p => sqlx::query(&format!("SELECT * FROM {} WHERE id = $1", kind.table()))
            .bind(id)
            .fetch_optional(p)
            .await?.map(DbRow::from))
            .ok_or_else(|| StoreError::NotFound {
                what: kind.what(),
                id: id.into(),
            })?;
        row_to_record(&row)
    }

    /// The `limit` most recent matching records, newest first.
    pub async fn list_records(
        &self,
        kind: RecordKind,
        filter: &RecordFilter<'_>,
        limit: usize,
    ) -> StoreResult<Vec<JsonRecord>> {
        let rows = with_pool!(self, p => sqlx::query(&format!(
            "SELECT * FROM {} WHERE ($1 IS NULL OR app = $1) AND ($2 IS NULL OR model_id = $2) \
             AND ($3 IS NULL OR run_id = $3) AND ($4 IS NULL OR trajectory_id = $4) \
             AND ($5 IS NULL OR status = $5) ORDER BY created_at DESC LIMIT $6",
            kind.table()
        ))
        .bind(filter.app)
        .bind(filter.model_id)
        .bind(filter.run_id)
        .bind(filter.trajectory_id)
        .bind(filter.status)
        .bind(limit.min(i64::MAX as usize) as i64)
        .fetch_all(p)
        .await?.into_iter().map(DbRow::from).collect::<Vec<_>>());
        rows.iter().map(row_to_record).collect()
    }

    /// The most recent matching record, if any.
    pub async fn latest_record(
        &self,
        kind: RecordKind,
        filter: &RecordFilter<'_>,
    ) -> StoreResult<Option<JsonRecord>> {
        Ok(self.list_records(kind, filter, 1).await?.into_iter().next())
    }

    /// Deletes a record (and, through foreign keys, what depends on it).
    pub async fn delete_record(&self, kind: RecordKind, id: &str) -> StoreResult<()> {
        let done = with_pool!(self, p => Affected::from(sqlx::query(&format!("DELETE FROM {} WHERE id = $1", kind.table()))
            .bind(id)
            .execute(p)
            .await?));
        if done.rows_affected() == 0 {
            return Err(StoreError::NotFound {
                what: kind.what(),
                id: id.into(),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::super::test_support::{sample_trajectory, temp_store};
    use super::*;

    #[tokio::test]
    async fn records_round_trip_filter_and_cascade() {
        let (store, _dir) = temp_store().await;
        let model_doc = json!({"version": 1, "categories": ["push"]});
        let model = store
            .insert_record(
                RecordKind::Model,
                NewRecord::new("toy", &model_doc).status("building"),
            )
            .await
            .unwrap();
        store
            .update_record(RecordKind::Model, &model, Some("ready"), None)
            .await
            .unwrap();
        let got = store.get_record(RecordKind::Model, &model).await.unwrap();
        assert_eq!(
            (got.status.as_str(), got.data["version"].as_i64()),
            ("ready", Some(1))
        );

        let s1 = json!({"text": "If small ball then push with good performance"});
        let s2 = json!({"text": "If large ball then sweep"});
        let ids = store
            .insert_records(
                RecordKind::Statement,
                &[
                    NewRecord::new("toy", &s1).model(&model),
                    NewRecord::new("toy", &s2).model(&model),
                ],
            )
            .await
            .unwrap();
        let listed = store
            .list_records(
                RecordKind::Statement,
                &RecordFilter::app("toy").model(&model),
                10,
            )
            .await
            .unwrap();
        assert_eq!(
            listed.iter().map(|r| r.id.clone()).collect::<Vec<_>>(),
            vec![ids[1].clone(), ids[0].clone()]
        );

        let traj = store
            .insert_trajectory(&sample_trajectory("toy", 1), None)
            .await
            .unwrap();
        let a = json!({"goa": 0.5});
        let aid = store
            .insert_record(
                RecordKind::Assessment,
                NewRecord::new("toy", &a).model(&model).trajectory(&traj),
            )
            .await
            .unwrap();
        let latest = store
            .latest_record(
                RecordKind::Assessment,
                &RecordFilter::default().trajectory(&traj),
            )
            .await
            .unwrap()
            .unwrap();
        assert_eq!(latest.id, aid);
        assert!(
            store
                .list_records(RecordKind::Assessment, &RecordFilter::app("other"), 10)
                .await
                .unwrap()
                .is_empty()
        );

        // Unknown links are rejected (foreign keys on).
        assert!(
            store
                .insert_record(
                    RecordKind::Statement,
                    NewRecord::new("toy", &s1).model("nope")
                )
                .await
                .is_err()
        );
        // Deleting the model removes its statements and unlinks the assessment.
        store
            .delete_record(RecordKind::Model, &model)
            .await
            .unwrap();
        assert!(
            store
                .list_records(RecordKind::Statement, &RecordFilter::app("toy"), 10)
                .await
                .unwrap()
                .is_empty()
        );
        assert_eq!(
            store
                .get_record(RecordKind::Assessment, &aid)
                .await
                .unwrap()
                .model_id,
            None
        );
        assert!(matches!(
            store.get_record(RecordKind::Model, &model).await,
            Err(StoreError::NotFound {
                what: "competency model",
                ..
            })
        ));
    }
}
