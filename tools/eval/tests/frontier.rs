//! The explorer's learned frontier from the command line on a tiny procedural cache:
//! `--frontier-prior` and `--frontier-sight-from` learn from the scenes named, say what the
//! prior learned, and refuse a held-out scene (its labels would be read by what is evaluated
//! on it); `--frontier-labels` is the diagnostic explorer told where the objects are;
//! `--frontier-near` and `--frontier-near-cells` are checked as their config keys are,
//! `--frontier-near-from` learns the kinds' weights from the scenes named (and refuses a
//! held-out one), `--rollout` parses its three numbers and refuses ones out of range.

use essg_sim::cache::{build_cache, CacheParams};
use essg_sim::procgen::ProcgenConfig;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_essg-eval"))
}

/// The Node Recall of the table's last row.
fn node_recall(out: &str) -> f64 {
    let row = out.lines().last().unwrap();
    row.split_whitespace().nth(3).unwrap_or_else(|| panic!("{row:?}")).parse().unwrap()
}

#[test]
fn the_learned_frontier_reads_only_the_scenes_it_is_given() {
    let d = tempfile::tempdir().unwrap();
    let cache = d.path().join("tiny.lmdb");
    let mut params = CacheParams::small();
    params.image_size = 0;
    build_cache(&cache, &essg_sim::sources::procedural(&ProcgenConfig::default(), 4, 0), &params, &|_| {}).unwrap();
    let run = |extra: &[&str]| {
        bin()
            .args(["--cache"])
            .arg(&cache)
            .args(["--policy", "explorer", "--episodes", "2", "--max-steps", "15"])
            .args(extra)
            .output()
            .unwrap()
    };
    // The last three scenes are held out: Proc0000 is the only one left to learn from.
    let learned = run(&["--frontier-prior", "Proc0000", "--frontier-sight-from", "Proc0000"]);
    assert!(learned.status.success(), "{}", String::from_utf8_lossy(&learned.stderr));
    let out = String::from_utf8(learned.stdout).unwrap();
    let line = out.lines().find(|l| l.starts_with("object prior from Proc0000")).unwrap_or_else(|| panic!("{out}"));
    assert!(line.contains("an edge cell") && line.contains("nodes"), "{line}");
    assert!(out.lines().any(|l| l.starts_with("sight model from Proc0000") && l.contains("in front")), "{out}");
    let nr = node_recall(&out);
    assert!((0.0..=1.0).contains(&nr) && nr > 0.0, "{out}");
    let told = run(&["--frontier-labels"]);
    assert!(told.status.success(), "{}", String::from_utf8_lossy(&told.stderr));
    assert!(node_recall(&String::from_utf8(told.stdout).unwrap()) > 0.0);
    for flag in ["--frontier-prior", "--frontier-sight-from"] {
        let refused = run(&[flag, "Proc0000,Proc0002"]);
        assert!(!refused.status.success());
        let err = String::from_utf8_lossy(&refused.stderr);
        assert!(err.contains("Proc0002 is a held-out scene"), "{flag}: {err}");
    }
    let missing = run(&["--frontier-prior", "Proc0099"]);
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("Proc0099 is not in the cache"));
    assert!(!run(&["--frontier-prior", "Proc0000", "--frontier-labels"]).status.success(), "a told explorer learns nothing");
    // What seen objects add to the frontier: an explorer setting, checked like the config's.
    let near = run(&["--frontier-near", "2", "--frontier-near-cells", "2"]);
    assert!(near.status.success(), "{}", String::from_utf8_lossy(&near.stderr));
    assert!((0.0..=1.0).contains(&node_recall(&String::from_utf8(near.stdout).unwrap())));
    let kinds = run(&["--frontier-near", "2", "--frontier-near-from", "Proc0000"]);
    assert!(kinds.status.success(), "{}", String::from_utf8_lossy(&kinds.stderr));
    let out = String::from_utf8(kinds.stdout).unwrap();
    let line = out.lines().find(|l| l.starts_with("near weights from Proc0000")).unwrap_or_else(|| panic!("{out}"));
    assert!(line.contains("objects") && line.contains("least") && line.contains("most"), "{line}");
    assert!((0.0..=1.0).contains(&node_recall(&out)));
    let refused = run(&["--frontier-near", "2", "--frontier-near-from", "Proc0000,Proc0003"]);
    assert!(!refused.status.success());
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("--frontier-near-from: Proc0003 is a held-out scene"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );
    let rolled = run(&["--rollout", "4,5,0.8"]);
    assert!(rolled.status.success(), "{}", String::from_utf8_lossy(&rolled.stderr));
    assert!(node_recall(&String::from_utf8(rolled.stdout).unwrap()) > 0.0);
    for (bad, says) in [("0,5,0.8", "candidates"), ("4,5", "CANDIDATES,HORIZON,DISCOUNT"), ("4,5,2", "discount")] {
        let refused = run(&["--rollout", bad]);
        assert!(!refused.status.success());
        let err = String::from_utf8_lossy(&refused.stderr);
        assert!(err.contains("--rollout") && err.contains(says), "{bad}: {err}");
    }
    for (flag, bad) in [("--frontier-near", "101"), ("--frontier-near-cells", "9")] {
        let refused = run(&[flag, bad]);
        assert!(!refused.status.success());
        let key = if flag == "--frontier-near" { "ego.near_worth" } else { "ego.near_cells" };
        assert!(String::from_utf8_lossy(&refused.stderr).contains(key), "{flag} {bad}: {}", String::from_utf8_lossy(&refused.stderr));
    }
}
