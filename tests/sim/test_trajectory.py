"""Trajectory CSV files: exact round trips, and errors that name the file and line."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from paretochair.sim.trajectory import COLUMNS, Trajectory, TrajectoryError, load_trajectory

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@st.composite
def trajectories(draw: st.DrawFn) -> Trajectory:
    n = draw(st.integers(min_value=1, max_value=30))
    column = arrays(np.float64, n, elements=finite)
    return Trajectory(
        t=draw(column),
        x=draw(column),
        y=draw(column),
        theta=draw(column),
        v=draw(column),
        omega=draw(column),
        contact=draw(arrays(np.bool_, n)),
        lap=draw(arrays(np.int64, n, elements=st.integers(0, 10_000))),
        world=draw(
            st.text(st.characters(blacklist_categories=("Cs", "Cc", "Zl", "Zp")), max_size=20)
        ).strip(),
        world_sha256=draw(st.sampled_from(["", "ab" * 32])),
        control_period=draw(st.floats(min_value=1e-4, max_value=1.0)),
    )


@settings(max_examples=40, deadline=None)
@given(traj=trajectories())
def test_round_trip_is_exact(tmp_path_factory, traj):
    path = tmp_path_factory.mktemp("traj") / "t.csv"
    back = load_trajectory(traj.save(path))
    for name in COLUMNS:
        np.testing.assert_array_equal(getattr(back, name), getattr(traj, name))
    assert back.world == traj.world
    assert back.world_sha256 == traj.world_sha256
    assert back.control_period == traj.control_period


def small() -> Trajectory:
    z = np.zeros(3)
    return Trajectory(z, z, z, z, z, z, np.zeros(3, bool), np.zeros(3, np.int64), "w", "", 0.05)


@pytest.mark.parametrize(
    ("edit", "line", "reason"),
    [
        (lambda lines: ["# something else", *lines[1:]], 1, "not a paretochair trajectory"),
        (lambda lines: [*lines[:4], "t,x,y", *lines[5:]], 5, "expected the header"),
        (lambda lines: [*lines[:6], "0,1,2", *lines[7:]], 7, "expected 8 values"),
        (lambda lines: [*lines[:6], "0,1,2,3,4,5,6,x", *lines[7:]], 7, "could not convert"),
        (lambda lines: [*lines[:6], "0,1,2,3,4,5,6,nan", *lines[7:]], 7, "finite"),
    ],
)
def test_bad_files_are_refused_naming_file_and_line(tmp_path, edit, line, reason):
    path = small().save(tmp_path / "t.csv")
    lines = path.read_text().splitlines()
    path.write_text("\n".join(edit(lines)) + "\n")
    with pytest.raises(TrajectoryError) as info:
        load_trajectory(path)
    assert str(info.value).startswith(f"{path}: line {line}:")
    assert reason in str(info.value)


def test_missing_file_is_a_trajectory_error(tmp_path):
    with pytest.raises(TrajectoryError, match="cannot read"):
        load_trajectory(tmp_path / "absent.csv")


def test_columns_must_have_one_length():
    z = np.zeros(3)
    with pytest.raises(TrajectoryError, match="'x'"):
        Trajectory(z, np.zeros(2), z, z, z, z, np.zeros(3, bool), np.zeros(3, np.int64))


def test_a_multi_line_world_name_is_refused(tmp_path):
    z = np.zeros(1)
    traj = Trajectory(z, z, z, z, z, z, np.zeros(1, bool), np.zeros(1, np.int64), "a\nb")
    with pytest.raises(TrajectoryError, match="one line"):
        traj.save(tmp_path / "t.csv")
    assert not list(tmp_path.iterdir())  # nothing half-written
