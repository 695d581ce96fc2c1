//! Reference policies: uniform random, and an oracle planner that reads the cache and plans
//! greedily for recall (the upper bound of what the step budget can reach).
//!
//! The random policy draws uniformly from the admissible actions, Stop counted as one of
//! them (for MH this is the uniform distribution over the joint action, not over each
//! head). The oracle scores every admissible motion by the visibility it adds to the
//! ground-truth nodes that this episode can still complete (`coverage`), with a two-step
//! look-ahead over a coarse action set and the collision penalty on both steps; when nothing
//! nearby adds anything it walks to the pose with the best gain per distance, distances
//! counted in moves the kinematics really make (`coverage::Reach`); it never takes a motion
//! that leaves the pose unchanged, and it stops when every coverable node is complete or no
//! reachable pose adds anything.
//!
//! The explorer (`Oracle::explorer`) is the same planner restricted to what the agent has
//! observed itself, so that a student seeing its own observations can imitate it: visibility
//! gains count only for objects already in the GSSG (their boxes are known once seen), it
//! never reads the ground truth (not which objects exist, not which are coverable, not
//! whether the graph is complete), and it adds a frontier term: `frontier` times the worth of
//! what a pose's 90-degree, 1.5 m view shows that no earlier view of the episode did
//! (`frontier::SceneView`: cells of 0.25 m, the room's edges seen from in front worth 1 each,
//! floor and deeper cells by default 1 and 0.1, `[env.ego] floor_worth` and `deep_worth`). It
//! walks to the best known gain or unseen territory per distance, and stops when no reachable
//! pose adds either.
//! The walk's target and its ranking of the motions (`walk_target`, `walk_keys`) are shared
//! with the per-motion inputs' walk (`affordance`, `[env.ego] walk`). With a Stop rule
//! (`StopRule`, `with_stop`, `[teacher] stop_below`, `stop_at`, `[stop]`) it stops where its
//! best motion scores below a threshold, unless its walk still offers a gain per move or its
//! edges still hold worth, or as a given step: rules of what it has observed (measured: none
//! comes within 0.015 of a Stop that knew the future; README, "The explorer's Stop rules,
//! and the clock's").
//!
//! Before, the walk used 8-neighbour lattice distances and broke ties by the heading error
//! to the target, so where no move along the target's heading shortened the lattice
//! distance the idle motion (rotation 0, length 0, first in order) won the tie and was taken
//! forever: with budgets of 100 and 400 steps the oracle's Node Recall stayed at its 40-step
//! figure while its episodes grew to 68 and 254 steps (`tests: oracle_ends_its_episodes_by_stop`).

use crate::actions::{Action, ActionSpace};
use crate::ego_config::{motion_index, MOTIONS};
use crate::env::{env_seed, Env, EnvScene};
use crate::error::ConfigError;
use crate::eval::BatchPolicy;
use crate::kinematics;
use crate::plan::coverage::{Coverage, Reach, ReachTables};
use crate::plan::frontier::Shown;
use crate::plan::world::{batch_envs, EgoEnv, EgoWorld};
use rand::Rng;
use std::sync::Arc;

/// The explorer's default weight of the frontier's worth (one unseen floor or edge cell in
/// view is worth 1): a tie-breaker beside the visibility gains of known nodes (on the
/// training kitchens of the `small` cache 0.0003, 0.001 and 0.003 gave Node Recall 0.934,
/// 0.928 and 0.925; above 0.001 unseen territory outbids completing the objects seen).
pub const EXPLORER_FRONTIER: f32 = 0.001;

/// The weight of what the best second step adds in the planners' two-step score of a
/// motion (`g1 + LOOKAHEAD * ahead - collision cost`, `lookahead`).
pub const LOOKAHEAD: f32 = 0.8;

/// What a colliding motion costs in the planners' scores (beside gains toward tau).
pub const COLLISION_COST: f32 = 0.01;
/// The least score (gain toward tau) the planners count as worth taking: below it they walk.
pub const WORTH: f32 = 1e-4;

/// How the reference planners plan: the explorer's frontier weight, and whether the oracle
/// and the explorer look a second step ahead (the default) or choose greedily by the first.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlannerOpts {
    pub frontier: f32,
    pub lookahead: bool,
    /// The explorer's own Stop (`StopRule::default()`: it walks on while any reachable pose
    /// adds anything, so in practice to the budget).
    pub stop: StopRule,
}

impl Default for PlannerOpts {
    fn default() -> Self {
        PlannerOpts { frontier: EXPLORER_FRONTIER, lookahead: true, stop: StopRule::default() }
    }
}

/// The steps at which the walk's rate threshold is `StopRule::rate` itself (before, it is
/// lower by `(steps / RISE_PIVOT)^rise`, after, higher): the mean episode length.
pub const RISE_PIVOT: f32 = 25.0;

/// The explorer's own Stop, rules of what it has observed (`[stop] rule = "explorer"` with
/// `below`, `rate`, `rise`, `left`, `at`; `[teacher] stop_below`, `stop_at`). The default
/// stops never; the oracle keeps its own Stop whatever the rule.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StopRule {
    /// Stop where the best motion's two-step score is below this (gains toward tau plus the
    /// frontier's weighed worth, so it prices a step in those units)...
    pub below: Option<f32>,
    /// ... unless the walk's best gain per move over every reachable pose (`walk_best`, what
    /// the explorer's walk would head for) is at least `rate * (steps / RISE_PIVOT)^rise`...
    pub rate: Option<f32>,
    pub rise: f32,
    /// ... or the edge cells still hold at least this worth that some pose can show
    /// (`Shown::edge_left`).
    pub left: Option<f32>,
    /// Stop as step `at` of the episode, whatever the scores: the clock's rule.
    pub at: Option<u32>,
}

