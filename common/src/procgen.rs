//! Procedural kitchens: a seeded, deterministic generator of iTHOR-like kitchen layouts,
//! the embedded default scene source that needs no external file.
//!
//! This module owns [`ProcgenConfig`] (what a config file may say about procedural
//! scenes), its validation, and [`generate`] / [`generate_named`], which turn a config and
//! a seed into a [`Scene`] of the same form the real `FloorPlanN.json` kitchens load into.
//!
//! A kitchen is a rectangular room (the walls are the room bounds; iTHOR has no wall
//! objects) with a `Floor`, counter runs along one to three walls (`CounterTop` slabs over
//! lower `Cabinet`s and `Drawer`s, upper `Cabinet`s on the wall), a `Fridge` in a corner, a
//! stove (4 `StoveBurner`s, 4 `StoveKnob`s at its front), a `Sink` with its `SinkBasin` and
//! a `Faucet`, counter appliances, an optional island and dining table with seats,
//! `Window`s, one `LightSwitch`, a `GarbageCan` and the small objects of every real kitchen
//! resting on or in receptacles. Types, counts, sizes, heights and the receptacles each
//! small object lies on follow the 30 real iTHOR kitchens (the tables below say which
//! statistic they come from). `reachable` is the 0.25 m grid of agent positions clear of
//! every floor-standing footprint, reduced to the component holding `agent_start`.
//!
//! Every box coordinate is a multiple of 1/1024 m, so a scene survives
//! `Scene::to_layout_json` -> `Scene::from_json_str` bit for bit.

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
/// Generation attempts per scene before the last attempt is returned as it is.
const ATTEMPTS: u32 = 12;
/// An attempt is accepted only with at least this many reachable cells (the smallest real
/// kitchen, FloorPlan25, has 37).
const MIN_REACHABLE: usize = 40;

/// What a config may say about procedural kitchens. Ranges are `[min, max]`, drawn uniformly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProcgenConfig {
    /// Room extent along x in metres (real kitchens: floors of 3.1-8.4 m, most 3.5-6 m).
    pub room_x: [f32; 2],
    /// Room extent along z in metres.
    pub room_z: [f32; 2],
    /// Ceiling height in metres (real scene bounds: 2.4-3.9 m, median 3.0 m).
    pub room_height: [f32; 2],
    /// Number of walls with a counter run (1 = straight, 2 = L or galley, 3 = U).
    pub counter_walls: [u32; 2],
    /// Probability of a free-standing island counter with stools.
    pub island_prob: f32,
    /// Probability of a dining table (16 of the 30 real kitchens have one).
    pub table_prob: f32,
    /// Number of chairs or stools at the table.
    pub seats: [u32; 2],
    /// Number of windows (real: 0-3, 26 of 30 kitchens have at least one).
    pub windows: [u32; 2],
    /// Probability that a counter run has upper cabinets on its wall.
    pub upper_cabinet_prob: f32,
    /// Multiplier on the real frequency of the optional small objects (Kettle, Ladle, ...).
    pub optional_object_rate: f32,
    /// Agent radius in metres: reachable cells keep this distance from walls and furniture.
    pub agent_radius: f32,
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
        }
    }
}

fn check_range(field: &str, r: [f32; 2], lo: f32, hi: f32) -> Result<(), String> {
    if !(r[0] >= lo && r[1] <= hi) {
        return Err(format!("procgen.{field} = {r:?}: both ends must lie in [{lo}, {hi}]"));
    }
    if r[0] > r[1] {
        return Err(format!("procgen.{field} = {r:?}: min is larger than max"));
    }
    Ok(())
}

fn check_count(field: &str, r: [u32; 2], lo: u32, hi: u32) -> Result<(), String> {
    if r[0] < lo || r[1] > hi || r[0] > r[1] {
        return Err(format!("procgen.{field} = {r:?}: needs {lo} <= min <= max <= {hi}"));
    }
    Ok(())
}

fn check_value(field: &str, v: f32, lo: f32, hi: f32) -> Result<(), String> {
    if !(v >= lo && v <= hi) {
        return Err(format!("procgen.{field} = {v}: must lie in [{lo}, {hi}]"));
    }
    Ok(())
}

impl ProcgenConfig {
    /// Checks every field; the error names the first wrong field and why it is wrong.
    pub fn validate(&self) -> Result<(), String> {
        check_range("room_x", self.room_x, 3.0, 10.0)?;
        check_range("room_z", self.room_z, 3.0, 10.0)?;
        check_range("room_height", self.room_height, 2.2, 4.0)?;
        check_count("counter_walls", self.counter_walls, 1, 3)?;
        check_value("island_prob", self.island_prob, 0.0, 1.0)?;
        check_value("table_prob", self.table_prob, 0.0, 1.0)?;
        check_count("seats", self.seats, 0, 4)?;
        check_count("windows", self.windows, 0, 3)?;
        check_value("upper_cabinet_prob", self.upper_cabinet_prob, 0.0, 1.0)?;
        check_value("optional_object_rate", self.optional_object_rate, 0.0, 3.0)?;
        check_value("agent_radius", self.agent_radius, 0.1, 0.35)?;
        Ok(())
    }

    /// The config with every field forced into its valid range (NaN takes the default),
    /// so that generation never panics even on a config that was not validated.
    fn clamped(&self) -> ProcgenConfig {
        let d = ProcgenConfig::default();
        let v = |x: f32, lo: f32, hi: f32, def: f32| if x.is_nan() { def } else { x.clamp(lo, hi) };
        let r = |x: [f32; 2], lo: f32, hi: f32, def: [f32; 2]| {
            let a = v(x[0], lo, hi, def[0]);
            [a, v(x[1], lo, hi, def[1]).max(a)]
        };
        let c = |x: [u32; 2], lo: u32, hi: u32| {
            let a = x[0].clamp(lo, hi);
            [a, x[1].clamp(a, hi)]
        };
        ProcgenConfig {
            room_x: r(self.room_x, 3.0, 10.0, d.room_x),
            room_z: r(self.room_z, 3.0, 10.0, d.room_z),
            room_height: r(self.room_height, 2.2, 4.0, d.room_height),
            counter_walls: c(self.counter_walls, 1, 3),
            island_prob: v(self.island_prob, 0.0, 1.0, d.island_prob),
            table_prob: v(self.table_prob, 0.0, 1.0, d.table_prob),
            seats: c(self.seats, 0, 4),
            windows: c(self.windows, 0, 3),
            upper_cabinet_prob: v(self.upper_cabinet_prob, 0.0, 1.0, d.upper_cabinet_prob),
            optional_object_rate: v(self.optional_object_rate, 0.0, 3.0, d.optional_object_rate),
            agent_radius: v(self.agent_radius, 0.1, 0.35, d.agent_radius),
        }
    }
}

/// The conventional name of the procedural scene with index `i`: `Proc0007`.
pub fn proc_name(i: u64) -> String {
    format!("Proc{i:04}")
}

/// Generates the kitchen for `seed`, named [`proc_name`]`(seed)`. Deterministic for
/// `(cfg, seed)`; different seeds give different kitchens.
pub fn generate(cfg: &ProcgenConfig, seed: u64) -> Scene {
    generate_named(cfg, seed, &proc_name(seed))
}

