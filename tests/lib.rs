//! Helpers shared by the system tests.
//!
//! Tests whose target name starts with `on_vcan_` need a real SocketCAN `vcan0`; the test command
//! (`scripts/test`) runs them on the host's vcan0 where it exists and inside User-Mode Linux
//! otherwise (see `scripts/can-runner`).

use std::path::Path;

/// Fails the calling test with instructions when the CAN interface `iface` does not exist.
///
/// A vcan test must never pass without having run on a real interface, so this panics (fails
/// the test) rather than skipping.
pub fn require_can_interface(iface: &str) {
    let sys = Path::new("/sys/class/net").join(iface);
    assert!(
        sys.exists(),
        "CAN interface {iface} does not exist on this machine.\n\
         Run the tests through the project's test command, `scripts/test`, which uses the host's \
         vcan interfaces when the kernel has CAN support and boots User-Mode Linux otherwise.\n\
         On a Linux PC with CAN support you can also create it by hand:\n  \
         sudo modprobe vcan && sudo ip link add dev {iface} type vcan && sudo ip link set up {iface}"
    );
}
