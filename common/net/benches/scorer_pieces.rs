//! The motion scorer's MLP (common/net/src/model.rs, `MotionScorer`: per state and motion, 6
//! inputs -> `SCORER_HIDDEN` -> 1) forward and backward over one PPO minibatch of 640 states
//! x 504 motions, through the model's own `model::in_pieces`: the states in pieces of
//! `rows`, each piece linear, ReLU, linear, the scores concatenated, then one backward. Its
//! hidden layer is `[rows, 504, 32]`: 41 MB for the whole minibatch, 1 MB for 16 states
//! (the model's `SCORER_ROWS`). Prints `name: value unit` lines, the median of 15 timed
//! passes after one warm-up:
//! - `scorer_fwd_bwd_ms_rows{R}_{T}threads`: milliseconds per minibatch with pieces of R
//!   states (`whole`: one piece) and T libtorch threads;
//! - `scorer_speedup_rows16_over_rows256_{T}threads`: the ratio of the two, same run.
//!
//! Run: `cargo bench -p essg-net --bench scorer_pieces`.

use essg_net::model::{in_pieces, SCORER_HIDDEN, SCORER_ROWS};
use tch::{nn, nn::Module, Device, Kind, Tensor};

fn median_ms(mut f: impl FnMut()) -> f64 {
    f();
    let mut v: Vec<f64> = (0..15)
        .map(|_| {
            let t = std::time::Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1000.0
        })
        .collect();
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    let vs = nn::VarStore::new(Device::Cpu);
    let (l1, l2) = (
        nn::linear(vs.root() / "l1", 6, SCORER_HIDDEN, Default::default()),
        nn::linear(vs.root() / "l2", SCORER_HIDDEN, 1, Default::default()),
    );
    let f = Tensor::rand([640, 504, 6], (Kind::Float, Device::Cpu));
    for threads in [1, 2] {
        tch::set_num_threads(threads);
        let mut at = std::collections::BTreeMap::new();
        for rows in [640i64, 256, 64, 16, 8] {
            let ms = median_ms(|| in_pieces(&f, rows, |c| l2.forward(&l1.forward(c).relu()).squeeze_dim(-1)).sum(Kind::Float).backward());
            let name = if rows == 640 { "whole".to_string() } else { format!("rows{rows}") };
            println!("scorer_fwd_bwd_ms_{name}_{threads}threads: {ms:.1} ms");
            at.insert(rows, ms);
        }
        println!("scorer_speedup_rows{SCORER_ROWS}_over_rows256_{threads}threads: {:.2} ratio", at[&256] / at[&SCORER_ROWS]);
    }
}
