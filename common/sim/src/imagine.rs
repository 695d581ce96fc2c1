//! The explorer's imagined roll-outs (`Oracle::with_rollout`, `essg-eval --rollout`): a
//! longer horizon than the planners' two-step look-ahead, on what the agent knows alone.
//! Measured, no gain (README, "Imagined roll-outs"), so no config or teacher uses them.
//!
//! The two-step explorer scores a motion by its view plus 0.8 times the best second view
//! after it (`policy::lookahead`), so it goes where the next two views pay most, and leaves
//! the rest of the room for later. A roll-out instead plays the explorer's own greedy choice
//! forward for `horizon` views from the motion's end pose, in imagination: each imagined
//! view is scored by what the explorer's memory (`frontier::Shown`, updated by the imagined
//! views before it) says is still unseen there, plus the gain toward tau it would bring to
//! the objects the graph has already seen (their global visibility updated along the way,
//! with the environment's aggregation and redundancy rules), less its collision cost; the
//! views after the first are weighed by `discount` per step. No object the agent has not
//! seen is read: the imagined views show cells, not objects, and what seen objects add
//! around them stays as the real memory counted it.
//!
//! With `horizon = 2` and `discount = 0.8` the roll-out's value is the two-step score
//! again, except that the second view's frontier is counted after the first (the
//! look-ahead counts their overlap twice). The explorer rolls out its best `candidates`
//! motions by the two-step score (distinct end poses) and takes the one whose roll-out is
//! worth most.

use crate::actions::Action;
use crate::coverage::Reach;
use crate::env::{Env, EnvScene};
use crate::frontier::Shown;
use crate::policy::{Oracle, COLLISION_COST, WORTH};

/// How the explorer rolls out its candidate motions (`essg-eval --rollout C,H,D`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rollout {
    /// How many of the best motions by the two-step score are rolled out.
    pub candidates: usize,
    /// Views per roll-out, the first (the motion's own) included.
    pub horizon: u32,
    /// The weight of each later view, per step.
    pub discount: f32,
}

impl Rollout {
    /// Parses `C,H,D` (candidates, horizon, discount) and checks the ranges.
    pub fn parse(s: &str) -> Result<Rollout, String> {
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        let [c, h, d] = parts[..] else {
            return Err(format!("{s:?}: use CANDIDATES,HORIZON,DISCOUNT (for example 8,6,0.8)"));
        };
        let r = Rollout {
            candidates: c.parse().map_err(|_| format!("{c:?} is not a count of candidates"))?,
            horizon: h.parse().map_err(|_| format!("{h:?} is not a count of views"))?,
            discount: d.parse().map_err(|_| format!("{d:?} is not a number"))?,
        };
        r.validate()?;
        Ok(r)
    }

    /// The ranges: 1-64 candidates, a horizon of 1-20 views, a discount in (0, 1].
    pub fn validate(&self) -> Result<(), String> {
        if !(1..=64).contains(&self.candidates) {
            return Err(format!("candidates must lie in 1 to 64, not {}", self.candidates));
        }
        if !(1..=20).contains(&self.horizon) {
            return Err(format!("horizon must lie in 1 to 20 views, not {}", self.horizon));
        }
        if !(self.discount > 0.0 && self.discount <= 1.0) {
            return Err(format!("discount must lie in (0, 1], not {}", self.discount));
        }
        Ok(())
    }
}

/// An imagined continuation of an episode: the memory of shown cells after its views, and
/// what its views added to the objects the graph has seen.
struct Imagined {
    shown: Shown,
    /// (object, global visibility after the imagined views) of the objects they saw.
    g: Vec<(u16, f32)>,
    /// (object, position) pairs the imagined views observed (the redundancy control).
    observed: Vec<(u16, u32)>,
}

