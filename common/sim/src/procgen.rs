//! Procedural kitchens: a seeded, deterministic generator of iTHOR-like kitchen layouts,
//! the embedded default scene source that needs no external file.
//!
//! This module owns [`ProcgenConfig`] (what a config may say about procedural scenes), its
//! validation, and [`generate`] / [`generate_named`], which turn a config and a seed into a
//! [`Scene`] of the same form the real `FloorPlanN.json` kitchens load into.
//!
//! A kitchen is a rectangular room (the walls are the room bounds; iTHOR has no wall
//! objects) with a `Floor`, counter runs along one to three walls (`CounterTop` slabs over
//! lower `Cabinet`s and `Drawer`s, upper `Cabinet`s on the wall), a `Fridge` in a corner, a
//! stove (4 `StoveBurner`s, 4 `StoveKnob`s at its front), a `Sink` with its `SinkBasin` and a
//! `Faucet`, the counter appliances, an optional island and dining table with seats,
//! `Window`s, one `LightSwitch`, a `GarbageCan`, and the small objects of every real kitchen
//! resting on or in receptacles. Types, counts, sizes, heights and the receptacles each small
//! object lies on follow the 30 real iTHOR kitchens (comments name the statistic used).
//! `reachable` is the 0.25 m grid of agent positions clear of every floor-standing footprint
//! inflated by the agent radius and `wall_clearance` from the walls, reduced to the largest
//! 4-connected component, which holds `agent_start`.
//!
//! Every box coordinate is a multiple of 1/1024 m, so a scene survives
//! `Scene::to_layout_json` then `Scene::from_json_str` bit for bit.

use crate::error::ConfigError;
use crate::geom::{Aabb, Vec3};
use crate::scene::{AgentPose, Scene, SceneLabels, SceneObject, AGENT_Y_ABOVE_FLOOR};
use crate::vocab::ObjectType;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};
use std::collections::HashSet;

/// Spacing of the reachable grid, as in iTHOR.
pub const GRID_SIZE: f32 = 0.25;
/// Generation attempts per scene; the last one is returned if none is accepted.
const ATTEMPTS: u32 = 12;
/// An attempt is accepted with at least this many reachable cells (real minimum: 37) and, in
/// the first half of the attempts, at most `MAX_REACHABLE` (real maximum: 317).
const MIN_REACHABLE: usize = 40;
const MAX_REACHABLE: usize = 320;

/// What a config may say about procedural kitchens. Ranges are `[min, max]`, drawn uniformly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProcgenConfig {
    /// Room extent along x in metres (real kitchen floors: 3.1-8.4 m, most 3.5-6 m).
    pub room_x: [f32; 2],
    /// Room extent along z in metres.
    pub room_z: [f32; 2],
    /// Ceiling height in metres (real scene bounds: 2.4-3.9 m).
    pub room_height: [f32; 2],
    /// Number of walls with a counter run (1 straight, 2 L or galley, 3 U); within this range
    /// one wall more is used when the counters would be shorter than 2.4 m, one fewer when
    /// longer than 8 m.
    pub counter_walls: [u32; 2],
    /// Probability of an island counter with stools in a 20 m2 kitchen; it scales with the
    /// floor area (capped at 1), as the large real kitchens have islands.
    pub island_prob: f32,
    /// Probability of a dining table in a 20 m2 kitchen, scaled like `island_prob` (16 of the
    /// 30 real kitchens have one).
    pub table_prob: f32,
    /// Number of chairs or stools at the table.
    pub seats: [u32; 2],
    /// Number of windows (real: 0-3, 26 of 30 kitchens have one or more).
    pub windows: [u32; 2],
    /// Probability that a counter run has upper cabinets on its wall.
    pub upper_cabinet_prob: f32,
    /// Multiplier on the real frequency of the optional small objects (Kettle, Ladle, ...).
    pub optional_object_rate: f32,
    /// Agent radius in metres: reachable cells keep this distance from all furniture.
    pub agent_radius: f32,
    /// Distance in metres reachable cells keep from the walls, at least `agent_radius` (the
    /// real kitchens' nearest cell is 0.25-0.76 m from the floor edge, median 0.45 m).
    pub wall_clearance: f32,
}

impl Default for ProcgenConfig {
    fn default() -> Self {
        ProcgenConfig {
            room_x: [3.5, 6.0],
            room_z: [3.5, 6.0],
            room_height: [2.5, 3.0],
            counter_walls: [1, 3],
            island_prob: 0.25,
            table_prob: 0.55,
            seats: [1, 4],
            windows: [1, 2],
            upper_cabinet_prob: 0.85,
            optional_object_rate: 1.0,
            agent_radius: 0.2,
            wall_clearance: 0.45,
        }
    }
}

fn check_range<T: PartialOrd + std::fmt::Debug>(field: &str, r: [T; 2], lo: T, hi: T) -> Result<(), ConfigError> {
    let ok = r[0] >= lo && r[1] <= hi && r[0] <= r[1];
    ok.then_some(()).ok_or_else(|| ConfigError::invalid(format!("procgen.{field}"), format!("{r:?}: needs {lo:?} <= min <= max <= {hi:?}")))
}

fn check_value(field: &str, v: f32, lo: f32, hi: f32) -> Result<(), ConfigError> {
    (v >= lo && v <= hi)
        .then_some(())
        .ok_or_else(|| ConfigError::invalid(format!("procgen.{field}"), format!("{v}: must lie in [{lo}, {hi}]")))
}

impl ProcgenConfig {
    /// Checks every field; the error names the first wrong field (`procgen.<field>`) and why.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("room_x", self.room_x, 3.0, 10.0)?;
        check_range("room_z", self.room_z, 3.0, 10.0)?;
        check_range("room_height", self.room_height, 2.2, 4.0)?;
        check_range("counter_walls", self.counter_walls, 1, 3)?;
        check_value("island_prob", self.island_prob, 0.0, 1.0)?;
        check_value("table_prob", self.table_prob, 0.0, 1.0)?;
        check_range("seats", self.seats, 0, 4)?;
        check_range("windows", self.windows, 0, 3)?;
        check_value("upper_cabinet_prob", self.upper_cabinet_prob, 0.0, 1.0)?;
        check_value("optional_object_rate", self.optional_object_rate, 0.0, 3.0)?;
        check_value("agent_radius", self.agent_radius, 0.1, 0.35)?;
        check_value("wall_clearance", self.wall_clearance, self.agent_radius, 1.0)
    }

    /// Every field forced into the range `validate` accepts (NaN takes the default), so
    /// generation never panics, even on a config nobody validated.
    fn clamped(&self) -> ProcgenConfig {
        let d = ProcgenConfig::default();
        let f = |x: f32, lo: f32, hi: f32, def: f32| if x.is_nan() { def } else { x.clamp(lo, hi) };
        let r = |x: [f32; 2], lo, hi, def: [f32; 2]| {
            let a = f(x[0], lo, hi, def[0]);
            [a, f(x[1], lo, hi, def[1]).max(a)]
        };
        let c = |x: [u32; 2], lo: u32, hi: u32| [x[0].clamp(lo, hi), x[1].clamp(x[0].clamp(lo, hi), hi)];
        ProcgenConfig {
            room_x: r(self.room_x, 3.0, 10.0, d.room_x),
            room_z: r(self.room_z, 3.0, 10.0, d.room_z),
            room_height: r(self.room_height, 2.2, 4.0, d.room_height),
            counter_walls: c(self.counter_walls, 1, 3),
            island_prob: f(self.island_prob, 0.0, 1.0, d.island_prob),
            table_prob: f(self.table_prob, 0.0, 1.0, d.table_prob),
            seats: c(self.seats, 0, 4),
            windows: c(self.windows, 0, 3),
            upper_cabinet_prob: f(self.upper_cabinet_prob, 0.0, 1.0, d.upper_cabinet_prob),
            optional_object_rate: f(self.optional_object_rate, 0.0, 3.0, d.optional_object_rate),
            agent_radius: f(self.agent_radius, 0.1, 0.35, d.agent_radius),
            wall_clearance: f(self.wall_clearance, f(self.agent_radius, 0.1, 0.35, d.agent_radius), 1.0, d.wall_clearance),
        }
    }
}

