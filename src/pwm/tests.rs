//! Unit tests of the world models on the linear-Gaussian toy application.

use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

use super::*;
use crate::app::Application;
use crate::app::toy::{LinearGaussian, TOY_APP};
use crate::traj::Scenario;

const NOISE: f64 = 0.05;

fn app() -> Arc<dyn Application> {
    Arc::new(LinearGaussian::new())
}

fn small_config(epochs: usize) -> TrainConfig {
    TrainConfig {
        model: ModelConfig {
            members: 5,
            hidden: 32,
            vae_hidden: 32,
            latent: 2,
            baseline_hidden: 32,
            ..ModelConfig::default()
        },
        epochs,
        batch: 16,
        lr: 5e-3,
        ..TrainConfig::default()
    }
}

/// Trains one stochastic toy model (once per test binary) and returns its directory.
fn trained_dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        tch::set_num_threads(1);
        let app = app();
        let data = generate_data(app.as_ref(), 160, 0.25, "agent", true, 11).expect("data");
        let model = train(
            app.as_ref(),
            &data,
            &small_config(25),
            true,
            None,
            &mut |_| {},
        )
        .expect("train");
        let dir = tempfile::tempdir().expect("tempdir").keep();
        model.save(&dir, "pwm-stochastic").expect("save");
        dir
    })
}

fn forecaster() -> Forecaster {
    Forecaster::load(app(), trained_dir(), "pwm-stochastic").expect("load")
}

fn scenario(p0: f64, v0: f64, goal: f64) -> Scenario {
    Scenario {
        app: TOY_APP.into(),
        seed: 1,
        stochastic: true,
        params: [
            ("p0".to_string(), p0),
            ("v0".to_string(), v0),
            ("goal".to_string(), goal),
            ("noise_std".to_string(), NOISE),
        ]
        .into_iter()
        .collect(),
        hidden: vec!["noise_std".into()],
    }
}

#[test]
fn forecast_shapes_and_determinism_under_a_fixed_seed() {
    let fc = forecaster();
    let sc = scenario(-0.5, 0.0, 0.6);
    let a = fc.forecast(&sc, None, 23, Some(15), 9).unwrap();
    assert_eq!(a.samples.len(), 23);
    assert!(
        a.samples
            .iter()
            .all(|s| s.len() == 16 && s.iter().all(|r| r.len() == 2))
    );
    assert!(
        a.actions
            .iter()
            .all(|s| s.len() == 15 && s.iter().all(|r| r.len() == 1))
    );
    assert!(a.tasks.iter().all(|s| s.len() == 16));
    assert_eq!(a.outcomes.len(), 23);
    assert_eq!(a.members.len(), 23);
    assert_eq!(a.summary.mean.len(), 16);
    assert_eq!(a.summary.q95[3].len(), 2);
    assert_eq!(a.samples[0][0], vec![-0.5, 0.0]);
    let b = fc.forecast(&sc, None, 23, Some(15), 9).unwrap();
    assert_eq!(a.samples, b.samples);
    assert_eq!(a.p_success, b.p_success);
    let c = fc.forecast(&sc, None, 23, Some(15), 10).unwrap();
    assert_ne!(a.samples, c.samples);
}

#[test]
fn forecast_ignores_the_scenario_seed_and_hidden_parameters() {
    let fc = forecaster();
    let a = fc
        .forecast(&scenario(0.2, 0.1, -0.3), None, 10, Some(10), 4)
        .unwrap();
    let mut sc = scenario(0.2, 0.1, -0.3);
    sc.seed = 999;
    sc.params.insert("noise_std".into(), 0.5);
    let b = fc.forecast(&sc, None, 10, Some(10), 4).unwrap();
    assert_eq!(a.samples, b.samples);
}

#[test]
fn variance_split_adds_up_to_the_total_variance() {
    let fc = forecaster();
    let f = fc
        .forecast(&scenario(0.0, 0.0, 0.5), None, 50, Some(12), 3)
        .unwrap();
    for t in 0..=12 {
        for d in 0..2 {
            let tot = f.summary.std[t][d].powi(2);
            let sum = f.summary.aleatoric_var[t][d] + f.summary.epistemic_var[t][d];
            assert!(
                (tot - sum).abs() <= 1e-5 + 1e-3 * tot,
                "t={t} d={d}: {tot} vs {sum}"
            );
        }
    }
}

