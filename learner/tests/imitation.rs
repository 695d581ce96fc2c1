//! Imitation pretraining on a tiny setup (two real kitchens, the `small` network): behaviour
//! cloning fits the expert's actions clearly above chance, the RL trainer starts from the
//! pretrained encoder weights with core and heads at their initialisation, and a run does
//! the pretraining once (recorded in its checkpoints, not repeated on --resume). The stored
//! dataset (`il-dataset.bin`) round-trips to the same demonstrations, and the loader refuses
//! truncated, corrupted, foreign and mismatched files with the reason.

use clap::Parser;
use essg_learner::config::RunConfig;
use essg_learner::imitation::{self, is_encoder_variable, Dataset};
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
    assert_eq!(report.tensors_kept + report.other_tensors_reset, init.len());
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("imitation.json")).unwrap()).unwrap();
    assert!(json["final"]["accuracy"].as_f64().unwrap() > 0.0 && json["epochs"].as_array().unwrap().len() == 20);
    // RL continues from there.
    t.train_block().unwrap();
}

/// `imitation.keep = "all"` (beyond the paper): the whole cloned policy goes on to RL, core
/// and SH head included.
#[test]
fn keeping_all_gives_rl_the_whole_cloned_policy() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path(), 3, 1);
    cfg.imitation.keep = "all".into();
    cfg.validate().unwrap();
    let mut t = Trainer::new(cfg, tch::Device::Cpu, Some(dir.path())).unwrap();
    let init = weights(&t.vs);
    let (report, bc) = t.pretrain(Some(dir.path())).unwrap();
    let bcw = weights(&bc);
    let now = weights(&t.vs);
    assert_eq!((report.tensors_kept, report.other_tensors_reset), (init.len(), 0));
    for (name, w) in &now {
        assert!(w.equal(&bcw[name]), "{name} is not the cloned tensor");
    }
    let trained: Vec<&String> = now.keys().filter(|n| !now[*n].equal(&init[*n])).collect();
    assert!(
        trained.iter().any(|n| n.starts_with("core")) && trained.iter().any(|n| n.starts_with("heads.")),
        "the core and the SH head come from cloning: {trained:?}"
    );
    let mut bad = config(dir.path(), 3, 1);
    bad.imitation.keep = "heads".into();
    let e = bad.validate().unwrap_err().to_string();
    assert!(e.contains("imitation.keep") && e.contains("heads"), "{e}");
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
    let state: serde_json::Value = serde_json::from_slice(&std::fs::read(run.join("checkpoints/ckpt-000000/state.json")).unwrap()).unwrap();
    assert_eq!(state["imitation"]["done"], true, "{state}");
    std::fs::remove_file(run.join("imitation.json")).unwrap();
    essg_learner::run(args(&["--resume", "--blocks", "2"])).unwrap();
    assert!(!run.join("imitation.json").exists(), "the resumed run pretrained again");
    assert!(run.join("checkpoints/ckpt-000001").exists());
}

/// A trainer on the tiny setup with `n` expert trajectories per training scene (two scenes).
fn small_trainer(dir: &Path, n: usize) -> essg_learner::Trainer {
    let p = dir.join("run.toml");
    std::fs::write(&p, config_text(dir, 1, 1).replace("trajectories_per_scene = 8", &format!("trajectories_per_scene = {n}"))).unwrap();
    let cfg = RunConfig::load(&p).unwrap();
    assert_eq!(cfg.imitation.trajectories_per_scene, n);
    Trainer::new(cfg, tch::Device::Cpu, None).unwrap()
}