/// The conventional name of procedural scene `i`: `Proc0007`.
pub fn proc_name(i: u64) -> String {
    format!("Proc{i:04}")
}

/// The kitchen for `seed`, named [`proc_name`]`(seed)`. Deterministic for `(cfg, seed)`;
/// different seeds give different kitchens.
pub fn generate(cfg: &ProcgenConfig, seed: u64) -> Scene {
    generate_named(cfg, seed, &proc_name(seed))
}

/// The kitchen for `seed` under the given name (the name does not change the layout).
/// Never panics: a config outside the ranges `validate` accepts is clamped into them.
pub fn generate_named(cfg: &ProcgenConfig, seed: u64, name: &str) -> Scene {
    let cfg = cfg.clamped();
    let mut rng = Pcg64::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
    let mut last = None;
    for attempt in 0..ATTEMPTS {
        // The second half of the attempts leaves out the island and table (room for the rest).
        let mut b = Builder::new(&cfg, Pcg64::seed_from_u64(rng.gen()), attempt >= ATTEMPTS / 2);
        let ok = b.build();
        let scene = b.finish(name);
        let cells = scene.reachable.len();
        if ok && cells >= MIN_REACHABLE && (cells <= MAX_REACHABLE || attempt >= ATTEMPTS / 2) {
            return scene;
        }
        last = Some(scene);
    }
    last.expect("ATTEMPTS > 0")
}

// ---- tables from the real kitchens ------------------------------------------------------

/// Where a small object may lie (the index into the weights of a [`Small`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Recep {
    Counter = 0,
    Table,
    Fridge,
    Sink,
    Cabinet,
    Drawer,
    Burner,
}
const RECEPS: [Recep; 7] = [Recep::Counter, Recep::Table, Recep::Fridge, Recep::Sink, Recep::Cabinet, Recep::Drawer, Recep::Burner];

/// A small object type: median box size over the 120 iTHOR scenes
/// (`object_type_aabb_sizes_ithor120.json`); how often its parent receptacle in FloorPlan1-30
/// is a counter, table, fridge, sink, cabinet, drawer, burner; and the fraction of the 30
/// kitchens that hold it (1 = every kitchen, exactly once).
struct Small(&'static str, [f32; 3], [u8; 7], f32);

const SMALL: &[Small] = &[
    Small("Apple", [0.115, 0.106, 0.110], [16, 6, 5, 3, 0, 0, 0], 1.0),
    Small("Bowl", [0.193, 0.087, 0.193], [18, 9, 0, 0, 3, 0, 0], 1.0),
    Small("Bread", [0.244, 0.136, 0.287], [21, 9, 0, 0, 0, 0, 0], 1.0),
    Small("ButterKnife", [0.205, 0.007, 0.205], [24, 1, 0, 1, 0, 2, 0], 1.0),
    Small("Cup", [0.114, 0.146, 0.113], [16, 5, 0, 3, 6, 0, 0], 1.0),
    Small("DishSponge", [0.094, 0.026, 0.139], [16, 0, 0, 12, 0, 0, 0], 1.0),
    Small("Egg", [0.069, 0.060, 0.065], [6, 0, 17, 7, 0, 0, 0], 1.0),
    Small("Fork", [0.034, 0.020, 0.248], [17, 2, 0, 5, 0, 5, 0], 1.0),
    Small("Knife", [0.249, 0.014, 0.253], [17, 3, 0, 4, 0, 5, 0], 1.0),
    Small("Lettuce", [0.192, 0.152, 0.201], [10, 4, 8, 8, 0, 0, 0], 1.0),
    Small("Mug", [0.110, 0.104, 0.103], [16, 7, 0, 5, 3, 0, 0], 1.0),
    Small("Pan", [0.280, 0.049, 0.403], [13, 2, 0, 0, 4, 0, 17], 1.0),
    Small("PepperShaker", [0.067, 0.114, 0.067], [27, 2, 0, 0, 0, 0, 0], 1.0),
    Small("Plate", [0.243, 0.023, 0.245], [14, 7, 0, 1, 5, 0, 0], 1.0),
    Small("Pot", [0.305, 0.160, 0.305], [13, 4, 0, 1, 3, 0, 10], 1.0),
    Small("Potato", [0.099, 0.076, 0.107], [18, 8, 2, 2, 0, 0, 0], 1.0),
    Small("SaltShaker", [0.068, 0.111, 0.068], [27, 2, 0, 0, 0, 0, 0], 1.0),
    Small("SoapBottle", [0.112, 0.238, 0.118], [29, 0, 0, 0, 1, 0, 0], 1.0),
    Small("Spatula", [0.261, 0.018, 0.180], [27, 0, 0, 1, 0, 1, 0], 1.0),
    Small("Spoon", [0.041, 0.019, 0.207], [17, 2, 0, 5, 0, 5, 0], 1.0),
    Small("Tomato", [0.123, 0.104, 0.127], [13, 6, 6, 5, 0, 0, 0], 1.0),
    Small("Kettle", [0.197, 0.187, 0.209], [10, 1, 0, 0, 1, 0, 3], 0.50),
    Small("PaperTowelRoll", [0.078, 0.215, 0.065], [10, 0, 0, 0, 0, 0, 0], 0.33),
    Small("WineBottle", [0.088, 0.326, 0.088], [5, 3, 1, 0, 1, 0, 0], 0.33),
    Small("Ladle", [0.205, 0.056, 0.233], [9, 1, 0, 0, 0, 1, 0], 0.33),
    Small("HousePlant", [0.357, 0.560, 0.371], [9, 2, 0, 0, 0, 0, 0], 0.33), // kitchen median height
    Small("Bottle", [0.107, 0.254, 0.107], [3, 2, 0, 0, 0, 0, 0], 0.23),
    Small("Vase", [0.182, 0.244, 0.182], [3, 0, 0, 0, 0, 0, 0], 0.20),
    Small("CellPhone", [0.142, 0.010, 0.167], [2, 1, 0, 0, 0, 0, 0], 0.13),
    Small("CreditCard", [0.097, 0.005, 0.077], [3, 0, 0, 0, 0, 0, 0], 0.10),
    Small("SprayBottle", [0.071, 0.246, 0.113], [0, 0, 0, 0, 2, 0, 0], 0.07),
    Small("Book", [0.293, 0.030, 0.312], [2, 0, 0, 0, 0, 0, 0], 0.07),
];

/// Receptacle and openable types (FloorPlan1-30 flags); every `SMALL` type but `HousePlant`
/// is pickupable.
const RECEPTACLES: &[&str] = &[
    "Floor",
    "CounterTop",
    "Cabinet",
    "Drawer",
    "Fridge",
    "Microwave",
    "CoffeeMachine",
    "Toaster",
    "StoveBurner",
    "SinkBasin",
    "DiningTable",
    "Stool",
    "Chair",
    "GarbageCan",
    "Bowl",
    "Cup",
    "Mug",
    "Pan",
    "Plate",
    "Pot",
];
const OPENABLE: &[&str] = &["Cabinet", "Drawer", "Fridge", "Microwave", "Kettle", "Book"];

// ---- geometry ---------------------------------------------------------------------------

/// A floor footprint `[x0, x1] x [z0, z1]`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct R {
    x0: f32,
    z0: f32,
    x1: f32,
    z1: f32,
}

