//! The adaptive curriculum for the large action spaces (SH504 and MH), owned by the learner.
//!
//! After every training block the learner feeds the block's aggregated rollout statistics
//! (mean Node Recall, return and episode length) to [`Curriculum::end_block`] and reads back
//! the stage (1..=4, sent to the actors with the weights; the masks live in
//! `essg_sim::actions`) and the entropy coefficient for the next block.
//!
//! Hyperparameters: the paper's appendix "Adaptive Curriculum for Large Discrete Action
//! Spaces", table "Curriculum learning hyperparameters for large action spaces": min. stage
//! blocks 50, plateau evaluation window W 50, recent window R 10, plateau threshold 0.02,
//! forced-promotion backstop 250 blocks, entropy boost 2.0 for 20 blocks, EMA alpha 0.2.
//!
//! Rule: each metric is smoothed by an EMA (reset when a stage begins) and the smoothed value
//! of every block is appended to the stage's history. A block whose stats are missing (no
//! episode finished) or non-finite carries the last smoothed value forward. A stage promotes
//! (a) by backstop once it has lasted `backstop_blocks` blocks, or (b) by plateau when its
//! block count is a multiple of W, at least `min_stage_blocks`, the history holds W values,
//! and for all three metrics `|mean(last R) - mean(preceding W-R)| / max(|earlier|, 1e-8)`
//! is below the threshold. The whole state serialises, so a checkpoint restores it exactly.

use crate::error::TrainError;
use essg_sim::error::ConfigError;
use serde::{Deserialize, Serialize};

/// Curriculum hyperparameters; `Default` is the paper's table (with the curriculum off).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CurriculumConfig {
    /// Off means the full action space (stage `stages`) from the start, never changing.
    pub enabled: bool,
    /// Minimum blocks in a stage before a plateau promotion.
    pub min_stage_blocks: u32,
    /// Plateau evaluation window W (blocks); plateau checks happen every W blocks of a stage.
    pub window: u32,
    /// Recent window R (blocks), compared against the preceding W - R.
    pub recent: u32,
    /// Relative-change threshold below which a metric counts as plateaued.
    pub threshold: f64,
    /// Forced promotion after this many blocks in a stage.
    pub backstop_blocks: u32,
    /// Entropy coefficient factor right after a promotion.
    pub entropy_boost: f64,
    /// Blocks over which the boost decays linearly back to 1.
    pub boost_blocks: u32,
    /// EMA weight on the new value.
    pub ema_alpha: f64,
    /// Number of stages (the last one is the full action space when `stages` is 4).
    pub stages: u8,
}

impl Default for CurriculumConfig {
    fn default() -> Self {
        // The paper's table; `stages` from its stage table (16 / 48 / 160 / 504 motions).
        CurriculumConfig {
            enabled: false,
            min_stage_blocks: 50,
            window: 50,
            recent: 10,
            threshold: 0.02,
            backstop_blocks: 250,
            entropy_boost: 2.0,
            boost_blocks: 20,
            ema_alpha: 0.2,
            stages: 4,
        }
    }
}

impl CurriculumConfig {
    /// Checks every value; the error's key is like `curriculum.window`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let unit = |x: f64, lo: f64| x.is_finite() && x >= lo;
        let checks = [
            ("window", self.window >= 1, "must be >= 1"),
            ("recent", self.recent >= 1 && self.recent < self.window, "must be >= 1 and < curriculum.window"),
            ("threshold", unit(self.threshold, 0.0) && self.threshold > 0.0, "must be a finite number > 0"),
            ("backstop_blocks", self.backstop_blocks >= 1, "must be >= 1"),
            ("min_stage_blocks", self.min_stage_blocks <= self.backstop_blocks, "must be <= curriculum.backstop_blocks"),
            ("entropy_boost", unit(self.entropy_boost, 1.0), "must be a finite number >= 1"),
            ("ema_alpha", self.ema_alpha > 0.0 && self.ema_alpha <= 1.0, "must be in (0, 1]"),
            ("stages", (1..=4).contains(&self.stages), "must be in 1..=4"),
        ];
        match checks.iter().find(|c| !c.1) {
            Some((k, _, why)) => Err(ConfigError::invalid(format!("curriculum.{k}"), why.to_string())),
            None => Ok(()),
        }
    }

    /// The last stage, clamped to 1..=4 so that even an unvalidated config stays in range.
    fn last_stage(&self) -> u8 {
        self.stages.clamp(1, 4)
    }
}