/// Generates the kitchen for `seed` under the given scene name (the name does not change
/// the layout). Never panics; a config outside its valid ranges is clamped into them.
pub fn generate_named(cfg: &ProcgenConfig, seed: u64, name: &str) -> Scene {
    let cfg = cfg.clamped();
    let mut rng = Pcg64::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
    let mut last = None;
    for attempt in 0..ATTEMPTS {
        let mut b = Builder::new(&cfg, Pcg64::seed_from_u64(rng.gen()), attempt >= ATTEMPTS / 2);
        let ok = b.build();
        let scene = b.finish(name);
        if ok && scene.reachable.len() >= MIN_REACHABLE {
            return scene;
        }
        last = Some(scene);
    }
    last.expect("ATTEMPTS > 0")
}

// ---- small tables from the real kitchens -------------------------------------------------

/// Where a small object may lie: counter top, dining table, fridge shelf, sink basin,
/// cabinet, drawer, stove burner (the index into `Small::weights`).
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

struct Small {
    name: &'static str,
    /// Median box size over the 120 iTHOR scenes (object_type_aabb_sizes_ithor120.json).
    size: [f32; 3],
    /// How often the type's parent receptacle in FloorPlan1-30 is a counter, table, fridge,
    /// sink, cabinet, drawer, burner (the `Recep` order).
    weights: [u8; 7],
    /// Fraction of the 30 real kitchens that hold the type (1 = every kitchen).
    freq: f32,
}

const fn sm(name: &'static str, size: [f32; 3], weights: [u8; 7], freq: f32) -> Small {
    Small { name, size, weights, freq }
}

const SMALL: &[Small] = &[
    sm("Apple", [0.115, 0.106, 0.110], [16, 6, 5, 3, 0, 0, 0], 1.0),
    sm("Bowl", [0.193, 0.087, 0.193], [18, 9, 0, 0, 3, 0, 0], 1.0),
    sm("Bread", [0.244, 0.136, 0.287], [21, 9, 0, 0, 0, 0, 0], 1.0),
    sm("ButterKnife", [0.205, 0.007, 0.205], [24, 1, 0, 1, 0, 2, 0], 1.0),
    sm("Cup", [0.114, 0.146, 0.113], [16, 5, 0, 3, 6, 0, 0], 1.0),
    sm("DishSponge", [0.094, 0.026, 0.139], [16, 0, 0, 12, 0, 0, 0], 1.0),
    sm("Egg", [0.069, 0.060, 0.065], [6, 0, 17, 7, 0, 0, 0], 1.0),
    sm("Fork", [0.034, 0.020, 0.248], [17, 2, 0, 5, 0, 5, 0], 1.0),
    sm("Knife", [0.249, 0.014, 0.253], [17, 3, 0, 4, 0, 5, 0], 1.0),
    sm("Lettuce", [0.192, 0.152, 0.201], [10, 4, 8, 8, 0, 0, 0], 1.0),
    sm("Mug", [0.110, 0.104, 0.103], [16, 7, 0, 5, 3, 0, 0], 1.0),
    sm("Pan", [0.280, 0.049, 0.403], [13, 2, 0, 0, 4, 0, 17], 1.0),
    sm("PepperShaker", [0.067, 0.114, 0.067], [27, 2, 0, 0, 0, 0, 0], 1.0),
    sm("Plate", [0.243, 0.023, 0.245], [14, 7, 0, 1, 5, 0, 0], 1.0),
    sm("Pot", [0.305, 0.160, 0.305], [13, 4, 0, 1, 3, 0, 10], 1.0),
    sm("Potato", [0.099, 0.076, 0.107], [18, 8, 2, 2, 0, 0, 0], 1.0),
    sm("SaltShaker", [0.068, 0.111, 0.068], [27, 2, 0, 0, 0, 0, 0], 1.0),
    sm("SoapBottle", [0.112, 0.238, 0.118], [29, 0, 0, 0, 1, 0, 0], 1.0),
    sm("Spatula", [0.261, 0.018, 0.180], [27, 0, 0, 1, 0, 1, 0], 1.0),
    sm("Spoon", [0.041, 0.019, 0.207], [17, 2, 0, 5, 0, 5, 0], 1.0),
    sm("Tomato", [0.123, 0.104, 0.127], [13, 6, 6, 5, 0, 0, 0], 1.0),
    sm("Kettle", [0.197, 0.187, 0.209], [10, 1, 0, 0, 1, 0, 3], 0.50),
    sm("PaperTowelRoll", [0.078, 0.215, 0.065], [10, 0, 0, 0, 0, 0, 0], 0.33),
    sm("WineBottle", [0.088, 0.326, 0.088], [5, 3, 1, 0, 1, 0, 0], 0.33),
    sm("Ladle", [0.205, 0.056, 0.233], [9, 1, 0, 0, 0, 1, 0], 0.33),
    sm("HousePlant", [0.357, 0.560, 0.371], [9, 2, 0, 0, 0, 0, 0], 0.33), // kitchen median height
    sm("Bottle", [0.107, 0.254, 0.107], [3, 2, 0, 0, 0, 0, 0], 0.23),
    sm("Vase", [0.182, 0.244, 0.182], [3, 0, 0, 0, 0, 0, 0], 0.20),
    sm("CellPhone", [0.142, 0.010, 0.167], [2, 1, 0, 0, 0, 0, 0], 0.13),
    sm("CreditCard", [0.097, 0.005, 0.077], [3, 0, 0, 0, 0, 0, 0], 0.10),
    sm("SprayBottle", [0.071, 0.246, 0.113], [0, 0, 0, 0, 2, 0, 0], 0.07),
    sm("Book", [0.293, 0.030, 0.312], [2, 0, 0, 0, 0, 0, 0], 0.07),
];

/// Types whose simulator objects are receptacles / openable (FloorPlan1-30 flags);
/// every type of `SMALL` but `HousePlant` is pickupable.
const RECEPTACLES: &[&str] = &[
    "Floor", "CounterTop", "Cabinet", "Drawer", "Fridge", "Microwave", "CoffeeMachine", "Toaster",
    "StoveBurner", "SinkBasin", "DiningTable", "Stool", "Chair", "GarbageCan", "Bowl", "Cup",
    "Mug", "Pan", "Plate", "Pot",
];
const OPENABLE: &[&str] = &["Cabinet", "Drawer", "Fridge", "Microwave", "Kettle", "Book"];
/// Types that stand on the floor and get the `Floor` as parent, as in the real data.
const ON_FLOOR: &[&str] = &["Fridge", "DiningTable", "Stool", "Chair", "GarbageCan"];

// ---- geometry helpers -------------------------------------------------------------------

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

/// Rounds to a multiple of 1/1024 m so centre/size arithmetic in f32 is exact.
fn q(v: f32) -> f32 {
    (v * 1024.0).round() / 1024.0
}

fn uni(rng: &mut Pcg64, a: f32, b: f32) -> f32 {
    if b > a {
        rng.gen_range(a..b)
    } else {
        a
    }
}

/// The room, with walls numbered counter-clockwise seen from above: 0 at z = z0, 1 at
/// x = x1, 2 at z = z1, 3 at x = x0. A wall frame has `u` along the wall (its `u = len`
/// end is the corner with the next wall's `u = 0`) and `v` from the wall into the room.
struct Room {
    x0: f32,
    z0: f32,
    x1: f32,
    z1: f32,
    h: f32,
}

