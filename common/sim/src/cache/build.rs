//! Building a cache: free space, visibility, relations and images for every pose of every
//! scene, the ground-truth graph per scene, written to one LMDB file.
//!
//! Poses are computed in parallel on all cores. Visibility and edges come first for the
//! whole scene (they are small and define the ground-truth edge table); images are then
//! rendered and written in chunks so memory stays bounded at the paper's 224 x 224. The
//! file is written under a temporary name and renamed into place only when complete, so an
//! interrupted build never replaces a good cache. A build holds an exclusive lock on
//! `<name>.build-lock` beside the cache (`lock_build`; the OS drops it when the process
//! dies): a second process building the same file waits for the first instead of deleting
//! its partial file (two learners started together on a missing cache did exactly that),
//! and `sources::open_or_build` then opens what the first one built.

use super::format::*;
use super::lmdb;
use crate::error::CacheError;
use crate::freespace::FreeSpace;
use crate::relations::{self, Edge};
use crate::render::{Frame, Renderer};
use crate::scene::Scene;
use crate::visibility::{Sighting, VisibilityModel};
use rayon::prelude::*;
use std::path::Path;
use std::time::Instant;

/// Per-pose RGB features computed at build time (the frozen ResNet18 of the feature
/// `backbone` implements it); the cache stores `dim()` floats per pose.
pub trait FeatureExtractor {
    fn dim(&self) -> usize;
    /// Where the weights came from, recorded in the cache's metadata.
    fn source(&self) -> String;
    /// Features of `n` RGB images (`n * size * size * 3` bytes, HWC), `n * dim()` floats.
    fn features(&self, rgb: &[u8], n: usize, size: usize) -> Result<Vec<f32>, Box<dyn std::error::Error + Send + Sync>>;
}

/// Progress of a build, reported to the caller's callback.
#[derive(Clone, Debug)]
pub enum Progress {
    /// A scene starts: its index, name and number of poses.
    Scene { index: usize, name: String, poses: usize },
    /// `n` more poses of the current scene are done.
    Poses(usize),
}

const CHUNK: usize = 1024;

/// The visibility, edges and ground truth of one scene, before images.
pub struct SceneViews {
    pub space: FreeSpace,
    pub model: VisibilityModel,
    pub sightings: Vec<Vec<Sighting>>,
    pub edges: Vec<Vec<Edge>>,
    pub gt_nodes: Vec<u32>,
    pub gt_edges: Vec<Edge>,
}

/// Computes free space, per-pose visibility and edges, and the ground-truth graph.
pub fn scene_views(scene: &Scene, params: &CacheParams, progress: &(dyn Fn(Progress) + Sync)) -> Result<SceneViews, CacheError> {
    scene_views_in(scene, FreeSpace::build(scene, &params.lattice), params, progress)
}