/// One block's aggregates over the episodes that finished in it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BlockStats {
    /// Mean Node Recall (the rollout score).
    pub score: f64,
    /// Mean episodic return.
    pub episode_return: f64,
    /// Mean episode length (steps).
    pub episode_length: f64,
}

/// Why a stage was left.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum PromotionReason {
    /// All three smoothed metrics plateaued.
    Plateau,
    /// The stage reached `backstop_blocks`.
    Backstop,
}

/// A recorded promotion.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Promotion {
    /// The block index passed to the `end_block` call that promoted.
    pub block: u64,
    /// Stage left.
    pub from: u8,
    /// Stage entered (`from + 1`).
    pub to: u8,
    pub reason: PromotionReason,
}

/// EMA and the stage's smoothed history of one metric (at most `window` values are kept,
/// all a plateau check reads). Floats serialise as shortest round-trip strings so that a
/// JSON checkpoint restores them bit for bit whatever the JSON parser's float precision.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(into = "TrackRepr", try_from = "TrackRepr")]
struct Track {
    ema: Option<f64>,
    history: Vec<f64>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TrackRepr {
    ema: Option<String>,
    history: Vec<String>,
}

impl From<Track> for TrackRepr {
    fn from(t: Track) -> Self {
        let s = |x: f64| format!("{x:?}");
        TrackRepr { ema: t.ema.map(s), history: t.history.into_iter().map(s).collect() }
    }
}

impl TryFrom<TrackRepr> for Track {
    type Error = String;
    fn try_from(r: TrackRepr) -> Result<Self, String> {
        let p = |s: &String| match s.parse::<f64>() {
            Ok(x) if x.is_finite() => Ok(x),
            _ => Err(format!("curriculum state: {s:?} is not a finite number")),
        };
        Ok(Track { ema: r.ema.as_ref().map(p).transpose()?, history: r.history.iter().map(p).collect::<Result<_, _>>()? })
    }
}

impl Track {
    /// Feeds one block's value (`None` or non-finite: carry the last smoothed value forward).
    fn push(&mut self, x: Option<f64>, alpha: f64, cap: usize) {
        if let Some(v) = x.filter(|v| v.is_finite()) {
            let next = match self.ema {
                None => v,
                Some(e) => alpha * v + (1.0 - alpha) * e,
            };
            if next.is_finite() {
                self.ema = Some(next);
            }
        }
        if let Some(e) = self.ema {
            self.history.push(e);
            let excess = self.history.len().saturating_sub(cap);
            self.history.drain(..excess);
        }
    }

    /// Whether the last `window` smoothed values are flat: the relative change between the
    /// mean of the last `recent` and the mean of the `window - recent` before is < threshold.
    fn plateaued(&self, window: usize, recent: usize, threshold: f64) -> bool {
        if recent == 0 || recent >= window || self.history.len() < window {
            return false;
        }
        let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
        let (earlier, last) = self.history[self.history.len() - window..].split_at(window - recent);
        let (e, r) = (mean(earlier), mean(last));
        (r - e).abs() / e.abs().max(1e-8) < threshold // NaN compares false: no promotion
    }
}

/// The curriculum's complete state (serialisable into a checkpoint).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Curriculum {
    cfg: CurriculumConfig,
    stage: u8,
    /// Blocks ended in the current stage (missing-episode blocks included).
    blocks_in_stage: u32,
    /// Score, return and episode length, in that order.
    metrics: [Track; 3],
    /// Blocks ended since the last promotion (`None` before the first), for the entropy ramp.
    since_promotion: Option<u32>,
    promotions: Vec<Promotion>,
}

impl Curriculum {
    /// Stage 1 when enabled, otherwise the last stage (`stages`) for good.
    pub fn new(cfg: CurriculumConfig) -> Self {
        let stage = if cfg.enabled { 1 } else { cfg.last_stage() };
        Curriculum { cfg, stage, blocks_in_stage: 0, metrics: Default::default(), since_promotion: None, promotions: vec![] }
    }

    /// The stage for the next block (1..=`stages`).
    pub fn stage(&self) -> u8 {
        self.stage
    }
    /// The configuration this curriculum runs with.
    pub fn config(&self) -> &CurriculumConfig {
        &self.cfg
    }
    /// Blocks ended in the current stage.
    pub fn blocks_in_stage(&self) -> u32 {
        self.blocks_in_stage
    }
    /// All promotions so far, oldest first.
    pub fn promotions(&self) -> &[Promotion] {
        &self.promotions
    }

