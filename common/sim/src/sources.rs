//! Where scenes come from: the real kitchens read by path, or procedural kitchens; and the
//! one place that opens a cache, building it from its scenes first when it is missing.
//!
//! Scene lists are written as ranges of FloorPlan numbers (`1-27`, `28-30`, `1,5,9-12`) or
//! as explicit names (`FloorPlan28,Proc0003`).

use crate::cache::{Cache, CacheParams, Progress};
use crate::error::SceneListError;
use crate::error::{CacheError, LayoutError};
use crate::procgen::{self, ProcgenConfig};
use crate::scene::Scene;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// The paper's split.
pub const TRAIN_SCENES: &str = "1-27";
pub const HELDOUT_SCENES: &str = "28-30";

/// Expands a scene list into names (`12` and ranges become `FloorPlanN`).
pub fn parse_scene_list(spec: &str) -> Result<Vec<String>, SceneListError> {
    let mut out = Vec::new();
    for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        if let Some((a, b)) = part.split_once('-') {
            let (a, b): (u32, u32) = match (a.trim().parse(), b.trim().parse()) {
                (Ok(a), Ok(b)) if a <= b => (a, b),
                _ => return Err(format!("scene range {part:?} is not `first-last` with first <= last").into()),
            };
            out.extend((a..=b).map(|i| format!("FloorPlan{i}")));
        } else if let Ok(i) = part.parse::<u32>() {
            out.push(format!("FloorPlan{i}"));
        } else if part.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            out.push(part.to_string());
        } else {
            return Err(format!("scene {part:?} is neither a number, a range nor a name").into());
        }
    }
    if out.is_empty() {
        return Err(format!("scene list {spec:?} names no scene").into());
    }
    Ok(out)
}

/// Loads `DIR/NAME.json` for every name.
pub fn load_layouts(dir: &Path, names: &[String]) -> Result<Vec<Scene>, LayoutError> {
    names.iter().map(|n| Scene::load(&dir.join(format!("{n}.json")))).collect()
}

/// The folder of the real kitchens next to a checkout (`../shared/data/ithor-kitchens/kitchens`).
pub fn default_kitchens_dir() -> PathBuf {
    PathBuf::from("../shared/data/ithor-kitchens/kitchens")
}

/// `count` procedural kitchens `Proc0000..` from `seed`.
pub fn procedural(cfg: &ProcgenConfig, count: usize, seed: u64) -> Vec<Scene> {
    (0..count as u64).map(|i| procgen::generate_named(cfg, seed.wrapping_add(i), &procgen::proc_name(i))).collect()
}

/// The scenes of a cache that may have to be built.
#[derive(Clone, Debug)]
pub enum SceneSource {
    /// `count` procedural kitchens from seed 0 (the embedded default).
    Procedural { count: usize },
    /// Layout files `DIR/NAME.json` of a scene list, then `procedural` procedural kitchens.
    Layouts { dir: PathBuf, scenes: String, procedural: usize },
}

impl SceneSource {
    /// Loads or generates the scenes.
    pub fn scenes(&self) -> Result<Vec<Scene>, CacheError> {
        match self {
            SceneSource::Procedural { count } => Ok(procedural(&ProcgenConfig::default(), *count, 0)),
            SceneSource::Layouts { dir, scenes, procedural: extra } => {
                let names = parse_scene_list(scenes).map_err(|e| CacheError::Build(e.to_string()))?;
                let mut v =
                    load_layouts(dir, &names).map_err(|e| CacheError::Build(format!("layouts of {scenes:?} in {}: {e}", dir.display())))?;
                v.extend(procedural(&ProcgenConfig::default(), *extra, 0));
                Ok(v)
            }
        }
    }

    pub fn describe(&self) -> String {
        match self {
            SceneSource::Procedural { count } => format!("{count} procedural kitchens"),
            SceneSource::Layouts { dir, scenes, procedural: 0 } => format!("scenes {scenes} from {}", dir.display()),
            SceneSource::Layouts { dir, scenes, procedural } => {
                format!("scenes {scenes} from {} and {procedural} procedural kitchens", dir.display())
            }
        }
    }
}

/// Opens the cache at `path`, building it first from `source` with `params` when it does not
/// exist (`progress` sees the build; [`ensure_built`]).
/// With `stop`, a build gives up when it is raised and leaves no partial files.
pub fn open_or_build(
    path: &Path,
    params: &CacheParams,
    source: &SceneSource,
    progress: &(dyn Fn(Progress) + Sync),
    stop: Option<&AtomicBool>,
) -> Result<Cache, CacheError> {
    ensure_built(path, params, source, progress, stop)?;
    Cache::open(path)
}

/// Builds the cache at `path` from `source` with `params` unless it exists. A process that
/// finds another one building it waits for that build and builds nothing
/// (`cache::build::lock_build`).
pub fn ensure_built(
    path: &Path,
    params: &CacheParams,
    source: &SceneSource,
    progress: &(dyn Fn(Progress) + Sync),
    stop: Option<&AtomicBool>,
) -> Result<(), CacheError> {
    if path.exists() {
        return Ok(());
    }
    // Another process may be building it: wait for its lock, then look again.
    let _lock = crate::cache::build::lock_build(path)?;
    if !path.exists() {
        let scenes = source.scenes()?;
        tracing::info!("building cache {} ({}, {} scenes)", path.display(), source.describe(), scenes.len());
        crate::cache::build::build_locked(path, &scenes, params, None, progress, stop)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_lists_expand() {
        assert_eq!(parse_scene_list("28-30").unwrap(), vec!["FloorPlan28", "FloorPlan29", "FloorPlan30"]);
        assert_eq!(parse_scene_list("1, Proc0002").unwrap(), vec!["FloorPlan1", "Proc0002"]);
        assert!(parse_scene_list("5-2").is_err());
        assert!(parse_scene_list("a/b").is_err());
        assert!(parse_scene_list(" , ").is_err());
    }
}
