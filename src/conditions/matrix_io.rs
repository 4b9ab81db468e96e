//! Writing and reading feature matrices: CSV (a header of quoted names, one row per
//! sample), a compact binary form (`.alpf`: JSON header + `f32` columns + bit-packed
//! binary columns) and NumPy `.npy` (dense `float32`, names in `<file>.names.json`).

use std::io::{BufWriter, Read, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::ConditionsError;
use super::features::{BitColumns, Column, FeatureInfo, FeatureMatrix};

const MAGIC: &[u8; 8] = b"ALPCFEAT";

/// Output format of a feature matrix.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum MatrixFormat {
    /// Comma-separated values with a header row.
    Csv,
    /// Compact binary form (bit-packed binary features).
    Bin,
    /// NumPy array (dense float32).
    Npy,
}

impl MatrixFormat {
    /// The format implied by a file extension (`.csv`, `.npy`, anything else binary).
    pub fn from_path(p: &Path) -> Self {
        match p
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref()
        {
            Some("csv") => Self::Csv,
            Some("npy") => Self::Npy,
            _ => Self::Bin,
        }
    }
}

#[derive(Serialize, Deserialize)]
struct Header {
    n_samples: usize,
    features: Vec<FeatureInfo>,
    columns: Vec<Column>,
    n_continuous: usize,
    n_binary: usize,
    generated: usize,
    dropped_constant: usize,
    dropped_duplicate: usize,
}

