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

/// Regression: 4 KiB flipped inside the newest checkpoint's weights used to be resumed
/// without a word, and rotation then deleted the last good checkpoint. Now the damaged one
/// is named, the newest intact one is resumed, and `--resume-from` picks one explicitly.
#[test]
fn a_damaged_checkpoint_falls_back_to_the_newest_intact_one() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), 4);
    let run = dir.path().join("run");
    let out = learner(&["--config", cfg.to_str().unwrap(), "--run-dir", run.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let ck = run.join("checkpoints");
    let newest = std::fs::read_to_string(ck.join("LATEST")).unwrap().trim().to_string();
    let mut all: Vec<String> = std::fs::read_dir(&ck).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).filter(|n| n.starts_with("ckpt-")).collect();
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
    essg_learner::checkpoint::verify(&ck.join(&newest)).unwrap();
}
