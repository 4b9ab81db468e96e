//! The ET-GOA δ sweep: replay recorded episodes through [`EtGoa`] for several
//! thresholds δ and through periodic GOA (the reference), and compare the number of
//! re-assessments, the compute time and the mean squared difference of the GOA
//! scores step by step.
//!
//! The MSE is taken over every step of every episode and every requested outcome,
//! between the assessment in force under ET-GOA and the one periodic GOA computed at
//! that step. Because both are Monte-Carlo estimates, a second periodic run with
//! other random streams gives the noise floor (`periodic_noise_mse`): an ET-GOA MSE
//! near it means ET-GOA lost nothing measurable.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::CompetencyError;
use super::etgoa::{EtGoa, Forecaster, History, MonitorConfig, ObservedStep, Trigger};
use super::outcomes::ResolvedOutcome;
use crate::traj::Spec;

/// One recorded episode to replay.
#[derive(Clone, Debug)]
pub struct RecordedEpisode {
    /// States, T+1 rows.
    pub states: Vec<Vec<f32>>,
    /// Tasks, T+1 rows.
    pub tasks: Vec<Vec<f32>>,
    /// Actions, T rows.
    pub actions: Vec<Vec<f32>>,
}

/// GOA scores in force at each step (index 0 = pre-mission), one row per step,
/// one column per requested outcome, plus the run's cost.
#[derive(Clone, Debug, PartialEq)]
pub struct Replay {
    /// `scores[t][j]`: GOA of outcome j in force after observing step t.
    pub scores: Vec<Vec<f64>>,
    /// Re-assessments after the pre-mission one.
    pub reassessments: usize,
    /// Wall-clock seconds of the whole replay (pre-mission forecast included).
    pub seconds: f64,
    /// Steps observed.
    pub steps: usize,
}

/// Replays one episode under a trigger rule.
pub fn replay<F: Forecaster>(
    forecaster: F,
    spec: &Spec,
    requests: &[ResolvedOutcome],
    cfg: &MonitorConfig,
    ep: &RecordedEpisode,
) -> Result<Replay, CompetencyError> {
    let t0 = Instant::now();
    let first_state = ep.states.first().cloned().unwrap_or_default();
    let first_task = ep.tasks.first().cloned().unwrap_or_default();
    let mut m = EtGoa::start(
        forecaster,
        spec.clone(),
        requests.to_vec(),
        cfg.clone(),
        first_state,
        first_task,
    )?;
    let mut scores = vec![m.assessment().scores()];
    for t in 1..ep.states.len() {
        m.observe(ObservedStep {
            t,
            state: ep.states[t].clone(),
            task: ep.tasks.get(t).cloned(),
            action: Some(ep.actions.get(t - 1).cloned().unwrap_or_default()),
        })?;
        scores.push(m.assessment().scores());
    }
    Ok(Replay {
        scores,
        reassessments: m.assessments() - 1,
        seconds: t0.elapsed().as_secs_f64(),
        steps: ep.states.len() - 1,
    })
}

/// Mean squared difference of two score tables of the same shape.
pub fn mse(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for (ra, rb) in a.iter().zip(b) {
        for (x, y) in ra.iter().zip(rb) {
            sum += (x - y).powi(2);
            n += 1;
        }
    }
    if n == 0 { 0.0 } else { sum / n as f64 }
}

/// One row of the sweep (one δ, or the periodic reference).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepRow {
    /// Application id.
    pub app: String,
    /// `etgoa` or `periodic`.
    pub mode: String,
    /// δ (ET-GOA rows).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta: Option<f64>,
    /// Episodes replayed.
    pub episodes: usize,
    /// Steps observed in all.
    pub steps: usize,
    /// Re-assessments in all (pre-mission ones not counted).
    pub reassessments: usize,
    /// 100·(1 − reassessments/steps): how many fewer than every-step periodic GOA.
    pub fewer_than_periodic_pct: f64,
    /// Wall-clock seconds in all.
    pub seconds: f64,
    /// `seconds` relative to the periodic reference.
    pub time_ratio: f64,
    /// Mean squared difference from periodic GOA.
    pub mse: f64,
    /// Mean squared difference between two periodic runs (Monte-Carlo noise floor).
    pub periodic_noise_mse: f64,
}

/// What a sweep runs on.
#[derive(Clone, Copy, Debug)]
pub struct SweepSetup<'a> {
    /// Application id (for the rows).
    pub app: &'a str,
    /// Its spec.
    pub spec: &'a Spec,
    /// Outcomes to assess.
    pub requests: &'a [ResolvedOutcome],
    /// Settings shared by every run (the trigger is replaced).
    pub base: &'a MonitorConfig,
    /// Recorded episodes to replay.
    pub episodes: &'a [RecordedEpisode],
    /// Thresholds δ to sweep.
    pub deltas: &'a [f64],
    /// Period of the periodic reference, in steps.
    pub period: usize,
}

