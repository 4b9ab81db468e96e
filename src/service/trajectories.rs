//! Bring your own agent: trajectories uploaded by a client ([`UploadRequest`]) are
//! checked against the application's [`Spec`] and stored with the policy
//! `external:<agent>`, and stored trajectories are listed a page at a time
//! ([`ListQuery`] → [`Page`]).
//!
//! An upload carries trajectories in the shape `alpaca simulate` writes (one JSON
//! object per trajectory: `app`, `scenario`, `states` (T+1 rows), `tasks` (T+1),
//! `actions` (T), `rewards` (T), `events`, `outcome`). [`UploadRequest::plan`]
//! validates every one before anything is stored (all or none) and names the first
//! bad field as `trajectories[i].<field>` (`states[k][j]`, `outcome.steps` …).
//! Ids are assigned by the server (an uploaded `id` is ignored).

use serde::{Deserialize, Serialize};

use super::{ServiceError, resolve_app};
use crate::app::Application;
use crate::store::{Store, TrajectoryCursor, TrajectoryFilter, TrajectorySummary};
use crate::traj::{Spec, Trajectory};

/// At most this many trajectories per upload (the body limit applies as well).
pub const MAX_UPLOAD: usize = 1000;

/// Page sizes of the listing: default and maximum.
pub const DEFAULT_PAGE: usize = 50;
/// The largest page.
pub const MAX_PAGE: usize = 500;

/// Body of `POST /apps/{app}/trajectories`.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct UploadRequest {
    /// Name of the agent that produced them (1–64 of `A-Z a-z 0-9 _ - .`); stored as
    /// the policy `external:<agent>`. Without it each trajectory's own `policy`
    /// names the agent (`external:` is not doubled).
    #[serde(default)]
    #[schema(pattern = "^(external:)?[A-Za-z0-9_.-]{1,64}$")]
    pub agent: Option<String>,
    /// The trajectories (1–1000), in the shape `alpaca simulate` writes.
    #[schema(min_items = 1, max_items = 1000)]
    pub trajectories: Vec<Trajectory>,
}

/// Validated trajectories, ready to store.
#[derive(Debug)]
pub struct UploadPlan {
    /// The trajectories with their `policy` set and `id` cleared.
    pub trajectories: Vec<Trajectory>,
}

/// What an upload stored.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct Uploaded {
    /// Ids of the stored trajectories, in upload order.
    pub ids: Vec<String>,
    /// The policies they were stored with (`external:<agent>`), sorted, distinct.
    pub policies: Vec<String>,
}

pub(crate) fn check_agent(name: &str, field: &str) -> Result<(), ServiceError> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c));
    if ok {
        Ok(())
    } else {
        Err(ServiceError::field(
            field,
            "an agent name is 1 to 64 of A-Z a-z 0-9 _ - .",
        ))
    }
}

/// The stored policy for an agent name (`external:` added once).
pub(crate) fn external_policy(name: &str) -> String {
    let bare = name.strip_prefix("external:").unwrap_or(name);
    format!("external:{bare}")
}

impl UploadRequest {
    /// Checks the upload against application `app` (the route's) and returns what to
    /// store; the first bad field is named `trajectories[i].<field>`.
    pub fn plan(self, app: &str) -> Result<UploadPlan, ServiceError> {
        let application = resolve_app(app)?;
        if self.trajectories.is_empty() || self.trajectories.len() > MAX_UPLOAD {
            return Err(ServiceError::field(
                "trajectories",
                format!(
                    "1 to {MAX_UPLOAD} trajectories per upload, got {}",
                    self.trajectories.len()
                ),
            ));
        }
        if let Some(agent) = &self.agent {
            check_agent(agent.strip_prefix("external:").unwrap_or(agent), "agent")?;
        }
        let mut out = Vec::with_capacity(self.trajectories.len());
        for (i, mut t) in self.trajectories.into_iter().enumerate() {
            let at = |e: ServiceError| e.prefixed(&format!("trajectories[{i}]."));
            let policy = match &self.agent {
                Some(agent) => external_policy(agent),
                None => {
                    let own = t.policy.strip_prefix("external:").unwrap_or(&t.policy);
                    check_agent(own, "policy").map_err(at)?;
                    external_policy(own)
                }
            };
            check_trajectory(application.as_ref(), app, &t).map_err(at)?;
            t.id = None;
            t.policy = policy;
            out.push(t);
        }
        Ok(UploadPlan { trajectories: out })
    }
}

impl UploadPlan {
    /// Stores the trajectories (one transaction: all or none).
    pub async fn store(self, store: &Store) -> Result<Uploaded, ServiceError> {
        let mut policies: Vec<String> =
            self.trajectories.iter().map(|t| t.policy.clone()).collect();
        policies.sort();
        policies.dedup();
        let ids = store.insert_trajectories(&self.trajectories, None).await?;
        Ok(Uploaded { ids, policies })
    }
}

