"""SYNC -> RPDO delays on a CAN interface, from the kernel's receive timestamps (python-can's
SocketCAN interface sets SO_TIMESTAMPNS), as a bus analyser on the same bus would measure them.

usage: rpdo_timing.py IFACE SECONDS RPDO_ID

It only listens during the window (the kernel queues the frames with their timestamps, in a
receive buffer made large enough) and reads them afterwards, so that it takes no CPU from the
gateway while it measures. Then it prints one JSON line: the SYNCs seen, the SYNC period
(median), and the delay from each SYNC to the first RPDO_ID frame after it (median, 90th and
99th percentile, maximum, in microseconds); `missed` counts SYNCs followed by the next SYNC with
no RPDO_ID frame in between.
"""
import json
import socket
import sys
import time

import can


SO_RCVBUFFORCE = 33  # <asm-generic/socket.h>


def quantile(xs, q):
    if not xs:
        return None
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def main():
    iface, seconds, rpdo = sys.argv[1], float(sys.argv[2]), int(sys.argv[3], 0)
    bus = can.Bus(
        channel=iface,
        interface="socketcan",
        can_filters=[
            {"can_id": 0x080, "can_mask": 0x7FF, "extended": False},
            {"can_id": rpdo, "can_mask": 0x7FF, "extended": False},
        ],
    )
    # Room for the whole window: a CAN frame takes about 1 kB of socket buffer. Root may
    # exceed rmem_max (SO_RCVBUFFORCE); otherwise the largest allowed.
    want = int(seconds * 4000 * 1024) + (1 << 20)
    try:
        bus.socket.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, want)
    except OSError:
        bus.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, want)
    time.sleep(seconds)  # the measurement window: the kernel timestamps and queues
    frames = []
    while True:
        m = bus.recv(0)
        if m is None:
            break
        frames.append(m)
    delays, periods = [], []
    sync, answered, syncs, missed = None, False, 0, 0
    for m in frames:
        if m.arbitration_id == 0x080:
            if sync is not None:
                periods.append((m.timestamp - sync) * 1e6)
                if not answered:
                    missed += 1
            sync, answered = m.timestamp, False
            syncs += 1
        elif m.arbitration_id == rpdo and sync is not None and not answered:
            delays.append((m.timestamp - sync) * 1e6)
            answered = True
    bus.shutdown()
    delays.sort()
    periods.sort()
    print(
        json.dumps(
            {
                "syncs": syncs,
                "rpdos": len(delays),
                "missed": missed,
                "period_p50_us": quantile(periods, 0.5),
                "p50_us": quantile(delays, 0.5),
                "p90_us": quantile(delays, 0.9),
                "p99_us": quantile(delays, 0.99),
                "max_us": delays[-1] if delays else None,
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
