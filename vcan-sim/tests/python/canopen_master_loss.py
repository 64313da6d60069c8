"""python-canopen (PyPI `canopen`) as a master that a vcan-sim drive supervises: it configures
the drive's consumer heartbeat 1016h for its own heartbeat (node 127, 300 ms), the abort
connection option code 6007h = 3 (quick stop) and 1029h sub 1 = 1 (no NMT state change),
sends its heartbeat (0x77F every 100 ms), enables the drive with a torque, then stops its
heartbeat: the drive must send EMCY 8130h and leave Operation enabled (quick stop, then
Switch on disabled). Every wait is on a condition with a deadline. Prints one `ok:` line per
check and exits 1 at the first failure.

usage: canopen_master_loss.py IFACE EDS NODE_ID
"""
import sys
import threading
import time

import canopen

iface, eds_path, node_id = sys.argv[1], sys.argv[2], int(sys.argv[3])


def check(cond, what):
    if not cond:
        print(f"FAIL: {what}", flush=True)
        sys.exit(1)
    print(f"ok: {what}", flush=True)


def wait_until(cond, timeout_s, step=None):
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() >= deadline:
            return False
        if step:
            step()
        else:
            time.sleep(0.01)
    return True


net = canopen.Network()
net.connect(interface="socketcan", channel=iface)
heartbeat = None
try:
    node = canopen.BaseNode402(node_id, eds_path)
    net.add_node(node)
    emcys = []
    node.emcy.add_callback(emcys.append)

    threading.Timer(0.3, lambda: node.nmt.send_command(0x82)).start()
    node.nmt.wait_for_bootup(5)
    check(node.nmt.state == "PRE-OPERATIONAL", "boot-up message, pre-operational")

    # The master's own heartbeat first, so the drive's consumer sees it once configured.
    heartbeat = net.send_periodic(0x77F, [0x05], 0.1)
    node.sdo[0x1029][1].raw = 1
    node.sdo[0x6007].raw = 3
    node.sdo[0x1016][1].raw = (127 << 16) | 300
    check(node.sdo[0x6007].raw == 3, "6007h = 3 (quick stop)")
    check(node.sdo[0x1016][1].raw == (127 << 16) | 300, "1016h:1 = node 127, 300 ms")
    node.sdo[0x6060].raw = 10
    node.sdo[0x1006].raw = 10000  # a 10 ms cycle: python-canopen runs every PDO in Python

    node.setup_402_state_machine(read_pdos=True)
    r1 = node.rpdo[1]
    torque = next(v for v in r1 if v.index == 0x6071)
    torque.raw = 0
    node.TIMEOUT_CHECK_TPDO = 1.0
    node.nmt.state = "OPERATIONAL"
    net.sync.start(0.010)
    r1.start(0.010)
    check(node.tpdo[1].wait_for_reception(2) is not None, "TPDO1 on SYNC")
    node.tpdo[2].wait_for_reception(1)
    node.TIMEOUT_SWITCH_STATE_FINAL = 3
    node.TIMEOUT_SWITCH_STATE_SINGLE = 1
    node.state = "OPERATION ENABLED"
    check(node.state == "OPERATION ENABLED", "operation enabled")
    torque.raw = 300  # 0.6 N m: past breakaway, the axis turns
    p0 = node.tpdo[1].map[0].raw
    check(
        wait_until(lambda: node.tpdo[1].map[0].raw - p0 > 1000, 3,
                   lambda: node.tpdo[1].wait_for_reception(0.2)),
        "the axis turns under torque",
    )
    check(not any(e.code == 0x8130 for e in emcys), "no heartbeat EMCY while alive")

    # The master's heartbeat stops (SYNC and RPDO go on): the drive's consumer times out.
    heartbeat.stop()
    heartbeat = None
    check(wait_until(lambda: any(e.code == 0x8130 for e in emcys), 3), "EMCY 8130h received")

    def refresh():
        node.tpdo[2].wait_for_reception(0.2)

    check(wait_until(lambda: node.state != "OPERATION ENABLED", 3, refresh),
          f"statusword left operation enabled ({node.state})")
    check(wait_until(lambda: node.state == "SWITCH ON DISABLED", 5, refresh),
          "quick stop, then switch on disabled (605Ah = 2)")
    v = node.sdo[0x606C].raw
    check(abs(v) < 131072 // 20, f"at rest after the quick stop ({v} counts/s)")

    r1.stop()
    net.sync.stop()
    print("PASS", flush=True)
finally:
    if heartbeat is not None:
        heartbeat.stop()
    net.disconnect()
