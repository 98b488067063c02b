//! Weight averaging: a copy of a module that follows it slowly (UltraDP's EMA, SAC's target critics'
//! Polyak averaging).

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;

/// The parameters of a module, flattened, in visiting order (on the plain device).
struct Collect(Vec<Tensor<1>>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val().inner();
        let n = t.shape().num_elements();
        self.0.push(t.reshape([n]));
    }
}

/// Blends each parameter with the collected one of the same place: `decay * self + (1 - decay) *
/// other`.
struct Blend {
    other: std::vec::IntoIter<Tensor<1>>,
    decay: f64,
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let Some(other) = self.other.next() else {
            return param;
        };
        let decay = self.decay;
        param.map(|t| {
            let dims = t.dims();
            t.mul_scalar(decay) + other.reshape(dims).mul_scalar(1.0 - decay)
        })
    }
}

/// `average` moved toward `model` (of the same structure): each parameter becomes `decay * average +
/// (1 - decay) * model`. An EMA with decay 0.999, a Polyak update with tau = 1 - decay.
pub fn blend<M: Module>(average: M, model: &M, decay: f64) -> M {
    let mut collect = Collect(Vec::new());
    model.visit(&mut collect);
    average.map(&mut Blend {
        other: collect.0.into_iter(),
        decay,
    })
}
