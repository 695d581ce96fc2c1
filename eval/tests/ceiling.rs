//! `essg-eval ceiling` and `--max-steps` on a tiny procedural cache: the ceiling bounds the
//! oracle, the oracle's episodes end by Stop under a long budget, the text ends with the
//! `ceiling_node_recall:` line and the JSON carries the same figure.

use essg_sim::cache::{build_cache, CacheParams};
use essg_sim::procgen::ProcgenConfig;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_essg-eval"))
}

#[test]
fn ceiling_bounds_the_oracle_and_ends_with_its_figure() {
    let d = tempfile::tempdir().unwrap();
    let cache = d.path().join("tiny.lmdb");
    let mut params = CacheParams::small();
    params.image_size = 0;
    build_cache(&cache, &essg_sim::sources::procedural(&ProcgenConfig::default(), 4, 0), &params, &|_| {}).unwrap();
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
    let long = bin().args(["--cache"]).arg(&cache).args(["--policy", "oracle", "--episodes", "3", "--max-steps", "300"]).output().unwrap();
    assert!(long.status.success());
    let row = String::from_utf8(long.stdout).unwrap();
    let row = row.lines().last().unwrap().to_string();
    let cols: Vec<&str> = row.split_whitespace().collect();
    assert_eq!(cols.last().unwrap().parse::<f64>().unwrap(), 1.0, "{row}");
    assert!(cols[cols.len() - 5].parse::<f64>().unwrap() < 150.0, "episode length {row}");
    // Bad input is refused.
    assert!(!bin().args(["ceiling", "--cache"]).arg(&cache).args(["--budgets", "x"]).output().unwrap().status.success());
    assert!(!bin().args(["--cache"]).arg(&cache).args(["--max-steps", "0"]).output().unwrap().status.success());
}
