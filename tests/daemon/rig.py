"""The daemon and the simulated chair in one process over the virtual bus, for tests.

Everything runs in simulated time at ``--sim-speed max``: the daemon ticks on the HIL
node's clock frames, every frame crosses the virtual bus. The rig keeps every tick report
(what the daemon decided) and the simulator's trajectory (what the chair did), so tests
read reaction times from simulated timestamps, never from wall clocks.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from paretochair.daemon.commands.demo import shipped_set_path
from paretochair.daemon.config import ModeSettings, load_config
from paretochair.daemon.loop import TickReport
from paretochair.daemon.reasons import Stop
from paretochair.daemon.service import Daemon
from paretochair.daemon.simulation import InProcessChair
from paretochair.sim.hil import HilConfig
from paretochair.sim.joystick import make_user
from paretochair.sim.world import World, load_world

LIMITS = {
    "version": 1,
    "v_max": 0.6,
    "v_reverse_max": 0.3,
    "omega_max_deg": 45.0,
    "accel_max": 0.5,
    "jerk_max": 2.0,
    "alpha_max_deg": 90.0,
    "dead_band_min": 5.0,
}
#: The config's default presets (careful, fast, balanced).
PRESETS = [p.model_dump() for p in ModeSettings().presets]
#: The most frugal end of the front: the policy the chairs of the Zenoh and web tests
#: exclude in their limits.
FRUGAL_TARGET = {"laps": 0.0, "power_per_lap": 1.0}
#: The presets for such a chair: "careful" (which picks the frugal end) last, because the
#: first preset is in force at start and must pick an allowed policy; balanced first, so
#: the page's target mark sits on no extreme.
PRESETS_FRUGAL_EXCLUDED = sorted(
    PRESETS, key=lambda p: {"balanced": 0, "fast": 1, "careful": 2}[p["name"]]
)


def write_config(
    directory: Path, *, with_set: bool = True, chair: dict[str, Any] | None = None, **extra: Any
) -> Path:
    """A daemon config and limits file in ``directory``; the config's path."""
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "limits.yaml").write_text(yaml.safe_dump(extra.pop("limits", LIMITS)))
    doc: dict[str, Any] = {
        "version": 1,
        "limits": "limits.yaml",
        "pareto_set": str(shipped_set_path()) if with_set else None,
        "state_dir": "state",
        "bus": {"interface": "virtual", "channel": "unused"},
        "modes": {"presets": PRESETS},
        **extra,
    }
    if chair is not None:
        doc["chair"] = chair
    path = directory / "config.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def chair_of(world: World) -> dict[str, Any]:
    """The config's ``chair`` section for a world's chair and laser."""
    fp = world.chair.footprint
    footprint = (
        {"circle": {"radius": fp.radius}}
        if fp.kind == "circle"
        else {"rectangle": {"length": fp.length, "width": fp.width}}
    )
    laser = world.laser
    return {
        "footprint": footprint,
        "laser": {
            "range": laser.range,
            "fov_deg": math.degrees(laser.fov),
            "segments": laser.segments,
            "mount": list(laser.mount),
        },
    }


