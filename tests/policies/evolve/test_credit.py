"""Probability matching: the floor, the rewards, and a useless operator falling to p_min."""

from __future__ import annotations

import numpy as np
import pytest

from paretochair.policies.errors import EvolutionError
from paretochair.policies.evolve.credit import OperatorCredit, ProbabilityMatching
from paretochair.policies.evolve.engine import NSGA2LS, EngineSettings
from paretochair.policies.evolve.operators import SimulatedBinaryCrossover
from paretochair.policies.evolve.testproblems import ZDT1
from paretochair.policies.evolve.worker import WorkerContext, execute

from .toys import DoNothing


def test_probabilities_are_uniform_until_a_reward_then_matched_with_a_floor():
    credit = OperatorCredit(ProbabilityMatching(p_min=0.1, rate=0.5), 3)
    np.testing.assert_allclose(credit.probabilities(), [1 / 3] * 3)
    reward = credit.update(0, benefit=0.2, cost=4)
    assert reward == pytest.approx(0.05)
    np.testing.assert_allclose(credit.probabilities(), [0.8, 0.1, 0.1])
    credit.update(1, benefit=0.05, cost=1)  # reward 0.05, quality 0.025 (same as op 0)
    np.testing.assert_allclose(credit.probabilities(), [0.45, 0.45, 0.1])
    assert credit.uses.tolist() == [1, 1, 0]
    assert credit.cost.tolist() == [4, 1, 0]


def test_a_floor_the_operators_cannot_share_is_refused():
    with pytest.raises(EvolutionError, match="too large"):
        OperatorCredit(ProbabilityMatching(p_min=0.34), 3)
    with pytest.raises(EvolutionError):
        ProbabilityMatching(rate=0.0)


def test_an_injected_do_nothing_operator_falls_to_p_min():
    problem = ZDT1(n_var=10)
    settings = EngineSettings(population=40, window=4, credit=ProbabilityMatching(p_min=0.05))
    engine = NSGA2LS(
        problem,
        [SimulatedBinaryCrossover(), DoNothing()],
        np.array([1.1, 1.1]),
        settings=settings,
        seed=11,
    )
    context = WorkerContext(problem, {})
    initial = engine.initial_offspring()
    engine.tell_initial(initial, execute(context, initial))
    nothing_share = []
    while engine.integrated < 1500:
        while engine.can_ask():
            engine.ask()
        oldest = engine.in_flight[0]
        engine.tell(oldest, execute(context, [oldest])[0])
        nothing_share.append(engine.shares[1])
    assert engine.credit.uses[1] > 20  # it was tried, and kept being tried at the floor
    assert engine.credit.benefit[1] == 0.0
    assert nothing_share[-1] == pytest.approx(0.05)
    assert engine.shares[0] == pytest.approx(0.95)