    /// The entropy coefficient for the next block: `base`, except `k` blocks after a
    /// promotion with `k < boost_blocks`, where it is `base * (boost + (1 - boost) k / boost_blocks)`
    /// (so `boost * base` right after the promotion and `base` again at `k = boost_blocks`).
    pub fn entropy_coef(&self, base: f64) -> f64 {
        match self.since_promotion {
            Some(k) if self.cfg.enabled && k < self.cfg.boost_blocks => {
                let b = self.cfg.entropy_boost;
                base * (b + (1.0 - b) * (k as f64 / self.cfg.boost_blocks as f64))
            }
            _ => base,
        }
    }

    /// Ends block `block` with its stats (`None` when no episode finished in it) and returns
    /// the promotion it triggered, if any. See the module docs for the rule.
    #[allow(clippy::manual_is_multiple_of)] // `is_multiple_of` needs Rust 1.87; the workspace says 1.85
    pub fn end_block(&mut self, block: u64, stats: Option<BlockStats>) -> Option<Promotion> {
        self.since_promotion = self.since_promotion.map(|k| k.saturating_add(1));
        self.blocks_in_stage = self.blocks_in_stage.saturating_add(1);
        if !self.cfg.enabled || self.stage >= self.cfg.last_stage() {
            return None;
        }
        let (w, r) = (self.cfg.window as usize, self.cfg.recent as usize);
        let (alpha, cap) = (self.cfg.ema_alpha, w.max(1));
        let values = stats.map(|s| [s.score, s.episode_return, s.episode_length]);
        for (i, t) in self.metrics.iter_mut().enumerate() {
            t.push(values.map(|v| v[i]), alpha, cap);
        }

        let n = self.blocks_in_stage;
        let reason = if n >= self.cfg.backstop_blocks {
            PromotionReason::Backstop
        } else if n >= self.cfg.min_stage_blocks
            && self.cfg.window > 0
            && n % self.cfg.window == 0
            && self.metrics.iter().all(|t| t.plateaued(w, r, self.cfg.threshold))
        {
            PromotionReason::Plateau
        } else {
            return None;
        };
        let p = Promotion { block, from: self.stage, to: self.stage + 1, reason };
        self.stage += 1;
        self.blocks_in_stage = 0;
        self.metrics = Default::default();
        self.since_promotion = Some(0);
        self.promotions.push(p);
        Some(p)
    }

    /// The state as JSON (for checkpoints).
    pub fn to_json(&self) -> serde_json::Value {
        // Cannot fail: no maps with non-string keys; a NaN config value becomes null.
        serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
    }

