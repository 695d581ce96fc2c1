//! The stagnation signal (paper, appendix on the stagnation heuristic): from the change of
//! the GSSG embedding, `Delta_t = ||g_t - g_{t-1}|| / sqrt(d_sg)` (1 at the start), its EMA
//! `alpha EMA + (1 - alpha) Delta`, and `tanh(n_t / k)` where `n_t` counts steps since the
//! last change above `tau_disc`. The network computes the embedding and feeds `Delta_t`;
//! this tracker produces the three inputs of the stagnation MLP.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StagnationParams {
    pub ema_alpha: f32,
    pub tau_disc: f32,
    pub k: f32,
}

impl Default for StagnationParams {
    fn default() -> Self {
        StagnationParams { ema_alpha: 0.7, tau_disc: 0.1, k: 10.0 }
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Stagnation {
    ema: f32,
    n: f32,
    started: bool,
}

impl Stagnation {
    pub fn reset(&mut self) {
        *self = Stagnation::default();
    }

    /// Feeds the change of the GSSG embedding (`None` at the sequence start, where
    /// `Delta := 1`) and returns `[Delta, EMA(Delta), tanh(n / k)]`.
    pub fn update(&mut self, p: &StagnationParams, delta: Option<f32>) -> [f32; 3] {
        let d = delta.unwrap_or(1.0);
        if !self.started || delta.is_none() {
            self.started = true;
            self.ema = d;
            self.n = 1.0;
        } else {
            self.ema = p.ema_alpha * self.ema + (1.0 - p.ema_alpha) * d;
            let changed = d > p.tau_disc;
            self.n = if changed { 1.0 } else { self.n + 1.0 };
        }
        [d, self.ema, (self.n / p.k).tanh()]
    }

    /// One step of the signal from GSSG embeddings: `prev` is the previous step's embedding
    /// (`None` at the sequence start), `cur` this step's.
    pub fn observe(&mut self, p: &StagnationParams, prev: Option<&[f32]>, cur: &[f32]) -> [f32; 3] {
        self.update(p, prev.map(|q| embedding_change(q, cur)))
    }
}

/// `Delta_t` of two embeddings.
pub fn embedding_change(prev: &[f32], cur: &[f32]) -> f32 {
    let s: f32 = prev.iter().zip(cur).map(|(a, b)| (a - b) * (a - b)).sum();
    s.sqrt() / (cur.len().max(1) as f32).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counter_resets_on_change_and_saturates() {
        let p = StagnationParams::default();
        let mut s = Stagnation::default();
        assert_eq!(s.update(&p, None), [1.0, 1.0, (0.1f32).tanh()]);
        let x = s.update(&p, Some(0.0));
        assert!((x[1] - 0.7).abs() < 1e-6 && (x[2] - (0.2f32).tanh()).abs() < 1e-6);
        for _ in 0..50 {
            s.update(&p, Some(0.0));
        }
        assert!(s.update(&p, Some(0.0))[2] > 0.99);
        assert!((s.update(&p, Some(0.5))[2] - (0.1f32).tanh()).abs() < 1e-6);
        assert!((embedding_change(&[0.0; 4], &[1.0; 4]) - 1.0).abs() < 1e-6);
    }
}
