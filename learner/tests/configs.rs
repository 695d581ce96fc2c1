//! Every run config in configs/ parses and validates; bad configs name the key and reason.

use essg_learner::config::RunConfig;
use std::path::Path;

/// The run configs of configs/: paper/, small/, the kept recipes at the top, experiments/
/// (configs/cache and configs/tune hold other kinds of files).
fn run_configs() -> Vec<std::path::PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut out = Vec::new();
    for dir in [root.clone(), root.join("paper"), root.join("small"), root.join("experiments")] {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "toml") {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

#[test]
fn every_run_config_parses_and_validates() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/paper");
    let mut n = 0;
    for p in run_configs() {
        {
            let c = RunConfig::load(&p).unwrap_or_else(|e| panic!("{e}"));
            let name = p.file_name().unwrap().to_str().unwrap().to_string();
            let folder = p.parent().unwrap().file_name().unwrap().to_str().unwrap();
            // Every config says what its policy reads at evaluation, and keeps a short header.
            let text = std::fs::read_to_string(&p).unwrap();
            let header = text.lines().take_while(|l| l.starts_with('#')).count();
            assert!(header <= 20, "{}: a header of {header} lines", p.display());
            assert!(text.contains("# Reads at evaluation: "), "{}: says what its policy reads", p.display());
            if folder != "paper" {
                assert_eq!(c.preset, "small", "{name}");
            } else {
                // The paper's inputs, reward and core: no option beyond the paper is on.
                let n = c.net();
                assert!(n.use_rgb && n.use_graphs && n.core == essg_sim::netconfig::CoreKind::Lstm, "{name}: the paper's network");
                assert_eq!(n.length_head, essg_sim::netconfig::LengthHead::Independent, "{name}: the paper's independent MH heads");
                assert_eq!(c.env.reward.kind, essg_sim::reward::RewardKind::Paper, "{name}: the paper's reward");
                assert!(!c.env.ego.enabled && !c.teacher.enabled(), "{name}: no egocentric inputs, no teacher");
                // The paper's sizes: state 1888 with depth, 1632 without; LSTM 1024.
                let want = if c.net().use_depth { 1888 } else { 1632 };
                assert_eq!(c.net().state_dim(), want, "{}", p.display());
                assert_eq!(c.net().core_hidden, 1024);
                assert_eq!(c.train.envs, 32);
                assert_eq!(c.train.rollout, 60);
                assert_eq!(c.train.blocks, 1000);
            }
            n += 1;
        }
    }
    assert!(n >= 36, "found {n} run configs");
    for (name, algo, depth, cl, space) in [
        ("baseline", "reinforce", false, false, "sh16"),
        ("s0", "reinforce", true, false, "sh16"),
        ("s1", "reinforce", true, false, "sh16"),
        ("s2", "ppo", false, false, "sh16"),
        ("s3", "ppo", true, false, "sh16"),
        ("s4", "ppo", true, false, "sh504"),
        ("s5", "ppo", true, true, "sh504"),
        ("s6", "ppo", false, false, "mh"),
        ("s7", "ppo", true, false, "mh"),
        ("s8", "ppo", false, true, "mh"),
        ("s9", "ppo", true, true, "mh"),
    ] {
        let c = RunConfig::load(&dir.join(format!("{name}.toml"))).unwrap();
        let a = match c.train.algorithm {
            essg_learner::config::Algorithm::Ppo => "ppo",
            essg_learner::config::Algorithm::Reinforce => "reinforce",
        };
        assert_eq!((a, c.net().use_depth, c.curriculum.enabled, c.env.action_space.name()), (algo, depth, cl, space), "{name}");
        // Imitation pretraining: only the Baseline and S0.
        assert_eq!(c.imitation.enabled, name == "baseline" || name == "s0", "{name}");
        if c.imitation.enabled {
            let il = &c.imitation;
            assert_eq!(
                (il.max_steps, il.window, il.lr, il.class_weighting, il.beam_width, il.horizon),
                (80, 8, 1e-4, true, 4, 2),
                "{name}"
            );
        }
    }
    let mh = RunConfig::load(&dir.join("mh.toml")).unwrap();
    assert!(mh.curriculum.enabled && mh.ppo.clip == 0.15 && mh.ppo.gae_lambda == 0.97 && mh.ppo.collision_coef == 0.3);
    let remote = RunConfig::load(&dir.join("../small/sh16-remote.toml")).unwrap();
    assert_eq!((remote.distributed.actors, remote.distributed.min_actors), (essg_learner::config::ActorsMode::Remote, 2));
    let sh16 = RunConfig::load(&dir.join("sh16.toml")).unwrap();
    assert!(sh16.ppo.clip == 0.25 && sh16.ppo.gae_lambda == 0.90 && sh16.ppo.collision_coef == 0.2);
}

