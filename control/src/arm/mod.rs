//! Computed-torque control with an RBF network for a two-joint pick-and-place arm
//! (control-design note section 5; paper section 3, Figures 5-8).
//!
//! - [`plant`]: M, C, G of the textbook arm and an RK4 integrator with zero-order-hold torque.
//! - [`computed_torque`]: the baseline `ct` and the compound `ct_rbf` law.
//! - [`rbf`]: the Gaussian RBF network.
//! - [`lyapunov`]: the solver of `A^T P + P A = -Q` that gives the weight law its `P`.
//! - [`scenarios`]: `arm-nominal` and `arm-disturbed`.
//!
//! Choices where the note is silent:
//! - The disturbance acts per joint, `d_i = 2 + 3|e_i| + 6|e_i'|`, on the plant side of
//!   `M q'' + C q' + G + d = tau`, evaluated at every RK4 stage.
//! - RBF activation `exp(-|x - c|^2 / (2 b^2))` with `b = 3`.
//! - Weights bounded by sigma-modification, `sigma = 0.002` 1/s: small enough that the leak's
//!   bias on the tracking error is negligible, large enough to stop drift over long runs.
//! - Weight law integrated by forward Euler at the 1 ms control period.

pub mod computed_torque;
pub mod lyapunov;
pub mod plant;
pub mod rbf;
pub mod scenarios;

pub use scenarios::scenarios;
