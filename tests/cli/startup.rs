//! The light `alpaca` front binary: the commands that need no libtorch run without
//! the dynamic loader ever opening it, the others are handed to `alpaca-full` and
//! behave as before. The loader's own trace (`LD_DEBUG=libs`, glibc) is the witness;
//! `alpaca-full` under the same trace is the control that shows the check can fail.

use std::path::Path;
use std::process::Command;

/// Runs `bin ARGS` with the loader tracing library loads; returns (success, stdout,
/// loader trace + stderr).
fn traced(bin: &str, dir: &Path, args: &[&str]) -> (bool, String, String) {
    let out = Command::new(bin)
        .args(args)
        .current_dir(dir)
        .env("LD_DEBUG", "libs")
        .output()
        .expect("the binary runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn loads_libtorch(trace: &str) -> bool {
    trace.contains("libtorch_cpu.so")
}

#[test]
fn light_commands_never_load_libtorch_and_the_rest_are_handed_over() {
    let dir = tempfile::tempdir().unwrap();
    let front = env!("CARGO_BIN_EXE_alpaca");
    let full = env!("CARGO_BIN_EXE_alpaca-full");
    let out = dir.path().join("e.jsonl");
    let out_s = out.to_str().unwrap();
    for args in [
        vec!["--version"],
        vec!["--help"],
        vec!["forecast", "--help"],
        vec!["config", "show"],
        vec![
            "simulate",
            "--app",
            "pusher",
            "--episodes",
            "2",
            "--seed",
            "3",
            "--out",
            out_s,
        ],
        vec!["render", "--input", out_s, "--out", "r.svg"],
        vec!["logic", "--help"],
    ] {
        let (ok, _, trace) = traced(front, dir.path(), &args);
        assert!(ok, "alpaca {args:?} failed:\n{trace}");
        assert!(
            !loads_libtorch(&trace),
            "alpaca {args:?} loaded libtorch:\n{}",
            trace
                .lines()
                .filter(|l| l.contains("libtorch"))
                .collect::<Vec<_>>()
                .join("\n")
        );
    }
    assert_eq!(std::fs::read_to_string(&out).unwrap().lines().count(), 2);
    // Control: the full binary loads it, for the same command.
    let (ok, _, trace) = traced(full, dir.path(), &["--version"]);
    assert!(ok);
    assert!(
        loads_libtorch(&trace),
        "the control saw no libtorch load:\n{trace}"
    );
    // A command that needs libtorch goes through the front and works (the toy
    // application's world models are trained with tch).
    let (ok, stdout, trace) = traced(front, dir.path(), &["pwm", "train", "--app", "no-such-app"]);
    assert!(!ok, "{stdout}");
    assert!(loads_libtorch(&trace), "handed to alpaca-full:\n{trace}");
    assert!(trace.contains("no-such-app"), "{trace}");
}
