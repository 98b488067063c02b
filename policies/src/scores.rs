//! Classification and segmentation scores as the abdominal paper reports them: accuracy, precision,
//! recall and F1 per class and macro-averaged; for segmentation the pixel accuracy (aAcc), the mean
//! intersection over union (mIoU) and the mean class accuracy (mAcc); each with a bootstrap interval
//! over groups (subjects: frames of one subject are not independent, so the subjects are resampled).
//!
//! Conventions: a class's precision is 0 when it was never predicted, its recall and IoU are taken
//! over the classes the truth has (support > 0), and the macro means average over those classes only.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// A confusion matrix over `classes` classes: `counts[truth * classes + predicted]`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Confusion {
    pub classes: usize,
    pub counts: Vec<u64>,
}

impl Confusion {
    pub fn new(classes: usize) -> Self {
        Self {
            classes,
            counts: vec![0; classes * classes],
        }
    }

    pub fn add(&mut self, truth: usize, predicted: usize) {
        self.counts[truth * self.classes + predicted] += 1;
    }

    /// Adds another matrix's counts (of the same classes).
    pub fn merge(&mut self, other: &Confusion) {
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a += b;
        }
    }

    fn at(&self, truth: usize, predicted: usize) -> u64 {
        self.counts[truth * self.classes + predicted]
    }

    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }

    /// Samples whose truth is `class`.
    pub fn support(&self, class: usize) -> u64 {
        (0..self.classes).map(|p| self.at(class, p)).sum()
    }

    /// Samples predicted as `class`.
    pub fn predicted(&self, class: usize) -> u64 {
        (0..self.classes).map(|t| self.at(t, class)).sum()
    }

    pub fn accuracy(&self) -> f64 {
        let correct: u64 = (0..self.classes).map(|c| self.at(c, c)).sum();
        ratio(correct, self.total())
    }

    pub fn precision(&self, class: usize) -> f64 {
        ratio(self.at(class, class), self.predicted(class))
    }

    pub fn recall(&self, class: usize) -> f64 {
        ratio(self.at(class, class), self.support(class))
    }

    pub fn f1(&self, class: usize) -> f64 {
        let (p, r) = (self.precision(class), self.recall(class));
        if p + r > 0.0 {
            2.0 * p * r / (p + r)
        } else {
            0.0
        }
    }

    pub fn iou(&self, class: usize) -> f64 {
        let tp = self.at(class, class);
        ratio(tp, self.support(class) + self.predicted(class) - tp)
    }

    /// The classes the truth has.
    pub fn present(&self) -> Vec<usize> {
        (0..self.classes).filter(|&c| self.support(c) > 0).collect()
    }

    fn macro_mean(&self, score: impl Fn(usize) -> f64) -> f64 {
        let present = self.present();
        if present.is_empty() {
            return 0.0;
        }
        present.iter().map(|&c| score(c)).sum::<f64>() / present.len() as f64
    }

    pub fn macro_precision(&self) -> f64 {
        self.macro_mean(|c| self.precision(c))
    }

    pub fn macro_recall(&self) -> f64 {
        self.macro_mean(|c| self.recall(c))
    }

    pub fn macro_f1(&self) -> f64 {
        self.macro_mean(|c| self.f1(c))
    }

    /// Mean IoU over the classes the truth has.
    pub fn miou(&self) -> f64 {
        self.macro_mean(|c| self.iou(c))
    }

    /// Mean class accuracy (the macro recall), segmentation's mAcc.
    pub fn macc(&self) -> f64 {
        self.macro_recall()
    }
}

fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 { 0.0 } else { a as f64 / b as f64 }
}

/// A figure with its 95 % bootstrap interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    pub value: f64,
    pub low: f64,
    pub high: f64,
}

