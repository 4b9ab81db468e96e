//! Table 2 metrics over a run's stored items ([`ItemRecord`]):
//!
//! - **correctness** per strategy category: the share of trajectories whose actual
//!   strategy (classifier label) equals the predicted most-likely one, with a 95 %
//!   Wilson interval, overall and per condition, and the confusion matrix
//!   (rows: actual, columns: predicted);
//! - **fidelity** = 1 − Brier score of the predicted success probability against
//!   the actual success, the reliability diagram (10 equal-width bins) and Murphy's
//!   split of the binned Brier score into calibration (reliability term) and
//!   refinement (uncertainty − resolution); also per condition;
//! - predicted metric intervals: the share of actual values inside the predicted
//!   5–95 % interval;
//! - **reliability**: per expectation, the conformity with it asked for and (when the
//!   run flew a baseline) without, and the performance hit (success without − with);
//! - **coverage** of general statements ([`CoverageInput`]): trajectories in the
//!   statement's region, the observed rate or mean with its 95 % interval, and a
//!   [`Verdict`] with the n a verdict needs.

use std::collections::{BTreeMap, BTreeSet};

use serde::{Deserialize, Serialize};

use super::item::ItemRecord;
use crate::competency::ProportionInterval;
use crate::competency::stats::proportion_ci;

/// Confidence of every interval in the report.
pub const CONFIDENCE: f64 = 0.95;
const Z95: f64 = 1.959_963_984_540_054;

/// k of n with its 95 % Wilson interval.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Proportion {
    /// Successes.
    pub k: usize,
    /// Trials.
    pub n: usize,
    /// k / n (0 when n = 0).
    pub rate: f64,
    /// Lower end of the 95 % Wilson interval.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

/// k of n with its 95 % Wilson interval (`[0, 1]` when n = 0).
pub fn proportion(k: usize, n: usize) -> Proportion {
    if n == 0 {
        return Proportion {
            k,
            n,
            rate: 0.0,
            lo: 0.0,
            hi: 1.0,
        };
    }
    let [lo, hi] = proportion_ci(k, n, CONFIDENCE, ProportionInterval::Wilson);
    Proportion {
        k,
        n,
        rate: k as f64 / n as f64,
        lo,
        hi,
    }
}

/// Correctness of one strategy category.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct CategoryCorrectness {
    /// Category id.
    pub category: String,
    /// Items whose actual strategy is the predicted most likely one.
    pub overall: Proportion,
    /// The same per condition.
    pub by_condition: BTreeMap<String, Proportion>,
    /// Strategy ids, in row/column order of `confusion`.
    pub labels: Vec<String>,
    /// `confusion[actual][predicted]` counts.
    pub confusion: Vec<Vec<usize>>,
}

/// One bin of the reliability diagram.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ReliabilityBin {
    /// Bin's lower edge of the predicted probability.
    pub lo: f64,
    /// Upper edge.
    pub hi: f64,
    /// Items in the bin.
    pub n: usize,
    /// Mean predicted probability in the bin.
    pub mean_p: f64,
    /// Observed success rate in the bin, with its interval.
    pub observed: Proportion,
}

/// Fidelity of a group of items.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct FidelityGroup {
    /// Items.
    pub n: usize,
    /// Brier score.
    pub brier: f64,
    /// 1 − Brier.
    pub fidelity: f64,
    /// Mean predicted success probability.
    pub mean_p: f64,
    /// Observed success rate.
    pub observed: Proportion,
    /// Brier score of the uncalibrated sample shares (`p_success_raw`; equal to
    /// `brier` when no calibration map applied).
    #[serde(default)]
    pub brier_raw: f64,
    /// Mean uncalibrated sample share.
    #[serde(default)]
    pub mean_p_raw: f64,
}

/// Fidelity of the success predictions (1 − Brier) with its decomposition.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Fidelity {
    /// Over every item.
    pub overall: FidelityGroup,
    /// Per condition.
    pub by_condition: BTreeMap<String, FidelityGroup>,
    /// 10 equal-width bins of the predicted probability.
    pub reliability_diagram: Vec<ReliabilityBin>,
    /// Murphy's reliability term Σ nₖ(p̄ₖ − ōₖ)²/N (0 = perfectly calibrated).
    pub calibration: f64,
    /// Resolution Σ nₖ(ōₖ − ō)²/N.
    pub resolution: f64,
    /// Uncertainty ō(1 − ō).
    pub uncertainty: f64,
    /// Refinement = uncertainty − resolution (binned Brier ≈ calibration + refinement).
    pub refinement: f64,
}

