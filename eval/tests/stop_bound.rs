//! `essg-eval --stop-bound` on a tiny procedural cache: beside each policy's row the most
//! Node Recall its own walks would give if each episode were ended by Stop where it pays
//! within a mean length, never above what the whole walks found, never below every episode
//! ended as the same step, and within the mean length asked for.

use essg_sim::cache::{build_cache, CacheParams};
use essg_sim::procgen::ProcgenConfig;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_essg-eval"))
}

#[test]
fn the_stop_bound_lies_between_the_clock_and_the_whole_walk() {
    let d = tempfile::tempdir().unwrap();
    let cache = d.path().join("tiny.lmdb");
    let mut params = CacheParams::small();
    params.image_size = 0;
    build_cache(&cache, &essg_sim::sources::procedural(&ProcgenConfig::default(), 4, 0), &params, &|_| {}).unwrap();
    let run = |extra: &[&str]| bin().arg("--cache").arg(&cache).args(["--policy", "explorer,random", "--episodes", "4"]).args(extra).output().unwrap();
    let json = run(&["--stop-bound", "12", "--json"]);
    assert!(json.status.success(), "{}", String::from_utf8_lossy(&json.stderr));
    let v: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    let (rows, bounds) = (v["rows"].as_array().unwrap(), v["stop_bounds"].as_array().unwrap());
    assert_eq!(bounds.len(), 2, "one bound per policy");
    for (row, b) in rows.iter().zip(bounds) {
        let f = |k: &str| b[k].as_f64().unwrap_or_else(|| panic!("{k} in {b}"));
        assert_eq!(f("budget"), 12.0);
        assert!(f("length") <= 12.0 + 1e-9 && f("length") >= 1.0, "{b}");
        assert!(f("at_step_length") <= 12.0 + 1e-9, "{b}");
        assert!(f("node_recall") >= f("at_step_node_recall") - 1e-9, "a rule that reads the clock is one of the rules: {b}");
        // Ending sooner never finds more than the whole walk (the policies here run 40 steps).
        assert!(f("node_recall") <= row["node_recall"].as_f64().unwrap() + 1e-9, "{b} against {row}");
        assert!((0.0..=1.0).contains(&f("stopped")) && f("price") >= 0.0, "{b}");
    }
    // A budget as long as the episodes keeps everything the walks found.
    let long = run(&["--stop-bound", "40", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&long.stdout).unwrap();
    for (row, b) in v["rows"].as_array().unwrap().iter().zip(v["stop_bounds"].as_array().unwrap()) {
        assert!((b["node_recall"].as_f64().unwrap() - row["node_recall"].as_f64().unwrap()).abs() < 1e-6, "{b} against {row}");
        assert_eq!(b["price"].as_f64().unwrap(), 0.0);
    }
    // The text names each policy's bound on its own line.
    let text = String::from_utf8(run(&["--stop-bound", "12"]).stdout).unwrap();
    assert_eq!(text.lines().filter(|l| l.starts_with("stop bound ")).count(), 2, "{text}");
    // A mean length below one step is refused with the flag's name.
    let bad = run(&["--stop-bound", "0.5"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--stop-bound"), "{}", String::from_utf8_lossy(&bad.stderr));
}
