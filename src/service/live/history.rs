//! Durable live sessions (issue 21, item 5), the reading side: a session's status
//! from memory or, once it left memory (ended long ago, or the server restarted),
//! from the store ([`LiveSessions::status_doc`]); the application's sessions a page
//! at a time, newest first ([`LiveSessions::list`]); a session's events in the order
//! they were published, a page at a time ([`LiveSessions::events`]). The writing
//! side is the session thread's (`worker.rs`): the row at start, then every event
//! with the status document, in one transaction, *before* the event is published.
//!
//! A client joining a running session subscribes to `live/{id}` first, then reads
//! `…/events` to its end, then applies the streamed events whose `seq` is past the
//! last one read: an event is in the store before anybody can receive it, so
//! nothing is missed and nothing is applied twice.

use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::{LiveMode, LiveSessions, LiveStatus};
use crate::service::ServiceError;
use crate::store::{LiveSessionRow, TrajectoryCursor};

/// Page sizes of `GET …/live`: default and maximum.
pub const SESSIONS_PAGE: (usize, usize) = (50, 500);
/// Page sizes of `GET …/live/{id}/events`: default and maximum.
pub const EVENTS_PAGE: (usize, usize) = (200, 1000);

/// Query of `GET /apps/{app}/live`.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct LiveListQuery {
    /// Only sessions with this status (`starting`, `running`, `ended`, `failed`,
    /// `interrupted`).
    pub status: Option<LiveStatus>,
    /// Page size, 1–500 (default 50).
    #[param(minimum = 1, maximum = 500)]
    pub limit: Option<usize>,
    /// `next_cursor` of the previous page (omit for the first page).
    pub cursor: Option<String>,
}

/// Query of `GET /apps/{app}/live/{id}/events`.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct LiveEventsQuery {
    /// Only events of this kind (`assessment`, `observation`, `si`, `trigger`,
    /// `error`, `end`).
    pub kind: Option<String>,
    /// Page size, 1–1000 (default 200).
    #[param(minimum = 1, maximum = 1000)]
    pub limit: Option<usize>,
    /// `next_cursor` of the previous page (omit for the first page).
    pub cursor: Option<String>,
}

/// Event kinds a session publishes.
pub const EVENT_KINDS: [&str; 6] = ["assessment", "observation", "si", "trigger", "error", "end"];

/// One stored event of a session, as it was published on `live/{id}`.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct LiveEvent {
    /// Position in the session's stream (1, 2, …); the streamed event's `data.seq`.
    pub seq: i64,
    /// Control step it belongs to (0 for the pre-mission assessment).
    pub t: i64,
    /// `assessment`, `observation`, `si`, `trigger`, `error` or `end`.
    pub kind: String,
    /// The event's data exactly as streamed (see the `live` tag: per kind).
    #[schema(value_type = Object)]
    pub data: Value,
    /// When it was written (RFC 3339).
    pub created_at: String,
}

/// One page of a session's events, oldest first — the `{items, next_cursor}` shape.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct LiveEventPage {
    /// The events of this page.
    pub items: Vec<LiveEvent>,
    /// Pass as `cursor` for the next page; `null` on the last page (for a running
    /// session: the last page so far).
    pub next_cursor: Option<String>,
}

/// A live session in a listing.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct LiveSessionSummary {
    /// Session id.
    pub id: String,
    /// Application id.
    pub app: String,
    /// Who plays the episode.
    pub mode: LiveMode,
    /// Where it is.
    pub status: LiveStatus,
    /// When it started (RFC 3339).
    pub created_at: String,
    /// When it last wrote (RFC 3339).
    pub updated_at: String,
    /// Last observed step.
    pub t: u64,
    /// Observations so far.
    pub observations: u64,
    /// Re-assessment triggers so far.
    pub triggers: u64,
    /// Assessments so far (the pre-mission one included).
    pub assessments: u64,
    /// Why it ended (`horizon`, `episode ended`, `max_steps`, `stopped`, `idle`,
    /// `shutdown`), once it did.
    pub end_reason: Option<String>,
    /// The stored trajectory, once it ended with one.
    pub trajectory_id: Option<String>,
}

/// One page of live sessions, newest first — the `{items, next_cursor}` shape.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct LiveSessionPage {
    /// The sessions of this page.
    pub items: Vec<LiveSessionSummary>,
    /// Pass as `cursor` for the next page; `null` on the last page.
    pub next_cursor: Option<String>,
}

fn page_size(limit: Option<usize>, (default, max): (usize, usize)) -> Result<usize, ServiceError> {
    let limit = limit.unwrap_or(default);
    if limit == 0 || limit > max {
        return Err(ServiceError::field(
            "limit",
            format!("1 to {max}, got {limit}"),
        ));
    }
    Ok(limit)
}

fn bad_cursor() -> ServiceError {
    ServiceError::field("cursor", "not a cursor this server gave (use next_cursor)")
}

