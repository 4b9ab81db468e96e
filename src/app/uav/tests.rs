//! Physics-sanity, determinism and validation tests of the UAV application.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::app::{Agent, EpisodeRequest, Expectations, run_episode};

fn base_scenario() -> Scenario {
    let mut params = std::collections::BTreeMap::new();
    for (name, lo, hi, ..) in scenario::PARAMS {
        params.insert(name.to_string(), (lo + hi) / 2.0);
    }
    let set = |p: &mut std::collections::BTreeMap<String, f64>, k: &str, v: f64| {
        p.insert(k.to_string(), v);
    };
    set(&mut params, "start_alt", 60.0);
    set(&mut params, "start_yaw", 0.0);
    set(&mut params, "start_speed", 14.0);
    set(&mut params, "wind_speed", 0.0);
    set(&mut params, "wind_vertical", 0.0);
    set(&mut params, "gust_amplitude", 0.0);
    set(&mut params, "temperature", 20.0);
    set(&mut params, "payload", 0.0);
    set(&mut params, "battery_init", 1.0);
    set(&mut params, "n_buildings", 0.0);
    set(&mut params, "turbulence", 0.0);
    // Goals far away so that nothing ends the flight early.
    set(&mut params, "goal0_distance", 420.0);
    set(&mut params, "goal0_bearing", 1.3);
    set(&mut params, "goal1_distance", 420.0);
    set(&mut params, "goal1_bearing", -1.3);
    Scenario {
        app: "uav".into(),
        seed: 3,
        stochastic: false,
        params,
        hidden: vec![],
    }
}

/// Flies a fixed action for `steps` control steps; returns the states.
fn fly(s: &Scenario, action: [f32; 4], steps: usize) -> Vec<Vec<f32>> {
    let mut sim = UavSimulator::new();
    let obs = sim.reset(s).unwrap();
    let mut out = vec![obs.state];
    for _ in 0..steps {
        let r = sim.step(&action);
        out.push(r.obs.state);
        if r.done.is_some() {
            break;
        }
    }
    out
}

fn trim_action(payload: f32, v: f32) -> [f32; 4] {
    let a = aero::Airframe::techpod();
    let rho = weather::air_density(20.0, 60.0);
    let (_, e, t) = a.trim(a.mass + payload, rho, v);
    [0.0, e, 0.0, t]
}

#[test]
fn level_flight_at_cruise_thrust_roughly_holds_altitude() {
    let s = base_scenario();
    let states = fly(&s, trim_action(0.0, 14.0), 50); // 10 s
    assert_eq!(states.len(), 51, "ended early");
    let z0 = states[0][idx::Z];
    for st in &states {
        assert!(
            (st[idx::Z] - z0).abs() < 12.0,
            "altitude drifted to {}",
            st[idx::Z]
        );
    }
    let last = states.last().unwrap();
    assert!(last[idx::ROLL].abs() < 0.3, "rolled {}", last[idx::ROLL]);
    let v = pilot::airspeed(last);
    assert!((8.0..22.0).contains(&v), "airspeed {v}");
}

#[test]
fn zero_thrust_glides_and_descends() {
    let s = base_scenario();
    let mut a = trim_action(0.0, 14.0);
    a[3] = 0.0;
    let states = fly(&s, a, 50);
    assert_eq!(states.len(), 51, "crashed or ended early");
    let z0 = states[0][idx::Z];
    let z1 = states.last().unwrap()[idx::Z];
    assert!(z1 < z0 - 10.0, "did not descend: {z0} -> {z1}");
    // Still flying forward (gliding, not falling): horizontal distance covered.
    let x1 = states.last().unwrap()[idx::X];
    assert!(x1 > 60.0, "covered only {x1} m in 10 s");
    // The battery is untouched.
    assert_eq!(
        states[0][idx::BATTERY],
        states.last().unwrap()[idx::BATTERY]
    );
}

