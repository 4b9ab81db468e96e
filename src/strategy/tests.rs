//! Pipeline tests: planted strategies in synthetic levels are recovered with
//! exact formulas; feature declarations of Pusher and UAV match what their
//! values read; an end-to-end build and label on simulated Pusher episodes;
//! bad input names the field.

use rand::{Rng, SeedableRng};

use super::model::build_levels;
use super::scores::undeclared_reads;
use super::*;
use crate::contract::{AbstractFeature, Application};

fn features() -> Vec<AbstractFeature> {
    vec![
        AbstractFeature::binary("a", "the lamp being on", &[]),
        AbstractFeature::categorical(
            "b",
            "the noise",
            &[("x", "noise x"), ("y", "noise y"), ("z", "noise z")],
            &[],
        ),
        AbstractFeature::binary("c", "the fan being on", &[]),
    ]
}

/// Three planted groups decided by `s0[0]`: the lamp (and the fan with it)
/// switches on then off, is never on, or is always on; feature `b` is noise.
/// Level rows per trajectory, initial states, planted groups.
type Planted = (Vec<Vec<Vec<u8>>>, Vec<Vec<f64>>, Vec<usize>);

fn planted(n: usize, seed: u64) -> Planted {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut levels = Vec::new();
    let mut s0 = Vec::new();
    let mut group = Vec::new();
    for _ in 0..n {
        let x: f64 = rng.random();
        let y: f64 = rng.random();
        let g = ((x * 3.0) as usize).min(2);
        let len = rng.random_range(20..40);
        let on_at = rng.random_range(4..8);
        let off_at = on_at + rng.random_range(6..10);
        let rows: Vec<Vec<u8>> = (0..len)
            .map(|t| {
                let a = match g {
                    0 => u8::from(t >= on_at && t < off_at),
                    1 => 0,
                    _ => 1,
                };
                vec![a, rng.random_range(0..3), a]
            })
            .collect();
        levels.push(rows);
        s0.push(vec![x, y]);
        group.push(g);
    }
    (levels, s0, group)
}

#[test]
fn planted_strategies_are_recovered_with_exact_formulas() {
    let (levels, s0, group) = planted(300, 5);
    let ids = vec![None; levels.len()];
    for distance in [
        Distance::Stretch,
        Distance::Edit,
        Distance::Dtw { penalty: 0.5 },
    ] {
        let cfg = BuildConfig {
            distance,
            ..BuildConfig::default()
        };
        let m = build_levels("toy", 0.1, &features(), &levels, &s0, &ids, &cfg).unwrap();
        // The noise feature is not deliberate; the planted ones are.
        let f = |n: &str| m.features.iter().find(|f| f.name == n).unwrap();
        assert!(!f("b").kept, "{}", f("b").deliberate);
        assert!(
            f("a").kept && f("a").deliberate > 0.5,
            "{}",
            f("a").deliberate
        );
        // a and c move together: one category; it has the three planted strategies.
        assert_eq!(m.categories.len(), 1, "{:?}", m.category_criterion);
        let c = &m.categories[0];
        assert_eq!(c.features, vec!["a", "c"]);
        assert_eq!(c.strategies.len(), 3, "{}", distance.name());
        for s in &c.strategies {
            assert_eq!(s.member_accuracy, 1.0, "{} {}", s.id, s.formula);
            assert_eq!(s.non_member_accuracy, 1.0, "{} {}", s.id, s.formula);
            assert!(!s.english.is_empty());
        }
        // Labels match the planted groups one to one.
        let mut map = std::collections::BTreeMap::new();
        for (t, g) in group.iter().enumerate() {
            let l = &m.trajectories[t].labels["c1"];
            assert_eq!(map.entry(*g).or_insert_with(|| l.clone()), l);
        }
        assert_eq!(map.len(), 3);
        let distinct: std::collections::BTreeSet<_> = map.values().collect();
        assert_eq!(distinct.len(), 3);
        // The granularity keeps the on/off switches (they last ≥ 6 steps).
        assert!(m.granularity.steps >= 2, "{:?}", m.granularity);
    }
}

