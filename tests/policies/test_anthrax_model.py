"""The anthrax model has the shape paper §3.1 and reference/anthrax.md describe.

All checks use exact values of deterministic controllers (and, for the coin-flip
declarer, a one-node stochastic one); none are hard-coded numbers.
"""

from __future__ import annotations

import numpy as np
import pytest

from paretochair.policies.fsc import FSCEvaluator, spec_for
from paretochair.policies.fsc_deterministic import DeterministicFSC, decode, deterministic_values
from paretochair.policies.mrpomdp import load_model

ANTHRAX = load_model("anthrax")
LIVES, ALARMS, HOURS = 0, 1, 2
DECLARE, REVIEW, STUDY, WAIT = (
    ANTHRAX.index("action", a) for a in ("declare", "review", "study", "wait")
)
SUSPICIOUS, QUIET = 0, 1


def _value(c: DeterministicFSC) -> np.ndarray:
    spec = spec_for(ANTHRAX, c.n_nodes)
    psi, eta = c.probabilities(spec)
    return FSCEvaluator(ANTHRAX, spec).batch_values(psi[None], eta[None])[0]


def _always(action: int) -> DeterministicFSC:
    return DeterministicFSC(actions=(action,), successors=((0, 0),))


def _coin_flip(p: float) -> np.ndarray:
    """Values of the one-node controller that declares with probability p, else waits."""
    spec = spec_for(ANTHRAX, 1)
    logits = np.array([np.log(p), -60.0, -60.0, np.log(1 - p), 0.0, 0.0])  # e^-60: never
    return FSCEvaluator(ANTHRAX, spec).values(logits)


@pytest.fixture(scope="module")
def three_nodes() -> tuple[np.ndarray, np.ndarray]:
    """Values (46656, 3) of every deterministic 3-node controller, and which use reviews."""
    values = deterministic_values(ANTHRAX, 3)
    actions, _ = decode(np.arange(values.shape[0]), 3, 4, 2)
    # a controller "uses reviews/studies" if any node does one (reachable or not: an
    # unreachable node changes nothing, and the hours show whether it is ever used)
    investigates = np.any((actions == REVIEW) | (actions == STUDY), axis=1) & (values[:, HOURS] > 0)
    return values, investigates


# Equal values reached through different chains differ by rounding (~1e-12 relative):
# ties are compared to 1e-9.


def test_always_declare_has_the_fewest_deaths_and_the_most_false_alarms(three_nodes):
    values, _ = three_nodes
    declare = _value(_always(DECLARE))
    assert declare[LIVES] > 0  # the first infected may not survive (paper §3.1)
    assert declare[LIVES] <= values[:, LIVES].min() * (1 + 1e-9)
    assert declare[ALARMS] >= values[:, ALARMS].max() * (1 - 1e-9)
    assert declare[HOURS] == 0


def test_waiting_only_has_no_false_alarms_no_hours_and_the_most_deaths(three_nodes):
    values, _ = three_nodes
    wait = _value(_always(WAIT))
    assert wait[ALARMS] == 0
    assert wait[HOURS] == 0
    assert wait[LIVES] >= values[:, LIVES].max() * (1 - 1e-9)


@pytest.mark.parametrize("p", [0.01, 0.05, 0.2, 0.5, 0.8, 0.95, 0.99])
def test_a_coin_flip_declarer_is_dominated_by_a_review_based_policy(three_nodes, p):
    # Declare with probability p each day, otherwise wait, whatever is observed. Any
    # policy that investigates spends hours the coin flip does not, so domination is in
    # loss of life and false alarms, the two axes of the paper's Fig. 3.
    values, investigates = three_nodes
    coin = _coin_flip(p)
    better = (values[:, LIVES] < coin[LIVES]) & (values[:, ALARMS] < coin[ALARMS])
    assert np.any(better & investigates)


@pytest.mark.parametrize("p", [0.05, 0.2, 0.5])
def test_a_coin_flip_declarer_is_dominated_outright_by_listening_to_the_detector(three_nodes, p):
    values, _ = three_nodes
    coin = _coin_flip(p)
    assert np.any(np.all(values <= coin, axis=1) & np.any(values < coin, axis=1))


def test_reviews_and_studies_trade_hours_for_false_alarms():
    # wait; on a suspicious day investigate; declare if the investigation confirms
    def confirm(action: int) -> DeterministicFSC:
        return DeterministicFSC(
            actions=(WAIT, action, DECLARE), successors=((1, 0), (2, 0), (0, 0))
        )

    spec = spec_for(ANTHRAX, 3)
    evaluator = FSCEvaluator(ANTHRAX, spec)
    days = 5000
    review = evaluator.expected_totals(confirm(REVIEW).to_genome(spec), days) / days
    study = evaluator.expected_totals(confirm(STUDY).to_genome(spec), days) / days
    # reference/anthrax.md: about 0.003 false alarms and 0.8 h a day for reviews ...
    assert 0.002 < review[ALARMS] < 0.004
    assert 0.6 < review[HOURS] < 1.0
    # ... and studies cut false alarms further for five times the hours
    assert study[ALARMS] < review[ALARMS] / 3
    assert study[HOURS] == pytest.approx(5 * review[HOURS], rel=0.05)
    # both far fewer false alarms than declaring on the detector alone
    alone = _value(DeterministicFSC(actions=(WAIT, DECLARE), successors=((1, 0), (1, 0))))
    with_review = _value(confirm(REVIEW))
    assert with_review[ALARMS] < alone[ALARMS] / 10
