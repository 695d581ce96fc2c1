//! What a view of a scene can show and what each part of it is worth to an explorer: the
//! explorer's frontier (`policy::Oracle::explorer`) and the per-motion inputs' unseen view
//! (`affordance`) both read it, so that a student given the latter can follow the former.
//!
//! The scene is a grid of `cell`-metre cells (the egocentric map's) over its reachable
//! positions plus the view distance. A view from a pose covers the cells of its 90-degree
//! cone of `view_distance` (`ego::in_view`, no occlusion). Cells fall in three classes, read
//! from the reachable lattice alone (no object is looked at):
//! - floor: a cell that holds a reachable position; shown by any view that covers it, worth
//!   `floor_worth` of an edge cell (`[env.ego]`, 1 by default);
//! - edge: a cell without one, but within `EDGE_CELLS` cells of one: the counters, cabinets
//!   and furniture fronts that line the floor, where a kitchen's objects are. Its outward
//!   normal points toward the nearby floor, and a view shows it only from in front: when the
//!   direction from the cell to the viewer lies within 60 degrees of that normal
//!   (`FACE_COS`). Drawers and stove knobs are visible only from in front of their face, and
//!   low drawers only from afar: a side view of a counter shows none of them;
//! - deep: farther from the floor (walls, the inside of large furniture, outside the room),
//!   shown by any view, worth `deep_worth` of an edge cell (`DEEP_VALUE` by default).
//!
//! Before, every cell of the grid was shown by any view that covered it and was worth the
//! same. On the training kitchens FloorPlan1-27 (10 episodes each, `essg-eval --heldout
//! 1-27 --policy explorer`) that explorer reached Node Recall 0.908 in 40 steps, this one
//! 0.928 (on the held-out FloorPlan28-30, 30 episodes each: 0.882 and 0.913). The constants
//! were chosen on the training kitchens with a prototype that also held the deep cells next
//! to the edges to the facing rule (0.931 there): edges of 1 / 2 / 3 cells gave 0.915 /
//! 0.931 / 0.934, without the facing rule 0.915, deep cells worth 0.05 / 0.2 0.925 / 0.929,
//! deep cells worth nothing 0.868 (and the explorer stopped after 31 steps). Of the
//! ground-truth nodes the earlier explorer missed on the held-out kitchens after 40 steps, all
//! but one of 749 had never been seen, most of them drawers that 3-26 of a scene's poses see.
//!
//! Floor cells hold no objects: of the ground-truth nodes an explorer has seen, all but about
//! 1 % are discovered at once (one view within about 1.5 m lifts most objects above tau), so
//! Node Recall is the fraction of objects that a view has shown, and a view that shows floor
//! shows nothing to find. With `floor_worth = 0` and `deep_worth = 0.05` (chosen on
//! FloorPlan1-27, 10 episodes each, `essg-eval --config F` with `[env] max_steps` and
//! `[env.ego] floor_worth`, `deep_worth`) the explorer reached Node Recall 0.885 after 25 steps and 0.943 after
//! 40 there, against 0.862 and 0.928 with the defaults; held out (FloorPlan28-30, 30
//! episodes each) 0.867 and 0.912 against 0.816 and 0.913: the objects are found sooner, not
//! more of them in the end (README, "The frontier's worths").
//!
//! With `[env.ego] sight_nested` the `sight` bands nest (`Shown`): a view from a band shows
//! what a nearer band shows and more, so a cell keeps the largest share any view has shown
//! of it and near views of a counter never add up to the far view its low drawers need
//! (held out, the two-step explorer's bound within a mean of 25 steps: 0.938 against 0.933;
//! level on the training kitchens; README, "Nested sight bands, and the explorer's own Stop").
//!
//! With `[env.ego] near_worth` an episode's memory (`Shown`) also raises the worth of the
//! unseen cells around each object its graph has seen (`Shown::note`): kitchens keep their
//! objects together, and unlike the lattice's shape this carries over (the held-out
//! two-step explorer after 25 steps: 0.901 instead of 0.867 with the `sight` bands; README,
//! "Seen objects and the frontier"). With `[env.ego] near_scenes` what each object adds is
//! weighed by its kind, learnt from those scenes' labels (`prior::NearPrior`: stove knobs
//! come in rows, a fridge stands alone; README, "The kinds of seen objects").
//!
//! `Shown::edge_left` sums what the edge cells still hold that some pose can show, the
//! explorer's worth-left Stop rule (`policy::StopRule::left`).
//!
//! Speed: what each pose's view shows is counted once per scene (`PoseSights`, on first use),
//! and an episode's memory keeps each cell's worth times its share still unshown, so the
//! worth of a view is one product per cell it shows; both give the sums counted from the
//! cone to the last bit (the tests below).

