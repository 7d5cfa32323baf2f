"""``hexapod-replay``: publish a recorded bag back onto the ROS graph (what ``ros2 bag play`` does; no ros2bag here).

    hexapod-replay BAG [--rate X] [--topics T [T ...]] [--loop] [--delay S] [--wait-subscribers S] [--quiet]

BAG is a bag directory (with metadata.yaml) or its .mcap file. ``--rate 1`` (default) keeps the recorded spacing of
the log times, ``--rate X`` divides it by X, ``--rate 0`` publishes as fast as possible. Each topic is offered the QoS
stored in the bag (the contract's where it stores none): ``/hexapod/setup`` (and any topic recorded from
transient-local publishers) is published transient local, so late joiners get it. Progress goes to stderr every second
(``--quiet``: only the summary). ROS arguments may follow ``--ros-args``.

Exit status: 0 done, 2 bad bag or arguments (the message names the bag and the fault), 130 interrupted.
"""
from __future__ import annotations

import argparse
import sys

from rclpy.parameter import Parameter

from hexapod_ros.cli.errors import Parser, check_in_path, number, run
from hexapod_ros.nodes.replay import run_replay

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="hexapod-replay", description="Publish a recorded bag back onto the graph.")
    ap.add_argument("bag", help="bag directory (with metadata.yaml) or .mcap file")
    ap.add_argument("--rate", type=number(0, 1000), default=1.0, help="playback rate (1 = recorded timing, 0 = as fast as "
                                                             "possible)")
    ap.add_argument("--topics", nargs="+", default=[], metavar="TOPIC", help="replay only these topics")
    ap.add_argument("--loop", action="store_true", help="play again and again until interrupted")
    ap.add_argument("--delay", type=number(0, 3600, "s"), default=0.0, metavar="S", help="s to wait before the first message")
    ap.add_argument("--wait-subscribers", type=number(0, 3600, "s"), default=0.0, metavar="S",
                    help="wait up to S s until every replayed topic has a subscriber")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    return ap


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = []
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        argv, ros_args = argv[:i], argv[i:]
    ap = build_parser()
    a = ap.parse_args(argv)
    return run("hexapod-replay", _replay, a, ros_args)


def _replay(a, ros_args) -> int:
    check_in_path(a.bag, "bag", directory_ok=True)
    params = [Parameter("bag", value=a.bag), Parameter("rate", value=float(a.rate)),
              Parameter("loop", value=bool(a.loop)), Parameter("delay_s", value=float(a.delay)),
              Parameter("wait_subscribers_s", value=float(a.wait_subscribers)),
              Parameter("progress", value=not a.quiet)]
    if a.topics:
        params.append(Parameter("topics", value=list(a.topics)))
    return run_replay(["hexapod-replay", *ros_args], params, name="hexapod-replay")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
