//! [`FeatureMatrix`]: every feature of many scenes, column-major (continuous
//! columns as `f32`, binary ones bit-packed in [`BitColumns`]), computed on all
//! cores, with constant and exactly duplicated columns dropped and the names of the
//! dropped duplicates kept as aliases of the column they equal.

use std::collections::HashMap;
use std::collections::hash_map::DefaultHasher;
use std::hash::{Hash, Hasher};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::super::ConditionsError;
use super::info::{FeatureConfig, FeatureInfo};
use super::layout::{normalise_layouts, same_layouts};
use super::schema::FeatureSchema;
use crate::app::Scene;

/// Bit-packed binary columns: column `f` occupies words `f·W .. (f+1)·W`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BitColumns {
    /// Words per column (`ceil(n_samples / 64)`).
    pub words_per_column: usize,
    /// All words, column after column.
    pub words: Vec<u64>,
}

impl BitColumns {
    /// Empty columns for `n_samples` samples.
    pub fn new(n_samples: usize) -> Self {
        Self {
            words_per_column: n_samples.div_ceil(64),
            words: Vec::new(),
        }
    }
    /// Number of columns.
    pub fn len(&self) -> usize {
        self.words
            .len()
            .checked_div(self.words_per_column)
            .unwrap_or(0)
    }
    /// True when there are no columns.
    pub fn is_empty(&self) -> bool {
        self.words.is_empty()
    }
    /// Words of column `f`.
    pub fn column(&self, f: usize) -> &[u64] {
        &self.words[f * self.words_per_column..(f + 1) * self.words_per_column]
    }
    /// Bit of sample `s` in column `f`.
    pub fn get(&self, f: usize, s: usize) -> bool {
        (self.words[f * self.words_per_column + s / 64] >> (s % 64)) & 1 == 1
    }
    /// Appends a column given as words.
    pub fn push_words(&mut self, w: &[u64]) {
        debug_assert_eq!(w.len(), self.words_per_column);
        self.words.extend_from_slice(w);
    }
    /// Appends a column given as booleans.
    pub fn push_bools(&mut self, bits: &[bool]) {
        let mut col = vec![0u64; self.words_per_column];
        for (s, &b) in bits.iter().enumerate() {
            if b {
                col[s / 64] |= 1 << (s % 64);
            }
        }
        self.words.extend_from_slice(&col);
    }
}

/// One column of a [`FeatureMatrix`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Column {
    /// Index into `continuous`.
    Continuous(usize),
    /// Index into `binary`.
    Binary(usize),
}

/// Experience features of many samples, column-major, with readable names.
#[derive(Clone, Debug, Default)]
pub struct FeatureMatrix {
    /// Number of samples (rows).
    pub n_samples: usize,
    /// Feature descriptions, one per column (continuous ones first).
    pub features: Vec<FeatureInfo>,
    /// Where each feature's column lives.
    pub columns: Vec<Column>,
    /// Continuous columns.
    pub continuous: Vec<Vec<f32>>,
    /// Binary columns, bit-packed.
    pub binary: BitColumns,
    /// Number of features generated before dropping constant and duplicated ones.
    pub generated: usize,
    /// Number of constant features dropped.
    pub dropped_constant: usize,
    /// Number of duplicated features dropped (their names are in `aliases`).
    pub dropped_duplicate: usize,
}

impl FeatureMatrix {
    /// A matrix from ready-made columns (no de-duplication).
    pub fn from_columns(
        cont: Vec<(FeatureInfo, Vec<f32>)>,
        bin: Vec<(FeatureInfo, Vec<bool>)>,
    ) -> Result<Self, ConditionsError> {
        let n = cont
            .first()
            .map(|c| c.1.len())
            .or_else(|| bin.first().map(|b| b.1.len()))
            .unwrap_or(0);
        let mut m = Self {
            n_samples: n,
            binary: BitColumns::new(n),
            ..Default::default()
        };
        for (info, col) in cont {
            if col.len() != n {
                return Err(ConditionsError::field(info.name, "column length differs"));
            }
            m.columns.push(Column::Continuous(m.continuous.len()));
            m.features.push(info);
            m.continuous.push(col);
        }
        for (info, col) in bin {
            if col.len() != n {
                return Err(ConditionsError::field(info.name, "column length differs"));
            }
            m.columns.push(Column::Binary(m.binary.len()));
            m.features.push(info);
            m.binary.push_bools(&col);
        }
        m.generated = m.features.len();
        Ok(m)
    }