use crate::ego_config::EgoConfig;
use crate::env::EnvScene;
use crate::geom::{cell_key, in_view};

/// The default worths of a floor and a deep cell, against 1 for an edge cell
/// (`[env.ego] floor_worth`, `deep_worth`).
pub use crate::ego_config::{DEEP_VALUE, FLOOR_VALUE};

/// How far (in cells, Chebyshev) a non-floor cell may lie from the floor to be an edge.
pub const EDGE_CELLS: i32 = 2;
/// The least cosine between an edge cell's outward normal and the direction to a viewer
/// that shows it (60 degrees).
pub const FACE_COS: f32 = 0.5;
/// The radius (cells) over which the floor cells around an edge cell give its normal.
const NORMAL_CELLS: i32 = 3;

/// One scene's cells, their classes, and the cones of its headings.
#[derive(Clone, Debug)]
pub struct SceneView {
    cell: f32,
    /// Per heading: the cell offsets a view from a cell's centre covers, each with the
    /// share of what the cell holds that the view shows (its distance's `sight` band).
    cones: Vec<Vec<((i32, i32), f32)>>,
    /// Grid origin (cell indices) and size.
    origin: (i32, i32),
    size: (i32, i32),
    /// Per cell: its worth while unseen.
    value: Vec<f32>,
    /// Per cell: the outward normal of an edge cell, `None` for floor and deep cells.
    normal: Vec<Option<(f32, f32)>>,
    /// `[env.ego] near_worth` and `near_cells`: what a seen object adds to the worth of the
    /// cells around its own (`Shown::note`; 0: nothing).
    near: (f32, i32),
    /// Per object kind, its weight of `near` (`prior::NearPrior`, `[env.ego] near_scenes`;
    /// empty: 1 for every kind).
    near_kinds: Vec<f32>,
    /// `[env.ego] sight_nested`: a cell keeps the largest share any view has shown of it
    /// (`Shown`), instead of each view showing its share of what is still unshown.
    nested: bool,
    /// What each pose's view shows, counted once per scene on first use (`PoseSights`).
    table: std::sync::OnceLock<Option<PoseSights>>,
    /// Per cell, the largest share any pose's view shows of it (`Shown::edge_left`, counted
    /// on first use).
    reachable: std::sync::OnceLock<Vec<f32>>,
}

/// Per pose of a scene (`EnvScene::pose`), the cells its view shows and the share of each:
/// [`SceneView::sights`] read from a table instead of the cone, the grid bounds and the facing
/// rule, in the cone's order, so every sum over a view is the same to the last bit. Each
/// entry packs the cell's grid index (low 24 bits) with the index of its share in `shares`
/// (high 8 bits): 4 bytes per cell shown, about 0.4 MB per kitchen of the `small` cache (the
/// `motion_inputs` bench's peak memory over the 30 real kitchens: 77 MB, 66 MB without it).
#[derive(Clone, Debug)]
struct PoseSights {
    offsets: Vec<u32>,
    entries: Vec<u32>,
    shares: Vec<f32>,
}

