//! Process loops: the sealing-jaw heater and its controllers (note section 6; paper section 3,
//! Figure 4).
//!
//! - [`heater`]: first order plus dead time with power limits.
//! - [`simc_pid`]: the fixed baseline `pid_fixed`, SIMC-tuned PI with back-calculation
//!   anti-windup.
//! - [`fuzzy`]: membership functions, the three published rule tables, defuzzification.
//! - [`fuzzy_nn_pid`]: the fuzzy-neural self-tuning PID `fuzzy_nn_pid`.
//! - [`scenarios`]: `heater-step`, `heater-load`, `heater-mismatch`.
//!
//! Choices where the note is silent (all for the nominal jaw, 3 K/%, 40 s, 2 s dead time):
//! - Controller period 100 ms (1/20 of the dead time); the plant is stepped exactly at 10 ms.
//!   Every scenario runs 200 s.
//! - `pid_fixed`: SIMC "tight" (`tau_c = theta = 2 s`): `Kc = 3.33 %/K`, `tau_I = 16 s`,
//!   back-calculation tracking time 8 s.
//! - `fuzzy_nn_pid`: `K0` = the same SIMC PI (`Kp0 3.33 %/K`, `Ki0 0.208 %/(K s)`) with
//!   `Kd0 = 0`; fuzzy output universes `dKp` +-30 % of `Kp0` (the note's `0.3 * scale` with
//!   `scale = Kp0`), `dKi` +-30 % of `Ki0`, `dKd` +-3.33 % s/K (`0.5 Kp0 theta`, so the
//!   tables' derivative action leads by at most half a dead time); `e` normalised by 20 K and
//!   `ec` by 2 K/s (beyond them the outer sets saturate). Learning: rate 0.15 /s on each
//!   multiplier, horizon `T_h = 2 theta = 4 s`, multipliers bounded to `[0.2, 2]`, the nominal
//!   plant as sensitivity model. Rates 0.1-0.3 and horizons 3-5 s give the same picture
//!   (mismatch settles in 59-130 s with 18 % overshoot, iae 0.36-0.45 of the fixed PI); at
//!   rate 0.4 it degrades (180 s to settle with `T_h` 4 s, never with 5 s), so 0.15 leaves a
//!   factor of about 2.7 of margin.
//! - Why the learning is a gain-multiplier layer and not adapted rule consequents: the
//!   mismatch plant needs `Kp` cut to about a quarter, far outside the fuzzy universes; widening
//!   the universes instead (to +-80 %) let the published tables drive the mismatch run to 80 %
//!   overshoot.

pub mod fuzzy;
pub mod fuzzy_nn_pid;
pub mod heater;
pub mod scenarios;
pub mod simc_pid;

pub use scenarios::scenarios;