/// Checks one trajectory against the application: ids, scenario, matrix shapes and
/// dimensions (`states` = `actions` + 1 rows, `tasks` as many as `states`, `rewards`
/// as many as `actions`, at most the horizon), finite numbers, events within the
/// episode, and an outcome that agrees with the length. Field paths are relative to
/// the trajectory.
pub fn check_trajectory(
    application: &dyn Application,
    app: &str,
    t: &Trajectory,
) -> Result<(), ServiceError> {
    let spec: &Spec = application.spec();
    if t.app != app {
        return Err(ServiceError::field(
            "app",
            format!("`{}` uploaded to application `{app}`", t.app),
        ));
    }
    if t.scenario.app != app {
        return Err(ServiceError::field(
            "scenario.app",
            format!("`{}` in a trajectory of `{app}`", t.scenario.app),
        ));
    }
    application
        .validate_scenario(&t.scenario)
        .map_err(|e| ServiceError::from(e).prefixed("scenario."))?;
    let steps = t.actions.len();
    if steps == 0 {
        return Err(ServiceError::field("actions", "at least one step"));
    }
    if steps > spec.horizon {
        return Err(ServiceError::field(
            "actions",
            format!("{steps} steps, more than the horizon of {}", spec.horizon),
        ));
    }
    if t.states.len() != steps + 1 {
        return Err(ServiceError::field(
            "states",
            format!(
                "{} rows for {steps} actions: states need actions + 1 rows (the reset state first)",
                t.states.len()
            ),
        ));
    }
    if t.tasks.len() != t.states.len() {
        return Err(ServiceError::field(
            "tasks",
            format!(
                "{} rows for {} states: one task row per state",
                t.tasks.len(),
                t.states.len()
            ),
        ));
    }
    if t.rewards.len() != steps {
        return Err(ServiceError::field(
            "rewards",
            format!(
                "{} values for {steps} actions: one per action",
                t.rewards.len()
            ),
        ));
    }
    check_matrix("states", &t.states, spec.state.len())?;
    check_matrix("tasks", &t.tasks, spec.task.len())?;
    check_matrix("actions", &t.actions, spec.action.len())?;
    if let Some(k) = t.rewards.iter().position(|r| !r.is_finite()) {
        return Err(ServiceError::field(format!("rewards[{k}]"), "not finite"));
    }
    for (k, e) in t.events.iter().enumerate() {
        if e.step > steps {
            return Err(ServiceError::field(
                format!("events[{k}].step"),
                format!("step {} after the last step {steps}", e.step),
            ));
        }
        if e.kind.is_empty() {
            return Err(ServiceError::field(format!("events[{k}].kind"), "empty"));
        }
    }
    let o = &t.outcome;
    if o.steps != steps {
        return Err(ServiceError::field(
            "outcome.steps",
            format!("{} but the trajectory has {steps} actions", o.steps),
        ));
    }
    if o.reason.is_empty() {
        return Err(ServiceError::field(
            "outcome.reason",
            "empty (say why it ended: success, timeout …)",
        ));
    }
    if o.terminated && o.truncated {
        return Err(ServiceError::field(
            "outcome.truncated",
            "an episode ends either by its task (terminated) or by the time limit (truncated), not both",
        ));
    }
    if let Some((name, _)) = o.metrics.iter().find(|(_, v)| !v.is_finite()) {
        return Err(ServiceError::field(
            format!("outcome.metrics.{name}"),
            "not finite",
        ));
    }
    Ok(())
}

fn check_matrix(field: &str, rows: &[Vec<f32>], dim: usize) -> Result<(), ServiceError> {
    for (k, row) in rows.iter().enumerate() {
        if row.len() != dim {
            return Err(ServiceError::field(
                format!("{field}[{k}]"),
                format!("{} values, the dimension is {dim}", row.len()),
            ));
        }
        if let Some(j) = row.iter().position(|v| !v.is_finite()) {
            return Err(ServiceError::field(
                format!("{field}[{k}][{j}]"),
                "not finite",
            ));
        }
    }
    Ok(())
}

