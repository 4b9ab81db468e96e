//! Outcome requests (which metric, which user thresholds) and the plain-language
//! assessment of a set of Monte-Carlo sample outcomes against them.
//!
//! Start from [`OutcomeRequest`] (what a user asks), [`resolve_requests`] (checks it
//! against the application's [`OutcomeMetric`]s) and [`assess`] (GOA, label,
//! probability of meeting the threshold with a finite-sample confidence interval,
//! expected value with a bootstrap interval, English statements).
//!
//! Binning: for a continuous metric the thresholds e_1 < … < e_m cut the value axis
//! into m+1 bins ordered worst → best. For a higher-is-better metric a value v falls
//! in bin 1 + #{e_j ≤ v}; for a lower-is-better metric (times, distances) in bin
//! m + 1 − #{e_j < v}, so "within 15 s" (v ≤ 15) is acceptable. The user's competency
//! threshold r* is one of the edges; its bin is z*. A binary metric (success) has the
//! two bins fail/succeed with z* = succeed, so GOA = 2·P(success) − 1.
//!
//! A sample whose outcome lacks the metric (the goal was never reached, so there is
//! no time to goal) counts in the worst bin and as falling short; the expected value
//! is taken over the samples that report the metric, and says so.

use serde::{Deserialize, Serialize};

use super::CompetencyError;
use super::goa::{Goa, Label, goa_ordinal, goa_raw};
use super::stats::{self, ProportionInterval};
use crate::app::OutcomeMetric;
use crate::traj::Outcome;

/// Which GOA form to compute for an outcome.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum GoaForm {
    /// Ordinal bins cut by the thresholds (the generalized form; default).
    #[default]
    Ordinal,
    /// The scalar form on raw values against the threshold r* (values are negated,
    /// with r*, for lower-is-better metrics so that "more" always means "better").
    Raw,
}

/// One outcome a user wants assessed, with their competency thresholds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct OutcomeRequest {
    /// Metric name, one of the application's `outcome_metrics()` (e.g. `success`, `time_to_goal`).
    pub metric: String,
    /// Bin edges in the metric's unit, strictly increasing (continuous metrics only).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub thresholds: Vec<f64>,
    /// The user's competency threshold r*: values on its good side are acceptable.
    /// Must be one of `thresholds`; defaults to the only edge when there is one,
    /// and `thresholds` defaults to `[threshold]` when only this is given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub threshold: Option<f64>,
    /// GOA form (default ordinal).
    #[serde(default)]
    pub form: GoaForm,
}

/// An [`OutcomeRequest`] checked against the application's metric list.
#[derive(Clone, Debug, PartialEq)]
pub struct ResolvedOutcome {
    /// The metric as the application describes it.
    pub metric: OutcomeMetric,
    /// Bin edges, strictly increasing (empty for binary metrics).
    pub thresholds: Vec<f64>,
    /// The competency threshold r* (None for binary metrics).
    pub threshold: Option<f64>,
    /// GOA form.
    pub form: GoaForm,
}

impl ResolvedOutcome {
    /// Number of ordinal bins.
    pub fn bins(&self) -> usize {
        if self.metric.binary {
            2
        } else {
            self.thresholds.len() + 1
        }
    }

    /// 1-based lowest acceptable bin z*.
    pub fn z_star(&self) -> usize {
        if self.metric.binary {
            return 2;
        }
        let m = self.thresholds.len();
        let r = self.threshold.unwrap_or(self.thresholds[0]);
        let g = self.thresholds.iter().position(|e| *e == r).unwrap_or(0) + 1;
        if self.metric.higher_is_better {
            g + 1
        } else {
            m + 2 - g
        }
    }

    /// 1-based bin of a value (worst = 1).
    pub fn bin_of(&self, v: f64) -> usize {
        if self.metric.binary {
            return if v >= 0.5 { 2 } else { 1 };
        }
        let m = self.thresholds.len();
        if self.metric.higher_is_better {
            1 + self.thresholds.iter().filter(|e| **e <= v).count()
        } else {
            m + 1 - self.thresholds.iter().filter(|e| **e < v).count()
        }
    }