impl PoseSights {
    /// The table of `view` over the poses of `s`; `None` where it cannot be packed (a grid
    /// of 2^24 cells or more, more than 256 distinct shares, more than 2^32 entries): the
    /// views are then counted from the cone each time.
    fn build(view: &SceneView, s: &EnvScene) -> Option<PoseSights> {
        if view.len() >= 1 << 24 {
            return None;
        }
        let poses = s.space.num_poses();
        let mut t = PoseSights { offsets: Vec::with_capacity(poses + 1), entries: Vec::new(), shares: Vec::new() };
        t.offsets.push(0);
        for pos in 0..s.space.num_positions() as u32 {
            for h in 0..s.space.headings {
                debug_assert_eq!(s.pose(pos, h) as usize + 1, t.offsets.len());
                for (k, p) in view.sights_counted(s, pos, h) {
                    let i = match t.shares.iter().position(|&x| x.to_bits() == p.to_bits()) {
                        Some(i) => i,
                        None if t.shares.len() < 256 => {
                            t.shares.push(p);
                            t.shares.len() - 1
                        }
                        None => return None,
                    };
                    t.entries.push(k as u32 | (i as u32) << 24);
                }
                t.offsets.push(u32::try_from(t.entries.len()).ok()?);
            }
        }
        t.entries.shrink_to_fit();
        Some(t)
    }

    fn of(&self, pose: u32) -> impl Iterator<Item = (usize, f32)> + '_ {
        let (a, b) = (self.offsets[pose as usize] as usize, self.offsets[pose as usize + 1] as usize);
        self.entries[a..b].iter().map(|&e| ((e & 0xff_ffff) as usize, self.shares[(e >> 24) as usize]))
    }
}

impl SceneView {
    /// The grid of scene `s` for the cells, views and worths of `cfg` (`cell`, `view_distance`,
    /// `floor_worth`, `deep_worth`).
    pub fn new(s: &EnvScene, cfg: &EgoConfig) -> SceneView {
        let (cell, view) = (cfg.cell, cfg.view_distance);
        let r = (view / cell).ceil() as i32;
        let keys: Vec<(i32, i32)> = (0..s.space.num_positions() as u32)
            .map(|p| {
                let (x, z) = s.space.position_xz(p);
                cell_key(cell, x, z)
            })
            .collect();
        let (mut lo, mut hi) = ((i32::MAX, i32::MAX), (i32::MIN, i32::MIN));
        for &(i, j) in &keys {
            lo = (lo.0.min(i - r), lo.1.min(j - r));
            hi = (hi.0.max(i + r), hi.1.max(j + r));
        }
        let size = ((hi.0 - lo.0 + 1).max(0), (hi.1 - lo.1 + 1).max(0));
        let mut v = SceneView {
            cell,
            cones: view_cones(s, cell, view, &cfg.sight),
            origin: lo,
            size,
            value: Vec::new(),
            normal: Vec::new(),
            near: (cfg.near_worth, cfg.near_cells as i32),
            near_kinds: Vec::new(),
            nested: cfg.sight_nested,
            table: std::sync::OnceLock::new(),
            reachable: std::sync::OnceLock::new(),
        };
        let n = (size.0 * size.1) as usize;
        let mut floor = vec![false; n];
        for &k in &keys {
            if let Some(k) = v.index(k) {
                floor[k] = true;
            }
        }
        let is_floor = |a: i32, b: i32| a >= 0 && b >= 0 && a < size.0 && b < size.1 && floor[(a * size.1 + b) as usize];
        v.value = vec![cfg.deep_worth; n];
        v.normal = vec![None; n];
        for a in 0..size.0 {
            for b in 0..size.1 {
                let k = (a * size.1 + b) as usize;
                if floor[k] {
                    v.value[k] = cfg.floor_worth;
                    continue;
                }
                // Within EDGE_CELLS (Chebyshev) of the floor.
                if !(-EDGE_CELLS..=EDGE_CELLS).any(|da| (-EDGE_CELLS..=EDGE_CELLS).any(|db| is_floor(a + da, b + db))) {
                    continue;
                }
                // Toward the floor around it, nearer cells weighing more (1 / d).
                let (mut nx, mut nz) = (0.0f32, 0.0f32);
                for da in -NORMAL_CELLS..=NORMAL_CELLS {
                    for db in -NORMAL_CELLS..=NORMAL_CELLS {
                        if is_floor(a + da, b + db) {
                            let d2 = (da * da + db * db) as f32;
                            nx += da as f32 / d2;
                            nz += db as f32 / d2;
                        }
                    }
                }
                let len = (nx * nx + nz * nz).sqrt();
                v.value[k] = 1.0;
                // Floor all around (a pillar's cell): shown from any side.
                v.normal[k] = (len > 1e-6).then(|| (nx / len, nz / len));
            }
        }
        v
    }

