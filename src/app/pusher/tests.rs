//! Pusher tests: determinism, scenario validity, JSON round-trip replay, event
//! recording, evaluation from states, bad input naming the field.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use std::sync::Arc;

use super::*;
use crate::app::{EpisodeRequest, Expectations, run_episode};
use crate::traj::Phase;

fn sample(n: usize, seed: u64, stochastic: bool) -> Vec<Scenario> {
    let app = Pusher::new();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            app.sample_scenario(&mut rng, &ScenarioRange::default(), stochastic)
                .unwrap()
        })
        .collect()
}

fn run(s: &Scenario, policy: &str) -> Trajectory {
    let app = Pusher::new();
    run_episode(
        &app,
        &EpisodeRequest {
            scenario: s.clone(),
            policy: policy.into(),
            expectations: Expectations::default(),
        },
    )
    .unwrap()
}

fn bits(t: &Trajectory) -> Vec<u32> {
    t.states.iter().flatten().map(|x| x.to_bits()).collect()
}

#[test]
fn deterministic_variant_is_bit_for_bit_reproducible() {
    for s in sample(3, 1, false) {
        let a = run(&s, "random");
        let b = run(&s, "random");
        assert_eq!(bits(&a), bits(&b));
        assert_eq!(a, b);
    }
}

#[test]
fn stochastic_variant_is_reproducible_from_its_seed_and_differs_across_seeds() {
    let s = sample(1, 2, true).remove(0);
    assert!(!s.hidden.is_empty());
    for h in &s.hidden {
        assert!(s.params.contains_key(h));
    }
    let a = run(&s, "random");
    assert_eq!(bits(&a), bits(&run(&s, "random")));
    let mut s2 = s.clone();
    s2.seed ^= 1;
    // Same initial configuration, another noise stream (and random torques): the paths differ.
    assert_ne!(bits(&a), bits(&run(&s2, "random")));
}

#[test]
fn stochastic_noise_changes_the_path_for_the_same_actions() {
    let det = sample(1, 3, false).remove(0);
    let mut sto = det.clone();
    sto.stochastic = true;
    let mut a = PusherSim::new();
    let mut b = PusherSim::new();
    Simulator::reset(&mut a, &det).unwrap();
    Simulator::reset(&mut b, &sto).unwrap();
    let mut ev = Vec::new();
    for _ in 0..20 {
        a.step_into(&[0.5, -0.3], &mut ev);
        b.step_into(&[0.5, -0.3], &mut ev);
    }
    assert_ne!(a.state(), b.state());
}

#[test]
fn sampled_scenarios_are_valid_and_inside_the_range() {
    let app = Pusher::new();
    let range: crate::traj::ScenarioRange =
        serde_json::from_str(r#"{"params":{"ball_radius":{"min":0.01,"max":0.02}}}"#).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for _ in 0..200 {
        let s = app.sample_scenario(&mut rng, &range, false).unwrap();
        app.validate_scenario(&s).unwrap();
        let r = s.params["ball_radius"];
        assert!((0.01..=0.02).contains(&r), "{r}");
        let p = scenario::Params::from_scenario(&s).unwrap();
        let d = scenario::dist([p.ball_x, p.ball_y], [p.target_x, p.target_y]);
        assert!(d >= scenario::MIN_BALL_TARGET_DIST);
    }
}

/// The value of a range key in a sampled scenario: a stored parameter, or one of the
/// sampling-only polar coordinates (`ball_dist`, `target_angle` …) recomputed from
/// the stored Cartesian position around the shoulder at the origin.
fn range_value(s: &Scenario, key: &str) -> Option<f64> {
    if let Some(v) = s.params.get(key) {
        return Some(*v);
    }
    let (obj, coord) = key.rsplit_once('_')?;
    let x = *s.params.get(&format!("{obj}_x"))?;
    let y = *s.params.get(&format!("{obj}_y"))?;
    match coord {
        "dist" => Some(x.hypot(y)),
        "angle" => Some(y.atan2(x)),
        _ => None,
    }
}