/// Query of `GET /trajectories`: filters, page size and the cursor of the page.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ListQuery {
    /// Only this application.
    pub app: Option<String>,
    /// Only this policy (`agent`, `external:my-ppo` …).
    pub policy: Option<String>,
    /// Only successful (`true`) or failed (`false`) episodes.
    pub success: Option<bool>,
    /// Only the trajectories of this V&V run (`GET /runs/{id}`).
    pub run: Option<String>,
    /// Only trajectories stored at or after this instant (RFC 3339, e.g.
    /// `2026-12-18T16:00:00Z` or with an offset `+01:00`).
    #[param(format = DateTime)]
    pub since: Option<String>,
    /// Page size, 1–500 (default 50).
    #[param(minimum = 1, maximum = 500)]
    pub limit: Option<usize>,
    /// `next_cursor` of the previous page (omit for the first page).
    #[param(pattern = "^([0-9]{1,18}_[A-Za-z0-9-]{1,64})?$")]
    pub cursor: Option<String>,
}

/// One page of stored trajectories (summaries, no matrices), newest first — the
/// `{items, next_cursor}` shape of a paged listing.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct TrajectoryPage {
    /// The items of this page.
    pub items: Vec<TrajectorySummary>,
    /// Pass as `cursor` for the next page; `null` on the last page.
    pub next_cursor: Option<String>,
}

/// Lists stored trajectories a page at a time (newest first, stable under inserts:
/// the cursor is the position of the last item returned).
pub async fn list(store: &Store, q: ListQuery) -> Result<TrajectoryPage, ServiceError> {
    let limit = q.limit.unwrap_or(DEFAULT_PAGE);
    if limit == 0 || limit > MAX_PAGE {
        return Err(ServiceError::field(
            "limit",
            format!("1 to {MAX_PAGE}, got {limit}"),
        ));
    }
    if let Some(app) = &q.app {
        resolve_app(app)?;
    }
    let after = match q.cursor.as_deref() {
        None | Some("") => None,
        Some(c) => Some(TrajectoryCursor::parse(c).ok_or_else(|| {
            ServiceError::field("cursor", "not a cursor this server gave (use next_cursor)")
        })?),
    };
    let since = match q.since.as_deref() {
        None => None,
        Some(s) => Some(parse_rfc3339(s).ok_or_else(|| {
            ServiceError::field("since", "an RFC 3339 date-time, e.g. 2026-12-18T16:00:00Z")
        })?),
    };
    let filter = TrajectoryFilter {
        app: q.app.as_deref(),
        policy: q.policy.as_deref(),
        success: q.success,
        run: q.run.as_deref(),
        since,
    };
    let (items, next) = store
        .page_trajectories(&filter, after.as_ref(), limit)
        .await?;
    Ok(TrajectoryPage {
        items,
        next_cursor: next.map(|c| c.encode()),
    })
}