fn io(e: impl std::fmt::Display, p: &Path) -> ConditionsError {
    ConditionsError::Io(format!("{}: {e}", p.display()))
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// Writes `m` to `path` in `format`.
pub fn write_matrix(
    m: &FeatureMatrix,
    path: &Path,
    format: MatrixFormat,
) -> Result<(), ConditionsError> {
    let f = std::fs::File::create(path).map_err(|e| io(e, path))?;
    let mut w = BufWriter::with_capacity(1 << 20, f);
    match format {
        MatrixFormat::Csv => {
            let header: Vec<String> = std::iter::once("sample".to_string())
                .chain(m.features.iter().map(|f| csv_field(&f.name)))
                .collect();
            writeln!(w, "{}", header.join(",")).map_err(|e| io(e, path))?;
            let mut line = String::new();
            for s in 0..m.n_samples {
                line.clear();
                line.push_str(&s.to_string());
                for c in &m.columns {
                    line.push(',');
                    match *c {
                        Column::Continuous(i) => line.push_str(&format!("{}", m.continuous[i][s])),
                        Column::Binary(i) => line.push(if m.binary.get(i, s) { '1' } else { '0' }),
                    }
                }
                line.push('\n');
                w.write_all(line.as_bytes()).map_err(|e| io(e, path))?;
            }
        }
        MatrixFormat::Bin => {
            let header = Header {
                n_samples: m.n_samples,
                features: m.features.clone(),
                columns: m.columns.clone(),
                n_continuous: m.continuous.len(),
                n_binary: m.binary.len(),
                generated: m.generated,
                dropped_constant: m.dropped_constant,
                dropped_duplicate: m.dropped_duplicate,
            };
            let json = serde_json::to_vec(&header).map_err(|e| io(e, path))?;
            w.write_all(MAGIC).map_err(|e| io(e, path))?;
            w.write_all(&1u32.to_le_bytes()).map_err(|e| io(e, path))?;
            w.write_all(&(json.len() as u64).to_le_bytes())
                .map_err(|e| io(e, path))?;
            w.write_all(&json).map_err(|e| io(e, path))?;
            for col in &m.continuous {
                for v in col {
                    w.write_all(&v.to_le_bytes()).map_err(|e| io(e, path))?;
                }
            }
            for word in &m.binary.words {
                w.write_all(&word.to_le_bytes()).map_err(|e| io(e, path))?;
            }
        }
        MatrixFormat::Npy => {
            let shape = format!("({}, {})", m.n_samples, m.n_features());
            write_npy_header(&mut w, "<f4", &shape).map_err(|e| io(e, path))?;
            let mut row = Vec::with_capacity(m.n_features() * 4);
            for s in 0..m.n_samples {
                row.clear();
                for f in 0..m.n_features() {
                    row.extend_from_slice(&(m.value(f, s) as f32).to_le_bytes());
                }
                w.write_all(&row).map_err(|e| io(e, path))?;
            }
            let names: Vec<&str> = m.features.iter().map(|f| f.name.as_str()).collect();
            let np = path.with_extension("names.json");
            std::fs::write(&np, serde_json::to_vec(&names).map_err(|e| io(e, &np))?)
                .map_err(|e| io(e, &np))?;
        }
    }
    w.flush().map_err(|e| io(e, path))
}

/// Writes an `.npy` version-1 header for a C-ordered array.
pub fn write_npy_header(w: &mut impl Write, descr: &str, shape: &str) -> std::io::Result<()> {
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    let total = 10 + dict.len() + 1;
    let pad = (64 - total % 64) % 64;
    dict.push_str(&" ".repeat(pad));
    dict.push('\n');
    w.write_all(b"\x93NUMPY\x01\x00")?;
    w.write_all(&(dict.len() as u16).to_le_bytes())?;
    w.write_all(dict.as_bytes())
}

/// Reads a matrix written in the binary form.
pub fn read_binary(path: &Path) -> Result<FeatureMatrix, ConditionsError> {
    let mut f = std::fs::File::open(path).map_err(|e| io(e, path))?;
    let mut buf = Vec::new();
    f.read_to_end(&mut buf).map_err(|e| io(e, path))?;
    let bad = || ConditionsError::Io(format!("{}: not an alpaca feature matrix", path.display()));
    if buf.len() < 20 || &buf[..8] != MAGIC {
        return Err(bad());
    }
    let hl = u64::from_le_bytes(buf[12..20].try_into().map_err(|_| bad())?) as usize;
    let body = buf.get(20..20 + hl).ok_or_else(bad)?;
    let h: Header = serde_json::from_slice(body).map_err(|e| io(e, path))?;
    let mut at = 20 + hl;
    let mut continuous = Vec::with_capacity(h.n_continuous);
    for _ in 0..h.n_continuous {
        let bytes = buf.get(at..at + 4 * h.n_samples).ok_or_else(bad)?;
        continuous.push(
            bytes
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
        );
        at += 4 * h.n_samples;
    }
    let wpc = h.n_samples.div_ceil(64);
    let n_words = wpc * h.n_binary;
    let bytes = buf.get(at..at + 8 * n_words).ok_or_else(bad)?;
    let words = bytes
        .chunks_exact(8)
        .map(|c| u64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
        .collect();
    Ok(FeatureMatrix {
        n_samples: h.n_samples,
        features: h.features,
        columns: h.columns,
        continuous,
        binary: BitColumns {
            words_per_column: wpc,
            words,
        },
        generated: h.generated,
        dropped_constant: h.dropped_constant,
        dropped_duplicate: h.dropped_duplicate,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conditions::features::FeatureKind;

    #[test]
    fn binary_round_trip_and_csv_quotes_names() {
        let m = FeatureMatrix::from_columns(
            vec![(
                FeatureInfo::continuous("Distance(a, b)", "m", FeatureKind::Distance),
                vec![0.5, 1.5, 2.5],
            )],
            vec![(
                FeatureInfo::binary("b", None, FeatureKind::Column),
                vec![true, false, true],
            )],
        )
        .unwrap();
        let dir = std::env::temp_dir().join(format!("alpaca-cond-io-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bin = dir.join("m.alpf");
        write_matrix(&m, &bin, MatrixFormat::Bin).unwrap();
        let back = read_binary(&bin).unwrap();
        assert_eq!(back.features, m.features);
        assert_eq!(back.continuous, m.continuous);
        assert_eq!(back.binary, m.binary);
        let csv = dir.join("m.csv");
        write_matrix(&m, &csv, MatrixFormat::from_path(&csv)).unwrap();
        let text = std::fs::read_to_string(&csv).unwrap();
        assert_eq!(
            text,
            "sample,\"Distance(a, b)\",b\n0,0.5,1\n1,1.5,0\n2,2.5,1\n"
        );
        let npy = dir.join("m.npy");
        write_matrix(&m, &npy, MatrixFormat::from_path(&npy)).unwrap();
        let raw = std::fs::read(&npy).unwrap();
        assert_eq!(raw.len(), 128 + 3 * 2 * 4);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