impl StopRule {
    /// The rule that stops below `below` alone.
    pub fn below(below: Option<f32>) -> StopRule {
        StopRule { below, ..StopRule::default() }
    }

    /// Refuses exceptions without the threshold they are exceptions to, and thresholds that
    /// are not positive and finite; `key` names the option of each field ("below", "rate",
    /// "rise", "left", "at"), as `stop.rate`.
    pub fn validate(&self, key: impl Fn(&str) -> String) -> Result<(), ConfigError> {
        let positive = |v: Option<f32>, field: &str| match v {
            Some(x) if !(x.is_finite() && x > 0.0) => Err(ConfigError::invalid(key(field), format!("{x}: must be positive and finite"))),
            _ => Ok(()),
        };
        positive(self.below, "below")?;
        positive(self.rate, "rate")?;
        positive(self.left, "left")?;
        if !(self.rise.is_finite() && (0.0..=20.0).contains(&self.rise)) {
            return Err(ConfigError::invalid(key("rise"), format!("{}: use 0 to 20", self.rise)));
        }
        if self.below.is_none() && (self.rate.is_some() || self.left.is_some() || self.rise != 0.0) {
            return Err(ConfigError::invalid(
                key("below"),
                "is needed: the rate, its rise and the worth left are exceptions to the score threshold",
            ));
        }
        if self.at == Some(0) {
            return Err(ConfigError::invalid(key("at"), "0: an episode's Stop is its step 1 at the earliest"));
        }
        Ok(())
    }
}

/// The reference policies by name, as `essg-eval --policy` and the trajectory maps run
/// them: uniform `random`, the `oracle`, the `explorer`.
pub enum Reference {
    Random {
        space: ActionSpace,
        motions: Vec<Action>,
        rng: rand_pcg::Pcg64Mcg,
    },
    Planner(Box<Oracle>),
    /// The observation-only explorer: the best explorer score over the agent's own inputs
    /// (`essg_agent::Agent::greedy`; `[env.ego] sensing = "percepts"` with `motions`).
    Sensing,
}

/// The reference policies' names.
pub const REFERENCE_POLICIES: [&str; 4] = ["random", "oracle", "explorer", "sensing"];

impl Reference {
    /// Policy `name` for the action set of `tables` (shared by every planner made from
    /// them, so each scene's kinematic table is built once); `seed` seeds the random policy,
    /// `opts` say how the oracle and the explorer plan.
    pub fn new(name: &str, tables: &Arc<ReachTables>, seed: u64, opts: PlannerOpts) -> Result<Reference, ConfigError> {
        use rand::SeedableRng;
        let (space, stage) = (tables.space, tables.stage);
        Ok(match name {
            "random" => Reference::Random { space, motions: space.motions(stage), rng: rand_pcg::Pcg64Mcg::seed_from_u64(seed) },
            "oracle" => Reference::Planner(Box::new(Oracle::planner(Arc::clone(tables), None).with_lookahead(opts.lookahead))),
            "explorer" => Reference::Planner(Box::new(
                Oracle::planner(Arc::clone(tables), Some(opts.frontier)).with_lookahead(opts.lookahead).with_stop(opts.stop),
            )),
            "sensing" => Reference::Sensing,
            other => {
                return Err(ConfigError::invalid("--policy", format!("unknown policy {other:?} (use {})", REFERENCE_POLICIES.join(", "))))
            }
        })
    }

    pub fn act(&mut self, env: &EgoEnv) -> Action {
        match self {
            Reference::Random { space, motions, rng } => random_action(*space, motions, rng),
            Reference::Planner(o) => o.act(env),
            // Without an agent (refused by `ReferenceBatch::new`) the episode ends.
            Reference::Sensing => match env.agent().and_then(|a| a.greedy()) {
                Some((r, l)) => Action::Multi { rotation: r as u8, length: l as u8, stop: false },
                None => env.world().cfg.action_space.stop(),
            },
        }
    }
}

/// A reference policy (`random`, `oracle`, `explorer`) over `n` envs of one scene: one
/// policy per env (the explorer remembers what its episode has seen), env `i` and its
/// policy seeded from `seed` as every evaluated policy's envs are (`eval::batch_envs`).
pub struct ReferenceBatch {
    envs: Vec<EgoEnv>,
    policies: Vec<Reference>,
}

impl ReferenceBatch {
    /// `opts` say how the oracle and the explorer plan (the random policy ignores them).
    pub fn new(
        world: &Arc<EgoWorld>,
        scene: usize,
        n: usize,
        stage: u8,
        seed: u64,
        policy: &str,
        opts: PlannerOpts,
    ) -> Result<ReferenceBatch, ConfigError> {
        if scene >= world.scenes.len() {
            return Err(ConfigError::invalid(
                "scene",
                format!("index {scene} is not a scene of the world ({} scenes)", world.scenes.len()),
            ));
        }
        if policy == "sensing" && !(world.cfg.ego.observation_only() && world.cfg.ego.motions) {
            return Err(ConfigError::invalid(
                "--policy",
                "sensing acts on the agent's per-motion inputs: it needs [env.ego] sensing = \"percepts\" and motions = true (--config)",
            ));
        }
        let tables = world.reach_tables(world.cfg.action_space, stage);
        let policies = (0..n).map(|i| Reference::new(policy, &tables, env_seed(seed ^ 0x5eed, i), opts)).collect::<Result<_, _>>()?;
        Ok(ReferenceBatch { envs: batch_envs(world, scene, n, stage, seed), policies })
    }
}