    /// The grid index of world cell `(i, j)`, if it lies on the grid.
    pub fn index(&self, (i, j): (i32, i32)) -> Option<usize> {
        let (a, b) = (i - self.origin.0, j - self.origin.1);
        (a >= 0 && b >= 0 && a < self.size.0 && b < self.size.1).then(|| (a * self.size.1 + b) as usize)
    }

    /// The grid index of the cell that holds world point `(x, z)`, if it lies on the grid.
    pub fn cell_at(&self, x: f32, z: f32) -> Option<usize> {
        self.index(self.key_at(x, z))
    }

    /// The world cell (`ego::cell_key`) that holds world point `(x, z)`.
    pub fn key_at(&self, x: f32, z: f32) -> (i32, i32) {
        cell_key(self.cell, x, z)
    }

    /// The cell size, metres.
    pub fn cell(&self) -> f32 {
        self.cell
    }

    /// What a seen object adds around it weighed by its kind (per kind, its weight:
    /// `prior::NearPrior::weights`) instead of the same for every kind.
    pub fn apply_near(&mut self, weights: &[f32]) {
        self.near_kinds = weights.to_vec();
    }

    /// The weight of `near_worth` for a seen object of kind `kind` (1 without a near prior
    /// and for a kind it never saw).
    pub fn near_weight(&self, kind: u16) -> f32 {
        self.near_kinds.get(kind as usize).copied().unwrap_or(1.0)
    }

    /// The number of grid cells.
    pub fn len(&self) -> usize {
        self.value.len()
    }

    pub fn is_empty(&self) -> bool {
        self.value.is_empty()
    }

    /// The world cell (`ego::cell_key`) of grid cell `k`.
    pub fn cell_of(&self, k: usize) -> (i32, i32) {
        let k = k as i32;
        (self.origin.0 + k / self.size.1, self.origin.1 + k % self.size.1)
    }

    /// The outward normal of edge cell `k` (unit, toward the floor), `None` for floor and
    /// deep cells (and an edge cell with floor all around).
    pub fn normal(&self, k: usize) -> Option<(f32, f32)> {
        self.normal[k]
    }

    /// The worth of cell `k` while unseen.
    pub fn value(&self, k: usize) -> f32 {
        self.value[k]
    }

    /// Every cell's worth set to the number of ground-truth nodes of `s` whose box centre
    /// lies in it: the frontier of an explorer told where the objects are. A diagnostic of
    /// `essg-eval --frontier-labels` (the most a prior of where objects are could give a
    /// frontier that shows cells as this one does); it reads the labels of the scene itself.
    pub fn apply_labels(&mut self, s: &EnvScene) {
        let mut value = vec![0.0; self.value.len()];
        for (_, k) in self.node_cells(s) {
            value[k] += 1.0;
        }
        self.value = value;
    }

    /// Each ground-truth node of `s` whose box centre lies on the grid, with its cell (the
    /// labels `apply_labels` reads).
    pub fn node_cells<'a>(&'a self, s: &'a EnvScene) -> impl Iterator<Item = (u32, usize)> + 'a {
        s.gt_nodes.iter().filter_map(move |&o| {
            let c = s.objects[o as usize].1;
            self.cell_at(c[0], c[2]).map(|k| (o, k))
        })
    }

