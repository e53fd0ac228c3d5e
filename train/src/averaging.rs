//! Iterate averaging of the policy (Polyak and Juditsky 1992; "stochastic weight averaging",
//! Izmailov et al. 2018): from `averaging.from_updates` on, the run keeps the running mean of
//! the policy's weights, sampled every `averaging.every_updates`, and ends with that mean as
//! its policy.

use cdpr_policy::Dense;
use serde::{Deserialize, Serialize};

use crate::config::Averaging;
use crate::error::TrainError;

/// The running mean of a network's layers, one sample at a time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WeightAverage {
    /// The mean of every layer, in the network's layer order.
    pub layers: Vec<Dense>,
    /// Samples taken.
    pub count: u64,
}

impl WeightAverage {
    /// The mean of one sample.
    pub fn new(layers: Vec<Dense>) -> Self {
        Self { layers, count: 1 }
    }

    /// Takes one more sample into the mean (`m += (x - m) / n`, which stays accurate over many
    /// samples where a running sum of f32 would not). A sample of another shape is refused.
    pub fn add(&mut self, layers: &[Dense]) -> Result<(), TrainError> {
        if !self.has_shape_of(layers) {
            return Err(TrainError::SampleShape);
        }
        self.count += 1;
        let k = 1.0 / self.count as f32;
        for (m, x) in self.layers.iter_mut().zip(layers) {
            for (a, b) in m.w.iter_mut().zip(&x.w).chain(m.b.iter_mut().zip(&x.b)) {
                *a += (b - *a) * k;
            }
        }
        Ok(())
    }

    /// Whether `layers` have the average's shapes, layer by layer.
    pub fn has_shape_of(&self, layers: &[Dense]) -> bool {
        layers.len() == self.layers.len()
            && layers.iter().zip(&self.layers).all(|(a, b)| {
                (a.d_in, a.d_out, a.w.len(), a.b.len()) == (b.d_in, b.d_out, b.w.len(), b.b.len())
            })
    }
}

/// The averaging of one run: its settings and the mean so far.
#[derive(Debug, Clone, PartialEq)]
pub struct Averager {
    cfg: Averaging,
    average: Option<WeightAverage>,
}

impl Averager {
    /// No mean yet.
    pub fn new(cfg: Averaging) -> Self {
        Self { cfg, average: None }
    }

    /// Goes on with `average` (a checkpoint's), if averaging is on; a mean of another shape
    /// than `layers` (the policy's) is refused.
    pub fn resume(
        cfg: Averaging,
        average: Option<&WeightAverage>,
        layers: &[Dense],
    ) -> Result<Self, TrainError> {
        let mut a = Self::new(cfg);
        // A phase that turns averaging off drops an average begun before (it would otherwise
        // become the policy at the end).
        if let Some(avg) = average.filter(|_| a.cfg.from_updates > 0) {
            if !avg.has_shape_of(layers) {
                return Err(TrainError::AverageShape);
            }
            a.average = Some(avg.clone());
        }
        Ok(a)
    }

    /// The mean so far.
    pub fn average(&self) -> Option<&WeightAverage> {
        self.average.as_ref()
    }

    /// Forgets the mean (the policy it was of was replaced).
    pub fn clear(&mut self) {
        self.average = None;
    }

    /// Takes the policy's `layers` into the mean when a sample is due at `total_updates`: the
    /// `k`-th (from 0) at `from_updates + k * every_updates` updates, or the first step after.
    pub fn maybe_sample(&mut self, total_updates: u64, layers: impl FnOnce() -> Vec<Dense>) {
        let (from, every) = (self.cfg.from_updates, self.cfg.every_updates);
        let taken = self.average.as_ref().map_or(0, |a| a.count);
        if from == 0 || total_updates < from + taken * every {
            return;
        }
        let layers = layers();
        match self.average.as_mut() {
            // The actor's shape is fixed and a resumed average was checked against it.
            Some(a) => a.add(&layers).expect("the average has the actor's shape"),
            None => self.average = Some(WeightAverage::new(layers)),
        }
    }

    /// Ends the average: the mean, if one was begun.
    pub fn take(&mut self) -> Option<WeightAverage> {
        self.average.take()
    }
}
