"""The daemon assembled: config, limits, set, bus, receiver, loop, port — and its lifetime.

:class:`Daemon` is the composition root of a running controller. Building one reads and
checks everything that can be checked before the chair moves (the config against the
clinician's limits, the stopping budget, the Pareto set against the chair), opens the
bus (or uses the one handed in, e.g. the in-process simulator's), and wires the receiver,
the command and status writers, the control loop, the control port, the persisted
e-stop latch, the tick recorder and the audit log. A missing or refused Pareto set never
stops the daemon: the chair then drives in manual only, with the reason as a fault.

:meth:`Daemon.run` runs the control loop in the calling thread until
:meth:`Daemon.request_stop` (SIGTERM / SIGINT through the command line), then holds the
chair, records a clean end of the latch and returns. Around the loop, and never in its
way:

- **Zenoh** (``remote``): once the first tick is done a thread opens the
  :class:`~.remote.RemoteLink` over the control port; a session that cannot be opened,
  or a link that stops serving (:meth:`~.remote.RemoteLink.fault`), is the fault
  ``zenoh`` in the status and the ``DaemonStatus`` frame, and the chair drives on.
- **systemd** (:class:`~.notify.Notifier`), from the loop's last observer: READY=1 after
  the first command frame went out, WATCHDOG=1 after every completed tick (a failed
  send included), STATUS= when the mode, the set, Zenoh, the stop reason or a pending
  reload changes; STOPPING=1 from :meth:`Daemon.request_stop`; RELOADING=1 ... READY=1
  around :meth:`Daemon.reload`.
- **Reload** (SIGHUP, :meth:`Daemon.request_reload`): the config, the limits and the set
  are read and checked in a thread of their own (``paretochair-reload``), so that a slow
  reload never holds up the signal thread and a SIGTERM behind it, and swapped in by the
  loop at the first tick at standstill (:mod:`.reload` says what a reload may change); a
  stop abandons a reload still being checked.
- **The audit log** (:class:`~.audit.AuditLog`, the port's sink): every request and its
  fate, every stop, start, reload, Zenoh's state and the exit.

:meth:`Daemon.close` closes the Zenoh session, the bus and the logs and is idempotent;
the daemon is a context manager.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from importlib import metadata
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import can

from ..drivers.bus import CanBus, open_bus
from ..drivers.codec import Codec, CommandLimits
from ..drivers.e2e import E2EConfig
from ..drivers.errors import DriverError
from ..drivers.messages import SimClock
from ..drivers.receiver import Receiver, ReceiverConfig, Stamped
from ..drivers.secoc import AuthConfig
from ..drivers.writer import CommandWriter, FrameWriter, SendResult
from ..policies.errors import PolicyError
from ..policies.paretoset import ParetoSet
from ..policies.selector import get_selector
from ..policies.setfile import load_key, load_set_file
from .audit import AuditError, AuditLog
from .clock import MonotonicTicker, SimTicker, Ticker
from .config import DaemonConfig, LoadedConfig, load_config
from .errors import ConfigError, DaemonError
from .inputs import PreferenceRequest
from .latch import LatchStore
from .limits import ClinicianLimits, check_config, load_limits
from .loop import ControlLoop, RequestQueue, TickReport
from .notify import Notifier
from .policy_runner import PolicyRunner, check_set
from .port import AuditSink, DaemonPort, NoAudit
from .recorder import Header, TickRecorder
from .reload import RELOADABLE, reload_changes, restart_changes
from .remote import RemoteLink
from .tick import Controller
from .timing import Timing, check_stopping, derive_timing

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LoadedSet:
    """The outcome of loading the configured Pareto set."""

    runner: PolicyRunner | None
    """The set on the chair (None: manual only)."""
    fault: str | None
    """Why there is none although one was configured."""
    path: Path | None = None
    """The set file (None: none configured)."""


def build_runner(
    pset: ParetoSet, set_id: str, config: DaemonConfig, limits: ClinicianLimits, timing: Timing
) -> PolicyRunner:
    """Check ``pset`` against this chair and put it on the chair, the first preset in force.

    Raises:
        ParetoSetError, SelectionError: the set cannot drive this chair.
    """
    check_set(pset, config, limits, set_id, timing.command)
    presets = config.modes.presets
    target = presets[0].target if presets else dict.fromkeys(pset.objective_names, 0.5)
    return PolicyRunner(
        pset,
        set_id,
        get_selector(config.selector),
        limits,
        config.envelope.policy_dwell,
        target,
    )


def _resolve_auth(loaded: LoadedConfig) -> AuthConfig | None:
    """The config's authenticated profile with its paths made absolute (the key files
    relative to the config file, the trip counter to the state directory)."""
    auth = loaded.config.auth
    if auth is None:
        return None
    trip = auth.trip_file
    return auth.model_copy(
        update={
            "key_files": tuple(loaded.path(str(p)) for p in auth.key_files),
            "trip_file": None
            if trip is None
            else (trip if trip.is_absolute() else loaded.state_dir / trip),
        }
    )


def command_limits(limits: ClinicianLimits) -> CommandLimits:
    """The clinician's limits as the codec checks every command frame against them."""
    return CommandLimits(
        v_forward_max=limits.v_max,
        v_reverse_max=limits.v_reverse_max,
        omega_max=math.radians(limits.omega_max_deg),
    )


