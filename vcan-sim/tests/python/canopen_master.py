"""python-canopen (PyPI `canopen`) as the master of one vcan-sim drive, used the way it would
use a real CiA 402 drive: boot, identity, SDO configuration with PDO remapping in
pre-operational, NMT start, SYNC, the CiA 402 state machine over PDOs, torque, an EMCY with
Fault and fault reset. Prints one `ok:` line per check and exits 1 at the first failure.

usage: canopen_master.py IFACE EDS NODE_ID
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


net = canopen.Network()
net.connect(interface="socketcan", channel=iface)
try:
    node = canopen.BaseNode402(node_id, eds_path)
    net.add_node(node)
    emcys = []
    node.emcy.add_callback(emcys.append)

    # Boot the way a CiA 302 manager does: reset communication, wait for the boot-up message.
    # (The command goes out once the wait has begun: the simulator answers at once, where a
    # real drive takes a while, and python-canopen only sees a boot-up that arrives during
    # the wait.)
    threading.Timer(0.3, lambda: node.nmt.send_command(0x82)).start()
    node.nmt.wait_for_bootup(5)
    check(node.nmt.state == "PRE-OPERATIONAL", "boot-up message, pre-operational")

    check(node.sdo[0x1000].raw == 0x00020192, "device type 402")
    check(node.sdo[0x1018][2].raw == 0x56530402, "identity product code")
    check(node.sdo[0x1008].raw == "vcan-sim servo", "device name (segmented SDO upload)")
    check(node.sdo[0x6502].raw & 0x200, "CST supported (6502h bit 9)")

    # Configuration by SDO: heartbeat, mode, PDOs remapped in pre-operational.
    node.sdo[0x1017].raw = 100
    node.sdo[0x6060].raw = 10
    node.tpdo.read()
    node.rpdo.read()
    t1 = node.tpdo[1]
    t1.clear()
    t1.add_variable(0x6064)
    t1.add_variable(0x606C)
    t1.trans_type = 1
    t1.enabled = True
    t2 = node.tpdo[2]
    t2.clear()
    t2.add_variable(0x6041)
    t2.add_variable(0x6061)
    t2.trans_type = 255
    t2.inhibit_time = 100
    t2.event_timer = 100
    t2.enabled = True
    for n in (3, 4):
        node.tpdo[n].enabled = False
    r1 = node.rpdo[1]
    r1.clear()
    r1.add_variable(0x6040)
    r1.add_variable(0x6071)
    r1.trans_type = 1
    r1.enabled = True
    for n in (2, 3, 4):
        node.rpdo[n].enabled = False
    node.tpdo.save()
    node.rpdo.save()
    check(node.sdo[0x1A01][2].raw == 0x60610008, "TPDO2 remapped (1A01h:2 = 6061h)")
    node.setup_402_state_machine(read_pdos=True)
    check(node.tpdo[1].enabled and len(node.tpdo[1].map) == 2, "mapping read back")

    node.nmt.state = "OPERATIONAL"
    net.sync.start(0.001)
    torque = next(v for v in r1 if v.index == 0x6071)
    torque.raw = 0
    r1.start(0.001)
    check(node.tpdo[1].wait_for_reception(2) is not None, "TPDO1 on SYNC")
    node.nmt.wait_for_heartbeat(1)
    check(node.nmt.state == "OPERATIONAL", "heartbeat says operational")

    node.tpdo[2].wait_for_reception(1)
    node.TIMEOUT_SWITCH_STATE_FINAL = 3
    node.TIMEOUT_SWITCH_STATE_SINGLE = 1
    node.state = "OPERATION ENABLED"
    check(node.state == "OPERATION ENABLED", "CiA 402 state machine to operation enabled")
    check(node.op_mode == "CYCLIC SYNCHRONOUS TORQUE", "mode display CST (6061h in TPDO2)")

    # Torque: 500 per mille of 2 N m rated = 1 N m, above breakaway: the axis accelerates.
    p0 = node.tpdo[1].map[0].raw
    torque.raw = 500
    time.sleep(0.3)
    torque.raw = 0
    node.tpdo[1].wait_for_reception(1)
    p1, v1 = node.tpdo[1].map[0].raw, node.tpdo[1].map[1].raw
    print(f"position {p0} -> {p1} counts, velocity {v1} counts/s", flush=True)
    check(p1 - p0 > 131072 // 10, "the axis turned under torque")
    check(v1 > 0, "positive velocity")

    # A fault on demand: over-current EMCY, Fault, fault reset.
    node.sdo[0x2003].raw = 0x2310
    deadline = time.monotonic() + 2
    while not any(e.code == 0x2310 for e in emcys) and time.monotonic() < deadline:
        time.sleep(0.01)
    check(any(e.code == 0x2310 for e in emcys), "EMCY 2310h received")
    deadline = time.monotonic() + 3
    while node.state != "FAULT" and time.monotonic() < deadline:
        node.tpdo[2].wait_for_reception(0.2)
    check(node.state == "FAULT", "drive in Fault")
    check(node.sdo[0x603F].raw == 0x2310, "error code 603Fh")
    node.controlword = 0x00
    time.sleep(0.05)
    node.controlword = 0x80
    deadline = time.monotonic() + 2
    while node.state != "SWITCH ON DISABLED" and time.monotonic() < deadline:
        node.tpdo[2].wait_for_reception(0.2)
    check(node.state == "SWITCH ON DISABLED", "fault reset")

    r1.stop()
    net.sync.stop()
    node.nmt.state = "PRE-OPERATIONAL"
    node.nmt.wait_for_heartbeat(1)
    check(node.nmt.state == "PRE-OPERATIONAL", "back to pre-operational")
    print("PASS", flush=True)
finally:
    net.disconnect()
