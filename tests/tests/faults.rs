//! The fault-injection harness (issue 38): the learner is killed with SIGKILL at each kill
//! point of its write sequences in turn (`essg_sim::durable`: every file write, sync and
//! rename of the checkpoints, `LATEST`, `metrics.csv`, `eval.jsonl`, `config.toml` and the
//! cache build), at the first and at the last time the run passes it, then restarted with
//! `--resume-or-start`. Every kill must end in a run that
//! - continues from the last complete checkpoint or a later one (nothing that was the only
//!   good copy is lost: the restart starts at a block at least the number of checkpoints
//!   renamed into place before the kill);
//! - ends with `metrics.csv` and `eval.jsonl` equal, row for row, to the uninterrupted run's
//!   (contiguous, no block twice, none missing: exact resume makes them equal, not similar);
//! - ends with a `LATEST` that names the final checkpoint, which verifies.
//!
//! The points are not listed here: an uninterrupted run traces the points it passes
//! (`ESSG_KILL_TRACE`), and the harness kills at each. A second round kills the restarts
//! themselves at the points only a resume passes (cutting `metrics.csv` and `eval.jsonl`
//! back to the checkpoint). The number of kills is printed as `faults: kill_points N`.

use essg_tests::bin;
use std::collections::BTreeMap;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

const BLOCKS: u64 = 3;

/// A local run of `BLOCKS` small blocks over three procedural kitchens, evaluated and
/// checkpointed after every block; the cache is built by the first learner that needs it.
fn config(dir: &Path, cache: &Path) -> PathBuf {
    let text = format!(
        r#"preset = "small"
[data]
cache = "{cache}"
kitchens = ""
procgen = 3
cache_preset = "small"
train_scenes = "Proc0000,Proc0001"
eval_scenes = "Proc0002"
[train]
envs = 4
rollout = 12
blocks = {BLOCKS}
seed = 11
eval_every = 1
eval_episodes = 1
checkpoint_every = 1
threads = 1
[env]
action_space = "sh16"
"#,
        cache = cache.display()
    );
    std::fs::create_dir_all(dir).unwrap();
    let p = dir.join("run.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// Runs the learner; `kill` configures a kill point (`ESSG_FAILPOINTS`), `trace` collects
/// the points passed.
fn learner(cfg: &Path, run: &Path, kill: Option<&str>, trace: &Path) -> std::process::Output {
    let mut c = Command::new(bin("essg-learner"));
    c.arg("--config").arg(cfg).arg("--run-dir").arg(run).arg("--resume-or-start").env("ESSG_KILL_TRACE", trace).env("RUST_LOG", "warn");
    match kill {
        Some(k) => c.env("ESSG_FAILPOINTS", k),
        None => c.env_remove("ESSG_FAILPOINTS"),
    };
    c.output().unwrap()
}

fn passes(trace: &Path) -> Vec<String> {
    std::fs::read_to_string(trace).unwrap_or_default().lines().map(str::to_string).collect()
}

/// The metric rows without the wall-clock columns.
fn rows(run: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(run.join("metrics.csv")).unwrap_or_default();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let skip: Vec<usize> = header.iter().enumerate().filter(|(_, h)| h.starts_with("Block/")).map(|(i, _)| i).collect();
    lines.map(|l| l.split(',').enumerate().filter(|(i, _)| !skip.contains(i)).map(|(_, v)| v.to_string()).collect()).collect()
}

/// The rows of `eval.jsonl` without their timing.
fn evals(run: &Path) -> Vec<String> {
    std::fs::read_to_string(run.join("eval.jsonl"))
        .unwrap_or_default()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap_or(serde_json::Value::Null);
            if let Some(r) = v.get_mut("row").and_then(|r| r.as_object_mut()) {
                r.retain(|k, _| !k.contains("seconds"));
            }
            v.to_string()
        })
        .collect()
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let (a, b) = (e.path(), to.join(e.file_name()));
        if e.file_type().unwrap().is_dir() {
            copy_dir(&a, &b);
        } else {
            std::fs::copy(&a, &b).unwrap();
        }
    }
}