#[test]
fn training_loss_decreases_on_a_small_synthetic_system() {
    tch::set_num_threads(1);
    let app = app();
    let data = generate_data(app.as_ref(), 48, 0.0, "agent", false, 5).unwrap();
    let mut cfg = small_config(6);
    cfg.model.members = 2;
    let m = train(app.as_ref(), &data, &cfg, false, None, &mut |_| {}).unwrap();
    let t = &m.meta.training;
    assert_eq!(t.ensemble_loss.len(), 6);
    assert!(
        t.ensemble_loss[5] < 0.5 * t.ensemble_loss[0],
        "{:?}",
        t.ensemble_loss
    );
    assert!(
        t.baseline_loss[5] < t.baseline_loss[0],
        "{:?}",
        t.baseline_loss
    );
    assert!(t.vae_loss[5] < t.vae_loss[0], "{:?}", t.vae_loss);
}

#[test]
fn aleatoric_variance_matches_the_true_noise() {
    let fc = forecaster();
    // One step from a known state: s_1 = A s_0 + B u + ε, Var ε = σ² per dimension.
    let f = fc
        .forecast(&scenario(0.0, 0.0, 0.5), None, 2000, Some(1), 1)
        .unwrap();
    let truth = (NOISE * NOISE) as f32;
    for d in 0..2 {
        let alea = f.summary.aleatoric_var[1][d];
        assert!(
            alea > 0.5 * truth && alea < 2.0 * truth,
            "dim {d}: aleatoric {alea} vs true {truth}"
        );
        assert!(f.summary.epistemic_var[1][d] < alea, "dim {d}");
    }
}

#[test]
fn epistemic_variance_grows_away_from_the_training_data() {
    let fc = forecaster();
    let epi = |p0: f64, v0: f64| {
        let f = fc
            .forecast(&scenario(p0, v0, 0.0), None, 200, Some(5), 2)
            .unwrap();
        (1..=5)
            .map(|t| f.summary.epistemic_var[t][0] + f.summary.epistemic_var[t][1])
            .sum::<f32>()
    };
    let inside = epi(0.3, 0.0);
    let outside = epi(8.0, 4.0);
    assert!(outside > 5.0 * inside, "inside {inside}, outside {outside}");
}

#[test]
fn save_load_round_trip_gives_the_same_forecast() {
    let fc = forecaster();
    let dir = tempfile::tempdir().unwrap();
    let model = WorldModel::load(trained_dir(), "pwm-stochastic", app().spec()).unwrap();
    model.save(dir.path(), "copy").unwrap();
    let fc2 = Forecaster::load(app(), dir.path(), "copy").unwrap();
    assert_eq!(fc.meta(), fc2.meta());
    let sc = scenario(0.4, -0.2, -0.4);
    let a = fc.forecast(&sc, None, 12, Some(8), 5).unwrap();
    let b = fc2.forecast(&sc, None, 12, Some(8), 5).unwrap();
    assert_eq!(a.samples, b.samples);
}

#[test]
fn reforecast_from_history_starts_at_the_last_observed_state() {
    let fc = forecaster();
    let sc = scenario(0.0, 0.0, 0.8);
    let states = vec![vec![0.0, 0.0], vec![0.01, 0.1], vec![0.03, 0.2]];
    let actions = vec![vec![1.0], vec![1.0]];
    let f = fc
        .forecast(&sc, Some((&states, &actions)), 8, None, 1)
        .unwrap();
    assert_eq!(f.start_step, 2);
    assert_eq!(f.horizon, 40 - 2);
    assert!(f.samples.iter().all(|s| s[0] == vec![0.03, 0.2]));
}

fn invalid_field(r: Result<Forecast, PwmError>) -> String {
    match r {
        Err(PwmError::Invalid(field, _)) => field,
        other => panic!(
            "expected an invalid-field error, got {:?}",
            other.map(|f| f.horizon)
        ),
    }
}

#[test]
fn bad_input_is_rejected_naming_the_field() {
    let fc = forecaster();
    let sc = scenario(0.0, 0.0, 0.5);
    assert_eq!(
        invalid_field(fc.forecast(&sc, None, 10, Some(0), 1)),
        "horizon"
    );
    assert_eq!(
        invalid_field(fc.forecast(&sc, None, 10, Some(100_000), 1)),
        "horizon"
    );
    assert_eq!(invalid_field(fc.forecast(&sc, None, 0, None, 1)), "samples");
    assert_eq!(
        invalid_field(fc.forecast(&sc, None, 1_000_000, None, 1)),
        "samples"
    );
    let mut bad = sc.clone();
    bad.params.insert("p0".into(), f64::NAN);
    assert_eq!(
        invalid_field(fc.forecast(&bad, None, 10, None, 1)),
        "scenario.params.p0"
    );
    let states = vec![vec![0.0, 0.0, 1.0]];
    assert_eq!(
        invalid_field(fc.forecast(&sc, Some((&states, &[])), 10, None, 1)),
        "history.states[0]"
    );
    let states = vec![vec![0.0, 0.0], vec![f32::NAN, 0.0]];
    let actions = vec![vec![0.0]];
    assert_eq!(
        invalid_field(fc.forecast(&sc, Some((&states, &actions)), 10, None, 1)),
        "history.states[1][0]"
    );
    let mut other = sc.clone();
    other.app = "pusher".into();
    assert_eq!(
        invalid_field(fc.forecast(&other, None, 10, None, 1)),
        "scenario.app"
    );
}