    /// The size of the cone of heading `h` (its cells, on the grid or not).
    pub fn cone_len(&self, h: u16) -> usize {
        self.cones[h as usize].len()
    }

    /// The grid cells the view from `(pos, h)` shows.
    pub fn shown<'a>(&'a self, s: &EnvScene, pos: u32, h: u16) -> impl Iterator<Item = usize> + 'a {
        self.sights(s, pos, h).map(|(k, _)| k)
    }

    /// The grid cells the view from `(pos, h)` shows, each with the share of what it holds
    /// that the view shows (1 at every distance without `[env.ego] sight`), from the table of
    /// the scene's poses (built on the first call; `s` must be the scene of this grid).
    pub fn sights<'a>(&'a self, s: &EnvScene, pos: u32, h: u16) -> impl Iterator<Item = (usize, f32)> + 'a {
        let pose = s.pose(pos, h);
        let table = self.table.get_or_init(|| PoseSights::build(self, s)).as_ref();
        let (from_table, counted) = match table {
            Some(t) => (Some(t.of(pose)), None),
            None => (None, Some(self.sights_counted(s, pos, h))),
        };
        from_table.into_iter().flatten().chain(counted.into_iter().flatten())
    }

    /// [`SceneView::sights`] counted from the cone, the grid's bounds and the facing rule.
    fn sights_counted<'a>(&'a self, s: &EnvScene, pos: u32, h: u16) -> impl Iterator<Item = (usize, f32)> + 'a {
        let (x, z) = s.space.position_xz(pos);
        let (i, j) = cell_key(self.cell, x, z);
        self.cones[h as usize].iter().filter_map(move |&((di, dj), share)| {
            let k = self.index((i + di, j + dj))?;
            match self.normal[k] {
                None => Some((k, share)),
                Some((nx, nz)) => {
                    let d = ((di * di + dj * dj) as f32).sqrt();
                    (d > 0.0 && (-(di as f32) * nx - dj as f32 * nz) / d >= FACE_COS).then_some((k, share))
                }
            }
        })
    }
}

/// An episode's memory of the cells of a scene's grid its views have shown: the explorer's
/// and the egocentric memory's (`ego::EgoMemory`, for the per-motion inputs). Per cell, the
/// share of what it holds that no view has shown yet: 1 before any view, and each view
/// that shows a cell with share `p` multiplies it by `1 - p` (without `[env.ego] sight`
/// every share is 1, so a cell is either unshown or shown). With `[env.ego] sight_nested`
/// a view of share `p` lowers it to `1 - p` at most (the largest share shown is kept), and
/// is worth only what `p` exceeds the share already shown by.
///
/// With `[env.ego] near_worth` it also keeps, per cell, what the objects the episode has
/// seen add to the cell's worth (`note`). That part is not stored: it follows from the
/// episode's graph, and `Env::restore` notes it again.
#[derive(Clone, Debug, Default, serde::Deserialize)]
#[serde(from = "StoredShown")]
pub struct Shown {
    unshown: Vec<f32>,
    /// Per cell, the share of its worth that seen objects nearby add (empty: none).
    near: Vec<f32>,
    /// The graph's count of seen objects when `near` was counted: until it grows, a view
    /// that shows no new object leaves `near` as it is.
    noted: u32,
    /// Per cell, its worth times its share still unshown, the product `unseen_worth` sums
    /// (kept by `show` and `note`; empty until one of them has run on this grid, and then
    /// counted per cell); with nested sight its worth alone.
    left: Vec<f32>,
}

/// The memory itself: `left` only caches what the rest gives.
impl PartialEq for Shown {
    fn eq(&self, o: &Shown) -> bool {
        self.unshown == o.unshown && self.near == o.near && self.noted == o.noted
    }
}