def read_policy_set(
    loaded: LoadedConfig, limits: ClinicianLimits, timing: Timing
) -> tuple[PolicyRunner | None, Path | None]:
    """Load and check the configured set (a reload's strict reading: any problem raises).

    Returns:
        The set on the chair and its file; (None, None) when none is configured.

    Raises:
        PolicyError, DaemonError: the set (or its key) cannot be read, is not signed with
            the configured key, or cannot drive this chair; the message names the file.
    """
    config = loaded.config
    if config.pareto_set is None:
        return None, None
    path = loaded.path(config.pareto_set)
    try:
        key = None if config.set_key is None else load_key(loaded.path(config.set_key))
        set_file = load_set_file(path, key)
        if key is not None and not set_file.verified:
            raise DaemonError(f"{path}: the set is not signed with the configured key")
        runner = build_runner(set_file.pset, set_file.sha256, config, limits, timing)
    except (PolicyError, DaemonError) as err:
        if str(path) in str(err):
            raise
        raise DaemonError(f"{path}: {err}") from err
    return runner, path


def load_policy_set(
    loaded: LoadedConfig,
    limits: ClinicianLimits,
    timing: Timing,
    *,
    manual_only: bool = False,
) -> LoadedSet:
    """Load and check the configured set; any problem becomes a fault, never an exception."""
    if manual_only or loaded.config.pareto_set is None:
        return LoadedSet(None, None)
    try:
        runner, path = read_policy_set(loaded, limits, timing)
    except (PolicyError, DaemonError) as err:
        log.error("Pareto set refused, driving in manual only: %s", err)
        return LoadedSet(None, str(err), loaded.path(loaded.config.pareto_set))
    return LoadedSet(runner, None, path)


#: Why requests are refused by the manual-only fallback (``--manual-only``).
MANUAL_ONLY = (
    "the chair runs the manual-only fallback: remote preference and mode requests are refused"
)
#: Why a preference not yet in force is refused when a reload swaps the set.
SUPERSEDED = "the Pareto set was reloaded before this request took effect: fetch policies again"
#: Seconds :meth:`Daemon.close` waits for a Zenoh session that is still opening.
LINK_OPEN_WAIT = 2.0

_FAULT_NAMES: dict[tuple[bool, bool], tuple[str, ...]] = {
    (False, False): (),
    (True, False): ("zenoh",),
    (False, True): ("audit",),
    (True, True): ("audit", "zenoh"),
}