#[test]
fn thresholds_parse_and_count_samples() {
    let th: Threshold = "time_to_goal<=1.5".parse().unwrap();
    assert_eq!(th.metric, "time_to_goal");
    assert_eq!(th.op, CmpOp::Le);
    assert!("time_to_goal<=abc".parse::<Threshold>().is_err());
    assert!("<=3".parse::<Threshold>().is_err());
    let fc = forecaster();
    let opts = ForecastOptions {
        samples: 40,
        thresholds: vec![th.clone(), "time_to_goal>1000".parse().unwrap()],
        ..Default::default()
    };
    let f = fc
        .forecast_with(&scenario(0.0, 0.0, 0.5), None, &opts)
        .unwrap();
    let want = f.outcomes.iter().filter(|o| th.holds(o)).count() as f64 / 40.0;
    assert_eq!(f.probabilities["time_to_goal<=1.5"], want);
    assert_eq!(f.probabilities["time_to_goal>1000"], 0.0);
    assert!(f.p_success >= f.probabilities["time_to_goal<=1.5"]);
}

#[test]
fn bf16_rollout_stays_close_to_f32() {
    let fc = forecaster();
    let sc = scenario(-0.3, 0.1, 0.4);
    let run = |precision| {
        let opts = ForecastOptions {
            samples: 300,
            horizon: Some(20),
            seed: 8,
            precision,
            ..Default::default()
        };
        fc.forecast_with(&sc, None, &opts).unwrap()
    };
    let a = run(Precision::F32);
    let b = run(Precision::Bf16);
    for t in [5, 10, 20] {
        for d in 0..2 {
            let (ma, mb) = (a.summary.mean[t][d], b.summary.mean[t][d]);
            assert!(
                (ma - mb).abs() < 0.02 + 0.05 * ma.abs(),
                "t={t} d={d}: {ma} vs {mb}"
            );
        }
    }
    assert!((a.p_success - b.p_success).abs() < 0.1);
}

#[test]
fn training_resumes_from_its_checkpoint_after_a_stop() {
    tch::set_num_threads(1);
    let app = app();
    let data = generate_data(app.as_ref(), 24, 0.0, "agent", false, 9).unwrap();
    let mut cfg = small_config(2);
    cfg.model.members = 2;
    let ckpt = tempfile::tempdir().unwrap();
    // Stop as soon as the first epoch (of 3 × 2) has been checkpointed.
    let epochs_seen = std::cell::Cell::new(0usize);
    let r = train_with(
        app.as_ref(),
        &data,
        &cfg,
        false,
        Some(ckpt.path()),
        &mut |_| epochs_seen.set(epochs_seen.get() + 1),
        &|| epochs_seen.get() >= 1,
    );
    assert!(matches!(r, Err(PwmError::Cancelled)), "{:?}", r.map(|_| ()));
    assert!(ckpt.path().join("checkpoint.json").exists());
    // The same run again resumes at epoch 2 and completes all phases.
    let mut done = Vec::new();
    let m = train(
        app.as_ref(),
        &data,
        &cfg,
        false,
        Some(ckpt.path()),
        &mut |p| done.push(p.done),
    )
    .unwrap();
    assert_eq!(done, vec![2, 3, 4, 5, 6]);
    assert_eq!(m.meta.training.ensemble_loss.len(), 2);
    assert_eq!(m.meta.training.vae_loss.len(), 2);
    assert_eq!(m.meta.training.baseline_loss.len(), 2);
    // Other settings do not pick up that checkpoint: training starts over.
    let mut other = cfg.clone();
    other.seed += 1;
    let mut first = None;
    train(
        app.as_ref(),
        &data,
        &other,
        false,
        Some(ckpt.path()),
        &mut |p| {
            first.get_or_insert(p.done);
        },
    )
    .unwrap();
    assert_eq!(first, Some(1));
}

