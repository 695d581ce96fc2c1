//! The `essg-cache` command: build caches from the real kitchens or procedural kitchens,
//! inspect and verify them, answer what is visible from given poses, and check the
//! visibility model against the simulator's labels.

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use essg_sim::cache::{build_cache_with, Cache, CacheParams, Progress};
use essg_sim::labels;
use essg_sim::procgen::ProcgenConfig;
use essg_sim::scene::Scene;
use essg_sim::sources;
use essg_sim::visibility::VisibilityModel;
use indicatif::{ProgressBar, ProgressStyle};
use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::sync::Mutex;

#[derive(Parser, Debug)]
#[command(name = "essg-cache", version, about = "Build, inspect, verify and query cached ESSG environments")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Build a cache from layouts (real kitchens by path, or procedural kitchens).
    Build(BuildArgs),
    /// Print a cache's parameters, scenes, counts and sizes.
    Inspect {
        /// The cache file.
        cache: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Check every record and recompute the content hash.
    Verify {
        /// The cache file.
        cache: PathBuf,
    },
    /// Print the objects visible from a pose (arguments) or from poses read as JSON lines
    /// `{"scene","x","z","rot"}` on standard input, as JSON lines.
    Visible(VisibleArgs),
    /// Compare the visibility model with the simulator's labels of the real kitchens.
    CheckVisibility(CheckArgs),
    /// Write procedural kitchens as layout JSON files.
    Procgen {
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Number of kitchens.
        #[arg(long, default_value_t = 10)]
        count: usize,
        /// Seed of the first kitchen.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

#[derive(Args, Debug)]
pub struct SceneSource {
    /// Folder of layout JSON files (`NAME.json`), e.g. ../shared/data/ithor-kitchens/kitchens.
    #[arg(long)]
    pub kitchens: Option<PathBuf>,
    /// Scenes to read from --kitchens: FloorPlan numbers, ranges or names (`1-30`).
    #[arg(long, default_value = "1-30")]
    pub scenes: String,
    /// Use this many procedural kitchens instead of --kitchens (the embedded default).
    #[arg(long)]
    pub procgen: Option<usize>,
    /// Seed of the first procedural kitchen.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

impl SceneSource {
    pub fn load(&self) -> Result<Vec<Scene>> {
        match (&self.kitchens, self.procgen) {
            (Some(_), Some(_)) => bail!("give either --kitchens or --procgen, not both"),
            (Some(dir), None) => {
                let names = sources::parse_scene_list(&self.scenes).map_err(anyhow::Error::msg)?;
                Ok(sources::load_layouts(dir, &names)?)
            }
            (None, n) => Ok(sources::procedural(&ProcgenConfig::default(), n.unwrap_or(4), self.seed)),
        }
    }
}

#[derive(Args, Debug)]
pub struct BuildArgs {
    /// Output cache file.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub source: SceneSource,
    /// Parameter preset: `paper` (0.1 m lattice, 224 px images) or `small` (0.25 m, 32 px).
    #[arg(long, default_value = "small")]
    pub preset: String,
    /// TOML file of cache parameters (see configs/cache/); replaces the preset.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Lattice resolution in metres (overrides the preset).
    #[arg(long)]
    pub resolution: Option<f32>,
    /// Image side in pixels, 0 for none (overrides the preset).
    #[arg(long)]
    pub image_size: Option<u32>,
    /// Visibility distance in metres (overrides the preset).
    #[arg(long)]
    pub visibility_distance: Option<f32>,
    /// ResNet18 backbone weights (safetensors, .ot or .pt with torchvision names): store its
    /// frozen 512-d RGB features per pose (needs RGB images of at least 32 px).
    #[arg(long)]
    pub backbone: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Do not draw a progress bar.
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Args, Debug)]
pub struct VisibleArgs {
    /// The cache file (its parameters and layouts are used).
    pub cache: PathBuf,
    /// Scene name (with --x --z --rot); without them poses are read from standard input.
    #[arg(long)]
    pub scene: Option<String>,
    #[arg(long, allow_hyphen_values = true)]
    pub x: Option<f32>,
    #[arg(long, allow_hyphen_values = true)]
    pub z: Option<f32>,
    /// Heading in degrees (0 = +z, 90 = +x).
    #[arg(long, allow_hyphen_values = true)]
    pub rot: Option<f32>,
    /// Camera pitch in degrees (positive looks down).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub horizon: f32,
}

#[derive(Args, Debug)]
pub struct CheckArgs {
    /// Folder of the real kitchens.
    #[arg(long, default_value = "../shared/data/ithor-kitchens/kitchens")]
    pub kitchens: PathBuf,
    /// The ALFRED interaction poses (gzipped JSON); skipped when absent.
    #[arg(long, default_value = "../shared/data/ithor-kitchens/alfred_interaction_poses_kitchens.json.gz")]
    pub interactions: PathBuf,
    /// Scenes to check.
    #[arg(long, default_value = "1-30")]
    pub scenes: String,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Build(a) => build(a),
        Command::Inspect { cache, json } => inspect(&cache, json),
        Command::Verify { cache } => {
            let c = Cache::open(&cache)?;
            let r = c.verify()?;
            println!("{}: ok, {} scenes, {} poses, content hash {}", cache.display(), r.scenes, r.poses, r.content_hash);
            Ok(())
        }
        Command::Visible(a) => visible(a),
        Command::CheckVisibility(a) => check_visibility(a),
        Command::Procgen { out, count, seed } => {
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            for s in sources::procedural(&ProcgenConfig::default(), count, seed) {
                let p = out.join(format!("{}.json", s.name));
                std::fs::write(&p, serde_json::to_string_pretty(&s.to_layout_json())?)
                    .with_context(|| format!("writing {}", p.display()))?;
            }
            println!("wrote {count} procedural kitchens to {}", out.display());
            Ok(())
        }
    }
}

/// Cache parameters from a preset name and overrides.
pub fn params_from(preset: &str, resolution: Option<f32>, image_size: Option<u32>, vis: Option<f32>) -> Result<CacheParams> {
    let mut p = CacheParams::preset(preset).with_context(|| format!("unknown preset {preset:?} (use `paper` or `small`)"))?;
    if let Some(r) = resolution {
        p.lattice.resolution = r;
        p.lattice.boundary_margin = p.lattice.boundary_margin.min(r / 2.0);
    }
    if let Some(s) = image_size {
        p.image_size = s;
    }
    if let Some(v) = vis {
        p.view.visibility_distance = v;
    }
    p.validate()?;
    Ok(p)
}

fn build(a: BuildArgs) -> Result<()> {
    let params = match &a.config {
        Some(f) => {
            let mut p = CacheParams::from_toml_file(f)?;
            if let Some(r) = a.resolution {
                p.lattice.resolution = r;
            }
            if let Some(s) = a.image_size {
                p.image_size = s;
            }
            if let Some(v) = a.visibility_distance {
                p.view.visibility_distance = v;
            }
            p.validate()?;
            p
        }
        None => params_from(&a.preset, a.resolution, a.image_size, a.visibility_distance)?,
    };
    if let Some(t) = a.threads {
        rayon::ThreadPoolBuilder::new().num_threads(t).build_global().ok();
    }
    let backbone = load_backbone(a.backbone.as_deref())?;
    let scenes = a.source.load()?;
    let bar = if a.quiet { ProgressBar::hidden() } else { ProgressBar::new(0) };
    bar.set_style(
        ProgressStyle::with_template("{msg:>14} [{bar:40}] {pos}/{len} poses {per_sec} eta {eta}").unwrap().progress_chars("=> "),
    );
    let scene_name = Mutex::new(String::new());
    let t0 = std::time::Instant::now();
    let meta = build_cache_with(
        &a.out,
        &scenes,
        &params,
        backbone.as_deref(),
        &|p| match p {
            Progress::Scene { name, poses, .. } => {
                bar.set_length(poses as u64);
                bar.set_position(0);
                bar.set_message(name.clone());
                *scene_name.lock().unwrap() = name;
            }
            Progress::Poses(n) => bar.inc(n as u64),
        },
        None,
    )?;
    bar.finish_and_clear();
    let poses: usize = meta.scenes.iter().map(|s| s.poses).sum();
    println!(
        "built {}: {} scenes, {} poses in {:.1} s ({:.2} s per scene), content hash {}",
        a.out.display(),
        meta.scenes.len(),
        poses,
        t0.elapsed().as_secs_f64(),
        t0.elapsed().as_secs_f64() / meta.scenes.len() as f64,
        &meta.content_hash[..16]
    );
    Ok(())
}

fn inspect(path: &PathBuf, json: bool) -> Result<()> {
    let c = Cache::open(path)?;
    let bytes = c.file_bytes();
    if json {
        let v = serde_json::json!({"file": path, "bytes": bytes, "meta": c.meta});
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    let m = &c.meta;
    println!("cache {} ({:.1} MiB), format {}, built by {}", path.display(), bytes as f64 / 1048576.0, m.format_version, m.builder);
    println!("content hash {}", m.content_hash);
    if m.feature_dim > 0 {
        println!("backbone features: {} per pose, from {}", m.feature_dim, m.backbone.as_deref().unwrap_or("?"));
    }
    println!(
        "lattice {} m, {} headings; images {}x{} (depth {}, rgb {}); fov {} deg, visibility {} m, horizon {} deg",
        m.params.lattice.resolution,
        m.params.lattice.headings,
        m.params.image_size,
        m.params.image_size,
        m.params.stores_depth(),
        m.params.stores_rgb(),
        m.params.view.hfov,
        m.params.view.visibility_distance,
        m.params.view.horizon
    );
    println!(
        "{:<14} {:>7} {:>9} {:>8} {:>8} {:>8} {:>9} {:>8}",
        "scene", "objects", "positions", "poses", "gt nodes", "gt edges", "free m2", "build s"
    );
    for s in &m.scenes {
        println!(
            "{:<14} {:>7} {:>9} {:>8} {:>8} {:>8} {:>9.2} {:>8.2}",
            s.name, s.objects, s.positions, s.poses, s.gt_nodes, s.gt_edges, s.free_area_m2, s.build_seconds
        );
        for n in &s.notes {
            println!("    note: {n}");
        }
    }
    Ok(())
}

#[derive(serde::Deserialize)]
struct PoseQuery {
    scene: String,
    x: f32,
    z: f32,
    rot: f32,
    #[serde(default)]
    horizon: f32,
}

fn visible(a: VisibleArgs) -> Result<()> {
    let c = Cache::open(&a.cache)?;
    let mut models: Vec<Option<VisibilityModel>> = (0..c.scenes.len()).map(|_| None).collect();
    let mut answer = |q: &PoseQuery| -> Result<serde_json::Value> {
        let si = c.scene_index(&q.scene)?;
        let cs = &c.scenes[si];
        // A camera outside the free space sees nothing the agent could: refuse it.
        if !(q.x.is_finite() && q.z.is_finite() && q.rot.is_finite()) {
            bail!("{}: pose ({}, {}, rot {}) is not finite", q.scene, q.x, q.z, q.rot);
        }
        if !cs.record.space.is_free(q.x, q.z) {
            bail!("{}: ({}, {}) is outside the scene's free space (the agent cannot stand there; cached positions span x {:.2}..{:.2}, z {:.2}..{:.2})", q.scene, q.x, q.z,
                cs.record.space.positions.iter().map(|p| p.0 as f32 * cs.record.space.resolution).fold(f32::INFINITY, f32::min),
                cs.record.space.positions.iter().map(|p| p.0 as f32 * cs.record.space.resolution).fold(f32::NEG_INFINITY, f32::max),
                cs.record.space.positions.iter().map(|p| p.1 as f32 * cs.record.space.resolution).fold(f32::INFINITY, f32::min),
                cs.record.space.positions.iter().map(|p| p.1 as f32 * cs.record.space.resolution).fold(f32::NEG_INFINITY, f32::max));
        }
        let m = models[si].get_or_insert_with(|| VisibilityModel::new(&cs.record.scene, &cs.record.space, &c.meta.params.view));
        let seen = m.visible(&m.camera(q.x, q.z, q.rot, q.horizon));
        let objects: Vec<serde_json::Value> = seen
            .iter()
            .map(|s| {
                let o = &cs.record.scene.objects[s.object as usize];
                serde_json::json!({"id": o.id, "type": o.kind.name(), "distance": s.distance})
            })
            .collect();
        Ok(serde_json::json!({"scene": q.scene, "x": q.x, "z": q.z, "rot": q.rot, "horizon": q.horizon, "visible": objects}))
    };
    let out = std::io::stdout();
    let mut out = out.lock();
    match (&a.scene, a.x, a.z, a.rot) {
        (Some(scene), Some(x), Some(z), Some(rot)) => {
            writeln!(out, "{}", answer(&PoseQuery { scene: scene.clone(), x, z, rot, horizon: a.horizon })?)?;
        }
        (None, None, None, None) => {
            // A stream: a line that cannot be answered gets an error object on its own output
            // line (its line number and the reason) and the lines after it are still answered;
            // the exit status says whether any failed.
            let mut failed = 0usize;
            for (i, line) in std::io::stdin().lock().lines().enumerate() {
                let line = line.context("reading standard input")?;
                if line.trim().is_empty() {
                    continue;
                }
                let answered = serde_json::from_str::<PoseQuery>(&line)
                    .map_err(|e| anyhow::anyhow!("expected {{\"scene\",\"x\",\"z\",\"rot\"}}: {e}"))
                    .and_then(|q| answer(&q));
                match answered {
                    Ok(v) => writeln!(out, "{v}")?,
                    Err(e) => {
                        failed += 1;
                        writeln!(out, "{}", serde_json::json!({"line": i + 1, "error": format!("{e:#}")}))?;
                    }
                }
            }
            out.flush()?;
            if failed > 0 {
                bail!("{failed} line(s) of standard input could not be answered (their error objects are in the output)");
            }
        }
        _ => bail!("give --scene, --x, --z and --rot together, or none of them to read JSON lines from standard input"),
    }
    Ok(())
}

fn check_visibility(a: CheckArgs) -> Result<()> {
    let names = sources::parse_scene_list(&a.scenes).map_err(anyhow::Error::msg)?;
    let scenes = sources::load_layouts(&a.kitchens, &names)?;
    let inter =
        if a.interactions.exists() { labels::read_interactions(&a.interactions).map_err(anyhow::Error::msg)? } else { Default::default() };
    let params = CacheParams::paper();
    let checks: Vec<labels::SceneCheck> = scenes
        .iter()
        .map(|s| labels::check_scene(s, &params.lattice, &params.view, inter.get(&s.name).map(|v| &v[..]).unwrap_or(&[])))
        .collect();
    let mut at = labels::Counts::default();
    let (mut n, mut hit) = (0usize, 0usize);
    for c in &checks {
        if let Some(x) = c.at_start {
            at.add(x);
        }
        n += c.interactions.0;
        hit += c.interactions.1;
    }
    let recall_inter = if n == 0 { 0.0 } else { hit as f64 / n as f64 };
    if a.json {
        let v = serde_json::json!({"at_start": {"precision": at.precision(), "recall": at.recall(), "counts": at},
            "interactions": {"samples": n, "recall": recall_inter}, "scenes": checks});
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("visible_at_start (fov 90, 1.5 m), {} scenes with labels:", checks.iter().filter(|c| c.at_start.is_some()).count());
        println!("visibility_at_start_precision: {:.3}", at.precision());
        println!("visibility_at_start_recall: {:.3}", at.recall());
        println!("interaction poses: {n} samples");
        println!("visibility_interaction_recall: {recall_inter:.3}");
    }
    Ok(())
}

/// The frozen backbone of `build --backbone`, when this build has the feature.
#[cfg(feature = "backbone")]
fn load_backbone(path: Option<&std::path::Path>) -> Result<Option<Box<dyn essg_sim::cache::FeatureExtractor>>> {
    Ok(match path {
        Some(p) => Some(Box::new(essg_net::backbone::Backbone::load(p)?)),
        None => None,
    })
}

#[cfg(not(feature = "backbone"))]
fn load_backbone(path: Option<&std::path::Path>) -> Result<Option<Box<dyn essg_sim::cache::FeatureExtractor>>> {
    match path {
        Some(p) => bail!("--backbone {}: this essg-cache was built without libtorch; build it with `cargo build --release -p essg-cache --features backbone`", p.display()),
        None => Ok(None),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn cli_is_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }
}