/// The block a restart continued from, from its log: 0 when it started over (a run with a
/// partial metrics.csv and no checkpoint) or started anew (killed before its first row).
fn restarted_at(log: &str) -> Option<u64> {
    match log.lines().find(|l| l.starts_with("resuming ")) {
        Some(line) => line.rsplit("at block ").next()?.trim().parse().ok(),
        None => Some(0),
    }
}

struct Whole {
    rows: Vec<Vec<String>>,
    evals: Vec<String>,
}

/// One kill and its restart; `None` when everything held, else what did not.
struct Case {
    label: String,
    /// A run folder to start from (a copy), or none for a fresh run.
    from: Option<PathBuf>,
    point: String,
    /// Kill at this pass of the point (1: the first).
    hit: usize,
    /// A fresh cache path (the cache build's points).
    fresh_cache: bool,
}

fn check(case: &Case, work: &Path, shared_cache: &Path, whole: &Whole) -> Result<(), String> {
    let dir = work.join(&case.label);
    let run = dir.join("run");
    let cache = if case.fresh_cache { dir.join("cache.lmdb") } else { shared_cache.to_path_buf() };
    let cfg = config(&dir, &cache);
    if let Some(from) = &case.from {
        copy_dir(from, &run);
    }
    let spec = if case.hit == 1 { format!("{}=return", case.point) } else { format!("{}={}*off->return", case.point, case.hit - 1) };
    let trace = dir.join("kill.trace");
    let out = learner(&cfg, &run, Some(&spec), &trace);
    let log = String::from_utf8_lossy(&out.stderr).to_string();
    if out.status.signal() != Some(libc::SIGKILL) {
        return Err(format!("{spec}: the learner was not killed there ({}):\n{log}", out.status));
    }
    // Checkpoints in place before the kill: the n-th rename is block min(n, BLOCKS) - 1 (the
    // final checkpoint rewrites the last periodic one), so n of them hold min(n, BLOCKS) blocks.
    let before = case.from.as_ref().map(|f| passes(&f.join("../kill.trace"))).unwrap_or_default();
    let renamed = before.iter().chain(&passes(&trace)).filter(|p| *p == "checkpoint/renamed").count() as u64;
    let done = renamed.min(BLOCKS);
    let out = learner(&cfg, &run, None, &dir.join("resume.trace"));
    let log = String::from_utf8_lossy(&out.stderr).to_string();
    if !out.status.success() {
        return Err(format!("{spec}: the restart failed ({}):\n{log}", out.status));
    }
    let at = restarted_at(&log).ok_or_else(|| format!("{spec}: the restart's resume line names no block:\n{log}"))?;
    if at < done {
        return Err(format!("{spec}: {done} checkpoints were complete before the kill, the restart continued from block {at}:\n{log}"));
    }
    if rows(&run) != whole.rows {
        return Err(format!("{spec}: metrics.csv differs from the uninterrupted run's:\n{:?}\nvs\n{:?}", rows(&run), whole.rows));
    }
    if evals(&run) != whole.evals {
        return Err(format!("{spec}: eval.jsonl differs from the uninterrupted run's:\n{:?}\nvs\n{:?}", evals(&run), whole.evals));
    }
    let ck = run.join("checkpoints");
    let latest = std::fs::read_to_string(ck.join("LATEST")).map_err(|e| format!("{spec}: LATEST: {e}"))?;
    if latest.trim() != format!("ckpt-{:06}", BLOCKS - 1) {
        return Err(format!("{spec}: LATEST names {latest:?}"));
    }
    essg_net::stored::verify(&ck.join(latest.trim())).map_err(|e| format!("{spec}: the final checkpoint does not verify: {e}"))?;
    Ok(())
}

/// Runs the cases on both cores; the failures, by label.
fn run_all(cases: Vec<Case>, work: &Path, cache: &Path, whole: &Whole) -> Vec<String> {
    let queue = Mutex::new(cases.into_iter());
    let failures = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..2 {
            s.spawn(|| loop {
                let Some(c) = queue.lock().unwrap().next() else { break };
                if let Err(e) = check(&c, work, cache, whole) {
                    failures.lock().unwrap().push(format!("[{}] {e}", c.label));
                }
            });
        }
    });
    failures.into_inner().unwrap()
}