#[test]
fn bad_run_configs_name_the_key_and_reason() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("[ppo]\nclip = 3.0\n", "ppo.clip"),
        ("[train]\nenvs = 0\n", "train.envs"),
        ("[teacher]\nkind = \"explorer\"\nfrontier = 2.0\n", "teacher.frontier"),
        ("[teacher]\nkind = \"sage\"\n", "teacher.kind"),
        ("[env]\naction_space = \"sh16\"\n[teacher]\nstop = false\n", "teacher.stop"),
        ("[imitation]\nkeep = \"heads\"\n", "imitation.keep"),
        ("[ppo]\nstop_entropy = -1.0\n", "ppo.stop_entropy"),
        ("[env]\naction_space = \"sh16\"\n[ppo]\nstop_entropy = 0.0\n", "ppo.stop_entropy"),
        ("[ppo]\nepochs = 0\n", "ppo.epochs"),
        ("[env]\naction_space = \"sh16\"\n[curriculum]\nenabled = true\n", "curriculum.enabled"),
        ("[env]\naction_space = \"sh99\"\n", "action_space"),
        ("[curriculum]\nwindow = 5\nrecent = 10\n", "curriculum.recent"),
        ("preset = \"huge\"\n", "preset"),
        ("[train]\nlearning_rate = 1.0\n", "learning_rate"),
        ("[data]\neval_scenes = \"9-1\"\n", "data.eval_scenes"),
        ("[env.ego]\nnear_scenes = \"1-28\"\n", "`env.ego.near_scenes`: FloorPlan28 is an evaluation scene"),
        // Options removed as measured no gain (issue 36): refused as unknown keys.
        ("[env.ego]\nprior_scenes = \"1-18\"\n", "unknown field `prior_scenes`"),
        ("[env.ego]\nsight_scenes = \"1-18\"\n", "unknown field `sight_scenes`"),
        ("[net]\nmotion_norm = true\n", "unknown field `motion_norm`"),
        ("[teacher]\nclone_blocks = 5\n", "unknown field `clone_blocks`"),
        ("[train]\neval_temperature = 0.5\n", "unknown field `eval_temperature`"),
        // Regression (held-out scenes that overlap the training scenes were accepted).
        ("[data]\ntrain_scenes = \"1-3\"\neval_scenes = \"3-5\"\n", "FloorPlan3 is also a training scene"),
        ("[env.reward]\nrho = nan\n", "reward.rho"),
        ("[distributed]\nrun_id = \"a/b\"\n", "run id \"a/b\": use 1-64 characters"),
        ("[distributed]\nmin_actors = 0\n", "distributed.min_actors"),
        ("[distributed]\nencoding = \"jpeg\"\n", "encoding"),
        ("[distributed.transport]\nmode = \"router\"\n", "distributed.transport.mode"),
        ("[distributed.transport]\nlisten = [\"carrier-pigeon\"]\n", "distributed.transport"),
        ("[distributed.transport]\nmode = \"client\"\n", "distributed.transport.connect"),
        ("[imitation]\nwindow = 0\n", "imitation.window"),
        ("[imitation]\nlr = 0.0\n", "imitation.lr"),
        ("[imitation]\ndataset = \"\"\n", "imitation.dataset"),
        ("[imitation]\nenabled = true\n[env]\naction_space = \"mh\"\n", "imitation.enabled"),
        ("[distributed]\nactors = \"remote\"\n[distributed.transport]\nlisten = []\n", "distributed.transport"),
    ];
    for (i, (text, key)) in cases.iter().enumerate() {
        let p = dir.path().join(format!("c{i}.toml"));
        std::fs::write(&p, format!("preset = \"small\"\n{text}").replace("preset = \"small\"\npreset", "preset")).unwrap();
        let e = RunConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains(key), "{text:?}: {e}");
    }
}

/// `[teacher] stop_below` and `stop_at` are the explorer's Stop: refused for another
/// teacher, without `stop`, and outside (0, 10] and 1 to 1000 steps.
#[test]
fn the_teacher_s_stop_threshold_is_checked() {
    use essg_learner::config::TeacherConfig;
    let ok = TeacherConfig { kind: "explorer".into(), stop_below: Some(0.0035), ..Default::default() };
    ok.validate().unwrap();
    for bad in [
        TeacherConfig { kind: "oracle".into(), ..ok.clone() },
        TeacherConfig { stop: false, ..ok.clone() },
        TeacherConfig { stop_below: Some(0.0), ..ok.clone() },
        TeacherConfig { stop_below: Some(f64::NAN), ..ok.clone() },
        TeacherConfig { stop_below: Some(11.0), ..ok.clone() },
    ] {
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("teacher.stop_below"), "{bad:?}: {e}");
    }
    // `stop_at`, the clock's Stop: the explorer's too, from step 1 to 1000.
    let at = TeacherConfig { kind: "explorer".into(), stop_at: Some(25), ..Default::default() };
    at.validate().unwrap();
    assert_eq!(at.stop_rule(), essg_sim::plan::policy::StopRule { at: Some(25), ..Default::default() });
    for bad in [
        TeacherConfig { kind: "oracle".into(), ..at.clone() },
        TeacherConfig { stop: false, ..at.clone() },
        TeacherConfig { stop_at: Some(0), ..at.clone() },
        TeacherConfig { stop_at: Some(1001), ..at.clone() },
    ] {
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("teacher.stop_at"), "{bad:?}: {e}");
    }
}