impl Room {
    fn len(&self, w: usize) -> f32 {
        if w % 2 == 0 {
            self.x1 - self.x0
        } else {
            self.z1 - self.z0
        }
    }
    fn pt(&self, w: usize, u: f32, v: f32) -> (f32, f32) {
        match w % 4 {
            0 => (self.x0 + u, self.z0 + v),
            1 => (self.x1 - v, self.z0 + u),
            2 => (self.x1 - u, self.z1 - v),
            _ => (self.x0 + v, self.z1 - u),
        }
    }
    /// The footprint of `[u0, u1] x [v0, v1]` in wall `w`'s frame.
    fn rect(&self, w: usize, u0: f32, u1: f32, v0: f32, v1: f32) -> R {
        let (ax, az) = self.pt(w, u0, v0);
        let (bx, bz) = self.pt(w, u1, v1);
        R { x0: ax.min(bx), z0: az.min(bz), x1: ax.max(bx), z1: az.max(bz) }
    }
    fn floor(&self) -> R {
        R { x0: self.x0, z0: self.z0, x1: self.x1, z1: self.z1 }
    }
}

/// A counter run along a wall: `[u0, u1]` deep `depth`; `[c0, c1]` is the part outside a
/// corner square shared with the next run.
struct Run {
    wall: usize,
    u0: f32,
    u1: f32,
    c0: f32,
    c1: f32,
}

/// A place small objects can go: `rect` at height `y`, holding objects up to `max_h` tall;
/// `back` is `(wall, u0, u1, v0)` for counters along a wall (appliances stand at the back).
struct Surf {
    parent: usize,
    kind: Recep,
    rect: R,
    y: f32,
    max_h: f32,
    back: Option<(usize, f32, f32, f32)>,
}

struct Obj {
    kind: &'static str,
    bbox: Aabb,
    parent: Option<usize>,
}

struct Builder<'a> {
    cfg: &'a ProcgenConfig,
    rng: Pcg64,
    bare: bool,
    room: Room,
    /// Counter top height (real CounterTop tops: 0.92-0.94 m quartiles).
    yc: f32,
    /// Counter slab depth from the wall.
    dc: f32,
    /// Upper cabinet bottom (real upper Cabinet bottoms: 1.44-1.64 m quartiles).
    ub: f32,
    objs: Vec<Obj>,
    blocked: Vec<R>,
    tall: Vec<R>,
    content: Vec<Aabb>,
    surfs: Vec<Surf>,
    runs: Vec<Run>,
    windows: Vec<(usize, f32, f32)>,
    stove: Option<(usize, f32, f32)>,
    built_in_microwave: bool,
}

impl<'a> Builder<'a> {
    fn new(cfg: &'a ProcgenConfig, mut rng: Pcg64, bare: bool) -> Self {
        let w = q(uni(&mut rng, cfg.room_x[0], cfg.room_x[1]));
        let d = q(uni(&mut rng, cfg.room_z[0], cfg.room_z[1]));
        let h = q(uni(&mut rng, cfg.room_height[0], cfg.room_height[1]));
        let x0 = q(-w / 2.0 + uni(&mut rng, -0.6, 0.6));
        let z0 = q(-d / 2.0 + uni(&mut rng, -0.6, 0.6));
        let room = Room { x0, z0, x1: x0 + w, z1: z0 + d, h };
        let (yc, dc) = (uni(&mut rng, 0.90, 0.95), uni(&mut rng, 0.60, 0.66));
        let ub = uni(&mut rng, 1.45, 1.62).min(h - 0.85);
        Builder {
            cfg, rng, bare, room, yc, dc, ub,
            objs: Vec::new(), blocked: Vec::new(), tall: Vec::new(), content: Vec::new(),
            surfs: Vec::new(), runs: Vec::new(), windows: Vec::new(), stove: None,
            built_in_microwave: false,
        }
    }

    fn add(&mut self, kind: &'static str, bbox: Aabb, parent: Option<usize>) -> usize {
        self.objs.push(Obj { kind, bbox, parent });
        self.objs.len() - 1
    }

    fn free(&self, r: &R, gap: f32) -> bool {
        r.inside(&self.room.floor()) && !self.blocked.iter().any(|b| b.grow(gap).overlaps(r))
    }

    fn clear(&self, b: &Aabb) -> bool {
        !self.content.iter().any(|c| c.overlap_volume(b) > 1e-7)
    }

    /// Builds the whole kitchen; false when a required part found no place.
    fn build(&mut self) -> bool {
        let fl = self.room.floor().boxed(-0.1, 0.0);
        self.add("Floor", fl, None);
        let mut ok = self.counters();
        self.place_windows();
        self.upper_cabinets();
        if !self.bare && self.rng.gen_bool(self.cfg.island_prob as f64) {
            self.island();
        }
        if !self.bare && self.rng.gen_bool(self.cfg.table_prob as f64) {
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
            let p = (s.freq * if s.freq < 1.0 { self.cfg.optional_object_rate } else { 1.0 }).min(1.0);
            if self.rng.gen_bool(p as f64) {
                let placed = self.small(s);
                ok &= placed || s.freq < 1.0;
            }
        }
        ok
    }

