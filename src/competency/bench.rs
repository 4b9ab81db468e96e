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
    /// Observation steps at which a re-assessment happened.
    pub trigger_steps: Vec<usize>,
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
    let mut trigger_steps = Vec::new();
    for t in 1..ep.states.len() {
        let report = m.observe(ObservedStep {
            t,
            state: ep.states[t].clone(),
            task: ep.tasks.get(t).cloned(),
            action: Some(ep.actions.get(t - 1).cloned().unwrap_or_default()),
        })?;
        if report.triggered {
            trigger_steps.push(t);
        }
        scores.push(m.assessment().scores());
    }
    Ok(Replay {
        scores,
        reassessments: m.assessments() - 1,
        seconds: t0.elapsed().as_secs_f64(),
        steps: ep.states.len() - 1,
        trigger_steps,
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

/// A disturbed episode and its undisturbed twin (same scenario, seeds and agent):
/// the disturbance was injected before step `at` was simulated, so state `at + 1` is
/// the first one it changed.
#[derive(Clone, Debug)]
pub struct DisturbedEpisode {
    /// The episode with the disturbance.
    pub disturbed: RecordedEpisode,
    /// The same episode without it.
    pub twin: RecordedEpisode,
    /// Step of the disturbance.
    pub at: usize,
}

/// Detection of injected disturbances under ET-GOA, one row per δ.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DetectionRow {
    /// Application id.
    pub app: String,
    /// δ.
    pub delta: f64,
    /// Disturbed episodes replayed.
    pub episodes: usize,
    /// Detection window: a trigger at an observation in `at + 1 ..= at + within` counts.
    pub within: usize,
    /// Disturbed episodes with a trigger in the window.
    pub detected: usize,
    /// `detected / episodes`.
    pub detection_rate: f64,
    /// Undisturbed twins with a trigger in the same window (what chance alone gives).
    pub twin_detected: usize,
    /// `twin_detected / episodes`.
    pub twin_rate: f64,
    /// Mean steps from the disturbance to the first trigger in the window (detected ones).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_delay: Option<f64>,
    /// Steps of the undisturbed twins.
    pub twin_steps: usize,
    /// Re-assessments in the undisturbed twins.
    pub twin_reassessments: usize,
}

/// Replays disturbed episodes and their undisturbed twins under ET-GOA for each δ
/// and counts how often a re-assessment follows the disturbance within `within`
/// steps, against the same window of the twin. `make(seed)` builds a forecaster;
/// a disturbed episode and its twin get the same seed.
pub fn detection<F: Forecaster>(
    setup: SweepSetup<'_>,
    disturbed: &[DisturbedEpisode],
    within: usize,
    mut make: impl FnMut(u64) -> Result<F, CompetencyError>,
) -> Result<Vec<DetectionRow>, CompetencyError> {
    let mut rows = Vec::new();
    for (k, &delta) in setup.deltas.iter().enumerate() {
        let cfg = MonitorConfig {
            trigger: Trigger::Surprise { delta },
            ..setup.base.clone()
        };
        let mut row = DetectionRow {
            app: setup.app.into(),
            delta,
            episodes: disturbed.len(),
            within,
            detected: 0,
            detection_rate: 0.0,
            twin_detected: 0,
            twin_rate: 0.0,
            mean_delay: None,
            twin_steps: 0,
            twin_reassessments: 0,
        };
        let mut delays = Vec::new();
        for (i, ep) in disturbed.iter().enumerate() {
            let seed = 7_000 * i as u64 + 31 * k as u64 + 5;
            let window = |r: &Replay| {
                r.trigger_steps
                    .iter()
                    .find(|&&t| t > ep.at && t <= ep.at + within)
                    .map(|&t| t - ep.at)
            };
            let d = replay(make(seed)?, setup.spec, setup.requests, &cfg, &ep.disturbed)?;
            let tw = replay(make(seed)?, setup.spec, setup.requests, &cfg, &ep.twin)?;
            if let Some(delay) = window(&d) {
                row.detected += 1;
                delays.push(delay as f64);
            }
            if window(&tw).is_some() {
                row.twin_detected += 1;
            }
            row.twin_steps += tw.steps;
            row.twin_reassessments += tw.reassessments;
        }
        let n = disturbed.len().max(1) as f64;
        row.detection_rate = row.detected as f64 / n;
        row.twin_rate = row.twin_detected as f64 / n;
        row.mean_delay =
            (!delays.is_empty()).then(|| delays.iter().sum::<f64>() / delays.len() as f64);
        rows.push(row);
    }
    Ok(rows)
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
    fn detection_finds_pushes_within_three_steps_and_not_in_the_twins() {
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
        let rec = |states: Vec<Vec<f32>>| RecordedEpisode {
            tasks: vec![vec![]; states.len()],
            actions: vec![vec![]; states.len() - 1],
            states,
        };
        // The push lands in state `at + 1` (the drift system pushes state `pt`).
        let eps: Vec<DisturbedEpisode> = (0..6u64)
            .map(|i| {
                let at = 15 + 2 * i as usize;
                DisturbedEpisode {
                    disturbed: rec(sys.simulate(Some((at + 1, -6.0)), Some(i + 100))),
                    twin: rec(sys.simulate(None, Some(i + 100))),
                    at,
                }
            })
            .collect();
        let base = MonitorConfig {
            samples: 200,
            ..MonitorConfig::default()
        };
        let spec = sys.spec();
        let setup = SweepSetup {
            app: "synthetic",
            spec: &spec,
            requests: &requests,
            base: &base,
            episodes: &[],
            deltas: &[0.01],
            period: 1,
        };
        let rows = detection(setup, &eps, 3, |s| Ok(DriftForecaster::new(sys.clone(), s))).unwrap();
        assert_eq!(rows.len(), 1);
        let r = &rows[0];
        assert_eq!((r.episodes, r.detected), (6, 6), "{r:?}");
        assert_eq!(r.mean_delay, Some(1.0), "{r:?}");
        assert!(r.twin_detected <= 1, "{r:?}");
        assert!(r.twin_reassessments * 5 < r.twin_steps, "{r:?}");
        // A window that ends before the push lands detects nothing.
        let shifted: Vec<DisturbedEpisode> = eps
            .iter()
            .map(|e| DisturbedEpisode {
                at: e.at - 4,
                ..e.clone()
            })
            .collect();
        let rows = detection(setup, &shifted, 3, |s| {
            Ok(DriftForecaster::new(sys.clone(), s))
        })
        .unwrap();
        assert!(rows[0].detected <= 1, "{:?}", rows[0]);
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
