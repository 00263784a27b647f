"""The Pareto set on the chair: every policy stepped at the set's period, one selected.

A :class:`PolicyRunner` owns a :class:`~paretochair.policies.bank.PolicyBank` with every
policy of the set and steps it at the set's control period (50 ms for the shipped set)
from the command ticks: step n is due at ``n·period`` and runs in the first tick at or
after that time, with the newest trusted ranges in the set's observation layout. Every
policy steps every time, whichever drives, so a switch is bumpless (paper §4.4). The
active policy's output is held between steps.

A preference (the target in force) maps to the active policy through the selector. A
new preference takes effect at the first policy step after the dwell since the last
switch (``policy_dwell``); until then the old one stays in force.

:func:`check_set` refuses, before anything drives, a set this chair cannot honour: not
an RNN set, another control period or chair limits than this chair's, an input layout
that is not this laser's segments, a period shorter than the command tick, presets that
do not name the set's objectives, or clinician limits written for another set.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ..policies.bank import PolicyBank
from ..policies.errors import ParetoSetError, SelectionError
from ..policies.paretoset import ChairLimits, ParetoSet
from ..policies.rnn import RNNSpec
from ..policies.selector import Selector, validate_preference
from ..policies.setfile import check_compatible
from .config import DaemonConfig
from .inputs import PreferenceRequest, RangeIn
from .limits import ClinicianLimits

Target = tuple[tuple[str, float], ...]


def as_target(preference: Mapping[str, float]) -> Target:
    """A preference as the sorted tuple the runner and the recorder keep."""
    return tuple(sorted((str(k), float(v)) for k, v in preference.items()))


def chair_limits(config: DaemonConfig) -> ChairLimits:
    """The chair's kinematic limits in the form a Pareto set states them."""
    chair = config.chair
    return ChairLimits(
        v_max=chair.v_max,
        omega_max=chair.omega_max,
        accel_max=chair.accel_max,
        alpha_max=chair.alpha_max,
    )


def check_set(
    pset: ParetoSet,
    config: DaemonConfig,
    limits: ClinicianLimits,
    set_id: str,
    command_period: float,
) -> None:
    """Refuse a set this chair cannot honour (see the module docstring).

    Raises:
        ParetoSetError: naming what does not fit.
    """
    if not isinstance(pset.spec, RNNSpec):
        raise ParetoSetError("the chair drives RNN policies; this set holds FSC policies")
    check_compatible(pset, pset.control_period or 0.0, chair_limits(config))
    period = pset.control_period
    if period is None or period < command_period - 1e-12:
        raise ParetoSetError(
            f"the set's control period {period} s is shorter than the command period "
            f"{command_period} s"
        )
    laser = config.chair.laser
    want = [f"range_{i}" for i in range(laser.segments)]
    names = [i.name for i in pset.spec.inputs]
    if names != want:
        raise ParetoSetError(f"the set's policies read {names}; this chair's laser gives {want}")
    for spec in pset.spec.inputs:
        if not math.isclose(spec.full_scale, laser.range, rel_tol=1e-9):
            raise ParetoSetError(
                f"input {spec.name} is scaled for a {spec.full_scale} m laser; this chair's "
                f"reads up to {laser.range} m"
            )
    outputs = [o.name for o in pset.spec.outputs]
    if outputs != ["v", "omega"]:
        raise ParetoSetError(f"the set's policies output {outputs}, not ['v', 'omega']")
    refusal = limits.set_refusal(set_id, len(pset))
    if refusal is not None:
        raise ParetoSetError(refusal)
    objectives = set(pset.objective_names)
    for preset in config.modes.presets:
        if set(preset.target) != objectives:
            raise ParetoSetError(
                f"preset {preset.name!r} names {sorted(preset.target)}; the set's objectives "
                f"are {sorted(objectives)}"
            )
    if not np.any(pset.feasible):
        raise ParetoSetError("no policy of the set satisfies its constraints")


@dataclass(frozen=True, slots=True)
class Applied:
    """What became of a preference request at a policy step."""

    request: PreferenceRequest
    """The request."""
    accepted: bool
    """It is in force now."""
    reason: str | None
    """Why it was refused (the set changed, or its pick is excluded)."""