    /// Computes every feature of every scene (multi-core) and, when `cfg.dedup`,
    /// drops constant and exactly duplicated columns. Returns the matrix and the
    /// schema (to compute the same features for new scenes).
    pub fn from_scenes(
        scenes: &[Scene],
        cfg: &FeatureConfig,
    ) -> Result<(Self, FeatureSchema), ConditionsError> {
        if scenes.is_empty() {
            return Err(ConditionsError::field(
                "episodes",
                "no scenes: the data set is empty",
            ));
        }
        let normalised;
        let scenes = if same_layouts(scenes) {
            scenes
        } else {
            normalised = normalise_layouts(scenes);
            normalised.as_slice()
        };
        let first = &scenes[0];
        let schema = FeatureSchema::new(first, cfg)?;
        scenes
            .par_iter()
            .enumerate()
            .try_for_each(|(i, s)| schema.check_layout(s, i))?;
        let n = scenes.len();
        let n_cont = schema.cont_info.len();
        let n_bin = schema.comparisons.len();
        let n_dist = schema.distances.len();
        // Each chunk of 64 scenes yields its continuous rows and one word per comparison.
        let chunks: Vec<(Vec<Vec<f32>>, Vec<u64>)> = scenes
            .par_chunks(64)
            .map(|chunk| {
                let k = chunk.len();
                let mut rows = Vec::with_capacity(k);
                let mut dt = vec![0.0f64; n_dist * 64];
                for (s, scene) in chunk.iter().enumerate() {
                    let (vals, d) = schema.compute(scene);
                    for (i, v) in d.into_iter().enumerate() {
                        dt[i * 64 + s] = v;
                    }
                    rows.push(vals);
                }
                let words: Vec<u64> = schema
                    .comparisons
                    .iter()
                    .map(|&(i, j)| {
                        let a = &dt[i as usize * 64..i as usize * 64 + k];
                        let b = &dt[j as usize * 64..j as usize * 64 + k];
                        let mut w = 0u64;
                        for s in 0..k {
                            w |= u64::from(a[s] < b[s]) << s;
                        }
                        w
                    })
                    .collect();
                (rows, words)
            })
            .collect();
        let continuous: Vec<Vec<f32>> = (0..n_cont)
            .into_par_iter()
            .map(|f| {
                let mut col = Vec::with_capacity(n);
                for (rows, _) in &chunks {
                    col.extend(rows.iter().map(|r| r[f]));
                }
                col
            })
            .collect();
        let w = n.div_ceil(64);
        let mut words = vec![0u64; n_bin * w];
        words
            .par_chunks_mut(w.max(1))
            .enumerate()
            .for_each(|(f, col)| {
                if f < n_bin {
                    for (c, (_, ws)) in chunks.iter().enumerate() {
                        col[c] = ws[f];
                    }
                }
            });
        drop(chunks);
        let mut m = Self {
            n_samples: n,
            features: Vec::new(),
            columns: Vec::new(),
            continuous: Vec::new(),
            binary: BitColumns {
                words_per_column: w,
                words: Vec::new(),
            },
            generated: n_cont + n_bin,
            dropped_constant: 0,
            dropped_duplicate: 0,
        };
        let binary = BitColumns {
            words_per_column: w,
            words,
        };
        if cfg.dedup {
            m.push_deduplicated(&schema, continuous, &binary);
        } else {
            for (info, col) in schema.cont_info.iter().zip(continuous) {
                m.columns.push(Column::Continuous(m.continuous.len()));
                m.features.push(info.clone());
                m.continuous.push(col);
            }
            for (f, info) in schema.bin_info.iter().enumerate() {
                m.columns.push(Column::Binary(f));
                m.features.push(info.clone());
            }
            m.binary = binary;
        }
        Ok((m, schema))
    }