impl BatchPolicy for ReferenceBatch {
    type Env = EgoEnv;
    type Error = crate::error::EnvError;

    fn envs(&mut self) -> &mut [EgoEnv] {
        &mut self.envs
    }

    fn act(&mut self, live: &[bool]) -> Result<Vec<Action>, crate::error::EnvError> {
        Ok(self
            .envs
            .iter()
            .zip(&mut self.policies)
            .zip(live)
            .map(|((env, pi), &l)| if l { pi.act(env) } else { env.world().cfg.action_space.stop() })
            .collect())
    }
}

/// Uniform random action among the admissible ones (Stop included once).
pub fn random_action<R: Rng>(space: ActionSpace, motions: &[Action], rng: &mut R) -> Action {
    let k = rng.gen_range(0..=motions.len());
    if k == motions.len() {
        space.stop()
    } else {
        motions[k]
    }
}

/// The oracle planner: its admissible motions, the kinematic tables of the scenes it has
/// seen, and the current episode's coverable set and navigation target.
pub struct Oracle {
    motions: Vec<Action>,
    look: Vec<Action>,
    scratch: Vec<(u16, f32)>,
    reach: Arc<ReachTables>,
    /// The episode this state belongs to: (scene, start position, start heading).
    episode: Option<(usize, u32, u16)>,
    /// Per object of the scene: a ground-truth node this episode can complete.
    useful: Vec<bool>,
    /// Navigation target (position, heading), held until worthless or unreachable.
    target: Option<(u32, u16)>,
    /// (step, diversity) at the last change of the GSSG: a watchdog against loops.
    last_change: (u32, u32),
    /// The scored motions of the last `act` when it chose greedily by visibility gain
    /// (empty when it walked to a target or stopped), with whether each collides: a
    /// teacher's soft targets.
    pub last_scores: Vec<(Action, f32, bool)>,
    /// The explorer's view memory and frontier weight (`None`: the oracle).
    explore: Option<Frontier>,
    /// Whether a motion is scored with the best second step after it (else by its own gain).
    lookahead: bool,
    /// The explorer's own Stop (the default: it walks on).
    stop: StopRule,
    /// The best motion's two-step score of the last `act` (`None`: no motion scored).
    last_best: Option<f32>,
}

/// What the explorer's Stop rules read at a state (`Oracle::stop_signals`, after `act`
/// there): its best motion's two-step score (0 without one), its walk's best gain per move
/// over every reachable pose (0 without one), and the worth its edges still hold that some
/// pose can show (`Shown::edge_left`).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct StopSignals {
    pub best: f32,
    pub walk: f32,
    pub left: f32,
}

/// The explorer's memory of what its episode's views have shown, and the weight of an
/// unseen cell's worth beside the visibility gains.
struct Frontier {
    weight: f32,
    seen: Shown,
}

impl Oracle {
    pub fn new(space: ActionSpace, stage: u8) -> Oracle {
        Oracle::with_tables(Arc::new(ReachTables::new(space, stage)))
    }

    /// An oracle sharing its kinematic tables (and so their action set) with others.
    pub fn with_tables(tables: Arc<ReachTables>) -> Oracle {
        let (space, stage) = (tables.space, tables.stage);
        let motions = space.motions(stage);
        let look = look_set(space, &motions);
        Oracle {
            motions,
            look,
            scratch: Vec::new(),
            reach: tables,
            episode: None,
            useful: Vec::new(),
            target: None,
            last_change: (0, 0),
            last_scores: Vec::new(),
            explore: None,
            lookahead: true,
            stop: StopRule::default(),
            last_best: None,
        }
    }

    /// The explorer: the planner on what the agent has observed, `frontier` per unseen
    /// cell's worth in view (see the module's header).
    pub fn explorer(tables: Arc<ReachTables>, frontier: f32) -> Oracle {
        Oracle { explore: Some(Frontier { weight: frontier, seen: Shown::default() }), ..Oracle::with_tables(tables) }
    }

    /// The explorer with `Some(frontier)`, the oracle with `None`, on shared tables.
    pub fn planner(tables: Arc<ReachTables>, frontier: Option<f32>) -> Oracle {
        match frontier {
            Some(w) => Oracle::explorer(tables, w),
            None => Oracle::with_tables(tables),
        }
    }

    /// The same planner, scoring each motion with (`true`, the default) or without the best
    /// second step after it.
    pub fn with_lookahead(mut self, on: bool) -> Oracle {
        self.lookahead = on;
        self
    }

    /// The same planner, the explorer stopping by `rule` (`StopRule`; the default: it walks
    /// on); the oracle keeps its own Stop.
    pub fn with_stop(mut self, rule: StopRule) -> Oracle {
        self.stop = rule;
        self
    }

