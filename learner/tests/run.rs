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
    assert!(!out.status.success() && err.contains("in use by another essg-learner") && err.contains(&format!("pid {}", first.id())), "{err}");
    // A killed holder leaves no lock behind: the run resumes from its checkpoint.
    first.kill().unwrap();
    first.wait().unwrap();
    let out = learner(&["--run-dir", run.to_str().unwrap(), "--resume", "--blocks", "3"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}