#[test]
fn more_payload_climbs_slower() {
    // The same climb (the proportional pilot climbing from 40 m toward goals at
    // 110 m), 15 s.
    let climb = |payload: f64| {
        let mut s = base_scenario();
        s.params.insert("payload".into(), payload);
        s.params.insert("start_alt".into(), 40.0);
        s.params.insert("goal0_alt".into(), 110.0);
        s.params.insert("goal1_alt".into(), 110.0);
        s.params.insert("goal0_bearing".into(), 0.0);
        let mut sim = UavSimulator::new();
        let mut pilot = PilotAgent::new(0.0);
        let mut obs = sim.reset(&s).unwrap();
        let z0 = obs.state[idx::Z];
        pilot.reset(&s, &obs);
        for _ in 0..75 {
            let a = pilot.act(&obs, &Expectations::default());
            let r = sim.step(&a);
            assert!(r.done.is_none(), "payload {payload}: ended early");
            obs = r.obs;
        }
        obs.state[idx::Z] - z0
    };
    let light = climb(0.0);
    let medium = climb(0.75);
    let heavy = climb(1.5);
    assert!(light > 10.0, "light climbed only {light}");
    assert!(
        medium < light && heavy < medium,
        "{light} > {medium} > {heavy} expected"
    );
    assert!(heavy < light - 5.0, "heavy {heavy} vs light {light}");
}

#[test]
fn battery_drains_with_thrust_and_then_the_uav_glides() {
    let mut s = base_scenario();
    s.params.insert("battery_init".into(), 0.3);
    s.params.insert("temperature".into(), -20.0);
    let mut sim = UavSimulator::new();
    let o = sim.reset(&s).unwrap();
    assert!((o.state[idx::BATTERY] - 0.3 * 0.6).abs() < 1e-4);
    let mut empty_at = None;
    let mut empty_events = 0;
    let mut after = Vec::new(); // states from the step the battery emptied on
    for k in 0..300 {
        let r = sim.step(&[0.0, 0.2, 0.0, 1.0]);
        let empty_now = r
            .events
            .iter()
            .filter(|e| e.kind == "battery_empty")
            .count();
        empty_events += empty_now;
        if empty_now > 0 {
            empty_at = Some(k);
        }
        if empty_at.is_some() {
            after.push(r.obs.state.clone());
        }
        if r.done.is_some() || after.len() > 50 {
            assert!(r.done.is_none(), "ended at step {k}: {:?}", r.done);
            break;
        }
    }
    let k = empty_at.expect("battery never emptied at full thrust");
    assert!(
        k < 100,
        "full thrust lasted {k} steps on a cold 30% battery"
    );
    assert_eq!(empty_events, 1, "one battery_empty event");
    // Then 10 s at full throttle with no energy: the charge stays at 0 and there is no
    // thrust, so the UAV glides (with the elevator held up it pitches through a
    // phugoid): it loses height and keeps flying forward.
    assert_eq!(after.len(), 51);
    for st in &after {
        assert_eq!(st[idx::BATTERY], 0.0, "charge came back");
    }
    let (z0, z1) = (after[0][idx::Z], after[50][idx::Z]);
    assert!(z1 < z0 - GLIDE_MIN_DROP_M, "did not descend: {z0} -> {z1}");
    for (i, st) in after.iter().enumerate() {
        // Heading east (start_yaw 0, no wind): never stops or slides back.
        assert!(
            st[idx::VX] > GLIDE_MIN_FORWARD_SPEED,
            "{i} steps after: forward speed {}",
            st[idx::VX]
        );
    }
    let covered = after[50][idx::X] - after[0][idx::X];
    assert!(
        covered > GLIDE_MIN_DISTANCE_M,
        "covered only {covered} m in 10 s"
    );
}

/// Least height lost in the 10 s after the battery empties (m; about 25 m here).
const GLIDE_MIN_DROP_M: f32 = 10.0;
/// Least forward speed at any step of that glide (m/s; the slowest is about 3 m/s,
/// at the top of a phugoid).
const GLIDE_MIN_FORWARD_SPEED: f32 = 2.0;
/// Least distance flown forward in those 10 s (m; about 98 m here).
const GLIDE_MIN_DISTANCE_M: f32 = 60.0;