    /// Counter runs, fridge, stove, sink and faucet, lower cabinets and drawers.
    fn counters(&mut self) -> bool {
        let cfg = self.cfg;
        let w0 = self.rng.gen_range(0..4usize);
        let mut k = self.rng.gen_range(cfg.counter_walls[0]..=cfg.counter_walls[1]) as usize;
        let galley = k == 2 && self.rng.gen_bool(0.25);
        // Fridge in the corner at u = 0 of wall w0 (real Fridge: 0.7-0.86 x 1.77-1.98 x 0.8-1.1).
        let (fw, fd) = (uni(&mut self.rng, 0.70, 0.86), uni(&mut self.rng, 0.75, 0.95));
        let fh = uni(&mut self.rng, 1.75, 1.98).min(self.room.h - 0.3);
        let fg = uni(&mut self.rng, 0.0, 0.08);
        let fr = self.room.rect(w0, fg, fg + fw, 0.02, 0.02 + fd);
        let fridge = self.add("Fridge", fr.boxed(0.0, fh), Some(0));
        self.blocked.push(fr);
        self.tall.push(fr);
        let inner = fr.grow(-0.07);
        for (a, b) in [(0.08, 0.40), (0.40, 0.62), (0.62, 0.86)] {
            let surf = Surf { parent: fridge, kind: Recep::Fridge, rect: inner, y: fh * a, max_h: fh * (b - a) - 0.03, back: None };
            self.surfs.push(surf);
        }
        // Per wall: the length a run with a free end aims at (real counter tops total a median
        // 4.3 m per kitchen), the free-end margin, and the gap after a shared corner (0 = joined).
        let target: [f32; 4] = std::array::from_fn(|_| uni(&mut self.rng, 1.0, 3.0));
        let margin: [f32; 4] = std::array::from_fn(|_| if self.rng.gen_bool(0.3) { 0.0 } else { uni(&mut self.rng, 0.2, 1.0) });
        let gap: [f32; 4] = std::array::from_fn(|_| if self.rng.gen_bool(0.6) { 0.0 } else { uni(&mut self.rng, 0.3, 1.2) });
        let sw = uni(&mut self.rng, 0.70, 0.80);
        // Walls with runs; add adjacent walls while the counters are too short (< 2.4 m).
        let walls = loop {
            let walls: Vec<usize> = if galley { vec![w0, w0 + 2] } else { (w0..w0 + k).collect() };
            let mut total = -sw;
            let mut runs = Vec::new();
            for (i, &w) in walls.iter().enumerate() {
                let (w, len) = (w % 4, self.room.len(w));
                let owns_end = !galley && i + 1 < walls.len();
                let u0 = match i {
                    0 => fg + fw + 0.03,
                    _ if galley => margin[(w + 3) % 4],
                    _ => self.dc + gap[(w + 3) % 4],
                };
                let mut u1 = match (owns_end, gap[w] > 0.0) {
                    (true, false) => len,
                    (true, true) => len - margin[w] * 0.8,
                    _ => (len - margin[w]).min(u0 + target[w] + if i == 0 { sw + 0.6 } else { 0.0 }),
                };
                if u1 - u0 < if i == 0 { sw + 0.7 } else { 0.8 } {
                    u1 = if owns_end && gap[w] > 0.0 { len - margin[w] * 0.8 } else { len };
                }
                let c1 = if owns_end && gap[w] == 0.0 { u1 - self.dc } else { u1 };
                total += u1 - u0;
                runs.push(Run { wall: w, u0, u1, c0: u0, c1 });
            }
            if total >= 2.4 || galley || k >= cfg.counter_walls[1] as usize {
                break runs;
            }
            k += 1;
        };
        self.runs = walls;
        for r in &self.runs {
            let rect = self.room.rect(r.wall, r.u0, r.u1, 0.0, self.dc);
            self.blocked.push(rect);
        }
        // Stove: a gap in one run, with 4 burners and 4 knobs at its front.
        let cands: Vec<usize> = (0..self.runs.len()).filter(|&i| self.runs[i].c1 - self.runs[i].c0 >= sw + 0.6).collect();
        let si = match (cands.contains(&0) && self.rng.gen_bool(0.6), cands.choose(&mut self.rng)) {
            (true, _) => 0,
            (false, Some(&i)) => i,
            (false, None) => (0..self.runs.len()).max_by(|&a, &b| {
                let l = |i: usize| self.runs[i].c1 - self.runs[i].c0;
                l(a).total_cmp(&l(b))
            }).unwrap_or(0),
        };
        let (sw_, c0, c1) = (self.runs[si].wall, self.runs[si].c0, self.runs[si].c1);
        let free = (c1 - c0 - sw).max(0.0);
        let s0 = c0 + if free >= 1.0 { uni(&mut self.rng, 0.5, free - 0.5) } else { free };
        self.stove = Some((sw_, s0, s0 + sw));
        let (yc, dc) = (self.yc, self.dc);
        let bs = uni(&mut self.rng, 0.19, 0.25); // real StoveBurner: 0.2-0.26 m square
        let mid = s0 + sw / 2.0;
        for (du, v) in [(-0.15, 0.17), (0.15, 0.17), (-0.15, 0.43), (0.15, 0.43)] {
            let r = self.room.rect(sw_, mid + du - bs / 2.0, mid + du + bs / 2.0, v - bs / 2.0, v + bs / 2.0);
            let b = self.add("StoveBurner", r.boxed(yc, yc + 0.03), None);
            self.surfs.push(Surf { parent: b, kind: Recep::Burner, rect: r, y: yc + 0.03, max_h: 0.5, back: None });
        }
        for du in [-0.225, -0.075, 0.075, 0.225] {
            let r = self.room.rect(sw_, mid + du - 0.035, mid + du + 0.035, dc - 0.035, dc + 0.035);
            self.add("StoveKnob", r.boxed(yc - 0.09, yc - 0.02), None);
        }
        if self.rng.gen_bool(0.4) && self.ub + 0.4 < self.room.h {
            let r = self.room.rect(sw_, mid - 0.31, mid + 0.31, 0.0, 0.4);
            let b = r.boxed(self.ub, self.ub + 0.35);
            self.add("Microwave", b, None);
            self.content.push(b);
            self.built_in_microwave = true;
        }
        // Counter tops: each run, cut at the stove.
        let mut segs = Vec::new();
        for (i, r) in self.runs.iter().enumerate() {
            let parts = if i == si { vec![(r.u0, s0), (s0 + sw, r.u1)] } else { vec![(r.u0, r.u1)] };
            segs.extend(parts.into_iter().filter(|p| p.1 - p.0 >= 0.25).map(|p| (i, p.0, p.1)));
        }
        // Sink in a segment with room for it, faucet behind it.
        let sink_w = uni(&mut self.rng, 0.55, 0.80);
        let sink_d = uni(&mut self.rng, 0.42, 0.50);
        let span = |s: &(usize, f32, f32), r: &[Run]| (s.1.max(r[s.0].c0), s.2.min(r[s.0].c1));
        let fit: Vec<usize> = (0..segs.len()).filter(|&j| { let (a, b) = span(&segs[j], &self.runs); b - a >= sink_w + 0.2 }).collect();
        let sink_seg = fit.choose(&mut self.rng).copied();
        let mut sink_span = None;
        for (j, seg) in segs.iter().enumerate() {
            let (i, a, b) = *seg;
            let w = self.runs[i].wall;
            let rect = self.room.rect(w, a, b, 0.0, dc);
            let top = self.add("CounterTop", rect.boxed(yc - 0.02, yc), None);
            let back = Some((w, a + 0.03, b - 0.03, 0.03));
            let surf = Surf { parent: top, kind: Recep::Counter, rect: rect.grow(-0.03), y: yc, max_h: self.ub - yc - 0.03, back };
            self.surfs.push(surf);
            if sink_seg == Some(j) {
                let (ca, cb) = span(seg, &self.runs);
                let su = uni(&mut self.rng, ca + 0.1, cb - 0.1 - sink_w);
                let v0 = uni(&mut self.rng, 0.08, 0.12);
                let sr = self.room.rect(w, su, su + sink_w, v0, v0 + sink_d);
                let sb = yc - uni(&mut self.rng, 0.18, 0.24);
                self.add("Sink", sr.boxed(sb, yc), None);
                let basin = self.add("SinkBasin", sr.grow(-0.04).boxed(sb + 0.04, yc - 0.02), None);
                self.surfs.push(Surf { parent: basin, kind: Recep::Sink, rect: sr.grow(-0.05), y: sb + 0.04, max_h: 0.25, back: None });
                self.content.push(sr.boxed(yc, yc + 1.0));
                let fwid = uni(&mut self.rng, 0.15, 0.22) / 2.0;
                let c = su + sink_w / 2.0;
                let fb = self.room.rect(w, c - fwid, c + fwid, 0.0, v0 - 0.01).boxed(yc, yc + uni(&mut self.rng, 0.2, 0.32));
                self.add("Faucet", fb, Some(top));
                self.content.push(fb);
                sink_span = Some((w, su, su + sink_w, sb));
                if self.cfg.windows[1] > 0 && self.rng.gen_bool(0.6) {
                    let ww = uni(&mut self.rng, 0.8, 1.4).min(self.room.len(w) - 0.2) / 2.0;
                    let cu = c.clamp(ww + 0.1, self.room.len(w) - ww - 0.1);
                    self.window(w, cu - ww, cu + ww);
                }
            }
        }
        // Lower cabinets and drawers in columns of about 0.5 m under each segment.
        for &(i, a, b) in &segs {
            let (w, a, b) = (self.runs[i].wall, a.max(self.runs[i].c0), b.min(self.runs[i].c1));
            if b - a < 0.25 {
                continue;
            }
            let n = ((b - a) / 0.6).round().max(1.0) as usize;
            let cw = (b - a) / n as f32;
            for c in 0..n {
                let (u0, u1) = (a + cw * c as f32 + 0.01, a + cw * (c + 1) as f32 - 0.01);
                let r = self.room.rect(w, u0, u1, 0.12, dc - 0.01);
                let under_sink = matches!(sink_span, Some((sw2, s0, s1, _)) if sw2 == w && u0 < s1 + 0.02 && u1 > s0 - 0.02);
                let bands: Vec<(&'static str, f32, f32)> = if under_sink {
                    let sb = sink_span.map_or(yc - 0.2, |s| s.3);
                    vec![("Cabinet", 0.10, sb - 0.02)]
                } else {
                    let top = yc - 0.05;
                    match self.rng.gen_range(0..10) {
                        0..=5 => vec![("Cabinet", 0.10, top)],
                        6..=8 => vec![("Drawer", top - 0.14, top), ("Cabinet", 0.10, top - 0.16)],
                        _ => {
                            let h = (top - 0.10) / 3.0;
                            (0..3).map(|j| ("Drawer", 0.10 + h * j as f32 + 0.01, 0.10 + h * (j + 1) as f32 - 0.01)).collect()
                        }
                    }
                };
                for (kind, y0, y1) in bands {
                    self.storage(kind, r, y0, y1);
                }
            }
        }
        sink_span.is_some()
    }