#[test]
fn bad_options_and_inputs_name_the_field() {
    let (levels, s0, _) = planted(30, 1);
    let ids = vec![None; levels.len()];
    let bad = BuildConfig {
        k_max: 1,
        ..BuildConfig::default()
    };
    let e = build_levels("toy", 0.1, &features(), &levels, &s0, &ids, &bad).unwrap_err();
    assert!(e.to_string().contains("k_max"), "{e}");
    let few = build_levels(
        "toy",
        0.1,
        &features(),
        &levels[..5],
        &s0[..5],
        &ids[..5],
        &BuildConfig::default(),
    )
    .unwrap_err();
    assert!(few.to_string().contains("trajectories"), "{few}");
    let mut wrong = levels.clone();
    wrong[3][0].pop();
    let e = build_levels(
        "toy",
        0.1,
        &features(),
        &wrong,
        &s0,
        &ids,
        &BuildConfig::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("trajectories[3]"), "{e}");
}

fn simulate(
    app: &dyn Application,
    policy: &str,
    n: usize,
    seed: u64,
) -> Vec<crate::traj::Trajectory> {
    use crate::app::{EpisodeRequest, Expectations, run_episode};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let scenario = app
                .sample_scenario(&mut rng, &Default::default(), false)
                .unwrap();
            run_episode(
                app,
                &EpisodeRequest {
                    scenario,
                    policy: policy.into(),
                    expectations: Expectations::default(),
                },
            )
            .unwrap()
        })
        .collect()
}

#[test]
fn feature_declarations_are_valid_and_complete() {
    // Every declared read exists and no undeclared dimension changes a level.
    let pusher = crate::app::pusher::Pusher::new();
    let uav = crate::app::uav::UavApp::new();
    for (app, policy) in [
        (&pusher as &dyn Application, "random"),
        (&uav as &dyn Application, "pilot"),
    ] {
        let fs = app.abstract_features();
        assert!(fs.len() >= 10, "{}", app.spec().app);
        for f in &fs {
            f.validate(app.spec()).unwrap();
            assert!(f.contextual() >= 1, "{}", f.name);
        }
        for t in simulate(app, policy, 3, 11) {
            let bad = undeclared_reads(app, &t).unwrap();
            assert!(bad.is_empty(), "{}: {bad:?}", app.spec().app);
        }
    }
}

#[test]
fn undeclared_reads_catches_a_wrong_declaration() {
    // A Pusher wrapper that declares nothing for the ball-speed feature.
    struct Lying(crate::app::pusher::Pusher);
    impl Application for Lying {
        fn spec(&self) -> &crate::traj::Spec {
            self.0.spec()
        }
        fn default_range(&self) -> crate::traj::ScenarioRange {
            self.0.default_range()
        }
        fn conditions(&self) -> Vec<crate::traj::NamedCondition> {
            self.0.conditions()
        }
        fn sample_scenario(
            &self,
            rng: &mut dyn rand::RngCore,
            range: &crate::traj::ScenarioRange,
            stochastic: bool,
        ) -> Result<crate::traj::Scenario, crate::contract::AppError> {
            self.0.sample_scenario(rng, range, stochastic)
        }
        fn validate_scenario(
            &self,
            s: &crate::traj::Scenario,
        ) -> Result<(), crate::contract::AppError> {
            self.0.validate_scenario(s)
        }
        fn initial_observation(
            &self,
            s: &crate::traj::Scenario,
        ) -> Result<crate::contract::Observation, crate::contract::AppError> {
            self.0.initial_observation(s)
        }
        fn simulator(&self) -> Box<dyn crate::contract::Simulator> {
            self.0.simulator()
        }
        fn agent(
            &self,
            policy: &str,
        ) -> Result<Box<dyn crate::contract::Agent>, crate::contract::AppError> {
            self.0.agent(policy)
        }
        fn scene(&self, s: &crate::traj::Scenario) -> crate::contract::Scene {
            self.0.scene(s)
        }
        fn outcome_metrics(&self) -> Vec<crate::contract::OutcomeMetric> {
            self.0.outcome_metrics()
        }
        fn evaluate(
            &self,
            s: &crate::traj::Scenario,
            states: &[Vec<f32>],
            tasks: &[Vec<f32>],
        ) -> crate::traj::Outcome {
            self.0.evaluate(s, states, tasks)
        }
        fn render_svg(&self, t: &crate::traj::Trajectory) -> String {
            self.0.render_svg(t)
        }
        fn abstract_features(&self) -> Vec<AbstractFeature> {
            let mut f = self.0.abstract_features();
            for x in f.iter_mut().filter(|x| x.name == "ball_speed") {
                x.reads.clear();
            }
            f
        }
        fn feature_values(
            &self,
            t: &crate::traj::Trajectory,
        ) -> Result<Vec<Vec<f64>>, crate::contract::AppError> {
            self.0.feature_values(t)
        }
    }
    let app = Lying(crate::app::pusher::Pusher::new());
    let ts = simulate(&app, "random", 4, 3);
    let bad: Vec<(String, String)> = ts
        .iter()
        .flat_map(|t| undeclared_reads(&app, t).unwrap())
        .collect();
    assert!(
        bad.iter()
            .any(|(f, d)| f == "ball_speed" && d.starts_with("state.ball_v")),
        "{bad:?}"
    );
}