/// The fused rollout (one in-place Rust pass per GRU step, head included) against a
/// plain reference built from the training-side layers, float32: same trajectories.
#[test]
fn fused_rollout_matches_the_reference_loop() {
    use super::bench::{BENCH_A, BENCH_K, BENCH_S, MlpAgent, bench_model};
    use super::forecast::{Rollouter, Start};
    use crate::app::BatchPolicy;
    tch::set_num_threads(1);
    let (model, spec) = bench_model();
    let agent = MlpAgent::new(BENCH_S, BENCH_K, BENCH_A, 5);
    let s0 = vec![
        (0..BENCH_S)
            .map(|i| 0.1 * i as f32 - 0.3)
            .collect::<Vec<f32>>(),
    ];
    let task = vec![0.2f32, -0.1, 0.4];
    let start = Start {
        states: &s0,
        actions: &[],
        task: &task,
    };
    let (n, steps) = (10usize, 12usize);
    let ro = Rollouter::new(&model, &spec);
    let out = ro.run(
        &agent,
        ModelKind::Ensemble,
        Precision::F32,
        &start,
        n,
        steps,
        3,
    );
    let (m, g) = (out.members, out.groups);
    tch::no_grad(|| {
        let ens = &model.nets.ens;
        let (mu, sd) = model.meta.norm.in_tensors();
        let (dmu, dsd) = model.meta.norm.d_tensors();
        let fl = (tch::Kind::Float, tch::Device::Cpu);
        let mut s = tch::Tensor::from_slice(&s0[0])
            .view([1, 1, -1])
            .expand([m, g, -1], false)
            .contiguous();
        let k = tch::Tensor::from_slice(&task)
            .view([1, 1, -1])
            .expand([m, g, -1], false);
        let tasks2 = k.reshape([m * g, -1]);
        let mut h = tch::Tensor::zeros([m, g, ens.gru.hidden], fl);
        let mut worst = 0f64;
        for t in 0..steps {
            let a = agent
                .act_batch(&s.view([m * g, -1]), &tasks2)
                .clamp(-1.0, 1.0)
                .view([m, g, -1]);
            let x = (tch::Tensor::cat(&[&s, &a, &k.contiguous()], 2) - &mu) / &sd;
            h = ens.gru.cell(&ens.gru.input_proj(&x), &h);
            s = &s + ens.head.forward(&h) * &dsd + &dmu;
            let got = out.states.get(t as i64 + 1).view([m, g, -1]);
            worst = worst.max((&got - &s).abs().max().double_value(&[]));
        }
        assert!(
            worst < 1e-4,
            "fused rollout differs from the reference by {worst}"
        );
    });
}

#[test]
fn training_windows_score_every_step_exactly_once() {
    use super::train::make_spans;
    let lengths = [1i64, 5, 64, 65, 100, 300, 0, 47];
    for (window, burn_in) in [(64usize, 16usize), (16, 4), (10, 9), (0, 0), (8, 0)] {
        let spans = make_spans(&lengths, window, burn_in);
        for (j, &t) in lengths.iter().enumerate() {
            let mut scored = vec![0u32; t.max(0) as usize];
            for s in spans.iter().filter(|s| s.traj == j as i64) {
                assert!(s.start >= 0 && s.start + s.len <= t, "{s:?} inside {t}");
                if window > 0 {
                    assert!(s.len <= window as i64, "{s:?} longer than {window}");
                }
                // A window that does not start at step 0 warms up on at least
                // `burn_in` true steps.
                if s.start > 0 {
                    assert!(s.skip >= burn_in as i64, "{s:?} burn-in");
                } else {
                    assert_eq!(s.skip, 0);
                }
                for p in s.skip..s.len {
                    scored[(s.start + p) as usize] += 1;
                }
            }
            assert!(
                scored.iter().all(|&c| c == 1),
                "window {window}/{burn_in}, length {t}: {scored:?}"
            );
        }
    }
}

#[test]
fn data_until_a_transition_budget_interleaves_agent_episodes() {
    let app = app();
    let data = generate_data_until(app.as_ref(), 500, 1000, 0.5, "agent", true, 3).unwrap();
    let steps: usize = data.iter().map(|t| t.len()).sum();
    assert!(steps >= 500, "{steps} transitions");
    // Chunks of 32 episodes: the budget is not overshot by more than one chunk.
    let without_last_chunk: usize = data[..data.len().saturating_sub(32)]
        .iter()
        .map(|t| t.len())
        .sum();
    assert!(without_last_chunk < 500, "{without_last_chunk}");
    let agent = data.iter().filter(|t| t.policy != "random").count();
    assert!(
        agent.abs_diff(data.len() / 2) <= 1,
        "{agent} of {}",
        data.len()
    );
    assert_eq!(data[0].policy, "random");
    assert_ne!(data[1].policy, "random");
}

