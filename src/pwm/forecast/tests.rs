//! Tests of the forecast options that need no trained model (the forecasts
//! themselves are tested in `pwm/tests.rs`, on a model trained once).

use super::*;
use crate::traj::Outcome;

fn outcome(success: bool, metrics: &[(&str, f64)]) -> Outcome {
    Outcome {
        success,
        steps: 1,
        terminated: true,
        truncated: false,
        reason: "test".into(),
        metrics: metrics.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
    }
}

#[test]
fn thresholds_round_trip_through_their_labels() {
    for (s, op) in [
        ("t<=1.5", CmpOp::Le),
        ("t<1.5", CmpOp::Lt),
        ("t>=1.5", CmpOp::Ge),
        ("t>1.5", CmpOp::Gt),
    ] {
        let th: Threshold = s.parse().unwrap();
        assert_eq!((th.metric.as_str(), th.op, th.value), ("t", op, 1.5));
        assert_eq!(th.to_string(), s);
    }
    let th: Threshold = " time_to_goal <= 15 ".parse().unwrap();
    assert_eq!(th.to_string(), "time_to_goal<=15");
    for bad in ["t=1", "t<=inf", "t<=NaN", " <=1", "t<="] {
        assert!(bad.parse::<Threshold>().is_err(), "{bad}");
    }
}

#[test]
fn a_threshold_on_a_missing_or_non_finite_metric_does_not_hold() {
    let le: Threshold = "t<=2".parse().unwrap();
    let gt: Threshold = "t>2".parse().unwrap();
    assert!(le.holds(&outcome(false, &[("t", 2.0)])));
    assert!(!gt.holds(&outcome(false, &[("t", 2.0)])));
    assert!(gt.holds(&outcome(false, &[("t", 2.5)])));
    for o in [
        outcome(true, &[]),
        outcome(true, &[("t", f64::NAN)]),
        outcome(true, &[("t", f64::INFINITY)]),
    ] {
        assert!(!le.holds(&o) && !gt.holds(&o));
    }
    let s: Threshold = "success>=1".parse().unwrap();
    assert!(s.holds(&outcome(true, &[])));
    assert!(!s.holds(&outcome(false, &[])));
}

#[test]
fn model_kinds_parse_by_name() {
    for (s, k) in [
        ("vae", ModelKind::Vae),
        ("ensemble", ModelKind::Ensemble),
        ("baseline", ModelKind::Baseline),
    ] {
        assert_eq!(s.parse::<ModelKind>(), Ok(k));
    }
    assert!("gp".parse::<ModelKind>().unwrap_err().contains("vae"));
    assert_eq!(ModelKind::default(), ModelKind::Vae);
}