#[test]
fn named_conditions_sample_inside_their_ranges() {
    let app = Pusher::new();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut checked = std::collections::BTreeSet::new();
    let conditions = app.conditions();
    assert!(!conditions.is_empty());
    for c in &conditions {
        for _ in 0..20 {
            let s = app.sample_scenario(&mut rng, &c.range, false).unwrap();
            for (k, iv) in &c.range.params {
                let v = range_value(&s, k)
                    .unwrap_or_else(|| panic!("{}: `{k}` is neither stored nor derivable", c.name));
                // Stored values are rounded to 6 decimals; the derived ones inherit that.
                assert!(
                    v >= iv.min - 1e-5 && v <= iv.max + 1e-5,
                    "{} {k}={v} outside [{}, {}]",
                    c.name,
                    iv.min,
                    iv.max
                );
                checked.insert(k.clone());
            }
        }
    }
    // Every key of every condition was checked, the sampling-only ones included.
    let keys: std::collections::BTreeSet<String> = conditions
        .iter()
        .flat_map(|c| c.range.params.keys().cloned())
        .collect();
    assert_eq!(checked, keys);
    for k in ["ball_dist", "target_dist", "target_angle"] {
        assert!(checked.contains(k), "{k} was not checked");
    }
}

#[test]
fn scenario_json_round_trip_replays_identically() {
    for s in sample(2, 6, true).into_iter().chain(sample(2, 7, false)) {
        let a = run(&s, "random");
        let text = serde_json::to_string(&a).unwrap();
        let back: Trajectory = serde_json::from_str(&text).unwrap();
        assert_eq!(back.scenario, s);
        let b = run(&back.scenario, "random");
        assert_eq!(bits(&a), bits(&b));
        assert_eq!(a.events, b.events);
        assert_eq!(a.outcome, b.outcome);
    }
}

#[test]
fn contact_events_are_paired_and_name_parts() {
    let mut seen = 0;
    for s in sample(10, 8, false) {
        let t = run(&s, "random");
        let mut open: std::collections::BTreeMap<String, usize> = Default::default();
        for e in t.events.iter().filter(|e| e.kind == "contact") {
            assert!(PARTS.contains(&e.object.as_str()), "{}", e.object);
            match e.phase {
                Phase::Start => assert!(open.insert(e.object.clone(), e.step).is_none()),
                Phase::End => {
                    let start = open.remove(&e.object).expect("end without start");
                    assert_eq!(e.value, Some((e.step - start) as f64));
                    seen += 1;
                }
                Phase::Instant => panic!("contact events are start/end"),
            }
        }
        assert!(open.is_empty(), "open contacts at episode end: {open:?}");
    }
    assert!(
        seen > 0,
        "random flailing should touch the ball at least once in 10 episodes"
    );
}

#[test]
fn a_ball_rolling_into_a_wall_records_the_wall_contact() {
    let app = Pusher::new();
    let mut s = sample(1, 9, false).remove(0);
    // Arm folded away to the west, ball near the east wall, pushed east by the first step.
    s.params.insert("q1".into(), std::f64::consts::PI);
    s.params.insert("q2".into(), 0.0);
    s.params.insert("ball_x".into(), 0.44);
    s.params.insert("ball_y".into(), 0.0);
    s.params.insert("target_x".into(), 0.0);
    s.params.insert("target_y".into(), 0.3);
    app.validate_scenario(&s).unwrap();
    let mut sim = PusherSim::new();
    Simulator::reset(&mut sim, &s).unwrap();
    // Give the ball an eastward push through the simulator's own API.
    sim.push_ball_for_test([1.0, 0.0]);
    let mut ev = Vec::new();
    for _ in 0..10 {
        sim.step_into(&[0.0, 0.0], &mut ev);
    }
    assert!(
        ev.iter()
            .any(|e| e.object == "wall_east" && e.phase == Phase::Start),
        "{ev:?}"
    );
}