impl R {
    fn new(x0: f32, z0: f32, sx: f32, sz: f32) -> R {
        R { x0, z0, x1: x0 + sx, z1: z0 + sz }
    }
    fn grow(self, m: f32) -> R {
        R { x0: self.x0 - m, z0: self.z0 - m, x1: self.x1 + m, z1: self.z1 + m }
    }
    fn overlaps(&self, o: &R) -> bool {
        self.x0 < o.x1 && o.x0 < self.x1 && self.z0 < o.z1 && o.z0 < self.z1
    }
    fn inside(&self, o: &R) -> bool {
        self.x0 >= o.x0 && self.z0 >= o.z0 && self.x1 <= o.x1 && self.z1 <= o.z1
    }
    fn boxed(self, y0: f32, y1: f32) -> Aabb {
        Aabb { min: Vec3::new(self.x0, y0, self.z0), max: Vec3::new(self.x1, y1, self.z1) }
    }
}

fn foot(b: &Aabb) -> R {
    R { x0: b.min.x, z0: b.min.z, x1: b.max.x, z1: b.max.z }
}

/// Rounds to a multiple of 1/1024 m, where box centre and size arithmetic in f32 is exact.
fn q(v: f32) -> f32 {
    (v * 1024.0).round() / 1024.0
}
fn qbox(b: &Aabb) -> Aabb {
    Aabb { min: Vec3::new(q(b.min.x), q(b.min.y), q(b.min.z)), max: Vec3::new(q(b.max.x), q(b.max.y), q(b.max.z)) }
}

/// The room. Walls are numbered in order around it: 0 at z = z0, 1 at x = x1, 2 at z = z1,
/// 3 at x = x0. A wall frame has `u` along the wall (its `u = len` end is the
/// corner with the next wall's `u = 0`) and `v` from the wall into the room.
struct Room {
    x0: f32,
    z0: f32,
    x1: f32,
    z1: f32,
    h: f32,
}

impl Room {
    fn len(&self, w: usize) -> f32 {
        if w & 1 == 0 {
            self.x1 - self.x0
        } else {
            self.z1 - self.z0
        }
    }
    /// The footprint of `[u0, u1] x [v0, v1]` in wall `w`'s frame.
    fn rect(&self, w: usize, u0: f32, u1: f32, v0: f32, v1: f32) -> R {
        let pt = |u: f32, v: f32| match w % 4 {
            0 => (self.x0 + u, self.z0 + v),
            1 => (self.x1 - v, self.z0 + u),
            2 => (self.x1 - u, self.z1 - v),
            _ => (self.x0 + v, self.z1 - u),
        };
        let ((ax, az), (bx, bz)) = (pt(u0, v0), pt(u1, v1));
        R { x0: ax.min(bx), z0: az.min(bz), x1: ax.max(bx), z1: az.max(bz) }
    }
    fn floor(&self) -> R {
        R { x0: self.x0, z0: self.z0, x1: self.x1, z1: self.z1 }
    }
}

/// A counter run along a wall over `[u0, u1]`; `[c0, c1]` leaves out a corner square it
/// shares with the next run (nothing faces the room there).
struct Run {
    wall: usize,
    u0: f32,
    u1: f32,
    c0: f32,
    c1: f32,
}

/// A place for small objects: `rect` at height `y`, for objects up to `max_h` tall; `back` is
/// `(wall, u0, u1, v0)` for counters along a wall, where appliances stand at the back.
struct Surf {
    parent: usize,
    kind: Recep,
    rect: R,
    y: f32,
    max_h: f32,
    back: Option<(usize, f32, f32, f32)>,
}

struct Builder<'a> {
    cfg: &'a ProcgenConfig,
    rng: Pcg64,
    bare: bool,
    room: Room,
    /// Counter top height (real CounterTop tops: 0.92-0.94 m quartiles) and depth.
    yc: f32,
    dc: f32,
    /// Upper cabinet bottom (real upper Cabinet bottoms: 1.44-1.64 m quartiles).
    ub: f32,
    /// Type, box and parent of every object so far; index 0 is the Floor.
    objs: Vec<(&'static str, Aabb, Option<usize>)>,
    /// Footprints of everything standing on the floor (the walk-blocking set).
    blocked: Vec<R>,
    /// Boxes that later objects must not intersect (appliances, small objects, windows...).
    content: Vec<Aabb>,
    surfs: Vec<Surf>,
    runs: Vec<Run>,
    fridge: R,
    windows: Vec<(usize, f32, f32)>,
    stove: (usize, f32, f32),
    built_in_microwave: bool,
}

impl<'a> Builder<'a> {
    fn new(cfg: &'a ProcgenConfig, mut rng: Pcg64, bare: bool) -> Self {
        let mut u = |a: f32, b: f32| if b > a { rng.gen_range(a..b) } else { a };
        let (w, d, h) =
            (q(u(cfg.room_x[0], cfg.room_x[1])), q(u(cfg.room_z[0], cfg.room_z[1])), q(u(cfg.room_height[0], cfg.room_height[1])));
        let (x0, z0) = (q(-w / 2.0 + u(-0.6, 0.6)), q(-d / 2.0 + u(-0.6, 0.6)));
        let (yc, dc, ub) = (u(0.90, 0.95), u(0.60, 0.66), u(1.45, 1.62).min(h - 0.85));
        let room = Room { x0, z0, x1: x0 + w, z1: z0 + d, h };
        Builder {
            cfg,
            rng,
            bare,
            room,
            yc,
            dc,
            ub,
            objs: Vec::new(),
            blocked: Vec::new(),
            content: Vec::new(),
            surfs: Vec::new(),
            runs: Vec::new(),
            fridge: R::new(0.0, 0.0, 0.0, 0.0),
            windows: Vec::new(),
            stove: (0, 0.0, 0.0),
            built_in_microwave: false,
        }
    }

    fn u(&mut self, a: f32, b: f32) -> f32 {
        if b > a {
            self.rng.gen_range(a..b)
        } else {
            a
        }
    }
    fn p(&mut self, prob: f32) -> bool {
        self.rng.gen_bool(prob.clamp(0.0, 1.0) as f64)
    }
    fn add(&mut self, kind: &'static str, bbox: Aabb, parent: Option<usize>) -> usize {
        self.objs.push((kind, bbox, parent));
        self.objs.len() - 1
    }
    fn surf(&mut self, parent: usize, kind: Recep, rect: R, y: f32, max_h: f32) {
        self.surfs.push(Surf { parent, kind, rect, y, max_h, back: None })
    }
    /// Adds a floor-standing object (parent Floor) and blocks its footprint.
    fn stand(&mut self, kind: &'static str, r: R, h: f32) -> usize {
        self.blocked.push(r);
        self.add(kind, r.boxed(0.0, h), Some(0))
    }
    fn area(&self) -> f32 {
        self.room.len(0) * self.room.len(1)
    }
    /// Whether footprint `r` is in the room and `gap` away from everything on the floor.
    fn free(&self, r: &R, gap: f32) -> bool {
        r.inside(&self.room.floor()) && !self.blocked.iter().any(|b| b.grow(gap).overlaps(r))
    }
    /// Whether box `b` intersects nothing placed on counters, walls or in receptacles.
    fn clear(&self, b: &Aabb) -> bool {
        !self.content.iter().any(|c| c.overlap_volume(b) > 1e-7)
    }
    /// Columns of about `width` metres filling `[a, b]`, 1 cm apart.
    fn columns(a: f32, b: f32, width: f32) -> Vec<(f32, f32)> {
        let n = ((b - a) / width).round().max(1.0) as usize;
        let cw = (b - a) / n as f32;
        (0..n).map(|c| (a + cw * c as f32 + 0.01, a + cw * (c + 1) as f32 - 0.01)).collect()
    }

