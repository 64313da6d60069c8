//! Gaussian RBF network that learns the arm's model error (note section 5).
//!
//! `fhat = W^T h(x)`, `h_j(x) = exp(-|x - c_j|^2 / (2 b^2))`, with input `x = (e, e')` in R^4,
//! 5 hidden nodes whose centres are spread evenly over `[-2, 2]` in every input component, width
//! `b = 3`, and a 5x2 weight matrix `W` (one output per joint).

use nalgebra::{SMatrix, Vector2, Vector4};

/// Number of hidden nodes.
pub const HIDDEN: usize = 5;

/// Hidden-layer activations.
pub type Hidden = SMatrix<f64, HIDDEN, 1>;
/// Output weights, `HIDDEN x 2`.
pub type Weights = SMatrix<f64, HIDDEN, 2>;

/// The network: fixed centres and width, adapted output weights.
#[derive(Debug, Clone, PartialEq)]
pub struct RbfNetwork {
    /// Centre `c_j` is column `j`.
    pub centres: SMatrix<f64, 4, HIDDEN>,
    /// Gaussian width `b`.
    pub width: f64,
    pub weights: Weights,
}

impl RbfNetwork {
    /// Centres evenly spread over `[lo, hi]` (the same value in each of the 4 inputs), width
    /// `width`, zero initial weights.
    pub fn new(lo: f64, hi: f64, width: f64) -> Self {
        let centres = SMatrix::<f64, 4, HIDDEN>::from_fn(|_, j| {
            lo + (hi - lo) * j as f64 / (HIDDEN - 1) as f64
        });
        Self {
            centres,
            width,
            weights: Weights::zeros(),
        }
    }

    /// The note's network: 5 centres over `[-2, 2]`, width 3.
    pub fn paper() -> Self {
        Self::new(-2.0, 2.0, 3.0)
    }

    /// Hidden activations `h(x)`.
    pub fn hidden(&self, x: &Vector4<f64>) -> Hidden {
        let denom = 2.0 * self.width * self.width;
        Hidden::from_fn(|j, _| (-(x - self.centres.column(j)).norm_squared() / denom).exp())
    }

    /// Network output `W^T h`.
    pub fn output(&self, h: &Hidden) -> Vector2<f64> {
        self.weights.transpose() * h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centres_span_the_interval_and_activation_peaks_at_a_centre() {
        let net = RbfNetwork::paper();
        assert_eq!(net.centres.column(0), Vector4::repeat(-2.0));
        assert_eq!(net.centres.column(2), Vector4::repeat(0.0));
        assert_eq!(net.centres.column(4), Vector4::repeat(2.0));
        let h = net.hidden(&Vector4::repeat(1.0));
        assert!((h[3] - 1.0).abs() < 1e-15);
        // |x - c_j|^2 = 4 (1 - c_j)^2; neighbour at distance 1 in each component.
        assert!((h[2] - (-4.0_f64 / 18.0).exp()).abs() < 1e-15);
        assert!(h.iter().all(|v| *v > 0.0 && *v <= 1.0));
    }
}