    /// The frontier term of the view from `(pos, h)` (0 for the oracle).
    fn frontier(&self, env: &EgoEnv, s: &EnvScene, pos: u32, h: u16) -> f32 {
        self.explore.as_ref().map_or(0.0, |f| f.weight * f.seen.unseen_worth(env.view(), s, pos, h))
    }

    /// The kinematic table of a scene for this oracle's action set (built once per scene).
    pub fn reach(&self, env: &EgoEnv, scene: usize) -> Arc<Reach> {
        self.reach.get(env.world(), scene)
    }

    /// Starts a new episode's state when the env has been reset since the last call.
    fn begin_episode(&mut self, env: &EgoEnv) {
        let start = (env.scene(), env.position(), env.heading());
        if env.steps() == 0 || self.episode.is_none_or(|e| e.0 != env.scene()) {
            let s = &env.world().scenes[env.scene()];
            if let Some(f) = &mut self.explore {
                // Any object it has seen may still need views: no ground truth is read.
                self.useful = vec![true; s.n_objects];
                f.seen.clear();
            } else {
                let reach = self.reach(env, env.scene());
                let cov = Coverage::of_start(env.world(), &reach, env.position(), env.heading());
                self.useful = vec![false; s.n_objects];
                for &o in &s.gt_nodes {
                    self.useful[o as usize] = cov.coverable(o);
                }
            }
            self.episode = Some(start);
            self.target = None;
            self.last_change = (env.steps(), env.graph().diversity);
        }
    }

    /// Visibility gain (towards the discovery threshold) of visiting `poses` in order,
    /// with the environment's aggregation and redundancy rules (an object already observed
    /// from a position, in the episode or earlier in `poses`, adds nothing from it again).
    fn gain(&mut self, env: &EgoEnv, s: &EnvScene, poses: &[(u32, u16)]) -> f32 {
        self.gain_from(env, s, poses, None)
    }

    /// [`Oracle::gain`], with the frontier's worth of the first pose's view already known
    /// (`first_worth`, before the explorer's weight) instead of counted again.
    fn gain_from(&mut self, env: &EgoEnv, s: &EnvScene, poses: &[(u32, u16)], first_worth: Option<f32>) -> f32 {
        // (object, global visibility so far) of the objects `poses` have seen
        self.scratch.clear();
        let mut gain = 0.0;
        for (k, &(pos, h)) in poses.iter().enumerate() {
            gain += match (k, first_worth, &self.explore) {
                (0, Some(w), Some(f)) => f.weight * w,
                _ => self.frontier(env, s, pos, h),
            };
            for &(o, l) in s.local(s.pose(pos, h)) {
                let earlier = || poses[..k].iter().any(|&(p, hh)| p == pos && s.local(s.pose(p, hh)).iter().any(|x| x.0 == o));
                let Some((new, add)) = self.sighting(env, o as u32, l, pos, earlier) else { continue };
                gain += add;
                match self.scratch.iter_mut().find(|x| x.0 == o) {
                    Some(x) => x.1 = new,
                    None => self.scratch.push((o, new)),
                }
            }
        }
        gain
    }

    /// Whether object `o` counts toward this planner's gains: a ground-truth node this
    /// episode can complete (for the explorer: any object), and for the explorer one it has
    /// seen.
    fn counts(&self, env: &EgoEnv, o: u32) -> bool {
        self.useful.get(o as usize).copied().unwrap_or(false) && (self.explore.is_none() || env.graph().is_seen(o))
    }

    /// One more sighting of object `o` with local visibility `l` from `pos`, after the
    /// poses in the scratch (`earlier`: whether one of them, at `pos` too, saw it): its new
    /// global visibility and its gain toward tau, or `None` when it counts for nothing (not a
    /// ground-truth node this episode can complete, or a repeat the redundancy control drops).
    fn sighting(&self, env: &EgoEnv, o: u32, l: f32, pos: u32, earlier: impl Fn() -> bool) -> Option<(f32, f32)> {
        let cfg = &env.world().cfg.graph;
        let g = env.graph();
        // Only ground-truth nodes this episode can complete count towards Node Recall; the
        // explorer knows (and can aim at) only the objects it has seen.
        if !self.counts(env, o) {
            return None;
        }
        if cfg.redundancy_control && (g.was_observed(o, pos) || earlier()) {
            return None;
        }
        let (cur, seen) = match self.scratch.iter().find(|x| x.0 as u32 == o) {
            Some(x) => (x.1, true),
            None => (g.g[o as usize], g.is_seen(o)),
        };
        Some(cfg.sighting(cur, seen, l))
    }

    /// Where motion `a` from `(pos, h)` ends, and whether it collides: the scene's move table
    /// (the kinematics walked once per pose and length), else the kinematics themselves.
    pub(crate) fn motion(env: &Env, s: &EnvScene, reach: &Reach, pos: u32, h: u16, a: Action) -> Option<(u32, u16, bool)> {
        let cfg = &env.world().cfg;
        let c = cfg.action_space.decode(a)?;
        if c.stop {
            return None;
        }
        let turn = c.rotation_deg / (360 / s.space.headings);
        let (end, dist, blocked) = match (c.length > 0.0).then(|| reach.length_index(c.length)) {
            None => (pos, 0.0, false),
            Some(Some(li)) => reach.translation(s, pos, h, li),
            Some(None) => {
                let m = kinematics::apply(&s.space, cfg.kinematics, cfg.substep, pos, h, c.length, turn);
                (m.pos, m.actual_dist, m.blocked)
            }
        };
        let collided = c.length > 0.0 && (blocked || dist < c.length - cfg.reward.collision_tolerance);
        Some((end, (h + turn) % s.space.headings, collided))
    }

