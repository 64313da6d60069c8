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
//!   `Kd0 = 0` and the same anti-windup (`T_t` 8 s); fuzzy output universes `dKp` +-30 % of
//!   `Kp0` (the note's `0.3 * scale` with `scale = Kp0`), `dKi` +-30 % of `Ki0`, `dKd`
//!   +-3.33 % s/K (`0.5 Kp0 theta`, so the tables' derivative action leads by at most half a
//!   dead time); `e` normalised by 20 K and
//!   `ec` by 2 K/s (beyond them the outer sets saturate). Learning: rate 0.15 /s on each
//!   multiplier, horizon `T_h = 2 theta = 4 s`, the nominal plant as sensitivity model,
//!   multipliers bounded to `[0.2, 1.25]`: the learning may soften the SIMC tune to a fifth
//!   (the mismatched jaw needs about that on `Kp`) but sharpen it by at most 25 % (SIMC tight is
//!   already at the aggressive end; with a bound of 2, a shift of setpoint changes drove
//!   `Kp` and `Ki` to nearly twice their tuned values and the mismatched jaw overshot 30 %).
//! - Why that horizon: on the nominal jaw an approach on course to settle predicts little error
//!   4 s ahead, so one commissioning step leaves the multipliers within a few % of 1; with
//!   `T_h` 1 s the plain error of the approach pushes `rho_p` to its bound (test
//!   `one_nominal_step_leaves_the_tuning_alone`). The price is a narrower range of stable
//!   learning rates on the mismatched jaw (scan of the rate on `heater-mismatch`, settling s):
//!   `T_h` 4 s: 0.05 -> 102, 0.1 -> 96, 0.15 -> 88, 0.2 -> 75, 0.3 -> 71, 0.4 -> never (39 %
//!   overshoot); the first failing rate is 0.4 for `T_h` 5 s, 0.5 for 3 s, 0.8 for 1-2 s.
//!   Rate 0.15 keeps a factor of about 2.7 below the first failure. Across all these rates
//!   the nominal step stays at or below 0.3 % overshoot and 26.5-29.5 s.
//! - Long-run behaviour (tests `a_shift_of_setpoint_changes_keeps_the_loop_well_behaved`,
//!   `shifted_tuning_numbers`): over 2400 s of 160 <-> 130 C steps on the nominal jaw the
//!   multipliers move to about (1.25, 0.87, 1.25): every step still settles, the mismatched
//!   jaw is still handled, but the single-run margins shrink (heater-step settles in 52.4 s
//!   against the 53.8 s limit, heater-load iae 1.07 x the fixed PI). The learning has no
//!   forgetting; a leak back to the commissioned tune would trade that drift for relapses on
//!   a truly mismatched jaw, which is why it is left out.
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