/// The status document of a stored session: its last written status document with
/// the row's status (which a restart may have changed to `interrupted`).
fn stored_doc(row: &LiveSessionRow) -> Value {
    let mut doc = row.summary.clone();
    if let Some(o) = doc.as_object_mut() {
        o.insert("status".into(), Value::String(row.status.clone()));
        if let Some(t) = &row.trajectory_id {
            o.entry("trajectory_id")
                .or_insert_with(|| Value::String(t.clone()));
        }
    }
    doc
}

fn summary_of(doc: &Value, row: &LiveSessionRow) -> LiveSessionSummary {
    let n = |k: &str| doc.get(k).and_then(Value::as_u64).unwrap_or(0);
    let end = doc.get("end").filter(|e| e.is_object());
    LiveSessionSummary {
        id: row.id.clone(),
        app: row.app.clone(),
        mode: if row.mode == "external" {
            LiveMode::External
        } else {
            LiveMode::Simulated
        },
        status: doc
            .get("status")
            .and_then(Value::as_str)
            .and_then(LiveStatus::parse)
            .unwrap_or(LiveStatus::Interrupted),
        created_at: row.created_at_text(),
        updated_at: row.updated_at_text(),
        t: n("t"),
        observations: n("observations"),
        triggers: n("triggers"),
        assessments: n("assessments"),
        end_reason: end
            .and_then(|e| e.get("reason"))
            .and_then(Value::as_str)
            .map(str::to_string),
        trajectory_id: row.trajectory_id.clone().or_else(|| {
            end.and_then(|e| e.get("trajectory_id"))
                .and_then(Value::as_str)
                .map(str::to_string)
        }),
    }
}

impl LiveSessions {
    /// The status document of session `id` of `app`: live from memory while the
    /// session is there, else from the store.
    pub async fn status_doc(&self, app: &str, id: &str) -> Result<Value, ServiceError> {
        if let Ok(s) = self.get(app, id) {
            return Ok(s.status_json());
        }
        Ok(stored_doc(&self.stored(app, id).await?))
    }

    async fn stored(&self, app: &str, id: &str) -> Result<LiveSessionRow, ServiceError> {
        let not_found = || ServiceError::NotFound {
            what: "live session",
            id: id.to_string(),
        };
        match self.store.get_live_session(id).await {
            Ok(row) if row.app == app => Ok(row),
            Ok(_) | Err(crate::store::StoreError::NotFound { .. }) => Err(not_found()),
            Err(e) => Err(e.into()),
        }
    }

    /// The sessions of `app`, newest first, a page at a time (counts of a session in
    /// memory are its current ones).
    pub async fn list(&self, app: &str, q: LiveListQuery) -> Result<LiveSessionPage, ServiceError> {
        crate::service::resolve_app(app)?;
        let limit = page_size(q.limit, SESSIONS_PAGE)?;
        let after = match q.cursor.as_deref() {
            None | Some("") => None,
            Some(c) => Some(TrajectoryCursor::parse(c).ok_or_else(bad_cursor)?),
        };
        let (rows, next) = self
            .store
            .page_live_sessions(app, q.status.map(LiveStatus::as_str), after.as_ref(), limit)
            .await?;
        let items = rows
            .iter()
            .map(|row| {
                let doc = match self.get(app, &row.id) {
                    Ok(s) => s.status_json(),
                    Err(_) => stored_doc(row),
                };
                summary_of(&doc, row)
            })
            .collect();
        Ok(LiveSessionPage {
            items,
            next_cursor: next.map(|c| c.encode()),
        })
    }

    /// The events of session `id` of `app` in the order they were published, a page
    /// at a time.
    pub async fn events(
        &self,
        app: &str,
        id: &str,
        q: LiveEventsQuery,
    ) -> Result<LiveEventPage, ServiceError> {
        crate::service::resolve_app(app)?;
        let limit = page_size(q.limit, EVENTS_PAGE)?;
        if let Some(k) = &q.kind
            && !EVENT_KINDS.contains(&k.as_str())
        {
            return Err(ServiceError::field(
                "kind",
                format!("one of {}", EVENT_KINDS.join(", ")),
            ));
        }
        let after = match q.cursor.as_deref() {
            None | Some("") => 0,
            Some(c) => c
                .parse::<i64>()
                .ok()
                .filter(|s| *s >= 0)
                .ok_or_else(bad_cursor)?,
        };
        // The session must exist (in memory its row is already stored).
        self.stored(app, id).await?;
        let (rows, next) = self
            .store
            .page_live_events(id, q.kind.as_deref(), after, limit)
            .await?;
        Ok(LiveEventPage {
            items: rows
                .into_iter()
                .map(|e| LiveEvent {
                    seq: e.seq,
                    t: e.t,
                    kind: e.kind,
                    data: e.data,
                    created_at: crate::store::rfc3339(e.created_at),
                })
                .collect(),
            next_cursor: next.map(|s| s.to_string()),
        })
    }
}