    /// A cabinet or drawer box with its interior as a surface.
    fn storage(&mut self, kind: &'static str, r: R, y0: f32, y1: f32) {
        let i = self.add(kind, r.boxed(y0, y1), None);
        let (recep, lift, room) = if kind == "Drawer" { (Recep::Drawer, 0.01, 0.02) } else { (Recep::Cabinet, 0.02, 0.06) };
        let surf = Surf { parent: i, kind: recep, rect: r.grow(-0.03), y: y0 + lift, max_h: y1 - y0 - room, back: None };
        self.surfs.push(surf);
    }

    fn window(&mut self, w: usize, u0: f32, u1: f32) -> bool {
        let t = uni(&mut self.rng, 0.08, 0.2);
        let r = self.room.rect(w, u0, u1, 0.0, t);
        let clash = self.windows.iter().any(|&(w2, a, b)| w2 == w && u0 < b + 0.3 && u1 > a - 0.3);
        if clash || self.tall.iter().any(|f| f.grow(0.05).overlaps(&r)) {
            return false;
        }
        // Real Window boxes: bottoms 0.85-1.15 m, tops 2.1-2.4 m.
        // Raised over a faucet or appliance below it, as long as it stays a window.
        let low = uni(&mut self.rng, self.yc + 0.07, 1.15);
        let y0 = self.content.iter().filter(|c| foot(c).overlaps(&r) && c.max.y < 1.4).fold(low, |y, c| y.max(c.max.y + 0.02));
        let y1 = uni(&mut self.rng, 2.05, 2.3).min(self.room.h - 0.1);
        let b = r.boxed(y0, y1);
        if y1 - y0 < 0.6 || !self.clear(&b) {
            return false;
        }
        self.add("Window", b, None);
        self.content.push(b);
        self.windows.push((w, u0, u1));
        true
    }

    fn place_windows(&mut self) {
        let n = self.rng.gen_range(self.cfg.windows[0]..=self.cfg.windows[1]) as usize;
        let mut tries = 0;
        while self.windows.len() < n && tries < 60 {
            tries += 1;
            let w = self.rng.gen_range(0..4usize);
            let len = self.room.len(w);
            let ww = uni(&mut self.rng, 0.8, 1.5).min(len - 0.4);
            let u0 = uni(&mut self.rng, 0.2, len - 0.2 - ww);
            self.window(w, u0, u0 + ww);
        }
    }

    /// Upper cabinets along each run's wall, leaving out windows and the stove.
    fn upper_cabinets(&mut self) {
        let uh = uni(&mut self.rng, 0.65, 0.78).min(self.room.h - 0.05 - self.ub);
        let ud = uni(&mut self.rng, 0.30, 0.36);
        for i in 0..self.runs.len() {
            if !self.rng.gen_bool(self.cfg.upper_cabinet_prob as f64) || uh < 0.3 {
                continue;
            }
            let w = self.runs[i].wall;
            let mut cuts: Vec<(f32, f32)> = self.windows.iter().filter(|x| x.0 == w).map(|x| (x.1 - 0.05, x.2 + 0.05)).collect();
            cuts.extend(self.stove.filter(|s| s.0 == w).map(|s| (s.1, s.2)));
            cuts.sort_by(|a, b| a.0.total_cmp(&b.0));
            let mut spans = Vec::new();
            let mut at = self.runs[i].u0;
            for (a, b) in cuts {
                if a > at {
                    spans.push((at, a.min(self.runs[i].u1)));
                }
                at = at.max(b);
            }
            spans.push((at, self.runs[i].u1));
            for (a, b) in spans.into_iter().filter(|s| s.1 - s.0 >= 0.3) {
                let n = ((b - a) / 0.55).round().max(1.0) as usize;
                let cw = (b - a) / n as f32;
                for c in 0..n {
                    let r = self.room.rect(w, a + cw * c as f32 + 0.01, a + cw * (c + 1) as f32 - 0.01, 0.0, ud);
                    self.storage("Cabinet", r, self.ub, self.ub + uh);
                }
            }
        }
    }

    /// A free-standing counter with cabinets on one long side and stools on the other.
    fn island(&mut self) {
        let (len, dep) = (uni(&mut self.rng, 1.2, 2.0), uni(&mut self.rng, 0.6, 0.9));
        let along_x = self.rng.gen_bool(0.5);
        let (sx, sz) = if along_x { (len, dep) } else { (dep, len) };
        let f = self.room.floor().grow(-0.9);
        for _ in 0..40 {
            let r = R::new(uni(&mut self.rng, f.x0, f.x1 - sx), uni(&mut self.rng, f.z0, f.z1 - sz), sx, sz);
            if !r.inside(&f) || !self.free(&r, 0.9) {
                continue;
            }
            self.blocked.push(r);
            let yc = self.yc;
            let top = self.add("CounterTop", r.boxed(yc - 0.02, yc), None);
            self.surfs.push(Surf { parent: top, kind: Recep::Counter, rect: r.grow(-0.03), y: yc, max_h: 1.0, back: None });
            let n = (len / 0.6).round().max(1.0) as usize;
            let cw = len / n as f32;
            for c in 0..n {
                let a = cw * c as f32 + 0.01;
                let cr = if along_x {
                    R::new(r.x0 + a, r.z0 + 0.02, cw - 0.02, 0.45)
                } else {
                    R::new(r.x0 + 0.02, r.z0 + a, 0.45, cw - 0.02)
                };
                self.storage("Cabinet", cr, 0.10, yc - 0.05);
            }
            let stools = self.rng.gen_range(1..=((len / 0.6) as u32).clamp(1, 3));
            let ss = uni(&mut self.rng, 0.34, 0.42);
            let sh = uni(&mut self.rng, 0.6, 0.76);
            for j in 0..stools {
                let a = len * (j as f32 + 0.5) / stools as f32 - ss / 2.0;
                let sr = if along_x { R::new(r.x0 + a, r.z1 + 0.05, ss, ss) } else { R::new(r.x1 + 0.05, r.z0 + a, ss, ss) };
                if self.free(&sr, 0.02) {
                    self.add("Stool", sr.boxed(0.0, sh), Some(0));
                    self.blocked.push(sr);
                }
            }
            return;
        }
    }