impl Imagined {
    /// Each object the view from `(pos, h)` would add to, among those `counts` admits, with
    /// its global visibility after the view and its gain toward tau (the environment's
    /// aggregation and redundancy rules, after the imagined views before it).
    fn sightings<'a>(
        &'a self,
        env: &'a Env,
        s: &'a EnvScene,
        pos: u32,
        h: u16,
        counts: &'a impl Fn(u32) -> bool,
    ) -> impl Iterator<Item = (u16, f32, f32)> + 'a {
        let cfg = &env.world().cfg.graph;
        let g = env.graph();
        s.local(s.pose(pos, h)).iter().filter_map(move |&(o, l)| {
            if !counts(o as u32) || (cfg.redundancy_control && (g.was_observed(o as u32, pos) || self.observed.contains(&(o, pos)))) {
                return None;
            }
            let (cur, seen) = self.g.iter().find(|x| x.0 == o).map_or((g.g[o as usize], g.is_seen(o as u32)), |x| (x.1, true));
            let (new, gain) = cfg.sighting(cur, seen, l);
            Some((o, new, gain))
        })
    }

    /// Takes the view from `(pos, h)`.
    fn view(&mut self, env: &Env, s: &EnvScene, pos: u32, h: u16, counts: &impl Fn(u32) -> bool) {
        self.shown.show(&env.world().views[env.scene()], s, pos, h);
        let seen: Vec<(u16, f32)> = self.sightings(env, s, pos, h, counts).map(|(o, new, _)| (o, new)).collect();
        for (o, new) in seen {
            match self.g.iter_mut().find(|x| x.0 == o) {
                Some(x) => x.1 = new,
                None => self.g.push((o, new)),
            }
            self.observed.push((o, pos));
        }
    }
}

/// The value of a roll-out from the end pose `first` of a motion (`collided`: whether it
/// collides) for at most `horizon` views: the first view's worth, then the explorer's greedy
/// choice among `look` from each imagined pose, each later view weighed by `discount` per
/// step; it ends early where no motion is worth [`WORTH`]. `shown` is the explorer's
/// memory, `weight` its frontier weight, `counts` the objects whose gains count.
#[allow(clippy::too_many_arguments)]
pub(crate) fn value(
    env: &Env,
    s: &EnvScene,
    reach: &Reach,
    look: &[Action],
    shown: &Shown,
    weight: f32,
    first: (u32, u16),
    collided: bool,
    discount: f32,
    horizon: u32,
    counts: impl Fn(u32) -> bool,
) -> f32 {
    let view = &env.world().views[env.scene()];
    let cost = |c: bool| if c { COLLISION_COST } else { 0.0 };
    let mut im = Imagined { shown: shown.clone(), g: Vec::new(), observed: Vec::new() };
    let worth = |im: &Imagined, p: u32, h: u16| {
        weight * im.shown.unseen_worth(view, s, p, h) + im.sightings(env, s, p, h, &counts).map(|x| x.2).sum::<f32>()
    };
    let mut total = worth(&im, first.0, first.1) - cost(collided);
    im.view(env, s, first.0, first.1, &counts);
    let (mut pose, mut w) = (first, 1.0f32);
    for _ in 1..horizon {
        let mut best: Option<(f32, (u32, u16))> = None;
        for &b in look {
            let Some((p, h, col)) = Oracle::motion(env, s, reach, pose.0, pose.1, b) else { continue };
            if (p, h) == pose {
                continue;
            }
            let v = worth(&im, p, h) - cost(col);
            if best.map_or(true, |(x, _)| v > x) {
                best = Some((v, (p, h)));
            }
        }
        let Some((v, next)) = best.filter(|b| b.0 > WORTH) else { break };
        w *= discount;
        total += w * v;
        im.view(env, s, next.0, next.1, &counts);
        pose = next;
    }
    total
}

#[cfg(test)]
mod tests {
    use super::Rollout;

    #[test]
    fn a_rollout_is_parsed_and_its_ranges_are_checked() {
        assert_eq!(Rollout::parse("8, 6, 0.8"), Ok(Rollout { candidates: 8, horizon: 6, discount: 0.8 }));
        for (bad, says) in [
            ("8,6", "CANDIDATES,HORIZON,DISCOUNT"),
            ("0,6,0.8", "candidates"),
            ("8,0,0.8", "horizon"),
            ("8,21,0.8", "horizon"),
            ("8,6,0", "discount"),
            ("8,6,1.5", "discount"),
            ("x,6,0.8", "count of candidates"),
            ("8,6,nan", "discount"),
        ] {
            let e = Rollout::parse(bad).unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }
}