    /// Restores a state written by [`Curriculum::to_json`], checking its config and stage.
    pub fn from_json(v: &serde_json::Value) -> Result<Self, TrainError> {
        let c: Curriculum = serde_json::from_value(v.clone()).map_err(|e| format!("curriculum state: {e}"))?;
        c.cfg.validate().map_err(|e| format!("curriculum state: {e}"))?;
        if !(1..=c.cfg.last_stage()).contains(&c.stage) {
            return Err(TrainError::mismatch(format!("curriculum state: stage {} outside 1..={}", c.stage, c.cfg.stages)));
        }
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn on() -> CurriculumConfig {
        CurriculumConfig { enabled: true, ..Default::default() }
    }
    fn flat() -> Option<BlockStats> {
        Some(BlockStats { score: 0.5, episode_return: 1.5, episode_length: 30.0 })
    }
    /// Feeds blocks `from..to` from `f`, returning the promotions.
    fn run(c: &mut Curriculum, from: u64, to: u64, f: impl Fn(u64) -> Option<BlockStats>) -> Vec<Promotion> {
        (from..to).filter_map(|b| c.end_block(b, f(b))).collect()
    }
    /// Minimal LCG (Knuth's MMIX constants), uniform in [0, 1).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[test]
    fn defaults_are_the_paper_table_and_validate_names_the_key() {
        let d = CurriculumConfig::default();
        assert!(!d.enabled);
        assert_eq!((d.min_stage_blocks, d.window, d.recent, d.backstop_blocks, d.boost_blocks, d.stages), (50, 50, 10, 250, 20, 4));
        assert_eq!((d.threshold, d.entropy_boost, d.ema_alpha), (0.02, 2.0, 0.2));
        assert!(d.validate().is_ok());
        type Edit = fn(&mut CurriculumConfig);
        let bad: [(Edit, &str); 12] = [
            (|c| c.recent = 50, "recent"),
            (|c| c.recent = 0, "recent"),
            (|c| c.window = 0, "window"),
            (|c| c.ema_alpha = 0.0, "ema_alpha"),
            (|c| c.ema_alpha = 1.5, "ema_alpha"),
            (|c| c.ema_alpha = f64::NAN, "ema_alpha"),
            (|c| c.threshold = f64::NAN, "threshold"),
            (|c| c.threshold = 0.0, "threshold"),
            (|c| c.stages = 5, "stages"),
            (|c| c.stages = 0, "stages"),
            (|c| c.min_stage_blocks = 300, "min_stage_blocks"),
            (|c| c.entropy_boost = 0.5, "entropy_boost"),
        ];
        for (f, key) in bad {
            let mut c = on();
            f(&mut c);
            assert_eq!(c.validate().unwrap_err().key(), format!("curriculum.{key}"));
        }
        assert!(CurriculumConfig { ema_alpha: 1.0, ..on() }.validate().is_ok());
    }

    #[test]
    fn toml_fills_defaults_and_refuses_unknown_keys() {
        #[derive(Deserialize)]
        struct Top {
            curriculum: CurriculumConfig,
        }
        let t: Top = toml::from_str("[curriculum]\nenabled = true\nwindow = 40\n").unwrap();
        assert_eq!(t.curriculum, CurriculumConfig { window: 40, ..on() });
        assert!(toml::from_str::<Top>("[curriculum]\nwindw = 40\n").is_err());
    }

    #[test]
    fn flat_signal_promotes_at_the_first_check() {
        // Blocks are numbered from 0. Block 49 is the 50th block of stage 1: the block count
        // reaches 50 = min_stage_blocks = W, the history holds 50 constant values and every
        // relative change is 0 < 0.02, so block 49 promotes; likewise 99 and 149 (each stage
        // restarts its count). Stage 4 is the last: nothing more happens.
        let mut c = Curriculum::new(on());
        assert_eq!(c.stage(), 1);
        let p = run(&mut c, 0, 1000, |_| flat());
        let at: Vec<_> = p.iter().map(|p| (p.block, p.from, p.to, p.reason)).collect();
        use PromotionReason::Plateau;
        assert_eq!(at, vec![(49, 1, 2, Plateau), (99, 2, 3, Plateau), (149, 3, 4, Plateau)]);
        assert_eq!(c.stage(), 4);
        assert_eq!(c.promotions(), &p[..]);
    }

    #[test]
    fn improving_signal_waits_for_the_backstop() {
        // Any one metric rising 1 % per block blocks the plateau rule (all three must be flat).
        for which in 0..3 {
            let mut c = Curriculum::new(on());
            let p = run(&mut c, 0, 250, |b| {
                let g = 1.01f64.powi(b as i32);
                let m = |i: usize, v: f64| if i == which { v * g } else { v };
                Some(BlockStats { score: m(0, 0.2), episode_return: m(1, -0.5), episode_length: m(2, 20.0) })
            });
            assert_eq!(p.len(), 1, "metric {which}");
            assert_eq!((p[0].block, p[0].reason, c.stage()), (249, PromotionReason::Backstop, 2));
        }
    }

    #[test]
    fn entropy_ramp_decays_linearly() {
        let mut c = Curriculum::new(on());
        assert_eq!(c.entropy_coef(0.01), 0.01);
        run(&mut c, 0, 49, |_| flat());
        assert_eq!(c.entropy_coef(0.01), 0.01);
        assert!(c.end_block(49, flat()).is_some());
        for k in 0..=25u64 {
            let want = if k >= 20 { 0.01 } else { 0.01 * (2.0 - k as f64 / 20.0) };
            assert!((c.entropy_coef(0.01) - want).abs() < 1e-15, "k={k}");
            c.end_block(50 + k, flat());
        }
        assert_eq!(c.entropy_coef(0.01), 0.01);
    }

    #[test]
    fn stages_are_bounded_and_disabled_stays_last() {
        for stages in 1..=4u8 {
            let mut c = Curriculum::new(CurriculumConfig { stages, ..on() });
            run(&mut c, 0, 2000, |b| if b % 7 == 0 { None } else { flat() });
            assert_eq!(c.stage(), stages);
            assert_eq!(c.promotions().len(), stages as usize - 1);
        }
        let mut d = Curriculum::new(CurriculumConfig::default());
        assert_eq!(d.stage(), 4);
        assert!(run(&mut d, 0, 2000, |b| if b % 3 == 0 { None } else { flat() }).is_empty());
        assert_eq!((d.stage(), d.entropy_coef(0.05)), (4, 0.05));
    }

    #[test]
    fn missing_episode_blocks_count() {
        // No stats at all: no history, so only the backstop can promote, at the 250th block.
        let mut c = Curriculum::new(on());
        let p = run(&mut c, 0, 250, |_| None);
        assert_eq!((p.len(), p[0].block, p[0].reason), (1, 249, PromotionReason::Backstop));
        // Stats then gaps: gaps carry the last smoothed value forward and count.
        let mut c = Curriculum::new(on());
        assert_eq!(run(&mut c, 0, 50, |b| if b < 10 { flat() } else { None })[0].block, 49);
        // Five leading gaps have nothing to carry: at block 49 the history holds 45 < W values,
        // so the next check, the stage's 100th block (index 99), promotes.
        let mut c = Curriculum::new(on());
        run(&mut c, 0, 30, |b| if b < 5 { None } else { flat() });
        assert_eq!(c.blocks_in_stage(), 30);
        assert_eq!(run(&mut c, 30, 100, |_| flat())[0].block, 99);
        // A non-finite stat is missing for that block only.
        let mut c = Curriculum::new(on());
        let nan = |b: u64| Some(BlockStats { score: if b % 3 == 1 { f64::NAN } else { 0.5 }, ..flat().unwrap() });
        assert_eq!(run(&mut c, 0, 50, nan)[0].block, 49);
    }

    #[test]
    fn round_trip_mid_stage_continues_identically() {
        let mut rng = Lcg(7);
        let seq: Vec<Option<BlockStats>> = (0..800)
            .map(|_| {
                let (a, b, c) = (rng.next(), rng.next(), rng.next());
                (a > 0.1).then_some(BlockStats { score: 0.4 + 0.01 * a, episode_return: 1.0 + 0.02 * b, episode_length: 25.0 + c })
            })
            .collect();
        let mut orig = Curriculum::new(on());
        for (b, s) in seq.iter().enumerate().take(137) {
            orig.end_block(b as u64, *s);
        }
        assert!(orig.blocks_in_stage() > 0);
        let text = serde_json::to_string(&orig.to_json()).unwrap();
        let mut back = Curriculum::from_json(&serde_json::from_str(&text).unwrap()).unwrap();
        assert_eq!(back, orig);
        let mut later = 0;
        for (b, s) in seq.iter().enumerate().skip(137) {
            let (p, q) = (orig.end_block(b as u64, *s), back.end_block(b as u64, *s));
            assert_eq!(p, q);
            assert_eq!((orig.stage(), orig.entropy_coef(0.01)), (back.stage(), back.entropy_coef(0.01)));
            later += p.is_some() as u32;
        }
        assert!(later > 0, "the continuation should promote at least once");
        assert_eq!(back, orig);
        assert!(Curriculum::from_json(&serde_json::json!({"stage": 9})).is_err());
    }

    #[test]
    fn random_inputs_never_panic() {
        let mut rng = Lcg(42);
        let specials = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, f64::MAX, -f64::MAX, 0.0, -1e-300];
        for _ in 0..200 {
            let mut pick = |scale: f64| -> f64 {
                let u = rng.next();
                if u < 0.3 {
                    specials[(u * 100.0) as usize % specials.len()]
                } else {
                    (u - 0.5) * scale
                }
            };
            let random = CurriculumConfig {
                enabled: pick(1.0) > -0.2,
                min_stage_blocks: (pick(1.0).abs() * 120.0) as u32,
                window: (pick(1.0).abs() * 120.0) as u32,
                recent: (pick(1.0).abs() * 60.0) as u32,
                threshold: pick(0.2),
                backstop_blocks: (pick(1.0).abs() * 600.0) as u32,
                entropy_boost: pick(8.0),
                boost_blocks: (pick(1.0).abs() * 60.0) as u32,
                ema_alpha: pick(2.0),
                stages: (pick(1.0).abs() * 12.0) as u8,
            };
            let cfg = if pick(1.0) < 0.0 { on() } else { random };
            let mut c = Curriculum::new(cfg.clone());
            for b in 0..400u64 {
                let s =
                    (pick(1.0) > -0.35).then(|| BlockStats { score: pick(2.0), episode_return: pick(50.0), episode_length: pick(200.0) });
                c.end_block(b, s);
                let _ = c.entropy_coef(pick(1.0));
                assert!(c.stage() >= 1 && c.stage() <= cfg.stages.clamp(1, 4));
            }
            let restored = Curriculum::from_json(&c.to_json());
            if cfg.validate().is_ok() {
                assert_eq!(restored.unwrap(), c);
            }
        }
    }
}
