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
//! - The disturbance acts per joint, `d_i = 2 + 3|e_i| + 6|e_i'|` [N m], as a load torque on
//!   the plant side of `M q'' + C q' + G + d = tau`, evaluated at every RK4 stage. Its constant
//!   2 N m on joint 2 partly offsets the controller's 20 % gravity deficit there, so `ct` shows
//!   slightly smaller errors on `arm-disturbed` than on `arm-nominal`; that is the physics of
//!   this sign, not a bug.
//! - Controller at 1 ms with a zero-order hold; plant RK4 at 0.1 ms.
//! - RBF activation `exp(-|x - c|^2 / (2 b^2))` with `b = 3`. With `|x|` small next to the
//!   width, `h` is nearly constant and the network acts mostly as an adaptive bias per joint,
//!   which is what the model error (dominated by the gravity deficit) needs.
//! - `gamma_w = 20`, weights bounded by sigma-modification `W' = gamma_w (h x^T P B - sigma W)`
//!   with `sigma = 0.002` 1/s. Scan on `arm-disturbed` (tail ratio j1, j2 against `ct`):
//!   sigma 0 -> 0.10, 0.08; 0.002 -> 0.10, 0.07; 0.01 -> 0.11, 0.07; 0.05 -> 0.14, 0.06;
//!   0.2 -> 0.25, 0.19 (the leak's bias shows). gamma 5 or 50 changes the ratios by less than
//!   0.02. Over 60 s `|W|_F` peaks at about 4 and ends near 2.9.
//! - Weight law integrated by forward Euler at the control period.
//! - The bugs the note lists in public copies are absent by construction: the plant has its
//!   own true M, C, G (no stale acceleration term), the compensation's sign is derived and
//!   tested (`e'' + kv e' + kp e = f - fhat`), and the weights persist across steps.

pub mod computed_torque;
pub mod lyapunov;
pub mod plant;
pub mod rbf;
pub mod scenarios;

pub use scenarios::scenarios;
