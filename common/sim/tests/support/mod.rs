//! Shared helpers of the integration tests: where the real kitchens are, small caches.
#![allow(dead_code)]

use essg_sim::cache::{build_cache, Cache, CacheParams};
use essg_sim::procgen::ProcgenConfig;
use essg_sim::scene::Scene;
use essg_sim::sources;
use std::path::{Path, PathBuf};

/// The shared real kitchens (CI and every developer machine have `../shared` beside the
/// checkout).
pub fn kitchens_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/ithor-kitchens/kitchens")
}

pub fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/ithor-kitchens")
}

pub fn kitchen(n: u32) -> Scene {
    let p = kitchens_dir().join(format!("FloorPlan{n}.json"));
    Scene::load(&p).unwrap_or_else(|e| panic!("the shared kitchens must be beside the checkout: {e}"))
}

/// A small, fast cache parameter set (0.25 m lattice, 8 px images).
pub fn tiny_params() -> CacheParams {
    let mut p = CacheParams::small();
    p.image_size = 8;
    p
}

pub fn build(dir: &Path, name: &str, scenes: &[Scene], params: &CacheParams) -> (PathBuf, Cache) {
    let path = dir.join(name);
    build_cache(&path, scenes, params, &|_| {}).expect("cache builds");
    let c = Cache::open(&path).expect("cache opens");
    (path, c)
}

pub fn procedural(n: usize, seed: u64) -> Vec<Scene> {
    sources::procedural(&ProcgenConfig::default(), n, seed)
}
