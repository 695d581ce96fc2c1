//! The `essg-eval` command: run the reference policies (uniform random and the oracle
//! planner) on held-out scenes of a cache and print the paper's final-table columns.
//! Without `--cache` it builds the embedded default first: procedural kitchens, the last
//! three held out. `essg-eval plot ...` draws the paper's figures as SVG files (`plot`).

pub mod plot;
pub mod runs;
pub mod stats;
pub mod traj;

use anyhow::{bail, Context, Result};
use clap::Parser;
use essg_common::actions::ActionSpace;
use essg_common::cache::{build_cache, Cache};
use essg_common::env::{env_seed, Env, EnvConfig, EpisodeStats, World};
use essg_common::eval::{format_table, TableRow};
use essg_common::kinematics::KinematicsMode;
use essg_common::policy::{random_action, Oracle};
use essg_common::procgen::ProcgenConfig;
use essg_common::sources;
use rand::SeedableRng;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(Parser, Debug)]
#[command(name = "essg-eval", version, about = "Evaluate reference policies on held-out cached scenes (the paper's final-table columns)", args_conflicts_with_subcommands = true)]
pub struct EvalArgs {
    #[command(subcommand)]
    pub command: Option<EvalCommand>,
    #[command(flatten)]
    pub world: WorldArgs,
    /// Policies to evaluate: `random`, `oracle` (comma separated).
    #[arg(long, default_value = "random,oracle")]
    pub policy: String,
    /// Episodes per held-out scene.
    #[arg(long, default_value_t = 30)]
    pub episodes: usize,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Which cache, action space, stage, held-out scenes and seed: the arguments shared by
/// `essg-eval` and its `plot` subcommands.
#[derive(clap::Args, Debug, Clone)]
pub struct WorldArgs {
    /// Cache file; without it the embedded default (procedural kitchens) is built.
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Where to build the embedded default cache when --cache is absent.
    #[arg(long, default_value = "runs/default-cache.lmdb")]
    pub default_cache: PathBuf,
    /// Number of procedural kitchens of the embedded default.
    #[arg(long, default_value_t = 12)]
    pub procgen: usize,
    /// Action space: sh16, sh504 or mh.
    #[arg(long, default_value = "mh")]
    pub action_space: String,
    /// Curriculum stage whose masks apply (1-4; 4 = full action space).
    #[arg(long, default_value_t = 4)]
    pub stage: u8,
    /// Held-out scenes (default: FloorPlan28-30 when the cache has them, else its last three).
    #[arg(long)]
    pub heldout: Option<String>,
    /// Seed of the start poses and of the random policy.
    #[arg(long, default_value_t = 7271)]
    pub seed: u64,
    /// Reproduce the reference code's lattice-rounding kinematics.
    #[arg(long)]
    pub reference_kinematics: bool,
}

/// Subcommands; without one, `essg-eval` evaluates the reference policies.
#[derive(clap::Subcommand, Debug)]
pub enum EvalCommand {
    /// Draw the paper's figures as SVG files: learning curves, path-length scatter,
    /// top-down trajectory maps.
    Plot {
        #[command(subcommand)]
        figure: plot::PlotCommand,
    },
}

impl WorldArgs {
    /// Opens the cache (building the embedded default at `default_cache` when `cache` is
    /// `None` and it is missing) and prepares the world and its held-out scenes.
    pub fn open(&self) -> Result<(Arc<World>, Cache, Vec<usize>)> {
        open_world(self.cache.as_deref(), &self.default_cache, self.procgen, &self.action_space, self.reference_kinematics, self.heldout.as_deref())
    }
}

/// As [`WorldArgs::open`], with the arguments spelled out.
pub fn open_world(cache: Option<&std::path::Path>, default_cache: &std::path::Path, procgen: usize, action_space: &str, reference_kinematics: bool, heldout: Option<&str>) -> Result<(Arc<World>, Cache, Vec<usize>)> {
    let space = ActionSpace::parse(action_space).with_context(|| format!("unknown action space {action_space:?} (sh16, sh504, mh)"))?;
    let path = match cache {
        Some(p) => p.to_path_buf(),
        None => {
            if !default_cache.exists() {
                eprintln!("building the embedded default cache ({procgen} procedural kitchens) at {}", default_cache.display());
                let scenes = sources::procedural(&ProcgenConfig::default(), procgen, 0);
                build_cache(default_cache, &scenes, &essg_common::cache::CacheParams::small(), &|_| {})?;
            }
            default_cache.to_path_buf()
        }
    };
    let cache = Cache::open(&path)?;
    let cfg = EnvConfig {
        action_space: space,
        kinematics: if reference_kinematics { KinematicsMode::Reference } else { KinematicsMode::Continuous },
        ..EnvConfig::default()
    };
    let world = World::new(&cache, cfg)?;
    let names: Vec<String> = match heldout {
        Some(s) => sources::parse_scene_list(s).map_err(anyhow::Error::msg)?,
        None => {
            let paper = sources::parse_scene_list(sources::HELDOUT_SCENES).unwrap();
            if paper.iter().all(|n| world.scene_index(n).is_some()) {
                paper
            } else {
                world.scenes.iter().rev().take(3).rev().map(|s| s.name.clone()).collect()
            }
        }
    };
    let scenes = essg_common::eval::heldout_scenes(&world, &names).map_err(anyhow::Error::msg)?;
    Ok((world, cache, scenes))
}

/// Runs `episodes` episodes per scene of `scenes` with a policy, returning their stats.
pub fn evaluate(world: &Arc<World>, scenes: &[usize], policy: &str, stage: u8, episodes: usize, seed: u64) -> Result<Vec<EpisodeStats>> {
    let space = world.cfg.action_space;
    let motions = space.motions(stage);
    let mut out = Vec::new();
    for (k, &si) in scenes.iter().enumerate() {
        let mut env = Env::new(Arc::clone(world), vec![si], env_seed(seed, k));
        env.set_stage(stage);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(env_seed(seed ^ 0x5eed, k));
        let mut oracle = Oracle::new(space, stage);
        for _ in 0..episodes {
            env.reset();
            loop {
                let a = match policy {
                    "random" => random_action(space, &motions, &mut rng),
                    "oracle" => oracle.act(&env),
                    other => bail!("unknown policy {other:?} (use random or oracle)"),
                };
                if env.step(a).map_err(anyhow::Error::msg)?.done {
                    break;
                }
            }
            out.push(env.episode_stats());
        }
    }
    Ok(out)
}

pub fn run(a: EvalArgs) -> Result<()> {
    if let Some(EvalCommand::Plot { figure }) = a.command {
        return plot::run(figure);
    }
    let (world, cache, scenes) = a.world.open()?;
    let space = world.cfg.action_space;
    let path = cache.path.clone();
    let names: Vec<String> = scenes.iter().map(|&s| world.scenes[s].name.clone()).collect();
    let mut rows = Vec::new();
    for p in a.policy.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let eps = evaluate(&world, &scenes, p, a.world.stage, a.episodes, a.world.seed)?;
        rows.push(TableRow::from_episodes(&format!("{p} ({})", space.name()), &eps));
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&serde_json::json!({"cache": path, "scenes": names, "rows": rows}))?);
    } else {
        println!("held-out scenes: {} ({} episodes each), cache {}", names.join(", "), a.episodes, path.display());
        print!("{}", format_table(&rows));
    }
    Ok(())
}