/// How often the actual metric fell inside the predicted interval.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct MetricIntervalCheck {
    /// Metric name.
    pub metric: String,
    /// Items whose actual value is inside the predicted 5–95 % interval.
    pub inside: Proportion,
    /// Mean absolute error of the predicted mean.
    pub mean_abs_error: f64,
}

/// Reliability of one expectation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ReliabilityRow {
    /// `min_speed` or `maintain_strategy`.
    pub expectation: String,
    /// Conformity with the expectation given to the agent.
    pub with: Proportion,
    /// Conformity of the same scenarios without it (baseline), when flown.
    pub without: Option<Proportion>,
    /// Success with the expectation.
    pub success_with: Proportion,
    /// Success of the baseline.
    pub success_without: Option<Proportion>,
    /// Success without − success with (the performance hit), when there is a baseline.
    pub performance_hit: Option<f64>,
}

/// A general statement to check (built by the service from the competency model).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CoverageInput {
    /// Statement id.
    pub id: String,
    /// Its text.
    pub text: String,
    /// The performance measure (`success` or a metric).
    pub metric: String,
    /// True for a 0/1 measure (rates), false for a continuous metric (means).
    pub binary: bool,
    /// Claimed mean (rate) and interval.
    pub claimed_mean: f64,
    /// Claimed interval, lower end.
    pub claimed_lo: f64,
    /// Claimed interval, upper end.
    pub claimed_hi: f64,
    /// Observed values of the run's trajectories in the statement's region.
    pub values: Vec<f64>,
}

/// The verdict on a statement.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// The observed 95 % interval overlaps the claim and n is at least `n_needed`.
    Confirmed,
    /// The observed 95 % interval and the claimed interval do not overlap.
    Refuted,
    /// Neither yet.
    NotEnoughData,
}

/// Coverage of one statement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct CoverageRow {
    /// Statement id.
    pub id: String,
    /// Its text.
    pub text: String,
    /// Its measure.
    pub metric: String,
    /// Claimed [mean, lo, hi].
    pub claimed: [f64; 3],
    /// Trajectories of the run in its condition region.
    pub n: usize,
    /// Observed rate / mean.
    pub observed: f64,
    /// Its 95 % interval.
    pub observed_lo: f64,
    /// Upper end.
    pub observed_hi: f64,
    /// The verdict.
    pub verdict: Verdict,
    /// Trajectories a verdict needs (95 % half-width within half the claimed interval).
    pub n_needed: usize,
}

/// Fewest run trajectories for a verdict on a metric mean (its normal interval).
pub const MIN_MEAN_VERDICT: usize = 10;

/// Verdict of a statement from its observed values (see [`Verdict`]).
pub fn verdict_of(input: &CoverageInput) -> CoverageRow {
    let n = input.values.len();
    let (obs, lo, hi, spread) = if input.binary {
        let k = input.values.iter().filter(|&&v| v >= 0.5).count();
        let p = proportion(k, n);
        let c = input.claimed_mean.clamp(0.0, 1.0);
        (p.rate, p.lo, p.hi, (c * (1.0 - c)).sqrt().max(0.05))
    } else if n == 0 {
        (0.0, f64::NEG_INFINITY, f64::INFINITY, 1.0)
    } else {
        let m = input.values.iter().sum::<f64>() / n as f64;
        let sd = if n > 1 {
            (input.values.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            f64::INFINITY
        };
        let h = Z95 * sd / (n as f64).sqrt();
        (m, m - h, m + h, if sd.is_finite() { sd } else { 1.0 })
    };
    let w =
        ((input.claimed_hi - input.claimed_lo) / 2.0).max(if input.binary { 0.02 } else { 1e-6 });
    let n_needed = ((Z95 * spread / w).powi(2).ceil() as usize).max(10);
    // A mean's normal interval from fewer than MIN_MEAN_VERDICT values (two
    // timeouts at 10 s: sd 0, a point) is no evidence: such a statement waits.
    let enough = input.binary || n >= MIN_MEAN_VERDICT;
    let disjoint = n > 0 && enough && (hi < input.claimed_lo || lo > input.claimed_hi);
    let verdict = if disjoint {
        Verdict::Refuted
    } else if n >= n_needed {
        Verdict::Confirmed
    } else {
        Verdict::NotEnoughData
    };
    let fin = |v: f64| if v.is_finite() { v } else { 0.0 };
    CoverageRow {
        id: input.id.clone(),
        text: input.text.clone(),
        metric: input.metric.clone(),
        claimed: [input.claimed_mean, input.claimed_lo, input.claimed_hi],
        n,
        observed: obs,
        observed_lo: fin(lo),
        observed_hi: fin(hi),
        verdict,
        n_needed,
    }
}

/// Success summary of one condition.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ConditionSummary {
    /// Observed success.
    pub success: Proportion,
    /// Mean predicted success probability.
    pub mean_p: f64,
}

