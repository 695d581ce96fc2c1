//! The paper's reward: the temporal difference of the potential
//! `S_t = lambda_node (R_node + lambda_p P_node) + R_edge + lambda_p P_edge + lambda_d D_t - rho t`
//! plus four event terms (collision, movement, exploration, stop), with every coefficient
//! from the paper's hyperparameter table.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardParams {
    pub lambda_node: f32,
    pub lambda_p: f32,
    pub lambda_d: f32,
    /// Edge visibility, 1 for metadata-derived edges (it cancels in the difference).
    pub p_edge: f32,
    pub rho: f32,
    pub collision_penalty: f32,
    pub move_bonus: f32,
    pub exploration_bonus: f32,
    pub stop_bonus: f32,
    /// Minimum steps since the last new object for the stop bonus (K).
    pub stop_min_steps: u32,
    /// A translation is a collision when it falls short of its target by more than this.
    pub collision_tolerance: f32,
    /// A translation earns the movement bonus when it covers more than this.
    pub move_threshold: f32,
}

impl Default for RewardParams {
    fn default() -> Self {
        RewardParams {
            lambda_node: 0.1,
            lambda_p: 0.5,
            lambda_d: 0.001,
            p_edge: 1.0,
            rho: 0.001,
            collision_penalty: -0.02,
            move_bonus: 0.005,
            exploration_bonus: 0.01,
            stop_bonus: 0.05,
            stop_min_steps: 5,
            collision_tolerance: 0.05,
            move_threshold: 0.05,
        }
    }
}

impl RewardParams {
    pub fn validate(&self) -> Result<(), (String, String)> {
        let all = [
            ("lambda_node", self.lambda_node),
            ("lambda_p", self.lambda_p),
            ("lambda_d", self.lambda_d),
            ("p_edge", self.p_edge),
            ("rho", self.rho),
            ("collision_penalty", self.collision_penalty),
            ("move_bonus", self.move_bonus),
            ("exploration_bonus", self.exploration_bonus),
            ("stop_bonus", self.stop_bonus),
            ("collision_tolerance", self.collision_tolerance),
            ("move_threshold", self.move_threshold),
        ];
        for (k, v) in all {
            if !v.is_finite() {
                return Err((format!("reward.{k}"), "must be a finite number".into()));
            }
        }
        if self.collision_penalty > 0.0 {
            return Err(("reward.collision_penalty".into(), "is a penalty and must be <= 0".into()));
        }
        Ok(())
    }

    /// The potential `S_t`.
    pub fn potential(&self, node_recall: f32, mean_vis: f32, edge_recall: f32, diversity: u32, t: u32) -> f32 {
        self.lambda_node * (node_recall + self.lambda_p * mean_vis) + edge_recall + self.lambda_p * self.p_edge
            + self.lambda_d * diversity as f32
            - self.rho * t as f32
    }
}

/// The event terms of one step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Events {
    pub collision: bool,
    pub moved: bool,
    pub explored: bool,
    pub stop_bonus: bool,
}

impl Events {
    pub fn reward(&self, p: &RewardParams) -> f32 {
        let mut r = 0.0;
        if self.collision {
            r += p.collision_penalty;
        }
        if self.moved {
            r += p.move_bonus;
        }
        if self.explored {
            r += p.exploration_bonus;
        }
        if self.stop_bonus {
            r += p.stop_bonus;
        }
        r
    }
}
