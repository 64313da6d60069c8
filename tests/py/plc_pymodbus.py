#!/usr/bin/env python3
"""A small PLC on pymodbus (a third-party Modbus/TCP client) against linegate's register map.

    plc_pymodbus.py HOST PORT move-and-watchdog [--target-deg D] [--velocity-deg-s V]
                    [--tolerance-deg T] [--watchdog-ms W]

move-and-watchdog, on axis 0 (register map of README.md, "Modbus/TCP register map"):
  1. feeds the PLC watchdog (holding 0, changed every poll), waits for bus ok (status bit 5);
  2. enables the axis (holding 100 bit 0), waits for enabled (input 100 bit 0);
  3. writes the target (holding 102..103, int32 thousandths of a degree, high word first) and
     a velocity limit (104..105, float32), makes a rising edge of start move (bit 3), waits for
     moving (bit 2) then in position and not moving (bit 1 set, bit 2 clear);
  4. checks the actual position (input 104..105, read in the same request as the status that
     said in position: one snapshot) within the tolerance of the target;
  5. stops writing the watchdog: within a few watchdog periods gateway.status (input 5) bit 0
     must be set and the axis must quick-stop (status bit 7), stay enabled and hold its position;
  6. writes the watchdog again: gateway.status bit 0 clears.
Prints each step and "PASS" at the end; exits 1 with a message on the first failure.
"""
import argparse
import struct
import sys
import time

from pymodbus.client import ModbusTcpClient

AXIS0 = 100
ENABLE, START_MOVE = 1 << 0, 1 << 3
ST_ENABLED, ST_IN_POSITION, ST_MOVING, ST_BUS_OK, ST_QUICK_STOP = 1, 2, 4, 32, 128


class Fail(Exception):
    pass


class Plc:
    def __init__(self, host, port, feed_watchdog=True):
        self.client = ModbusTcpClient(host, port=port, timeout=3, retries=0)
        if not self.client.connect():
            raise Fail(f"cannot connect to {host}:{port}")
        self.watchdog = 0
        self.feed = feed_watchdog
        self.last_feed = None
        self.longest_gap_s = 0.0

    def _check(self, rr, what):
        if rr.isError():
            raise Fail(f"{what}: Modbus error {rr}")
        return rr

    def input(self, addr, count=1):
        rr = self.client.read_input_registers(addr, count=count)
        return self._check(rr, f"read input {addr} x{count}").registers

    def write(self, addr, words):
        self._check(self.client.write_registers(addr, list(words)), f"write holding {addr}")

    def tick(self):
        """One PLC scan: feeds the watchdog if it is being fed."""
        if self.feed:
            self.watchdog = (self.watchdog + 1) & 0xFFFF
            self.write(0, [self.watchdog])
            now = time.monotonic()
            if self.last_feed is not None:
                self.longest_gap_s = max(self.longest_gap_s, now - self.last_feed)
            self.last_feed = now

    def status(self, axis=AXIS0):
        return self.input(axis)[0]

    def position_deg(self, axis=AXIS0):
        hi, lo = self.input(axis + 4, 2)
        return struct.unpack(">i", struct.pack(">HH", hi, lo))[0] * 0.001

    def fault(self, axis=AXIS0):
        return self.input(axis + 2)[0]

    def status_and_position(self, axis=AXIS0):
        """The status and the actual position [deg] from one request (one snapshot)."""
        w = self.input(axis, 6)
        return w[0], struct.unpack(">i", struct.pack(">HH", w[4], w[5]))[0] * 0.001

    def wait_in_position(self, timeout_s):
        """Waits for in position and not moving; the position of that same snapshot."""
        t0 = time.monotonic()
        while True:
            self.tick()
            s, pos = self.status_and_position()
            if s & ST_IN_POSITION and not s & ST_MOVING:
                print(f"  in position: status {s:#06x} after {time.monotonic() - t0:.2f} s", flush=True)
                return pos
            if time.monotonic() - t0 > timeout_s:
                raise Fail(f"in position not reached within {timeout_s} s: status {s:#06x} at {pos:.3f} deg")
            time.sleep(0.02)

    def wait(self, what, pred, timeout_s):
        t0 = time.monotonic()
        while True:
            self.tick()
            s = self.status()
            if pred(s):
                print(f"  {what}: status {s:#06x} after {time.monotonic() - t0:.2f} s", flush=True)
                return s
            if time.monotonic() - t0 > timeout_s:
                raise Fail(f"{what} not reached within {timeout_s} s: status {s:#06x}, fault {self.fault():#06x}; longest time between two watchdog writes {self.longest_gap_s * 1000:.0f} ms")
            time.sleep(0.02)