/// Runs the sweep on recorded episodes. `make` builds a fresh forecaster from a seed
/// (each run gets its own random stream).
pub fn sweep<F: Forecaster>(
    setup: SweepSetup<'_>,
    mut make: impl FnMut(u64) -> Result<F, CompetencyError>,
) -> Result<Vec<SweepRow>, CompetencyError> {
    let SweepSetup {
        app,
        spec,
        requests,
        base,
        episodes,
        deltas,
        period,
    } = setup;
    let per_cfg = MonitorConfig {
        trigger: Trigger::Periodic { every: period },
        ..base.clone()
    };
    let mut periodic = Vec::new();
    let mut periodic2 = Vec::new();
    for (i, ep) in episodes.iter().enumerate() {
        let seed = 1000 * i as u64;
        periodic.push(replay(make(seed + 1)?, spec, requests, &per_cfg, ep)?);
        periodic2.push(replay(make(seed + 2)?, spec, requests, &per_cfg, ep)?);
    }
    let steps: usize = periodic.iter().map(|r| r.steps).sum();
    let per_seconds: f64 = periodic.iter().map(|r| r.seconds).sum();
    let noise = mean_mse(&periodic, &periodic2);
    let pct = |n: usize| {
        if steps == 0 {
            0.0
        } else {
            100.0 * (1.0 - n as f64 / steps as f64)
        }
    };
    let per_re: usize = periodic.iter().map(|r| r.reassessments).sum();
    let mut rows = vec![SweepRow {
        app: app.into(),
        mode: "periodic".into(),
        delta: None,
        episodes: episodes.len(),
        steps,
        reassessments: per_re,
        fewer_than_periodic_pct: pct(per_re),
        seconds: per_seconds,
        time_ratio: 1.0,
        mse: 0.0,
        periodic_noise_mse: noise,
    }];
    for &delta in deltas {
        let cfg = MonitorConfig {
            trigger: Trigger::Surprise { delta },
            ..base.clone()
        };
        let mut runs = Vec::new();
        for (i, ep) in episodes.iter().enumerate() {
            runs.push(replay(
                make(1000 * i as u64 + 3)?,
                spec,
                requests,
                &cfg,
                ep,
            )?);
        }
        let re: usize = runs.iter().map(|r| r.reassessments).sum();
        let secs: f64 = runs.iter().map(|r| r.seconds).sum();
        rows.push(SweepRow {
            app: app.into(),
            mode: "etgoa".into(),
            delta: Some(delta),
            episodes: episodes.len(),
            steps,
            reassessments: re,
            fewer_than_periodic_pct: pct(re),
            seconds: secs,
            time_ratio: if per_seconds > 0.0 {
                secs / per_seconds
            } else {
                0.0
            },
            mse: mean_mse(&runs, &periodic),
            periodic_noise_mse: noise,
        });
    }
    Ok(rows)
}

/// Spread–skill calibration of a forecaster on recorded episodes (held out from the
/// ones it is evaluated on): from every `stride`-th step of each episode, forecast
/// `samples` trajectories from the observed history and compare, for each lead time
/// ℓ = 1..=`max_lead` and state dimension d, the squared error of the forecast mean
/// r² = (x − μ)² with the forecast's own variance s². The extra error the forecast
/// does not know about is e_d(ℓ) = √max(0, mean r² − mean s²) — additive variance
/// inflation as in ensemble-forecast calibration. Rows are made non-decreasing in ℓ
/// (a running maximum: errors do not shrink with lead time, and sparse long leads
/// stay conservative); leads never reached repeat the last row. `make(i)` builds the
/// forecaster of episode i (its own scenario). Returns `[ℓ − 1][d]`.
pub fn calibrate_model_error<F: Forecaster>(
    episodes: &[RecordedEpisode],
    mut make: impl FnMut(usize) -> Result<F, CompetencyError>,
    samples: usize,
    stride: usize,
    max_lead: usize,
) -> Result<Vec<Vec<f64>>, CompetencyError> {
    let dim = episodes
        .iter()
        .find_map(|e| e.states.first().map(Vec::len))
        .unwrap_or(0);
    let max_lead = max_lead.max(1);
    let mut r2 = vec![vec![0.0f64; dim]; max_lead];
    let mut s2 = vec![vec![0.0f64; dim]; max_lead];
    let mut count = vec![0usize; max_lead];
    for (i, ep) in episodes.iter().enumerate() {
        let mut f = make(i)?;
        let t_end = ep.states.len().saturating_sub(1);
        for t0 in (0..t_end).step_by(stride.max(1)) {
            let h = History {
                states: ep.states[..=t0].to_vec(),
                tasks: ep.tasks[..=t0.min(ep.tasks.len().saturating_sub(1))].to_vec(),
                actions: ep.actions[..t0.min(ep.actions.len())].to_vec(),
            };
            let fc = f.forecast(&h, samples)?;
            for lead in 1..=max_lead {
                let t = t0 + lead;
                if t > t_end {
                    break;
                }
                let pts = fc.points_at(t);
                if pts.len() < 2 {
                    break;
                }
                let n = pts.len() as f64;
                for d in 0..dim {
                    let mu = pts.iter().map(|p| f64::from(p[d])).sum::<f64>() / n;
                    let var = pts
                        .iter()
                        .map(|p| (f64::from(p[d]) - mu).powi(2))
                        .sum::<f64>()
                        / (n - 1.0);
                    r2[lead - 1][d] += (f64::from(ep.states[t][d]) - mu).powi(2);
                    s2[lead - 1][d] += var;
                }
                count[lead - 1] += 1;
            }
        }
    }
    let mut out: Vec<Vec<f64>> = Vec::with_capacity(max_lead);
    let mut prev = vec![0.0f64; dim];
    for l in 0..max_lead {
        let row: Vec<f64> = if count[l] == 0 {
            prev.clone()
        } else {
            (0..dim)
                .map(|d| {
                    let c = count[l] as f64;
                    ((r2[l][d] - s2[l][d]) / c).max(0.0).sqrt().max(prev[d])
                })
                .collect()
        };
        prev = row.clone();
        out.push(row);
    }
    // Drop trailing rows equal to their predecessor (the last row serves longer leads).
    while out.len() > 1 && out[out.len() - 1] == out[out.len() - 2] {
        out.pop();
    }
    Ok(out)
}

