"""``paretochair sim``: the simulator's command group.

Sub-commands (each a ``register_*`` function in :data:`SIM_COMMANDS`; the HIL node adds
its own, e.g. ``run``, the same way):

- ``paretochair sim drive --world W --joystick drive-to-goal --steps N --trajectory OUT.csv``
  drives one pymunk chair with a scripted joystick user and writes its trajectory.
- ``paretochair sim render --world W [--trajectory T.csv] -o OUT.png [--speed SPEED.png]``
  draws the course, and a trajectory coloured by speed; optionally speed over time.
- ``paretochair sim run --world W --interface I --channel C [--speed real-time|F|max]
  [--duration S | --steps N] [--fault SPEC ...] [--auth-key KEY ...] [--trajectory OUT.csv]
  [--log F.blf]``
  puts the simulated chair on a CAN bus (:mod:`paretochair.sim.hil`) until the duration
  is over or SIGINT / SIGTERM; SIGUSR1 holds the e-stop reset key, SIGUSR2 toggles the
  e-stop. Prints a summary at exit. ``--control-stdin`` takes one action per line on
  stdin (:data:`CONTROL_ACTIONS`: the person at the chair and the faults, for a test
  driving the simulator from another process) and answers each with ``ok ...`` or
  ``error ...`` on stdout.
- ``paretochair sim warm`` compiles (and caches) the fast kernel once, so that the first
  evolution or benchmark does not wait for numba.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import logging
import math
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType
from typing import TextIO, TypeAlias

import numpy as np

from ...drivers.bus import DEFAULT_BITRATE, BusConfig
from ...drivers.codec import Codec
from ...drivers.secoc import AuthConfig
from ...sim.drive import JoystickDriver, drive
from ...sim.faults import FAULT_KINDS, GRAMMAR, Fault, FaultSpecError, parse_fault
from ...sim.hil import HilConfig, HilError, HilNode, fault_targets, parse_speed
from ...sim.joystick import USERS, make_user
from ...sim.motor import BatteryModel, MotorConfig
from ...sim.render import render_course, render_speed
from ...sim.trajectory import load_trajectory
from ...sim.world import builtin_worlds, load_world
from . import help_of

SubParsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"


def register(sub: SubParsers) -> None:
    """Add the ``sim`` command group and its sub-commands."""
    parser = sub.add_parser("sim", help=help_of("sim"))
    group = parser.add_subparsers(dest="sim_command", required=True, metavar="SIM_COMMAND")
    for register_one in SIM_COMMANDS:
        register_one(group)


def _world_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--world",
        required=True,
        help=f"world file, or a shipped world ({', '.join(builtin_worlds())})",
    )


def register_drive(group: SubParsers) -> None:
    """Add ``sim drive``."""
    p = group.add_parser("drive", help="drive a pymunk chair with a scripted joystick user")
    _world_arg(p)
    p.add_argument("--joystick", choices=USERS, default="drive-to-goal", help="scripted user")
    p.add_argument("--steps", type=int, default=2000, help="control steps (default 2000)")
    p.add_argument("--seed", type=int, default=0, help="seed of noise and random user")
    p.add_argument("--until-laps", type=int, default=None, help="stop after this many goals")
    p.add_argument("--trajectory", default=None, help="write the trajectory to this CSV file")
    p.set_defaults(handler=run_drive)


def run_drive(args: argparse.Namespace) -> int:
    """Drive, print a one-line summary, write the trajectory if asked."""
    world = load_world(args.world)
    # independent streams, so that the user's choices do not shift the sensor noise
    user_rng, noise_rng = np.random.default_rng(args.seed).spawn(2)
    driver = JoystickDriver(make_user(args.joystick, world, user_rng), world.chair)
    result = drive(
        world,
        driver,
        args.steps,
        rng=noise_rng,
        until_laps=args.until_laps,
        trajectory=args.trajectory,
    )
    print(
        f"{world.name}: {result.steps} steps ({result.steps * world.control_period:.1f} s), "
        f"{result.laps} laps, {result.contact_steps} contact steps, power {result.power:.1f}"
    )
    if args.trajectory is not None:
        print(f"trajectory written to {args.trajectory}")
    return 0


def register_render(group: SubParsers) -> None:
    """Add ``sim render``."""
    p = group.add_parser("render", help="draw a course (and a trajectory) as PNG")
    _world_arg(p)
    p.add_argument("--trajectory", default=None, help="trajectory CSV to draw on the course")
    p.add_argument("-o", "--output", required=True, help="PNG file to write")
    p.add_argument("--speed", default=None, help="also write a speed-over-time PNG here")
    p.set_defaults(handler=run_render)


def run_render(args: argparse.Namespace) -> int:
    """Draw the course (and trajectory); write the PNG(s)."""
    if args.speed is not None and args.trajectory is None:
        print("paretochair sim render: error: --speed needs --trajectory", file=sys.stderr)
        return 2
    world = load_world(args.world)
    trajectory = None if args.trajectory is None else load_trajectory(args.trajectory)
    print(f"wrote {render_course(world, args.output, trajectory)}")
    if trajectory is not None and args.speed is not None:
        print(f"wrote {render_speed(trajectory, args.speed)}")
    return 0


def _fault_arg(text: str) -> Fault:
    try:
        return parse_fault(text, fault_targets(_codec()))
    except FaultSpecError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _speed_arg(text: str) -> float:
    try:
        return parse_speed(text)
    except HilError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


@functools.cache
def _codec() -> Codec:
    return Codec()


def register_run(group: SubParsers) -> None:
    """Add ``sim run``."""
    p = group.add_parser(
        "run",
        help="the simulated chair as a CAN node (HIL): the daemon cannot tell it from the chair",
        description="Publish the simulated chair's e-stop, joystick, ranges, odometry, battery, "
        "heartbeat and clock frames and apply the velocity commands received. Ends after "
        "--duration / --steps or on SIGINT / SIGTERM; SIGUSR1 holds the e-stop reset key, "
        "SIGUSR2 toggles the e-stop.",
    )
    _world_arg(p)
    p.add_argument("--interface", default="socketcan", help="python-can interface")
    p.add_argument("--channel", default="can0", help="channel, e.g. can0 or vcan0")
    p.add_argument("--bitrate", type=int, default=DEFAULT_BITRATE, help="bit/s (not for socketcan)")
    p.add_argument(
        "--speed",
        type=_speed_arg,
        default=1.0,
        help="real-time (default), a factor (2 = twice as fast), or max (unpaced)",
    )
    length = p.add_mutually_exclusive_group()
    length.add_argument("--duration", type=float, help="simulated seconds to run")
    length.add_argument("--steps", type=int, help="simulation steps to run (10 ms each)")
    p.add_argument("--joystick", choices=USERS, default="none", help="scripted user")
    p.add_argument("--seed", type=int, default=0, help="seed of the user, noise and faults")
    p.add_argument(
        "--command-timeout",
        type=float,
        default=MotorConfig.command_timeout,
        help="seconds without a valid command before the motor ramps down (default 0.2)",
    )
    p.add_argument(
        "--fault",
        type=_fault_arg,
        action="append",
        default=[],
        metavar="SPEC",
        help=f"inject a fault: {GRAMMAR} with KIND one of {', '.join(FAULT_KINDS)} "
        "(see paretochair.sim.faults); repeatable",
    )
    p.add_argument("--estop", action="store_true", help="start with the e-stop pressed")
    p.add_argument("--charging", action="store_true", help="start with the charger connected")
    p.add_argument("--enable-button", action="store_true", help="hold the joystick's enable")
    p.add_argument(
        "--battery", type=float, default=BatteryModel.initial, help="initial charge, percent"
    )
    p.add_argument(
        "--auth-key",
        action="append",
        default=[],
        metavar="FILE",
        help="a key file of the authenticated profile (paretochair can keygen): the node "
        "signs and verifies that group; repeatable (trip counter ephemeral: simulation only)",
    )
    p.add_argument(
        "--control-stdin",
        action="store_true",
        help="read actions from stdin, one a line: " + "; ".join(CONTROL_ACTIONS.values()),
    )
    p.add_argument("--trajectory", default=None, help="write the trajectory to this CSV file")
    p.add_argument("--log", default=None, help="log every frame to this .blf or .asc file")
    p.set_defaults(handler=run_node)


#: The actions of ``sim run --control-stdin``, by their first word, and their syntax.
CONTROL_ACTIONS = {
    "reset": "reset [S]: hold the e-stop reset key S s (default 0.3)",
    "profile": "profile [S]: press the joystick's profile button S s (default 0.3)",
    "estop": "estop press|release",
    "enable": "enable on|off: the joystick's enable button",
    "fault": "fault SPEC: inject a fault (its times are simulated s; a past start is now)",
    "end-faults": "end-faults [KIND]: end the active faults (of KIND)",
    "status": "status: one JSON line of the run so far (simulated time, laps, contacts, "
    "commands received / rejected, frames sent, motor time-outs and the last braking "
    "events), taken between two steps",
}


def control(node: HilNode, line: str) -> str:
    """Carry out one ``--control-stdin`` action on ``node``; its answer line.

    Never raises for a bad line: the answer is ``error ...`` naming what is wrong.
    """
    words = line.split()
    if not words:
        return "error: empty line"
    verb, rest = words[0], words[1:]
    try:
        if verb in ("reset", "profile") and len(rest) <= 1:
            seconds = float(rest[0]) if rest else 0.3
            (node.hold_estop_reset if verb == "reset" else node.press_profile)(seconds)
        elif verb == "estop" and rest in (["press"], ["release"]):
            (node.press_estop if rest[0] == "press" else node.release_estop)()
        elif verb == "enable" and rest in (["on"], ["off"]):
            node.set_enable_button(rest[0] == "on")
        elif verb == "fault" and len(rest) == 1:
            return f"ok fault {node.inject(parse_fault(rest[0])).describe()}"
        elif verb == "end-faults" and len(rest) <= 1:
            node.end_faults(rest[0] if rest else None)
        elif verb == "status" and not rest:
            return _status_line(node)
        else:
            known = "; ".join(CONTROL_ACTIONS.values())
            return f"error: {line.strip()!r} is not an action ({known})"
    except (ValueError, HilError, FaultSpecError) as err:
        return f"error: {line.strip()!r}: {err}"
    return f"ok {line.strip()}"


#: Wall seconds ``status`` waits for the stepping thread.
STATUS_WAIT = 30.0


def _status_line(node: HilNode) -> str:
    summary = node.summary_between_steps(STATUS_WAIT)
    if summary is None:
        return f"error: 'status': no simulation step within {STATUS_WAIT:g} s"
    motor = summary.motor
    doc = {
        "time": round(summary.steps * summary.dt, 6),
        "laps": summary.laps,
        "contact_steps": summary.contact_steps,
        "commands_received": summary.commands_received,
        "commands_rejected": {str(k): n for k, n in summary.commands_rejected.items()},
        "other_rejected": summary.other_rejected,
        "frames_sent": dict(summary.frames_sent),
        "send_failures": {str(k): n for k, n in summary.send_failures.items()},
        "motor_state": str(motor.state),
        "motor_timeouts": motor.timeouts,
        "braking": [
            {
                "cause": str(e.cause),
                "began_at": e.began_at,
                "last_command_at": e.last_command_at,
                "v_start": e.v_start,
                "standstill_at": e.standstill_at,
            }
            for e in motor.events[-3:]
        ],
        "faults": len(summary.faults),
    }
    return f"ok status {json.dumps(doc, sort_keys=True)}"


def _control_from(node: HilNode, lines: TextIO, stop: threading.Event) -> threading.Thread:
    """A thread answering the actions on ``lines`` until they end or ``stop`` is set."""

    def serve() -> None:
        for line in lines:
            if stop.is_set():
                return
            print(control(node, line), flush=True)

    thread = threading.Thread(target=serve, name="sim-control", daemon=True)
    thread.start()
    return thread


@contextlib.contextmanager
def _signals(node: HilNode, stop: threading.Event, why: list[str]) -> Iterator[None]:
    """SIGINT / SIGTERM stop the run; SIGUSR1 / SIGUSR2 act on the e-stop (main thread only).

    The handlers only set events or queue requests: the node's loop acts on them.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_stop(signum: int, frame: FrameType | None) -> None:
        why.append(signal.Signals(signum).name)
        stop.set()

    def on_reset(signum: int, frame: FrameType | None) -> None:
        node.hold_estop_reset()

    def on_estop(signum: int, frame: FrameType | None) -> None:
        if node.estop_pressed:
            node.release_estop()
        else:
            node.press_estop()

    wanted = {
        signal.SIGINT: on_stop,
        signal.SIGTERM: on_stop,
        signal.SIGUSR1: on_reset,
        signal.SIGUSR2: on_estop,
    }
    previous = {s: signal.signal(s, h) for s, h in wanted.items()}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def run_node(args: argparse.Namespace) -> int:
    """Run the HIL node; print the summary; write the trajectory if asked."""
    world = load_world(args.world)
    config = HilConfig(
        joystick=args.joystick,
        seed=args.seed,
        speed=args.speed,
        motor=MotorConfig(command_timeout=args.command_timeout),
        battery=BatteryModel(initial=args.battery),
        estop_pressed=args.estop,
        charging=args.charging,
        enable_button=args.enable_button,
        faults=tuple(args.fault),
        auth=AuthConfig(key_files=tuple(Path(k) for k in args.auth_key)) if args.auth_key else None,
    )
    bus = BusConfig(interface=args.interface, channel=args.channel, bitrate=args.bitrate)
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    stop = threading.Event()
    why: list[str] = []
    with HilNode(world, bus, config, log_path=args.log) as node:
        pace = "max" if math.isinf(args.speed) else f"{args.speed:g}x real time"
        print(
            f"running {world.name} on {args.interface} {args.channel}: step "
            f"{node.dt * 1e3:g} ms, {pace}",
            flush=True,
        )
        if args.control_stdin:
            # a daemon thread: a stdin that never ends must not keep the process alive
            _control_from(node, sys.stdin, stop)
        with _signals(node, stop, why):
            node.run(steps=args.steps, duration=args.duration, stop=stop)
        summary = node.summary(stopped_by=why[0] if why else None)
        trajectory = node.trajectory()
    for line in summary.lines():
        print(line)
    if args.trajectory is not None:
        print(f"trajectory written to {trajectory.save(args.trajectory)}")
    if args.log is not None:
        print(f"frames logged to {args.log}")
    return 0


#: Registration functions of the ``sim`` sub-commands, in help order.
def register_warm(group: SubParsers) -> None:
    """Add ``sim warm``."""
    p = group.add_parser(
        "warm", help="compile the fast kernel once and cache it (numba; about 10 s)"
    )
    p.set_defaults(handler=run_warm)


def run_warm(args: argparse.Namespace) -> int:
    """Compile every entry point of the kernel; say where numba caches it."""
    from ...sim.kernel import warm  # noqa: PLC0415 (numba only when asked for)

    warm()
    where = os.environ.get("NUMBA_CACHE_DIR") or "numba's default, next to the sources"
    print(f"numba kernel compiled (cache: {where})")
    return 0


SIM_COMMANDS: tuple[Callable[[SubParsers], None], ...] = (
    register_drive,
    register_render,
    register_run,
    register_warm,
)