    /// Whether a value meets the user's threshold.
    pub fn acceptable(&self, v: f64) -> bool {
        self.bin_of(v) >= self.z_star()
    }
}

/// Checks requests against the application's metrics: the metric must exist,
/// thresholds must be finite and strictly increasing, the threshold one of them;
/// binary metrics take no thresholds. Errors name the field (`outcomes[1].thresholds`).
pub fn resolve_requests(
    requests: &[OutcomeRequest],
    metrics: &[OutcomeMetric],
) -> Result<Vec<ResolvedOutcome>, CompetencyError> {
    if requests.is_empty() {
        return Err(CompetencyError::field(
            "outcomes",
            "name at least one outcome metric",
        ));
    }
    requests
        .iter()
        .enumerate()
        .map(|(i, r)| resolve_one(i, r, metrics))
        .collect()
}

fn resolve_one(
    i: usize,
    r: &OutcomeRequest,
    metrics: &[OutcomeMetric],
) -> Result<ResolvedOutcome, CompetencyError> {
    let field = |f: &str| format!("outcomes[{i}].{f}");
    let Some(metric) = metrics.iter().find(|m| m.name == r.metric) else {
        let mut known: Vec<&str> = metrics.iter().map(|m| m.name.as_str()).collect();
        known.sort_unstable();
        return Err(CompetencyError::field(
            field("metric"),
            format!(
                "unknown outcome metric `{}` (known: {})",
                r.metric,
                known.join(", ")
            ),
        ));
    };
    if metric.binary {
        if !r.thresholds.is_empty() || r.threshold.is_some() {
            return Err(CompetencyError::field(
                field("thresholds"),
                format!(
                    "`{}` is a pass/fail outcome and takes no thresholds",
                    metric.name
                ),
            ));
        }
        if r.form == GoaForm::Raw {
            return Err(CompetencyError::field(
                field("form"),
                "the raw form needs a continuous metric",
            ));
        }
        return Ok(ResolvedOutcome {
            metric: metric.clone(),
            thresholds: vec![],
            threshold: None,
            form: r.form,
        });
    }
    let mut thresholds = r.thresholds.clone();
    if thresholds.is_empty() {
        match r.threshold {
            Some(t) => thresholds.push(t),
            None => {
                return Err(CompetencyError::field(
                    field("threshold"),
                    format!(
                        "`{}` is continuous: give a threshold (in {})",
                        metric.name,
                        unit_or(&metric.unit)
                    ),
                ));
            }
        }
    }
    if let Some(j) = thresholds.iter().position(|t| !t.is_finite()) {
        return Err(CompetencyError::field(
            format!("outcomes[{i}].thresholds[{j}]"),
            "must be finite",
        ));
    }
    if let Some(j) = thresholds.windows(2).position(|w| w[0] >= w[1]) {
        return Err(CompetencyError::field(
            field("thresholds"),
            format!(
                "thresholds out of order: must be strictly increasing, but {} is followed by {}",
                thresholds[j],
                thresholds[j + 1]
            ),
        ));
    }
    let threshold = match r.threshold {
        Some(t) if !t.is_finite() => {
            return Err(CompetencyError::field(field("threshold"), "must be finite"));
        }
        Some(t) if !thresholds.contains(&t) => {
            return Err(CompetencyError::field(
                field("threshold"),
                format!("{t} is not one of the thresholds"),
            ));
        }
        Some(t) => t,
        None if thresholds.len() == 1 => thresholds[0],
        None => {
            return Err(CompetencyError::field(
                field("threshold"),
                "several thresholds given: say which one is the competency threshold",
            ));
        }
    };
    if r.form == GoaForm::Raw && thresholds.len() > 1 {
        return Err(CompetencyError::field(
            field("thresholds"),
            "the raw form takes a single threshold",
        ));
    }
    Ok(ResolvedOutcome {
        metric: metric.clone(),
        thresholds,
        threshold: Some(threshold),
        form: r.form,
    })
}