    /// Builds the whole kitchen; false when a required part found no place.
    fn build(&mut self) -> bool {
        self.add("Floor", self.room.floor().boxed(-0.1, 0.0), None);
        let mut ok = self.counters();
        let n = self.rng.gen_range(self.cfg.windows[0]..=self.cfg.windows[1]) as usize;
        for _ in 0..60 {
            if self.windows.len() >= n {
                break;
            }
            let w = self.rng.gen_range(0..4usize);
            let len = self.room.len(w);
            let ww = self.u(0.8, 1.5).min(len - 0.4);
            let u0 = self.u(0.2, len - 0.2 - ww);
            self.window(w, u0, u0 + ww);
        }
        self.upper_cabinets();
        let (island, table) = (self.cfg.island_prob * self.area() / 20.0, self.cfg.table_prob * self.area() / 20.0);
        if !self.bare && self.p(island) {
            self.island();
        }
        if !self.bare && self.p(table) {
            self.table();
        }
        self.garbage_can();
        self.light_switch();
        if !self.built_in_microwave {
            ok &= self.appliance("Microwave", [0.61, 0.35, 0.40]);
        }
        ok &= self.appliance("CoffeeMachine", [0.44, 0.44, 0.45]);
        ok &= self.appliance("Toaster", [0.33, 0.21, 0.22]);
        for s in SMALL {
            if self.p(s.3 * if s.3 < 1.0 { self.cfg.optional_object_rate } else { 1.0 }) {
                ok &= self.small(s) || s.3 < 1.0;
            }
        }
        ok
    }

    /// Fridge, counter runs, stove, counter tops, sink and faucet, lower cabinets and drawers.
    fn counters(&mut self) -> bool {
        let cfg = self.cfg;
        let w0 = self.rng.gen_range(0..4usize);
        let mut k = self.rng.gen_range(cfg.counter_walls[0]..=cfg.counter_walls[1]) as usize;
        let galley = k == 2 && self.p(0.25);
        // Fridge in the corner at u = 0 of wall w0 (real Fridge: 0.7-0.86 x 1.77-1.98 x 0.8-1.1 m).
        let (fw, fd, fg) = (self.u(0.70, 0.86), self.u(0.75, 0.95), self.u(0.0, 0.08));
        let fh = self.u(1.75, 1.98).min(self.room.h - 0.3);
        self.fridge = self.room.rect(w0, fg, fg + fw, 0.02, 0.02 + fd);
        let fridge = self.stand("Fridge", self.fridge, fh);
        for (a, b) in [(0.08, 0.40), (0.40, 0.62), (0.62, 0.86)] {
            self.surf(fridge, Recep::Fridge, self.fridge.grow(-0.07), fh * a, fh * (b - a) - 0.03);
        }
        // Per wall: the length a run with a free end aims at (real counter tops total a median
        // 4.3 m per kitchen), the free-end margin, and the gap after a shared corner (0 = joined).
        let target: [f32; 4] = std::array::from_fn(|w| self.u(0.2, 0.5) * self.room.len(w));
        let margin: [f32; 4] = std::array::from_fn(|_| if self.p(0.3) { 0.0 } else { self.u(0.2, 1.0) });
        let gap: [f32; 4] = std::array::from_fn(|_| if self.p(0.6) { 0.0 } else { self.u(0.3, 1.2) });
        let sw = self.u(0.70, 0.80);
        // Walls with runs; one more adjacent wall while the counters are shorter than 2.4 m.
        let (mut grown, mut shrunk) = (false, false);
        self.runs = loop {
            let walls: Vec<usize> = if galley { vec![w0, w0 + 2] } else { (w0..w0 + k).collect() };
            let (mut total, mut runs) = (-sw, Vec::new());
            for (i, &w) in walls.iter().enumerate() {
                let (w, len) = (w % 4, self.room.len(w));
                let owns_end = !galley && i + 1 < walls.len();
                let u0 = match i {
                    0 => fg + fw + 0.03,
                    _ if galley => margin[(w + 3) % 4],
                    _ => self.dc + gap[(w + 3) % 4],
                };
                let short_end = if owns_end && gap[w] > 0.0 { len - margin[w] * 0.8 } else { len };
                let mut u1 = if owns_end { short_end } else { (len - margin[w]).min(u0 + target[w] + if i == 0 { sw + 0.6 } else { 0.0 }) };
                if u1 - u0 < if i == 0 { sw + 0.7 } else { 0.8 } {
                    u1 = short_end;
                }
                let c1 = if owns_end && gap[w] == 0.0 { u1 - self.dc } else { u1 };
                total += u1 - u0;
                runs.push(Run { wall: w, u0, u1, c0: u0, c1 });
            }
            // Too short: one more wall; too long (real maximum: 7.7 m): one fewer, once.
            if total < 2.4 && !galley && k < cfg.counter_walls[1] as usize && !shrunk {
                (k, grown) = (k + 1, true);
            } else if total > 8.0 && !galley && k > cfg.counter_walls[0] as usize && !grown {
                (k, shrunk) = (k - 1, true);
            } else {
                break runs;
            }
        };
        for i in 0..self.runs.len() {
            let r = &self.runs[i];
            self.blocked.push(self.room.rect(r.wall, r.u0, r.u1, 0.0, self.dc));
        }
        // Stove: a gap in a run (the fridge's run more often), 4 burners, 4 knobs at its front.
        let span = |r: &Run| r.c1 - r.c0;
        let cands: Vec<usize> = (0..self.runs.len()).filter(|&i| span(&self.runs[i]) >= sw + 0.6).collect();
        let longest = (0..self.runs.len()).max_by(|&a, &b| span(&self.runs[a]).total_cmp(&span(&self.runs[b]))).unwrap_or(0);
        let si = if cands.contains(&0) && self.p(0.6) { 0 } else { cands.choose(&mut self.rng).copied().unwrap_or(longest) };
        let (sw_, c0, c1) = (self.runs[si].wall, self.runs[si].c0, self.runs[si].c1);
        let free = (c1 - c0 - sw).max(0.0);
        let s0 = c0 + if free >= 1.0 { self.u(0.5, free - 0.5) } else { free };
        self.stove = (sw_, s0, s0 + sw);
        let (yc, dc, mid) = (self.yc, self.dc, s0 + sw / 2.0);
        let bs = self.u(0.19, 0.25) / 2.0; // real StoveBurner: 0.2-0.26 m square, 0.03 m high
        for (du, v) in [(-0.15, 0.17), (0.15, 0.17), (-0.15, 0.43), (0.15, 0.43)] {
            let r = self.room.rect(sw_, mid + du - bs, mid + du + bs, v - bs, v + bs);
            let b = self.add("StoveBurner", r.boxed(yc, yc + 0.03), None);
            self.surf(b, Recep::Burner, r, yc + 0.03, 0.5);
        }
        for du in [-0.225, -0.075, 0.075, 0.225] {
            let r = self.room.rect(sw_, mid + du - 0.035, mid + du + 0.035, dc - 0.035, dc + 0.035);
            self.add("StoveKnob", r.boxed(yc - 0.09, yc - 0.02), None);
        }
        // 12 of the 30 real microwaves hang on the wall (no parent): here above the stove.
        if self.p(0.4) && self.ub + 0.4 < self.room.h {
            let b = self.room.rect(sw_, mid - 0.31, mid + 0.31, 0.0, 0.4).boxed(self.ub, self.ub + 0.35);
            self.add("Microwave", b, None);
            self.content.push(b);
            self.built_in_microwave = true;
        }
        // Counter tops: the runs, cut at the stove; the sink goes in one with room for it.
        let mut segs = Vec::new();
        for (i, r) in self.runs.iter().enumerate() {
            let parts = if i == si { vec![(r.u0, s0), (s0 + sw, r.u1)] } else { vec![(r.u0, r.u1)] };
            segs.extend(parts.into_iter().filter(|p| p.1 - p.0 >= 0.25).map(|p| (i, p.0.max(r.c0), p.1.min(r.c1), p.0, p.1)));
        }
        let (sink_w, sink_d) = (self.u(0.55, 0.80), self.u(0.42, 0.50));
        let fit: Vec<usize> = (0..segs.len()).filter(|&j| segs[j].2 - segs[j].1 >= sink_w + 0.2).collect();
        let sink_seg = fit.choose(&mut self.rng).copied();
        let mut sink = None;
        for (j, &(i, ca, cb, a, b)) in segs.iter().enumerate() {
            let w = self.runs[i].wall;
            let rect = self.room.rect(w, a, b, 0.0, dc);
            let top = self.add("CounterTop", rect.boxed(yc - 0.02, yc), None);
            let back = Some((w, a + 0.03, b - 0.03, 0.03));
            self.surfs.push(Surf { parent: top, kind: Recep::Counter, rect: rect.grow(-0.03), y: yc, max_h: self.ub - yc - 0.03, back });
            if sink_seg != Some(j) {
                continue;
            }
            // Real Sink boxes reach 0.13-0.34 m below the top, SinkBasin 0.12-0.14 m deep.
            let (su, v0, sb) = (self.u(ca + 0.1, cb - 0.1 - sink_w), self.u(0.08, 0.12), yc - self.u(0.18, 0.24));
            let sr = self.room.rect(w, su, su + sink_w, v0, v0 + sink_d);
            self.add("Sink", sr.boxed(sb, yc), None);
            let basin = self.add("SinkBasin", sr.grow(-0.04).boxed(sb + 0.04, yc - 0.02), None);
            self.surf(basin, Recep::Sink, sr.grow(-0.05), sb + 0.04, 0.25);
            self.content.push(sr.boxed(yc, yc + 0.05)); // nothing stands over the sink hole
            let (fw, c) = (self.u(0.15, 0.22) / 2.0, su + sink_w / 2.0);
            let fb = self.room.rect(w, c - fw, c + fw, 0.0, v0 - 0.01).boxed(yc, yc + self.u(0.2, 0.32));
            self.add("Faucet", fb, Some(top));
            self.content.push(fb);
            sink = Some((w, su, su + sink_w, sb));
            if cfg.windows[1] > 0 && self.p(0.6) {
                let len = self.room.len(w);
                let ww = self.u(0.8, 1.4).min(len - 0.2) / 2.0;
                let cu = c.clamp(ww + 0.1, len - ww - 0.1);
                self.window(w, cu - ww, cu + ww);
            }
        }
        // Lower cabinets and drawers in columns of about 0.6 m (real: 6 lower cabinets, 5.8 drawers).
        for &(i, a, b, _, _) in segs.iter().filter(|s| s.2 - s.1 >= 0.25) {
            let w = self.runs[i].wall;
            for (u0, u1) in Self::columns(a, b, 0.6) {
                let r = self.room.rect(w, u0, u1, 0.12, dc - 0.01);
                let top = yc - 0.05;
                let bands: Vec<(&'static str, f32, f32)> = match sink {
                    Some((sw2, s0, s1, sb)) if sw2 == w && u0 < s1 + 0.02 && u1 > s0 - 0.02 => vec![("Cabinet", 0.10, sb - 0.02)],
                    _ => match self.rng.gen_range(0..10) {
                        0..=4 => vec![("Cabinet", 0.10, top)],
                        5..=7 => vec![("Drawer", top - 0.14, top), ("Cabinet", 0.10, top - 0.16)],
                        _ => {
                            let h = (top - 0.10) / 3.0;
                            (0..3).map(|j| ("Drawer", 0.11 + h * j as f32, 0.09 + h * (j + 1) as f32)).collect()
                        }
                    },
                };
                for (kind, y0, y1) in bands {
                    self.storage(kind, r, y0, y1);
                }
            }
        }
        sink.is_some()
    }