fn assert_same_demos(a: &Dataset, b: &Dataset) {
    assert_eq!(a.demos.len(), b.demos.len());
    for (k, (x, y)) in a.demos.iter().zip(&b.demos).enumerate() {
        assert_eq!(x.scene, y.scene, "demo {k}: scene");
        assert_eq!(x.start, y.start, "demo {k}: start pose");
        assert_eq!(x.actions, y.actions, "demo {k}: actions");
        assert_eq!(x.ending, y.ending, "demo {k}: ending");
        assert_eq!(x.coverage, y.coverage, "demo {k}: coverage");
        assert_eq!(x.obs.len(), y.obs.len(), "demo {k}: observations");
        for (t, (o, p)) in x.obs.iter().zip(&y.obs).enumerate() {
            assert!(o == p, "demo {k} step {t}: replayed observation differs");
        }
        assert!(x == y, "demo {k}");
    }
    // The statistics too, up to the generation time of an independent generation.
    let secs = |d: &Dataset| imitation::GenerationStats { seconds: 0.0, ..d.stats.clone() };
    assert_eq!(secs(a), secs(b));
}

#[test]
fn the_stored_dataset_round_trips_and_is_loaded_instead_of_regenerated() {
    let dir = tempfile::tempdir().unwrap();
    let t = small_trainer(dir.path(), 2);
    let pool = t.train_pool().unwrap();
    let path = dir.path().join("run").join(imitation::DATASET_FILE);
    let mut lines = Vec::new();
    let (generated, loaded) = imitation::obtain_dataset(&t.cfg, &t.cache, &pool, Some(&path), &mut |l| lines.push(l.to_string())).unwrap();
    assert!(!loaded && lines.iter().any(|l| l.contains("generated")) && lines.iter().any(|l| l.contains("wrote the dataset")), "{lines:?}");
    assert_eq!(generated.demos.len(), 4);
    assert!(generated.demos.iter().all(|d| d.actions.last() == Some(&0)), "every trajectory ends with Stop");
    // Written atomically: only the file itself is left in its folder.
    let left: Vec<_> = std::fs::read_dir(path.parent().unwrap()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left, vec![std::ffi::OsString::from(imitation::DATASET_FILE)]);
    // A fresh generation equals the first one, and the loaded file equals both.
    let fresh = imitation::generate(&t.cache, &t.cfg, &pool, imitation::dataset_seed(&t.cfg)).unwrap();
    assert_same_demos(&generated, &fresh);
    let t0 = std::time::Instant::now();
    let back = imitation::load_dataset(&path, &t.cache, &t.cfg, &pool, imitation::dataset_seed(&t.cfg)).unwrap();
    eprintln!(
        "il dataset: {} trajectories, {} samples, {} bytes, loaded and replayed in {:.3} s (generated in {:.3} s)",
        back.stats.trajectories,
        back.stats.samples,
        std::fs::metadata(&path).unwrap().len(),
        t0.elapsed().as_secs_f64(),
        generated.stats.seconds
    );
    assert_same_demos(&generated, &back);
    assert_eq!(generated.stats, back.stats, "the stored statistics, generation time included");
    // The pretraining's path: the existing file is loaded, not regenerated.
    lines.clear();
    let (again, loaded) = imitation::obtain_dataset(&t.cfg, &t.cache, &pool, Some(&path), &mut |l| lines.push(l.to_string())).unwrap();
    assert!(
        loaded
            && lines.iter().any(|l| l.contains("loaded the stored dataset"))
            && !lines.iter().any(|l| l.starts_with("imitation: generated")),
        "{lines:?}"
    );
    assert_same_demos(&generated, &again);
    // Other generation parameters: refused, naming what differs.
    let mut other = t.cfg.clone();
    other.imitation.trajectories_per_scene = 3;
    other.imitation.beam_width = 2;
    let e = imitation::obtain_dataset(&other, &t.cache, &pool, Some(&path), &mut |_| {}).err().expect("refused").to_string();
    assert!(
        e.contains(&path.display().to_string())
            && e.contains("imitation.trajectories_per_scene: file 2, run 3")
            && e.contains("imitation.beam_width: file 4, run 2"),
        "{e}"
    );
    let mut other = t.cfg.clone();
    other.train.seed += 1;
    let e = imitation::load_dataset(&path, &t.cache, &other, &pool, imitation::dataset_seed(&other)).err().expect("refused").to_string();
    assert!(e.contains("seed (from train.seed)"), "{e}");
    let e =
        imitation::load_dataset(&path, &t.cache, &t.cfg, &pool[..1], imitation::dataset_seed(&t.cfg)).err().expect("refused").to_string();
    assert!(e.contains("scenes (data.train_scenes)"), "{e}");
    // `[imitation] dataset` overrides the run folder's file.
    let mut cfg = t.cfg.imitation.clone();
    assert_eq!(imitation::dataset_path(&cfg, Some(dir.path())), Some(dir.path().join("il-dataset.bin")));
    assert_eq!(imitation::dataset_path(&cfg, None), None);
    cfg.dataset = Some(path.clone());
    assert_eq!(imitation::dataset_path(&cfg, Some(dir.path())), Some(path.clone()));
}