/// `score` of the groups' summed matrix, with the 2.5 and 97.5 percentiles of `score` over
/// `resamples` resamplings of the groups with replacement (seeded: the same interval each run).
pub fn bootstrap(
    groups: &[Confusion],
    resamples: usize,
    seed: u64,
    score: impl Fn(&Confusion) -> f64,
) -> Interval {
    let Some(first) = groups.first() else {
        return Interval {
            value: 0.0,
            low: 0.0,
            high: 0.0,
        };
    };
    let sum = |pick: &mut dyn FnMut() -> usize| {
        let mut total = Confusion::new(first.classes);
        for _ in 0..groups.len() {
            total.merge(&groups[pick()]);
        }
        total
    };
    let mut i = 0;
    let value = score(&sum(&mut || {
        i += 1;
        i - 1
    }));
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut draws: Vec<f64> = (0..resamples)
        .map(|_| score(&sum(&mut || rng.random_range(0..groups.len()))))
        .collect();
    draws.sort_by(f64::total_cmp);
    let at = |q: f64| {
        draws
            .get(((draws.len() as f64 - 1.0) * q).round() as usize)
            .copied()
            .unwrap_or(value)
    };
    Interval {
        value,
        low: at(0.025),
        high: at(0.975),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A worked example: truth [0, 0, 0, 1, 1, 2], predicted [0, 0, 1, 1, 2, 2].
    fn example() -> Confusion {
        let mut c = Confusion::new(4);
        for (t, p) in [(0, 0), (0, 0), (0, 1), (1, 1), (1, 2), (2, 2)] {
            c.add(t, p);
        }
        c
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn scores_match_a_worked_example() {
        let c = example();
        assert_eq!(c.total(), 6);
        assert!(close(c.accuracy(), 4.0 / 6.0));
        // Class 0: tp 2, predicted 2, support 3. Class 1: tp 1, predicted 2, support 2.
        // Class 2: tp 1, predicted 2, support 1. Class 3: absent and never predicted.
        assert!(close(c.precision(0), 1.0) && close(c.recall(0), 2.0 / 3.0));
        assert!(close(c.f1(0), 0.8));
        assert!(close(c.precision(1), 0.5) && close(c.recall(1), 0.5) && close(c.f1(1), 0.5));
        assert!(close(c.precision(2), 0.5) && close(c.recall(2), 1.0));
        assert!(close(c.iou(0), 2.0 / 3.0) && close(c.iou(1), 1.0 / 3.0) && close(c.iou(2), 0.5));
        assert_eq!(c.present(), vec![0, 1, 2]);
        assert!(close(c.macro_recall(), (2.0 / 3.0 + 0.5 + 1.0) / 3.0));
        assert!(close(c.macro_precision(), (1.0 + 0.5 + 0.5) / 3.0));
        assert!(close(c.miou(), (2.0 / 3.0 + 1.0 / 3.0 + 0.5) / 3.0));
        assert!(close(c.macc(), c.macro_recall()));
    }

    #[test]
    fn the_bootstrap_brackets_the_value_and_narrows_with_more_groups() {
        let groups: Vec<Confusion> = (0..40)
            .map(|g| {
                let mut c = Confusion::new(2);
                for i in 0..10 {
                    // Groups differ: group g gets (g % 5) of its 10 wrong.
                    c.add(i % 2, if i < g % 5 { 1 - i % 2 } else { i % 2 });
                }
                c
            })
            .collect();
        let all = bootstrap(&groups, 500, 1, Confusion::accuracy);
        assert!(close(all.value, 0.8), "{all:?}");
        assert!(all.low < all.value && all.value < all.high, "{all:?}");
        assert_eq!(all, bootstrap(&groups, 500, 1, Confusion::accuracy));
        let few = bootstrap(&groups[..8], 500, 1, Confusion::accuracy);
        assert!(few.high - few.low > all.high - all.low, "{few:?} {all:?}");
        // One group repeated: no spread.
        let same = bootstrap(&vec![groups[3].clone(); 10], 200, 1, Confusion::accuracy);
        assert!(
            close(same.low, same.value) && close(same.high, same.value),
            "{same:?}"
        );
    }
}