#[test]
fn a_learner_killed_at_any_kill_point_resumes_to_the_uninterrupted_run() {
    let work = tempfile::tempdir().unwrap();
    let cache = work.path().join("cache.lmdb");
    // The uninterrupted run, which also builds the cache and traces every point.
    let wdir = work.path().join("whole");
    let cfg = config(&wdir, &cache);
    let wrun = wdir.join("run");
    let trace = wdir.join("kill.trace");
    let out = learner(&cfg, &wrun, None, &trace);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let whole = Whole { rows: rows(&wrun), evals: evals(&wrun) };
    assert_eq!(whole.rows.len() as u64, BLOCKS, "metrics rows of the uninterrupted run");
    // One per block and the final one.
    assert_eq!(whole.evals.len() as u64, BLOCKS + 1, "evaluations of the uninterrupted run");
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for p in passes(&trace) {
        *counts.entry(p).or_default() += 1;
    }
    for must in [
        "checkpoint/manifest_written",
        "checkpoint/renamed",
        "checkpoint/latest_renamed",
        "checkpoint/exchanged",
        "metrics/row_written",
        "eval/row_written",
        "run/config_renamed",
        "cache/poses_written",
        "cache/renamed",
    ] {
        assert!(counts.contains_key(must), "the run never passed {must}: {counts:?}");
    }
    let mut cases = Vec::new();
    for (point, &n) in &counts {
        let mut hits = vec![1, n];
        hits.dedup();
        for hit in hits {
            cases.push(Case {
                label: format!("{}-{hit}", point.replace('/', "-")),
                from: None,
                point: point.clone(),
                hit,
                fresh_cache: point.starts_with("cache/"),
            });
        }
    }
    let first_round = cases.len();
    let mut failures = run_all(cases, work.path(), &cache, &whole);

    // Round two: a run killed after its last block's metrics row, before that block's
    // checkpoint, resumes from the one before and cuts metrics.csv and eval.jsonl back: the
    // restart is killed at each point it passes, and restarted again.
    let base = work.path().join("base");
    let cfg = config(&base, &cache);
    let brun = base.join("run");
    let spec = format!("metrics/row_written={}*off->return", BLOCKS - 1);
    let out = learner(&cfg, &brun, Some(&spec), &base.join("kill.trace"));
    assert_eq!(out.status.signal(), Some(libc::SIGKILL), "{spec}: {}", String::from_utf8_lossy(&out.stderr));
    let probe = work.path().join("probe");
    copy_dir(&brun, &probe.join("run"));
    let pcfg = config(&probe, &cache);
    let out = learner(&pcfg, &probe.join("run"), None, &probe.join("resume.trace"));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let resume_points: Vec<String> = {
        let mut v = passes(&probe.join("resume.trace"));
        v.dedup();
        let mut seen = std::collections::BTreeSet::new();
        v.retain(|p| seen.insert(p.clone()));
        v
    };
    for must in ["metrics/cut_renamed", "eval/cut_renamed"] {
        assert!(resume_points.iter().any(|p| p == must), "the restart never passed {must}: {resume_points:?}");
    }
    let cases: Vec<Case> = resume_points
        .iter()
        .map(|p| Case {
            label: format!("resume-{}", p.replace('/', "-")),
            from: Some(brun.clone()),
            point: p.clone(),
            hit: 1,
            fresh_cache: false,
        })
        .collect();
    let second_round = cases.len();
    failures.extend(run_all(cases, work.path(), &cache, &whole));
    println!("faults: kill_points {} ({} distinct points)", first_round + second_round, counts.len());
    assert!(
        failures.is_empty(),
        "{} of {} kills did not resume cleanly:\n{}",
        failures.len(),
        first_round + second_round,
        failures.join("\n\n")
    );
}
