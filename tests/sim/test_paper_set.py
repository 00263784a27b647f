"""The paper's formulation's Pareto set (``sets/shuttle-run-paper.json``), shipped beside
the default one for the report and the comparison with the paper (issue #15 G).

Issue D asked for at least 8 collision-free policies, the best with >= 10 laps and the
lowest-power one with <= 2 laps, evolved with a real budget for the shipped course. It
was the daemon's default until the deployable set (``sets/shuttle-run.json``) replaced
it: its frugal end drives a few legs and parks (issue #12).
"""

from __future__ import annotations

from importlib import resources

import numpy as np
import pytest

from paretochair.policies.rnn import RNNSpec
from paretochair.policies.setfile import check_compatible, read_set
from paretochair.sim.shuttle import chair_limits
from paretochair.sim.world import load_world

SET = resources.files("paretochair.sim").joinpath("sets/shuttle-run-paper.json")


@pytest.fixture(scope="module")
def shipped():
    return read_set(str(SET))


def test_it_is_for_the_shipped_course(shipped):
    world = load_world("shuttle-run")
    assert isinstance(shipped.spec, RNNSpec)
    check_compatible(shipped, world.control_period, chair_limits(world))
    assert shipped.provenance.problem == "shuttle-run"
    assert shipped.provenance.world_sha256 == world.sha256
    assert shipped.provenance.evaluations >= 250_000  # the paper's budget


def test_enough_collision_free_policies_spanning_the_trade_off(shipped):
    names = [o.name for o in shipped.objectives]
    laps, contacts, power = (
        shipped.values[:, names.index(n)] for n in ("laps", "contacts", "power")
    )
    ok = shipped.feasible & (contacts == 0)
    assert ok.sum() >= 8
    assert laps[ok].max() >= 10
    assert laps[ok][np.argmin(power[ok])] <= 2


def test_feasible_policies_were_contact_free_in_pymunk_too(shipped):
    cross = shipped.provenance.config["crosscheck"]
    assert cross["problem"]["backend"] == "pymunk"
    cross_values = np.array(cross["values"])
    contacts = [o.name for o in shipped.objectives].index("contacts")
    assert np.all(cross_values[shipped.feasible, contacts] == 0)