fn mean_mse(a: &[Replay], b: &[Replay]) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for (x, y) in a.iter().zip(b) {
        let cells = x.scores.len() * x.scores.first().map_or(0, Vec::len);
        sum += mse(&x.scores, &y.scores) * cells as f64;
        n += cells;
    }
    if n == 0 { 0.0 } else { sum / n as f64 }
}

#[cfg(test)]
mod tests {
    use super::super::outcomes::{OutcomeRequest, resolve_requests};
    use super::super::synthetic::{Drift, DriftForecaster};
    use super::*;

    #[test]
    fn sweep_on_the_synthetic_system_saves_assessments_with_small_error() {
        let sys = Drift::default();
        let requests = resolve_requests(
            &[OutcomeRequest {
                metric: "success".into(),
                thresholds: vec![],
                threshold: None,
                form: Default::default(),
            }],
            &sys.metrics(),
        )
        .unwrap();
        let episodes: Vec<RecordedEpisode> = [Some((20, -10.0)), None]
            .iter()
            .enumerate()
            .map(|(i, push)| {
                let states = sys.simulate(*push, Some(i as u64 + 10));
                RecordedEpisode {
                    tasks: vec![vec![]; states.len()],
                    actions: vec![vec![]; states.len() - 1],
                    states,
                }
            })
            .collect();
        let base = MonitorConfig {
            samples: 100,
            ..MonitorConfig::default()
        };
        let spec = sys.spec();
        let setup = SweepSetup {
            app: "synthetic",
            spec: &spec,
            requests: &requests,
            base: &base,
            episodes: &episodes,
            deltas: &[0.05],
            period: 1,
        };
        let rows = sweep(setup, |s| Ok(DriftForecaster::new(sys.clone(), s))).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].reassessments, 2 * sys.horizon);
        let et = &rows[1];
        assert!(
            et.reassessments >= 1 && et.reassessments * 4 <= rows[0].reassessments,
            "{et:?}"
        );
        assert!(et.mse < 0.05, "{et:?}");
    }

    #[test]
    fn calibration_finds_no_extra_error_in_an_exact_forecaster_and_some_in_a_biased_one() {
        let sys = Drift::default();
        let episodes: Vec<RecordedEpisode> = (0..3)
            .map(|i| {
                let states = sys.simulate(None, Some(i + 40));
                RecordedEpisode {
                    tasks: vec![vec![]; states.len()],
                    actions: vec![vec![]; states.len() - 1],
                    states,
                }
            })
            .collect();
        let exact = calibrate_model_error(
            &episodes,
            |i| Ok(DriftForecaster::new(sys.clone(), i as u64)),
            200,
            5,
            10,
        )
        .unwrap();
        // Exact model: the sample spread explains the error (up to Monte-Carlo noise).
        for row in &exact {
            assert!(row[0] < 0.5, "{exact:?}");
        }
        // A model that believes the drift is 20% faster is wrong by 0.2·v·ℓ·dt.
        let biased = Drift {
            drift: [sys.drift[0] * 1.2, sys.drift[1]],
            ..sys.clone()
        };
        let cal = calibrate_model_error(
            &episodes,
            |i| Ok(DriftForecaster::new(biased.clone(), i as u64)),
            200,
            5,
            10,
        )
        .unwrap();
        assert_eq!(cal.len(), 10);
        let expect = 0.2 * f64::from(sys.drift[0]) * 10.0;
        assert!(
            (cal[9][0] - expect).abs() < 0.5 * expect,
            "{} vs {expect}",
            cal[9][0]
        );
        assert!(
            cal[9][0] > 2.0 * exact.last().unwrap()[0],
            "{cal:?} {exact:?}"
        );
    }

    #[test]
    fn mse_of_identical_tables_is_zero() {
        let a = vec![vec![0.5, -0.5], vec![1.0, 0.0]];
        assert_eq!(mse(&a, &a), 0.0);
        let b = vec![vec![0.5, -0.5], vec![0.0, 0.0]];
        assert!((mse(&a, &b) - 0.25).abs() < 1e-12);
    }
}
