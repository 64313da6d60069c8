//! Prints the 60 s robustness grid of the I&I loop.
fn main() {
    for c in control::axis_scenarios::robustness_grid(60.0) {
        println!("{c:?}");
    }
}
