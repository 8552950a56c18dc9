//! Parameter utilities of the learner: Adam on a scalar (the temperature), Polyak averaging of
//! target networks, seeded initialisation, and flattening for checks.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;

/// Adam on one scalar (log alpha), the same update rule as burn's for tensors.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ScalarAdam {
    pub m: f64,
    pub v: f64,
    pub t: u64,
}

impl ScalarAdam {
    const BETA1: f64 = 0.9;
    const BETA2: f64 = 0.999;
    const EPS: f64 = 1e-8;

    /// The step for gradient `g` at learning rate `lr` (to subtract).
    pub fn step(&mut self, g: f64, lr: f64) -> f64 {
        self.t += 1;
        self.m = Self::BETA1 * self.m + (1.0 - Self::BETA1) * g;
        self.v = Self::BETA2 * self.v + (1.0 - Self::BETA2) * g * g;
        let m_hat = self.m / (1.0 - Self::BETA1.powi(self.t as i32));
        let v_hat = self.v / (1.0 - Self::BETA2.powi(self.t as i32));
        lr * m_hat / (v_hat.sqrt() + Self::EPS)
    }
}

/// Collects a module's float parameters, flattened, in visiting order.
#[derive(Default)]
struct Collect(Vec<Tensor<1>>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
        let t = p.val().without_autodiff();
        let n = t.shape().num_elements();
        self.0.push(t.reshape([n]));
    }
}

struct Polyak {
    online: Vec<Tensor<1>>,
    next: usize,
    tau: f32,
}

impl ModuleMapper for Polyak {
    fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let online = self.online[self.next].clone();
        self.next += 1;
        let tau = self.tau;
        p.map(|t| {
            let online: Tensor<D> = online.reshape(t.dims());
            t.mul_scalar(1.0 - tau) + online.mul_scalar(tau)
        })
    }
}

/// Step 5: `target <- tau online + (1 - tau) target`, parameter by parameter.
pub fn soft_update<M: Module>(online: &M, target: M, tau: f32) -> M {
    let mut c = Collect::default();
    online.visit(&mut c);
    let mut polyak = Polyak {
        online: c.0,
        next: 0,
        tau,
    };
    target.map(&mut polyak)
}

/// Draws every parameter afresh from a seeded generator of its own, with burn's default
/// `Linear` initialisation (uniform in +-1/sqrt(fan_in), weights `[fan_in, fan_out]`, each bias
/// after its weight). burn's own initialisers draw from one process-wide generator, so two
/// learners built at once in two threads (tests, several runs in one process) would take each
/// other's numbers; this keeps a seed's networks the same whatever else runs.
struct SeededInit {
    rng: crate::rng::SimRng,
    fan_in: usize,
}

impl ModuleMapper for SeededInit {
    fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
        use rand::RngExt;
        p.map(|t| {
            let dims = t.dims();
            if D == 2 {
                self.fan_in = dims[0];
            }
            let bound = 1.0 / (self.fan_in.max(1) as f32).sqrt();
            let n: usize = dims.iter().product();
            let values: Vec<f32> = (0..n)
                .map(|_| self.rng.random_range(-bound..=bound))
                .collect();
            let require_grad = t.is_require_grad();
            Tensor::from_data(TensorData::new(values, dims), &t.device())
                .set_require_grad(require_grad)
        })
    }
}

/// `module` with every parameter drawn from stream `name` of `seed` (see [`SeededInit`]).
pub fn seeded_parameters<M: Module>(module: M, seed: u64, name: &str) -> M {
    module.map(&mut SeededInit {
        rng: crate::rng::stream(seed, name),
        fan_in: 1,
    })
}

/// Every float parameter of `module`, flattened in visiting order (for tests and checks).
pub fn flat_parameters<M: Module>(module: &M) -> Vec<f32> {
    let mut c = Collect::default();
    module.visit(&mut c);
    c.0.into_iter()
        .flat_map(|t| t.into_data().try_to_vec::<f32>().unwrap_or_default())
        .collect()
}