/// `[stop]`: the Stop head alone (the default, no rule keys), or the explorer's rule beside
/// it, read from a config file and checked, each refusal naming its key.
#[test]
fn the_evaluation_s_stop_rule_is_read_and_checked() {
    use essg_learner::config::{RunConfig, StopConfig};
    assert_eq!(RunConfig::default().stop.rule_stop(), None);
    let cfg: RunConfig = toml::from_str("[stop]\nrule = \"explorer\"\nbelow = 0.01\nrate = 0.015\nrise = 4.0\n").unwrap();
    cfg.stop.validate().unwrap();
    let r = cfg.stop.rule_stop().unwrap();
    assert_eq!(r.rule, essg_sim::plan::policy::StopRule { below: Some(0.01), rate: Some(0.015), rise: 4.0, left: None, at: None });
    assert_eq!((r.frontier, r.lookahead), (essg_sim::plan::policy::EXPLORER_FRONTIER, true));
    let ok = cfg.stop.clone();
    for (bad, key) in [
        (StopConfig { rule: "head".into(), ..ok.clone() }, "stop.rule"),
        (StopConfig { rule: "policy".into(), ..ok.clone() }, "stop.rule"),
        (StopConfig { below: None, at: None, rate: None, rise: 0.0, ..ok.clone() }, "stop.rule"),
        (StopConfig { below: None, at: Some(25), ..ok.clone() }, "stop.below"),
        (StopConfig { below: Some(-1.0), ..ok.clone() }, "stop.below"),
        (StopConfig { rise: 30.0, ..ok.clone() }, "stop.rise"),
        (StopConfig { at: Some(0), ..ok.clone() }, "stop.at"),
        (StopConfig { frontier: 2.0, ..ok.clone() }, "stop.frontier"),
    ] {
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains(key), "{bad:?}: {e}");
    }
    assert!(toml::from_str::<RunConfig>("[stop]\nrule = \"explorer\"\nbelw = 0.01\n").is_err(), "an unknown key is refused");
}

/// The imitation coefficient falls linearly from `coef` to `final_coef` over `decay_blocks`
/// blocks, and is 0 without a teacher.
#[test]
fn the_imitation_coefficient_decays_to_its_final_value() {
    let t =
        essg_learner::config::TeacherConfig { kind: "oracle".into(), coef: 10.0, final_coef: 1.0, decay_blocks: 90, ..Default::default() };
    assert_eq!((t.coef_at(0), t.coef_at(45), t.coef_at(90), t.coef_at(500)), (10.0, 5.5, 1.0, 1.0));
    let off = essg_learner::config::TeacherConfig { kind: "none".into(), ..t.clone() };
    assert_eq!(off.coef_at(45), 0.0);
}

/// The paper's second names of a scenario (sh16 = S3, sh504 = S4, mh = S9) are one-line
/// overlays of it, and resolve to the same config.
#[test]
fn the_paper_s_second_names_are_one_line_overlays_of_its_scenarios() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/paper");
    for (alias, scenario) in [("sh16", "s3"), ("sh504", "s4"), ("mh", "s9")] {
        let p = dir.join(format!("{alias}.toml"));
        let text = std::fs::read_to_string(&p).unwrap();
        let body: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty() && !l.starts_with('#')).collect();
        assert_eq!(body, [format!("base = \"{scenario}.toml\"")], "{alias}");
        assert_eq!(RunConfig::load(&p).unwrap(), RunConfig::load(&dir.join(format!("{scenario}.toml"))).unwrap(), "{alias}");
    }
}

/// An overlay's keys are checked like any config's: an unknown key or a bad value is refused,
/// naming the overlay's file or the key; its base's values reach the run unless it replaces them.
#[test]
fn overlays_are_merged_over_their_base_and_checked() {
    let dir = tempfile::tempdir().unwrap();
    let recipe = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/recipe.toml");
    let base = RunConfig::load(&recipe).unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, format!("base = {:?}\n{text}", recipe.display().to_string())).unwrap();
        p
    };
    let c = RunConfig::load(&write("ok.toml", "[train]\nseed = 5\n[ppo]\nclip = 0.2\n")).unwrap();
    assert_eq!((c.train.seed, c.ppo.clip, c.train.envs, c.ppo.lr), (5, 0.2, base.train.envs, base.ppo.lr));
    let e = RunConfig::load(&write("unknown.toml", "[train]\nsede = 5\n")).unwrap_err().to_string();
    assert!(e.contains("unknown.toml") && e.contains("sede"), "{e}");
    let e = RunConfig::load(&write("bad.toml", "[ppo]\nclip = 3.0\n")).unwrap_err().to_string();
    assert!(e.contains("ppo.clip"), "{e}");
}
