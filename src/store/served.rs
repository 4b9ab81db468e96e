//! The served world-model versions of a cluster (`served_models`, issue 23): the
//! node that installs a world model records `(app, artefact) → version` here;
//! every cluster node serves that version from the shared models directory
//! (`service::models::ModelRegistry`), whatever it loaded before.

use super::{DbRow, Store, StoreResult, now_micros};

/// One application's served artefact.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ServedModel {
    /// Application id.
    pub app: String,
    /// Artefact name (`pwm`, `pwm-stochastic`).
    pub artefact: String,
    /// The served version (`<models>/<app>/versions/<version>/`).
    pub version: String,
    /// The node that installed it.
    pub node: String,
    /// When (µs since the epoch).
    pub installed_at: i64,
}

fn row_to_served(r: &DbRow) -> StoreResult<ServedModel> {
    Ok(ServedModel {
        app: r.try_get("app")?,
        artefact: r.try_get("artefact")?,
        version: r.try_get("version")?,
        node: r.try_get("node")?,
        installed_at: r.try_get("installed_at")?,
    })
}

impl Store {
    /// Records `version` as the served `artefact` of `app` (replacing the last).
    pub async fn set_served_model(
        &self,
        app: &str,
        artefact: &str,
        version: &str,
        node: &str,
    ) -> StoreResult<()> {
        with_pool!(self, p => super::backend::Affected::from(sqlx::query(
            "INSERT INTO served_models (app, artefact, version, node, installed_at) \
             VALUES ($1, $2, $3, $4, $5) \
             ON CONFLICT (app, artefact) DO UPDATE SET version = excluded.version, \
             node = excluded.node, installed_at = excluded.installed_at",
        )
        .bind(app)
        .bind(artefact)
        .bind(version)
        .bind(node)
        .bind(now_micros())
        .execute(p)
        .await?));
        Ok(())
    }

    /// Every recorded served artefact (all applications), by application.
    pub async fn served_models(&self) -> StoreResult<Vec<ServedModel>> {
        let rows = with_pool!(self, p => sqlx::query(
            "SELECT * FROM served_models ORDER BY app, artefact",
        )
        .fetch_all(p)
        .await?
        .into_iter()
        .map(DbRow::from)
        .collect::<Vec<_>>());
        rows.iter().map(row_to_served).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::temp_store;

    #[tokio::test]
    async fn the_last_install_is_the_served_version() {
        let (store, _dir) = temp_store().await;
        assert!(store.served_models().await.unwrap().is_empty());
        store
            .set_served_model("uav", "pwm-stochastic", "v1", "a")
            .await
            .unwrap();
        store
            .set_served_model("uav", "pwm", "d1", "a")
            .await
            .unwrap();
        store
            .set_served_model("uav", "pwm-stochastic", "v2", "b")
            .await
            .unwrap();
        let rows = store.served_models().await.unwrap();
        let got: Vec<_> = rows
            .iter()
            .map(|r| (r.artefact.as_str(), r.version.as_str(), r.node.as_str()))
            .collect();
        assert_eq!(got, vec![("pwm", "d1", "a"), ("pwm-stochastic", "v2", "b")]);
    }
}