#[test]
fn evaluate_from_states_matches_the_simulator_outcome() {
    let app = Pusher::new();
    for s in sample(6, 10, false) {
        let t = run(&s, "expert");
        let o = app.evaluate(&s, &t.states, &t.tasks);
        assert_eq!(o, t.outcome);
    }
}

#[test]
fn bad_scenarios_name_the_field() {
    let app = Pusher::new();
    let base = sample(1, 11, false).remove(0);
    let check = |edit: &dyn Fn(&mut Scenario), field: &str| {
        let mut s = base.clone();
        edit(&mut s);
        let e = app.validate_scenario(&s).unwrap_err().to_string();
        assert!(e.contains(field), "{e} should name {field}");
    };
    check(
        &|s| {
            s.params.insert("ball_x".into(), 0.49);
        },
        "params.ball_x",
    );
    check(
        &|s| {
            s.params.insert("ball_y".into(), f64::NAN);
        },
        "params.ball_y",
    );
    check(
        &|s| {
            s.params.insert("ball_radius".into(), -0.01);
        },
        "params.ball_radius",
    );
    check(
        &|s| {
            s.params.remove("target_x");
        },
        "params.target_x",
    );
    check(
        &|s| {
            s.params.insert("wind".into(), 1.0);
        },
        "params.wind",
    );
    check(
        &|s| {
            s.app = "uav".into();
        },
        "app",
    );
}

#[test]
fn scene_has_the_report_elements_and_roles() {
    let app = Pusher::new();
    let s = sample(1, 12, false).remove(0);
    let scene = app.scene(&s);
    for name in [
        "origin",
        "upper arm",
        "forearm",
        "elbow",
        "hand",
        "ball center",
        "ball edge",
        "target center",
        "target edge",
        "east wall",
        "north-east corner",
    ] {
        assert!(scene.elements.iter().any(|e| e.name == name), "{name}");
    }
    let roles: Vec<&String> = scene.elements.iter().flat_map(|e| &e.roles).collect();
    for r in [
        "wall closest to target",
        "corner furthest from ball",
        "wall center closest to target",
    ] {
        assert_eq!(roles.iter().filter(|x| x.as_str() == r).count(), 1, "{r}");
    }
    assert!(scene.observables.iter().any(|o| o.name == "ball radius"));
    assert!(scene.observables.iter().any(|o| o.name == "ball mass"));
}

#[test]
fn render_draws_an_svg() {
    let s = sample(1, 13, false).remove(0);
    let t = run(&s, "random");
    let svg = Pusher::new().render_svg(&t);
    assert!(svg.starts_with("<svg") && svg.contains("polyline") && svg.ends_with("</svg>"));
}

#[test]
fn shipped_agent_loads_and_runs_deterministically() {
    let app = Pusher::new();
    let w = app
        .weights()
        .expect("models/pusher/policy.json should load");
    assert_eq!(w.inputs, agent::N_FEATURES);
    let s = sample(1, 14, false).remove(0);
    let a = run(&s, "agent");
    let b = run(&s, "agent");
    assert_eq!(bits(&a), bits(&b));
    for act in &a.actions {
        assert!(act[0].abs() <= TORQUE_MAX[0] && act[1].abs() <= TORQUE_MAX[1]);
    }
}

/// One episode of the committed agent over weights `w`: its states, actions, task.
struct Ep {
    states: Vec<Vec<f32>>,
    actions: Vec<Vec<f32>>,
    task: Vec<f32>,
}

fn episode_with(w: &Arc<MlpWeights>, sc: &Scenario) -> Ep {
    let mut sim = PusherSim::new();
    let mut obs = sim.reset(sc).unwrap();
    let mut agent = MlpAgent::new(w.clone());
    agent.reset(sc, &obs);
    let mut ep = Ep {
        states: vec![obs.state.clone()],
        actions: Vec::new(),
        task: obs.task.clone(),
    };
    loop {
        let a = agent.act(&obs, &Expectations::default());
        let r = sim.step(&a);
        ep.actions.push(a);
        ep.states.push(r.obs.state.clone());
        obs = r.obs;
        if r.done.is_some() {
            return ep;
        }
    }
}