/// [`scene_views`] over an already derived free space.
fn scene_views_in(
    scene: &Scene,
    space: FreeSpace,
    params: &CacheParams,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<SceneViews, CacheError> {
    if space.num_positions() == 0 {
        return Err(CacheError::Build(format!("{}: no free lattice position (resolution {} m)", scene.name, params.lattice.resolution)));
    }
    let model = VisibilityModel::new(scene, &space, &params.view);
    let h = space.headings as usize;
    let n = space.num_poses();
    let views: Vec<(Vec<Sighting>, Vec<Edge>)> = (0..n)
        .into_par_iter()
        .with_min_len(64)
        .map(|k| {
            let (x, z) = space.position_xz((k / h) as u32);
            let cam = model.camera(x, z, space.heading_deg((k % h) as u16), params.view.horizon);
            let s = model.visible(&cam);
            let ids: Vec<u32> = s.iter().map(|v| v.object).collect();
            let e = relations::extract(scene, &ids);
            if k % 256 == 255 {
                progress(Progress::Poses(128));
            }
            (s, e)
        })
        .collect();
    let (sightings, edges): (Vec<_>, Vec<_>) = views.into_iter().unzip();
    let mut gt_nodes: Vec<u32> = sightings.iter().flatten().map(|s| s.object).collect();
    gt_nodes.sort_unstable();
    gt_nodes.dedup();
    let mut gt_edges: Vec<Edge> = edges.iter().flatten().copied().collect();
    gt_edges.sort_unstable_by_key(|&(s, d, r)| (s, d, r as u8));
    gt_edges.dedup();
    Ok(SceneViews { space, model, sightings, edges, gt_nodes, gt_edges })
}

/// Builds a cache of `scenes` at `path`. An existing file there is replaced only when the
/// new one is complete.
pub fn build_cache(
    path: &Path,
    scenes: &[Scene],
    params: &CacheParams,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<CacheMeta, CacheError> {
    build_cache_with(path, scenes, params, None, progress, None)
}

/// [`build_cache`] with frozen-backbone features per pose when a backbone is given; with
/// `stop`, the build gives up when it is raised (checked before each scene and after each
/// chunk of poses) and removes its partial files: a stopped build leaves nothing.
pub fn build_cache_with(
    path: &Path,
    scenes: &[Scene],
    params: &CacheParams,
    backbone: Option<&dyn FeatureExtractor>,
    progress: &(dyn Fn(Progress) + Sync),
    stop: Option<&std::sync::atomic::AtomicBool>,
) -> Result<CacheMeta, CacheError> {
    let _lock = lock_build(path)?;
    build_locked(path, scenes, params, backbone, progress, stop)
}

/// Takes the exclusive build lock of cache `path`, waiting while another process holds it;
/// the lock lasts as long as the returned file is open.
pub fn lock_build(path: &Path) -> Result<std::fs::File, CacheError> {
    let file = path.with_extension("build-lock");
    let err = |what: &str, e: std::io::Error| CacheError::Open { file: file.clone(), message: format!("{what} the build lock: {e}") };
    // A cache in a folder that does not exist yet (a fresh clone has no `runs/`): make it.
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| err(&format!("creating the folder {} for", dir.display()), e))?;
    }
    let f = std::fs::OpenOptions::new().create(true).truncate(false).write(true).open(&file).map_err(|e| err("creating", e))?;
    match f.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            tracing::info!("{}: another process is building this cache; waiting for it", path.display());
            f.lock().map_err(|e| err("waiting for", e))?;
        }
        Err(std::fs::TryLockError::Error(e)) => return Err(err("taking", e)),
    }
    Ok(f)
}

