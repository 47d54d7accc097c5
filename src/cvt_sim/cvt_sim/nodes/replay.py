"""``replay BAG``: republish a recorded bag with its original timing, like ``ros2 bag play``.

    ros2 run cvt_sim replay BAG [--rate R] [--start-offset S] [--duration S] [--loop] [--topics T ...]
                                [--remap FROM:=TO ...] [--clock [HZ]] [--resimulate]

Messages go out as recorded (serialized bytes) at their recorded log times,
scaled by ``--rate``, each on a publisher with the QoS its recorded
publishers offered (reliability, durability), 1000 deep. ``--clock`` also
publishes ``/clock`` with the bag's time at HZ (default 100; a recorded
``/clock`` is then not replayed). ``--resimulate`` runs no ROS at all: it
feeds the recorded commands into a fresh plant with the recorded parameters
and compares with the recorded states (identical for lockstep recordings;
the maximum deviation otherwise). Exits 0 when done (or on SIGINT).
"""

from __future__ import annotations

import argparse
import json
import sys


def parse(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="replay", description=__doc__.splitlines()[0])
    ap.add_argument("bag", metavar="BAG", help="bag directory (or its .mcap file)")
    ap.add_argument("--rate", type=float, default=1.0, help="playback speed factor, > 0 (default 1)")
    ap.add_argument("--start-offset", type=float, default=0.0, metavar="S", help="skip the first S seconds")
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="play only S seconds of the bag")
    ap.add_argument("--loop", action="store_true", help="play again from the start when done")
    ap.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                    help="start once every replayed topic has N subscribers (at most 30 s)")
    ap.add_argument("--topics", nargs="+", metavar="T", help="only these topics")
    ap.add_argument("--remap", nargs="+", default=[], metavar="FROM:=TO", help="publish FROM on TO")
    ap.add_argument("--clock", nargs="?", type=float, const=100.0, default=None, metavar="HZ",
                    help="publish /clock with the bag's time at HZ (default 100)")
    ap.add_argument("--resimulate", action="store_true",
                    help="no ROS: re-run the recorded commands through a fresh plant and compare")
    ap.add_argument("--json", action="store_true", help="with --resimulate: print one JSON object")
    opts = ap.parse_args(argv)
    if not (opts.rate > 0 and opts.rate < 1e6):
        ap.error(f"--rate = {opts.rate!r} is out of range: allowed (0, 1e6)")
    if opts.duration is not None and not opts.duration > 0:
        ap.error(f"--duration = {opts.duration!r} is out of range: allowed > 0 [s]")
    if not opts.start_offset >= 0:
        ap.error(f"--start-offset = {opts.start_offset!r} is out of range: allowed >= 0 [s]")
    if opts.clock is not None and not 0 < opts.clock <= 10000:
        ap.error(f"--clock = {opts.clock!r} is out of range: allowed (0, 10000] [Hz]")
    for r in opts.remap:
        if ":=" not in r:
            ap.error(f"--remap {r!r}: expected FROM:=TO")
    return opts


def main(args: list[str] | None = None) -> None:
    # Our arguments come before any --ros-args; rcl never sees them (it would take
    # FROM:=TO for one of its own legacy remappings).
    raw = list(args if args is not None else sys.argv)
    cut = raw.index("--ros-args") if "--ros-args" in raw else len(raw)
    opts = parse(raw[1:cut])
    ros_args = raw[:1] + raw[cut:]
    if opts.resimulate:
        from ..bag.resimulate import resimulate

        try:
            c = resimulate(opts.bag)
        except (ValueError, OSError) as exc:  # a BagError, or a file that cannot be read
            print(f"replay: {exc}", file=sys.stderr)
            raise SystemExit(2) from None
        if opts.json:
            print(json.dumps(c.as_dict()))
        else:
            dev = ", ".join(f"{k} {v:.3g}" for k, v in c.max_abs_deviation.items())
            print(f"resimulated {c.periods} periods ({c.clock_mode} recording), {c.samples} samples compared: "
                  f"{'identical' if c.identical else 'max |deviation| ' + dev}")
        raise SystemExit(0 if c.identical or c.clock_mode != "lockstep" else 1)
    from .base import run_node
    from .replay_node import ReplayNode

    run_node(lambda: ReplayNode(opts), "replay", ros_args)


if __name__ == "__main__":
    main()