/// The metrics of a run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Report {
    /// Finished items.
    pub n: usize,
    /// Observed success.
    pub success: Proportion,
    /// Per condition (`all` when the run has none).
    pub conditions: BTreeMap<String, ConditionSummary>,
    /// Correctness per strategy category.
    pub correctness: Vec<CategoryCorrectness>,
    /// Fidelity of the success predictions.
    pub fidelity: Fidelity,
    /// Predicted metric intervals against the actual values.
    pub metric_intervals: Vec<MetricIntervalCheck>,
    /// Reliability per expectation.
    pub reliability: Vec<ReliabilityRow>,
    /// Coverage of the general statements.
    pub coverage: Vec<CoverageRow>,
}

fn cond(it: &ItemRecord) -> String {
    it.condition.clone().unwrap_or_else(|| "all".into())
}

fn fidelity_group<'a>(items: impl Iterator<Item = &'a ItemRecord>) -> FidelityGroup {
    let (mut n, mut k, mut sq, mut sp, mut sq_raw, mut sp_raw) =
        (0usize, 0usize, 0.0, 0.0, 0.0, 0.0);
    for it in items {
        let p = it.prediction.p_success.clamp(0.0, 1.0);
        let raw = it.prediction.p_success_raw.unwrap_or(p).clamp(0.0, 1.0);
        let y = f64::from(u8::from(it.actual.success));
        n += 1;
        k += it.actual.success as usize;
        sq += (p - y).powi(2);
        sp += p;
        sq_raw += (raw - y).powi(2);
        sp_raw += raw;
    }
    let mean = |x: f64| if n > 0 { x / n as f64 } else { 0.0 };
    let brier = mean(sq);
    FidelityGroup {
        n,
        brier,
        fidelity: 1.0 - brier,
        mean_p: mean(sp),
        observed: proportion(k, n),
        brier_raw: mean(sq_raw),
        mean_p_raw: mean(sp_raw),
    }
}

fn fidelity(items: &[ItemRecord]) -> Fidelity {
    let overall = fidelity_group(items.iter());
    let mut conds: BTreeSet<String> = BTreeSet::new();
    for it in items {
        conds.insert(cond(it));
    }
    let by_condition = conds
        .iter()
        .map(|c| {
            (
                c.clone(),
                fidelity_group(items.iter().filter(|i| &cond(i) == c)),
            )
        })
        .collect();
    const BINS: usize = 10;
    let mut bins: Vec<(usize, usize, f64)> = vec![(0, 0, 0.0); BINS];
    for it in items {
        let p = it.prediction.p_success.clamp(0.0, 1.0);
        let b = ((p * BINS as f64) as usize).min(BINS - 1);
        bins[b].0 += 1;
        bins[b].1 += it.actual.success as usize;
        bins[b].2 += p;
    }
    let total = items.len().max(1) as f64;
    let obar = overall.observed.rate;
    let (mut rel, mut res) = (0.0, 0.0);
    let mut diagram = Vec::new();
    for (i, &(n, k, sp)) in bins.iter().enumerate() {
        let mean_p = if n > 0 { sp / n as f64 } else { 0.0 };
        let o = if n > 0 { k as f64 / n as f64 } else { 0.0 };
        if n > 0 {
            rel += n as f64 * (mean_p - o).powi(2) / total;
            res += n as f64 * (o - obar).powi(2) / total;
        }
        diagram.push(ReliabilityBin {
            lo: i as f64 / BINS as f64,
            hi: (i + 1) as f64 / BINS as f64,
            n,
            mean_p,
            observed: proportion(k, n),
        });
    }
    let unc = obar * (1.0 - obar);
    Fidelity {
        overall,
        by_condition,
        reliability_diagram: diagram,
        calibration: rel,
        resolution: res,
        uncertainty: unc,
        refinement: unc - res,
    }
}

