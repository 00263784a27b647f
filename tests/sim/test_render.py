"""Pictures of courses, trajectories and speeds: valid PNGs with something drawn."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from paretochair.sim.drive import JoystickDriver, drive
from paretochair.sim.errors import SimError
from paretochair.sim.joystick import DriveToGoalUser
from paretochair.sim.render import render_course, render_speed
from paretochair.sim.world import builtin_worlds, load_world

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def read_png(path: Path) -> np.ndarray:
    import matplotlib.image  # noqa: PLC0415

    assert path.read_bytes()[:8] == PNG_MAGIC
    image = matplotlib.image.imread(path)
    assert image.ndim == 3
    assert image.shape[0] > 100
    assert image.shape[1] > 100
    return image


def drawn_fraction(image: np.ndarray) -> float:
    """Share of pixels that are not white."""
    return float(np.mean(np.any(image[..., :3] < 0.95, axis=-1)))


@pytest.mark.parametrize("name", builtin_worlds())
def test_every_course_renders(tmp_path, name):
    image = read_png(render_course(load_world(name), tmp_path / f"{name}.png"))
    assert drawn_fraction(image) > 0.02


def test_trajectory_and_speed_plots(tmp_path):
    world = load_world("shuttle-run")
    run = drive(world, JoystickDriver(DriveToGoalUser(world), world.chair), 500)
    bare = read_png(render_course(world, tmp_path / "bare.png"))
    with_run = read_png(render_course(world, tmp_path / "run.png", run.trajectory))
    # the trajectory and its colour bar add coloured pixels
    assert with_run.shape != bare.shape or not np.array_equal(with_run, bare)
    colours = np.unique((with_run[..., :3] * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 50
    speed = read_png(render_speed(run.trajectory, tmp_path / "speed.png"))
    assert drawn_fraction(speed) > 0.02


def test_speed_plot_needs_two_samples(tmp_path):
    world = load_world("shuttle-run")
    run = drive(world, JoystickDriver(DriveToGoalUser(world), world.chair), 0)
    with pytest.raises(SimError, match="two samples"):
        render_speed(run.trajectory, tmp_path / "speed.png")