#[test]
fn end_to_end_build_and_label_on_simulated_pusher_episodes() {
    let app = crate::app::pusher::Pusher::new();
    let ts = simulate(&app, "random", 40, 7);
    let cfg = BuildConfig {
        formula_timeout: std::time::Duration::from_secs(5),
        ..BuildConfig::default()
    };
    let m = build(&app, &ts, &cfg).unwrap();
    assert_eq!(m.n_trajectories, 40);
    assert_eq!(m.features.len(), app.abstract_features().len());
    // 40 trajectories are too few for the discriminator: it does not run, and says so
    assert!(m.symmetries.is_empty() && m.features.iter().all(|f| f.relevant.is_none()));
    assert!(m.notes[0].contains("fewer than 100"), "{}", m.notes[0]);
    assert!(m.granularity.steps >= 1);
    // The JSON round-trips and labels its own trajectories like its classifier.
    let json = serde_json::to_string(&m).unwrap();
    let back: StrategyModel = serde_json::from_str(&json).unwrap();
    let labels = back.label(&app, &ts).unwrap();
    assert_eq!(labels.len(), ts.len());
    assert!(
        back.categories.iter().any(|c| !c.strategies.is_empty()),
        "no category with strategies"
    );
    for c in back.categories.iter().filter(|c| !c.strategies.is_empty()) {
        assert!(c.strategies.len() >= 2);
        let total: usize = c.strategies.iter().map(|s| s.count).sum();
        assert_eq!(total, 40);
        let same = labels
            .iter()
            .zip(&m.trajectories)
            .filter(|(a, b)| a.labels[&c.id] == b.labels[&c.id])
            .count();
        assert!(
            (same as f64 / 40.0 - c.classifier_agreement).abs() < 1e-9,
            "{} {same} {}",
            c.id,
            c.classifier_agreement
        );
    }
    // A trajectory of another application is refused, naming it.
    let mut other = ts.clone();
    other[2].app = "uav".into();
    let e = build(&app, &other, &cfg).unwrap_err().to_string();
    assert!(e.contains("trajectories[2].app"), "{e}");
    let e = back.label(&app, &other).unwrap_err().to_string();
    assert!(e.contains("trajectories[2].app"), "{e}");
}

#[test]
fn symmetry_detection_accepts_the_pens_rotations_and_rejects_time_reversal() {
    use crate::strategy::symmetry::{CONTROL, SymmetryConfig, detect, relevance};
    // Random torques in a square pen: the physics and the scenario distribution are
    // invariant under the pen's rotations and mirrors, not under playing time backwards.
    let app = crate::app::pusher::Pusher::new();
    let ts = simulate(&app, "random", 200, 11);
    let cfg = SymmetryConfig {
        windows_per_trajectory: 8,
        ..SymmetryConfig::default()
    };
    let r = detect(&app, &ts, &cfg);
    let get = |n: &str| r.iter().find(|x| x.transform == n).unwrap();
    for n in ["rotate_90", "mirror_x", "mirror_diagonal"] {
        assert!(get(n).symmetric, "{n}: {:?}", get(n));
    }
    let ctl = get(CONTROL);
    assert!(!ctl.symmetric && ctl.accuracy_interval[0] > 0.6, "{ctl:?}");
    assert!(ctl.n_test > 0 && ctl.accuracy_interval[0] <= ctl.discriminator_accuracy);
    // Relevance: features that read only orientation-free quantities are invariant,
    // the shoulder's turning direction (clockwise becomes counter-clockwise in a
    // mirror) is not.
    let features = app.abstract_features();
    let rel = relevance(&app, &features, &ts, &r, &cfg);
    let of = |n: &str| rel[features.iter().position(|f| f.name == n).unwrap()].unwrap();
    assert!(
        of("ball_target_distance") > 0.99,
        "{}",
        of("ball_target_distance")
    );
    assert!(of("shoulder_rotation") < 0.9, "{}", of("shoulder_rotation"));
    // No detected symmetry: relevance is undefined.
    let none: Vec<_> = r
        .iter()
        .filter(|x| x.transform == CONTROL)
        .cloned()
        .collect();
    assert!(
        relevance(&app, &features, &ts, &none, &cfg)
            .iter()
            .all(Option::is_none)
    );
}