fn correctness(items: &[ItemRecord]) -> Vec<CategoryCorrectness> {
    let mut cats: BTreeSet<String> = BTreeSet::new();
    for it in items {
        cats.extend(it.prediction.strategies.keys().cloned());
    }
    let mut out = Vec::new();
    for c in cats {
        let mut labels: BTreeSet<String> = BTreeSet::new();
        let mut pairs: Vec<(String, String, String)> = Vec::new(); // (cond, actual, predicted)
        for it in items {
            let (Some(pred), Some(act)) =
                (it.prediction.top_strategy(&c), it.actual.strategies.get(&c))
            else {
                continue;
            };
            labels.insert(pred.to_string());
            labels.insert(act.clone());
            if let Some(m) = it.prediction.strategies.get(&c) {
                labels.extend(m.keys().cloned());
            }
            pairs.push((cond(it), act.clone(), pred.to_string()));
        }
        let labels: Vec<String> = labels.into_iter().collect();
        let pos = |s: &str| labels.iter().position(|l| l == s).unwrap_or(0);
        let mut confusion = vec![vec![0usize; labels.len()]; labels.len()];
        let mut by: BTreeMap<String, (usize, usize)> = BTreeMap::new();
        let mut k = 0;
        for (cd, a, p) in &pairs {
            confusion[pos(a)][pos(p)] += 1;
            let e = by.entry(cd.clone()).or_default();
            e.1 += 1;
            if a == p {
                k += 1;
                e.0 += 1;
            }
        }
        out.push(CategoryCorrectness {
            category: c,
            overall: proportion(k, pairs.len()),
            by_condition: by
                .into_iter()
                .map(|(c, (k, n))| (c, proportion(k, n)))
                .collect(),
            labels,
            confusion,
        });
    }
    out
}

fn metric_intervals(items: &[ItemRecord]) -> Vec<MetricIntervalCheck> {
    let mut names: BTreeSet<String> = BTreeSet::new();
    for it in items {
        names.extend(it.prediction.metrics.keys().cloned());
    }
    names
        .into_iter()
        .map(|m| {
            let (mut n, mut k, mut err) = (0usize, 0usize, 0.0);
            for it in items {
                let (Some(p), Some(&v)) =
                    (it.prediction.metrics.get(&m), it.actual.metrics.get(&m))
                else {
                    continue;
                };
                if !v.is_finite() {
                    continue;
                }
                n += 1;
                k += usize::from(v >= p.lo - 1e-9 && v <= p.hi + 1e-9);
                err += (v - p.mean).abs();
            }
            MetricIntervalCheck {
                metric: m,
                inside: proportion(k, n),
                mean_abs_error: if n > 0 { err / n as f64 } else { 0.0 },
            }
        })
        .collect()
}

fn reliability(items: &[ItemRecord]) -> Vec<ReliabilityRow> {
    let mut keys: BTreeSet<String> = BTreeSet::new();
    for it in items {
        keys.extend(it.actual.expectation_met.keys().cloned());
    }
    keys.into_iter()
        .map(|e| {
            let with: Vec<&ItemRecord> = items
                .iter()
                .filter(|i| i.actual.expectation_met.contains_key(&e))
                .collect();
            let met = with.iter().filter(|i| i.actual.expectation_met[&e]).count();
            let succ = with.iter().filter(|i| i.actual.success).count();
            let base: Vec<_> = with
                .iter()
                .filter_map(|i| i.actual.baseline.as_ref())
                .filter(|b| b.expectation_met.contains_key(&e))
                .collect();
            let (without, success_without, hit) = if base.is_empty() {
                (None, None, None)
            } else {
                let bm = base.iter().filter(|b| b.expectation_met[&e]).count();
                let bs = base.iter().filter(|b| b.success).count();
                let sw = proportion(bs, base.len());
                let s_with = proportion(succ, with.len());
                (
                    Some(proportion(bm, base.len())),
                    Some(sw.clone()),
                    Some(sw.rate - s_with.rate),
                )
            };
            ReliabilityRow {
                expectation: e,
                with: proportion(met, with.len()),
                without,
                success_with: proportion(succ, with.len()),
                success_without,
                performance_hit: hit,
            }
        })
        .collect()
}

