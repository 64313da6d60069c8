//! Prints the 60 s robustness grid of the I&I loop: `robustness [SECONDS]`.
fn main() {
    let secs: f64 = std::env::args()
        .nth(1)
        .map_or(60.0, |s| s.parse().expect("seconds"));
    for c in control::axis_scenarios::robustness_grid(secs) {
        let m = c.ii;
        println!(
            "sigma0n x{:<4} Fc_n x{:<4} ii rms {:.3e} max {:.3e} tail {:.3e} du {:.0} box {:.2} | pid rms {:.3e} du {:.0}",
            c.sigma0_factor,
            c.fc_factor,
            m.rms,
            m.max,
            m.rms_tail,
            m.du,
            m.max_box_ratio,
            c.pid_rms,
            c.pid_du
        );
    }
}
