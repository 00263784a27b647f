"""The daemon's control port: how remote and local requests enter, how status leaves.

:class:`DaemonPort` implements :class:`~paretochair.daemon.contract.ControlPort`. Callers
(the Zenoh subscribers, the demo's scripted preference changes) run in their own
threads: a request is checked at once against the Pareto set in force and the clinician's
limits, and either refused with a reason or queued for the control loop, which applies
it at its next tick (a preference at the next policy step after the dwell). Nothing here
waits for the loop, and the loop never waits for a caller.

Threads, by construction: the callers and the loop share no lock. The loop publishes
a frozen :class:`PortView` (the mode in force and the newest status) with one reference
assignment per tick, which callers only read; callers only append notes (a request's
fate, a refused message, a shed count) to a ``collections.deque`` (``append`` and
``popleft`` are atomic), which the loop drains at its next tick and folds into the
status: it is the only writer of every counter. The one lock left, the *gate* between a
preference's check and its queueing, is taken by callers only; the loop merely tries it
(``blocking=False``) for a set swap and tries again at the next tick. A caller
descheduled anywhere — holding whatever it can hold — therefore never delays a tick.

The loop hands every tick to :meth:`DaemonPort.observe`. A new
:class:`~paretochair.daemon.contract.StatusPayload` is built when something a user cares
about changed (mode, policy, target, stops, faults, the last request, ...) or at least
every ``status_interval`` seconds of wall time, and handed to the ``on_status``
callbacks. The audit sink gets every request and its fate, every mode, latch and policy
change, and every change of the stop reasons.
"""

from __future__ import annotations

import logging
import math
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from ..drivers.messages import Mode
from ..policies.selector import normalised_front
from .contract import (
    BatteryStatus,
    LastRequest,
    ModePayload,
    ObjectiveInfo,
    PoliciesReply,
    PolicyInfo,
    PreferencePayload,
    Rejected,
    RequestOutcome,
    StatusPayload,
)
from .inputs import ModeRequest, PreferenceRequest
from .loop import RequestQueue, TickReport
from .modes import AUTHORITY
from .policy_runner import PolicyRunner

log = logging.getLogger(__name__)

#: Wall seconds between two status publications when nothing changes (>= 2 Hz).
STATUS_INTERVAL = 0.4


class AuditSink(Protocol):
    """Where audit events go (the audit log, :class:`~.audit.AuditLog`; a no-op without one)."""

    def record(self, event: str, /, **fields: Any) -> object:
        """Record one event; never blocks long, never raises (what it returns is ignored)."""
        ...


class NoAudit:
    """An audit sink that keeps nothing."""

    def record(self, event: str, /, **fields: Any) -> None:
        """Drop the event."""


StatusCallback = Callable[[StatusPayload], None]


@dataclass(frozen=True)
class PortView:
    """What the control loop shows its callers, replaced (never changed) once per tick."""

    mode: Mode
    """The mode in force (a mode request is checked against it)."""
    status: StatusPayload | None
    """The newest status (None before the first tick)."""


@dataclass(frozen=True)
class _Note:
    """A caller's news for the loop: the fate of a request, a refusal, messages shed."""

    last_request: LastRequest | None = None
    """A request decided by the caller (the new ``last_request``)."""
    rejected: Rejected | None = None
    """A refusal (counted in ``rejected``, the new ``last_rejected``)."""
    shed: int = 0
    """Messages dropped by rate limiting."""


