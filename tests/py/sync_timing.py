"""SYNC (COB-ID 080h) timing on a CAN interface, as a bus analyser sees it: the helper of
scripts/sync-timing (issue 17). Subcommands:

  sync_timing.py capture IFACE SECONDS OUT   record the kernel receive timestamps of the 080h
                                             frames for SECONDS, one integer of nanoseconds a
                                             line into OUT; prints "ready" once listening
  sync_timing.py bcm IFACE SECONDS           produce SYNC with python-can's send_periodic (the
                                             kernel's CAN_BCM timer) at 1 ms for SECONDS
  sync_timing.py loop IFACE SECONDS          produce SYNC from a Python loop that sleeps to
                                             absolute 1 ms deadlines (late by less than a
                                             period: sent at once; by more: the deadlines
                                             missed are skipped, not caught up)
  sync_timing.py report SKIP SECONDS NAME=FILE...
                                             the Markdown table of the captures, each over the
                                             window from SKIP s after its first frame, SECONDS
                                             long; exit 1 if a capture has no frame in it

Timestamps: python-can's SocketCAN interface turns on SO_TIMESTAMPNS, so each frame carries the
time the kernel queued it on the receiving socket (for vcan: when the sender's frame is looped
back, in the sender's system call or the BCM's hrtimer), in nanoseconds; python-can hands it
over as a float of seconds (about 0.24 us resolution at today's epoch). candump -t a/-t z reads
SO_TIMESTAMP, microseconds, of the same moment. The capture only sleeps during the window (the
kernel queues the frames and their timestamps in a receive buffer made large enough) and
reads them afterwards, so it takes no CPU from the producer it measures.

Percentiles are nearest-rank on the sorted periods (index int(q * n)), as in rpdo_timing.py.
"""
import math
import socket
import sys
import time

import can

SYNC_ID = 0x080
PERIOD_S = 0.001
SO_RCVBUFFORCE = 33  # <asm-generic/socket.h>


def open_bus(iface, receive=False):
    filters = [{"can_id": SYNC_ID, "can_mask": 0x7FF, "extended": False}] if receive else None
    return can.Bus(channel=iface, interface="socketcan", can_filters=filters)


def capture(iface, seconds, out):
    bus = open_bus(iface, receive=True)
    # About 1 kB of socket buffer a frame, at up to 4 frames a millisecond. Root (the UML guest)
    # may exceed rmem_max with SO_RCVBUFFORCE; otherwise the largest allowed.
    want = int(seconds * 4000 * 1024) + (1 << 20)
    try:
        bus.socket.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, want)
    except OSError:
        bus.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, want)
    print("ready", flush=True)
    time.sleep(seconds)
    stamps = []
    while True:
        m = bus.recv(0)
        if m is None:
            break
        if m.arbitration_id == SYNC_ID and not m.is_extended_id:
            stamps.append(round(m.timestamp * 1e9))
    bus.shutdown()
    with open(out, "w") as f:
        f.writelines(f"{t}\n" for t in stamps)


def sync_message():
    return can.Message(arbitration_id=SYNC_ID, is_extended_id=False, dlc=0, data=b"")


def bcm(iface, seconds):
    bus = open_bus(iface)
    task = bus.send_periodic(sync_message(), PERIOD_S)
    # python-can must have used the kernel's BCM, not its thread fallback.
    if type(task).__module__ != "can.interfaces.socketcan.socketcan":
        sys.exit(f"sync_timing.py: send_periodic gave a {type(task)}, not the SocketCAN BCM task")
    time.sleep(seconds)
    task.stop()
    bus.shutdown()


def loop(iface, seconds):
    bus = open_bus(iface)
    msg = sync_message()
    start = time.monotonic()
    end = start + seconds
    k = 0
    while True:
        k += 1
        deadline = start + k * PERIOD_S
        now = time.monotonic()
        if now - deadline >= PERIOD_S:
            # Late by a whole period or more: send now for the latest deadline passed and skip
            # the ones before it, as a cycle that skips what it missed (no catch-up burst).
            k = math.floor((now - start) / PERIOD_S)
            deadline = start + k * PERIOD_S
        if deadline > end:
            break
        time.sleep(max(0.0, deadline - time.monotonic()))
        try:
            bus.send(msg)
        except can.CanOperationError:
            pass  # a full transmit queue (ENOBUFS): this SYNC is lost, the grid goes on
    bus.shutdown()


def quantile(xs, q):
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def stats(path, skip_s, seconds):
    with open(path) as f:
        stamps = [int(line) for line in f if line.strip()]
    if not stamps:
        return None
    lo = stamps[0] + int(skip_s * 1e9)
    hi = lo + int(seconds * 1e9)
    win = [t for t in stamps if lo <= t <= hi]
    if len(win) < 2:
        return None
    periods = sorted((b - a) / 1e6 for a, b in zip(win, win[1:]))  # ms
    devs = sorted(abs(p - PERIOD_S * 1e3) * 1e3 for p in periods)  # us
    return {
        "first_to_window_end_s": (hi - stamps[0]) / 1e9,
        "span_s": (stamps[-1] - stamps[0]) / 1e9,
        "frames": len(win),
        "p50": quantile(periods, 0.5),
        "p99": quantile(periods, 0.99),
        "max": periods[-1],
        "dev_p99": quantile(devs, 0.99),
    }


def report(skip_s, seconds, pairs):
    rows = []
    for pair in pairs:
        name, path = pair.split("=", 1)
        rows.append((name, stats(path, skip_s, seconds)))
    print("| producer | SYNC frames | period p50 [ms] | p99 [ms] | max [ms] | \\|period - 1 ms\\| p99 [us] |")
    print("|---|---|---|---|---|---|")
    for name, s in rows:
        if s is None:
            print(f"| {name} | 0 | - | - | - | - |")
        else:
            print(
                f"| {name} | {s['frames']} | {s['p50']:.3f} | {s['p99']:.3f} | {s['max']:.3f} "
                f"| {s['dev_p99']:.0f} |"
            )
    for name, s in rows:
        if s and s["span_s"] < s["first_to_window_end_s"]:
            print(
                f"\n{name}: its SYNC stopped {s['first_to_window_end_s'] - s['span_s']:.2f} s "
                "before the end of the window (the producer ran too short)"
            )
    by = dict(rows)
    lg, b = by.get("linegate"), by.get("python-can BCM (send_periodic)")
    if lg and b:
        r50 = lg["p50"] / b["p50"]
        rdev = lg["dev_p99"] / b["dev_p99"] if b["dev_p99"] > 0 else math.inf
        print()
        print(
            f"linegate vs BCM: median period {lg['p50']:.3f} / {b['p50']:.3f} ms = {r50:.3f} "
            f"({'within' if abs(r50 - 1) <= 0.02 else 'outside'} the target of 2 %); "
            f"|deviation| p99 {lg['dev_p99']:.0f} / {b['dev_p99']:.0f} us = {rdev:.2f} "
            f"({'within' if rdev <= 1.2 else 'over'} the target of 1.2x)"
        )
    empty = [name for name, s in rows if s is None]
    if empty:
        print(f"\nno SYNC frames in the window from: {', '.join(empty)}", file=sys.stderr)
        sys.exit(1)


def main():
    cmd, args = sys.argv[1], sys.argv[2:]
    if cmd == "capture":
        capture(args[0], float(args[1]), args[2])
    elif cmd == "bcm":
        bcm(args[0], float(args[1]))
    elif cmd == "loop":
        loop(args[0], float(args[1]))
    elif cmd == "report":
        report(float(args[0]), float(args[1]), args[2:])
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main()
