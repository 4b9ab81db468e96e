//! Competency-model visibility: a model and its statements are written with
//! status `building` while a build runs and become `ready` together, in one
//! transaction ([`Store::publish_competency_model`]); a failed or cancelled build
//! is deleted with its statements ([`Store::discard_competency_model`], through the
//! foreign key's cascade). Readers list `ready` models only, so an interrupted
//! build never shows half a model.

use serde_json::Value;

use super::backend::Affected;
use super::{Store, StoreError, StoreResult, now_micros};

impl Store {
    /// Marks model `id` and all its statements `ready` and stores its final
    /// document, atomically. NotFound when the model row is gone.
    pub async fn publish_competency_model(&self, id: &str, data: &Value) -> StoreResult<()> {
        let data = serde_json::to_string(data)?;
        let now = now_micros();
        with_pool!(self, p => {
        let mut tx = p.begin().await?;
        let done = sqlx::query(
            "UPDATE competency_models SET status = 'ready', data = $1, updated_at = $2 WHERE id = $3",
        )
        .bind(&data)
        .bind(now)
        .bind(id)
        .execute(&mut *tx)
        .await?;
        if done.rows_affected() == 0 {
            return Err(StoreError::NotFound {
                what: "competency model",
                id: id.into(),
            });
        }
        sqlx::query("UPDATE statements SET status = 'ready', updated_at = $1 WHERE model_id = $2")
            .bind(now)
            .bind(id)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        });
        Ok(())
    }

    /// Deletes a model that is still `building` (and its statements). Returns
    /// whether a row was deleted; a `ready` model is left alone.
    pub async fn discard_competency_model(&self, id: &str) -> StoreResult<bool> {
        let done = with_pool!(self, p => Affected::from(sqlx::query("DELETE FROM competency_models WHERE id = $1 AND status = 'building'")
                .bind(id)
                .execute(p)
                .await?));
        Ok(done.rows_affected() > 0)
    }
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::super::test_support::temp_store;
    use super::super::{NewRecord, RecordFilter, RecordKind};

    #[tokio::test]
    async fn publish_flips_model_and_statements_together_and_discard_cascades() {
        let (store, _dir) = temp_store().await;
        let doc = json!({"id": "m1"});
        for id in ["m1", "m2"] {
            store
                .insert_record(
                    RecordKind::Model,
                    NewRecord::new("toy", &doc).status("building").with_id(id),
                )
                .await
                .unwrap();
            let s = json!({"text": "If x then y"});
            store
                .insert_records(
                    RecordKind::Statement,
                    &[
                        NewRecord::new("toy", &s).model(id).status("building"),
                        NewRecord::new("toy", &s).model(id).status("building"),
                    ],
                )
                .await
                .unwrap();
        }
        store
            .publish_competency_model("m1", &json!({"id": "m1", "done": true}))
            .await
            .unwrap();
        let ready = store
            .list_records(
                RecordKind::Statement,
                &RecordFilter::app("toy").model("m1").status("ready"),
                10,
            )
            .await
            .unwrap();
        assert_eq!(ready.len(), 2);
        let m1 = store.get_record(RecordKind::Model, "m1").await.unwrap();
        assert_eq!(
            (m1.status.as_str(), m1.data["done"].as_bool()),
            ("ready", Some(true))
        );
        // A ready model is not discarded; a building one is, with its statements.
        assert!(!store.discard_competency_model("m1").await.unwrap());
        assert!(store.discard_competency_model("m2").await.unwrap());
        let left = store
            .list_records(
                RecordKind::Statement,
                &RecordFilter::app("toy").model("m2"),
                10,
            )
            .await
            .unwrap();
        assert!(left.is_empty());
        assert!(store.publish_competency_model("m2", &doc).await.is_err());
    }
}
