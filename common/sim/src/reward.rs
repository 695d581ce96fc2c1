//! The paper's reward: the temporal difference of the potential
//! `S_t = lambda_node (R_node + lambda_p P_node) + R_edge + lambda_p P_edge + lambda_d D_t - rho t`
//! plus four event terms (collision, movement, exploration, stop), with every coefficient
//! from the paper's hyperparameter table.
//!
//! `kind = "recall"` is an option beyond the paper (its configs keep `paper`): a reward
//! aligned with Node Recall. Its potential is `recall_progress * P + recall_node * R_node`,
//! where `P` is the mean over ground-truth nodes of `min(g, tau) / tau` (per-object progress
//! toward the discovery threshold); each step costs `step_cost`; a collision costs
//! `recall_collision` (with no movement bonus for the partial move); and Stop is paid by
//! what is left to find, `-stop_left * (1 - R_node)` (with `budget_left`, so is the end of
//! the step budget, and a Stop then costs nothing against running out the clock). With a
//! `deadline` D, every step after the D-th costs `late_cost` instead of `step_cost`: a
//! budget of D steps for the episode, so that the reward's optimum is the most Node Recall
//! within D steps, ended by Stop (a step cost alone trades Node Recall for length at a rate
//! that does not say where to stop). The paper's potential weighs edge
//! recall ten times Node Recall and its diversity term pays for every new (object,
//! position) pair forever, so stopping never pays.

use crate::error::ConfigError;
use serde::{Deserialize, Serialize};

/// Which reward an env pays.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RewardKind {
    /// The paper's potential and event terms.
    #[default]
    Paper,
    /// The Node-Recall-aligned option (see the module header).
    Recall,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardParams {
    /// `paper` (default) or `recall`.
    pub kind: RewardKind,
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
    /// `recall`: weight of the per-object progress toward tau in the potential.
    pub recall_progress: f32,
    /// `recall`: weight of Node Recall in the potential.
    pub recall_node: f32,
    /// `recall`: cost of every step.
    pub step_cost: f32,
    /// `recall`: the collision penalty (<= 0).
    pub recall_collision: f32,
    /// `recall`: a Stop pays `-stop_left * (1 - Node Recall)`.
    pub stop_left: f32,
    /// `recall`: the end of the step budget pays what is left to find as a Stop does (off:
    /// only a Stop pays it, so running out the budget is never worse than stopping by more
    /// than the step costs it saves, and the policy learns not to stop).
    pub budget_left: bool,
    /// `recall`: the steps after this many cost `late_cost` (0: no deadline).
    pub deadline: u32,
    /// `recall`: the cost of every step after the `deadline`.
    pub late_cost: f32,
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
            kind: RewardKind::Paper,
            recall_progress: 1.0,
            recall_node: 1.0,
            step_cost: 0.01,
            recall_collision: -0.05,
            stop_left: 1.0,
            budget_left: false,
            deadline: 0,
            late_cost: 0.0,
        }
    }
}

impl RewardParams {
    pub fn validate(&self) -> Result<(), ConfigError> {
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
            ("recall_progress", self.recall_progress),
            ("recall_node", self.recall_node),
            ("step_cost", self.step_cost),
            ("recall_collision", self.recall_collision),
            ("stop_left", self.stop_left),
            ("late_cost", self.late_cost),
        ];
        for (k, v) in all {
            if !v.is_finite() {
                return Err(ConfigError::invalid(format!("reward.{k}"), "must be a finite number"));
            }
        }
        for (k, v) in [("collision_penalty", self.collision_penalty), ("recall_collision", self.recall_collision)] {
            if v > 0.0 {
                return Err(ConfigError::invalid(format!("reward.{k}"), "is a penalty and must be <= 0"));
            }
        }
        if self.step_cost < 0.0 || self.stop_left < 0.0 {
            return Err(ConfigError::invalid("reward.step_cost", "step_cost and stop_left are costs and must be >= 0"));
        }
        if self.deadline > 0 {
            if self.kind != RewardKind::Recall {
                return Err(ConfigError::invalid("reward.deadline", "only the recall reward has a deadline (kind = \"recall\")"));
            }
            if !(self.late_cost > self.step_cost) {
                return Err(ConfigError::invalid(
                    "reward.late_cost",
                    format!("a deadline needs a late_cost above the step_cost ({} against {})", self.late_cost, self.step_cost),
                ));
            }
        }
        Ok(())
    }

    /// The potential `S_t`.
    pub fn potential(&self, node_recall: f32, mean_vis: f32, edge_recall: f32, diversity: u32, t: u32) -> f32 {
        self.lambda_node * (node_recall + self.lambda_p * mean_vis)
            + edge_recall
            + self.lambda_p * self.p_edge
            + self.lambda_d * diversity as f32
            - self.rho * t as f32
    }
}

impl RewardParams {
    /// The `recall` potential from Node Recall and the per-object progress toward tau.
    pub fn recall_potential(&self, node_recall: f32, progress: f32) -> f32 {
        self.recall_progress * progress + self.recall_node * node_recall
    }

    /// The cost of the episode's `t`-th step (1-based): `late_cost` after the deadline.
    pub fn step_cost_at(&self, t: u32) -> f32 {
        if self.deadline > 0 && t > self.deadline {
            self.late_cost
        } else {
            self.step_cost
        }
    }

    /// The `recall` event terms of the episode's `t`-th step: its step cost, a collision,
    /// and a Stop (or, with `budget_left`, the budget's last step) with `node_recall` reached.
    pub fn recall_events(&self, t: u32, collided: bool, stopped: bool, at_budget: bool, node_recall: f32) -> f32 {
        let mut r = -self.step_cost_at(t);
        if collided {
            r += self.recall_collision;
        }
        if stopped || (at_budget && self.budget_left) {
            r -= self.stop_left * (1.0 - node_recall);
        }
        r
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