#[test]
fn a_state_dimension_that_never_changes_gets_a_zero_delta_scale() {
    // Data of the toy with a third, constant state column appended (like the UAV's
    // payload): its Δ std is 0 (so every model predicts no change and no noise
    // there), its normalised targets are 0, and the moving dims are unaffected.
    let app = app();
    let mut data = generate_data(app.as_ref(), 6, 0.0, "agent", true, 4).unwrap();
    for t in &mut data {
        for s in &mut t.states {
            s.push(0.7);
        }
    }
    let mut spec = app.spec().clone();
    spec.state
        .push(crate::traj::Dim::new("c", "", 0.0, 1.0, "constant"));
    let norm = Normalizer::fit(&spec, &data);
    assert_eq!(norm.d_std[2], 0.0);
    assert_eq!(norm.d_mean[2], 0.0);
    assert!(
        norm.d_std[0] > 0.0 && norm.d_std[1] > 0.0,
        "{:?}",
        norm.d_std
    );
    // Inputs keep the floor of 1 (a constant input is centred, not divided by 0).
    assert_eq!(norm.in_std[2], 1.0);
    let ds = super::data::Dataset::build(&spec, &norm, &data);
    let y = ds.y.narrow(2, 2, 1);
    assert_eq!(y.abs().max().double_value(&[]), 0.0);
    assert!(ds.y.isfinite().all().int64_value(&[]) == 1);
}

/// A periodic state dimension (an angle over the whole circle) stays in `[−π, π)`
/// in forecasts however far it turns, as the simulator reports it.
#[test]
fn periodic_dimensions_are_wrapped_in_rollouts() {
    use super::bench::{BENCH_A, BENCH_K, BENCH_S, MlpAgent, bench_model};
    use super::forecast::{Rollouter, Start};
    tch::set_num_threads(1);
    let (mut model, mut spec) = bench_model();
    let pi = std::f32::consts::PI;
    spec.state[0] = crate::traj::Dim::new("angle", "rad", -pi, pi, "");
    // Steps of a few tenths of a radian from 3.0 rad, 0.14 below +π: the angle
    // crosses ±π, while one step stays far below π, so a wrapped jump of more than π
    // between two steps can only be a crossing.
    model.meta.norm.d_std[0] = 0.3;
    let agent = MlpAgent::new(BENCH_S, BENCH_K, BENCH_A, 5);
    let mut s0 = vec![0.1f32; BENCH_S];
    s0[0] = 3.0;
    let states = vec![s0];
    let task = vec![0.2f32; BENCH_K];
    let start = Start {
        states: &states,
        actions: &[],
        task: &task,
    };
    let horizon = 30;
    for kind in [ModelKind::Ensemble, ModelKind::Vae, ModelKind::Baseline] {
        let out =
            Rollouter::new(&model, &spec).run(&agent, kind, Precision::F32, &start, 20, horizon, 1);
        let a = out.states.narrow(2, 0, 1);
        let (lo, hi) = (a.min().double_value(&[]), a.max().double_value(&[]));
        assert!(
            lo >= -std::f64::consts::PI - 1e-6 && hi < std::f64::consts::PI + 1e-6,
            "{kind:?}: {lo}..{hi}"
        );
        // It did move: not all samples stay at the start value.
        assert!(
            (&a - 3.0).abs().max().double_value(&[]) > 0.5,
            "{kind:?}: the angle never moved"
        );
        // Consecutive values of one sample: a jump of more than π is a crossing
        // of ±π (an unwrapped step is ~0.3 rad); at least one sample crossed.
        let t = horizon as i64;
        let jumps = (a.narrow(0, 1, t) - a.narrow(0, 0, t)).abs();
        let crossings = jumps
            .gt(std::f64::consts::PI)
            .sum(tch::Kind::Int64)
            .int64_value(&[]);
        assert!(crossings > 0, "{kind:?}: the angle never crossed ±π");
        // Away from the crossings the steps stay small, as the model predicts them.
        let small = jumps.lt(1.5).sum(tch::Kind::Int64).int64_value(&[]);
        assert_eq!(
            small + crossings,
            jumps.numel() as i64,
            "{kind:?}: a step of 1.5..π rad"
        );
    }
}