@dataclass
class Rig:
    """A running daemon + simulated chair (use :func:`rig`)."""

    chair: InProcessChair
    daemon: Daemon
    reports: list[TickReport] = field(default_factory=list)
    _thread: threading.Thread | None = None

    @property
    def node(self) -> Any:
        """The HIL node."""
        return self.chair.node

    def at(self, t: float, action: Callable[[], None], label: str = "test") -> None:
        """Do ``action`` in the stepping thread at simulated time ``t``."""
        self.chair.at(t, label, action)

    def run(self, until: float) -> None:
        """Run until simulated time ``until`` (the daemon keeps running)."""
        if self._thread is None:
            self.daemon.loop.observe(self.reports.append)
            self.chair.start(self.daemon.loop)
            self._thread = threading.Thread(target=self.daemon.run, daemon=True)
            self._thread.start()
        self.chair.run_until(until)
        if self.chair.error is not None:
            raise self.chair.error

    def stop(self) -> None:
        """Stop the daemon (its stop sequence) and the chair."""
        if self._thread is not None:
            self.daemon.request_stop()
            self._thread.join(timeout=30)
        self.chair.stop()

    # ------------------------------------------------------------------ reading

    def decisions(self, start: float = 0.0, end: float = math.inf) -> list[TickReport]:
        """Tick reports due in [start, end)."""
        return [r for r in list(self.reports) if start <= r.decision.now < end]

    def first(self, predicate: Callable[[TickReport], bool], start: float = 0.0) -> float | None:
        """Due time of the first tick at or after ``start`` that satisfies ``predicate``."""
        for r in list(self.reports):
            if r.decision.now >= start and predicate(r):
                return r.decision.now
        return None

    def stopped_share(self, start: float, end: float) -> float:
        """Share of ticks in [start, end) holding the chair."""
        ticks = self.decisions(start, end)
        return sum(not r.decision.command.drive_enable for r in ticks) / max(1, len(ticks))

    def trajectory(self) -> Any:
        """The simulator's trajectory so far."""
        return self.node.trajectory()

    def contacts(self) -> int:
        """Contact steps so far (the simulator's ground truth)."""
        return int(np.count_nonzero(self.trajectory().contact))


def rig(
    tmp: Path,
    world: str | World = "shuttle-run",
    *,
    joystick: str = "none",
    user_at: float = 1.5,
    reset: bool = True,
    enable: bool = False,
    with_set: bool = True,
    hil: dict[str, Any] | None = None,
    seed: int = 0,
    **config: Any,
) -> Rig:
    """A daemon + simulated chair, the e-stop reset done at 0.3 s, the user starting later."""
    w = world if isinstance(world, World) else load_world(world)
    path = write_config(tmp, with_set=with_set, chair=chair_of(w), **config)
    loaded = load_config(path)
    chair = InProcessChair(
        w,
        HilConfig(joystick="none", speed=math.inf, enable_button=enable, seed=seed, **(hil or {})),
        0.02,
    )
    try:
        daemon = Daemon(loaded, bus=chair.daemon_bus(), simulation=True)
    except BaseException:
        chair.close()
        raise
    r = Rig(chair, daemon)
    if reset:
        r.at(0.3, lambda: chair.node.hold_estop_reset(0.3), "reset key")
    if joystick != "none":
        user = make_user(joystick, w, np.random.default_rng(seed))
        r.at(user_at, lambda: setattr(chair.node, "user", user), "user takes the stick")
    return r


def close(r: Rig) -> None:
    """Stop and release a rig."""
    try:
        r.stop()
    finally:
        r.chair.close()
        r.daemon.close()


def holds_for(r: TickReport, reason: Stop) -> bool:
    """The tick held the chair for ``reason``."""
    return reason in r.decision.stops and not r.decision.command.drive_enable


def world_file(
    directory: Path,
    name: str,
    obstacles: list[dict[str, Any]],
    start: tuple[float, float, float],
    goal: tuple[float, float] = (100.0, 100.0),
    *,
    footprint: dict[str, Any] | None = None,
) -> World:
    """A world file with ``obstacles`` (boxes) written to ``directory`` and loaded."""
    doc = {
        "version": 1,
        "name": name,
        "description": f"test world {name}",
        "control_period": 0.05,
        "obstacles": obstacles,
        "start": {"pose": list(start)},
        "goal": {"position": list(goal), "radius": 0.5},
        "chair": {
            "footprint": footprint or {"circle": {"radius": 0.3}},
            "v_max": 0.6,
            "omega_max_deg": 45,
            "accel_max": 0.5,
            "alpha_max_deg": 90,
            "wheel_base": 0.4,
        },
        "laser": {
            "range": 4.0,
            "fov_deg": 180,
            "segments": 5,
            "rays_per_segment": 8,
            "mount": [0.2, 0.0],
        },
        "noise": {"range_std": 0.0, "odometry_std": 0.0},
    }
    path = directory / f"{name}.yaml"
    directory.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(doc))
    return load_world(path)


def box(cx: float, cy: float, sx: float, sy: float) -> dict[str, Any]:
    """An obstacle box of the world file format."""
    return {"box": {"center": [cx, cy], "size": [sx, sy]}}