class PolicyRunner:
    """See the module docstring.

    Args:
        pset: A set :func:`check_set` accepted.
        set_id: Its SHA-256.
        selector: The preference rule.
        limits: The clinician's limits (excluded policies are never selected).
        dwell: Shortest time between two switches, s.
        target: The preference in force at start.
    """

    def __init__(
        self,
        pset: ParetoSet,
        set_id: str,
        selector: Selector,
        limits: ClinicianLimits,
        dwell: float,
        target: Mapping[str, float],
    ) -> None:
        if not isinstance(pset.spec, RNNSpec) or pset.control_period is None:
            raise ParetoSetError("the policy runner needs an RNN set with a control period")
        self.pset = pset
        self.set_id = set_id
        self.period = pset.control_period
        self._spec: RNNSpec = pset.spec
        self._selector = selector
        self._limits = limits
        self._dwell = dwell
        self._bank = PolicyBank(pset.spec, pset.params)
        self._low = np.array([o.low for o in pset.spec.outputs])
        self._high = np.array([o.high for o in pset.spec.outputs])
        first = self.select(target)
        if isinstance(first, str):
            raise ParetoSetError(f"the initial preference cannot drive: {first}")
        self.active = first
        self.target: Target = as_target(target)
        self._pending: PreferenceRequest | None = None
        self._next = 0
        self._last_switch: float | None = None
        self.output = (0.0, 0.0)
        """The active policy's (v, ω) from the last step."""
        self.output_ok = True
        """The last output was finite and within the policy's caps."""

    def select(self, target: Mapping[str, float]) -> int | str:
        """The index the selector picks for ``target``, or why it cannot be used."""
        try:
            chosen = self._selector.select(self.pset, validate_preference(self.pset, target))
        except SelectionError as err:
            return str(err)
        refusal = self._limits.policy_refusal(self.set_id, chosen.index)
        return chosen.index if refusal is None else refusal

    def select_refusal(self, index: int) -> str | None:
        """Why policy ``index`` may not drive under the clinician's limits (None: it may)."""
        return self._limits.policy_refusal(self.set_id, index)

    def queue(self, request: PreferenceRequest) -> None:
        """Make ``request`` the next preference (a newer one replaces an older pending one)."""
        self._pending = request

    @property
    def pending(self) -> PreferenceRequest | None:
        """The preference waiting for the next policy step after the dwell."""
        return self._pending

    def due(self, now: float) -> bool:
        """A policy step is due at ``now``."""
        return now >= self._next * self.period - 1e-9

    def step(self, now: float, ranges: tuple[RangeIn | None, ...]) -> tuple[Applied | None, bool]:
        """Run the step due at ``now``: apply a pending preference, step every policy.

        Returns:
            What became of the pending preference (None: none was applied), and whether
            the active policy changed.
        """
        self._next = math.floor(now / self.period + 1e-9) + 1
        applied, switched = self._apply_pending(now)
        obs = np.array([0.0 if r is None or not r.valid else r.distance for r in ranges])
        actions = self._bank.step(obs)
        act = actions[self.active]
        v, w = float(act[0]), float(act[1])
        tol = 1e-9 * (1.0 + np.abs(self._high))
        inside = (act >= self._low - tol).all() and (act <= self._high + tol).all()
        self.output_ok = bool(np.isfinite(act).all() and inside)
        self.output = (v, w) if self.output_ok else (math.nan, math.nan)
        return applied, switched

    def _apply_pending(self, now: float) -> tuple[Applied | None, bool]:
        request = self._pending
        if request is None:
            return None, False
        if self._last_switch is not None and now - self._last_switch < self._dwell - 1e-9:
            return None, False
        self._pending = None
        chosen = self.select(dict(request.target))
        if isinstance(chosen, str):
            return Applied(request, False, chosen), False
        switched = chosen != self.active
        if switched:
            self.active = chosen
            self._last_switch = now
        self.target = request.target
        return Applied(request, True, None), switched