#[test]
fn clear_planted_categories_get_an_unconditional_description_and_no_fallback() {
    let (levels, s0, _) = planted(300, 5);
    let ids = vec![None; levels.len()];
    let m = build_levels(
        "toy",
        0.1,
        &features(),
        &levels,
        &s0,
        &ids,
        &BuildConfig::default(),
    )
    .unwrap();
    let c = &m.categories[0];
    // exact formulas on clear clusters: the unsupervised fallback does not run
    assert!(c.unsupervised.is_none(), "{:?}", c.unsupervised);
    assert_eq!(c.learner, "sltl");
    assert!(c.strategies.iter().all(|s| s.learner == "sltl"));
    // the lamp and the fan always go together: an unconditional formula beyond
    // `true` that holds on every trajectory, at the end of a chain from `true`
    let u = c
        .unconditional
        .as_ref()
        .expect("an unconditional description");
    assert_ne!(u.formula, "true");
    assert_eq!(u.accuracy, 1.0, "{}", u.formula);
    // (the chain's first link accepts every probe: `true`, or what is `true` on them)
    assert_eq!(u.chain.first().map(|l| l.probe_acceptance), Some(1.0));
    assert_eq!(
        u.chain.last().map(|l| l.formula.as_str()),
        Some(u.formula.as_str())
    );
    assert!(u.probe_acceptance < 1.0, "{}", u.probe_acceptance);
    assert!(!u.english.is_empty());
    // it holds whatever the strategy: on members of every strategy
    assert!(c.strategies.len() >= 2);
}

#[test]
fn formulas_that_fall_short_on_unclear_clusters_call_the_unsupervised_learner() {
    let (mut levels, s0, group) = planted(300, 5);
    // every other "on, then off" trajectory switches on a second time: the
    // clusters are no longer sets of identical abstract trajectories
    for (i, rows) in levels.iter_mut().enumerate() {
        if group[i] == 0 && i % 2 == 0 {
            let last_on = rows.iter().rposition(|r| r[0] == 1).unwrap_or(0);
            for t in (last_on + 3)..(last_on + 5).min(rows.len() - 1) {
                rows[t][0] = 1;
                rows[t][2] = 1;
            }
        }
    }
    let ids = vec![None; levels.len()];
    // formulas of one atom cannot separate "on later" from "never on" (both are
    // off at the first step), so the SLTL formulas fall short; every partition
    // counts as unclear
    let cfg = BuildConfig {
        max_size: 1,
        clear_silhouette: 1.0,
        target_accuracy: 1.0,
        formula_timeout: std::time::Duration::from_secs(5),
        ..BuildConfig::default()
    };
    let m = build_levels("toy", 0.1, &features(), &levels, &s0, &ids, &cfg).unwrap();
    let c = &m.categories[0];
    let u = c.unsupervised.as_ref().expect("the fallback ran");
    assert!(u.sltl_mean_accuracy < 1.0, "{u:?}");
    assert!(u.traces >= u.k && u.k >= 2, "{u:?}");
    assert!((0.0..=1.0).contains(&u.mean_accuracy), "{u:?}");
    if u.kept {
        assert!(u.mean_accuracy > u.sltl_mean_accuracy, "{u:?}");
        assert_eq!(c.learner, "unsupervised");
        assert!(c.strategies.iter().all(|s| s.learner == "unsupervised"));
    } else {
        assert_eq!(c.learner, "sltl");
        assert!(c.strategies.iter().all(|s| s.learner == "sltl"));
    }
    // the labels are the kept partition's, every trajectory labelled
    let total: usize = c.strategies.iter().map(|s| s.count).sum();
    assert_eq!(total, levels.len());
    assert!(m.trajectories.iter().all(|t| t.labels.contains_key("c1")));
}
