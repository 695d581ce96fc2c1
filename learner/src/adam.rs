//! Adam with global-norm gradient clipping, written out so that its state (moments and step
//! count) goes into checkpoints by parameter name and a resumed run continues exactly.

use crate::error::TrainError;
use std::collections::BTreeMap;
use tch::{nn::VarStore, Kind, Tensor};

pub struct Adam {
    pub lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    pub step: i64,
    m: BTreeMap<String, Tensor>,
    v: BTreeMap<String, Tensor>,
}

impl Adam {
    pub fn new(vs: &VarStore, lr: f64) -> Adam {
        let mut m = BTreeMap::new();
        let mut v = BTreeMap::new();
        for (name, t) in vs.variables() {
            if t.requires_grad() {
                m.insert(name.clone(), Tensor::zeros_like(&t));
                v.insert(name, Tensor::zeros_like(&t));
            }
        }
        Adam { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, step: 0, m, v }
    }

    pub fn zero_grad(vs: &VarStore) {
        for t in vs.trainable_variables() {
            let mut g = t.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
    }

    /// Clips the gradients to a global norm of `max_norm` (returns the norm before clipping)
    /// and applies one Adam step.
    pub fn step(&mut self, vs: &VarStore, max_norm: f64) -> f64 {
        tch::no_grad(|| {
            let vars = vs.variables();
            // Parameters in name order, so that the norm's summation order, and with it every
            // bit of the update, is the same in every process (a resumed run included).
            let grads: Vec<(String, Tensor)> =
                self.m.keys().filter_map(|n| vars.get(n).filter(|t| t.grad().defined()).map(|t| (n.clone(), t.grad()))).collect();
            let total: f64 = grads.iter().map(|(_, g)| g.pow_tensor_scalar(2).sum(Kind::Double).double_value(&[])).sum::<f64>().sqrt();
            let scale = if total > max_norm && total > 0.0 { max_norm / (total + 1e-6) } else { 1.0 };
            self.step += 1;
            let bc1 = 1.0 - self.beta1.powi(self.step as i32);
            let bc2 = 1.0 - self.beta2.powi(self.step as i32);
            for (name, g) in grads {
                let g = &g * scale;
                let m = self.m.get_mut(&name).expect("moment exists");
                *m = &*m * self.beta1 + &g * (1.0 - self.beta1);
                let v = self.v.get_mut(&name).expect("moment exists");
                *v = &*v * self.beta2 + g.pow_tensor_scalar(2) * (1.0 - self.beta2);
                let update = (&*m / bc1) / ((&*v / bc2).sqrt() + self.eps) * self.lr;
                let mut p = vars[&name].shallow_clone();
                let _ = p.f_sub_(&update).expect("parameter update");
            }
            total
        })
    }

    /// Moments as named tensors (`m.NAME`, `v.NAME`) and the step count, for a checkpoint.
    pub fn state(&self) -> (Vec<(String, Tensor)>, i64) {
        let mut out = Vec::new();
        for (k, t) in &self.m {
            out.push((format!("m.{k}"), t.shallow_clone()));
        }
        for (k, t) in &self.v {
            out.push((format!("v.{k}"), t.shallow_clone()));
        }
        (out, self.step)
    }

    /// Restores moments saved by [`Adam::state`]; every moment must be present.
    pub fn restore(&mut self, named: &[(String, Tensor)], step: i64) -> Result<(), TrainError> {
        let find = |k: &str| named.iter().find(|(n, _)| n == k).map(|(_, t)| t.shallow_clone());
        for (k, t) in self.m.iter_mut() {
            *t = find(&format!("m.{k}")).ok_or_else(|| format!("optimiser moment m.{k} missing"))?;
        }
        for (k, t) in self.v.iter_mut() {
            *t = find(&format!("v.{k}")).ok_or_else(|| format!("optimiser moment v.{k} missing"))?;
        }
        self.step = step;
        Ok(())
    }
}
