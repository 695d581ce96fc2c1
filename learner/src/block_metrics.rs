//! The metrics of one block, by name: one table gives the struct's fields and their
//! TensorBoard tags / CSV columns (`METRICS`, in the CSV's order), so no code indexes a row
//! by position. Fields a block does not measure stay NaN (an empty CSV cell).

macro_rules! block_metrics {
    ($($(#[$doc:meta])* $field:ident => $tag:literal,)*) => {
        /// One block's metrics (see the module header).
        #[derive(Clone, Debug, PartialEq)]
        pub struct BlockMetrics {
            $($(#[$doc])* pub $field: f64,)*
        }

        impl Default for BlockMetrics {
            fn default() -> Self {
                BlockMetrics { $($field: f64::NAN,)* }
            }
        }

        /// The metric columns of every block (TensorBoard tags), in order.
        pub const METRICS: &[&str] = &[$($tag,)*];

        impl BlockMetrics {
            /// The values in the order of [`METRICS`].
            pub fn row(&self) -> Vec<f64> {
                vec![$(self.$field,)*]
            }
        }
    };
}

block_metrics! {
    /// Mean Node Recall of the episodes that ended in the block.
    score => "Rollout/score",
    episode_return => "Rollout/return",
    episode_length => "Rollout/episode_length",
    move_success => "Rollout/move_success",
    episodes => "Rollout/episodes",
    /// Fraction of those episodes that the step limit ended (not their own Stop).
    truncated => "Rollout/truncated",
    /// Their mean collisions per step.
    collision_rate => "Rollout/collision_rate",
    policy_loss => "Loss/policy",
    value_loss => "Loss/value",
    collision_loss => "Loss/collision",
    entropy => "policy/entropy",
    approx_kl => "policy/approx_kl",
    clip_fraction => "policy/clip_fraction",
    collision_acc => "policy/collision_acc",
    grad_norm => "policy/grad_norm",
    explained_variance => "policy/explained_variance",
    epochs => "policy/epochs",
    num_valid_actions => "policy/num_valid_actions",
    stage => "curriculum/stage",
    entropy_coef => "curriculum/entropy_coef",
    seconds => "Block/seconds",
    steps_per_s => "Block/steps_per_s",
    actors => "Dist/actors",
    policy_lag_min => "Dist/policy_lag_min",
    policy_lag_mean => "Dist/policy_lag_mean",
    policy_lag_max => "Dist/policy_lag_max",
    dropped_chunks => "Dist/dropped_chunks",
    /// Negative log-probability of the teacher's actions (`[teacher]`).
    imitation_loss => "Loss/imitation",
    teacher_agreement => "policy/teacher_agreement",
    /// Mean entropy of the teacher's target distributions: the imitation loss's floor.
    teacher_entropy => "policy/teacher_entropy",
    collect_seconds => "Block/collect_seconds",
    update_seconds => "Block/update_seconds",
    eval_node_recall => "Eval/node_recall",
    eval_return => "Eval/return",
    eval_episode_length => "Eval/episode_length",
    eval_move_success => "Eval/move_success",
    eval_path_length => "Eval/path_length",
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_row_follows_the_tags() {
        let m = BlockMetrics { score: 0.5, eval_path_length: 3.0, ..BlockMetrics::default() };
        let r = m.row();
        assert_eq!(r.len(), METRICS.len());
        assert_eq!(r[METRICS.iter().position(|t| *t == "Rollout/score").unwrap()], 0.5);
        assert_eq!(r[METRICS.iter().position(|t| *t == "Eval/path_length").unwrap()], 3.0);
        assert_eq!(r.iter().filter(|v| v.is_nan()).count(), METRICS.len() - 2);
    }
}
