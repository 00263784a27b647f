"""The Pareto set the daemon loads by default (``sets/shuttle-run.json``).

Issue #12 item 7: evolved in the deployable formulation (``shuttle-run-deployable``),
re-evaluated out of sample, cross-checked in pymunk raw and with the daemon's safety
envelope in the loop. These tests check what the file reports about itself, and re-run a
few of its policies in both backends from the file; the full release check is
``paretochair evolve shuttle-run-deployable --check sim/sets/shuttle-run.json`` (README).
The demo's test drives its presets through the daemon.
"""

from __future__ import annotations

import dataclasses
from importlib import resources

import numpy as np
import pytest

from paretochair.daemon.config import ModeSettings
from paretochair.policies.rnn import RNNSpec
from paretochair.policies.selector import NearestSelector
from paretochair.policies.setfile import check_compatible, read_set
from paretochair.sim.kernel import KernelBackend
from paretochair.sim.problem import DEPLOYABLE_NAME
from paretochair.sim.pymunk_backend import PymunkBackend
from paretochair.sim.shuttle import DEPLOYABLE, chair_limits
from paretochair.sim.world import load_world

SET = resources.files("paretochair.sim").joinpath("sets/shuttle-run.json")


@pytest.fixture(scope="module")
def shipped():
    return read_set(str(SET))


def test_it_is_the_deployable_set_for_the_shipped_course(shipped):
    world = load_world("shuttle-run-noisy")
    assert isinstance(shipped.spec, RNNSpec)
    check_compatible(shipped, world.control_period, chair_limits(world))
    assert shipped.provenance.problem == DEPLOYABLE_NAME
    assert shipped.provenance.world_sha256 == world.sha256
    assert [o.name for o in shipped.objectives] == ["laps", "power_per_lap"]
    assert [c.name for c in shipped.constraints] == ["no-goal", "contacts", "stopping"]
    assert shipped.provenance.config["problem"]["scenarios"] == 4


def test_values_come_with_their_spread_over_fresh_scenarios(shipped):
    assert shipped.trials is not None
    assert shipped.trials >= 32
    assert shipped.quantiles is not None
    assert shipped.violated is not None
    laps = shipped.objective_names.index("laps")
    q = shipped.quantiles[:, laps]
    assert np.all((q[:, 0] <= shipped.values[:, laps]) & (shipped.values[:, laps] <= q[:, 4]))
    # feasible: no contact (nor any other violation) in any re-evaluation trial
    np.testing.assert_array_equal(shipped.violated[shipped.feasible], 0)
    gap = shipped.provenance.config["out_of_sample"]
    assert gap["trials"] == shipped.trials


def test_enough_feasible_policies_spanning_the_trade_off(shipped):
    ok = shipped.feasible
    laps = shipped.values[:, shipped.objective_names.index("laps")]
    ppl = shipped.values[:, shipped.objective_names.index("power_per_lap")]
    # the final set keeps no two policies closer than two standard errors (ε-Pareto), so
    # it is small; the config's three presets each find a policy of their own
    assert ok.sum() >= 3
    picks = {NearestSelector().select(shipped, p.target).index for p in ModeSettings().presets}
    assert len(picks) == 3
    assert laps[ok].max() >= 1.4 * laps[ok].min()
    # along the front: more laps cost more power per lap
    order = np.argsort(laps[ok])
    assert ppl[ok][order[-1]] > ppl[ok][order[0]]


def test_feasible_policies_were_contact_free_in_pymunk_raw_and_as_deployed(shipped):
    cross = shipped.provenance.config["crosscheck"]
    assert cross["raw"]["problem"]["backend"] == "pymunk"
    assert cross["as_deployed"]["problem"]["command_filter"] == "EnvelopeFilter"
    contacts = [c.name for c in shipped.constraints].index("contacts")
    for check in ("raw", "as_deployed"):
        violations = np.array(cross[check]["violations"])
        assert np.all(violations[shipped.feasible, :, contacts] == 0), check


def test_a_few_shipped_policies_agree_in_both_backends_from_the_file(shipped):
    """The slowest, a middle and the fastest feasible policy, 2400 steps on a shared
    scenario: contact-free in both backends, legs within one."""
    world = load_world("shuttle-run-noisy")
    laps = shipped.values[:, shipped.objective_names.index("laps")]
    rows = np.flatnonzero(shipped.feasible)
    rows = rows[np.argsort(laps[rows])]
    pick = rows[[0, len(rows) // 2, -1]]
    rules = dataclasses.replace(DEPLOYABLE, steps=2400)
    seeds = np.array(shipped.provenance.config["crosscheck"]["seeds"][:1] * 3, dtype=np.uint64)
    kernel = KernelBackend().run(world, shipped.spec, shipped.params[pick], rules, seeds)
    pm = PymunkBackend().run(world, shipped.spec, shipped.params[pick], rules, seeds)
    np.testing.assert_array_equal(kernel.contact_steps, 0)
    np.testing.assert_array_equal(pm.contact_steps, 0)
    assert np.all(np.abs(kernel.laps - pm.laps) <= 1)
    assert kernel.laps.max() >= 1