#[test]
fn the_loader_refuses_truncated_corrupted_foreign_and_mismatched_files() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = small_trainer(dir.path(), 1);
    let pool = t.train_pool().unwrap();
    let seed = imitation::dataset_seed(&t.cfg);
    let data = imitation::generate(&t.cache, &t.cfg, &pool, seed).unwrap();
    let good = imitation::encode_dataset(&data, &t.cache, &t.cfg, &pool, seed).unwrap();
    let bad = dir.path().join("bad.bin");
    let refuse = |t: &essg_learner::Trainer, bytes: &[u8], reason: &str| {
        std::fs::write(&bad, bytes).unwrap();
        let e = imitation::load_dataset(&bad, &t.cache, &t.cfg, &pool, seed)
            .err()
            .unwrap_or_else(|| panic!("accepted a file that should fail with {reason:?}"))
            .to_string();
        assert!(e.contains(&bad.display().to_string()) && e.contains(reason), "expected {reason:?}: {e}");
        eprintln!("refused: {e}");
    };
    let mid = good.len() / 2;
    refuse(&t, &good[..good.len() - 1], "truncated IL dataset");
    refuse(&t, &good[..mid], "truncated IL dataset");
    refuse(&t, &good[..20], "truncated IL dataset");
    let mut flipped = good.clone();
    flipped[mid] ^= 0x10;
    refuse(&t, &flipped, "checksum of the body does not match");
    let mut flipped = good.clone();
    flipped[30] ^= 0x01; // inside the stored checksum
    refuse(&t, &flipped, "checksum of the body does not match");
    let mut flipped = good.clone();
    flipped[1] ^= 0x01; // the magic
    refuse(&t, &flipped, "not an essg IL dataset");
    let mut newer = good.clone();
    newer[8] = 99;
    refuse(&t, &newer, "format version 99");
    let mut longer = good.clone();
    longer.push(0);
    refuse(&t, &longer, "corrupted IL dataset");
    refuse(&t, &[], "not an essg IL dataset");
    refuse(&t, &std::fs::read(dir.path().join("run.toml")).unwrap(), "not an essg IL dataset");
    refuse(&t, &std::fs::read(dir.path().join("cache.lmdb")).unwrap(), "not an essg IL dataset");
    // A file made on another env cache.
    let real = t.cache.meta.content_hash.clone();
    t.cache.meta.content_hash = "0".repeat(64);
    refuse(&t, &good, "generated on another env cache");
    t.cache.meta.content_hash = real;
    // A missing file names it too; the intact bytes load.
    let e = imitation::load_dataset(&dir.path().join("absent.bin"), &t.cache, &t.cfg, &pool, seed).err().expect("refused").to_string();
    assert!(e.contains("absent.bin") && e.contains("cannot read"), "{e}");
    std::fs::write(&bad, &good).unwrap();
    let back = imitation::load_dataset(&bad, &t.cache, &t.cfg, &pool, seed).unwrap();
    assert_same_demos(&data, &back);
}