#[test]
fn same_seed_same_trajectory_bit_for_bit() {
    let app = UavApp::new();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for stochastic in [false, true] {
        let sc = app
            .sample_scenario(&mut rng, &ScenarioRange::default(), stochastic)
            .unwrap();
        let req = EpisodeRequest {
            scenario: sc,
            policy: "pilot".into(),
            expectations: Expectations::default(),
        };
        let a = run_episode(&app, &req).unwrap();
        let b = run_episode(&app, &req).unwrap();
        assert_eq!(a, b);
        assert!(a.len() > 10);
    }
}

#[test]
fn stochastic_variant_differs_from_deterministic() {
    let mut s = base_scenario();
    s.params.insert("turbulence".into(), 1.0);
    let det = fly(&s, trim_action(0.0, 14.0), 30);
    s.stochastic = true;
    let sto = fly(&s, trim_action(0.0, 14.0), 30);
    assert_ne!(det, sto);
}

#[test]
fn nan_and_out_of_range_scenarios_are_rejected_naming_the_field() {
    let app = UavApp::new();
    let mut s = base_scenario();
    s.params.insert("payload".into(), f64::NAN);
    let e = app.validate_scenario(&s).unwrap_err().to_string();
    assert!(e.contains("params.payload") && e.contains("finite"), "{e}");
    let mut s = base_scenario();
    s.params.insert("wind_speed".into(), 30.0);
    let e = app.validate_scenario(&s).unwrap_err().to_string();
    assert!(e.contains("params.wind_speed"), "{e}");
    let mut s = base_scenario();
    s.params.remove("temperature");
    let e = app.validate_scenario(&s).unwrap_err().to_string();
    assert!(
        e.contains("params.temperature") && e.contains("missing"),
        "{e}"
    );
    let mut s = base_scenario();
    s.params.insert("n_buildings".into(), 1.5);
    let e = app.validate_scenario(&s).unwrap_err().to_string();
    assert!(e.contains("params.n_buildings"), "{e}");
    let mut s = base_scenario();
    s.params.insert("bogus".into(), 1.0);
    let e = app.validate_scenario(&s).unwrap_err().to_string();
    assert!(e.contains("params.bogus"), "{e}");
    // Reset refuses too (the simulator never sees an invalid scenario).
    let mut sim = UavSimulator::new();
    let mut s = base_scenario();
    s.params.insert("start_alt".into(), f64::INFINITY);
    assert!(sim.reset(&s).is_err());
    // Ranges beyond the allowed bounds are refused when sampling.
    let mut r = ScenarioRange::default();
    r.params.insert(
        "payload".into(),
        crate::traj::Interval { min: 0.0, max: 9.0 },
    );
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let e = app
        .sample_scenario(&mut rng, &r, false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("range.payload"), "{e}");
}

#[test]
fn sampled_scenarios_validate_and_conditions_fit_the_default_range() {
    let app = UavApp::new();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for c in app.conditions() {
        for _ in 0..5 {
            let s = app.sample_scenario(&mut rng, &c.range, true).unwrap();
            app.validate_scenario(&s).unwrap();
            for (k, iv) in &c.range.params {
                let v = s.params[k];
                assert!(
                    v >= iv.min && v <= iv.max,
                    "{k}={v} outside condition {}",
                    c.name
                );
            }
            assert_eq!(s.hidden, vec!["turbulence".to_string()]);
        }
    }
}

