//! The explorer's frontier and planner from `--config FILE` on a tiny procedural cache: the
//! run config's `[env.ego]` frontier (near_worth, near_cells, near_scenes: the kinds' weights
//! learnt from the scenes named, which must not be held out) is checked as the learner checks
//! it; its explorer Stop (`[teacher]`, or `[stop]` with rule = "explorer") ends the explorer's
//! episodes; keys removed from the config are refused as unknown, as are the flags that
//! mirrored config keys; `--frontier-labels` is the diagnostic explorer told where the
//! objects are.

use essg_sim::cache::{build_cache, CacheParams};
use essg_sim::procgen::ProcgenConfig;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_essg-eval"))
}

/// The Node Recall of the table's last row.
fn node_recall(out: &str) -> f64 {
    let row = out.lines().last().unwrap();
    row.split_whitespace().nth(3).unwrap_or_else(|| panic!("{row:?}")).parse().unwrap()
}

/// The mean episode length of the table's last row.
fn episode_length(out: &str) -> f64 {
    let row = out.lines().last().unwrap();
    let cols: Vec<&str> = row.split_whitespace().collect();
    cols[cols.len() - 5].parse().unwrap_or_else(|_| panic!("{row:?}"))
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn the_explorer_reads_its_frontier_and_its_stop_from_the_config() {
    let d = tempfile::tempdir().unwrap();
    let cache = d.path().join("tiny.lmdb");
    let mut params = CacheParams::small();
    params.image_size = 0;
    build_cache(&cache, &essg_sim::sources::procedural(&ProcgenConfig::default(), 4, 0), &params, &|_| {}).unwrap();
    let mut n = 0;
    // A complete small run config: `[env] max_steps = 15` and `extra`.
    let mut config = |extra: &str| -> PathBuf {
        n += 1;
        let p = d.path().join(format!("c{n}.toml"));
        std::fs::write(&p, format!("[env]\nmax_steps = 15\n{extra}")).unwrap();
        p
    };
    let run = |config: &Path, extra: &[&str]| {
        bin()
            .args(["--cache"])
            .arg(&cache)
            .args(["--policy", "explorer", "--episodes", "2", "--config"])
            .arg(config)
            .args(extra)
            .output()
            .unwrap()
    };
    let plain = config("");
    let base = run(&plain, &[]);
    assert!(base.status.success(), "{}", stderr(&base));
    let base = String::from_utf8(base.stdout).unwrap();
    assert!((0.0..=1.0).contains(&node_recall(&base)) && node_recall(&base) > 0.0, "{base}");
    assert!(episode_length(&base) > 3.0, "{base}");
    // What seen objects add to the frontier, weighed by kinds learnt on Proc0000 (the last
    // three scenes are held out).
    let kinds = run(&config("[env.ego]\nnear_worth = 2.0\nnear_cells = 2\nnear_scenes = \"Proc0000\"\n"), &[]);
    assert!(kinds.status.success(), "{}", stderr(&kinds));
    let out = String::from_utf8(kinds.stdout).unwrap();
    let line = out.lines().find(|l| l.starts_with("near weights from Proc0000")).unwrap_or_else(|| panic!("{out}"));
    assert!(line.contains("objects") && line.contains("least") && line.contains("most"), "{line}");
    assert!((0.0..=1.0).contains(&node_recall(&out)));
    let leak = run(&config("[env.ego]\nnear_worth = 2.0\nnear_scenes = \"Proc0000,Proc0003\"\n"), &[]);
    assert!(!leak.status.success());
    assert!(stderr(&leak).contains("env.ego.near_scenes: Proc0003 is a held-out scene"), "{}", stderr(&leak));
    let missing = run(&config("[env.ego]\nnear_worth = 2.0\nnear_scenes = \"Proc0099\"\n"), &[]);
    assert!(!missing.status.success() && stderr(&missing).contains("Proc0099 is not in the cache"), "{}", stderr(&missing));
    for (bad, key) in [("near_worth = 101.0", "ego.near_worth"), ("near_cells = 9", "ego.near_cells")] {
        let refused = run(&config(&format!("[env.ego]\n{bad}\n")), &[]);
        assert!(!refused.status.success() && stderr(&refused).contains(key), "{bad}: {}", stderr(&refused));
    }
    // The explorer's Stop: the teacher's clock, and the evaluation's rule of `[stop]`.
    for stop in ["[teacher]\nkind = \"explorer\"\nstop_at = 3\n", "[stop]\nrule = \"explorer\"\nat = 3\n"] {
        let stopped = run(&config(stop), &[]);
        assert!(stopped.status.success(), "{stop}: {}", stderr(&stopped));
        let out = String::from_utf8(stopped.stdout).unwrap();
        assert!(episode_length(&out) <= 3.0, "{stop}: {out}");
    }
    // Removed options: unknown keys of the config, unknown flags of the command.
    for removed in ["[env.ego]\nprior_scenes = \"Proc0000\"\n", "[env.ego]\nsight_scenes = \"Proc0000\"\n"] {
        let refused = run(&config(removed), &[]);
        assert!(!refused.status.success() && stderr(&refused).contains("unknown field"), "{removed}: {}", stderr(&refused));
    }
    for flag in [&["--frontier-near", "2"][..], &["--rollout", "4,5,0.8"], &["--explorer-stop", "0.01"], &["--max-steps", "15"]] {
        let refused = run(&plain, flag);
        assert!(!refused.status.success() && stderr(&refused).contains("unexpected argument"), "{flag:?}: {}", stderr(&refused));
    }
    let told = run(&plain, &["--frontier-labels"]);
    assert!(told.status.success(), "{}", stderr(&told));
    assert!(node_recall(&String::from_utf8(told.stdout).unwrap()) > 0.0);
}
