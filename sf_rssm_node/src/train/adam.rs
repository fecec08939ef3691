//! Adam with global-norm clipping, written out so that its moments can be saved and a resumed run continues
//! exactly (tch's optimisers keep their state inside libtorch, out of reach).
use std::path::Path;

use anyhow::{Result, anyhow, bail};
use tch::{Kind, Tensor, nn::VarStore};

pub struct Adam {
    pub lr: f64,
    pub eps: f64,
    pub clip: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub step: i64,
    /// Trainable variables in name order, with their first and second moments.
    vars: Vec<(String, Tensor, Tensor, Tensor)>,
}

impl Adam {
    /// Adam over every trainable variable of `vs`.
    pub fn new(vs: &VarStore, lr: f64, eps: f64, clip: f64) -> Self {
        Self::over(vs, |_| true, lr, eps, clip)
    }

    /// Adam over the trainable variables whose names `select` accepts (one optimiser per network).
    pub fn over(vs: &VarStore, select: impl Fn(&str) -> bool, lr: f64, eps: f64, clip: f64) -> Self {
        let mut named: Vec<(String, Tensor)> =
            vs.variables().into_iter().filter(|(n, t)| t.requires_grad() && select(n)).collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let vars = named.into_iter().map(|(n, t)| {
            let (m, v) = (t.zeros_like(), t.zeros_like());
            (n, t, m, v)
        });
        Adam { lr, eps, clip, beta1: 0.9, beta2: 0.999, step: 0, vars: vars.collect() }
    }

    /// Backpropagates `loss`, clips the global gradient norm to `clip`, and updates. Returns the norm before
    /// clipping.
    pub fn step(&mut self, loss: &Tensor) -> f64 {
        for (_, t, _, _) in &self.vars {
            let mut g = t.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
        loss.backward();
        self.step += 1;
        let (b1, b2) = (self.beta1, self.beta2);
        let (c1, c2) = (1.0 - b1.powi(self.step as i32), 1.0 - b2.powi(self.step as i32));
        tch::no_grad(|| {
            let grads: Vec<Tensor> = self
                .vars
                .iter()
                .map(|(_, t, _, _)| {
                    let g = t.grad();
                    if g.defined() { g } else { t.zeros_like() }
                })
                .collect();
            let norm =
                grads.iter().map(|g| g.square().sum(Kind::Float)).fold(Tensor::from(0.0f32), |a, b| a + b).sqrt();
            let norm_value = norm.double_value(&[]);
            let scale = if norm_value > self.clip { self.clip / (norm_value + 1e-6) } else { 1.0 };
            for ((_, t, m, v), g) in self.vars.iter_mut().zip(grads) {
                let g = g * scale;
                let _ = m.g_mul_scalar_(b1).g_add_(&(&g * (1.0 - b1)));
                let _ = v.g_mul_scalar_(b2).g_add_(&(g.square() * (1.0 - b2)));
                let update = (&*m / c1) / ((&*v / c2).sqrt() + self.eps) * self.lr;
                let _ = t.g_sub_(&update);
            }
            norm_value
        })
    }

    /// Saves the moments and the step count as safetensors.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut named: Vec<(String, Tensor)> = Vec::new();
        for (n, _, m, v) in &self.vars {
            named.push((format!("m/{n}"), m.shallow_clone()));
            named.push((format!("v/{n}"), v.shallow_clone()));
        }
        named.push(("step".into(), Tensor::from(self.step)));
        Tensor::write_safetensors(&named, path).map_err(|e| anyhow!("{}: {e}", path.display()))
    }

    pub fn load(&mut self, path: &Path) -> Result<()> {
        let loaded =
            Tensor::read_safetensors(path).map_err(|e| anyhow!("{}: not an optimizer state: {e}", path.display()))?;
        let map: std::collections::HashMap<String, Tensor> = loaded.into_iter().collect();
        let step = map.get("step").ok_or_else(|| anyhow!("{}: no step count", path.display()))?;
        self.step = step.int64_value(&[]);
        for (n, t, m, v) in &mut self.vars {
            for (prefix, moment) in [("m", &mut *m), ("v", &mut *v)] {
                let saved = map
                    .get(&format!("{prefix}/{n}"))
                    .ok_or_else(|| anyhow!("{}: no {prefix} for {n}", path.display()))?;
                if saved.size() != t.size() {
                    bail!(
                        "{}: {prefix}/{n} has shape {:?}, the model has {:?}",
                        path.display(),
                        saved.size(),
                        t.size()
                    );
                }
                tch::no_grad(|| moment.copy_(saved));
            }
        }
        Ok(())
    }
}

impl crate::run::OptimizerState for Adam {
    fn save(&self, path: &Path) -> Result<()> {
        Adam::save(self, path)
    }
}