    /// A dining table (real: 0.83-1.47 x 0.78-1.49 m, 0.77-0.9 m high) with chairs or stools.
    fn table(&mut self) {
        let (sx, sz) = (uni(&mut self.rng, 0.85, 1.5), uni(&mut self.rng, 0.8, 1.5));
        let th = uni(&mut self.rng, 0.76, 0.9);
        let f = self.room.floor().grow(-0.05);
        for _ in 0..60 {
            let r = R::new(uni(&mut self.rng, f.x0, f.x1 - sx), uni(&mut self.rng, f.z0, f.z1 - sz), sx, sz);
            if !r.inside(&f) || !self.free(&r, 0.75) {
                continue;
            }
            self.blocked.push(r);
            let t = self.add("DiningTable", r.boxed(0.0, th), Some(0));
            self.surfs.push(Surf { parent: t, kind: Recep::Table, rect: r.grow(-0.03), y: th, max_h: 1.0, back: None });
            let chairs = self.rng.gen_bool(0.5);
            let n = self.rng.gen_range(self.cfg.seats[0]..=self.cfg.seats[1]);
            for _ in 0..n {
                let (s, h, kind) = if chairs {
                    (uni(&mut self.rng, 0.48, 0.62), uni(&mut self.rng, 0.87, 1.05), "Chair")
                } else {
                    (uni(&mut self.rng, 0.34, 0.42), uni(&mut self.rng, 0.6, 0.76), "Stool")
                };
                for _ in 0..20 {
                    let g = uni(&mut self.rng, 0.02, 0.08);
                    let side = self.rng.gen_range(0..4);
                    let (ax, az) = (uni(&mut self.rng, r.x0, r.x1 - s), uni(&mut self.rng, r.z0, r.z1 - s));
                    let sr = match side {
                        0 => R::new(ax, r.z0 - g - s, s, s),
                        1 => R::new(ax, r.z1 + g, s, s),
                        2 => R::new(r.x0 - g - s, az, s, s),
                        _ => R::new(r.x1 + g, az, s, s),
                    };
                    if self.free(&sr, 0.02) {
                        self.add(kind, sr.boxed(0.0, h), Some(0));
                        self.blocked.push(sr);
                        break;
                    }
                }
            }
            return;
        }
    }

    /// Real GarbageCan: about 0.4 x 0.56 x 0.41 m, on the floor by a wall.
    fn garbage_can(&mut self) {
        let (sx, sh, sz) = (uni(&mut self.rng, 0.34, 0.45), uni(&mut self.rng, 0.5, 0.63), uni(&mut self.rng, 0.36, 0.48));
        for t in 0..80 {
            let w = self.rng.gen_range(0..4usize);
            let len = self.room.len(w);
            let u0 = uni(&mut self.rng, 0.02, len - sx - 0.02);
            let v0 = if t < 60 { 0.02 } else { uni(&mut self.rng, 0.02, 1.5) };
            let r = self.room.rect(w, u0, u0 + sx, v0, v0 + sz);
            if self.free(&r, 0.05) {
                self.add("GarbageCan", r.boxed(0.0, sh), Some(0));
                self.blocked.push(r);
                return;
            }
        }
    }

    /// One light switch (real: 0.11 x 0.15 x 0.04 m, bottom at 1.23-1.35 m).
    fn light_switch(&mut self) {
        let y0 = uni(&mut self.rng, 1.23, 1.35);
        let mut last = None;
        for _ in 0..60 {
            let w = self.rng.gen_range(0..4usize);
            let len = self.room.len(w);
            let u0 = uni(&mut self.rng, 0.1, len - 0.2);
            let r = self.room.rect(w, u0, u0 + 0.1, 0.0, 0.04);
            let b = r.boxed(y0, y0 + 0.15);
            last = Some(b);
            if self.clear(&b) && !self.tall.iter().any(|f| f.grow(0.05).overlaps(&r)) {
                break;
            }
        }
        if let Some(b) = last {
            self.add("LightSwitch", b, None);
            self.content.push(b);
        }
    }

