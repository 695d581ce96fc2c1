//! Imitation pretraining on a tiny setup (two real kitchens, the `small` network): behaviour
//! cloning fits the expert's actions clearly above chance, the RL trainer starts from the
//! pretrained encoder weights with core and heads at their initialisation, and a run does
//! the pretraining once (recorded in its checkpoints, not repeated on --resume).

use clap::Parser;
use essg_learner::config::RunConfig;
use essg_learner::imitation::is_encoder_variable;
use essg_learner::{LearnerArgs, Trainer};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use tch::Tensor;

fn kitchens() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/ithor-kitchens/kitchens")
}

fn config_text(dir: &Path, epochs: u32, blocks: u64) -> String {
    format!(
        r#"preset = "small"
[data]
cache = "{cache}"
kitchens = "{kitchens}"
scenes = "1,2,28"
cache_preset = "small"
train_scenes = "1,2"
eval_scenes = "28"
[train]
algorithm = "reinforce"
envs = 4
rollout = 12
blocks = {blocks}
seed = 11
eval_every = 0
eval_episodes = 1
checkpoint_every = 1
threads = 2
[env]
action_space = "sh16"
[net]
rgb_dim = 32
rgb_convs = [[8, 4, 2], [16, 3, 2]]
use_depth = false
depth_convs = [[8, 4, 2], [16, 3, 2]]
depth_dim = 16
action_dim = 16
stagnation_hidden = 16
stagnation_dim = 8
type_dim = 16
graph_hidden = 32
graph_heads = 2
graph_layers = 1
rel_dim = 8
graph_dim = 32
core_hidden = 64
core_layers = 1
head_hidden = 64
collision_hidden = 16
[imitation]
enabled = true
trajectories_per_scene = 8
epochs = {epochs}
lr = 1e-3
batch = 8
"#,
        cache = dir.join("cache.lmdb").display(),
        kitchens = kitchens().display()
    )
}

fn config(dir: &Path, epochs: u32, blocks: u64) -> RunConfig {
    let p = dir.join("run.toml");
    std::fs::write(&p, config_text(dir, epochs, blocks)).unwrap();
    RunConfig::load(&p).unwrap()
}

fn weights(vs: &tch::nn::VarStore) -> HashMap<String, Tensor> {
    vs.variables().into_iter().map(|(k, t)| (k, t.detach().copy())).collect()
}

#[test]
fn behaviour_cloning_learns_and_only_the_encoders_are_kept() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), 20, 1);
    let t0 = std::time::Instant::now();
    let mut t = Trainer::new(cfg, tch::Device::Cpu, Some(dir.path())).unwrap();
    let init = weights(&t.vs);
    let (report, bc) = t.pretrain(Some(dir.path())).unwrap();
    let g = &report.generation;
    let chance = 1.0 / g.class_counts.iter().filter(|&&c| c > 0).count() as f64;
    eprintln!(
        "imitation: {} trajectories, {} samples, coverage {:.3}; accuracy {:.3} -> {:.3} (majority {:.3}), balanced {:.3} -> {:.3} (chance {:.3}); {:.1} s",
        g.trajectories, g.samples, g.mean_coverage, report.initial.accuracy, report.r#final.accuracy, report.majority_share,
        report.initial.balanced_accuracy, report.r#final.balanced_accuracy, chance, t0.elapsed().as_secs_f64()
    );
    assert_eq!(g.trajectories, 16, "every start accepted or replaced");
    assert!(g.mean_coverage > 0.8, "expert coverage {:.3}", g.mean_coverage);
    // Clearly above chance, and above the constant majority-action guess.
    let f = &report.r#final;
    assert!(f.balanced_accuracy > 2.5 * chance && f.balanced_accuracy > report.initial.balanced_accuracy + 0.2, "{report:?}");
    assert!(f.accuracy > report.majority_share + 0.1, "{report:?}");
    assert!(f.loss < report.initial.loss, "{report:?}");
    // The trainer's network: encoders from behaviour cloning, everything else untouched.
    let bcw = weights(&bc);
    let mut changed = 0;
    for (name, w) in weights(&t.vs) {
        if is_encoder_variable(&name) {
            assert!(w.equal(&bcw[&name]), "{name} is not the pretrained tensor");
            changed += !w.equal(&init[&name]) as usize;
        } else {
            assert!(w.equal(&init[&name]), "{name} was not reset to its initialisation");
            assert!(!name.starts_with("core") || !bcw[&name].equal(&init[&name]), "behaviour cloning trained {name} too");
        }
    }
    assert!(changed > 10, "only {changed} encoder tensors changed");
    assert_eq!(report.encoder_tensors_kept + report.other_tensors_reset, init.len());
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("imitation.json")).unwrap()).unwrap();
    assert!(json["final"]["accuracy"].as_f64().unwrap() > 0.0 && json["epochs"].as_array().unwrap().len() == 20);
    // RL continues from there.
    t.train_block().unwrap();
}

#[test]
fn a_run_pretrains_once_and_resume_does_not_repeat_it() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let _ = config(dir.path(), 2, 1);
    let cfgp = dir.path().join("run.toml");
    let args = |extra: &[&str]| {
        let mut v = vec!["essg-learner", "--run-dir", run.to_str().unwrap(), "--config", cfgp.to_str().unwrap()];
        v.extend_from_slice(extra);
        LearnerArgs::parse_from(v)
    };
    essg_learner::run(args(&[])).unwrap();
    assert!(run.join("imitation.json").exists());
    let state: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("checkpoints/ckpt-000000/state.json")).unwrap()).unwrap();
    assert_eq!(state["imitation"]["done"], true, "{state}");
    std::fs::remove_file(run.join("imitation.json")).unwrap();
    essg_learner::run(args(&["--resume", "--blocks", "2"])).unwrap();
    assert!(!run.join("imitation.json").exists(), "the resumed run pretrained again");
    assert!(run.join("checkpoints/ckpt-000001").exists());
}