    /// A cabinet or drawer box with its interior as a surface.
    fn storage(&mut self, kind: &'static str, r: R, y0: f32, y1: f32) {
        let i = self.add(kind, r.boxed(y0, y1), None);
        let (recep, lift, room) = if kind == "Drawer" { (Recep::Drawer, 0.01, 0.02) } else { (Recep::Cabinet, 0.02, 0.06) };
        self.surf(i, recep, r.grow(-0.03), y0 + lift, y1 - y0 - room);
    }

    /// A window on wall `w` over `[u0, u1]` unless it clashes (real Window boxes: bottoms
    /// 0.85-1.15 m, tops 2.1-2.4 m); it is raised over a faucet or appliance below it.
    fn window(&mut self, w: usize, u0: f32, u1: f32) -> bool {
        let t = self.u(0.08, 0.2);
        let r = self.room.rect(w, u0, u1, 0.0, t);
        let clash = self.windows.iter().any(|&(w2, a, b)| w2 == w && u0 < b + 0.3 && u1 > a - 0.3);
        let low = self.u(self.yc + 0.07, 1.15);
        let y0 = self.content.iter().filter(|c| foot(c).overlaps(&r) && c.max.y < 1.4).fold(low, |y, c| y.max(c.max.y + 0.02));
        let y1 = self.u(2.05, 2.3).min(self.room.h - 0.1);
        let b = r.boxed(y0, y1);
        if clash || self.fridge.grow(0.05).overlaps(&r) || y1 - y0 < 0.6 || !self.clear(&b) {
            return false;
        }
        self.add("Window", b, None);
        self.content.push(b);
        self.windows.push((w, u0, u1));
        true
    }

    /// Upper cabinets along each run's wall, leaving out windows and the stove (real: 8 a kitchen).
    fn upper_cabinets(&mut self) {
        let (uh, ud) = (self.u(0.65, 0.78).min(self.room.h - 0.05 - self.ub), self.u(0.30, 0.36));
        for i in 0..self.runs.len() {
            if !self.p(self.cfg.upper_cabinet_prob) || uh < 0.3 {
                continue;
            }
            let (w, u0, u1) = (self.runs[i].wall, self.runs[i].u0, self.runs[i].u1);
            let mut cuts: Vec<(f32, f32)> = self.windows.iter().filter(|x| x.0 == w).map(|x| (x.1 - 0.05, x.2 + 0.05)).collect();
            if self.stove.0 == w {
                cuts.push((self.stove.1, self.stove.2));
            }
            cuts.sort_by(|a, b| a.0.total_cmp(&b.0));
            let (mut spans, mut at) = (Vec::new(), u0);
            for (a, b) in cuts {
                spans.push((at, a.min(u1)));
                at = at.max(b);
            }
            spans.push((at, u1));
            for (a, b) in spans.into_iter().filter(|s| s.1 - s.0 >= 0.3) {
                for (c0, c1) in Self::columns(a, b, 0.55) {
                    let b = self.room.rect(w, c0, c1, 0.0, ud).boxed(self.ub, self.ub + uh);
                    if self.clear(&b) {
                        self.storage("Cabinet", foot(&b), b.min.y, b.max.y);
                        self.content.push(b);
                    }
                }
            }
        }
    }

    /// A free-standing counter, cabinets under one long side, stools along the other.
    fn island(&mut self) {
        let (len, dep, along_x) = (self.u(1.2, 2.0), self.u(0.6, 0.9), self.p(0.5));
        let (sx, sz) = if along_x { (len, dep) } else { (dep, len) };
        let f = self.room.floor().grow(-0.9);
        for _ in 0..40 {
            let r = R::new(self.u(f.x0, f.x1 - sx), self.u(f.z0, f.z1 - sz), sx, sz);
            if !r.inside(&f) || !self.free(&r, 0.9) {
                continue;
            }
            self.blocked.push(r);
            let top = self.add("CounterTop", r.boxed(self.yc - 0.02, self.yc), None);
            self.surf(top, Recep::Counter, r.grow(-0.03), self.yc, 1.0);
            for (a, b) in Self::columns(0.0, len, 0.6) {
                let cr = if along_x { R::new(r.x0 + a, r.z0 + 0.02, b - a, 0.45) } else { R::new(r.x0 + 0.02, r.z0 + a, 0.45, b - a) };
                self.storage("Cabinet", cr, 0.10, self.yc - 0.05);
            }
            let n = self.rng.gen_range(1..=((len / 0.6) as u32).clamp(1, 3));
            let (ss, sh) = (self.u(0.34, 0.42), self.u(0.6, 0.76));
            for j in 0..n {
                let a = len * (j as f32 + 0.5) / n as f32 - ss / 2.0;
                let sr = if along_x { R::new(r.x0 + a, r.z1 + 0.05, ss, ss) } else { R::new(r.x1 + 0.05, r.z0 + a, ss, ss) };
                if self.free(&sr, 0.02) {
                    self.stand("Stool", sr, sh);
                }
            }
            return;
        }
    }