fn unit_or(u: &str) -> &str {
    if u.is_empty() { "its unit" } else { u }
}

/// Reads a metric's value from an outcome: `success` (as 0/1) when the metric is
/// binary and named `success` and not in `metrics`, otherwise `metrics[name]`.
pub fn metric_value(outcome: &Outcome, metric: &OutcomeMetric) -> Option<f64> {
    if let Some(v) = outcome.metrics.get(&metric.name) {
        return v.is_finite().then_some(*v);
    }
    if metric.name == "success" {
        return Some(if outcome.success { 1.0 } else { 0.0 });
    }
    None
}

/// Settings of an assessment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields, default)]
pub struct AssessConfig {
    /// Confidence level of every interval (default 0.9).
    pub confidence: f64,
    /// Interval for probabilities (default Wilson).
    pub interval: ProportionInterval,
    /// Bootstrap resamples for the expected-value and GOA intervals (default 500).
    pub bootstrap: usize,
    /// Seed of the bootstrap (deterministic results).
    pub seed: u64,
}

impl Default for AssessConfig {
    fn default() -> Self {
        Self {
            confidence: 0.9,
            interval: ProportionInterval::Wilson,
            bootstrap: 500,
            seed: 0,
        }
    }
}

impl AssessConfig {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), CompetencyError> {
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err(CompetencyError::field(
                "confidence",
                "must be strictly between 0 and 1",
            ));
        }
        if self.bootstrap > 100_000 {
            return Err(CompetencyError::field(
                "bootstrap",
                "at most 100000 resamples",
            ));
        }
        Ok(())
    }
}

/// The assessment of one outcome over the Monte-Carlo samples.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct OutcomeAssessment {
    /// Metric name.
    pub metric: String,
    /// Metric unit.
    pub unit: String,
    /// Metric description.
    pub description: String,
    /// Whether larger values are better.
    pub higher_is_better: bool,
    /// Pass/fail metric.
    pub binary: bool,
    /// Bin edges used.
    pub thresholds: Vec<f64>,
    /// Competency threshold r*.
    pub threshold: Option<f64>,
    /// GOA form used.
    pub form: GoaForm,
    /// Samples assessed.
    pub n: usize,
    /// Samples whose outcome lacked the metric (counted as falling short; left out
    /// of the expected value and of the raw form).
    pub n_missing: usize,
    /// Partial moments and score.
    pub goa: Goa,
    /// Interval of the GOA score: 2·(interval of p) − 1 for two bins, else a percentile bootstrap.
    pub goa_ci: [f64; 2],
    /// Label of the score.
    pub label: Label,
    /// Probability of each bin, worst → best.
    pub bin_probabilities: Vec<f64>,
    /// Lowest acceptable bin (1-based).
    pub z_star: usize,
    /// Fraction of samples meeting the threshold.
    pub p_acceptable: f64,
    /// Finite-sample interval of `p_acceptable`.
    pub p_acceptable_ci: [f64; 2],
    /// Sample mean (continuous metrics).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean: Option<f64>,
    /// Bootstrap interval of the mean (continuous metrics).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_ci: Option<[f64; 2]>,
    /// Central `confidence` range of the sample values (continuous metrics).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub range: Option<[f64; 2]>,
    /// Plain-language statements.
    pub statements: Vec<String>,
}

/// A whole assessment: one entry per requested outcome.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Assessment {
    /// Monte-Carlo samples the assessment is built from.
    pub n_samples: usize,
    /// Confidence level of the intervals.
    pub confidence: f64,
    /// Per-outcome results, in request order.
    pub outcomes: Vec<OutcomeAssessment>,
    /// All statements, in request order.
    pub statements: Vec<String>,
}