/// A copy of the shipped weights with the experiments' commitment rule.
fn committed_weights() -> Arc<MlpWeights> {
    let mut w = (*Pusher::new().weights().unwrap()).clone();
    w.commitment = train::COMMITTED;
    Arc::new(w)
}

/// Feeds `bp` the states of `episodes` in lock-step (row `i` = episode `i`, a
/// finished episode repeats its last state) after `begin` with the first episode's
/// first `skip` states as history; returns each row's actions from step `skip` on.
fn batch_actions(bp: &dyn BatchPolicy, episodes: &[&Ep], skip: usize) -> Vec<Vec<Vec<f32>>> {
    let n = episodes.len();
    bp.begin(n, &episodes[0].states[..skip], &episodes[0].task);
    let len = episodes.iter().map(|e| e.actions.len()).max().unwrap();
    let mut out = vec![Vec::new(); n];
    for t in skip..len {
        let states: Vec<f32> = episodes
            .iter()
            .flat_map(|e| e.states[t.min(e.states.len() - 1)].clone())
            .collect();
        let tasks: Vec<f32> = episodes.iter().flat_map(|e| e.task.clone()).collect();
        let st = tch::Tensor::from_slice(&states).reshape([n as i64, STATE_DIM as i64]);
        let tk = tch::Tensor::from_slice(&tasks).reshape([n as i64, 2]);
        let a = Vec::<f32>::try_from(bp.act_batch(&st, &tk).flatten(0, -1)).unwrap();
        for (i, e) in episodes.iter().enumerate() {
            if t < e.actions.len() {
                out[i].push(a[2 * i..2 * i + 2].to_vec());
            }
        }
    }
    out
}

#[test]
fn batch_policy_carries_each_samples_option_like_the_per_step_agent() {
    // Agent episodes fed row by row to the batched policy: every row must give
    // exactly the actions the per-step agent took — for the shipped weights and for
    // a committed copy (options held over several steps).
    let scenarios = sample(3, 15, false);
    let app = Pusher::new();
    let shipped = app.weights().unwrap();
    let committed = committed_weights();
    for (w, bp) in [
        (
            shipped,
            crate::contract::Learned::batch_policy(&app).expect("the agent is a batch policy"),
        ),
        (
            committed.clone(),
            Box::new(TchPolicy::new(&committed)) as Box<dyn BatchPolicy>,
        ),
    ] {
        let eps: Vec<Ep> = scenarios.iter().map(|s| episode_with(&w, s)).collect();
        let refs: Vec<&Ep> = eps.iter().collect();
        let got = batch_actions(bp.as_ref(), &refs, 0);
        for (e, g) in eps.iter().zip(&got) {
            assert!(e.actions.len() > 10);
            assert_eq!(&e.actions, g);
        }
        // A forecast from step k: `begin` rebuilds the option memory from the
        // history, so the batched agent goes on exactly as the episode did.
        let k = eps[0].actions.len() / 2;
        let got = batch_actions(bp.as_ref(), &[&eps[0]], k);
        assert_eq!(&eps[0].actions[k..], &got[0][..]);
    }
    // The memory matters for the committed agent: started afresh at step k (a
    // decision at once) it does not always repeat the episode's actions.
    let mut repeats = Vec::new();
    for sc in &scenarios {
        let e = episode_with(&committed, sc);
        for k in (1..e.actions.len()).step_by(3) {
            let mut st = options::OptionState::default();
            repeats.push(e.states[k..].iter().zip(&e.actions[k..]).all(|(s, a)| {
                committed
                    .act_committed(&mut st, s, &e.task, &[0.0; agent::N_PRIMITIVES])
                    .to_vec()
                    == *a
            }));
        }
    }
    assert!(repeats.iter().any(|r| !r), "memory never mattered");
}