    /// A dining table (real: 0.83-1.47 x 0.78-1.49 m, 0.77-0.9 m high) with chairs or stools.
    fn table(&mut self) {
        let (sx, sz, th) = (self.u(0.85, 1.5), self.u(0.8, 1.5), self.u(0.76, 0.9));
        let f = self.room.floor().grow(-0.05);
        for _ in 0..60 {
            let r = R::new(self.u(f.x0, f.x1 - sx), self.u(f.z0, f.z1 - sz), sx, sz);
            if !r.inside(&f) || !self.free(&r, 0.75) {
                continue;
            }
            let t = self.stand("DiningTable", r, th);
            self.surf(t, Recep::Table, r.grow(-0.03), th, 1.0);
            let chairs = self.p(0.5);
            for _ in 0..self.rng.gen_range(self.cfg.seats[0]..=self.cfg.seats[1]) {
                // Real Chair: about 0.57 x 0.95 x 0.58 m; Stool: 0.38 x 0.76 x 0.38 m.
                let (s, h) = if chairs { (self.u(0.48, 0.62), self.u(0.87, 1.05)) } else { (self.u(0.34, 0.42), self.u(0.6, 0.76)) };
                for _ in 0..20 {
                    let (g, ax, az) = (self.u(0.02, 0.08), self.u(r.x0, r.x1 - s), self.u(r.z0, r.z1 - s));
                    let sr = match self.rng.gen_range(0..4) {
                        0 => R::new(ax, r.z0 - g - s, s, s),
                        1 => R::new(ax, r.z1 + g, s, s),
                        2 => R::new(r.x0 - g - s, az, s, s),
                        _ => R::new(r.x1 + g, az, s, s),
                    };
                    if self.free(&sr, 0.02) {
                        self.stand(if chairs { "Chair" } else { "Stool" }, sr, h);
                        break;
                    }
                }
            }
            return;
        }
    }

    /// Real GarbageCan: about 0.4 x 0.56 x 0.41 m, on the floor, by a wall if there is room.
    fn garbage_can(&mut self) {
        let (sx, sh, sz) = (self.u(0.34, 0.45), self.u(0.5, 0.63), self.u(0.36, 0.48));
        for t in 0..80 {
            let w = self.rng.gen_range(0..4usize);
            let u0 = self.u(0.02, self.room.len(w) - sx - 0.02);
            let v0 = if t < 60 { 0.02 } else { self.u(0.02, 1.5) };
            let r = self.room.rect(w, u0, u0 + sx, v0, v0 + sz);
            if self.free(&r, 0.05) {
                self.stand("GarbageCan", r, sh);
                return;
            }
        }
    }

    /// One light switch on a free stretch of wall (real: 0.11 x 0.15 x 0.04 m at 1.23-1.35 m).
    fn light_switch(&mut self) {
        let y0 = self.u(1.23, 1.35);
        let mut b = self.room.floor().boxed(0.0, 0.0);
        for _ in 0..60 {
            let w = self.rng.gen_range(0..4usize);
            let u0 = self.u(0.1, self.room.len(w) - 0.2);
            let r = self.room.rect(w, u0, u0 + 0.1, 0.0, 0.04);
            b = r.boxed(y0, y0 + 0.15);
            if self.clear(&b) && !self.fridge.grow(0.05).overlaps(&r) {
                break;
            }
        }
        self.add("LightSwitch", b, None);
        self.content.push(b);
    }

    /// A counter appliance at the back of a wall counter, else anywhere on a counter or table.
    fn appliance(&mut self, kind: &'static str, size: [f32; 3]) -> bool {
        let walls: Vec<usize> = (0..self.surfs.len()).filter(|&i| self.surfs[i].back.is_some()).collect();
        let tops: Vec<usize> = (0..self.surfs.len()).filter(|&i| matches!(self.surfs[i].kind, Recep::Counter | Recep::Table)).collect();
        for t in 0..90 {
            let Some(&i) = (if t < 60 { &walls } else { &tops }).choose(&mut self.rng) else { continue };
            let Surf { parent, rect, y, max_h, back, .. } = self.surfs[i];
            let r = match back {
                Some((w, u0, u1, v0)) if t < 60 => {
                    let u = self.u(u0, u1 - size[0]);
                    self.room.rect(w, u, u + size[0], v0, v0 + size[2])
                }
                _ => {
                    let (sx, sz) = if self.p(0.5) { (size[0], size[2]) } else { (size[2], size[0]) };
                    R::new(self.u(rect.x0, rect.x1 - sx), self.u(rect.z0, rect.z1 - sz), sx, sz)
                }
            };
            let b = r.boxed(y, y + size[1]);
            if size[1] <= max_h && r.inside(&rect.grow(1e-4)) && self.clear(&b) {
                self.add(kind, b, Some(parent));
                self.content.push(b);
                return true;
            }
        }
        false
    }

    /// A small object on or in a receptacle of a kind drawn by the real parent frequencies
    /// (after three failed draws, any kind).
    fn small(&mut self, s: &Small) -> bool {
        let k = self.u(0.9, 1.1);
        let mut size = s.1.map(|v| v * k);
        if self.p(0.5) {
            size.swap(0, 2);
        }
        for round in 0..4 {
            let weight = |r: Recep| if round < 3 { s.2[r as usize] as u32 } else { 1 };
            let kinds: Vec<Recep> = RECEPS.into_iter().filter(|&r| weight(r) > 0 && self.surfs.iter().any(|x| x.kind == r)).collect();
            let Ok(&kind) = kinds.choose_weighted(&mut self.rng, |&r| weight(r)) else { continue };
            let mut cands: Vec<usize> = (0..self.surfs.len()).filter(|&i| self.surfs[i].kind == kind).collect();
            cands.shuffle(&mut self.rng);
            for &i in cands.iter().take(8) {
                let Surf { parent, rect, y, max_h, .. } = self.surfs[i];
                let narrow = size[0] > rect.x1 - rect.x0 || size[2] > rect.z1 - rect.z0;
                if size[1] > max_h || (narrow && kind != Recep::Burner) {
                    continue;
                }
                for _ in 0..15 {
                    let r = if kind == Recep::Burner {
                        // Centred on the burner, like the real pans and pots.
                        R::new((rect.x0 + rect.x1 - size[0]) / 2.0, (rect.z0 + rect.z1 - size[2]) / 2.0, size[0], size[2])
                    } else {
                        R::new(self.u(rect.x0, rect.x1 - size[0]), self.u(rect.z0, rect.z1 - size[2]), size[0], size[2])
                    };
                    let b = r.boxed(y, y + size[1]);
                    if r.inside(&self.room.floor()) && self.clear(&b) {
                        self.add(s.0, b, Some(parent));
                        self.content.push(b);
                        return true;
                    }
                }
            }
        }
        false
    }

