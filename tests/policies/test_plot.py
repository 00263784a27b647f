"""The front plot (policies/plot.py); the CLI tests check the picture itself."""

from __future__ import annotations

from dataclasses import replace
from importlib import resources

import numpy as np
import pytest

from paretochair.policies.errors import PolicyError, SelectionError
from paretochair.policies.objectives import Constraint
from paretochair.policies.plot import choose_axes, informative_objectives, plot_front
from paretochair.policies.setfile import read_set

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


# ------------------------------------------------------------------ default axes


def _with_values(pset, column: int, values):
    new = pset.values.copy()
    new[:, column] = values
    return replace(pset, values=new)


def test_default_axes_are_the_first_two_objectives_that_vary():
    pset = shuttle_set(n=6)  # laps, power, speed, all varying
    assert informative_objectives(pset) == [0, 1, 2]
    assert choose_axes(pset) == (0, 1, 2)


def test_an_objective_constant_over_the_feasible_policies_is_no_default_axis():
    pset = _with_values(shuttle_set(n=6), 1, 7.0)  # power the same for every policy
    assert informative_objectives(pset) == [0, 2, 1]
    assert choose_axes(pset) == (0, 2, None)  # and no marker size that says nothing
    infeasible = pset.violations.copy()
    infeasible[0] = 1.0
    varied_only_there = _with_values(replace(pset, violations=infeasible), 1, [9, 7, 7, 7, 7, 7])
    assert informative_objectives(varied_only_there)[:2] == [0, 2]  # the feasible ones decide


def test_an_objective_that_is_also_a_constraint_is_no_default_axis():
    pset = shuttle_set(n=6)
    named = replace(pset, constraints=(Constraint("power", "budget exceeded"),))
    assert informative_objectives(named) == [0, 2, 1]


def test_given_axes_win_and_the_defaults_fill_in_around_them():
    pset = shuttle_set(n=6)
    assert choose_axes(pset, y="laps") == (1, 0, 2)
    assert choose_axes(pset, x="speed", size="") == (2, 0, None)


def test_the_paper_set_is_drawn_as_laps_against_power():
    shipped = read_set(
        str(resources.files("paretochair.sim").joinpath("sets/shuttle-run-paper.json"))
    )
    names = shipped.objective_names
    x, y, size = choose_axes(shipped)
    assert (names[x], names[y], size) == ("laps", "power", None)  # contacts: 0 for all
