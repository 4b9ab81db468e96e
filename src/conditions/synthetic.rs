//! Synthetic wide matrices with a planted rule, for tests and `alpaca bench trees`:
//! continuous features `x0 … x{C−1}` uniform in [0, 1), binary features
//! `b0 … b{B−1}` fair coins, and the label `x3 < 0.4 and b17` with a fraction
//! `noise` of labels flipped. A splitmix64 stream makes it reproducible by seed.

use super::ConditionsError;
use super::features::{FeatureInfo, FeatureKind, FeatureMatrix};
use super::tree::Target;

/// Shape of a synthetic matrix.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticSpec {
    /// Rows.
    pub samples: usize,
    /// Continuous columns (≥ 4, so that `x3` exists).
    pub continuous: usize,
    /// Binary columns (≥ 18, so that `b17` exists).
    pub binary: usize,
    /// Fraction of flipped labels.
    pub noise: f64,
    /// Seed.
    pub seed: u64,
}

struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Builds the matrix and its `planted` class target (`false`/`true`).
pub fn planted_matrix(spec: &SyntheticSpec) -> Result<(FeatureMatrix, Target), ConditionsError> {
    if spec.continuous < 4 {
        return Err(ConditionsError::field(
            "continuous",
            "at least 4 continuous features (x3 is planted)",
        ));
    }
    if spec.binary < 18 {
        return Err(ConditionsError::field(
            "binary",
            "at least 18 binary features (b17 is planted)",
        ));
    }
    if spec.samples == 0 {
        return Err(ConditionsError::field("samples", "must be positive"));
    }
    let n = spec.samples;
    let mut rng = SplitMix(spec.seed);
    let cont: Vec<(FeatureInfo, Vec<f32>)> = (0..spec.continuous)
        .map(|f| {
            let col = (0..n).map(|_| rng.unit() as f32).collect();
            (
                FeatureInfo::continuous(format!("x{f}"), "", FeatureKind::Column),
                col,
            )
        })
        .collect();
    let bin: Vec<(FeatureInfo, Vec<bool>)> = (0..spec.binary)
        .map(|f| {
            let col = (0..n).map(|_| rng.next() & 1 == 1).collect();
            (
                FeatureInfo::binary(format!("b{f}"), None, FeatureKind::Column),
                col,
            )
        })
        .collect();
    let y: Vec<u32> = (0..n)
        .map(|s| {
            let planted = cont[3].1[s] < 0.4 && bin[17].1[s];
            let flip = rng.unit() < spec.noise;
            u32::from(planted ^ flip)
        })
        .collect();
    let m = FeatureMatrix::from_columns(cont, bin)?;
    Ok((
        m,
        Target::Classes {
            label: "planted".into(),
            names: vec!["false".into(), "true".into()],
            y,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conditions::tree::{Tree, TreeParams};

    #[test]
    fn tree_recovers_planted_rule_with_exact_features() {
        let spec = SyntheticSpec {
            samples: 2000,
            continuous: 40,
            binary: 400,
            noise: 0.0,
            seed: 7,
        };
        let (m, target) = planted_matrix(&spec).unwrap();
        let rows: Vec<usize> = (0..1500).collect();
        let test: Vec<usize> = (1500..2000).collect();
        let p = TreeParams {
            max_depth: 2,
            min_samples_leaf: 5,
            ..Default::default()
        };
        let tree = Tree::fit(&m, &rows, &target, None, &p).unwrap();
        let mut used: Vec<&str> = tree
            .nodes
            .iter()
            .filter_map(|n| n.split.as_ref().map(|s| s.name.as_str()))
            .collect();
        used.sort();
        used.dedup();
        assert_eq!(used, vec!["b17", "x3"]);
        let x3 = tree
            .nodes
            .iter()
            .filter_map(|n| n.split.as_ref())
            .find(|s| s.name == "x3")
            .and_then(|s| s.threshold)
            .unwrap();
        // 1500 distinct values are quantised into 256 bins, then the winner is refined
        // to the exact midpoint between neighbouring training values around 0.4.
        assert!((x3 - 0.4).abs() < 0.002, "{x3}");
        let acc = tree.accuracy(&m, &test, &target).unwrap();
        assert!(acc >= 0.99, "{acc}");
        // The leaf that says "true" is exactly x3 < 0.4 and b17.
        let st = tree.statements();
        let yes: Vec<_> = st.iter().filter(|s| s.prediction == "true").collect();
        assert_eq!(yes.len(), 1);
        let mut texts: Vec<&str> = yes[0].conditions.iter().map(|c| c.name.as_str()).collect();
        texts.sort();
        assert_eq!(texts, vec!["b17", "x3"]);
        assert!(yes[0].text.starts_with("If "), "{}", yes[0].text);
        assert!(
            yes[0].text.contains("x3 < 0.39") || yes[0].text.contains("x3 < 0.4"),
            "{}",
            yes[0].text
        );
        assert!(yes[0].text.contains("b17"), "{}", yes[0].text);
    }
}