    /// Quantises the boxes, computes the reachable grid and the start, and names the objects.
    fn finish(mut self, name: &str) -> Scene {
        let (r, m) = (self.cfg.agent_radius + 1e-3, self.cfg.wall_clearance);
        let blocked: Vec<R> = self.blocked.iter().map(|b| foot(&qbox(&b.boxed(0.0, 0.0))).grow(r)).collect();
        let rm = &self.room;
        let cell = |lo: f32, hi: f32| ((lo + m) / GRID_SIZE - 2e-3).ceil() as i32..=((hi - m) / GRID_SIZE + 2e-3).floor() as i32;
        let mut free = HashSet::new();
        for ix in cell(rm.x0, rm.x1) {
            for iz in cell(rm.z0, rm.z1) {
                let (x, z) = (ix as f32 * GRID_SIZE, iz as f32 * GRID_SIZE);
                if !blocked.iter().any(|b| x > b.x0 && x < b.x1 && z > b.z0 && z < b.z1) {
                    free.insert((ix, iz));
                }
            }
        }
        // The largest 4-connected component (ties go to the first in grid order).
        let mut cells: Vec<(i32, i32)> = free.iter().copied().collect();
        cells.sort_unstable();
        let (mut seen, mut best) = (HashSet::new(), Vec::new());
        for &c in &cells {
            if !seen.insert(c) {
                continue;
            }
            let (mut comp, mut stack) = (Vec::new(), vec![c]);
            while let Some((x, z)) = stack.pop() {
                comp.push((x, z));
                for n in [(x + 1, z), (x - 1, z), (x, z + 1), (x, z - 1)] {
                    if free.contains(&n) && seen.insert(n) {
                        stack.push(n);
                    }
                }
            }
            if comp.len() > best.len() {
                best = comp;
            }
        }
        best.sort_unstable();
        let reachable: Vec<(f32, f32)> = best.iter().map(|&(x, z)| (x as f32 * GRID_SIZE, z as f32 * GRID_SIZE)).collect();
        let agent_start = reachable.choose(&mut self.rng).copied();
        let rotation = 90.0 * self.rng.gen_range(0..4) as f32;
        let agent_start = agent_start.map(|(x, z)| AgentPose { x, z, rotation, horizon: 0.0 });
        // Ids in the simulator's style, `Type|+x.xx|+y.yy|+z.zz` (centre x, z and bottom y),
        // the basin named after its sink as in iTHOR; a clash moves the id's x by 1 cm.
        let (mut used, mut last) = (HashSet::new(), String::new());
        let mut objects = Vec::with_capacity(self.objs.len());
        for &(kind, bbox, parent) in &self.objs {
            let bbox = qbox(&bbox);
            let c = bbox.center();
            let mut x = c.x;
            let id = loop {
                let id = match kind {
                    "SinkBasin" if x == c.x => format!("{last}|SinkBasin"),
                    _ => format!("{kind}|{x:+06.2}|{:+06.2}|{:+06.2}", bbox.min.y, c.z),
                };
                if used.insert(id.clone()) {
                    break id;
                }
                x += 0.01;
            };
            last = id.clone();
            objects.push(SceneObject {
                id,
                kind: ObjectType::from_name(kind).expect("procgen uses vocabulary types only"),
                bbox,
                parents: parent.map(|p| vec![p as u32]).unwrap_or_default(),
                pickupable: SMALL.iter().any(|s| s.0 == kind) && kind != "HousePlant",
                receptacle: RECEPTACLES.contains(&kind),
                openable: OPENABLE.contains(&kind),
                is_open: false,
            });
        }
        Scene {
            name: name.to_string(),
            grid_size: GRID_SIZE,
            bounds: qbox(&self.room.floor().boxed(-0.1, self.room.h)),
            floor_y: 0.0,
            agent_y: AGENT_Y_ABOVE_FLOOR,
            objects,
            reachable,
            agent_start,
            labels: SceneLabels::default(),
            notes: Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;
    use std::path::Path;

    fn counts(s: &Scene) -> HashMap<&'static str, usize> {
        let mut m = HashMap::new();
        s.objects.iter().for_each(|o| *m.entry(o.kind.name()).or_insert(0) += 1);
        m
    }

    /// Every invariant a generated scene must keep under `cfg`.
    fn check(s: &Scene, cfg: &ProcgenConfig) {
        let (tag, r, m, b) = (&s.name, cfg.agent_radius, cfg.wall_clearance, &s.bounds);
        let mut ids = HashSet::new();
        for o in &s.objects {
            let (z, head) = (o.bbox.size(), if o.kind.is("SinkBasin") { "Sink|".into() } else { format!("{}|", o.kind.name()) });
            assert_eq!(ObjectType::from_name(o.kind.name()), Some(o.kind));
            assert!(o.bbox.inside(b, 1e-4) && z.x > 0.0 && z.y > 0.0 && z.z > 0.0, "{tag}: {} {:?}", o.id, o.bbox);
            assert!(ids.insert(&o.id) && o.id.starts_with(&head) && o.id.split('|').count() >= 4 && !o.is_open, "{tag}: {}", o.id);
            for &p in &o.parents {
                // A child rests on its parent's top or lies inside it.
                let (pb, c) = (&s.objects[p as usize].bbox, o.bbox.center());
                let on_top = (o.bbox.min.y - pb.max.y).abs() < 1e-3;
                let inside = o.bbox.min.y >= pb.min.y - 1e-3 && o.bbox.min.y < pb.max.y && o.bbox.inside_xz(pb, 1e-3);
                assert!(pb.contains_xz(c.x, c.z) && (on_top || inside), "{tag}: {} does not touch {}", o.id, s.objects[p as usize].id);
            }
        }
        assert!(s.objects[0].kind.is("Floor") && s.objects[0].bbox.max.y == 0.0);
        let stand = ["CounterTop", "Fridge", "DiningTable", "Stool", "Chair", "GarbageCan"];
        let standing: Vec<&SceneObject> = s.objects.iter().filter(|o| o.kind.is_any(&stand)).collect();
        for (i, a) in standing.iter().enumerate() {
            for o in &standing[i + 1..] {
                assert!(!foot(&a.bbox).grow(-2e-3).overlaps(&foot(&o.bbox)), "{tag}: {} overlaps {}", a.id, o.id);
            }
        }
        // Reachable: on the grid, in the room, clear of inflated footprints, 4-connected, non-empty.
        let low = |o: &&SceneObject| o.kind.is_any(&["Cabinet", "Drawer", "StoveBurner"]) && o.bbox.min.y < 1.0;
        let blockers: Vec<R> = standing.iter().copied().chain(s.objects.iter().filter(low)).map(|o| foot(&o.bbox).grow(r - 1e-3)).collect();
        for &(x, z) in &s.reachable {
            assert!((x / 0.25).round() * 0.25 == x && (z / 0.25).round() * 0.25 == z, "{tag}: ({x}, {z}) off the grid");
            assert!(x >= b.min.x + m - 1e-3 && x <= b.max.x - m + 1e-3 && z >= b.min.z + m - 1e-3 && z <= b.max.z - m + 1e-3);
            assert!(!blockers.iter().any(|f| x > f.x0 && x < f.x1 && z > f.z0 && z < f.z1), "{tag}: ({x}, {z}) blocked");
        }
        let keys: HashSet<(i32, i32)> = s.reachable.iter().map(|&(x, z)| ((x * 4.0) as i32, (z * 4.0) as i32)).collect();
        let start = *keys.iter().min().expect("reachable is empty");
        let (mut seen, mut stack) = (HashSet::from([start]), vec![start]);
        while let Some((x, z)) = stack.pop() {
            stack.extend([(x + 1, z), (x - 1, z), (x, z + 1), (x, z - 1)].into_iter().filter(|n| keys.contains(n) && seen.insert(*n)));
        }
        assert!(seen.len() == keys.len() && keys.len() == s.reachable.len(), "{tag}: reachable not connected or repeated");
        let a = s.agent_start.expect("agent start");
        assert!(s.reachable.contains(&(a.x, a.z)) && a.rotation % 90.0 == 0.0 && a.rotation < 360.0 && a.horizon == 0.0);
        assert!(s.agent_y == 0.901 && s.floor_y == 0.0 && s.grid_size == 0.25 && s.notes.is_empty());
        assert_eq!(s.labels, SceneLabels::default());
    }

    #[test]
    fn same_seed_same_kitchen_and_seeds_differ() {
        let cfg = ProcgenConfig::default();
        let scenes: Vec<Scene> = (0..30).map(|seed| generate(&cfg, seed)).collect();
        for (seed, a) in scenes.iter().enumerate() {
            assert_eq!((a, a.name.clone()), (&generate(&cfg, seed as u64), format!("Proc{seed:04}")));
            assert!(scenes[..seed].iter().all(|b| b.objects != a.objects && b.bounds != a.bounds), "seed {seed} repeats");
        }
        let named = generate_named(&cfg, 7, "Kitchen");
        assert_eq!((named.name.as_str(), &named.objects), ("Kitchen", &scenes[7].objects));
    }

    #[test]
    fn default_kitchens_are_plausible_and_have_the_key_types() {
        let cfg = ProcgenConfig::default();
        for seed in 0..200 {
            let s = generate(&cfg, seed);
            check(&s, &cfg);
            let (c, tag, b) = (counts(&s), &s.name, s.bounds.size());
            let n = |t: &str| c.get(t).copied().unwrap_or(0);
            assert_eq!(
                [n("Fridge"), n("StoveBurner"), n("StoveKnob"), n("LightSwitch"), n("Floor"), n("GarbageCan")],
                [1, 4, 4, 1, 1, 1],
                "{tag}"
            );
            assert_eq!([n("Sink"), n("SinkBasin"), n("Faucet"), n("Microwave"), n("CoffeeMachine"), n("Toaster")], [1; 6], "{tag}");
            assert!(n("CounterTop") >= 1 && n("Window") >= 1 && n("Cabinet") >= 2, "{tag}");
            SMALL.iter().filter(|t| t.3 == 1.0).for_each(|t| assert_eq!(n(t.0), 1, "{tag}: {}", t.0));
            assert!((45..=95).contains(&s.objects.len()), "{tag}: {} objects", s.objects.len());
            assert!((MIN_REACHABLE..=MAX_REACHABLE).contains(&s.reachable.len()), "{tag}: {} cells", s.reachable.len());
            assert!((3.5..=6.0).contains(&b.x) && (3.5..=6.0).contains(&b.z) && (2.59..=3.11).contains(&b.y), "{tag}: {b:?}");
        }
    }

    #[test]
    fn extreme_configs_never_panic_and_stay_plausible() {
        let d = ProcgenConfig::default;
        let configs = [
            ProcgenConfig { room_x: [3.0, 3.0], room_z: [3.0, 3.2], room_height: [2.2, 2.3], ..d() },
            ProcgenConfig { room_x: [9.0, 10.0], room_z: [9.0, 10.0], room_height: [3.8, 4.0], island_prob: 1.0, table_prob: 1.0, ..d() },
            ProcgenConfig { counter_walls: [1, 1], room_x: [3.0, 4.0], room_z: [3.0, 4.0], windows: [0, 0], ..d() },
            ProcgenConfig { counter_walls: [3, 3], seats: [4, 4], windows: [3, 3], island_prob: 1.0, table_prob: 1.0, ..d() },
            ProcgenConfig {
                seats: [0, 0],
                upper_cabinet_prob: 0.0,
                optional_object_rate: 3.0,
                agent_radius: 0.35,
                wall_clearance: 0.35,
                ..d()
            },
            ProcgenConfig { optional_object_rate: 0.0, agent_radius: 0.1, wall_clearance: 0.1, upper_cabinet_prob: 1.0, ..d() },
            ProcgenConfig { room_x: [3.0, 3.0], room_z: [3.0, 3.0], counter_walls: [3, 3], wall_clearance: 1.0, ..d() },
        ];
        for (i, cfg) in configs.iter().enumerate() {
            cfg.validate().unwrap();
            for seed in 0..40 {
                let s = generate_named(cfg, seed, &format!("C{i}S{seed}"));
                check(&s, cfg);
                assert_eq!(counts(&s).get("Fridge"), Some(&1));
            }
        }
        // A config that fails validation is clamped, not a panic.
        let bad = ProcgenConfig { room_x: [f32::NAN, 50.0], counter_walls: [9, 0], agent_radius: -1.0, ..d() };
        assert!(bad.validate().is_err());
        check(&generate(&bad, 3), &ProcgenConfig { agent_radius: 0.1, ..d() });
    }

    #[test]
    fn small_objects_follow_the_real_receptacles() {
        let mut on: HashMap<(&str, &str), usize> = HashMap::new();
        for seed in 0..50 {
            let s = generate(&ProcgenConfig::default(), seed);
            for o in s.objects.iter().filter(|o| o.pickupable) {
                assert_eq!(o.parents.len(), 1, "{}", o.id);
                *on.entry((o.kind.name(), s.objects[o.parents[0] as usize].kind.name())).or_insert(0) += 1;
            }
        }
        let get = |a, b| on.get(&(a, b)).copied().unwrap_or(0);
        assert!(get("Egg", "Fridge") > get("Egg", "CounterTop") && get("Pan", "StoveBurner") > 5);
        assert!(get("Fork", "Drawer") > 0 && get("Cup", "Cabinet") > 0 && get("DishSponge", "SinkBasin") > 0);
        // Only the rare last-resort placement puts a type where the real kitchens never do.
        assert!(get("Bread", "Fridge") + get("SoapBottle", "DiningTable") + get("Egg", "Drawer") <= 2);
    }

    #[test]
    fn layout_json_round_trips() {
        for seed in [0, 1, 42, 1234] {
            let s = generate(&ProcgenConfig::default(), seed);
            let t = Scene::from_json_str(&s.to_layout_json().to_string(), Path::new("proc.json")).unwrap();
            assert_eq!(s.objects, t.objects);
            assert_eq!((&s.reachable, s.bounds, s.agent_start, s.agent_y), (&t.reachable, t.bounds, t.agent_start, t.agent_y));
            assert!(t.notes.is_empty(), "{:?}", t.notes);
        }
    }

    #[test]
    fn validation_names_the_wrong_field() {
        let d = ProcgenConfig::default;
        assert!(d().validate().is_ok());
        let cases = [
            (ProcgenConfig { room_x: [6.5, 6.0], ..d() }, "room_x"),
            (ProcgenConfig { room_z: [2.0, 5.0], ..d() }, "room_z"),
            (ProcgenConfig { room_height: [2.5, f32::NAN], ..d() }, "room_height"),
            (ProcgenConfig { counter_walls: [0, 2], ..d() }, "counter_walls"),
            (ProcgenConfig { table_prob: 1.5, ..d() }, "table_prob"),
            (ProcgenConfig { seats: [3, 2], ..d() }, "seats"),
            (ProcgenConfig { windows: [0, 4], ..d() }, "windows"),
            (ProcgenConfig { agent_radius: 0.5, ..d() }, "agent_radius"),
            (ProcgenConfig { wall_clearance: 0.15, ..d() }, "wall_clearance"),
        ];
        for (cfg, field) in cases {
            let e = cfg.validate().unwrap_err();
            assert_eq!(e.key(), format!("procgen.{field}"), "{e}");
        }
        let cfg: ProcgenConfig = serde_json::from_str(r#"{"room_x": [4.0, 5.0]}"#).unwrap();
        assert_eq!(cfg, ProcgenConfig { room_x: [4.0, 5.0], ..d() });
        let e = serde_json::from_str::<ProcgenConfig>(r#"{"room_w": [4.0, 5.0]}"#).unwrap_err();
        assert!(e.to_string().contains("room_w"), "{e}");
    }
}