    /// The oracle's action for the env's current state.
    pub fn act(&mut self, env: &EgoEnv) -> Action {
        self.act_given(env, None)
    }

    /// [`Oracle::act`], where the explorer reads the frontier's worth of each motion's end
    /// view from `worth` (per MH motion, rotation-major: `affordance::motion_terms`, which
    /// the per-motion inputs computed for the same state) instead of counting the view's
    /// cells again, and with the look-ahead input (`[env.ego] ahead`: then `worth` holds a
    /// second block, each motion's look-ahead) its look-ahead too: the same values, so the
    /// same scores and the same action. The oracle has no frontier (`worth` is then not
    /// read); the walk counts its views itself.
    pub fn act_given(&mut self, env: &EgoEnv, worth: Option<&[f32]>) -> Action {
        let space = env.world().cfg.action_space;
        self.begin_episode(env);
        self.last_scores.clear();
        let g = env.graph();
        let world = Arc::clone(env.world());
        let s = &world.scenes[env.scene()];
        let (pos, h) = (env.position(), env.heading());
        match &mut self.explore {
            // The explorer cannot know that the graph is complete: it looks and goes on.
            Some(f) => {
                f.seen.show(env.view(), s, pos, h);
                f.seen.note(env.view(), s, g);
            }
            None if g.n_discovered >= g.n_gt_nodes => return space.stop(),
            None => {}
        }
        if g.diversity != self.last_change.1 {
            self.last_change = (env.steps(), g.diversity);
        }
        // Watchdog: a walk to a target takes at most two actions per position, and each one
        // ends with a new observation; past that nothing will change any more.
        if env.steps().saturating_sub(self.last_change.0) > 2 * s.space.num_positions() as u32 + 50 {
            return space.stop();
        }
        let collision_cost = |col: bool| if col { COLLISION_COST } else { 0.0 };
        let mut best: Option<(f32, Action)> = None;
        let motions = std::mem::take(&mut self.motions);
        let look = std::mem::take(&mut self.look);
        let left = world.cfg.max_steps.saturating_sub(env.steps());
        let reach = self.reach(env, env.scene());
        // Many motions end at the same pose (blocked moves, for one): score each pose once.
        let mut seen: std::collections::HashMap<(u32, u16), (f32, f32)> = std::collections::HashMap::new();
        let mut memo: Option<(ViewMemo, ViewMemo)> = None;
        for &a in &motions {
            let Some((p1, h1, col)) = Self::motion(env, s, &reach, pos, h, a) else { continue };
            if (p1, h1) == (pos, h) {
                continue; // gains nothing now, and the next state is this one again
            }
            let (g1, ahead) = match seen.get(&(p1, h1)) {
                Some(&v) => v,
                None => {
                    let known = worth.and_then(|w| motion_index(a).and_then(|m| w.get(m)).copied());
                    let g1 = self.gain_from(env, s, &[(p1, h1)], known);
                    let known_ahead = worth.filter(|w| w.len() == 2 * MOTIONS).and_then(|w| motion_index(a).map(|m| w[MOTIONS + m]));
                    let ahead = match (left > 1 && self.lookahead, known_ahead) {
                        (false, _) => 0.0,
                        (true, Some(x)) => x,
                        (true, None) => {
                            let this = &*self;
                            let (memo, gains) = memo.get_or_insert_with(|| (ViewMemo::new(s), ViewMemo::new(s)));
                            lookahead(
                                env,
                                s,
                                &reach,
                                &look,
                                (p1, h1),
                                &mut |p, hh| memo.get(s, p, hh, || this.frontier(env, s, p, hh)),
                                gains,
                                |o| this.counts(env, o),
                            )
                        }
                    };
                    seen.insert((p1, h1), (g1, ahead));
                    (g1, ahead)
                }
            };
            let score = g1 + LOOKAHEAD * ahead - collision_cost(col);
            self.last_scores.push((a, score, col));
            if best.is_none_or(|(b, _)| score > b) {
                best = Some((score, a));
            }
        }
        self.motions = motions;
        self.look = look;
        self.last_best = best.map(|b| b.0);
        if self.explore.is_some() && self.stops(env, s, best.map(|b| b.0)) {
            self.last_scores.clear();
            return space.stop();
        }
        match best {
            Some((score, a)) if score > WORTH => a,
            _ => {
                self.last_scores.clear();
                self.navigate(env, s).unwrap_or(space.stop())
            }
        }
    }

    /// The explorer's `StopSignals` at the env's state, which its last `act` must have seen
    /// (its memory then holds the state's view); `None` for the oracle.
    pub fn stop_signals(&mut self, env: &EgoEnv) -> Option<StopSignals> {
        let world = Arc::clone(env.world());
        let s = &world.scenes[env.scene()];
        let left = self.worth_left(env, s)?;
        Some(StopSignals { best: self.last_best.unwrap_or(0.0), walk: self.walk_rate(env, s).unwrap_or(0.0), left })
    }