@dataclass(frozen=True)
class ReloadPlan:
    """A validated reload waiting for standstill."""

    loaded: LoadedConfig
    """The new config."""
    limits: ClinicianLimits
    """The new clinician's limits."""
    runner: PolicyRunner | None
    """The new set on the chair (None: manual only)."""
    set_path: Path | None
    """Its file."""
    changes: tuple[str, ...]
    """The reloadable settings that changed."""


class Daemon:
    """See the module docstring.

    Args:
        loaded: The validated config.
        bus: An open bus to use (the in-process simulator's); None opens ``config.bus``.
        simulation: Tick on the simulator's clock frames (``--sim``); refused otherwise.
        manual_only: Ignore the Pareto set and refuse every remote preference and mode
            request (the fallback unit); the status is still published.
        audit: Where audit events go; None opens the audit log the config names (a log
            that cannot be opened is the fault ``audit``, never a reason not to drive).
        remote: Serve the Zenoh contract (``config.zenoh``) while running; a session that
            cannot be opened is the fault ``zenoh``, and the chair drives on.
        notifier: The systemd notifier (None: no notifications).
        reload_config: Re-reads the config for a reload, with the command line's
            overrides (None: the config file ``loaded`` came from, as it is).
        command_period: Tick at this period instead of the DBC's VelocityCommand period,
            s (benchmarks: ``bench/bench_daemon.py``); the stopping budget is checked with
            it. None: the DBC's.

    Raises:
        ConfigError: the limits file is invalid, or the config exceeds it, or its speed
            cannot be stopped in time, or ``command_period`` is not below the motor
            controller's command time-out.
        DriverError: the bus cannot be opened.
    """

    def __init__(
        self,
        loaded: LoadedConfig,
        *,
        bus: CanBus | can.BusABC | None = None,
        simulation: bool = False,
        manual_only: bool = False,
        audit: AuditSink | None = None,
        remote: bool = False,
        notifier: Notifier | None = None,
        reload_config: Callable[[], LoadedConfig] | None = None,
        command_period: float | None = None,
    ) -> None:
        self.loaded = loaded
        config = loaded.config
        source = str(loaded.source) if loaded.source is not None else "<config>"
        self.limits = load_limits(loaded.path(config.limits))
        check_config(config, self.limits, source)
        # the codec refuses to encode (and to accept) a command beyond the clinician's limits
        self.codec = Codec(limits=command_limits(self.limits))
        auth = _resolve_auth(loaded)
        self.timing = derive_timing(self.codec, config)
        if command_period is not None:
            if not (0 < command_period < config.chair.command_timeout):
                raise ConfigError(
                    f"command_period {command_period} s must lie in (0, "
                    f"chair.command_timeout = {config.chair.command_timeout} s)"
                )
            self.timing = replace(self.timing, command=command_period)
        check_stopping(config, self.timing, source)
        self.simulation = simulation
        self.manual_only = manual_only
        self.notifier = notifier if notifier is not None else Notifier({})
        self._reload_config = reload_config
        self._remote = remote
        self._command_period = command_period
        self._closed = False
        self._own_bus: CanBus | None = None
        self._receiver: Receiver | None = None
        self._own_audit: AuditLog | None = None
        self._audit_error: str | None = None
        self.link: RemoteLink | None = None
        """The Zenoh link once its session is open (None before, or when it failed)."""
        self.link_error: str | None = None
        """Why the Zenoh session could not be opened (None: it did, or is opening)."""
        self._link_candidate: RemoteLink | None = None
        self._link_thread: threading.Thread | None = None
        self._pending: ReloadPlan | None = None
        self._pending_lock = threading.Lock()
        self._reloader: threading.Thread | None = None
        self._reload_again = False
        self._reload_lock = threading.Lock()
        self._closers: list[threading.Thread] = []
        self._ready = False
        self._status_key: tuple[object, ...] | None = None
        self._stop_reason: str | None = None
        self._standstill_at: float | None = None
        self.reloads = 0
        """Reloads swapped in since start."""
        self.ticker: Ticker
        clock: Callable[[], float]
        if simulation:
            sim = SimTicker(self.timing.command)
            self.ticker, clock = sim, sim.clock
            on_accept = self._on_clock(sim)
        else:
            self.ticker = MonotonicTicker(self.timing.command)
            clock, on_accept = time.monotonic, None
        self.recorder: TickRecorder | None = None
        self.audit: AuditSink = NoAudit()
        try:
            if audit is not None:
                self.audit = audit
            else:
                self.audit = self._open_audit(loaded, clock)
            self.latch = LatchStore(loaded.state_dir)
            policy = load_policy_set(loaded, self.limits, self.timing, manual_only=manual_only)
            self._set_path = policy.path
            latched = self.latch.start()
            self.controller = Controller(
                config,
                self.timing,
                self.limits,
                policy.runner,
                set_fault=policy.fault,
                latched=latched,
            )
            if config.recorder.enabled:
                self.recorder = TickRecorder(
                    loaded.state_dir / config.recorder.path
                    if not Path(config.recorder.path).is_absolute()
                    else Path(config.recorder.path),
                    Header(
                        config=config.model_dump(mode="json"),
                        limits=self.limits.model_dump(mode="json"),
                        set_path=None if policy.runner is None else str(policy.path),
                        set_sha256=None if policy.runner is None else policy.runner.set_id,
                        set_fault=policy.fault,
                        latched=latched,
                        version=metadata.version("paretochair"),
                    ),
                    config.recorder.max_bytes,
                )
            if bus is None:
                self._own_bus = open_bus(config.bus)
                bus = self._own_bus
            self._receiver = Receiver(
                bus,
                # E2E time-outs run on the control clock; in simulation it may run slower
                # than real time, so the gaps are the daemon's stale-input rules' to judge
                ReceiverConfig(
                    e2e=E2EConfig(timeout_cycles=None) if simulation else E2EConfig(),
                    simulation=simulation,
                    auth=auth,
                ),
                self.codec,
                on_accept=on_accept,
                clock=clock,
            )
            self.requests = RequestQueue()
            self.port = DaemonPort(
                config.chair_id,
                self.requests,
                lambda: self.controller.runner,
                config.selector,
                self.audit,
                # a fresh status for every publication of the link (it republishes the
                # newest one at its period when nothing changed)
                status_interval=config.zenoh.status_period / 2,
                refuse_requests=MANUAL_ONLY if manual_only else None,
                extra_faults=self.service_faults,
            )
            self.loop = ControlLoop(
                self.controller,
                self._receiver,
                CommandWriter(bus, self.codec, auth=auth),
                FrameWriter(bus, self.codec),
                self.ticker,
                self.requests,
                deadline=config.loop.deadline,
                status_period=self.timing.status,
                heartbeat_period=self.timing.heartbeat,
                codec=self.codec,
                extra_faults=self.service_faults,
            )
        except BaseException:
            self.close()
            raise
        self.loop.observe(self.port.observe)
        self.loop.observe(self._persist_latch)
        self.loop.observe(self._after_reset)
        self._was_latched = latched
        self.loop.observe(self._record)
        self.loop.observe(self._after_tick)

    def _open_audit(self, loaded: LoadedConfig, clock: Callable[[], float]) -> AuditSink:
        settings = loaded.config.audit
        path = loaded.audit_path()
        try:
            self._own_audit = AuditLog(
                path, max_bytes=settings.max_bytes, backups=settings.backups, clock=clock
            )
        except AuditError as err:
            # The chair must drive without its audit log; the gap is a fault on the status.
            log.error("audit log unavailable, driving without it: %s", err)
            self._audit_error = str(err)
            return NoAudit()
        return self._own_audit

    @staticmethod
    def _on_clock(ticker: SimTicker) -> Callable[[str, Stamped[Any]], None]:
        def on_accept(message: str, stamped: Stamped[Any]) -> None:
            if message == SimClock.MESSAGE:
                ticker.advance(stamped.value.time)

        return on_accept

    def _persist_latch(self, report: TickReport) -> None:
        self.latch.update(report.decision.latched)

    def _record(self, report: TickReport) -> None:
        recorder = self.recorder
        if recorder is not None:
            recorder.record(report)

    def _after_reset(self, report: TickReport) -> None:
        """The reset on the chair that clears the latch also clears a latched bus-off."""
        latched = report.decision.latched
        if self._was_latched and not latched and self._receiver is not None:
            self._receiver.clear_bus_off()
        self._was_latched = latched

    @property
    def receiver(self) -> Receiver:
        """The daemon's receiver."""
        if self._receiver is None:
            raise DaemonError("the daemon is closed")
        return self._receiver

    # ------------------------------------------------------------------ faults

    def service_faults(self) -> tuple[str, ...]:
        """Faults of the service around the tick: ``zenoh`` (the session could not be
        opened, or the link stopped serving) and ``audit`` (the audit log could not be
        opened, or a line was lost to the disk). Cheap: called every tick."""
        zenoh = self._remote and (
            self.link_error is not None
            or (self.link is not None and self.link.last_fault() is not None)
        )
        own = self._own_audit
        audit = self._audit_error is not None or (own is not None and own.errors > 0)
        return _FAULT_NAMES[(zenoh, audit)]

    def zenoh_state(self) -> str:
        """The Zenoh link in a few words (for systemd's STATUS= line)."""
        if not self._remote:
            return "zenoh off"
        if self.link_error is not None:
            return f"zenoh down: {self.link_error}"
        link = self.link
        if link is None:
            return "zenoh opening"
        fault = link.last_fault()
        if fault is not None:
            return f"zenoh down: {fault}"
        settings = link.settings
        return f"zenoh {settings.mode} " + ", ".join(settings.listen or settings.connect)

    # ------------------------------------------------------------------ lifetime

    def run(self) -> None:
        """Run the control loop until :meth:`request_stop`; then hold and return.

        The Zenoh session (with ``remote``) opens in a thread of its own once the first
        tick is done (so there is a status to serve): the loop never waits for it, and
        READY=1 goes to systemd after the first command frame whether or not it opened.
        """
        self._audit_start()
        try:
            self.loop.run()
        finally:
            self.latch.stop()
            self._audit_exit()

    def request_stop(self, reason: str = "requested") -> None:
        """Begin the stop sequence: STOPPING=1, the audit line, the hold ramp.

        Thread-safe; not for a signal handler (the notifier and the audit log take locks):
        ``paretochair run`` turns signals into calls from a thread of its own.
        """
        first = self._stop_reason is None
        if first:
            self._stop_reason = reason
        self.loop.request_stop()
        if isinstance(self.ticker, SimTicker):
            self.ticker.wake()
        if not first:
            return
        self.notifier.stopping(f"stopping ({reason}): holding the chair until it stands")
        self.audit.record("shutdown", reason=reason)
        with self._pending_lock:
            plan, self._pending = self._pending, None
        if plan is not None:
            self.audit.record("reload", stage="abandoned", reason="the daemon is stopping")

    def close(self) -> None:
        """Close the Zenoh session, stop receiving, close an owned bus and the audit log
        (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._close_link()
        for closer in self._closers:
            closer.join()
        if self.recorder is not None:
            self.recorder.close()
        if self._receiver is not None:
            self._receiver.close()
        if self._own_bus is not None:
            try:
                self._own_bus.close()
            except DriverError:
                log.exception("closing the bus failed")
        if self._own_audit is not None:
            self._own_audit.close()
        self.notifier.close()

    def __enter__(self) -> Self:
        """Return self."""
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """Close."""
        self.close()

    # ------------------------------------------------------------------ Zenoh

    def _open_link(self) -> None:
        settings = self.loaded.config.zenoh
        endpoints = list(settings.listen or settings.connect)
        try:
            link = RemoteLink(settings, self.loaded.config.chair_id, self.port)
            self._link_candidate = link
            link.open()
        except Exception as err:  # the chair drives without Zenoh, whatever went wrong
            self.link_error = str(err) or type(err).__name__
            log.error("Zenoh unavailable, driving without it: %s", self.link_error)
            self.audit.record(
                "zenoh",
                opened=False,
                reason=self.link_error,
                mode=settings.mode,
                endpoints=endpoints,
            )
            return
        self.link = link
        log.info("Zenoh: %s on %s", settings.mode, ", ".join(endpoints))
        self.audit.record("zenoh", opened=True, mode=settings.mode, endpoints=endpoints)

    def _close_link(self) -> None:
        thread = self._link_thread
        if thread is not None:
            thread.join(LINK_OPEN_WAIT)
        link = self._link_candidate
        if link is not None:
            link.close()  # also a session still opening: RemoteLink closes it when it opens

    # ------------------------------------------------------------------ every tick

    def _after_tick(self, report: TickReport) -> None:
        """The loop's last observer: a pending reload at standstill, systemd's READY,
        WATCHDOG and STATUS, and the moment of standstill when stopping."""
        if self._pending is not None:
            self._try_swap(report)
        stopping = self._stop_reason is not None and self._standstill_at is None
        if stopping and self.controller.envelope.at_standstill():
            self._standstill_at = report.decision.now
            self.audit.record("standstill", reason=self._stop_reason, ticks=report.ticks)
        # Every completed tick, a failed send included (stopping is the loop's job):
        # only a loop that no longer completes ticks stops the pings.
        self.notifier.ping_watchdog()
        if self._remote and self._link_thread is None and not self._closed:
            self._link_thread = threading.Thread(
                target=self._open_link, name="paretochair-zenoh-open", daemon=True
            )
            self._link_thread.start()
        key = self._status_of(report)
        if not self._ready and report.sent is SendResult.SENT:
            self._ready = True
            self._status_key = key
            self.notifier.ready(self._status_text(report))
            self.audit.record("ready", ticks=report.ticks)
        elif key != self._status_key:
            self._status_key = key
            if self._ready:
                self.notifier.status(self._status_text(report))

    def _status_of(self, report: TickReport) -> tuple[object, ...]:
        runner = self.controller.runner
        d = report.decision
        return (
            d.mode,
            None if runner is None else runner.set_id,
            self.zenoh_state(),
            d.stop_reason,
            self._pending is not None,
            self._stop_reason,
        )

    def _status_text(self, report: TickReport) -> str:
        d = report.decision
        runner = self.controller.runner
        if runner is not None:
            set_text = f"set {runner.set_id[:12]}"
        elif self.manual_only:
            set_text = "manual-only fallback, no set"
        elif self.controller.set_fault is not None:
            set_text = "no set (refused, manual only)"
        else:
            set_text = "no set (manual only)"
        parts = [str(d.mode), set_text, self.zenoh_state()]
        parts.append("driving" if d.stop_reason is None else f"held: {d.stop_reason}")
        if self._pending is not None:
            parts.append("reload validated, waiting for standstill")
        if self._stop_reason is not None:
            parts.append(f"stopping ({self._stop_reason})")
        return "; ".join(parts)

    # ------------------------------------------------------------------ reload

    def request_reload(self) -> None:
        """Begin a reload (SIGHUP) in the ``paretochair-reload`` thread; return at once.

        For the signal thread: it never waits for the files, so a SIGTERM right behind a
        SIGHUP stops the chair at once. A request while a reload is being checked runs
        one more reload after it (the files may have changed meanwhile).
        """
        with self._reload_lock:
            if self._reloader is not None and self._reloader.is_alive():
                self._reload_again = True
                return
            self._reloader = threading.Thread(
                target=self._run_reloads, name="paretochair-reload", daemon=True
            )
            self._reloader.start()

    def _stopping(self) -> bool:
        """The stop sequence has begun (read afresh: another thread may begin it)."""
        return self._stop_reason is not None

    def _run_reloads(self) -> None:
        while True:
            try:
                self.reload()
            except Exception:  # pragma: no cover - reload() reports its own failures
                log.exception("reload failed")
            with self._reload_lock:
                again, self._reload_again = self._reload_again, False
                if not again or self._stop_reason is not None or self._closed:
                    self._reloader = None
                    return

    def reload(self) -> str | None:
        """Re-read the config and the Pareto set; swap them at standstill.

        Called from a thread other than the loop's (:meth:`request_reload`'s, or a
        test's): the files are read and checked here — the same checks as at start (the limits,
        the stopping budget, the set against this chair) — and a refused reload changes
        nothing. An accepted one is swapped in by the loop at the first tick at
        standstill (:meth:`_try_swap`); a newer reload replaces one still waiting.

        Returns:
            None when accepted (or nothing changed); else why it was refused (also in the
            status's ``last_rejected``, the audit log and systemd's STATUS= line).
        """
        source = "<config>" if self.loaded.source is None else str(self.loaded.source)
        if self._stop_reason is not None:
            return "the daemon is stopping"
        self.notifier.reloading("reloading the config and the Pareto set")
        self.audit.record("reload", stage="requested", config=source)
        try:
            plan = self._prepare_reload()
        except Exception as err:  # whatever it is, the reload is refused and READY=1 ends it
            reason = str(err) if isinstance(err, DaemonError | PolicyError) else repr(err)
            log.error("reload refused, nothing changed: %s", reason)
            self.port.reload_refused(reason)
            self.audit.record("reload", stage="refused", reason=reason)
            self.notifier.ready(f"reload refused, nothing changed: {reason}")
            return reason
        if self._stopping():  # a stop came while the files were read
            self.audit.record("reload", stage="abandoned", reason="the daemon is stopping")
            return "the daemon is stopping"
        if plan is None:
            self.audit.record("reload", stage="unchanged")
            self.notifier.ready("reload: nothing changed")
            return None
        replaced = stopping = False
        with self._pending_lock:
            if self._stopping():  # ... or just now
                stopping = True
            else:
                replaced = self._pending is not None
                self._pending = plan
        if stopping:
            self.audit.record("reload", stage="abandoned", reason="the daemon is stopping")
            return "the daemon is stopping"
        self.audit.record(
            "reload",
            stage="validated",
            changes=list(plan.changes),
            set_id=None if plan.runner is None else plan.runner.set_id,
            set_path=None if plan.set_path is None else str(plan.set_path),
            replaced_pending=replaced,
        )
        self.notifier.status("reload validated: swapping it in at standstill")
        return None

    def _prepare_reload(self) -> ReloadPlan | None:
        """Read and check everything a reload would swap in (None: nothing changed).

        Raises:
            DaemonError, PolicyError: what is wrong, naming the file and the key.
        """
        if self._reload_config is not None:
            loaded = self._reload_config()
        elif self.loaded.source is not None:
            loaded = load_config(self.loaded.source)
        else:
            raise DaemonError("this daemon's config was not read from a file: nothing to reload")
        source = "<config>" if loaded.source is None else str(loaded.source)
        restart = restart_changes(self.loaded.config, loaded.config)
        if restart:
            raise DaemonError(
                f"{source}: changes settings that need a restart: {', '.join(restart)} "
                "(a reload may change only " + ", ".join(RELOADABLE) + ")"
            )
        limits = load_limits(loaded.path(loaded.config.limits))
        check_config(loaded.config, limits, source)
        timing = derive_timing(self.codec, loaded.config)
        if self._command_period is not None:  # the same period as at start (benchmarks)
            timing = replace(timing, command=self._command_period)
        check_stopping(loaded.config, timing, source)
        runner, set_path = (
            (None, None) if self.manual_only else read_policy_set(loaded, limits, timing)
        )
        running = self.controller.runner
        changes = reload_changes(self.loaded.config, loaded.config)
        if limits != self.limits:
            changes.append("limits (content)")
        new_id = None if runner is None else runner.set_id
        old_id = None if running is None else running.set_id
        if new_id != old_id:
            changes.append("set_id")
        if not changes and self.controller.set_fault is None:
            return None
        return ReloadPlan(loaded, limits, runner, set_path, tuple(changes))

    def _try_swap(self, report: TickReport) -> None:
        # At standstill only: measured motion below the thresholds and a zero command.
        command = report.decision.command
        if (
            self._stop_reason is not None
            or not self.controller.envelope.at_standstill()
            or command.v != 0.0
            or command.omega != 0.0
            or not self._pending_lock.acquire(blocking=False)  # never wait in the loop
        ):
            return
        try:
            plan = self._pending
            if plan is None or not self.port.swap_set(lambda: self._swap(plan), SUPERSEDED):
                return
            self._pending = None
        finally:
            self._pending_lock.release()
        self.reloads += 1
        old = self.recorder
        if old is not None:
            # A recording replays one set from the start: it ends here (closed off the loop).
            self.recorder = None
            closer = threading.Thread(target=old.close, name="paretochair-recorder-close")
            closer.start()
            self._closers.append(closer)
        self.audit.record(
            "reload",
            stage="applied",
            changes=list(plan.changes),
            set_id=None if plan.runner is None else plan.runner.set_id,
            recording_ended=old is not None,
            ticks=report.ticks,
        )
        log.info("reload applied at standstill: %s", ", ".join(plan.changes))
        self.notifier.ready(f"reload applied: {', '.join(plan.changes)}")

    def _swap(self, plan: ReloadPlan) -> PreferenceRequest | None:
        old = self.controller.runner
        self.controller.runner = plan.runner
        self.controller.set_fault = None
        self.controller.limits = plan.limits
        self.limits = plan.limits
        # at standstill, in the loop's thread: the next command is checked against the new
        self.codec.limits = command_limits(plan.limits)
        self.loaded = plan.loaded
        self._set_path = plan.set_path
        self.port.selector = plan.loaded.config.selector
        return None if old is None else old.pending

    # ------------------------------------------------------------------ audit

    def _audit_start(self) -> None:
        config = self.loaded.config
        runner = self.controller.runner
        self.audit.record(
            "start",
            version=metadata.version("paretochair"),
            pid=os.getpid(),
            chair_id=config.chair_id,
            boot_id=self.port.boot_id,
            config=None if self.loaded.source is None else str(self.loaded.source),
            set_id=None if runner is None else runner.set_id,
            set_path=None if self._set_path is None else str(self._set_path),
            set_fault=self.controller.set_fault,
            manual_only=self.manual_only,
            simulation=self.simulation,
            zenoh=None
            if not self._remote
            else {
                "mode": config.zenoh.mode,
                "listen": list(config.zenoh.listen),
                "connect": list(config.zenoh.connect),
                "auth": config.zenoh.auth is not None,
                "acl": config.zenoh.acl is not None,
                "tls": config.zenoh.tls is not None,
            },
            systemd=self.notifier.enabled,
            watchdog=self.notifier.watchdog_interval,
            audit_error=self._audit_error,
        )

    def _audit_exit(self) -> None:
        loop = self.loop
        now = self.ticker.clock()
        self.audit.record(
            "exit",
            reason=self._stop_reason,
            standstill=self.controller.envelope.at_standstill(),
            since_standstill=None if self._standstill_at is None else now - self._standstill_at,
            ticks=loop.ticks,
            deadline_misses=loop.deadline_misses + self.ticker.skipped,
            internal_errors=loop.internal_errors,
            reloads=self.reloads,
            # what the Zenoh link saw and how long its calls into the port took (the flood
            # figures of bench/bench_service.py); None: no session was open
            zenoh_link=None if self.link is None else asdict(self.link.stats()),
        )
