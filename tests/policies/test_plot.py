"""The front plot (policies/plot.py); the CLI tests check the picture itself."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from paretochair.policies.errors import PolicyError, SelectionError
from paretochair.policies.plot import plot_front

from .setgen import fsc_set, shuttle_set


def test_fsc_front_without_constraints_or_size(tmp_path):
    out = tmp_path / "fsc.png"
    plot_front(fsc_set(n=6), out, size="", preference={"loss_of_life": 1.0}, title="anthrax")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_all_infeasible_set_still_draws(tmp_path):
    pset = shuttle_set(n=5)
    pset = replace(pset, violations=np.ones((5, 1)))
    plot_front(pset, tmp_path / "bad.png", preference={"laps": 1.0})  # no pick to ring
    assert (tmp_path / "bad.png").stat().st_size > 1000


def test_bad_axes_are_refused(tmp_path):
    pset = shuttle_set(n=4)
    with pytest.raises(SelectionError, match="same objective 'laps'"):
        plot_front(pset, tmp_path / "a.png", x="laps", y="laps")
    with pytest.raises(SelectionError, match="size objective 'power' is already on an axis"):
        plot_front(pset, tmp_path / "a.png", size="power")
    with pytest.raises(SelectionError, match="--size: no objective named 'mass'"):
        plot_front(pset, tmp_path / "a.png", size="mass")
    one = replace(
        pset,
        objectives=pset.objectives[:1],
        values=pset.values[:, :1],
        spread=pset.spread[:, :1],
    )
    with pytest.raises(SelectionError, match="at least two objectives"):
        plot_front(one, tmp_path / "a.png")
    with pytest.raises(SelectionError, match="unknown objective"):
        plot_front(pset, tmp_path / "a.png", preference={"mass": 0.5})
    assert not (tmp_path / "a.png").exists()


def test_unwritable_output_is_a_policy_error(tmp_path):
    with pytest.raises(PolicyError, match="cannot write the plot"):
        plot_front(shuttle_set(n=3), tmp_path / "missing" / "front.png")
