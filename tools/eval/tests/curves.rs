//! `essg-eval --curves F [--stop-signals]` on a tiny procedural cache: one JSON line per
//! episode with its Node Recall after every step, the same walks the table and the stop
//! bound count (the clock's figure is the curves' own), and per state the explorer's
//! signals; `--stop-signals` needs `--curves`, an unwritable file is refused by name.

use essg_sim::cache::{build_cache, CacheParams};
use essg_sim::procgen::ProcgenConfig;
use std::process::Command;

#[test]
fn the_curves_hold_every_episode_s_recall_and_the_explorer_s_signals() {
    let d = tempfile::tempdir().unwrap();
    let cache = d.path().join("tiny.lmdb");
    let mut params = CacheParams::small();
    params.image_size = 0;
    build_cache(&cache, &essg_sim::sources::procedural(&ProcgenConfig::default(), 4, 0), &params, &|_| {}).unwrap();
    let curves = d.path().join("curves.jsonl");
    let config = d.path().join("budget.toml");
    std::fs::write(&config, "[env]\nmax_steps = 12\n").unwrap();
    let run = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_essg-eval"))
            .arg("--cache")
            .arg(&cache)
            .args(["--policy", "explorer", "--episodes", "3", "--json", "--stop-bound", "6", "--config"])
            .arg(&config)
            .args(extra)
            .output()
            .unwrap()
    };
    let out = run(&["--curves", curves.to_str().unwrap(), "--stop-signals"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let lines: Vec<serde_json::Value> =
        std::fs::read_to_string(&curves).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 9, "three held-out scenes, three episodes each");
    let mut at6 = 0.0;
    for (i, e) in lines.iter().enumerate() {
        let length = e["length"].as_u64().unwrap() as usize;
        let recall: Vec<f64> = e["recall"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        let signals = e["signals"].as_array().unwrap();
        assert_eq!((e["episode"].as_u64().unwrap() as usize, e["policy"].as_str().unwrap()), (i % 3, "explorer (mh)"));
        assert_eq!(recall.len(), length + 1, "line {i}: the start and every step");
        assert_eq!(signals.len(), length, "line {i}: one state before each step");
        assert!(recall.windows(2).all(|w| w[1] >= w[0]), "line {i}: Node Recall never falls");
        for s in signals {
            for k in ["best", "walk", "left", "deficit"] {
                assert!(s[k].as_f64().unwrap() >= 0.0, "line {i}: {k} {s}");
            }
        }
        // The objects seen never fall, and the walk sees some.
        let seen: Vec<u64> = signals.iter().map(|s| s["seen"].as_u64().unwrap()).collect();
        assert!(seen.windows(2).all(|w| w[1] >= w[0]) && seen[length - 1] > 0, "line {i}: {seen:?}");
        at6 += recall[6.min(length) - 1];
    }
    let clock = report["stop_bounds"][0]["at_step_node_recall"].as_f64().unwrap();
    assert!((clock - at6 / 9.0).abs() < 1e-5, "the clock's figure {clock} is the curves' {}", at6 / 9.0);
    let mean: f64 = lines.iter().map(|e| *e["recall"].as_array().unwrap().last().unwrap().as_f64().as_ref().unwrap()).sum::<f64>() / 9.0;
    assert!((mean - report["rows"][0]["node_recall"].as_f64().unwrap()).abs() < 1e-5, "the table's walks");
    // Without --stop-signals, no signals; --stop-signals alone is refused.
    let plain = run(&["--curves", curves.to_str().unwrap()]);
    assert!(plain.status.success());
    assert!(std::fs::read_to_string(&curves).unwrap().lines().all(|l| !l.contains("signals")));
    let alone = run(&["--stop-signals"]);
    assert!(!alone.status.success() && String::from_utf8_lossy(&alone.stderr).contains("--curves"));
    let nowhere = run(&["--curves", "/nonexistent-dir/c.jsonl"]);
    assert!(!nowhere.status.success());
    assert!(
        String::from_utf8_lossy(&nowhere.stderr).contains("--curves: cannot create /nonexistent-dir/c.jsonl"),
        "{}",
        String::from_utf8_lossy(&nowhere.stderr)
    );
}