#[test]
fn crash_into_the_ground_ends_the_episode_and_evaluate_agrees() {
    let app = UavApp::new();
    let mut s = base_scenario();
    s.params.insert("start_alt".into(), 40.0);
    let req = EpisodeRequest {
        scenario: s.clone(),
        policy: "random".into(),
        expectations: Expectations::default(),
    };
    let _ = req;
    // Full nose-down dive.
    let mut sim = UavSimulator::new();
    let o = sim.reset(&s).unwrap();
    let mut states = vec![o.state];
    let mut outcome = None;
    let mut events = vec![];
    for _ in 0..300 {
        let r = sim.step(&[0.0, -1.0, 0.0, 1.0]);
        states.push(r.obs.state);
        events.extend(r.events);
        if let Some(d) = r.done {
            outcome = Some(d);
            break;
        }
    }
    let outcome = outcome.unwrap();
    assert_eq!(outcome.reason, "crash");
    assert!(!outcome.success && outcome.terminated);
    assert!(
        events
            .iter()
            .any(|e| e.kind == "crash" && e.object == "ground")
    );
    assert!(events.iter().any(|e| e.kind == "near_ground"));
    let ev = app.evaluate(&s, &states, &[]);
    assert_eq!(ev.reason, "crash");
    assert_eq!(ev.steps, outcome.steps);
}

#[test]
fn evaluate_finds_the_goal_in_predicted_states() {
    let app = UavApp::new();
    let s = base_scenario();
    let m = Mission::from_scenario(&s).unwrap();
    let mut st = vec![0.0f32; STATE_DIM];
    st[idx::Z] = 60.0;
    st[idx::VX] = 10.0;
    st[idx::BATTERY] = 0.5;
    let mut at_goal = st.clone();
    at_goal[idx::X] = m.goals[1][0];
    at_goal[idx::Y] = m.goals[1][1];
    at_goal[idx::Z] = m.goals[1][2] + 5.0;
    let o = app.evaluate(&s, &[st.clone(), st.clone(), at_goal], &[]);
    assert!(o.success);
    assert_eq!(o.steps, 2);
    assert_eq!(o.metrics["goal_index"], 1.0);
    assert!((o.metrics["time_to_goal"] - 0.4).abs() < 1e-6);
    assert!((o.metrics["min_speed"] - 10.0).abs() < 1e-4);
    assert!((o.metrics["battery_left"] - 0.5).abs() < 1e-6);
}

#[test]
fn min_speed_skips_the_launch_second_and_the_impact_state() {
    let app = UavApp::new();
    let s = base_scenario();
    let mut st = vec![0.0f32; STATE_DIM];
    st[idx::Z] = 60.0;
    st[idx::VX] = 12.0;
    st[idx::BATTERY] = 0.5;
    let mut states = vec![st.clone(); 12];
    // Slow start (set by the scenario), then 12 m/s, a dip to 9 m/s at step 8.
    states[0][idx::VX] = 4.0;
    states[3][idx::VX] = 6.0;
    states[8][idx::VX] = 9.0;
    let o = app.evaluate(&s, &states, &[]);
    assert_eq!(o.reason, "incomplete");
    assert!(
        (o.metrics["min_speed"] - 9.0).abs() < 1e-4,
        "{:?}",
        o.metrics
    );
    // A crash: the impact state's speed is not the flight's.
    let mut crash = states.clone();
    crash[10][idx::Z] = 0.0;
    crash[10][idx::VX] = 1.0;
    let o = app.evaluate(&s, &crash, &[]);
    assert_eq!(o.reason, "crash");
    assert_eq!(o.steps, 10);
    assert!(
        (o.metrics["min_speed"] - 9.0).abs() < 1e-4,
        "{:?}",
        o.metrics
    );
    // A slow flight state after the launch second counts.
    crash[9][idx::VX] = 5.0;
    let o = app.evaluate(&s, &crash, &[]);
    assert!(
        (o.metrics["min_speed"] - 5.0).abs() < 1e-4,
        "{:?}",
        o.metrics
    );
}

#[test]
fn scene_has_the_geometric_elements_and_observables() {
    let app = UavApp::new();
    let mut s = base_scenario();
    s.params.insert("n_buildings".into(), 2.0);
    let scene = app.scene(&s);
    let names: Vec<&str> = scene.elements.iter().map(|e| e.name.as_str()).collect();
    for n in [
        "uav position",
        "uav heading",
        "goal 0",
        "goal 1",
        "ground",
        "wind",
    ] {
        assert!(names.contains(&n), "{n} missing from {names:?}");
    }
    assert_eq!(
        names.iter().filter(|n| n.starts_with("building")).count(),
        2
    );
    let obs: Vec<&str> = scene.observables.iter().map(|o| o.name.as_str()).collect();
    for n in ["temperature", "payload mass", "battery"] {
        assert!(obs.contains(&n));
    }
    s.hidden = vec!["payload".into()];
    let scene = app.scene(&s);
    assert!(!scene.observables.iter().any(|o| o.name == "payload mass"));
}