impl Assessment {
    /// The GOA scores in request order.
    pub fn scores(&self) -> Vec<f64> {
        self.outcomes.iter().map(|o| o.goa.score).collect()
    }
}

/// Assesses sample outcomes against resolved requests.
pub fn assess(
    outcomes: &[Outcome],
    requests: &[ResolvedOutcome],
    cfg: &AssessConfig,
) -> Result<Assessment, CompetencyError> {
    cfg.validate()?;
    if outcomes.is_empty() {
        return Err(CompetencyError::field(
            "samples",
            "no forecast samples to assess",
        ));
    }
    let per: Vec<OutcomeAssessment> = requests
        .iter()
        .map(|r| assess_one(outcomes, r, cfg))
        .collect::<Result<_, _>>()?;
    let statements = per
        .iter()
        .flat_map(|o| o.statements.iter().cloned())
        .collect();
    Ok(Assessment {
        n_samples: outcomes.len(),
        confidence: cfg.confidence,
        outcomes: per,
        statements,
    })
}

/// GOA of the sample values; `None` marks a sample whose outcome lacks the metric
/// (e.g. the goal was never reached): it falls in the worst bin of the ordinal form
/// and is left out of the raw form.
fn score_of(values: &[Option<f64>], r: &ResolvedOutcome) -> Result<Goa, CompetencyError> {
    match r.form {
        GoaForm::Raw => {
            let t = r.threshold.unwrap_or(0.0);
            let sign = if r.metric.higher_is_better { 1.0 } else { -1.0 };
            let present: Vec<f64> = values.iter().flatten().map(|v| sign * v).collect();
            goa_raw(&present, sign * t)
        }
        GoaForm::Ordinal => goa_ordinal(&bin_probabilities(values, r), r.z_star()),
    }
}

fn bin_probabilities(values: &[Option<f64>], r: &ResolvedOutcome) -> Vec<f64> {
    let mut counts = vec![0.0; r.bins()];
    for v in values {
        counts[v.map_or(1, |v| r.bin_of(v)) - 1] += 1.0;
    }
    let n = values.len().max(1) as f64;
    counts.iter().map(|c| c / n).collect()
}

fn assess_one(
    outcomes: &[Outcome],
    r: &ResolvedOutcome,
    cfg: &AssessConfig,
) -> Result<OutcomeAssessment, CompetencyError> {
    let values: Vec<Option<f64>> = outcomes
        .iter()
        .map(|o| metric_value(o, &r.metric))
        .collect();
    let present: Vec<f64> = values.iter().flatten().copied().collect();
    let n = values.len();
    let n_missing = n - present.len();
    let goa = score_of(&values, r)?;
    let k = present.iter().filter(|v| r.acceptable(**v)).count();
    let p = k as f64 / n as f64;
    let p_ci = stats::proportion_ci(k, n, cfg.confidence, cfg.interval);
    // Two ordinal bins: GOA = 2p − 1 exactly, so its interval is the proportion's;
    // otherwise a percentile bootstrap.
    let goa_ci = if r.form == GoaForm::Ordinal && r.bins() == 2 {
        [2.0 * p_ci[0] - 1.0, 2.0 * p_ci[1] - 1.0]
    } else {
        bootstrap_goa(&values, r, cfg).unwrap_or([goa.score, goa.score])
    };
    let (mean, mean_ci, range) = if r.metric.binary || present.is_empty() {
        (None, None, None)
    } else {
        let m = stats::mean(&present);
        let ci = stats::bootstrap_ci(
            &present,
            stats::mean,
            cfg.confidence,
            cfg.bootstrap,
            cfg.seed,
        );
        let mut sorted = present.clone();
        sorted.sort_by(f64::total_cmp);
        let a = (1.0 - cfg.confidence) / 2.0;
        let range = [
            stats::quantile_sorted(&sorted, a),
            stats::quantile_sorted(&sorted, 1.0 - a),
        ];
        (Some(m), Some(ci), Some(range))
    };
    let label = Label::of(goa.score);
    let mut out = OutcomeAssessment {
        metric: r.metric.name.clone(),
        unit: r.metric.unit.clone(),
        description: r.metric.description.clone(),
        higher_is_better: r.metric.higher_is_better,
        binary: r.metric.binary,
        thresholds: r.thresholds.clone(),
        threshold: r.threshold,
        form: r.form,
        n,
        n_missing,
        goa,
        goa_ci,
        label,
        bin_probabilities: bin_probabilities(&values, r),
        z_star: r.z_star(),
        p_acceptable: p,
        p_acceptable_ci: p_ci,
        mean,
        mean_ci,
        range,
        statements: vec![],
    };
    out.statements = statements(&out, cfg.confidence);
    Ok(out)
}