class DaemonPort:
    """See the module docstring.

    Args:
        chair_id: This chair's name.
        requests: The queue the control loop drains.
        runner: Returns the Pareto set in force (None: manual only).
        selector: Name of the selection rule (:attr:`selector`; a reload may change it).
        audit: Where audit events go.
        status_interval: Wall seconds between unchanged status publications.
        refuse_requests: Refuse every preference and mode request with this reason (the
            manual-only fallback); None accepts them as usual.
        extra_faults: Faults the tick cannot know (the Zenoh link's, the audit log's),
            added to the status's ``faults``; called once per tick, must be quick.
    """

    def __init__(
        self,
        chair_id: str,
        requests: RequestQueue,
        runner: Callable[[], PolicyRunner | None],
        selector: str,
        audit: AuditSink | None = None,
        *,
        status_interval: float = STATUS_INTERVAL,
        wall: Callable[[], float] = time.monotonic,
        refuse_requests: str | None = None,
        extra_faults: Callable[[], tuple[str, ...]] | None = None,
    ) -> None:
        self.chair_id = chair_id
        self.boot_id = uuid.uuid4().hex
        self._requests = requests
        self._runner = runner
        self.selector = selector
        """The selection rule's name, as the ``policies`` reply gives it."""
        self._refusal = refuse_requests
        self._extra_faults = extra_faults if extra_faults is not None else _no_faults
        # Held from a preference's check against the set in force until it is queued, and
        # by a set swap (swap_set): no preference checked against one set reaches another.
        self._gate = threading.Lock()
        self._audit = audit if audit is not None else NoAudit()
        self._interval = status_interval
        self._wall = wall
        # Callers append, the loop pops: no lock (deque's append and popleft are atomic).
        # Unbounded, but fed at most at the link's per-key rate (its mailbox) and drained
        # every tick.
        self._notes: deque[_Note] = deque()
        self._view = PortView(Mode.MANUAL, None)
        self._registering = threading.Lock()  # on_status callers only, never the loop
        self._callbacks: tuple[StatusCallback, ...] = ()
        # Written by the loop only (observe, swap_set):
        self._rejected = 0
        self._shed = 0
        self._last_rejected: Rejected | None = None
        self._last_request: LastRequest | None = None
        self._seq = 0
        self._key: tuple[object, ...] | None = None
        self._next_publish = 0.0
        self._t0: float | None = None
        self._stops: tuple[str, ...] = ()

    # ------------------------------------------------------------------ requests

    def request_preference(
        self, user: str, payload: PreferencePayload, origin: str
    ) -> RequestOutcome:
        """Check a preference against the set in force; queue it if acceptable."""
        reason = self._refusal
        if reason is None:
            with self._gate:
                reason = self._check_preference(payload)
                if reason is None and not self._requests.put(
                    PreferenceRequest(
                        user=user,
                        request_id=payload.request_id,
                        target=tuple(sorted(payload.target.items())),
                        origin=origin,
                    )
                ):
                    reason = "too many requests waiting for the control loop"
        return self._decided(
            "preference", user, payload.request_id, origin, reason, target=payload.target
        )

    def request_mode(self, user: str, payload: ModePayload, origin: str) -> RequestOutcome:
        """Queue a mode request if it lowers authority; refuse it otherwise."""
        wanted = Mode(payload.mode)
        current = self._view.mode
        reason = self._refusal
        if reason is None and AUTHORITY[wanted] >= AUTHORITY[current]:
            reason = (
                f"mode {wanted} does not lower authority below {current}: authority is "
                "raised only at the chair"
            )
        if reason is None and not self._requests.put(
            ModeRequest(user=user, request_id=payload.request_id, mode=str(wanted), origin=origin)
        ):
            reason = "too many requests waiting for the control loop"
        return self._decided("mode", user, payload.request_id, origin, reason, mode=str(wanted))

    def _check_preference(self, payload: PreferencePayload) -> str | None:
        runner = self._runner()
        if runner is None:
            return "no Pareto set is loaded: the chair drives in manual only"
        if payload.set_id is not None and payload.set_id != runner.set_id:
            return (
                f"set_id {payload.set_id[:12]}... is not the loaded set "
                f"({runner.set_id[:12]}...): fetch policies again"
            )
        mismatch = objective_mismatch(runner, payload.target)
        if mismatch is not None:
            return mismatch
        chosen = runner.select(payload.target)
        return chosen if isinstance(chosen, str) else None

    def _decided(
        self,
        kind: str,
        user: str,
        request_id: str,
        origin: str,
        reason: str | None,
        **fields: Any,
    ) -> RequestOutcome:
        accepted = reason is None
        self._notes.append(
            _Note(
                last_request=LastRequest(
                    kind=kind,  # type: ignore[arg-type]
                    user=user,
                    request_id=request_id,
                    accepted=accepted,
                    reason=reason,
                ),
                rejected=None if accepted else Rejected(key=f"{kind}/{user}", reason=reason or ""),
            )
        )
        self._audit.record(
            f"{kind}_request",
            user=user,
            request_id=request_id,
            origin=origin,
            accepted=accepted,
            reason=reason,
            **fields,
        )
        return RequestOutcome(accepted, reason)

    def record_rejected(self, key: str, reason: str) -> None:
        """Count a message refused before it reached the port (in the status from the
        next tick on)."""
        self._notes.append(_Note(rejected=Rejected(key=key, reason=reason)))
        self._audit.record("rejected_message", key=key, reason=reason)

    def record_shed(self, count: int) -> None:
        """Count messages dropped by rate limiting (in the status from the next tick on)."""
        self._notes.append(_Note(shed=count))

    def reload_refused(self, reason: str) -> None:
        """Show a refused reload in the status: ``last_rejected`` ``{"key": "reload", ...}``,
        counted in ``rejected`` (the caller audits the reload itself)."""
        self._notes.append(_Note(rejected=Rejected(key="reload", reason=reason)))

    # ------------------------------------------------------------------ set swap

    def swap_set(self, swap: Callable[[], PreferenceRequest | None], reason: str) -> bool:
        """Swap the set in force, from the control loop between two ticks, never waiting.

        ``swap`` replaces the set and returns the old set's pending preference, if any.
        It runs while no preference is between its check and its queueing (else this
        returns False at once: try again at the next tick). Then every preference checked
        against the old set and not yet in force — the old set's pending one and those
        still queued — is refused with ``reason``; queued mode requests stay queued.

        Returns:
            True when swapped.
        """
        if not self._gate.acquire(blocking=False):
            return False
        try:
            pending = swap()
            stale = [] if pending is None else [pending]
            for request in self._requests.drain():
                if isinstance(request, PreferenceRequest):
                    stale.append(request)
                else:
                    self._requests.put(request)
        finally:
            self._gate.release()
        for request in stale:
            # the loop's own state: swap_set runs in the loop
            self._last_request = LastRequest(
                kind="preference",
                user=request.user,
                request_id=request.request_id,
                accepted=False,
                reason=reason,
            )
            self._audit.record(
                "preference_applied",
                user=request.user,
                request_id=request.request_id,
                accepted=False,
                reason=reason,
            )
        return True

    # ------------------------------------------------------------------ status

    def on_status(self, callback: StatusCallback) -> None:
        """Call ``callback`` with every new status (from the loop's thread)."""
        with self._registering:
            self._callbacks = (*self._callbacks, callback)

    def status(self) -> StatusPayload:
        """The newest status.

        Raises:
            RuntimeError: before the first tick.
        """
        status = self._view.status
        if status is None:
            raise RuntimeError("the control loop has not ticked yet")
        return status

    @property
    def view(self) -> PortView:
        """What the loop published at its latest tick (read without waiting)."""
        return self._view

    def observe(self, report: TickReport) -> None:
        """Fold one tick and the callers' notes into the status; publish it when it
        changed or is due. Takes no lock and waits for nothing."""
        d = report.decision
        if self._t0 is None:
            self._t0 = d.now
        extra = self._extra_faults()
        set_id = self._runner_id()
        self._take_notes()
        for outcome in d.outcomes:
            self._last_request = LastRequest(
                kind=outcome.kind,  # type: ignore[arg-type]
                user=outcome.user,
                request_id=outcome.request_id,
                accepted=outcome.accepted,
                reason=outcome.reason,
            )
            if not outcome.accepted:
                self._rejected += 1
                self._last_rejected = Rejected(
                    key=f"{outcome.kind}/{outcome.user}", reason=outcome.reason or ""
                )
        key = (
            d.mode,
            d.policy,
            d.target,
            d.stops,
            d.limited_by,
            d.faults,
            extra,
            set_id,
            d.latched,
            self._last_request,
            self._rejected,
            self._last_rejected,
        )
        self._audit_tick(report)
        wall = self._wall()
        if key == self._key and wall < self._next_publish:
            return  # the mode is in the key: the view is still right
        self._key = key
        self._next_publish = wall + self._interval
        status = self._build(report, extra)
        self._view = PortView(d.mode, status)  # one reference: what callers read
        for callback in self._callbacks:
            try:
                callback(status)
            except Exception:
                log.exception("a status callback failed")

    def _take_notes(self) -> None:
        """Fold the callers' notes in, oldest first (the loop's thread)."""
        notes = self._notes
        while notes:
            note = notes.popleft()  # only the loop pops: never empty here
            if note.last_request is not None:
                self._last_request = note.last_request
            if note.rejected is not None:
                self._rejected += 1
                self._last_rejected = note.rejected
            self._shed += note.shed

    def _audit_tick(self, report: TickReport) -> None:
        d = report.decision
        for event in d.events:
            self._audit.record("change", what=event, time=d.now)
        for outcome in d.outcomes:
            self._audit.record(
                f"{outcome.kind}_applied",
                user=outcome.user,
                request_id=outcome.request_id,
                accepted=outcome.accepted,
                reason=outcome.reason,
                time=d.now,
            )
        stops = tuple(str(s) for s in d.stops)
        if stops != self._stops:
            self._audit.record(
                "stop" if stops else "drive",
                stop_reasons=list(stops),
                stop_reason=stops[0] if stops else None,
                previous=list(self._stops),
                time=d.now,
            )
            self._stops = stops

    def _runner_id(self) -> str | None:
        runner = self._runner()
        return None if runner is None else runner.set_id

    def _build(self, report: TickReport, extra: tuple[str, ...] = ()) -> StatusPayload:
        d, inp = report.decision, report.inputs
        runner = self._runner()
        battery = inp.battery
        self._seq += 1
        seq = self._seq
        last_request, rejected, shed = self._last_request, self._rejected, self._shed
        last_rejected = self._last_rejected
        return StatusPayload(
            chair_id=self.chair_id,
            seq=seq,
            boot_id=self.boot_id,
            time=d.now - (d.now if self._t0 is None else self._t0),
            set_id=None if runner is None else runner.set_id,
            mode=str(d.mode),  # type: ignore[arg-type]
            policy=d.policy,
            target=None if d.target is None else dict(d.target),
            last_request=last_request,
            v=_finite(d.command.v),
            omega=_finite(d.command.omega),
            stop_reason=None if d.stop_reason is None else str(d.stop_reason),
            stop_reasons=[str(s) for s in d.stops],
            limited_by=d.limited_by,
            faults=sorted({*d.faults, *extra}),
            battery=BatteryStatus(
                percent=None if battery is None else battery.percent,
                charging=None if battery is None else battery.charging,
                fresh="battery_stale" not in d.faults and battery is not None,
                low="battery_low" in d.faults,
            ),
            rejected=rejected,
            shed=shed,
            last_rejected=last_rejected,
            ticks=report.ticks,
            deadline_misses=report.deadline_misses,
        )

    # ------------------------------------------------------------------ policies

    def policies(self, target: Mapping[str, float] | None = None) -> PoliciesReply | None:
        """The loaded set for the queryable (None: no set loaded).

        Raises:
            ValueError: ``target`` cannot be served (the message says why).
        """
        runner = self._runner()
        if runner is None:
            return None
        pset = runner.pset
        front = normalised_front(pset)
        rows = {int(i): row for i, row in zip(front.indices, front.values, strict=True)}
        feasible = pset.feasible
        infos = []
        for i in range(len(pset)):
            refusal = None if feasible[i] else "infeasible (violates a constraint)"
            if refusal is None:
                refusal = runner.select_refusal(i)
            infos.append(
                PolicyInfo(
                    index=i,
                    values=dict(zip(pset.objective_names, map(float, pset.values[i]), strict=True)),
                    normalised=None
                    if i not in rows
                    else dict(zip(pset.objective_names, map(float, rows[i]), strict=True)),
                    selectable=refusal is None,
                    reason=refusal,
                )
            )
        selected = None
        if target is not None:
            # the same checks as a preference request: the answer is what it would get
            mismatch = objective_mismatch(runner, target)
            if mismatch is not None:
                raise ValueError(mismatch)
            chosen = runner.select(target)
            if isinstance(chosen, str):
                raise ValueError(chosen)
            selected = chosen
        return PoliciesReply(
            set_id=runner.set_id,
            objectives=[
                ObjectiveInfo(name=o.name, sense=o.sense, unit=o.unit) for o in pset.objectives
            ],
            policies=infos,
            selector=self.selector,
            selected=selected,
        )


def _no_faults() -> tuple[str, ...]:
    return ()


def _finite(x: float) -> float:
    return x if math.isfinite(x) else 0.0


def objective_mismatch(runner: PolicyRunner, target: Mapping[str, float]) -> str | None:
    """Why ``target`` does not name exactly the set's objectives (None: it does).

    The selector accepts a partial target; the contract asks for every objective,
    so that an app never gets a trade-off it did not state.
    """
    names = set(runner.pset.objective_names)
    unknown = sorted(set(target) - names)
    missing = sorted(names - set(target))
    if not unknown and not missing:
        return None
    parts = []
    if unknown:
        parts.append(f"unknown objective(s) {unknown}")
    if missing:
        parts.append(f"missing objective(s) {missing}")
    return "target: " + " and ".join(parts) + f"; the set's objectives are {sorted(names)}"