/// Stored as the shares alone, as before `near_worth`.
impl serde::Serialize for Shown {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.unshown.serialize(s)
    }
}

/// A stored [`Shown`]: the shares kept now, or the flags (shown or not) that the states
/// saved before `[env.ego] sight` hold, so that their runs still resume.
#[derive(serde::Deserialize)]
#[serde(untagged)]
enum StoredShown {
    Shares(Vec<f32>),
    Flags(Vec<bool>),
}

impl From<StoredShown> for Shown {
    fn from(s: StoredShown) -> Shown {
        match s {
            StoredShown::Shares(v) => Shown { unshown: v, ..Shown::default() },
            StoredShown::Flags(v) => {
                Shown { unshown: v.into_iter().map(|shown| if shown { 0.0 } else { 1.0 }).collect(), ..Shown::default() }
            }
        }
    }
}

impl Shown {
    pub fn clear(&mut self) {
        self.unshown.clear();
        self.near.clear();
        self.noted = 0;
        self.left.clear();
    }

    /// Whether a view has shown cell `k` (any share of it).
    pub fn contains(&self, k: usize) -> bool {
        self.unshown(k) < 1.0
    }

    /// The share of what cell `k` holds that no view has shown yet.
    pub fn unshown(&self, k: usize) -> f32 {
        self.unshown.get(k).copied().unwrap_or(1.0)
    }

    /// Records what the view from `(pos, h)` shows of `view`, the grid of scene `s`.
    pub fn show(&mut self, view: &SceneView, s: &EnvScene, pos: u32, h: u16) {
        if self.unshown.len() != view.len() {
            self.unshown = vec![1.0; view.len()];
        }
        let keep = self.left.len() == view.len();
        for (k, p) in view.sights(s, pos, h) {
            if view.nested {
                self.unshown[k] = self.unshown[k].min(1.0 - p);
            } else {
                self.unshown[k] *= 1.0 - p;
            }
            if keep {
                self.left[k] = self.kept(view, k);
            }
        }
        if !keep {
            self.count_left(view);
        }
    }

    /// Counts `left` afresh for every cell of `view`.
    fn count_left(&mut self, view: &SceneView) {
        let left: Vec<f32> = (0..view.len()).map(|k| self.kept(view, k)).collect();
        self.left = left;
    }

    /// What `left` keeps of cell `k`: its worth times its share unshown, with nested sight
    /// its worth alone (what a view adds then depends on the view's share, `new_share`).
    fn kept(&self, view: &SceneView, k: usize) -> f32 {
        if view.nested {
            self.worth(view, k)
        } else {
            self.worth(view, k) * self.unshown(k)
        }
    }

    /// The share of cell `k` that a view showing share `p` of it adds with nested sight: what
    /// `p` exceeds the largest share shown so far by.
    fn new_share(&self, k: usize, p: f32) -> f32 {
        (p - (1.0 - self.unshown(k))).max(0.0)
    }

    /// Notes the objects graph `g` has seen (any visibility, ground-truth node or not: what
    /// the agent has seen, not what it should find): each adds `near_worth` (times its kind's
    /// weight, `SceneView::near_weight`) to the share of worth of the cells within
    /// `near_cells` of its box centre's cell. Recounted from the
    /// graph when it has seen a new object since the last count (an episode's graph only
    /// grows, and `clear` starts the count again); nothing when `near_worth` is 0.
    pub fn note(&mut self, view: &SceneView, s: &EnvScene, g: &crate::graph::GlobalGraph) {
        let (w, r) = view.near;
        if w <= 0.0 || (!self.near.is_empty() && self.noted == g.n_seen) {
            return;
        }
        self.noted = g.n_seen;
        self.near.clear();
        self.near.resize(view.len(), 0.0);
        for (o, _) in g.nodes() {
            let (kind, c) = s.objects[o as usize];
            let (i, j) = view.key_at(c[0], c[2]);
            let add = w * view.near_weight(kind);
            for di in -r..=r {
                for dj in -r..=r {
                    if let Some(k) = view.index((i + di, j + dj)) {
                        self.near[k] += add;
                    }
                }
            }
        }
        self.count_left(view);
    }