fn bootstrap_goa(
    values: &[Option<f64>],
    r: &ResolvedOutcome,
    cfg: &AssessConfig,
) -> Option<[f64; 2]> {
    (cfg.bootstrap > 0).then(|| {
        stats::bootstrap_ci(
            values,
            |xs| score_of(xs, r).map(|g| g.score).unwrap_or(f64::NAN),
            cfg.confidence,
            cfg.bootstrap,
            cfg.seed.wrapping_add(1),
        )
    })
}

/// Formats a number with about three significant digits ("31.4", "0.052", "1250").
pub fn fmt_num(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let mag = v.abs().log10().floor() as i32;
    let decimals = (2 - mag).clamp(0, 6) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Whether a description opens with an -ing word ("reaching a goal"), which reads
/// "confident in …"; a clause ("the ball reaches …") reads "confident that …".
fn gerund(description: &str) -> bool {
    description
        .split_whitespace()
        .next()
        .is_some_and(|w| w.len() > 4 && w.ends_with("ing"))
}

fn with_unit(v: f64, unit: &str) -> String {
    if unit.is_empty() || unit == "1" {
        fmt_num(v)
    } else {
        format!("{} {unit}", fmt_num(v))
    }
}

fn pct(p: f64) -> String {
    format!("{:.0}", 100.0 * p)
}

/// The English statements of one outcome assessment.
fn statements(o: &OutcomeAssessment, confidence: f64) -> Vec<String> {
    let c = pct(confidence);
    let [lo, hi] = o.p_acceptable_ci;
    let ci = format!("{c}% CI {}–{}%, n={}", pct(lo), pct(hi), o.n);
    let unit = if o.unit.is_empty() || o.unit == "1" {
        String::new()
    } else {
        format!(" {}", o.unit)
    };
    let mut s = Vec::new();
    if o.binary {
        s.push(format!(
            "{}% confident {} {} ({ci})",
            pct(o.p_acceptable),
            if gerund(&o.description) { "in" } else { "that" },
            o.description
        ));
    } else if let Some(t) = o.threshold {
        let bound = if o.higher_is_better {
            "at least"
        } else {
            "at most"
        };
        s.push(format!(
            "{}% confident that {} is {bound} {} ({ci})",
            pct(o.p_acceptable),
            o.description,
            with_unit(t, &o.unit)
        ));
    }
    if let (Some([a, b]), Some(m)) = (o.mean_ci, o.mean) {
        s.push(format!(
            "Expected {}: {}–{}{unit} ({c}% CI, n={}{}; mean {})",
            o.description,
            fmt_num(a),
            fmt_num(b),
            o.n - o.n_missing,
            if o.n_missing > 0 {
                format!(" of {} that reported it", o.n)
            } else {
                String::new()
            },
            fmt_num(m)
        ));
    }
    s.push(format!(
        "Outcome assessment for {}: {} (GOA {:+.2}, {c}% CI {:+.2} to {:+.2})",
        o.description, o.label, o.goa.score, o.goa_ci[0], o.goa_ci[1]
    ));
    s
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;

    fn metrics() -> Vec<OutcomeMetric> {
        vec![
            OutcomeMetric {
                name: "success".into(),
                unit: String::new(),
                description: "reaching the goal".into(),
                higher_is_better: true,
                binary: true,
            },
            OutcomeMetric {
                name: "time_to_goal".into(),
                unit: "s".into(),
                description: "time to reach the goal".into(),
                higher_is_better: false,
                binary: false,
            },
            OutcomeMetric {
                name: "battery_left".into(),
                unit: "%".into(),
                description: "battery left".into(),
                higher_is_better: true,
                binary: false,
            },
        ]
    }

    fn outcome(success: bool, time: f64, battery: f64) -> Outcome {
        Outcome {
            success,
            steps: 10,
            terminated: true,
            truncated: false,
            reason: "x".into(),
            metrics: BTreeMap::from([
                ("time_to_goal".to_string(), time),
                ("battery_left".to_string(), battery),
            ]),
        }
    }

    fn req(metric: &str, thresholds: &[f64], threshold: Option<f64>) -> OutcomeRequest {
        OutcomeRequest {
            metric: metric.into(),
            thresholds: thresholds.to_vec(),
            threshold,
            form: GoaForm::Ordinal,
        }
    }

    #[test]
    fn unknown_metric_is_named() {
        let e = resolve_requests(&[req("speed", &[], Some(1.0))], &metrics()).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("outcomes[0].metric")
                && msg.contains("speed")
                && msg.contains("time_to_goal"),
            "{msg}"
        );
    }

    #[test]
    fn thresholds_out_of_order_are_rejected() {
        let e = resolve_requests(
            &[
                req("success", &[], None),
                req("time_to_goal", &[20.0, 15.0], Some(15.0)),
            ],
            &metrics(),
        )
        .unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("outcomes[1].thresholds") && msg.contains("out of order"),
            "{msg}"
        );
        assert!(
            resolve_requests(
                &[req("time_to_goal", &[15.0, 15.0], Some(15.0))],
                &metrics()
            )
            .is_err()
        );
        assert!(
            resolve_requests(
                &[req("time_to_goal", &[10.0, 20.0], Some(15.0))],
                &metrics()
            )
            .is_err()
        );
        assert!(resolve_requests(&[req("time_to_goal", &[10.0, 20.0], None)], &metrics()).is_err());
        assert!(resolve_requests(&[req("time_to_goal", &[], None)], &metrics()).is_err());
        assert!(resolve_requests(&[req("time_to_goal", &[f64::NAN], None)], &metrics()).is_err());
        assert!(resolve_requests(&[req("success", &[0.5], None)], &metrics()).is_err());
        assert!(resolve_requests(&[], &metrics()).is_err());
    }

    #[test]
    fn bins_follow_the_metric_direction() {
        let r = &resolve_requests(
            &[req("time_to_goal", &[10.0, 15.0, 20.0], Some(15.0))],
            &metrics(),
        )
        .unwrap()[0];
        assert_eq!(r.bins(), 4);
        // ≤10 best (4), (10,15] → 3, (15,20] → 2, >20 → 1; z* = 3 ("within 15 s").
        assert_eq!(
            (
                r.bin_of(5.0),
                r.bin_of(10.0),
                r.bin_of(15.0),
                r.bin_of(15.1),
                r.bin_of(25.0)
            ),
            (4, 4, 3, 2, 1)
        );
        assert_eq!(r.z_star(), 3);
        assert!(r.acceptable(15.0) && !r.acceptable(15.1));
        let b = &resolve_requests(
            &[req("battery_left", &[20.0, 50.0], Some(20.0))],
            &metrics(),
        )
        .unwrap()[0];
        assert_eq!((b.bin_of(10.0), b.bin_of(20.0), b.bin_of(60.0)), (1, 2, 3));
        assert_eq!(b.z_star(), 2);
    }

    #[test]
    fn pass_fail_assessment_is_two_p_minus_one_with_statement() {
        let outs: Vec<Outcome> = (0..100).map(|i| outcome(i < 52, 10.0, 50.0)).collect();
        let r = resolve_requests(&[req("success", &[], None)], &metrics()).unwrap();
        let a = assess(&outs, &r, &AssessConfig::default()).unwrap();
        let o = &a.outcomes[0];
        assert_eq!(o.n, 100);
        assert!((o.goa.score - 0.04).abs() < 1e-12);
        assert_eq!(o.label, Label::Fair);
        assert!((o.p_acceptable - 0.52).abs() < 1e-12);
        assert!(o.p_acceptable_ci[0] < 0.52 && 0.52 < o.p_acceptable_ci[1]);
        assert!(
            o.statements[0].starts_with("52% confident in reaching the goal (90% CI"),
            "{}",
            o.statements[0]
        );
        assert!(o.statements[0].contains("n=100"));
    }

    #[test]
    fn continuous_assessment_gives_probability_and_expected_range() {
        // Times 0..99 s: 16 of 100 are ≤ 15 s.
        let outs: Vec<Outcome> = (0..100).map(|i| outcome(true, i as f64, 50.0)).collect();
        let r = resolve_requests(&[req("time_to_goal", &[], Some(15.0))], &metrics()).unwrap();
        let a = assess(&outs, &r, &AssessConfig::default()).unwrap();
        let o = &a.outcomes[0];
        assert!((o.p_acceptable - 0.16).abs() < 1e-12);
        assert!((o.goa.score - (2.0 * 0.16 - 1.0)).abs() < 1e-12);
        let [lo, hi] = o.mean_ci.unwrap();
        assert!(lo < 49.5 && 49.5 < hi && hi - lo < 12.0, "{lo} {hi}");
        assert!(
            o.statements[0]
                .starts_with("16% confident that time to reach the goal is at most 15 s"),
            "{:?}",
            o.statements
        );
        assert!(
            o.statements[1].starts_with("Expected time to reach the goal: "),
            "{:?}",
            o.statements
        );
        assert!(
            o.statements[1].contains(" s (90% CI, n=100"),
            "{:?}",
            o.statements
        );
    }

    #[test]
    fn raw_form_orients_lower_is_better_metrics() {
        let outs: Vec<Outcome> = [5.0, 25.0].iter().map(|t| outcome(true, *t, 0.0)).collect();
        let mut q = req("time_to_goal", &[], Some(0.0));
        q.form = GoaForm::Raw;
        let r = resolve_requests(&[q], &metrics()).unwrap();
        // Negated: [−5, −25] vs 0 → all short → −1.
        assert_eq!(
            assess(&outs, &r, &AssessConfig::default())
                .unwrap()
                .outcomes[0]
                .goa
                .score,
            -1.0
        );
    }

    #[test]
    fn samples_missing_the_metric_count_as_falling_short() {
        // 3 of 4 samples reached the goal (time 5 s); one never did (no metric).
        let mut outs: Vec<Outcome> = (0..4).map(|_| outcome(true, 5.0, 1.0)).collect();
        outs[3].metrics.clear();
        let r = resolve_requests(&[req("time_to_goal", &[], Some(15.0))], &metrics()).unwrap();
        let o = &assess(&outs, &r, &AssessConfig::default())
            .unwrap()
            .outcomes[0];
        assert_eq!((o.n, o.n_missing), (4, 1));
        assert!((o.p_acceptable - 0.75).abs() < 1e-12);
        assert!((o.goa.score - 0.5).abs() < 1e-12);
        assert_eq!(o.mean, Some(5.0));
        assert!(
            o.statements[1].contains("n=3 of 4 that reported it"),
            "{:?}",
            o.statements
        );
        assert!(assess(&[], &r, &AssessConfig::default()).is_err());
    }

    #[test]
    fn numbers_are_formatted_with_three_digits() {
        assert_eq!(fmt_num(31.42), "31.4");
        assert_eq!(fmt_num(35.0), "35");
        assert_eq!(fmt_num(0.05234), "0.0523");
        assert_eq!(fmt_num(1250.4), "1250");
    }
}