/// Every metric of a run from its finished items and the statements to check.
pub fn compute_report(items: &[ItemRecord], statements: &[CoverageInput]) -> Report {
    let k = items.iter().filter(|i| i.actual.success).count();
    let mut conditions: BTreeMap<String, ConditionSummary> = BTreeMap::new();
    let mut acc: BTreeMap<String, (usize, usize, f64)> = BTreeMap::new();
    for it in items {
        let e = acc.entry(cond(it)).or_default();
        e.0 += it.actual.success as usize;
        e.1 += 1;
        e.2 += it.prediction.p_success;
    }
    for (c, (k, n, sp)) in acc {
        conditions.insert(
            c,
            ConditionSummary {
                success: proportion(k, n),
                mean_p: sp / n.max(1) as f64,
            },
        );
    }
    Report {
        n: items.len(),
        success: proportion(k, items.len()),
        conditions,
        correctness: correctness(items),
        fidelity: fidelity(items),
        metric_intervals: metric_intervals(items),
        reliability: reliability(items),
        coverage: statements.iter().map(verdict_of).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vv::item::{Actual, Baseline, MetricPrediction, Prediction};

    fn item(idx: i64, cond: &str, p: f64, success: bool, pred: &str, act: &str) -> ItemRecord {
        let mut prediction = Prediction {
            p_success: p,
            ..Default::default()
        };
        prediction.strategies.insert(
            "c1".into(),
            [
                ("c1.s1".to_string(), if pred == "c1.s1" { 0.8 } else { 0.2 }),
                ("c1.s2".to_string(), if pred == "c1.s2" { 0.8 } else { 0.2 }),
            ]
            .into_iter()
            .collect(),
        );
        prediction.metrics.insert(
            "time".into(),
            MetricPrediction {
                mean: 5.0,
                lo: 4.0,
                hi: 6.0,
            },
        );
        let mut actual = Actual {
            success,
            ..Default::default()
        };
        actual.strategies.insert("c1".into(), act.into());
        actual
            .metrics
            .insert("time".into(), if idx % 2 == 0 { 5.5 } else { 9.0 });
        ItemRecord {
            idx,
            condition: Some(cond.into()),
            prediction,
            actual,
        }
    }

    #[test]
    fn fidelity_scores_the_calibrated_probability_and_reports_the_raw_one() {
        let mut a = item(0, "x", 0.7, true, "c1.s1", "c1.s1");
        a.prediction.p_success_raw = Some(0.3);
        let mut b = item(1, "x", 0.2, false, "c1.s1", "c1.s1");
        b.prediction.p_success_raw = Some(0.6);
        // An item stored before raw shares were recorded counts its p as raw.
        let c = item(2, "x", 0.5, true, "c1.s1", "c1.s1");
        let g = fidelity_group([a, b, c].iter());
        assert!(
            (g.brier - (0.09 + 0.04 + 0.25) / 3.0).abs() < 1e-12,
            "{g:?}"
        );
        assert!(
            (g.brier_raw - (0.49 + 0.36 + 0.25) / 3.0).abs() < 1e-12,
            "{g:?}"
        );
        assert!((g.mean_p - (0.7 + 0.2 + 0.5) / 3.0).abs() < 1e-12);
        assert!((g.mean_p_raw - (0.3 + 0.6 + 0.5) / 3.0).abs() < 1e-12);
    }

    #[test]
    fn correctness_fidelity_and_intervals_by_hand() {
        let items = vec![
            item(0, "a", 0.9, true, "c1.s1", "c1.s1"),
            item(1, "a", 0.8, false, "c1.s1", "c1.s2"),
            item(2, "b", 0.1, false, "c1.s2", "c1.s2"),
            item(3, "b", 0.3, true, "c1.s2", "c1.s2"),
        ];
        let r = compute_report(&items, &[]);
        assert_eq!(r.n, 4);
        let c = &r.correctness[0];
        assert_eq!((c.overall.k, c.overall.n), (3, 4));
        assert_eq!((c.by_condition["a"].k, c.by_condition["a"].n), (1, 2));
        assert_eq!(c.labels, vec!["c1.s1", "c1.s2"]);
        // Row actual, column predicted: the miss is actual s2 predicted s1.
        assert_eq!(c.confusion, vec![vec![1, 0], vec![1, 2]]);
        let brier = (0.01 + 0.64 + 0.01 + 0.49) / 4.0;
        assert!((r.fidelity.overall.brier - brier).abs() < 1e-12);
        assert!((r.fidelity.overall.fidelity - (1.0 - brier)).abs() < 1e-12);
        // Each item has its own bin here, so the binned decomposition is exact.
        let f = &r.fidelity;
        assert!((f.calibration - f.resolution + f.uncertainty - brier).abs() < 1e-12);
        assert!((f.calibration + f.refinement - brier).abs() < 1e-12);
        assert_eq!(f.reliability_diagram.iter().map(|b| b.n).sum::<usize>(), 4);
        assert_eq!(f.reliability_diagram[9].n, 1);
        assert_eq!(r.metric_intervals[0].inside.k, 2);
        assert_eq!(r.conditions["b"].success.k, 1);
    }

    #[test]
    fn reliability_compares_with_the_baseline() {
        let mut items = Vec::new();
        for i in 0..10 {
            let mut it = item(i, "a", 0.5, i < 8, "c1.s1", "c1.s1");
            it.actual.expectation_met.insert("min_speed".into(), i < 9);
            it.actual.baseline = Some(Baseline {
                success: true,
                expectation_met: [("min_speed".to_string(), i < 4)].into_iter().collect(),
                trajectory_id: None,
            });
            items.push(it);
        }
        let r = compute_report(&items, &[]);
        let row = &r.reliability[0];
        assert_eq!(row.with.k, 9);
        assert_eq!(row.without.as_ref().unwrap().k, 4);
        assert!((row.performance_hit.unwrap() - 0.2).abs() < 1e-12);
    }

    #[test]
    fn verdicts() {
        let mk = |vals: Vec<f64>, mean: f64, lo: f64, hi: f64| CoverageInput {
            id: "s".into(),
            text: "t".into(),
            metric: "success".into(),
            binary: true,
            claimed_mean: mean,
            claimed_lo: lo,
            claimed_hi: hi,
            values: vals,
        };
        // 80 of 100 against a claim of 0.8 ± 0.05: needs ⌈1.96²·0.16/0.05²⌉ = 246.
        let v = verdict_of(&mk(
            (0..100).map(|i| f64::from(u8::from(i < 80))).collect(),
            0.8,
            0.75,
            0.85,
        ));
        assert_eq!(v.verdict, Verdict::NotEnoughData);
        assert_eq!(v.n_needed, 246);
        let v = verdict_of(&mk(
            (0..300).map(|i| f64::from(u8::from(i % 5 != 0))).collect(),
            0.8,
            0.75,
            0.85,
        ));
        assert_eq!(v.verdict, Verdict::Confirmed);
        // 20 of 100 against a claim of 0.8: refuted.
        let v = verdict_of(&mk(
            (0..100).map(|i| f64::from(u8::from(i < 20))).collect(),
            0.8,
            0.75,
            0.85,
        ));
        assert_eq!(v.verdict, Verdict::Refuted);
        let v = verdict_of(&mk(vec![], 0.8, 0.75, 0.85));
        assert_eq!((v.verdict, v.n), (Verdict::NotEnoughData, 0));
        // Two timeouts (10 s each) against a claimed mean time of 6 s: sd 0, but
        // two values refute nothing; ten of them do.
        let mean = |vals: Vec<f64>| CoverageInput {
            metric: "time_to_goal".into(),
            binary: false,
            ..mk(vals, 6.0, 5.2, 6.7)
        };
        assert_eq!(
            verdict_of(&mean(vec![10.0, 10.0])).verdict,
            Verdict::NotEnoughData
        );
        assert_eq!(verdict_of(&mean(vec![10.0; 10])).verdict, Verdict::Refuted);
    }
}