    /// A counter appliance, standing at the back of a wall counter, else on any top.
    fn appliance(&mut self, kind: &'static str, size: [f32; 3]) -> bool {
        let walls: Vec<usize> = (0..self.surfs.len()).filter(|&i| self.surfs[i].back.is_some()).collect();
        let tops: Vec<usize> = (0..self.surfs.len()).filter(|&i| matches!(self.surfs[i].kind, Recep::Counter | Recep::Table)).collect();
        for t in 0..90 {
            let Some(&i) = (if t < 60 { &walls } else { &tops }).choose(&mut self.rng) else { continue };
            let (rect, parent, y, max_h, back) = (self.surfs[i].rect, self.surfs[i].parent, self.surfs[i].y, self.surfs[i].max_h, self.surfs[i].back);
            let r = match back {
                Some((w, u0, u1, v0)) if t < 60 => {
                    let u = uni(&mut self.rng, u0, u1 - size[0]);
                    self.room.rect(w, u, u + size[0], v0, v0 + size[2])
                }
                _ => {
                    let (sx, sz) = if self.rng.gen_bool(0.5) { (size[0], size[2]) } else { (size[2], size[0]) };
                    R::new(uni(&mut self.rng, rect.x0, rect.x1 - sx), uni(&mut self.rng, rect.z0, rect.z1 - sz), sx, sz)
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

    /// A small object on or in a receptacle drawn by the real parent frequencies.
    fn small(&mut self, s: &Small) -> bool {
        let k = uni(&mut self.rng, 0.9, 1.1);
        let mut size = s.size.map(|v| v * k * uni(&mut self.rng, 0.95, 1.05));
        if self.rng.gen_bool(0.5) {
            size.swap(0, 2);
        }
        for round in 0..4 {
            let weight = |i: usize| if round < 3 { s.weights[i] as u32 } else { 1 };
            let kinds: Vec<(Recep, u32)> = [Recep::Counter, Recep::Table, Recep::Fridge, Recep::Sink, Recep::Cabinet, Recep::Drawer, Recep::Burner]
                .into_iter()
                .filter(|&r| weight(r as usize) > 0 && self.surfs.iter().any(|x| x.kind == r))
                .map(|r| (r, weight(r as usize)))
                .collect();
            let Ok(&(kind, _)) = kinds.choose_weighted(&mut self.rng, |x| x.1) else { continue };
            let mut cands: Vec<usize> = (0..self.surfs.len()).filter(|&i| self.surfs[i].kind == kind).collect();
            cands.shuffle(&mut self.rng);
            for &i in cands.iter().take(8) {
                let (rect, y, max_h, parent) = (self.surfs[i].rect, self.surfs[i].y, self.surfs[i].max_h, self.surfs[i].parent);
                let narrow = size[0] > rect.x1 - rect.x0 || size[2] > rect.z1 - rect.z0;
                if size[1] > max_h || (narrow && kind != Recep::Burner) {
                    continue;
                }
                for _ in 0..15 {
                    let r = if kind == Recep::Burner {
                        let (cx, cz) = ((rect.x0 + rect.x1) / 2.0, (rect.z0 + rect.z1) / 2.0);
                        R::new(cx - size[0] / 2.0, cz - size[2] / 2.0, size[0], size[2])
                    } else {
                        R::new(uni(&mut self.rng, rect.x0, rect.x1 - size[0]), uni(&mut self.rng, rect.z0, rect.z1 - size[2]), size[0], size[2])
                    };
                    let b = r.boxed(y, y + size[1]);
                    if r.inside(&self.room.floor()) && self.clear(&b) {
                        self.add(s.name, b, Some(parent));
                        self.content.push(b);
                        return true;
                    }
                }
            }
        }
        false
    }

    /// Quantises the boxes, computes the reachable grid and the start, and names objects.
    fn finish(mut self, name: &str) -> Scene {
        let r = self.cfg.agent_radius;
        let qb = |b: &Aabb| Aabb { min: Vec3::new(q(b.min.x), q(b.min.y), q(b.min.z)), max: Vec3::new(q(b.max.x), q(b.max.y), q(b.max.z)) };
        let blocked: Vec<R> = self.blocked.iter().map(|b| foot(&qb(&b.boxed(0.0, 0.0)))).collect();
        let rm = &self.room;
        let (ix0, ix1) = (((rm.x0 + r) / GRID_SIZE - 1e-3).ceil() as i32, ((rm.x1 - r) / GRID_SIZE + 1e-3).floor() as i32);
        let (iz0, iz1) = (((rm.z0 + r) / GRID_SIZE - 1e-3).ceil() as i32, ((rm.z1 - r) / GRID_SIZE + 1e-3).floor() as i32);
        let mut free = HashSet::new();
        for ix in ix0..=ix1 {
            for iz in iz0..=iz1 {
                let (x, z) = (ix as f32 * GRID_SIZE, iz as f32 * GRID_SIZE);
                let m = r + 1e-3;
                if !blocked.iter().any(|b| x > b.x0 - m && x < b.x1 + m && z > b.z0 - m && z < b.z1 + m) {
                    free.insert((ix, iz));
                }
            }
        }
        // Largest 4-connected component (ties broken by grid order, so deterministic).
        let mut cells: Vec<(i32, i32)> = free.iter().copied().collect();
        cells.sort_unstable();
        let mut seen = HashSet::new();
        let mut best: Vec<(i32, i32)> = Vec::new();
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
        let agent_start = reachable.choose(&mut self.rng).map(|&(x, z)| AgentPose {
            x,
            z,
            rotation: 90.0 * self.rng.gen_range(0..4) as f32,
            horizon: 0.0,
        });
        let mut used = HashSet::new();
        let mut ids: Vec<String> = Vec::with_capacity(self.objs.len());
        let mut objects = Vec::with_capacity(self.objs.len());
        for o in &self.objs {
            let bbox = qb(&o.bbox);
            let c = bbox.center();
            let id = if o.kind == "SinkBasin" {
                format!("{}|SinkBasin", ids.last().cloned().unwrap_or_default())
            } else {
                let mut x = c.x;
                loop {
                    let id = format!("{}|{:+06.2}|{:+06.2}|{:+06.2}", o.kind, x, bbox.min.y, c.z);
                    if !used.contains(&id) {
                        break id;
                    }
                    x += 0.01;
                }
            };
            used.insert(id.clone());
            ids.push(id.clone());
            let parent = o.parent.or(if ON_FLOOR.contains(&o.kind) { Some(0) } else { None });
            objects.push(SceneObject {
                id,
                kind: ObjectType::from_name(o.kind).expect("procgen names only vocabulary types"),
                bbox,
                parents: parent.map(|p| vec![p as u32]).unwrap_or_default(),
                pickupable: SMALL.iter().any(|s| s.name == o.kind) && o.kind != "HousePlant",
                receptacle: RECEPTACLES.contains(&o.kind),
                openable: OPENABLE.contains(&o.kind),
                is_open: false,
            });
        }
        Scene {
            name: name.to_string(),
            grid_size: GRID_SIZE,
            bounds: qb(&self.room.floor().boxed(-0.1, self.room.h)),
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
        for o in &s.objects {
            *m.entry(o.kind.name()).or_insert(0) += 1;
        }
        m
    }

    /// Footprints that stand on the floor (or, for counters, on the base units).
    fn standing(s: &Scene) -> Vec<&SceneObject> {
        s.objects.iter().filter(|o| o.kind.is_any(&["CounterTop", "Fridge", "DiningTable", "Stool", "Chair", "GarbageCan"])).collect()
    }

    fn configs() -> Vec<ProcgenConfig> {
        let d = ProcgenConfig::default();
        vec![
            d.clone(),
            ProcgenConfig { room_x: [3.0, 3.0], room_z: [3.0, 3.2], room_height: [2.2, 2.3], ..d.clone() },
            ProcgenConfig { room_x: [9.0, 10.0], room_z: [9.0, 10.0], room_height: [3.8, 4.0], island_prob: 1.0, table_prob: 1.0, ..d.clone() },
            ProcgenConfig { counter_walls: [1, 1], room_x: [3.0, 4.0], room_z: [3.0, 4.0], windows: [0, 0], ..d.clone() },
            ProcgenConfig { counter_walls: [3, 3], seats: [4, 4], windows: [3, 3], island_prob: 1.0, table_prob: 1.0, ..d.clone() },
            ProcgenConfig { seats: [0, 0], upper_cabinet_prob: 0.0, optional_object_rate: 3.0, agent_radius: 0.35, ..d.clone() },
            ProcgenConfig { optional_object_rate: 0.0, agent_radius: 0.1, upper_cabinet_prob: 1.0, ..d },
        ]
    }

    fn check(s: &Scene, r: f32) {
        let tag = &s.name;
        let mut ids = HashSet::new();
        for o in &s.objects {
            assert_eq!(ObjectType::from_name(o.kind.name()), Some(o.kind));
            assert!(o.bbox.inside(&s.bounds, 1e-4), "{tag}: {} outside {:?}", o.id, s.bounds);
            assert!(o.bbox.size().x > 0.0 && o.bbox.size().y > 0.0 && o.bbox.size().z > 0.0, "{tag}: {}", o.id);
            assert!(ids.insert(o.id.clone()), "{tag}: id {} twice", o.id);
            let style = if o.kind.is("SinkBasin") { o.id.starts_with("Sink|") && o.id.ends_with("|SinkBasin") } else { o.id.starts_with(&format!("{}|", o.kind.name())) };
            assert!(style && o.id.split('|').count() >= 4 && !o.is_open, "{tag}: {}", o.id);
        }
        assert!(s.objects[0].kind.is("Floor") && s.objects[0].bbox.max.y == 0.0);
        let st = standing(s);
        for (i, a) in st.iter().enumerate() {
            for b in &st[i + 1..] {
                assert!(!foot(&a.bbox).grow(-2e-3).overlaps(&foot(&b.bbox)), "{tag}: {} overlaps {}", a.id, b.id);
            }
        }
        // Every child rests on its parent's top or lies inside it.
        for o in &s.objects {
            for &p in &o.parents {
                let pb = &s.objects[p as usize].bbox;
                let c = o.bbox.center();
                assert!(pb.contains_xz(c.x, c.z), "{tag}: {} not over its parent", o.id);
                let on_top = (o.bbox.min.y - pb.max.y).abs() < 1e-3;
                let inside = o.bbox.min.y >= pb.min.y - 1e-3 && o.bbox.min.y < pb.max.y && o.bbox.inside_xz(pb, 1e-3);
                assert!(on_top || inside, "{tag}: {} does not touch {}", o.id, s.objects[p as usize].id);
            }
        }
        // Reachable: non-empty, on the grid, clear of inflated footprints, 4-connected.
        assert!(!s.reachable.is_empty(), "{tag}: no reachable cell");
        let keys: HashSet<(i32, i32)> = s.reachable.iter().map(|&(x, z)| ((x / 0.25).round() as i32, (z / 0.25).round() as i32)).collect();
        assert_eq!(keys.len(), s.reachable.len());
        let mut blockers = st.clone();
        blockers.extend(s.objects.iter().filter(|o| o.kind.is_any(&["Cabinet", "Drawer", "StoveBurner"]) && o.bbox.min.y < 1.0));
        for &(x, z) in &s.reachable {
            assert!((x / 0.25).round() * 0.25 == x && (z / 0.25).round() * 0.25 == z, "{tag}: ({x}, {z}) off grid");
            let b = &s.bounds;
            assert!(x >= b.min.x + r - 1e-3 && x <= b.max.x - r + 1e-3 && z >= b.min.z + r - 1e-3 && z <= b.max.z - r + 1e-3);
            for o in &blockers {
                let f = foot(&o.bbox).grow(r - 1e-3);
                assert!(!(x > f.x0 && x < f.x1 && z > f.z0 && z < f.z1), "{tag}: ({x}, {z}) inside {}", o.id);
            }
        }
        let start = *keys.iter().min().unwrap();
        let (mut seen, mut stack) = (HashSet::from([start]), vec![start]);
        while let Some((x, z)) = stack.pop() {
            for n in [(x + 1, z), (x - 1, z), (x, z + 1), (x, z - 1)] {
                if keys.contains(&n) && seen.insert(n) {
                    stack.push(n);
                }
            }
        }
        assert_eq!(seen.len(), keys.len(), "{tag}: reachable not connected");
        let a = s.agent_start.expect("agent start");
        assert!(s.reachable.contains(&(a.x, a.z)) && a.rotation % 90.0 == 0.0 && a.rotation < 360.0);
        assert!(s.agent_y == 0.901 && s.floor_y == 0.0 && s.grid_size == 0.25 && s.notes.is_empty());
        assert_eq!(s.labels, SceneLabels::default());
    }

    #[test]
    fn same_seed_same_kitchen_and_seeds_differ() {
        let cfg = ProcgenConfig::default();
        let mut prev: Option<Scene> = None;
        for seed in 0..30 {
            let a = generate(&cfg, seed);
            assert_eq!(a, generate(&cfg, seed));
            assert_eq!(a.name, format!("Proc{seed:04}"));
            if let Some(p) = prev {
                assert_ne!(p.objects, a.objects);
            }
            prev = Some(a);
        }
        let named = generate_named(&cfg, 7, "Kitchen");
        assert_eq!(named.name, "Kitchen");
        assert_eq!(named.objects, generate(&cfg, 7).objects);
    }

    #[test]
    fn default_kitchens_are_plausible_and_have_the_key_types() {
        let cfg = ProcgenConfig::default();
        for seed in 0..200 {
            let s = generate(&cfg, seed);
            check(&s, cfg.agent_radius);
            let c = counts(&s);
            let n = |t: &str| c.get(t).copied().unwrap_or(0);
            let tag = &s.name;
            assert_eq!(n("Fridge"), 1, "{tag}");
            assert_eq!((n("StoveBurner"), n("StoveKnob")), (4, 4), "{tag}");
            assert!(n("Sink") >= 1 && n("SinkBasin") >= 1 && n("Faucet") >= 1, "{tag}");
            assert!(n("CounterTop") >= 1 && n("Window") >= 1 && n("Cabinet") >= 2, "{tag}");
            assert_eq!((n("LightSwitch"), n("Floor"), n("GarbageCan")), (1, 1, 1), "{tag}");
            assert_eq!((n("Microwave"), n("CoffeeMachine"), n("Toaster")), (1, 1, 1), "{tag}");
            for t in SMALL.iter().filter(|t| t.freq == 1.0) {
                assert_eq!(n(t.name), 1, "{tag}: {}", t.name);
            }
            assert!((50..=100).contains(&s.objects.len()), "{tag}: {} objects", s.objects.len());
            assert!((MIN_REACHABLE..=330).contains(&s.reachable.len()), "{tag}: {} cells", s.reachable.len());
            let b = s.bounds.size();
            assert!((3.5..=6.0).contains(&b.x) && (3.5..=6.0).contains(&b.z) && (2.6..=3.1).contains(&b.y), "{tag}: {b:?}");
        }
    }

    #[test]
    fn extreme_configs_never_panic_and_stay_plausible() {
        for (i, cfg) in configs().iter().enumerate() {
            cfg.validate().unwrap();
            for seed in 0..40 {
                let s = generate_named(cfg, seed, &format!("C{i}S{seed}"));
                check(&s, cfg.agent_radius);
                assert_eq!(counts(&s).get("Fridge"), Some(&1));
            }
        }
        // A config that fails validation is clamped, not a panic.
        let bad = ProcgenConfig { room_x: [f32::NAN, 50.0], counter_walls: [9, 0], agent_radius: -1.0, ..Default::default() };
        assert!(bad.validate().is_err());
        check(&generate(&bad, 3), 0.1);
    }

    #[test]
    fn small_objects_follow_the_real_receptacles() {
        let cfg = ProcgenConfig::default();
        let mut on: HashMap<(&str, &str), usize> = HashMap::new();
        for seed in 0..50 {
            let s = generate(&cfg, seed);
            for o in s.objects.iter().filter(|o| o.pickupable) {
                assert_eq!(o.parents.len(), 1, "{}", o.id);
                *on.entry((o.kind.name(), s.objects[o.parents[0] as usize].kind.name())).or_insert(0) += 1;
            }
        }
        let get = |a, b| on.get(&(a, b)).copied().unwrap_or(0);
        assert!(get("Egg", "Fridge") > get("Egg", "CounterTop"));
        assert!(get("Pan", "StoveBurner") > 5 && get("Fork", "Drawer") > 0 && get("Cup", "Cabinet") > 0);
        assert_eq!(get("Bread", "Fridge") + get("SoapBottle", "DiningTable"), 0);
    }

    #[test]
    fn layout_json_round_trips() {
        let cfg = ProcgenConfig::default();
        for seed in [0, 1, 42, 1234] {
            let s = generate(&cfg, seed);
            let text = s.to_layout_json().to_string();
            let t = Scene::from_json_str(&text, Path::new("proc.json")).unwrap();
            assert_eq!(s.objects, t.objects);
            assert_eq!(s.reachable, t.reachable);
            assert_eq!((s.bounds, s.agent_start, s.agent_y, s.floor_y), (t.bounds, t.agent_start, t.agent_y, t.floor_y));
            assert!(t.notes.is_empty(), "{:?}", t.notes);
        }
    }

    #[test]
    fn validation_names_the_wrong_field() {
        assert_eq!(ProcgenConfig::default().validate(), Ok(()));
        let d = ProcgenConfig::default;
        let cases = [
            (ProcgenConfig { room_x: [6.5, 6.0], ..d() }, "room_x"),
            (ProcgenConfig { room_z: [2.0, 5.0], ..d() }, "room_z"),
            (ProcgenConfig { room_height: [2.5, f32::NAN], ..d() }, "room_height"),
            (ProcgenConfig { counter_walls: [0, 2], ..d() }, "counter_walls"),
            (ProcgenConfig { table_prob: 1.5, ..d() }, "table_prob"),
            (ProcgenConfig { seats: [3, 2], ..d() }, "seats"),
            (ProcgenConfig { windows: [0, 4], ..d() }, "windows"),
            (ProcgenConfig { agent_radius: 0.5, ..d() }, "agent_radius"),
        ];
        for (cfg, field) in cases {
            let e = cfg.validate().unwrap_err();
            assert!(e.contains(&format!("procgen.{field} ")), "{field}: {e}");
        }
        let cfg: ProcgenConfig = serde_json::from_str(r#"{"room_x": [4.0, 5.0]}"#).unwrap();
        assert_eq!(cfg, ProcgenConfig { room_x: [4.0, 5.0], ..d() });
        let e = serde_json::from_str::<ProcgenConfig>(r#"{"room_w": [4.0, 5.0]}"#).unwrap_err();
        assert!(e.to_string().contains("room_w"), "{e}");
    }
}