#[test]
fn render_draws_both_views() {
    let app = UavApp::new();
    let mut s = base_scenario();
    s.params.insert("n_buildings".into(), 1.0);
    let req = EpisodeRequest {
        scenario: s,
        policy: "pilot".into(),
        expectations: Expectations::default(),
    };
    let t = run_episode(&app, &req).unwrap();
    let svg = app.render_svg(&t);
    assert!(svg.starts_with("<svg") && svg.contains("top view") && svg.contains("side view"));
    assert!(svg.contains("goal 1") && svg.contains("building_0"));
}

/// Flies the trained planner for `steps` steps; returns the true states.
fn fly_agent(s: &Scenario, expect: &Expectations, steps: usize) -> Vec<Vec<f32>> {
    let app = UavApp::new();
    let mut agent = app.agent("agent").expect("the shipped world model loads");
    let mut sim = UavSimulator::new();
    let mut obs = sim.reset(s).unwrap();
    agent.reset(s, &obs);
    let mut out = vec![obs.state.clone()];
    for _ in 0..steps {
        let a = agent.act(&obs, expect);
        let r = sim.step(&a);
        out.push(r.obs.state.clone());
        obs = r.obs;
        if r.done.is_some() {
            break;
        }
    }
    out
}

#[test]
fn strategy_hook_keep_altitude_change_small_is_followed() {
    // A goal far above: the unconstrained agent climbs; "keep altitude change
    // small" (score = −|vz|, a hand-written strategy) makes it climb less.
    let mut s = base_scenario();
    s.params.insert("goal0_bearing".into(), 0.0);
    s.params.insert("goal0_alt".into(), 110.0);
    s.params.insert("goal1_alt".into(), 110.0);
    s.params.insert("start_alt".into(), 45.0);
    let free = fly_agent(&s, &Expectations::default(), 40);
    let strategy: crate::app::StrategyScore =
        Arc::new(|_: &[f32], _: &[f32], st: &[f32]| -st[idx::VZ].abs());
    let keep = Expectations {
        strategy: Some("keep altitude change small".into()),
        strategy_score: Some(strategy),
        weight: Some(5.0),
        ..Default::default()
    };
    let kept = fly_agent(&s, &keep, 40);
    let dz = |st: &[Vec<f32>]| (st.last().unwrap()[idx::Z] - st[0][idx::Z]).abs();
    assert!(
        dz(&kept) < dz(&free) - 2.0,
        "altitude change with strategy {} vs without {}",
        dz(&kept),
        dz(&free)
    );
}

#[test]
fn min_speed_expectation_raises_the_ground_speed() {
    // Strong headwind: the unconstrained agent flies slowly over the ground.
    let mut s = base_scenario();
    s.params.insert("goal0_bearing".into(), 0.0);
    s.params.insert("goal0_alt".into(), 60.0);
    s.params.insert("wind_speed".into(), 8.0);
    s.params.insert("wind_from".into(), 0.0);
    let min_speed = |st: &[Vec<f32>]| {
        let tail = &st[10..];
        tail.iter().map(|x| eval::ground_speed(x)).sum::<f32>() / tail.len() as f32
    };
    let free = fly_agent(&s, &Expectations::default(), 40);
    let fast = Expectations {
        min_speed: Some(20.0),
        weight: Some(3.0),
        ..Default::default()
    };
    let quick = fly_agent(&s, &fast, 40);
    assert!(
        min_speed(&quick) > min_speed(&free) + 0.5,
        "mean ground speed with expectation {} vs without {}",
        min_speed(&quick),
        min_speed(&free)
    );
}