    fn push_deduplicated(
        &mut self,
        schema: &FeatureSchema,
        continuous: Vec<Vec<f32>>,
        binary: &BitColumns,
    ) {
        let n = self.n_samples;
        // Continuous: constant when every value has the same bits (NaN included).
        let hashes: Vec<Option<u64>> = continuous
            .par_iter()
            .map(|col| {
                let first = col.first()?.to_bits();
                if col.iter().all(|v| v.to_bits() == first) {
                    return None;
                }
                let mut h = DefaultHasher::new();
                for v in col {
                    v.to_bits().hash(&mut h);
                }
                Some(h.finish())
            })
            .collect();
        let mut by_hash: HashMap<u64, Vec<usize>> = HashMap::new();
        let mut kept_of_raw: Vec<Option<usize>> = Vec::new();
        for (f, (col, h)) in continuous.into_iter().zip(hashes).enumerate() {
            let Some(h) = h else {
                self.dropped_constant += 1;
                kept_of_raw.push(None);
                continue;
            };
            let bucket = by_hash.entry(h).or_default();
            let dup = bucket.iter().copied().find(|&k| {
                let Column::Continuous(c) = self.columns[k] else {
                    return false;
                };
                bits_equal(&self.continuous[c], &col)
            });
            match dup {
                Some(k) => {
                    self.features[k]
                        .aliases
                        .push(schema.cont_info[f].name.clone());
                    self.dropped_duplicate += 1;
                }
                None => {
                    bucket.push(self.features.len());
                    self.columns.push(Column::Continuous(self.continuous.len()));
                    self.features.push(schema.cont_info[f].clone());
                    self.continuous.push(col);
                }
            }
            kept_of_raw.push(Some(f));
        }
        let w = binary.words_per_column;
        let n_bin = schema.bin_info.len();
        let bin_hashes: Vec<Option<u64>> = (0..n_bin)
            .into_par_iter()
            .map(|f| {
                let col = binary.column(f);
                let ones: u32 = col.iter().map(|x| x.count_ones()).sum();
                if ones == 0 || ones as usize == n {
                    return None;
                }
                let mut h = DefaultHasher::new();
                col.hash(&mut h);
                Some(h.finish())
            })
            .collect();
        let mut bin_by_hash: HashMap<u64, Vec<usize>> = HashMap::new();
        let mut out = BitColumns {
            words_per_column: w,
            words: Vec::new(),
        };
        for (f, h) in bin_hashes.into_iter().enumerate() {
            let Some(h) = h else {
                self.dropped_constant += 1;
                continue;
            };
            let col = binary.column(f);
            let bucket = bin_by_hash.entry(h).or_default();
            let dup = bucket.iter().copied().find(|&k| {
                let Column::Binary(c) = self.columns[k] else {
                    return false;
                };
                out.column(c) == col
            });
            match dup {
                Some(k) => {
                    self.features[k]
                        .aliases
                        .push(schema.bin_info[f].name.clone());
                    self.dropped_duplicate += 1;
                }
                None => {
                    bucket.push(self.features.len());
                    self.columns.push(Column::Binary(out.len()));
                    self.features.push(schema.bin_info[f].clone());
                    out.push_words(col);
                }
            }
        }
        self.binary = out;
    }

    /// Appends a continuous column (not de-duplicated), e.g. a hidden feature.
    pub fn push_continuous(
        &mut self,
        info: FeatureInfo,
        col: Vec<f32>,
    ) -> Result<(), ConditionsError> {
        if col.len() != self.n_samples {
            return Err(ConditionsError::field(info.name, "column length differs"));
        }
        if info.binary {
            return Err(ConditionsError::field(info.name, "is not continuous"));
        }
        self.columns.push(Column::Continuous(self.continuous.len()));
        self.features.push(info);
        self.continuous.push(col);
        self.generated += 1;
        Ok(())
    }

    /// Number of feature columns.
    pub fn n_features(&self) -> usize {
        self.features.len()
    }

    /// Value of feature `f` for sample `s` (binary ones as 0/1).
    pub fn value(&self, f: usize, s: usize) -> f64 {
        match self.columns[f] {
            Column::Continuous(c) => f64::from(self.continuous[c][s]),
            Column::Binary(b) => f64::from(u8::from(self.binary.get(b, s))),
        }
    }

    /// Index of the feature with this name (or alias).
    pub fn find(&self, name: &str) -> Option<usize> {
        self.features
            .iter()
            .position(|f| f.name == name)
            .or_else(|| {
                self.features
                    .iter()
                    .position(|f| f.aliases.iter().any(|a| a == name))
            })
    }

    /// Resident size of the columns in bytes (continuous `f32` + bit-packed binary).
    pub fn bytes(&self) -> usize {
        self.continuous.iter().map(|c| c.len() * 4).sum::<usize>() + self.binary.words.len() * 8
    }
}

fn bits_equal(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}
