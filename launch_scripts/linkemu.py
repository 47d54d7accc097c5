#!/usr/bin/env python3
"""A link emulator in user space: delay and loss between two interfaces.

For kernels without ``sch_netem``: every Ethernet frame that arrives on one
interface leaves on the other after ``--delay`` seconds, unless it is lost
(probability ``--loss``, seeded), like ``tc netem delay D loss P`` on both
directions of a link. ``launch_scripts/two_host`` puts it between the two
namespaces' veth pairs. Needs root (raw AF_PACKET sockets). Standard library
only. Stops on SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import heapq
import random
import select
import signal
import socket
import sys
import time

ETH_P_ALL = 0x0003


def open_raw(ifname: str) -> socket.socket:
    s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
    s.bind((ifname, 0))
    s.setblocking(False)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    return s


def without_udp_checksum(frame: bytes) -> bytes:
    """An unfragmented IPv4/UDP frame with its UDP checksum set to 0 ("none").

    veth offloads the checksum: a frame read from a raw socket may carry only
    the pseudo-header part, which the far side would reject. IPv4 allows UDP
    without a checksum; fragments (checksummed in software) pass unchanged.
    """
    if len(frame) < 34 or frame[12:14] != b"\x08\x00" or frame[23] != 17:
        return frame
    if int.from_bytes(frame[20:22], "big") & 0x3FFF:  # MF or a fragment offset
        return frame
    udp = 14 + (frame[14] & 0x0F) * 4
    return frame[:udp + 6] + b"\x00\x00" + frame[udp + 8:]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", help="first interface")
    ap.add_argument("b", help="second interface")
    ap.add_argument("--delay", type=float, default=0.0, help="one-way delay [s], >= 0")
    ap.add_argument("--loss", type=float, default=0.0, help="loss probability per frame, [0, 1]")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    if not args.delay >= 0.0:
        ap.error(f"--delay = {args.delay!r} is out of range: allowed >= 0 [s]")
    if not 0.0 <= args.loss <= 1.0:
        ap.error(f"--loss = {args.loss!r} is out of range: allowed [0, 1]")
    rng = random.Random(args.seed)
    a, b = open_raw(args.a), open_raw(args.b)
    peer = {a: b, b: a}
    queue: list[tuple[float, int, socket.socket, bytes]] = []
    seq = 0
    running = [True]
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: running.__setitem__(0, False))
    forwarded = dropped = 0
    while running[0]:
        now = time.monotonic()
        timeout = max(0.0, queue[0][0] - now) if queue else 0.1
        try:
            ready, _, _ = select.select([a, b], [], [], timeout)
        except InterruptedError:
            continue
        for s in ready:
            while True:
                try:
                    frame, addr = s.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    time.sleep(0.01)  # the interface is down (a cut link, or being removed)
                    break
                if addr[2] == socket.PACKET_OUTGOING:
                    continue  # our own transmission, seen on the way out
                if args.loss and rng.random() < args.loss:
                    dropped += 1
                    continue
                heapq.heappush(queue, (time.monotonic() + args.delay, seq, peer[s], without_udp_checksum(frame)))
                seq += 1
        now = time.monotonic()
        while queue and queue[0][0] <= now:
            _, _, out, frame = heapq.heappop(queue)
            try:
                out.send(frame)
                forwarded += 1
            except OSError:
                dropped += 1  # the other side is down (a cut link)
    print(f"linkemu: forwarded {forwarded} frames, dropped {dropped}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
