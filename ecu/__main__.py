"""``python -m ecu`` (also ``abs-hil ecu``): the ABS ECU process on a CAN bus.

The bus comes from python-can's flags (-i/-c/-b …), its CAN_INTERFACE /
CAN_CHANNEL environment and its config files. Stops cleanly on SIGINT/SIGTERM:
base braking is sent, the bus shut down and the summary written.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from abs_common.bus import SupervisedBus, add_bus_arguments, bus_config_from_namespace
from abs_common.errors import AbsHilError
from abs_common.params import PAPER_DELAY, DelaySchedule
from abs_common.process import (add_common_arguments, add_realtime_arguments, apply_realtime_from_args,
                                 setup_logging, stop_on_signals, write_json)


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    parser = parser or argparse.ArgumentParser(prog="python -m ecu", description=__doc__,
                                               formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(parser)
    parser.add_argument("--dt", type=float, default=1e-3, help="control step, s (default 0.001)")
    parser.add_argument("--clock", choices=("lockstep", "realtime"), default="realtime",
                        help="lockstep: step on each sensor frame, no wall-clock timeouts; "
                             "realtime (default): as on a bench")
    parser.add_argument("--trigger", choices=("frame", "timer"), default="frame",
                        help="realtime: step on each sensor frame (default) or on a timer at dt")
    parser.add_argument("--busy-wait-us", type=float, default=0.0,
                        help="timer trigger: spin this long before each deadline, µs")
    parser.add_argument("--controller", default="ndo", help="controller (default ndo)")
    parser.add_argument("--gains", default="tuned", help="NDO gain preset (tuned, paper)")
    parser.add_argument("--slip-target", choices=("hint", "estimate"), default="hint",
                        help="hint (default): the bench's SlipTarget frame, the paper's table; "
                             "estimate: the ECU's own online estimate from the wheel dynamics")
    parser.add_argument("--stop-speed", type=float, default=1.0, help="ABS ends below this speed, m/s")
    parser.add_argument("--default-slip-target", type=float, default=0.1,
                        help="slip target until the bench's first SlipTarget frame")
    parser.add_argument("--delay-mean", type=float, default=PAPER_DELAY.mean, help="known delay T: mean, s")
    parser.add_argument("--delay-amplitude", type=float, default=PAPER_DELAY.amplitude, help="T: amplitude, s")
    parser.add_argument("--delay-frequency", type=float, default=PAPER_DELAY.frequency, help="T: frequency, Hz")
    parser.add_argument("--max-steps", type=int, default=None, help="stop after this many control steps")
    parser.add_argument("--log", metavar="FILE",
                        help="also log every frame this ECU receives (.blf, .asc, .log: python-can's writers)")
    add_realtime_arguments(parser)
    add_common_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None, args: argparse.Namespace | None = None) -> int:
    args = args if args is not None else build_parser().parse_args(argv)
    setup_logging(args.verbose, "ecu")
    from ecu.node import EcuConfig, EcuNode
    from ecu.registry import make_controller

    try:
        delay = DelaySchedule(args.delay_mean, args.delay_amplitude, args.delay_frequency)
        config = EcuConfig(dt=args.dt, trigger="frame" if args.clock == "lockstep" else args.trigger,
                           stop_speed=args.stop_speed, default_slip_target=args.default_slip_target,
                           delay=delay, busy_wait=args.busy_wait_us * 1e-6, lockstep=args.clock == "lockstep")
        controller = make_controller(args.controller, gains=args.gains, delay=delay, slip_target=args.slip_target)
        bus = SupervisedBus(bus_config_from_namespace(args))   # reopens if the interface goes away
    except AbsHilError as exc:
        print(f"ecu: {exc}", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    logger = None
    if args.log:
        import can

        logger = can.Logger(args.log)
    node = EcuNode(bus, controller, config, on_frame=logger)
    settings = apply_realtime_from_args(args, "ecu")
    try:
        with node:
            node.run(stop, max_steps=args.max_steps)
    finally:
        if logger is not None:
            logger.stop()
        write_json(args.summary, {**node.summary(), **settings})
    return 0


if __name__ == "__main__":
    sys.exit(main())
