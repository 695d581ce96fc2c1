//! `[stop]` of a run config: how a learned policy's evaluation episodes end (an option
//! beyond the paper). By default its own Stop head alone ends them; with `rule =
//! "explorer"` an explorer (`policy::Oracle::explorer`) also follows each episode, its
//! memory fed by the views of the policy's own poses, and the episode ends with Stop where
//! that explorer's `policy::StopRule` stops. The held-out evaluation
//! (`essg-learner`, `rollout::LearnedBatch`) and the trajectory maps of a run
//! (`essg-eval plot trajectories --run`, which read the run's `config.toml`) both apply it.

use crate::error::ConfigError;
use crate::plan::policy::{StopRule, EXPLORER_FRONTIER};
use serde::{Deserialize, Serialize};

/// The explorer's Stop rule on the policy's own episode (`[stop] rule = "explorer"`): an
/// explorer (`Oracle::explorer`, frontier weight `frontier`, look-ahead `lookahead`, the
/// world's frontier) follows each env, its memory fed by the views of the policy's own
/// poses, and where its rule (`policy::StopRule`) would stop the policy's action is Stop.
/// Its inputs are what the agent has observed (the views its poses showed, the objects its
/// graph has seen); where it walks on, the policy's own action is taken (its Stop head
/// included).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RuleStop {
    pub rule: StopRule,
    pub frontier: f32,
    pub lookahead: bool,
}

/// How the policy's episodes end in evaluation (an option beyond the paper): `rule =
/// "policy"` (the default) by the policy's own Stop head alone; `rule = "explorer"` also where
/// the explorer's Stop rule, run on the policy's own episode, stops (`RuleStop`: an
/// explorer of frontier weight `frontier` and look-ahead `lookahead` follows the episode, its
/// memory fed by the views of the policy's poses, and stops by `policy::StopRule` over what
/// it has observed: below the two-step score `below`, unless its walk offers a gain per move
/// of `rate * (steps / 25)^rise` or its edges hold the worth `left`; or as step `at`).
/// Training episodes are not affected: they run to the budget or the Stop head.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StopConfig {
    /// `policy` or `explorer`.
    pub rule: String,
    pub frontier: f64,
    pub lookahead: bool,
    pub below: Option<f64>,
    pub rate: Option<f64>,
    pub rise: f64,
    pub left: Option<f64>,
    pub at: Option<u32>,
}

impl Default for StopConfig {
    fn default() -> Self {
        StopConfig {
            rule: "policy".into(),
            frontier: EXPLORER_FRONTIER as f64,
            lookahead: true,
            below: None,
            rate: None,
            rise: 0.0,
            left: None,
            at: None,
        }
    }
}

impl StopConfig {
    /// The explorer's rule, `None` with `rule = "policy"`.
    pub fn rule_stop(&self) -> Option<RuleStop> {
        (self.rule == "explorer").then(|| RuleStop {
            rule: StopRule {
                below: self.below.map(|x| x as f32),
                rate: self.rate.map(|x| x as f32),
                rise: self.rise as f32,
                left: self.left.map(|x| x as f32),
                at: self.at,
            },
            frontier: self.frontier as f32,
            lookahead: self.lookahead,
        })
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        match self.rule.as_str() {
            "policy" => {
                if self.below.is_some() || self.rate.is_some() || self.left.is_some() || self.at.is_some() || self.rise != 0.0 {
                    return Err(ConfigError::invalid(
                        "stop.rule",
                        "\"policy\" ends episodes by the Stop head alone: set rule = \"explorer\" for below, rate, rise, left or at",
                    ));
                }
            }
            "explorer" => {
                if !(self.frontier >= 0.0 && self.frontier <= 1.0) {
                    return Err(ConfigError::invalid("stop.frontier", "must be between 0 and 1"));
                }
                if self.below.is_none() && self.at.is_none() {
                    return Err(ConfigError::invalid(
                        "stop.rule",
                        "\"explorer\" needs below or at: without either the explorer stops only where no reachable pose adds anything",
                    ));
                }
                let r = self.rule_stop().expect("the explorer's rule");
                r.rule.validate(|f| format!("stop.{f}"))?;
            }
            other => return Err(ConfigError::invalid("stop.rule", format!("{other:?}: use policy or explorer"))),
        }
        Ok(())
    }
}

/// The `[stop]` table of a run's config file (`RUN/config.toml`, the learner's resolved
/// config), its default where the file has none; checked.
pub fn of_run_config(text: &str) -> Result<StopConfig, ConfigError> {
    let v: toml::Value = toml::from_str(text).map_err(|e| ConfigError::invalid("config.toml", e.to_string()))?;
    let cfg = match v.get("stop") {
        Some(t) => t.clone().try_into::<StopConfig>().map_err(|e| ConfigError::invalid("stop", e.to_string()))?,
        None => StopConfig::default(),
    };
    cfg.validate()?;
    Ok(cfg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_config_s_stop_table_is_read_checked_and_defaults_to_the_stop_head() {
        let none = of_run_config("preset = \"small\"\n[train]\nblocks = 3\n").unwrap();
        assert_eq!((none.rule.as_str(), none.rule_stop()), ("policy", None));
        let r =
            of_run_config("[train]\nblocks = 3\n[stop]\nrule = \"explorer\"\nbelow = 0.01\nleft = 200.0\n").unwrap().rule_stop().unwrap();
        assert_eq!(r.rule, StopRule { below: Some(0.01), left: Some(200.0), ..StopRule::default() });
        assert_eq!((r.frontier, r.lookahead), (EXPLORER_FRONTIER, true));
        for (bad, key) in [
            ("[stop]\nrule = \"explorer\"\n", "stop.rule"),
            ("[stop]\nrule = \"explorer\"\nat = 0\n", "stop.at"),
            ("[stop]\nrul = \"policy\"\n", "stop"),
            ("[stop\n", "config.toml"),
        ] {
            let e = of_run_config(bad).unwrap_err().to_string();
            assert!(e.contains(key), "{bad:?}: {e}");
        }
    }
}
