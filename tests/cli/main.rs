//! End-to-end tests of the `alpaca` command line: the real binary on small inputs,
//! its JSON output parsed and checked (`logic`, `pwm`/`forecast`, `conditions` and
//! their `bench` commands).
//!
//! Every test runs the binary in a fresh temporary directory (relative defaults
//! such as `models/` and `data/` land there) and keeps its budgets tiny.

mod conditions;
mod logic;
mod pusher;
mod pwm;
mod startup;

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

/// A file of the repository (test data).
pub fn repo_file(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// Runs `alpaca ARGS` in `dir`; panics with its stderr unless it succeeds; returns
/// its stdout.
pub fn alpaca(dir: &Path, args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_alpaca"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("the alpaca binary runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "alpaca {args:?} failed ({}):\n{stderr}",
        out.status
    );
    String::from_utf8(out.stdout).expect("UTF-8 output")
}

/// Runs `alpaca ARGS` in `dir` expecting it to fail; returns its stderr.
pub fn alpaca_fails(dir: &Path, args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_alpaca"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("the alpaca binary runs");
    assert!(!out.status.success(), "alpaca {args:?} succeeded");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The whole output as one JSON value.
pub fn json(stdout: &str) -> Value {
    serde_json::from_str(stdout).unwrap_or_else(|e| panic!("not JSON ({e}):\n{stdout}"))
}

/// Every non-empty output line as a JSON value.
pub fn json_lines(stdout: &str) -> Vec<Value> {
    stdout
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect()
}

/// A path as a command-line argument.
pub fn arg(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}
