//! Explores the I&I gains on one scenario: `ii_tune SCENARIO GAMMA K1`.
use control::axis_scenarios::{simulate, spec};
use control::ii::IiController;
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let s = spec(&a[1]).unwrap();
    let mut cfg = s.ii_config();
    if a.len() > 3 {
        cfg.gamma = a[2].parse().unwrap();
        cfg.k1 = a[3].parse().unwrap();
    }
    let mut ii = IiController::new(cfg);
    let r = simulate(&s, &mut ii, 0, Some(cfg.theta_max));
    println!("{:?} theta_end {:?}", r.metrics, ii.theta_est());
}