/// [`build_cache_with`] under the build lock, which the caller holds (`lock_build`).
pub(crate) fn build_locked(
    path: &Path,
    scenes: &[Scene],
    params: &CacheParams,
    backbone: Option<&dyn FeatureExtractor>,
    progress: &(dyn Fn(Progress) + Sync),
    stop: Option<&std::sync::atomic::AtomicBool>,
) -> Result<CacheMeta, CacheError> {
    params.validate().map_err(|e| CacheError::Build(e.to_string()))?;
    if backbone.is_some() && !(params.stores_rgb() && params.image_size >= 32) {
        return Err(CacheError::Build("backbone features need RGB images of at least 32 px (image_size, rgb)".into()));
    }
    if scenes.is_empty() {
        return Err(CacheError::Build("no scenes to build".into()));
    }
    if scenes.len() > u16::MAX as usize {
        return Err(CacheError::Build(format!("{} scenes, at most {} fit one cache", scenes.len(), u16::MAX)));
    }
    let mut names = std::collections::HashSet::new();
    for s in scenes {
        if !names.insert(&s.name) {
            return Err(CacheError::Build(format!("scene name {} appears twice", s.name)));
        }
        if s.objects.len() > u16::MAX as usize {
            return Err(CacheError::Build(format!("{}: {} objects, at most {} fit a pose record", s.name, s.objects.len(), u16::MAX)));
        }
    }
    let partial = path.with_extension("partial");
    lmdb::remove_files(&partial);
    let env = lmdb::create(&partial)?;
    let mut summaries = Vec::new();
    let size = params.image_size;
    let fdim = backbone.map_or(0, |b| b.dim());
    let stopped = || stop.is_some_and(|s| s.load(std::sync::atomic::Ordering::SeqCst));
    let give_up = |env: heed::Env| {
        drop(env);
        lmdb::remove_files(&partial);
        CacheError::Build(format!("stopped by a signal; the partial cache {} was removed", partial.display()))
    };
    for (si, scene) in scenes.iter().enumerate() {
        if stopped() {
            return Err(give_up(env));
        }
        let t0 = Instant::now();
        let space = FreeSpace::build(scene, &params.lattice);
        progress(Progress::Scene { index: si, name: scene.name.clone(), poses: space.num_poses() });
        let views = scene_views_in(scene, space, params, &|p| progress(p))?;
        let model = &views.model;
        let renderer = Renderer::new(scene, model, &views.space);
        let h = views.space.headings as usize;
        let n = views.space.num_poses();
        let record = SceneRecord {
            scene: scene.clone(),
            space: views.space.clone(),
            gt_nodes: views.gt_nodes.clone(),
            gt_edges: views.gt_edges.clone(),
        };
        let bytes =
            rmp_serde::to_vec_named(&record).map_err(|e| CacheError::Build(format!("{}: encoding the scene record: {e}", scene.name)))?;
        lmdb::put_scene(&env, &partial, si as u16, &bytes)?;
        for start in (0..n).step_by(CHUNK) {
            let end = (start + CHUNK).min(n);
            let frames: Vec<Option<Frame>> = (start..end)
                .into_par_iter()
                .map(|k| {
                    (size > 0).then(|| {
                        let (x, z) = views.space.position_xz((k / h) as u32);
                        let cam = model.camera(x, z, views.space.heading_deg((k % h) as u16), params.view.horizon);
                        renderer.render(&cam, size, size)
                    })
                })
                .collect();
            let features: Option<Vec<f32>> = match backbone {
                Some(b) => {
                    let mut all = Vec::with_capacity(frames.len() * b.dim());
                    for batch in frames.chunks(64) {
                        let rgb: Vec<u8> = batch.iter().flat_map(|f| f.as_ref().map(|f| f.rgb.clone()).unwrap_or_default()).collect();
                        all.extend(
                            b.features(&rgb, batch.len(), size as usize).map_err(|e| CacheError::Build(format!("{}: {e}", scene.name)))?,
                        );
                    }
                    Some(all)
                }
                None => None,
            };
            let records: Vec<Vec<u8>> = (start..end)
                .into_par_iter()
                .map(|k| {
                    let edge_ids: Vec<u32> = views.edges[k]
                        .iter()
                        .map(|e| views.gt_edges.binary_search_by_key(&(e.0, e.1, e.2 as u8), |g| (g.0, g.1, g.2 as u8)).unwrap_or(0) as u32)
                        .collect();
                    let frame = frames[k - start].as_ref();
                    let feat = features.as_ref().map(|f| &f[(k - start) * fdim..(k - start + 1) * fdim]);
                    encode_pose(
                        &views.sightings[k],
                        &edge_ids,
                        size,
                        frame.filter(|_| params.depth).map(|f| &f.depth_mm[..]),
                        frame.filter(|_| params.rgb).map(|f| &f.rgb[..]),
                        feat,
                        params.compress_images,
                    )
                })
                .collect();
            lmdb::put_poses(&env, &partial, si as u16, start as u32, &records)?;
            progress(Progress::Poses((end - start) / 2));
            if stopped() {
                return Err(give_up(env));
            }
        }
        summaries.push(SceneSummary {
            name: scene.name.clone(),
            objects: scene.objects.len(),
            positions: views.space.num_positions(),
            poses: n,
            gt_nodes: views.gt_nodes.len(),
            gt_edges: views.gt_edges.len(),
            free_area_m2: views.space.free_area(),
            build_seconds: t0.elapsed().as_secs_f32(),
            notes: scene.notes.clone(),
        });
    }
    let content_hash = lmdb::content_hash(&env, &partial)?;
    let meta = CacheMeta {
        format_version: FORMAT_VERSION,
        content_hash,
        params: params.clone(),
        scenes: summaries,
        feature_dim: backbone.map_or(0, |b| b.dim() as u32),
        backbone: backbone.map(|b| b.source()),
        builder: format!("essg-sim {}", env!("CARGO_PKG_VERSION")),
    };
    lmdb::put_meta(&env, &partial, &meta)?;
    lmdb::finish(env, &partial, path)?;
    Ok(meta)
}
