//! essg-learner end to end: a short run writes its metrics, checkpoints and evaluation;
//! a resumed run continues exactly where the checkpoint left it; a bad run folder or
//! config is refused with a clear error.

use std::path::{Path, PathBuf};
use std::process::Command;

fn kitchens() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/ithor-kitchens/kitchens")
}

fn config(dir: &Path, blocks: u64) -> PathBuf {
    let text = format!(
        r#"preset = "small"
[data]
cache = "{cache}"
kitchens = "{kitchens}"
scenes = "1,2,28"
cache_preset = "small"
train_scenes = "1,2"
eval_scenes = "28"
[train]
envs = 4
rollout = 12
blocks = {blocks}
seed = 5
eval_every = 2
eval_episodes = 2
checkpoint_every = 2
threads = 1
[env]
action_space = "mh"
[curriculum]
enabled = true
"#,
        cache = dir.join("cache.lmdb").display(),
        kitchens = kitchens().display()
    );
    let p = dir.join("run.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn learner(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_essg-learner")).args(args).output().unwrap()
}

/// `DIR/run` trained for `blocks` blocks of [`config`] (checkpoints every 2 blocks).
fn trained_run(dir: &Path, blocks: u64) -> PathBuf {
    let cfg = config(dir, blocks);
    let run = dir.join("run");
    let out = learner(&["--config", cfg.to_str().unwrap(), "--run-dir", run.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    run
}

/// The metric rows without the wall-clock columns.
fn rows(run: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let skip: Vec<usize> = header.iter().enumerate().filter(|(_, h)| h.starts_with("Block/")).map(|(i, _)| i).collect();
    lines.map(|l| l.split(',').enumerate().filter(|(i, _)| !skip.contains(i)).map(|(_, v)| v.to_string()).collect()).collect()
}

#[test]
fn resumed_runs_continue_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), 4);
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let out = learner(&["--config", cfg.to_str().unwrap(), "--run-dir", a.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("held-out evaluation after 4 blocks") && stdout.contains("node recall"), "{stdout}");
    // Half the run, then a resume to the same budget.
    let out = learner(&["--config", cfg.to_str().unwrap(), "--run-dir", b.to_str().unwrap(), "--blocks", "2"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = learner(&["--run-dir", b.to_str().unwrap(), "--resume", "--blocks", "4"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (ra, rb) = (rows(&a), rows(&b));
    assert_eq!(ra.len(), 4);
    assert_eq!(ra, rb, "a resumed run must reproduce the uninterrupted one");
    let wa = std::fs::read(a.join("checkpoints/ckpt-000003/weights.safetensors")).unwrap();
    let wb = std::fs::read(b.join("checkpoints/ckpt-000003/weights.safetensors")).unwrap();
    assert!(wa == wb, "final weights differ");
    // TensorBoard events and the evaluation log are there.
    assert!(std::fs::read_dir(&a).unwrap().any(|e| e.unwrap().file_name().to_string_lossy().starts_with("events.out.tfevents")));
    assert!(std::fs::read_to_string(a.join("eval.jsonl")).unwrap().lines().count() >= 3);
    // Evaluating the checkpoint separately.
    let out = learner(&["--run-dir", a.to_str().unwrap(), "--eval-only", "--episodes", "2"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("node_recall"));
    // On training scenes, with the walks' curves and the explorer's signals: one line per
    // episode; a held-out scene is refused there.
    let curves = dir.path().join("curves.jsonl");
    let out = learner(&[
        "--run-dir",
        a.to_str().unwrap(),
        "--eval-only",
        "--episodes",
        "2",
        "--scenes",
        "1,2",
        "--curves",
        curves.to_str().unwrap(),
        "--stop-signals",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("on training scenes 1,2"));
    let lines: Vec<serde_json::Value> =
        std::fs::read_to_string(&curves).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 4);
    assert_eq!(lines.iter().filter(|e| e["scene"] == "FloorPlan2").count(), 2);
    for e in &lines {
        let n = e["length"].as_u64().unwrap() as usize;
        assert_eq!((e["recall"].as_array().unwrap().len(), e["signals"].as_array().unwrap().len()), (n + 1, n));
    }
    let out = learner(&["--run-dir", a.to_str().unwrap(), "--eval-only", "--episodes", "1", "--scenes", "1,28"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--scenes: FloorPlan28 is not a training scene"), "{err}");
    // Starting a new run over an existing one is refused.
    let out = learner(&["--config", cfg.to_str().unwrap(), "--run-dir", a.to_str().unwrap()]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--resume"));
}

#[test]
fn bad_inputs_are_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let out = learner(&["--run-dir", dir.path().join("none").to_str().unwrap(), "--resume"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--config"), "{err}");
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[ppo]\nclip = -1.0\n").unwrap();
    let out = learner(&["--config", bad.to_str().unwrap(), "--run-dir", dir.path().join("r").to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("ppo.clip") && !err.contains("panicked"), "{err}");
}

#[test]
fn a_second_learner_on_a_live_run_folder_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), 10_000);
    let run = dir.path().join("live");
    let mut first = Command::new(env!("CARGO_BIN_EXE_essg-learner"))
        .args(["--config", cfg.to_str().unwrap(), "--run-dir", run.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Wait for its first checkpoint: the lock is taken long before.
    let t0 = std::time::Instant::now();
    while !run.join("checkpoints/LATEST").exists() {
        assert!(t0.elapsed().as_secs() < 300, "the first learner wrote no checkpoint in 300 s");
        assert!(first.try_wait().unwrap().is_none(), "the first learner ended early");
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    let out = learner(&["--config", cfg.to_str().unwrap(), "--run-dir", run.to_str().unwrap(), "--resume"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("in use by another essg-learner") && err.contains(&format!("pid {}", first.id())),
        "{err}"
    );
    // A killed holder leaves no lock behind: the run resumes from its checkpoint.
    first.kill().unwrap();
    first.wait().unwrap();
    let out = learner(&["--run-dir", run.to_str().unwrap(), "--resume", "--blocks", "3"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

/// Regression: 4 KiB flipped inside the newest checkpoint's weights used to be resumed
/// without a word, and rotation then deleted the last good checkpoint. Now the damaged one
/// is named, the newest intact one is resumed, and `--resume-from` picks one explicitly.
#[test]
fn a_damaged_checkpoint_falls_back_to_the_newest_intact_one() {
    let dir = tempfile::tempdir().unwrap();
    let run = trained_run(dir.path(), 4);
    let ck = run.join("checkpoints");
    let newest = std::fs::read_to_string(ck.join("LATEST")).unwrap().trim().to_string();
    let mut all: Vec<String> =
        std::fs::read_dir(&ck).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).filter(|n| n.starts_with("ckpt-")).collect();
    all.sort();
    assert_eq!(all.len(), 2, "{all:?}");
    let older = all[0].clone();
    assert!(ck.join(&newest).join("MANIFEST.json").exists());
    // Flip 4 KiB in the middle of the newest weights.
    let w = ck.join(&newest).join("weights.safetensors");
    let mut bytes = std::fs::read(&w).unwrap();
    let mid = bytes.len() / 2;
    for b in &mut bytes[mid..mid + 4096] {
        *b ^= 0xa5;
    }
    std::fs::write(&w, &bytes).unwrap();
    // An explicit choice of the damaged one is refused with the file and the fault.
    let out = learner(&["--run-dir", run.to_str().unwrap(), "--eval-only", "--episodes", "1", "--resume-from", &newest]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("weights.safetensors") && err.contains("corrupted"), "{err}");
    // An unknown one names those the run has.
    let out = learner(&["--run-dir", run.to_str().unwrap(), "--eval-only", "--episodes", "1", "--resume-from", "ckpt-000099"]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains(&older));
    // A plain resume warns, naming both, and continues from the intact one.
    let out = learner(&["--run-dir", run.to_str().unwrap(), "--resume", "--blocks", "5"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains(&format!("checkpoint {newest} is damaged")) && err.contains(&format!("resuming from {older}")), "{err}");
    let block: u64 = older.trim_start_matches("ckpt-").parse().unwrap();
    assert!(err.contains(&format!("at block {}", block + 1)), "{err}");
    // Whatever rotation kept, the newest checkpoint verifies.
    let newest = std::fs::read_to_string(ck.join("LATEST")).unwrap().trim().to_string();
    essg_net::stored::verify(&ck.join(&newest)).unwrap();
}

/// `essg-learner sweep` on two tiny scenarios x two seeds: every run gets its final
/// held-out evaluation and the results table; a second sweep skips what is done; a run
/// whose `final.json` is gone (killed before its final evaluation) is resumed, not retrained.
#[test]
fn sweep_skips_finished_runs_and_resumes_unfinished_ones() {
    let dir = tempfile::tempdir().unwrap();
    let a = config(dir.path(), 1);
    let b = dir.path().join("sh16.toml");
    std::fs::write(
        &b,
        std::fs::read_to_string(&a)
            .unwrap()
            .replace("action_space = \"mh\"", "action_space = \"sh16\"")
            .replace("enabled = true", "enabled = false"),
    )
    .unwrap();
    let out = dir.path().join("sweep");
    let scenarios = format!("{},{}", a.display(), b.display());
    let sweep = |parallel: &str| {
        learner(&[
            "sweep",
            "--scenarios",
            &scenarios,
            "--seeds",
            "2",
            "--seed",
            "3",
            "--budget",
            "blocks:2",
            "--episodes",
            "1",
            "--parallel",
            parallel,
            "--out",
            out.to_str().unwrap(),
        ])
    };
    // Two runs side by side.
    let first = sweep("2");
    let text = String::from_utf8_lossy(&first.stdout).to_string();
    assert!(first.status.success(), "{text}\n{}", String::from_utf8_lossy(&first.stderr));
    let runs = ["run-seed3", "run-seed4", "sh16-seed3", "sh16-seed4"];
    // Each finished run has its record: the final row, its curves and its config.
    for r in runs {
        for f in ["final.json", "eval.jsonl", "metrics.csv", "config.toml"] {
            assert!(out.join("records").join(r).join(f).is_file(), "{r}: no {f} in its record");
        }
    }
    assert_eq!(std::fs::read_to_string(out.join(".gitignore")).unwrap(), "runs/\n", "the run folders are not committed");
    let mtime = |r: &str| std::fs::metadata(out.join("records").join(r).join("final.json")).unwrap().modified().unwrap();
    let before: Vec<_> = runs.iter().map(|r| mtime(r)).collect();
    let results: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    let table = results["scenarios"].as_array().unwrap();
    assert_eq!(table.len(), 2);
    assert!(table.iter().all(|s| s["seeds"] == 2 && s["node_recall"]["mean"].as_f64().is_some_and(|v| (0.0..=1.0).contains(&v))));
    assert_eq!(results["runs"].as_array().unwrap().iter().map(|r| r["blocks"].as_u64().unwrap()).collect::<Vec<_>>(), vec![2; 4]);
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(md.contains("| run | 2 |") && md.contains("| sh16 | 2 |"), "{md}");
    // Again: everything is done.
    let second = sweep("1");
    let text = String::from_utf8_lossy(&second.stdout).to_string();
    assert!(second.status.success() && text.matches("skipped").count() == 4, "{text}");
    assert_eq!(runs.iter().map(|r| mtime(r)).collect::<Vec<_>>(), before);
    // A run without its record is resumed from its checkpoint and evaluated again.
    std::fs::remove_dir_all(out.join("records/sh16-seed4")).unwrap();
    let third = sweep("1");
    let text = String::from_utf8_lossy(&third.stdout).to_string();
    assert!(third.status.success() && text.contains("sh16-seed4: resuming") && text.matches("skipped").count() == 3, "{text}");
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("records/sh16-seed4/final.json")).unwrap()).unwrap();
    assert_eq!(r["blocks"], 2, "resumed, not trained again");
    // A fresh machine with only what was committed (no run folders): nothing to redo, the
    // table is made again from the records.
    std::fs::remove_dir_all(out.join("runs")).unwrap();
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    std::fs::remove_file(out.join("results.md")).unwrap();
    let fourth = sweep("2");
    let text = String::from_utf8_lossy(&fourth.stdout).to_string();
    assert!(fourth.status.success() && text.matches("skipped").count() == 4, "{text}");
    assert_eq!(std::fs::read_to_string(out.join("results.md")).unwrap(), md, "the same table from the records");
    // A nonsense budget is refused before anything runs.
    let bad = learner(&["sweep", "--scenarios", &scenarios, "--budget", "weeks:2", "--out", dir.path().join("bad").to_str().unwrap()]);
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("--budget"));
}

/// A sweep with `--park-every` parks its unfinished run in OUT/parked while it trains; a
/// SIGTERM ends the sweep with the run parked; on a "fresh machine" (the run folders gone,
/// only OUT kept) the same command resumes the run from the parked copy, and the run's
/// metrics are those of a sweep that was never interrupted; its record replaces the copy.
#[test]
fn a_parked_sweep_run_resumes_on_another_machine_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let base = std::fs::read_to_string(config(dir.path(), 1)).unwrap();
    let cfg = dir.path().join("run.toml");
    std::fs::write(&cfg, base.replace("eval_every = 2", "eval_every = 20")).unwrap();
    let sweep = |out: &Path| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_essg-learner"));
        c.args(["sweep", "--scenarios", cfg.to_str().unwrap(), "--seeds", "1", "--seed", "3", "--budget", "blocks:30"]);
        c.args(["--episodes", "1", "--park-every", "0", "--out", out.to_str().unwrap()]);
        c
    };
    let (whole, cut) = (dir.path().join("whole"), dir.path().join("cut"));
    let out = sweep(&whole).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(!whole.join("parked/run-seed3").exists(), "a finished run's record replaces its parked copy");

    let c = sweep(&cut).stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).spawn().unwrap();
    let parked = cut.join("parked/run-seed3");
    let t0 = std::time::Instant::now();
    while !parked.join("checkpoints/LATEST").exists() {
        assert!(t0.elapsed() < std::time::Duration::from_secs(120), "nothing parked while the run trains");
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    // SAFETY: kill(2) on our own child.
    unsafe { kill(c.id() as i32, 15) };
    let o = c.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && text.contains("stopped by a signal") && text.contains("run-seed3 parked in"), "{text}");
    assert!(!cut.join("records/run-seed3").exists(), "the run was cut off before its end: {text}");
    let ckpt = std::fs::read_to_string(parked.join("checkpoints/LATEST")).unwrap();
    essg_net::stored::verify(&parked.join("checkpoints").join(ckpt.trim())).unwrap();
    let mut files: Vec<String> = std::fs::read_dir(&parked).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    files.sort();
    assert_eq!(files, ["checkpoints", "config.toml", "eval.jsonl", "metrics.csv", "sweep-wall-seconds"], "no events, no lock");
    assert_eq!(std::fs::read_dir(parked.join("checkpoints")).unwrap().count(), 2, "one checkpoint and LATEST");

    // Another machine: only OUT (configs, parked) was committed.
    std::fs::remove_dir_all(cut.join("runs")).unwrap();
    let o = sweep(&cut).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{text}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(text.contains(&format!("run-seed3: resuming from {} ({})", parked.display(), ckpt.trim())), "{text}");
    assert!(!parked.exists(), "the record replaces the parked copy");
    let rec = |out: &Path| out.join("records/run-seed3");
    assert_eq!(rows(&rec(&cut)), rows(&rec(&whole)), "the parked run goes on as if never interrupted");
    assert_eq!(rows(&rec(&cut)).len(), 30);
    let fin: serde_json::Value = serde_json::from_slice(&std::fs::read(rec(&cut).join("final.json")).unwrap()).unwrap();
    let whole_fin: serde_json::Value = serde_json::from_slice(&std::fs::read(rec(&whole).join("final.json")).unwrap()).unwrap();
    assert_eq!(fin["row"], whole_fin["row"], "the same final held-out row");
    assert!(fin["wall_seconds"].as_f64().unwrap() > 0.0);

    // A damaged parked copy is refused with its path, not trained over.
    std::fs::remove_dir_all(rec(&cut)).unwrap();
    std::fs::remove_dir_all(cut.join("runs")).unwrap();
    std::fs::create_dir_all(parked.join("checkpoints")).unwrap();
    std::fs::write(parked.join("checkpoints/LATEST"), "ckpt-000099").unwrap();
    let o = sweep(&cut).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("not a parked run") && err.contains(&parked.display().to_string()), "{err}");
}

/// SIGTERM while the learner builds its cache stops the build and leaves no partial files.
#[test]
fn sigterm_during_the_cache_build_leaves_no_partial_cache() {
    use std::io::BufRead;
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("big.lmdb");
    let cfg = dir.path().join("big.toml");
    std::fs::write(
        &cfg,
        format!(
            "preset = \"small\"\n[data]\ncache = \"{}\"\nkitchens = \"\"\nprocgen = 400\ntrain_scenes = \"Proc0000\"\neval_scenes = \"Proc0001\"\n[train]\nenvs = 2\nrollout = 4\nblocks = 1\n[env]\naction_space = \"mh\"\n",
            cache.display()
        ),
    )
    .unwrap();
    let mut c = Command::new(env!("CARGO_BIN_EXE_essg-learner"))
        .args(["--config", cfg.to_str().unwrap(), "--run-dir", dir.path().join("run").to_str().unwrap()])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = std::io::BufReader::new(c.stderr.take().unwrap());
    let mut text = String::new();
    let mut line = String::new();
    while !line.contains("scene 3 (") {
        line.clear();
        assert!(err.read_line(&mut line).unwrap() > 0, "the learner ended before building:\n{text}");
        text += &line;
    }
    assert!(cache.with_extension("partial").exists(), "the build writes its partial file first");
    // SAFETY: kill(2) on our own child.
    unsafe { kill(c.id() as i32, 15) };
    let t0 = std::time::Instant::now();
    let st = c.wait().unwrap();
    std::io::Read::read_to_string(&mut err, &mut text).unwrap();
    assert!(t0.elapsed() < std::time::Duration::from_secs(30), "the build went on after SIGTERM");
    assert!(!st.success() && text.contains("stopped by a signal"), "{st}: {text}");
    assert!(
        !cache.with_extension("partial").exists() && !cache.exists(),
        "files left behind: {:?}",
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect::<Vec<_>>()
    );
}

extern "C" {
    fn kill(pid: i32, sig: i32) -> i32;
}

/// `essg-learner tune` on a tiny config: a study killed (SIGKILL) while a trial trains
/// continues with the same command, and its trial history (parameters, states, objective
/// per block, held-out scores) is the one of a study that ran through; the trials table,
/// the best config and a refusal to continue under another seed.
#[test]
fn a_killed_tune_study_resumes_with_the_same_trial_history() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), 1);
    let space = dir.path().join("space.toml");
    std::fs::write(
        &space,
        "blocks = 6\nwarmup = 4\npruner = \"median\"\npruner_startup = 1\nsampler_startup = 2\nwindow = 2\n[params]\n\"ppo.lr\" = [1e-4, 5e-4, 1e-3]\n\"ppo.entropy_coef\" = [0.01, 0.05]\n",
    )
    .unwrap();
    let args = |out: &Path| -> Vec<String> {
        [
            "tune",
            "--config",
            cfg.to_str().unwrap(),
            "--space",
            space.to_str().unwrap(),
            "--trials",
            "4",
            "--eval-episodes",
            "1",
            "--out",
            out.to_str().unwrap(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let study = |out: &Path| -> serde_json::Value { serde_json::from_slice(&std::fs::read(out.join("study.json")).unwrap()).unwrap() };
    // What a study that runs through gives.
    let whole = dir.path().join("whole");
    let o = Command::new(env!("CARGO_BIN_EXE_essg-learner")).args(args(&whole)).output().unwrap();
    assert!(o.status.success(), "{}\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    let reference = study(&whole);
    let trials = reference["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 4);
    assert!(trials.iter().all(|t| t["state"] != "running" && t["state"] != "failed"), "{reference:#}");
    assert!(trials
        .iter()
        .any(|t| t["state"] == "complete" && t["value"].as_f64().is_some() && t["heldout_node_recall"].as_f64().is_some()));
    let csv = std::fs::read_to_string(whole.join("trials.csv")).unwrap();
    assert_eq!(csv.lines().count(), 5, "{csv}");
    assert!(csv.lines().next().unwrap().ends_with("ppo.entropy_coef,ppo.lr"), "{csv}");
    let best = std::fs::read_to_string(whole.join("best.toml")).unwrap();
    let best: toml::Value = toml::from_str(&best).unwrap();
    assert!([1e-4, 5e-4, 1e-3].contains(&best["ppo"]["lr"].as_float().unwrap()));
    assert_eq!(best["train"]["blocks"].as_integer(), Some(1), "the best config keeps the base config's budget");
    // The same study, killed while its third trial trains (after its first checkpoint), then
    // continued.
    let cut = dir.path().join("cut");
    let mut c = Command::new(env!("CARGO_BIN_EXE_essg-learner"))
        .args(args(&cut))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    loop {
        let n = std::fs::read(cut.join("study.json"))
            .ok()
            .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
            .map_or(0, |s| s["trials"].as_array().unwrap().len());
        // Killed once the third trial has a checkpoint to resume from.
        if n >= 3 && cut.join("trials/trial-002/checkpoints/LATEST").exists() {
            break;
        }
        assert!(c.try_wait().unwrap().is_none(), "the study ended before it could be killed");
        assert!(t0.elapsed() < std::time::Duration::from_secs(300));
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    c.kill().unwrap();
    c.wait().unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_essg-learner")).args(args(&cut)).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{text}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(text.contains("continuing") && text.contains("tune trial 2: resumed"), "{text}");
    let strip = |s: serde_json::Value| -> Vec<serde_json::Value> {
        s["trials"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| serde_json::json!([t["params"], t["state"], t["value"], t["intermediate"], t["heldout_node_recall"]]))
            .collect()
    };
    assert_eq!(strip(study(&cut)), strip(reference));
    // Another seed on the same folder is refused.
    let mut other = args(&cut);
    other.extend(["--seed".into(), "9".into()]);
    let o = Command::new(env!("CARGO_BIN_EXE_essg-learner")).args(other).output().unwrap();
    assert!(
        !o.status.success() && String::from_utf8_lossy(&o.stderr).contains("another config, space or seed"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// A cache whose images are not the size the config expects is refused, naming both sizes
/// and the way out; `data.image_size` accepts it.
#[test]
fn a_cache_of_another_image_size_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache16.lmdb");
    let mut params = essg_sim::cache::CacheParams::small();
    params.image_size = 16;
    essg_sim::cache::build_cache(&cache, &essg_sim::sources::procedural(&Default::default(), 2, 0), &params, &|_| {}).unwrap();
    let cfg = |extra: &str| {
        let p = dir.path().join("c.toml");
        std::fs::write(&p, format!("preset = \"small\"\n[data]\ncache = \"{}\"\nkitchens = \"\"\nprocgen = 2\n{extra}train_scenes = \"Proc0000\"\neval_scenes = \"Proc0001\"\n[train]\nenvs = 2\nrollout = 4\nblocks = 1\neval_episodes = 1\nthreads = 1\n[env]\naction_space = \"mh\"\n", cache.display())).unwrap();
        p
    };
    let c = cfg("");
    let out = learner(&["--config", c.to_str().unwrap(), "--run-dir", dir.path().join("a").to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && err.contains("cache16.lmdb")
            && err.contains("16 px")
            && err.contains("32 px")
            && err.contains("data.image_size = 16"),
        "{err}"
    );
    let c = cfg("image_size = 16\n");
    let out = learner(&["--config", c.to_str().unwrap(), "--run-dir", dir.path().join("b").to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

/// The blocks of a run's `eval.jsonl`, in file order.
fn eval_blocks(run: &Path) -> Vec<u64> {
    std::fs::read_to_string(run.join("eval.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["block"].as_u64().unwrap())
        .collect()
}

/// Regressions of three faults: a kill during a checkpoint's rewrite left no checkpoint (the
/// old folder was deleted before the new one was renamed into place), a run killed before its
/// first `LATEST` could not restart (`--resume-or-start` looked at `LATEST` alone, and a fresh
/// start refused the folder's header-only metrics), and `eval.jsonl` was not cut back on
/// resume (blocks `[0, 2, 2, 4]`). Each fault's files are laid out as the kill leaves them;
/// `--resume-or-start` must then reproduce the uninterrupted run's metrics row for row.
#[test]
fn runs_killed_around_their_checkpoint_renames_resume_from_the_last_complete_block() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), 4);
    let c = cfg.to_str().unwrap();
    let whole = dir.path().join("whole");
    let out = learner(&["--config", c, "--run-dir", whole.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // Killed between the old checkpoint's removal and the new one's rename (the final
    // checkpoint of block 1 rewrites the periodic one): the new one is complete under its
    // temporary name, and LATEST was never written.
    let a = dir.path().join("a");
    let out = learner(&["--config", c, "--run-dir", a.to_str().unwrap(), "--blocks", "2"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let ck = a.join("checkpoints");
    std::fs::rename(ck.join("ckpt-000001"), ck.join(".ckpt-000001.tmp")).unwrap();
    std::fs::remove_file(ck.join("LATEST")).unwrap();
    let out = learner(&["--config", c, "--run-dir", a.to_str().unwrap(), "--resume-or-start", "--blocks", "4"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("recovered ckpt-000001") && err.contains("resuming") && err.contains("at block 2"), "{err}");
    assert_eq!(rows(&a), rows(&whole), "resumed from the recovered checkpoint, as if never killed");
    assert_eq!(eval_blocks(&a), eval_blocks(&whole), "eval.jsonl cut back to the checkpoint, then continued");
    // Killed during block 0, before any checkpoint: a header-only metrics.csv and a partial
    // checkpoint folder without its manifest. --resume-or-start starts the run over.
    let b = dir.path().join("b");
    std::fs::create_dir_all(b.join("checkpoints/.ckpt-000000.tmp")).unwrap();
    std::fs::copy(a.join("config.toml"), b.join("config.toml")).unwrap();
    let header = std::fs::read_to_string(a.join("metrics.csv")).unwrap().lines().next().unwrap().to_string();
    std::fs::write(b.join("metrics.csv"), format!("{header}\n")).unwrap();
    let out = learner(&["--config", c, "--run-dir", b.to_str().unwrap(), "--resume-or-start"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && err.contains("starting the run over"), "{err}");
    assert_eq!(rows(&b), rows(&whole));
    // A resume from an earlier checkpoint cuts eval.jsonl back too (no block twice).
    let out = learner(&["--run-dir", b.to_str().unwrap(), "--resume", "--resume-from", "ckpt-000001", "--blocks", "4"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let blocks = eval_blocks(&b);
    assert!(blocks.windows(2).all(|w| w[0] < w[1]), "{blocks:?}");
    assert_eq!(blocks, eval_blocks(&whole));
}

/// The corruption sweep of checkpoints (issue 38): each file type of the newest checkpoint
/// (the weights, the optimiser and actor tensors, the actor's state, the trainer's state, the
/// policy card, the manifest) and `LATEST` is damaged 200 times (seeded: flipped bytes, a
/// zeroed run or a truncation at a uniformly drawn offset), and the checkpoint is loaded as
/// a resume loads it. Every load falls back to the older checkpoint, which verifies, with a
/// warning naming the damage, or (a damage that changes no checked byte) loads the newest,
/// which verifies; with both checkpoints damaged the load is refused with the reason.
#[test]
fn every_damage_of_a_checkpoint_falls_back_to_a_verified_one_or_is_refused() {
    use rand::{Rng, SeedableRng};
    use std::collections::BTreeMap;
    let dir = tempfile::tempdir().unwrap();
    let run = trained_run(dir.path(), 4);
    let ck = run.join("checkpoints");
    let (newest, older) = (ck.join("ckpt-000003"), ck.join("ckpt-000001"));
    essg_net::stored::verify(&newest).unwrap();
    essg_net::stored::verify(&older).unwrap();
    let mut files: Vec<PathBuf> = std::fs::read_dir(&newest).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    files.push(ck.join("LATEST"));
    assert!(files.len() >= 7, "{files:?}");
    let mut rng = rand_pcg::Pcg64::seed_from_u64(3838);
    let mut outcomes: BTreeMap<&str, usize> = BTreeMap::new();
    let damage = |good: &[u8], rng: &mut rand_pcg::Pcg64, i: usize| -> Vec<u8> {
        let mut bad = good.to_vec();
        let at = rng.gen_range(0..good.len());
        let n = rng.gen_range(1..=4096usize).min(good.len() - at);
        match i % 3 {
            0 => bad[at..at + n].iter_mut().for_each(|b| *b ^= rng.gen_range(1..=255u8)),
            1 => bad[at..at + n].iter_mut().for_each(|b| *b = 0),
            _ => bad.truncate(at),
        }
        bad
    };
    let mut cases = 0;
    for f in &files {
        let good = std::fs::read(f).unwrap();
        let name = f.file_name().unwrap().to_string_lossy().to_string();
        for i in 0..200 {
            std::fs::write(f, damage(&good, &mut rng, i)).unwrap();
            let mut warned = Vec::new();
            let got = essg_learner::checkpoint::load_latest(&run, &mut |w| warned.push(w.to_string()));
            let case = format!("{name} case {i}");
            match got {
                Ok(c) if c.state.block == 1 => {
                    assert!(!warned.is_empty(), "{case}: fell back without a warning");
                    assert!(warned.iter().any(|w| w.contains("ckpt-000001")), "{case}: {warned:?}");
                    *outcomes.entry("fell back to ckpt-000001").or_default() += 1;
                }
                Ok(c) if c.state.block == 3 => {
                    essg_net::stored::verify(&newest).unwrap_or_else(|e| panic!("{case}: loaded a checkpoint that does not verify: {e}"));
                    *outcomes.entry("loaded ckpt-000003, which verifies").or_default() += 1;
                }
                Ok(c) => panic!("{case}: loaded block {}", c.state.block),
                Err(e) => panic!("{case}: an intact checkpoint is there, yet the load failed: {e}"),
            }
            cases += 1;
        }
        std::fs::write(f, &good).unwrap();
    }
    // Both damaged: refused, naming the damage.
    let (wn, wo) = (newest.join("weights.safetensors"), older.join("state.json"));
    let (gn, go) = (std::fs::read(&wn).unwrap(), std::fs::read(&wo).unwrap());
    for i in 0..20 {
        std::fs::write(&wn, damage(&gn, &mut rng, i)).unwrap();
        std::fs::write(&wo, damage(&go, &mut rng, i)).unwrap();
        let e = essg_learner::checkpoint::load_latest(&run, &mut |_| {}).err().expect("both damaged: refused");
        let m = e.to_string();
        assert!(m.contains("damaged") && m.contains("no older checkpoint verifies"), "{m}");
        cases += 1;
    }
    std::fs::write(&wn, &gn).unwrap();
    std::fs::write(&wo, &go).unwrap();
    println!("checkpoint corruption sweep: {cases} cases over {} files: {outcomes:?}, 20 refused with both damaged", files.len());
    assert!(outcomes.get("fell back to ckpt-000001").copied().unwrap_or(0) > 1000, "{outcomes:?}");
}