    /// The worth of unseen cell `k` of `view` with what seen objects nearby add to it.
    fn worth(&self, view: &SceneView, k: usize) -> f32 {
        view.value(k) * (1.0 + self.near.get(k).copied().unwrap_or(0.0))
    }

    /// The worth the edge cells of `view` still hold that some pose of scene `s` can show:
    /// per edge cell its worth (with what seen objects nearby add) times what the largest
    /// share any pose's view shows of it exceeds the share shown so far by (without nested
    /// sight, times its share unshown where some pose shows it at all). It falls to 0 as the
    /// views cover every edge a pose can see, where the worth summed over all cells keeps
    /// what no view can show.
    pub fn edge_left(&self, view: &SceneView, s: &EnvScene) -> f32 {
        let best = view.reachable.get_or_init(|| {
            let mut best = vec![0.0f32; view.len()];
            for pos in 0..s.space.num_positions() as u32 {
                for h in 0..s.space.headings {
                    for (k, p) in view.sights(s, pos, h) {
                        best[k] = best[k].max(p);
                    }
                }
            }
            best
        });
        let share = |k: usize| match view.nested {
            true => (best[k] - (1.0 - self.unshown(k))).max(0.0),
            false if best[k] > 0.0 => self.unshown(k),
            false => 0.0,
        };
        (0..view.len()).filter(|&k| view.normal(k).is_some()).map(|k| self.worth(view, k) * share(k)).sum()
    }

    /// The worth of what the view from `(pos, h)` would show that no view has shown yet:
    /// per cell its worth (with what seen objects nearby add, `note`), times its share still
    /// unshown, times the share the view shows; with nested sight, times what the view's
    /// share exceeds the share already shown by.
    pub fn unseen_worth(&self, view: &SceneView, s: &EnvScene, pos: u32, h: u16) -> f32 {
        if view.nested {
            // `left` keeps each cell's worth itself (`kept`): read it where it is counted.
            let kept = self.left.len() == view.len();
            return view.sights(s, pos, h).map(|(k, p)| if kept { self.left[k] } else { self.worth(view, k) } * self.new_share(k, p)).sum();
        }
        if self.left.len() == view.len() {
            // The same products, summed in the same order.
            view.sights(s, pos, h).map(|(k, p)| self.left[k] * p).sum()
        } else {
            view.sights(s, pos, h).map(|(k, p)| self.worth(view, k) * self.unshown(k) * p).sum()
        }
    }
}

/// The share of a cell's content that a view shows at distance `d` metres, for the bands of
/// `sight` over the view distance `view` (1 without bands).
pub fn sight_share(sight: &[f32], view: f32, d: f32) -> f32 {
    if sight.is_empty() {
        return 1.0;
    }
    let band = ((d / view * sight.len() as f32) as usize).min(sight.len() - 1);
    sight[band]
}