    /// The walk's best gain per move over every reachable pose (`walk_best`; `None`: no pose
    /// gains anything).
    fn walk_rate(&mut self, env: &EgoEnv, s: &EnvScene) -> Option<f32> {
        let reach = self.reach(env, env.scene());
        walk_best(s, &reach, env.position(), env.heading(), |p, h| self.gain(env, s, &[(p, h)])).map(|(v, _, _)| v)
    }

    /// The worth the explorer's edges still hold that some pose can show
    /// (`Shown::edge_left`; `None` for the oracle).
    fn worth_left(&self, env: &EgoEnv, s: &EnvScene) -> Option<f32> {
        self.explore.as_ref().map(|f| f.seen.edge_left(env.view(), s))
    }

    /// Whether the explorer's `StopRule` ends the episode here, `best` its best motion's
    /// two-step score (`None`: no motion). The exceptions to the score threshold are counted
    /// only where it would stop: each reads every reachable pose.
    fn stops(&mut self, env: &EgoEnv, s: &EnvScene, best: Option<f32>) -> bool {
        let rule = self.stop;
        if rule.at.is_some_and(|at| env.steps() + 1 >= at) {
            return true;
        }
        let Some(t) = rule.below else { return false };
        if best.is_some_and(|b| b >= t) {
            return false;
        }
        if let Some(r) = rule.rate {
            let r = r * (env.steps().max(1) as f32 / RISE_PIVOT).powf(rule.rise);
            if self.walk_rate(env, s).is_some_and(|v| v >= r) {
                return false;
            }
        }
        if let Some(a) = rule.left {
            if self.worth_left(env, s).is_some_and(|w| w >= a) {
                return false;
            }
        }
        true
    }

    /// Walks towards the pose with the best gain per distance (in moves); `None` when no
    /// reachable pose gains anything.
    fn navigate(&mut self, env: &EgoEnv, s: &EnvScene) -> Option<Action> {
        let (pos, h0) = (env.position(), env.heading());
        let reach = self.reach(env, env.scene());
        if let Some((t, th)) = self.target {
            if self.gain(env, s, &[(t, th)]) <= WORTH {
                self.target = None;
            }
        }
        for _attempt in 0..2 {
            if self.target.is_none() {
                self.target = Some(walk_target(s, &reach, pos, h0, |p, h| self.gain(env, s, &[(p, h)]))?);
            }
            let target = self.target?;
            let Some(keys) = walk_keys(env, s, &reach, &self.motions, target) else {
                self.target = None; // a one-way move took the agent out of its basin: choose again
                continue;
            };
            // The first motion of the least key.
            let mut choice: Option<(WalkKey, Action)> = None;
            for (a, key) in keys {
                if choice.is_none_or(|(k, _)| key < k) {
                    choice = Some((key, a));
                }
            }
            return choice.map(|c| c.1);
        }
        None
    }
}

/// The planners' coarse set of second steps: the 45-degree turns of `motions` with lengths
/// of 0, 0.3, 0.6, 1 and 1.5 m.
pub(crate) fn look_set(space: ActionSpace, motions: &[Action]) -> Vec<Action> {
    motions
        .iter()
        .copied()
        .filter(|&a| match space.decode(a) {
            Some(c) => c.rotation_deg % 45 == 0 && [0.0f32, 0.3, 0.6, 1.0, 1.5].iter().any(|l| (c.length - l).abs() < 1e-4),
            None => false,
        })
        .collect()
}

/// The two-step look-ahead of the planners (the oracle's and the explorer's, and the
/// per-motion inputs' `[env.ego] ahead`): from the end pose `first` of a motion, what the
/// best second step of `look` adds to the score of the first view: the second view's
/// `frontier` term plus its gain toward tau over the objects `counts` admits
/// ([`second_gain`]), less its collision cost; at least 0 (stopping after the first). The
/// two-step score of the motion is then `g1 + LOOKAHEAD * ahead`. The frontier term counts
/// the second view on its own (overlap with the first is counted twice; a look-ahead's
/// estimate); `frontier` may remember its values (`ViewMemo`): many first poses share second
/// ones.
///
/// `gains` remembers, per pose of the state, the gain of a view on its own
/// ([`view_gain`]): when the first view counts no object below tau ([`first_matters`]),
/// that is the second's gain after it to the last bit, and the many first poses that share
/// second ones count each second view once (the per-motion inputs' look-ahead was the
/// largest part of an episode step's time).
pub(crate) fn lookahead(
    env: &Env,
    s: &EnvScene,
    reach: &Reach,
    look: &[Action],
    first: (u32, u16),
    frontier: &mut impl FnMut(u32, u16) -> f32,
    gains: &mut ViewMemo,
    counts: impl Fn(u32) -> bool,
) -> f32 {
    let matters = first_matters(env, s, first, &counts);
    let seconds = look.iter().filter_map(|&b| Oracle::motion(env, s, reach, first.0, first.1, b));
    best_second(seconds, frontier, |p2, h2| {
        if matters {
            second_gain(env, s, first, (p2, h2), &counts)
        } else {
            gains.get(s, p2, h2, || view_gain(env, s, (p2, h2), &counts))
        }
    })
}

