//! `essg-eval plot trajectories --run`: a real one-block run of the learner library on a
//! tiny procedural cache, then the map of its checkpoint's episodes: one path per episode,
//! the poses the actor visited, labelled with the run and block.

use clap::Parser;
use essg_sim::cache::{build_cache, CacheParams};
use essg_sim::procgen::ProcgenConfig;
use std::path::Path;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_essg-eval"))
}

/// Elements of an SVG by tag whose stroke or fill is neither black nor white.
fn coloured(text: &str, tag: &str) -> usize {
    let doc = roxmltree::Document::parse(text).unwrap_or_else(|e| panic!("not well-formed XML: {e}"));
    assert_eq!(doc.root_element().tag_name().name(), "svg");
    doc.descendants()
        .filter(|n| n.tag_name().name() == tag)
        .filter(|n| {
            let c = n.attribute("stroke").filter(|s| *s != "none").or(n.attribute("fill")).unwrap_or("none").to_ascii_uppercase();
            !matches!(c.as_str(), "#000000" | "#FFFFFF" | "NONE" | "BLACK" | "WHITE")
        })
        .count()
}

/// A run folder with a checkpoint after one block (2 envs x 8 steps, `small` network, MH).
fn tiny_run(dir: &Path) -> std::path::PathBuf {
    let cache = dir.join("tiny.lmdb");
    let mut params = CacheParams::small();
    params.image_size = 16;
    build_cache(&cache, &essg_sim::sources::procedural(&ProcgenConfig::default(), 3, 0), &params, &|_| {}).unwrap();
    let cfg = dir.join("run.toml");
    std::fs::write(
        &cfg,
        format!(
            r#"preset = "small"
[data]
cache = "{}"
kitchens = ""
procgen = 3
image_size = 16
train_scenes = "Proc0000,Proc0001"
eval_scenes = "Proc0002"
[train]
envs = 2
rollout = 8
blocks = 1
seed = 3
eval_every = 0
eval_episodes = 1
checkpoint_every = 1
threads = 1
[env]
action_space = "mh"
max_steps = 12
[curriculum]
enabled = true
"#,
            cache.display()
        ),
    )
    .unwrap();
    let run = dir.join("tiny-run");
    let args =
        essg_learner::LearnerArgs::parse_from(["essg-learner", "--config", cfg.to_str().unwrap(), "--run-dir", run.to_str().unwrap()]);
    essg_learner::run(args).unwrap();
    assert!(run.join("config.toml").exists() && run.join("checkpoints/LATEST").exists());
    run
}

#[test]
fn learned_checkpoint_map_has_a_path_per_episode() {
    let d = tempfile::tempdir().unwrap();
    let run = tiny_run(d.path());
    // The same episodes through the library: the run's trainer, its checkpoint, the actor.
    let cfg = essg_learner::config::RunConfig::load(&run.join("config.toml")).unwrap();
    let mut t = essg_learner::Trainer::new(cfg, tch::Device::Cpu, None).unwrap();
    t.resume(&run).unwrap();
    assert_eq!(t.block, 1);
    let scene = t.world.scene_index("Proc0002").unwrap();
    let needs = essg_sim::obs::visual_needs(&t.net.cfg, &t.cache);
    let stage = t.curriculum.stage();
    for greedy in [false, true] {
        let out = d.path().join(format!("learned-{greedy}.svg"));
        let mut cmd = bin();
        cmd.args(["plot", "trajectories", "--run"])
            .arg(&run)
            .args(["--scene", "Proc0002", "--episodes", "3", "--seed", "5", "--out"])
            .arg(&out);
        if greedy {
            cmd.arg("--greedy");
        }
        let o = cmd.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let text = std::fs::read_to_string(&out).unwrap();
        let trajs = essg_eval::traj::learned(&t.world, &t.cache, &t.net, needs, scene, stage, 3, 5, greedy, None).unwrap();
        assert_eq!(trajs.len(), 3);
        let poses: usize = trajs.iter().map(|t| t.poses.len()).sum();
        // A path and a start ring per episode, a heading triangle per pose (start included).
        assert_eq!(coloured(&text, "polyline"), 3);
        assert_eq!(coloured(&text, "circle"), 3);
        assert_eq!(coloured(&text, "polygon"), poses);
        for tr in &trajs {
            // Each episode ends at its first Stop or at truncation (max_steps = 12).
            assert!(tr.stats.length >= 1 && tr.stats.length <= 12);
            assert_eq!(tr.poses.len(), tr.stats.length as usize + 1);
            assert!(tr.stats.stopped || tr.stats.truncated);
            assert!(text.contains(&format!("length {}", tr.stats.length)));
        }
        let mode = if greedy { "greedy" } else { "sampled" };
        assert!(text.contains("Proc0002") && text.contains("tiny-run block 0") && text.contains(mode), "title missing");
    }
    // The run's `[stop]` rule ends the drawn episodes as its evaluation does: the explorer's
    // clock at step 2 (the policy's own Stop may come sooner); a bad rule is refused by key.
    let toml_path = run.join("config.toml");
    let plain = std::fs::read_to_string(&toml_path).unwrap();
    assert_eq!(plain.matches("rule = \"policy\"").count(), 1, "the resolved config's [stop]");
    let with = |at: u32| plain.replace("rule = \"policy\"", &format!("rule = \"explorer\"\nat = {at}"));
    std::fs::write(&toml_path, with(2)).unwrap();
    let out = d.path().join("learned-stop.svg");
    let o = bin()
        .args(["plot", "trajectories", "--run"])
        .arg(&run)
        .args(["--scene", "Proc0002", "--episodes", "3", "--seed", "5", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(text.contains("length 1 ") || text.contains("length 2 "), "episodes of at most 2 steps");
    assert!((3..=12).all(|n| !text.contains(&format!("length {n} "))), "no episode past the rule's step 2");
    let free = essg_eval::traj::learned(&t.world, &t.cache, &t.net, needs, scene, stage, 3, 5, false, None).unwrap();
    assert!(free.iter().any(|tr| tr.stats.length > 2), "without the rule some episode runs past step 2");
    std::fs::write(&toml_path, with(0)).unwrap();
    let o = bin().args(["plot", "trajectories", "--run"]).arg(&run).args(["--out"]).arg(&out).output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("stop.at"), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::write(&toml_path, plain).unwrap();
    // --policy with --run, --greedy without it, and a folder without a run are refused.
    let out = d.path().join("x.svg");
    assert!(!bin()
        .args(["plot", "trajectories", "--run"])
        .arg(&run)
        .args(["--policy", "oracle", "--out"])
        .arg(&out)
        .output()
        .unwrap()
        .status
        .success());
    assert!(!bin().args(["plot", "trajectories", "--greedy", "--out"]).arg(&out).output().unwrap().status.success());
    let o = bin().args(["plot", "trajectories", "--run"]).arg(d.path()).args(["--out"]).arg(&out).output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("not a run folder"));
}