#[test]
fn the_committed_agent_decides_only_at_its_decision_points() {
    // The shipped weights carry the shipped rule (decide every step).
    assert_eq!(
        Pusher::new().weights().unwrap().commitment,
        train::SHIPPED_COMMITMENT
    );
    let w = committed_weights();
    let sc = sample(1, 21, false).remove(0);
    let mut sim = PusherSim::new();
    let mut obs = sim.reset(&sc).unwrap();
    let mut agent = MlpAgent::new(w.clone());
    agent.reset(&sc, &obs);
    let (mut decisions, mut steps, mut longest, mut held) = (0, 0, 0, 0);
    loop {
        let a = agent.act(&obs, &Expectations::default());
        let st = *agent.option_state();
        assert!(st.option.is_some());
        if st.timer == 1 {
            decisions += 1;
            held = 0;
        }
        held += 1;
        longest = longest.max(held);
        steps += 1;
        let r = sim.step(&a);
        obs = r.obs;
        if r.done.is_some() {
            break;
        }
    }
    assert!(
        decisions >= 2 && decisions < steps,
        "{decisions} decisions in {steps} steps"
    );
    assert!(longest <= usize::from(w.commitment.hold));
}

#[test]
fn plain_rust_and_tch_forwards_agree_on_visited_states() {
    // States from a real agent episode (moving arm and ball), not only resets.
    let app = Pusher::new();
    let w = app.weights().unwrap();
    let tp = TchPolicy::new(&w);
    let s = sample(2, 16, false);
    let mut feats = Vec::new();
    for sc in &s {
        let t = run(sc, "agent");
        let task = &t.tasks[0];
        for st in t.states.iter().step_by(7) {
            feats.push(agent::features(st, task));
        }
    }
    let n = feats.len();
    assert!(n > 10);
    let flat: Vec<f32> = feats.iter().flatten().copied().collect();
    let x = tch::Tensor::from_slice(&flat).reshape([n as i64, agent::N_FEATURES as i64]);
    let z = Vec::<f32>::try_from(tp.logits(&x).flatten(0, -1)).unwrap();
    let k = agent::N_PRIMITIVES;
    assert_eq!(z.len(), n * k);
    let mut same_choice = 0;
    for (i, f) in feats.iter().enumerate() {
        let r = w.logits(f);
        for j in 0..k {
            let d = (r[j] - z[i * k + j]).abs();
            assert!(
                d <= 1e-4 * (1.0 + r[j].abs()),
                "logit {j} of row {i}: {} vs {}",
                r[j],
                z[i * k + j]
            );
        }
        same_choice += usize::from(agent::argmax(&r) == agent::argmax(&z[i * k..(i + 1) * k]));
    }
    // Arg-max ties within float noise are possible in principle; demand near-total agreement.
    assert!(same_choice + 1 >= n, "{same_choice}/{n} equal choices");
}

#[test]
fn the_policy_is_equivariant_under_the_pens_symmetries() {
    // Rotating the pen by quarter turns or mirroring it changes nothing for the
    // policy but the direction of its pick: same features, mirrored primitive.
    let app = Pusher::new();
    let w = app.weights().unwrap();
    let mirror = agent::Symmetry {
        k: 0,
        reflect: true,
    };
    let mut states = Vec::new();
    for sc in &sample(3, 18, false) {
        let t = run(sc, "agent");
        for st in t.states.iter().step_by(11) {
            states.push((st.clone(), t.tasks[0].clone()));
        }
    }
    let (mut same, mut total) = (0, 0);
    for (s, task) in &states {
        let f = agent::features(s, task);
        let k = w.choose(s, task);
        for g in 0..8u8 {
            let sym = agent::Symmetry {
                k: g % 4,
                reflect: g >= 4,
            };
            let (gs, gt) = (sym.state(s), sym.task(task));
            let gf = agent::features(&gs, &gt);
            for (a, b) in f.iter().zip(&gf) {
                assert!((a - b).abs() < 1e-3, "feature {a} vs {b} under {sym:?}");
            }
            let want = if sym.reflect { mirror.primitive(k) } else { k };
            same += usize::from(w.choose(&gs, &gt) == want);
            total += 1;
        }
    }
    assert!(total > 50);
    // Float noise (the shoulder angle is shifted by a multiple of π/2) may flip a
    // near-tie now and then; demand near-total agreement.
    assert!(same * 100 >= total * 97, "{same}/{total} mirrored picks");
}