/// Parses an RFC 3339 date-time (`YYYY-MM-DDTHH:MM:SS[.fraction](Z|±HH:MM)`, `T`/`Z`
/// in either case, a space for `T`) into microseconds since the Unix epoch; `None`
/// when it is not one. A leap second (`:60`) counts as the last microsecond of its
/// minute; fractions beyond microseconds are cut.
pub fn parse_rfc3339(s: &str) -> Option<i64> {
    let b = s.as_bytes();
    let num = |r: std::ops::Range<usize>| -> Option<i64> {
        let part = b.get(r)?;
        if part.is_empty() || !part.iter().all(u8::is_ascii_digit) {
            return None;
        }
        std::str::from_utf8(part).ok()?.parse().ok()
    };
    if b.len() < 20 || b[4] != b'-' || b[7] != b'-' || b[13] != b':' || b[16] != b':' {
        return None;
    }
    if !matches!(b[10], b'T' | b't' | b' ') {
        return None;
    }
    let (y, mo, d) = (num(0..4)?, num(5..7)?, num(8..10)?);
    let (h, mi, sec) = (num(11..13)?, num(14..16)?, num(17..19)?);
    let mut i = 19;
    let mut micros = 0i64;
    if b[i] == b'.' {
        let start = i + 1;
        i = start;
        while i < b.len() && b[i].is_ascii_digit() {
            i += 1;
        }
        if i == start {
            return None;
        }
        let digits = &s[start..i.min(start + 6)];
        micros = digits.parse::<i64>().ok()? * 10i64.pow(6 - digits.len() as u32);
    }
    let offset = match b.get(i..)? {
        [b'Z' | b'z'] => 0,
        [sign @ (b'+' | b'-'), h1, h2, b':', m1, m2] => {
            let oh = num(i + 1..i + 3)?;
            let om = num(i + 4..i + 6)?;
            let _ = (h1, h2, m1, m2);
            if oh > 23 || om > 59 {
                return None;
            }
            let o = (oh * 60 + om) * 60;
            if *sign == b'+' { o } else { -o }
        }
        _ => return None,
    };
    let leap = (1..=12).contains(&mo) && {
        let dim = [31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31][(mo - 1) as usize]
            + i64::from(mo == 2 && (y % 4 == 0 && (y % 100 != 0 || y % 400 == 0)));
        d >= 1 && d <= dim
    };
    if !leap || h > 23 || mi > 59 || sec > 60 {
        return None;
    }
    // Days from civil (Howard Hinnant), the inverse of `store::rfc3339`.
    let (yy, mm) = if mo <= 2 {
        (y - 1, mo + 9)
    } else {
        (y, mo - 3)
    };
    let era = yy.div_euclid(400);
    let yoe = yy - era * 400;
    let doy = (153 * mm + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    let (sec, micros) = if sec == 60 {
        (59, 999_999)
    } else {
        (sec, micros)
    };
    let secs = days * 86_400 + h * 3600 + mi * 60 + sec - offset;
    Some(secs * 1_000_000 + micros)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_round_trips_and_rejects_garbage() {
        for micros in [
            0i64,
            1_766_073_600_123_456,
            951_782_400_000_000,
            -86_400_000_000,
        ] {
            let text = crate::store::rfc3339(micros);
            assert_eq!(parse_rfc3339(&text), Some(micros), "{text}");
        }
        assert_eq!(
            parse_rfc3339("2026-12-18T17:00:00+01:00"),
            parse_rfc3339("2026-12-18T16:00:00Z")
        );
        assert_eq!(
            parse_rfc3339("2026-12-18t16:00:00.5z"),
            Some(parse_rfc3339("2026-12-18T16:00:00Z").unwrap() + 500_000)
        );
        for bad in [
            "",
            "2026-12-18",
            "2026-13-01T00:00:00Z",
            "2026-02-29T00:00:00Z",
            "2026-12-18T24:00:00Z",
            "2026-12-18T16:00:00",
            "2026-12-18T16:00:00.Z",
            "2026-12-18T16:00:00+1:00",
            "２０２６-12-18T16:00:00Z",
        ] {
            assert_eq!(parse_rfc3339(bad), None, "{bad}");
        }
        assert!(parse_rfc3339("2024-02-29T23:59:60Z").is_some());
    }

    fn toy_traj() -> Trajectory {
        let a = crate::app::get("pusher").unwrap();
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(3);
        let sc = a
            .sample_scenario(&mut rng, &a.default_range(), false)
            .unwrap();
        crate::app::run_episode(
            a.as_ref(),
            &crate::app::EpisodeRequest {
                scenario: sc,
                policy: "random".into(),
                expectations: Default::default(),
            },
        )
        .unwrap()
    }

    fn field_of(r: Result<UploadPlan, ServiceError>) -> String {
        match r {
            Err(ServiceError::InvalidField { path, .. }) => path,
            other => panic!("expected an invalid field, got {other:?}"),
        }
    }

    #[test]
    fn uploads_are_checked_field_by_field() {
        let good = toy_traj();
        let req = |ts: Vec<Trajectory>| UploadRequest {
            agent: Some("my-ppo".into()),
            trajectories: ts,
        };
        let plan = req(vec![good.clone(), good.clone()])
            .plan("pusher")
            .unwrap();
        assert!(
            plan.trajectories
                .iter()
                .all(|t| t.policy == "external:my-ppo")
        );

        let mut t = good.clone();
        t.states.pop();
        assert_eq!(
            field_of(req(vec![good.clone(), t]).plan("pusher")),
            "trajectories[1].states"
        );
        let mut t = good.clone();
        t.states[3][2] = f32::NAN;
        assert_eq!(
            field_of(req(vec![t]).plan("pusher")),
            "trajectories[0].states[3][2]"
        );
        let mut t = good.clone();
        t.actions[0].push(0.0);
        assert_eq!(
            field_of(req(vec![t]).plan("pusher")),
            "trajectories[0].actions[0]"
        );
        let mut t = good.clone();
        t.outcome.steps += 1;
        assert_eq!(
            field_of(req(vec![t]).plan("pusher")),
            "trajectories[0].outcome.steps"
        );
        let mut t = good.clone();
        t.app = "uav".into();
        assert_eq!(field_of(req(vec![t]).plan("pusher")), "trajectories[0].app");
        assert_eq!(field_of(req(vec![]).plan("pusher")), "trajectories");
        let bad_agent = UploadRequest {
            agent: Some("no spaces".into()),
            trajectories: vec![good.clone()],
        };
        assert_eq!(field_of(bad_agent.plan("pusher")), "agent");
        // Without `agent`, the trajectory's own policy names it, `external:` once.
        let mut t = good;
        t.policy = "external:sb3".into();
        let plan = UploadRequest {
            agent: None,
            trajectories: vec![t],
        }
        .plan("pusher")
        .unwrap();
        assert_eq!(plan.trajectories[0].policy, "external:sb3");
    }
}