/// What the best of the second steps (end pose, collided) adds: its view's `frontier` term
/// plus its `gain`, less its collision cost; at least 0.
fn best_second(
    seconds: impl Iterator<Item = (u32, u16, bool)>,
    frontier: &mut impl FnMut(u32, u16) -> f32,
    mut gain: impl FnMut(u32, u16) -> f32,
) -> f32 {
    let mut ahead = 0.0f32;
    for (p2, h2, col2) in seconds {
        // The second move pays its collision too, as it will when it is the first:
        // otherwise waiting in front of a colliding move (0.8 G) beats taking it
        // (G - 0.01) for every G < 0.05.
        let cost = if col2 { COLLISION_COST } else { 0.0 };
        ahead = ahead.max(frontier(p2, h2) + gain(p2, h2) - cost);
    }
    ahead
}

/// A state's frontier terms of views, per pose of the scene, computed once each: the
/// look-ahead's second views repeat across first poses.
pub(crate) struct ViewMemo(Vec<f32>);

impl ViewMemo {
    pub(crate) fn new(s: &EnvScene) -> ViewMemo {
        ViewMemo(vec![f32::NAN; s.space.num_poses()])
    }

    /// The value of the view from `(p, h)`, from `f` the first time.
    pub(crate) fn get(&mut self, s: &EnvScene, p: u32, h: u16, f: impl FnOnce() -> f32) -> f32 {
        let k = s.pose(p, h) as usize;
        if self.0[k].is_nan() {
            self.0[k] = f();
        }
        self.0[k]
    }
}

/// The gain toward tau of the view from `second` after the view from `first`, over the
/// objects `counts` admits, with the environment's aggregation and redundancy rules: an
/// object the first view counted is aggregated from its value after it, and one already
/// observed from the second's position (in the episode, or by the first view there) adds
/// nothing.
pub(crate) fn second_gain(env: &Env, s: &EnvScene, first: (u32, u16), second: (u32, u16), counts: &impl Fn(u32) -> bool) -> f32 {
    let cfg = &env.world().cfg.graph;
    let g = env.graph();
    let first_local = s.local(s.pose(first.0, first.1));
    // The value of `o` after the first view, if it counted it.
    let after_first = |o: u32| {
        let &(_, l) = first_local.iter().find(|x| x.0 as u32 == o)?;
        if cfg.redundancy_control && g.was_observed(o, first.0) {
            return None;
        }
        Some(cfg.sighting(g.g[o as usize], g.is_seen(o), l).0)
    };
    let mut gain = 0.0;
    for &(o, l) in s.local(s.pose(second.0, second.1)) {
        let o = o as u32;
        if !counts(o) {
            continue;
        }
        let by_first = first.0 == second.0 && first_local.iter().any(|x| x.0 as u32 == o);
        if cfg.redundancy_control && (g.was_observed(o, second.0) || by_first) {
            continue;
        }
        let (cur, seen) = match after_first(o) {
            Some(v) => (v, true),
            None => (g.g[o as usize], g.is_seen(o)),
        };
        gain += cfg.sighting(cur, seen, l).1;
    }
    gain
}

/// The gain toward tau of the view from `second` on its own, over the objects `counts`
/// admits: [`second_gain`] after a first view that counted none of them, term by term in the
/// same order.
pub(crate) fn view_gain(env: &Env, s: &EnvScene, second: (u32, u16), counts: &impl Fn(u32) -> bool) -> f32 {
    let cfg = &env.world().cfg.graph;
    let g = env.graph();
    let mut gain = 0.0;
    for &(o, l) in s.local(s.pose(second.0, second.1)) {
        let o = o as u32;
        if !counts(o) || (cfg.redundancy_control && g.was_observed(o, second.0)) {
            continue;
        }
        gain += cfg.sighting(g.g[o as usize], g.is_seen(o), l).1;
    }
    gain
}

/// Whether the view from `first` sees an object `counts` admits whose global visibility is
/// below tau. When it sees none, [`second_gain`] after it is [`view_gain`] to the last bit:
/// the objects it sees are at or above tau, where every sighting gains `tau - tau = 0` (the
/// aggregation never lowers a visibility, in floating point too: `1 - g` is exact for
/// `g >= 0.5`, the product with `1 - l <= 1` is at most it, so `1 - (1 - g)(1 - l) >= g`),
/// whether the first view counted them, the redundancy control dropped them, or not.
pub(crate) fn first_matters(env: &Env, s: &EnvScene, first: (u32, u16), counts: &impl Fn(u32) -> bool) -> bool {
    let tau = env.world().cfg.graph.tau;
    let g = env.graph();
    s.local(s.pose(first.0, first.1)).iter().any(|&(o, _)| counts(o as u32) && g.g[o as usize] < tau)
}

/// How far a motion leaves the walk from its target (lexicographic, less is better): moves
/// left to the target; then, at the target, the heading error, or on the way whether the new
/// heading has a translation that gets closer; then whether it collides.
pub(crate) type WalkKey = (u32, u32, bool);

/// The walk's target from `(pos, h0)`: the pose with the best `gain` per distance (in the
/// moves the kinematics really make), among the poses whose gain is above [`WORTH`]; `None` when
/// no reachable pose gains anything.
pub(crate) fn walk_target(s: &EnvScene, reach: &Reach, pos: u32, h0: u16, gain: impl FnMut(u32, u16) -> f32) -> Option<(u32, u16)> {
    walk_best(s, reach, pos, h0, gain).map(|(_, p, h)| (p, h))
}