#[test]
fn min_speed_expectation_shifts_the_agent_towards_strikes() {
    use crate::app::Expectations;
    let none = agent::expectation_bias(&Expectations::default());
    assert!(none.iter().all(|b| *b == 0.0));
    let fast = Expectations {
        min_speed: Some(0.5),
        ..Default::default()
    };
    let b = agent::expectation_bias(&fast);
    for (c, b) in expert::CANDIDATES.iter().zip(b) {
        if c.sweep != 0.0 {
            assert_eq!(b, 0.0);
        } else if c.reach_through >= agent::STRIKE_REACH {
            assert!(b > 0.0);
        } else {
            assert!(b < 0.0);
        }
    }
    // A strong expectation makes every push a strike; no expectation reproduces `agent`.
    let app = Pusher::new();
    let sc = sample(1, 17, false).remove(0);
    let obs = app.initial_observation(&sc).unwrap();
    let mut plain = app.agent("agent").unwrap();
    plain.reset(&sc, &obs);
    let w = app.weights().unwrap();
    assert_eq!(
        plain.act(&obs, &Expectations::default()),
        w.act(&obs.state, &obs.task).to_vec()
    );
    let strong = Expectations {
        min_speed: Some(1.0),
        weight: Some(100.0),
        ..Default::default()
    };
    let a = plain.act(&obs, &strong);
    let k = agent::argmax(&{
        let mut z = w.primitive_logits(&obs.state, &obs.task);
        for (z, b) in z.iter_mut().zip(agent::expectation_bias(&strong)) {
            *z += b;
        }
        z
    });
    let c = &expert::CANDIDATES[k];
    assert!(c.sweep != 0.0 || c.reach_through >= agent::STRIKE_REACH);
    let target = [obs.task[0], obs.task[1]];
    assert_eq!(a, expert::control(&obs.state, target, c).to_vec());
}

#[test]
fn corrupt_weights_are_a_model_error() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("policy.json");
    std::fs::write(&p, r#"{"inputs": 3, "layers": []}"#).unwrap();
    let e = MlpWeights::load(&p).unwrap_err();
    assert!(matches!(e, AppError::Model(_)), "{e}");
    let e = MlpWeights::load(&dir.path().join("missing.json")).unwrap_err();
    assert!(e.to_string().contains("train-agent"), "{e}");
}

#[test]
fn contact_pattern_reads_the_last_touch() {
    let mut t = run(&sample(1, 18, false).remove(0), "random");
    let ev = |step: usize, object: &str, phase: Phase| crate::traj::Event {
        step,
        kind: "contact".into(),
        subject: "ball".into(),
        object: object.into(),
        phase,
        value: None,
    };
    t.events = vec![];
    assert_eq!(contact_pattern(&t), "no contact");
    // A long touch by two overlapping parts, then a wall: a bank shot.
    t.events = vec![
        ev(10, "hand", Phase::Start),
        ev(12, "link2", Phase::Start),
        ev(13, "hand", Phase::End),
        ev(15, "link2", Phase::End),
        ev(20, "wall_east", Phase::Start),
        ev(21, "wall_east", Phase::End),
    ];
    assert_eq!(contact_pattern(&t), "wall bounce");
    // The same, then a short final touch with no wall after it: a tap.
    t.events
        .extend([ev(30, "hand", Phase::Start), ev(31, "hand", Phase::End)]);
    assert_eq!(contact_pattern(&t), "tap");
    // A final touch of 5 steps: a push (an earlier wall does not count).
    t.events
        .extend([ev(40, "hand", Phase::Start), ev(45, "hand", Phase::End)]);
    assert_eq!(contact_pattern(&t), "push");
}