def i32_words(v):
    return struct.unpack(">HH", struct.pack(">i", v))


def f32_words(v):
    return struct.unpack(">HH", struct.pack(">f", v))


def move_and_watchdog(plc, args):
    print("1. watchdog fed, waiting for bus ok", flush=True)
    plc.wait("bus ok", lambda s: s & ST_BUS_OK, 10)
    print("2. enable", flush=True)
    plc.write(AXIS0, [ENABLE])
    plc.wait("enabled", lambda s: s & ST_ENABLED, 5)
    target = round(args.target_deg * 1000)
    print(f"3. move to {target / 1000} deg at {args.velocity_deg_s} deg/s", flush=True)
    plc.write(AXIS0 + 2, [*i32_words(target), *f32_words(args.velocity_deg_s)])
    plc.write(AXIS0, [ENABLE | START_MOVE])
    plc.write(AXIS0, [ENABLE])
    plc.wait("moving", lambda s: s & ST_MOVING, 2)
    try:
        pos = plc.wait_in_position(20)
    finally:
        print(f"  longest time between two watchdog writes so far: {plc.longest_gap_s * 1000:.0f} ms", flush=True)
    err = pos - target / 1000
    print(f"4. actual position {pos:.3f} deg, error {err:+.4f} deg (tolerance {args.tolerance_deg})", flush=True)
    if abs(err) > args.tolerance_deg:
        raise Fail(f"arrived at {pos:.4f} deg, {err:+.4f} deg from the target {target / 1000}: more than {args.tolerance_deg} deg")
    if plc.input(5)[0] & 1:
        raise Fail("gateway.status bit 0 (watchdog expired) is set although the watchdog is fed")
    print(f"5. the PLC stops feeding the watchdog ({args.watchdog_ms} ms)", flush=True)
    plc.feed = False
    t0 = time.monotonic()
    limit = 10 * args.watchdog_ms / 1000 + 1.0
    s = plc.wait("quick stop", lambda s: s & ST_QUICK_STOP, limit)
    waited = time.monotonic() - t0
    gw = plc.input(5)[0]
    if not gw & 1:
        raise Fail(f"axis quick-stopped but gateway.status {gw:#06x} has no bit 0 (watchdog expired)")
    if waited < 0.5 * args.watchdog_ms / 1000:
        raise Fail(f"quick stop after {waited:.3f} s, before the watchdog timeout of {args.watchdog_ms} ms")
    if not s & ST_ENABLED:
        raise Fail(f"the watchdog stop disabled the axis (status {s:#06x}); it must quick-stop and hold")
    p1 = plc.position_deg()
    time.sleep(0.5)
    p2 = plc.position_deg()
    s = plc.status()
    print(f"  holding: {p1:.3f} then {p2:.3f} deg, status {s:#06x}, gateway.status {plc.input(5)[0]:#06x}", flush=True)
    if abs(p2 - p1) > 0.5:
        raise Fail(f"still moving after the watchdog stop: {p1:.3f} then {p2:.3f} deg")
    if not s & ST_QUICK_STOP or not plc.input(5)[0] & 1:
        raise Fail(f"the watchdog stop did not last: status {s:#06x}")
    print("6. the PLC writes the watchdog again", flush=True)
    plc.feed = True
    t0 = time.monotonic()
    while plc.input(5)[0] & 1:
        plc.tick()
        if time.monotonic() - t0 > 2:
            raise Fail("gateway.status bit 0 still set 2 s after the watchdog changed again")
        time.sleep(0.02)
    print(f"  gateway.status bit 0 clear after {time.monotonic() - t0:.2f} s", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("host")
    ap.add_argument("port", type=int)
    ap.add_argument("action", choices=["move-and-watchdog"])
    ap.add_argument("--target-deg", type=float, default=90.0)
    ap.add_argument("--velocity-deg-s", type=float, default=180.0)
    ap.add_argument("--tolerance-deg", type=float, default=0.1)
    ap.add_argument("--watchdog-ms", type=int, default=300)
    args = ap.parse_args()
    try:
        plc = Plc(args.host, args.port)
        move_and_watchdog(plc, args)
    except Fail as e:
        print(f"FAIL: {e}", flush=True)
        sys.exit(1)
    except Exception as e:  # a pymodbus exception (connection lost, timeout): also a failure
        print(f"FAIL: {type(e).__name__}: {e}", flush=True)
        sys.exit(1)
    print("PASS", flush=True)


if __name__ == "__main__":
    main()