/// Per heading of the scene: the cell offsets a view from a cell's centre covers (`in_view`
/// within `view` metres), with the share it shows of each (`sight_share`).
fn view_cones(s: &EnvScene, cell: f32, view: f32, sight: &[f32]) -> Vec<Vec<((i32, i32), f32)>> {
    let r = (view / cell).ceil() as i32;
    (0..s.space.headings)
        .map(|h| {
            let deg = s.space.heading_deg(h);
            let mut v = Vec::new();
            for di in -r..=r {
                for dj in -r..=r {
                    let (dx, dz) = (di as f32 * cell, dj as f32 * cell);
                    if in_view(deg, dx, dz, view) {
                        v.push(((di, dj), sight_share(sight, view, (dx * dx + dz * dz).sqrt())));
                    }
                }
            }
            v
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use crate::actions::ActionSpace;
    use crate::ego_config::EgoConfig;
    use crate::env::EnvConfig;
    use crate::plan::policy::{Oracle, EXPLORER_FRONTIER};
    use crate::plan::world::{EgoEnv, EgoWorld};

    /// The table of each pose's view gives the cells and shares the cone, the grid's bounds
    /// and the facing rule give, in the same order, for the `sight` bands, alone and with
    /// the kinds' near weights; and along the
    /// explorer's episodes the worth of a view summed from the kept products is the one
    /// counted from the memory's shares and worths, to the last bit, also for a memory
    /// restored from its stored form (which has no kept products until its next view).
    #[test]
    fn the_views_table_and_the_kept_worths_give_the_counted_sums_to_the_last_bit() {
        let bands = EgoConfig {
            enabled: true,
            motions: true,
            floor_worth: 0.0,
            deep_worth: 0.05,
            sight: vec![0.32, 0.72, 0.91],
            near_worth: 2.0,
            near_cells: 2,
            ..EgoConfig::default()
        };
        let learnt = EgoConfig { near_scenes: "2".into(), ..bands.clone() };
        for ego in [bands, learnt] {
            let (_dir, w) =
                crate::test_world::real_kitchens(&[2, 28], EnvConfig { action_space: ActionSpace::Mh, ego, ..EnvConfig::default() });
            let w = EgoWorld::new(w).unwrap();
            for (scene, s) in w.scenes.iter().enumerate() {
                let view = &w.views[scene];
                let mut cells = 0;
                for pos in 0..s.space.num_positions() as u32 {
                    for h in 0..s.space.headings {
                        let table: Vec<(usize, u32)> = view.sights(s, pos, h).map(|(k, p)| (k, p.to_bits())).collect();
                        let counted: Vec<(usize, u32)> = view.sights_counted(s, pos, h).map(|(k, p)| (k, p.to_bits())).collect();
                        assert_eq!(table, counted, "scene {scene}, pose ({pos}, {h})");
                        cells += table.len();
                    }
                }
                assert!(cells > 10 * s.space.num_poses(), "{cells} cells shown over {} poses", s.space.num_poses());
                let mut e = EgoEnv::new(&w, vec![scene], 5);
                let mut explorer = Oracle::explorer(w.reach_tables(ActionSpace::Mh, 4), EXPLORER_FRONTIER);
                e.reset();
                let mut nonzero = 0;
                for step in 0..30 {
                    let shown = &e.memory().shown;
                    // Restored as `Env::restore` does: the stored shares, then the graph noted.
                    let bare: super::Shown = rmp_serde::from_slice(&rmp_serde::to_vec(shown).unwrap()).unwrap();
                    assert!(bare.left.is_empty() && bare.unshown == shown.unshown);
                    let mut restored = bare.clone();
                    restored.note(view, s, e.graph());
                    assert_eq!(&restored, shown);
                    for pos in (0..s.space.num_positions() as u32).step_by(3) {
                        for h in (0..s.space.headings).step_by(2) {
                            let counted: f32 =
                                view.sights_counted(s, pos, h).map(|(k, p)| shown.worth(view, k) * shown.unshown(k) * p).sum();
                            assert_eq!(
                                shown.unseen_worth(view, s, pos, h).to_bits(),
                                counted.to_bits(),
                                "scene {scene}, step {step}, pose ({pos}, {h})"
                            );
                            nonzero += (counted > 0.0) as usize;
                            assert_eq!(restored.unseen_worth(view, s, pos, h).to_bits(), counted.to_bits());
                            let bare_counted: f32 =
                                view.sights_counted(s, pos, h).map(|(k, p)| bare.worth(view, k) * bare.unshown(k) * p).sum();
                            assert_eq!(bare.unseen_worth(view, s, pos, h).to_bits(), bare_counted.to_bits());
                        }
                    }
                    let a = explorer.act(&e);
                    if e.step(a).unwrap().done {
                        break;
                    }
                }
                assert!(nonzero > 100, "{nonzero} views worth something");
            }
        }
    }
}