#[test]
fn cartesian_pushes_move_the_hand_as_commanded_and_stay_in_bounds() {
    use super::expert::{cartesian_velocity, control, hand_velocity, joint_speeds_for};
    // Away from the stretched-arm singularity the damped inverse reproduces the
    // commanded hand velocity closely.
    let mut s = [0.0f32; STATE_DIM];
    s[S_Q1] = 0.4;
    s[S_Q2] = 1.3;
    let v = [0.2f32, -0.1];
    let w = joint_speeds_for(&s, v);
    s[S_DQ1] = w[0];
    s[S_DQ2] = w[1];
    let back = hand_velocity(&s);
    assert!(
        (back[0] - v[0]).abs() < 0.03 && (back[1] - v[1]).abs() < 0.03,
        "{back:?} vs {v:?}"
    );
    // Lined up behind a resting ball: the commanded hand velocity points at the target.
    let cart: Vec<_> = expert::CANDIDATES
        .iter()
        .filter(|c| c.speed > 0.0)
        .collect();
    assert_eq!(cart.len(), 3);
    let mut s = [0.0f32; STATE_DIM];
    s[S_BALL_X] = 0.3;
    s[S_BALL_Y] = 0.0;
    s[S_BALL_R] = 0.02;
    s[S_HAND_X] = 0.3 - 0.046;
    s[S_HAND_Y] = 0.0;
    let target = [0.45f32, 0.0];
    for c in &cart {
        let v = cartesian_velocity(&s, target, c);
        assert!(v[0] > 0.09 && v[1].abs() < 1e-3, "{v:?}");
    }
    // Torques are finite and inside the bounds on sampled states.
    for sc in sample(20, 5, false) {
        let mut sim = PusherSim::new();
        let obs = sim.reset(&sc).expect("valid scenario");
        for c in &cart {
            let tau = control(&obs.state, [obs.task[0], obs.task[1]], c);
            assert!(tau.iter().all(|t| t.is_finite()));
            assert!(tau[0].abs() <= TORQUE_MAX[0] && tau[1].abs() <= TORQUE_MAX[1]);
        }
    }
}

#[test]
fn a_strategy_score_changes_the_pusher_agents_choices() {
    use crate::app::Expectations;
    use std::sync::Arc;
    let app = Pusher::new();
    // Score: keep the hand away from the ball (the opposite of what pushing needs).
    let away: crate::app::StrategyScore = Arc::new(|s: &[f32]| {
        let d = (s[S_HAND_X] - s[S_BALL_X]).hypot(s[S_HAND_Y] - s[S_BALL_Y]);
        (d / 0.2).min(1.0)
    });
    let expect = Expectations {
        strategy_score: Some(away),
        weight: Some(20.0),
        ..Default::default()
    };
    // No score: no bias; a score: the bias ranks primitives by their previews.
    let sc = sample(1, 23, false).remove(0);
    let obs = app.initial_observation(&sc).unwrap();
    assert!(
        agent::strategy_bias(&obs.state, &obs.task, &Expectations::default())
            .iter()
            .all(|b| *b == 0.0)
    );
    let b = agent::strategy_bias(&obs.state, &obs.task, &expect);
    assert!(b.iter().any(|x| (x - b[0]).abs() > 1e-3), "{b:?}");
    let mut changed = 0;
    let mut gap_with = 0.0;
    let mut gap_without = 0.0;
    for sc in sample(6, 31, false) {
        let plain = run(&sc, "agent");
        let biased = run_episode(
            &app,
            &EpisodeRequest {
                scenario: sc.clone(),
                policy: "agent".into(),
                expectations: expect.clone(),
            },
        )
        .unwrap();
        if plain.actions != biased.actions {
            changed += 1;
        }
        let gap = |t: &Trajectory| {
            t.states
                .iter()
                .map(|s| f64::from((s[S_HAND_X] - s[S_BALL_X]).hypot(s[S_HAND_Y] - s[S_BALL_Y])))
                .sum::<f64>()
                / t.states.len() as f64
        };
        gap_without += gap(&plain);
        gap_with += gap(&biased);
    }
    assert!(changed >= 5, "{changed} of 6 episodes changed");
    // The agent follows the score: its hand stays farther from the ball.
    assert!(gap_with > gap_without, "{gap_with} vs {gap_without}");
}