/// [`walk_target`] with its gain per distance: `(gain / (1 + moves), position, heading)`.
pub(crate) fn walk_best(s: &EnvScene, reach: &Reach, pos: u32, h0: u16, mut gain: impl FnMut(u32, u16) -> f32) -> Option<(f32, u32, u16)> {
    let from = reach.distances(s, pos, h0, false);
    let mut best: Option<(f32, u32, u16)> = None;
    for p in 0..s.space.num_positions() as u32 {
        if from[p as usize] == u32::MAX {
            continue;
        }
        for h in reach.headings(s, h0) {
            let g = gain(p, h);
            if g > WORTH {
                let v = g / (1.0 + from[p as usize] as f32);
                if best.is_none_or(|(b, _, _)| v > b) {
                    best = Some((v, p, h));
                }
            }
        }
    }
    best
}

/// The [`WalkKey`] of each of `motions` from the env's pose toward `target` (motions that
/// leave the pose unchanged or end where the target cannot be reached are left out); `None`
/// when the target cannot be reached from the env's position (a one-way move took the agent
/// out of its basin). From any pose either a translation along the current heading gets
/// closer or a turn in place faces one that does, so the distance falls at least every
/// second action.
pub(crate) fn walk_keys(env: &Env, s: &EnvScene, reach: &Reach, motions: &[Action], (t, th): (u32, u16)) -> Option<Vec<(Action, WalkKey)>> {
    let (pos, h0, hs) = (env.position(), env.heading(), s.space.headings);
    let to = reach.distances(s, t, h0, true);
    if to[pos as usize] == u32::MAX {
        return None;
    }
    let mut keys = Vec::with_capacity(motions.len());
    for &a in motions {
        let Some((p1, h1, col)) = Oracle::motion(env, s, reach, pos, h0, a) else { continue };
        if (p1, h1) == (pos, h0) || to[p1 as usize] == u32::MAX {
            continue;
        }
        let d = to[p1 as usize];
        let next = if p1 == t {
            ((h1 as i32 - th as i32).rem_euclid(hs as i32)).min((th as i32 - h1 as i32).rem_euclid(hs as i32)) as u32
        } else if reach.succ[s.pose(p1, h1) as usize].iter().any(|&q| to[q as usize] < d) {
            0
        } else {
            1
        };
        keys.push((a, (d, next, col)));
    }
    Some(keys)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ego_config::EgoConfig;
    use crate::env::EnvConfig;

    /// The look-ahead with each second view's gain remembered where the first view counts no
    /// object below tau gives, along the explorer's episodes on real kitchens, for the
    /// explorer's objects (those it has seen) and for the oracle's (every ground-truth node),
    /// the same value to the last bit as counting every second view after its first; and
    /// both ways are taken.
    #[test]
    fn remembered_second_gains_give_the_look_ahead_to_the_last_bit() {
        let ego = EgoConfig { enabled: true, motions: true, walk: true, ahead: true, ..EgoConfig::default() };
        let (_dir, w) =
            crate::test_world::real_kitchens(&[2, 28, 30], EnvConfig { action_space: ActionSpace::Mh, ego, ..EnvConfig::default() });
        let w = EgoWorld::new(w).unwrap();
        let space = ActionSpace::Mh;
        let motions = space.motions(4);
        let look = look_set(space, &motions);
        let (mut fast, mut full) = (0usize, 0usize);
        for scene in 0..3 {
            let mut e = EgoEnv::new(&w, vec![scene], 11);
            let mut explorer = Oracle::explorer(w.reach_tables(space, 4), EXPLORER_FRONTIER).with_lookahead(true);
            let reach = w.motion_reach().get(&w, scene);
            let s = &w.scenes[scene];
            e.reset();
            for _ in 0..25 {
                let g = e.graph();
                let shown = &e.memory().shown;
                let view = &w.views[scene];
                let seen = |o: u32| g.is_seen(o) && g.is_gt_node(o);
                let gt = |o: u32| g.is_gt_node(o);
                let counts: [&dyn Fn(u32) -> bool; 2] = [&seen, &gt];
                for counts in counts {
                    let (mut memo, mut gains) = (ViewMemo::new(s), ViewMemo::new(s));
                    for &a in motions.iter().step_by(3) {
                        let (p1, h1, _) = Oracle::motion(&e, s, &reach, e.position(), e.heading(), a).unwrap();
                        let mut frontier = |p, hh| memo.get(s, p, hh, || EXPLORER_FRONTIER * shown.unseen_worth(view, s, p, hh));
                        let remembered = lookahead(&e, s, &reach, &look, (p1, h1), &mut frontier, &mut gains, counts);
                        let seconds = look.iter().filter_map(|&b| Oracle::motion(&e, s, &reach, p1, h1, b));
                        let counted = best_second(seconds, &mut frontier, |p2, h2| second_gain(&e, s, (p1, h1), (p2, h2), &counts));
                        assert_eq!(remembered.to_bits(), counted.to_bits(), "scene {scene}, step {}, first pose ({p1}, {h1})", e.steps());
                        if first_matters(&e, s, (p1, h1), &counts) {
                            full += 1;
                        } else {
                            fast += 1;
                        }
                    }
                }
                let a = explorer.act(&e);
                if e.step(a).unwrap().done {
                    break;
                }
            }
        }
        assert!(fast > 1000 && full > 1000, "{fast} first poses remembered, {full} counted");
    }
}
