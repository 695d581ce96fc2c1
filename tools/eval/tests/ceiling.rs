//! The bounds of `essg-eval` on a tiny procedural cache. `essg-eval ceiling` and a step
//! budget of `--config` (`[env] max_steps`): the ceiling bounds the oracle, the oracle's episodes end by Stop under a
//! long budget, the text ends with the `ceiling_node_recall:` line and the JSON carries the
//! same figure. `--stop-bound`: beside each policy's row the most Node Recall its own walks
//! would give if each episode were ended by Stop where it pays within a mean length, never
//! above what the whole walks found, never below every episode ended as the same step, and
//! within the mean length asked for.

use essg_sim::cache::{build_cache, CacheParams};
use essg_sim::procgen::ProcgenConfig;
use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_essg-eval"))
}

/// Four procedural kitchens without images in `dir` (the last three held out).
fn tiny_cache(dir: &Path) -> PathBuf {
    let cache = dir.join("tiny.lmdb");
    let mut params = CacheParams::small();
    params.image_size = 0;
    build_cache(&cache, &essg_sim::sources::procedural(&ProcgenConfig::default(), 4, 0), &params, &|_| {}).unwrap();
    cache
}

/// A run config in `dir` holding only `[env] max_steps = steps` (the rest its defaults).
fn budget_config(dir: &Path, steps: u32) -> PathBuf {
    let p = dir.join(format!("steps-{steps}.toml"));
    std::fs::write(&p, format!("[env]\nmax_steps = {steps}\n")).unwrap();
    p
}

#[test]
fn ceiling_bounds_the_oracle_and_ends_with_its_figure() {
    let d = tempfile::tempdir().unwrap();
    let cache = tiny_cache(d.path());
    let text = bin().args(["ceiling", "--cache"]).arg(&cache).args(["--episodes", "3", "--budgets", "10,40"]).output().unwrap();
    assert!(text.status.success(), "{}", String::from_utf8_lossy(&text.stderr));
    let out = String::from_utf8(text.stdout).unwrap();
    let last = out.lines().last().unwrap();
    let ceiling: f64 = last.strip_prefix("ceiling_node_recall: ").unwrap_or_else(|| panic!("last line {last:?}")).parse().unwrap();
    assert!((0.0..=1.0).contains(&ceiling) && ceiling > 0.5, "{out}");
    assert!(out.contains("oracle@10") && out.contains("oracle@40") && out.contains("never be completed"), "{out}");
    let json = bin().args(["ceiling", "--cache"]).arg(&cache).args(["--episodes", "3", "--budgets", "10,40", "--json"]).output().unwrap();
    assert!(json.status.success());
    let v: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    assert!((v["ceiling_node_recall"].as_f64().unwrap() - ceiling).abs() < 1e-4);
    let oracle = v["oracle"].as_array().unwrap();
    assert_eq!(oracle.len(), 2);
    for o in oracle {
        let nr = o["node_recall"].as_f64().unwrap();
        assert!(nr <= ceiling + 1e-9, "the oracle ({nr}) cannot pass the ceiling ({ceiling})");
        assert!(o["node_recall_of_coverable"].as_f64().unwrap() <= 1.0 + 1e-9);
    }
    assert!(oracle[1]["node_recall"].as_f64().unwrap() >= oracle[0]["node_recall"].as_f64().unwrap() - 1e-9);
    assert_eq!(v["scenes"].as_array().unwrap().len(), 3, "the last three scenes are held out");
    // A long budget: the oracle's episodes end by Stop (the table's last column is the stop rate).
    let long = bin()
        .args(["--cache"])
        .arg(&cache)
        .args(["--policy", "oracle", "--episodes", "3", "--config"])
        .arg(budget_config(d.path(), 300))
        .output()
        .unwrap();
    assert!(long.status.success());
    let row = String::from_utf8(long.stdout).unwrap();
    let row = row.lines().last().unwrap().to_string();
    let cols: Vec<&str> = row.split_whitespace().collect();
    assert_eq!(cols.last().unwrap().parse::<f64>().unwrap(), 1.0, "{row}");
    assert!(cols[cols.len() - 5].parse::<f64>().unwrap() < 150.0, "episode length {row}");
    // Bad input is refused.
    assert!(!bin().args(["ceiling", "--cache"]).arg(&cache).args(["--budgets", "x"]).output().unwrap().status.success());
    let zero = bin().args(["--cache"]).arg(&cache).arg("--config").arg(budget_config(d.path(), 0)).output().unwrap();
    assert!(!zero.status.success() && String::from_utf8_lossy(&zero.stderr).contains("env.max_steps"));
}

#[test]
fn the_stop_bound_lies_between_the_clock_and_the_whole_walk() {
    let d = tempfile::tempdir().unwrap();
    let cache = tiny_cache(d.path());
    let run = |extra: &[&str]| {
        bin().arg("--cache").arg(&cache).args(["--policy", "explorer,random", "--episodes", "4"]).args(extra).output().unwrap()
    };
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

/// Issue 38, item 10: `--stage` outside 1-4 and `--episodes 0` are refused before anything
/// runs, with the flag named (they used to change the results or print a table of zeros).
#[test]
fn out_of_range_stages_and_zero_episodes_are_refused() {
    for args in [
        vec!["--stage", "0"],
        vec!["--stage", "9"],
        vec!["--episodes", "0"],
        vec!["ceiling", "--episodes", "0"],
        vec!["ceiling", "--stage", "5"],
    ] {
        let out = bin().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} was accepted");
        assert!(err.contains(args[args.len() - 2]), "{args:?}: the error names the flag: {err}");
    }
}
