"""``paretochair sim``: the simulator's command group.

Sub-commands (each a ``register_*`` function in :data:`SIM_COMMANDS`; the HIL node adds
its own, e.g. ``run``, the same way):

- ``paretochair sim drive --world W --joystick drive-to-goal --steps N --trajectory OUT.csv``
  drives one pymunk chair with a scripted joystick user and writes its trajectory.
- ``paretochair sim render --world W [--trajectory T.csv] -o OUT.png [--speed SPEED.png]``
  draws the course, and a trajectory coloured by speed; optionally speed over time.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import TypeAlias

import numpy as np

from ...sim.drive import JoystickDriver, drive
from ...sim.joystick import USERS, make_user
from ...sim.render import render_course, render_speed
from ...sim.trajectory import load_trajectory
from ...sim.world import builtin_worlds, load_world

SubParsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"


def register(sub: SubParsers) -> None:
    """Add the ``sim`` command group and its sub-commands."""
    parser = sub.add_parser("sim", help="the simulator: drive a simulated chair, draw courses")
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


#: Registration functions of the ``sim`` sub-commands, in help order.
SIM_COMMANDS: tuple[Callable[[SubParsers], None], ...] = (register_drive, register_render)
