"""The daemon's Zenoh link: the public contract (:mod:`.contract`) served over a session.

:class:`RemoteLink` opens a Zenoh session from :class:`~.zenoh_config.ZenohSettings` and
connects it to the daemon through a :class:`~.contract.ControlPort`::

    with RemoteLink(settings, chair_id, port) as link:
        ...  # the daemon runs; link.stats() for counters

On ``paretochair/<chair-id>/``:

* ``preference/*`` and ``mode/*``: every sample is checked (size <= 4 KiB, UTF-8, strict
  JSON against :class:`~.contract.PreferencePayload` / :class:`~.contract.ModePayload`, a
  valid user name in the key) before it reaches the port; a refused one is counted with
  its reason through ``port.record_rejected`` and changes nothing.
* ``status``: published from ``port.on_status`` on every change (changes closer than
  ``status_min_interval`` are coalesced, the newest wins) and at least every
  ``status_period``, with ``seq`` counting the publications.
* ``policies``: a queryable; ``?target=<json>`` asks which policy would be picked.
* ``alive``: a liveliness token, declared once everything else is in place.

Floods are shed in two stages. Zenoh drops most before Python (downsampling and a size
limit, :func:`~.zenoh_config.daemon_config`). What reaches Python lands in a mailbox
with one slot per key: a newer message replaces an unprocessed older one (the older is
shed), and a worker thread takes at most ``request_rate`` messages per key and second;
both are counted through ``port.record_shed``. A request is a state (the newest wins),
so shedding older ones never loses the last word of a sender Zenoh let through.

Threads: the Zenoh callbacks only copy a sample into the mailbox (they never call Zenoh,
never call the port and never wait); ``paretochair-zenoh-rx`` validates and calls the
port; ``paretochair-zenoh-status`` publishes; ``paretochair-zenoh-query`` answers queries.
The control loop touches this module in two places, neither of which waits or calls
Zenoh: ``port.on_status`` hands a status to a lock-free one-slot channel
(:class:`_StatusSlot`), and :meth:`RemoteLink.last_fault` reads flags the status thread
keeps (it is the one that asks Zenoh whether the session is closed). And
:meth:`RemoteLink.close` always closes the session, so the interpreter never hangs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import queue
import threading
import time
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel

from ..policies.schema import validate_document, validate_json
from .contract import (
    MAX_PAYLOAD_BYTES,
    ControlPort,
    ErrorReply,
    ModePayload,
    PoliciesQuery,
    PreferencePayload,
    StatusPayload,
    key,
    valid_name,
)
from .errors import DaemonError
from .zenoh_config import ZenohSettings, close_session, daemon_config

if TYPE_CHECKING:
    import zenoh

log = logging.getLogger(__name__)

#: Keys (users) the mailbox holds at once; messages on further keys are shed.
MAILBOX_KEYS = 64
#: Queries waiting for the query thread; older ones are dropped (they time out).
QUERY_QUEUE = 16
#: Seconds the threads get to finish at close.
JOIN_TIMEOUT = 2.0
#: Shed counts are handed to the port at most this often (seconds).
SHED_REPORT_PERIOD = 0.1
#: Consecutive failed status publications after which the link reports a fault.
PUBLISH_FAILURES = 3


class RemoteError(DaemonError, ConnectionError):
    """The Zenoh session cannot be opened (bad endpoint, port in use, ...)."""


class PayloadError(DaemonError, ValueError):
    """A remote payload or query parameter is refused; the message is the reason."""


@dataclass(frozen=True)
class LinkStats:
    """Counters of a :class:`RemoteLink` since it opened."""

    arrived: int
    """Samples that reached Python on ``preference/*`` and ``mode/*``."""
    shed: int
    """Of those, replaced in the mailbox or beyond its key limit (not processed)."""
    rejected: int
    """Processed and refused before the port (size, encoding, schema, key)."""
    forwarded: int
    """Handed to the port (``request_preference`` / ``request_mode``)."""
    accepted: int
    """Of those, accepted by the port."""
    port_errors: int
    """Port calls that raised (logged; the link carries on)."""
    max_port_call: float
    """Longest port call made by the link, seconds."""
    published: int
    """Status samples published."""
    queries: int
    """``policies`` queries answered (including error replies)."""


@dataclass
class _Counts:
    """The link's own counters (each written by one of its threads)."""

    rejected: int = 0
    forwarded: int = 0
    accepted: int = 0
    port_errors: int = 0
    max_port_call: float = 0.0
    published: int = 0
    queries: int = 0


# --------------------------------------------------------------------------- validation


def parse_request(
    chair_id: str, key_expr: str, payload: bytes
) -> tuple[str, str, PreferencePayload | ModePayload]:
    """Check one request sample; return ``(kind, user, payload)``.

    Raises:
        PayloadError: why it is refused, naming the field (``payload: target.laps: ...``).
    """
    prefix = key(chair_id) + "/"
    kind, _, user = key_expr.removeprefix(prefix).partition("/")
    if not key_expr.startswith(prefix) or kind not in ("preference", "mode"):
        raise PayloadError(f"key {key_expr!r} is not a request key of chair {chair_id}")
    if not valid_name(user):
        raise PayloadError(f"key {key_expr!r}: the user {user!r} is not a valid name")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise PayloadError(f"payload: {len(payload)} bytes, over the limit of {MAX_PAYLOAD_BYTES}")
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError as err:
        raise PayloadError(f"payload: not UTF-8 ({err.reason} at byte {err.start})") from err
    model: type[PreferencePayload | ModePayload] = (
        PreferencePayload if kind == "preference" else ModePayload
    )
    request = validate_json(model, text, "payload", PayloadError)
    # JSON parsers disagree about a repeated key (first or last wins): an app and the chair
    # must never read different requests from the same bytes.
    json.loads(text, object_pairs_hook=_refuse_duplicates)
    return kind, user, request


def _refuse_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in pairs:
        if name in out:
            raise PayloadError(f"payload: duplicate key {name!r}")
        out[name] = value
    return out


def parse_target(parameter: str | None) -> dict[str, float] | None:
    """The ``?target=<json>`` parameter of a ``policies`` query (None when absent).

    The JSON may be percent-encoded.

    Raises:
        PayloadError: why the target is refused.
    """
    if parameter is None:
        return None
    if len(parameter) > MAX_PAYLOAD_BYTES:
        raise PayloadError(f"target: {len(parameter)} bytes, over the limit of {MAX_PAYLOAD_BYTES}")
    text = urllib.parse.unquote(parameter) if "%" in parameter else parameter
    try:
        document = json.loads(text)
    except json.JSONDecodeError as err:
        raise PayloadError(f"target: not JSON ({err.msg} at column {err.colno})") from err
    query = validate_document(PoliciesQuery, {"target": document}, "query", PayloadError)
    return dict(query.target)


# --------------------------------------------------------------------------- plumbing


class _Mailbox:
    """One slot per key: the newest unprocessed sample, with a per-key rate limit.

    ``offer`` is called from Zenoh's threads and never waits beyond a short lock.
    """

    def __init__(self, rate: float, max_keys: int = MAILBOX_KEYS) -> None:
        self._interval = 1.0 / rate
        self._max_keys = max_keys
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._slots: dict[str, tuple[bytes, str]] = {}
        self._next: dict[str, float] = {}  # key -> earliest time its next sample is taken
        self._closed = False
        self.arrived = 0
        self.shed = 0

    def offer(self, key_expr: str, payload: bytes, origin: str) -> None:
        with self._lock:
            self.arrived += 1
            if key_expr in self._slots:
                self.shed += 1  # the older, unprocessed one
            elif len(self._slots) >= self._max_keys:
                self.shed += 1  # this one: too many keys at once
                return
            self._slots[key_expr] = (payload, origin)
            self._wake.notify()

    def take(self, now: Callable[[], float]) -> tuple[str, bytes, str] | None:
        """The next sample whose key may be processed now; waits for one (None: closed)."""
        with self._lock:
            while not self._closed:
                t = now()
                wait: float | None = None
                for k in self._slots:
                    due = self._next.get(k, -math.inf)
                    if due <= t:
                        payload, origin = self._slots.pop(k)
                        self._next[k] = t + self._interval
                        if len(self._next) > 4 * self._max_keys:
                            self._forget(t)
                        return k, payload, origin
                    wait = due - t if wait is None else min(wait, due - t)
                self._wake.wait(wait)
            return None

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._wake.notify_all()

    def _forget(self, t: float) -> None:
        for k in [k for k, due in self._next.items() if due <= t and k not in self._slots]:
            del self._next[k]


class _StatusSlot:
    """A one-slot channel from the control loop to the status thread, without a lock.

    ``put`` (the loop) stores the newest status with one reference assignment and drops
    a wake-up token into a :class:`queue.SimpleQueue` (C code: never waits, never holds a
    lock the status thread could hold while descheduled). ``get`` (the status thread)
    returns the newest status it has not returned yet; it never clears the slot, so a
    ``put`` racing it is never lost (it is returned by the next ``get``).
    """

    def __init__(self) -> None:
        self._wake: queue.SimpleQueue[bool] = queue.SimpleQueue()
        self._status: StatusPayload | None = None
        self._taken: StatusPayload | None = None
        self._closed = False

    def put(self, status: StatusPayload) -> None:
        self._status = status
        if self._wake.qsize() < 2:  # a token is waiting already: no need for more
            self._wake.put(True)

    def get(self, timeout: float) -> StatusPayload | None:
        if self._status is self._taken and not self._closed and timeout > 0:
            with contextlib.suppress(queue.Empty):
                self._wake.get(timeout=timeout)
        while True:  # the tokens of what is returned now
            try:
                self._wake.get_nowait()
            except queue.Empty:
                break
        status = self._status
        if status is self._taken:
            return None
        self._taken = status
        return status

    def close(self) -> None:
        self._closed = True
        self._wake.put(True)


# --------------------------------------------------------------------------- the link


class RemoteLink:
    """The daemon's Zenoh link (a context manager; :meth:`close` is idempotent).

    Args:
        settings: The ``zenoh:`` settings (already checked for exposure).
        chair_id: This chair's id (the ``<chair-id>`` of every key).
        port: The daemon's control port.
        clock: Monotonic clock for rate limits and publication timing.

    Raises:
        ValueError: ``chair_id`` is not a valid name.
    """

    def __init__(
        self,
        settings: ZenohSettings,
        chair_id: str,
        port: ControlPort,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.settings = settings
        self.chair_id = chair_id
        self.port = port
        self._clock = clock
        self._prefix = key(chair_id)
        self._mailbox = _Mailbox(settings.request_rate)
        self._slot = _StatusSlot()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._session: zenoh.Session | None = None
        self._publisher: Any = None
        self._queryable: Any = None
        self._declared: list[Any] = []
        self._threads: list[threading.Thread] = []
        self._opened = False
        self._closed = False
        self._shed_reported = 0
        self._publish_failures = 0
        self._alive_token: Any = None
        self._zenoh_closed = False  # the status thread asks Zenoh; the loop reads this
        self._n = _Counts()

    # ----------------------------------------------------------------- lifecycle

    def open(self) -> RemoteLink:
        """Open the session, declare everything, start the threads (once).

        Raises:
            ConfigError: a file the settings name cannot be read.
            RemoteError: Zenoh cannot open the session (e.g. the port is in use).
        """
        import zenoh  # noqa: PLC0415  (the daemon drives without Zenoh when it is absent)

        with self._lock:
            if self._opened:
                return self
            self._opened = True
        config = daemon_config(self.settings, self.chair_id)
        try:
            session = zenoh.open(config)
        except zenoh.ZError as err:
            where = ", ".join(self.settings.listen or self.settings.connect)
            raise RemoteError(
                f"zenoh: cannot open the session ({self.settings.mode}, {where}): {err}"
            ) from err
        with self._lock:
            closed = self._closed
            if not closed:
                self._session = session
        if closed:  # closed from another thread while zenoh.open ran: never leave it open
            close_session(session)
            raise RemoteError("zenoh: the link was closed while its session opened")
        try:
            self._declare(zenoh)
        except BaseException:
            self.close()
            raise
        return self

    def _declare(self, zenoh: Any) -> None:
        session = self._session
        if session is None:
            raise RemoteError("zenoh: no session")
        self._publisher = session.declare_publisher(
            key(self.chair_id, "status"),
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.DROP,
        )
        for kind in ("preference", "mode"):
            self._declared.append(
                session.declare_subscriber(key(self.chair_id, kind, "*"), self._on_sample)
            )
        self._queryable = session.declare_queryable(
            key(self.chair_id, "policies"), zenoh.handlers.RingChannel(QUERY_QUEUE)
        )
        self.port.on_status(self._slot.put)
        for name, target in (
            ("paretochair-zenoh-rx", self._run_requests),
            ("paretochair-zenoh-status", self._run_status),
            ("paretochair-zenoh-query", self._run_queries),
        ):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)
        # Last: an app that sees the chair alive finds status and policies in place.
        self._alive_token = session.liveliness().declare_token(key(self.chair_id, "alive"))
        self._declared.append(self._alive_token)

    def close(self) -> None:
        """Withdraw the token, stop the threads, close the session. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        self._mailbox.close()
        self._slot.close()
        for entity in reversed(self._declared):
            with contextlib.suppress(Exception):
                entity.undeclare()
        if self._queryable is not None:
            with contextlib.suppress(Exception):
                self._queryable.undeclare()  # ends the query thread's iteration
        for thread in self._threads:
            thread.join(JOIN_TIMEOUT)
        if self._publisher is not None:
            with contextlib.suppress(Exception):
                self._publisher.undeclare()
        if self._session is not None:
            close_session(self._session)
        self._report_shed()

    def __enter__(self) -> RemoteLink:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def session(self) -> zenoh.Session | None:
        """The open session (None before :meth:`open` or after :meth:`close`)."""
        return None if self._closed else self._session

    def fault(self) -> str | None:
        """Why the link is not serving the contract now, or None while it is.

        Asks Zenoh whether it closed the session (a call into Zenoh): not for the control
        loop, which reads :meth:`last_fault` instead.
        """
        self._zenoh_closed = self._session_closed()
        return self.last_fault()

    def last_fault(self) -> str | None:
        """:meth:`fault` as of the status thread's latest look at the session (at least
        every ``status_period``), without calling Zenoh: for every control tick.

        It reads flags and asks whether the link's threads are alive (a thread that died
        on an unexpected error) and whether the latest status publications all failed.
        """
        if self._closed:
            return "the Zenoh link is closed"
        if not self._opened or self._session is None or self._alive_token is None:
            return "the Zenoh session is not open"
        if self._zenoh_closed:
            return "Zenoh closed the session"
        dead = [t.name for t in self._threads if not t.is_alive()]
        if dead:
            return f"Zenoh link thread(s) stopped: {', '.join(dead)}"
        if self._publish_failures >= PUBLISH_FAILURES:
            return f"the last {self._publish_failures} status publications failed"
        return None

    def _session_closed(self) -> bool:
        session = self._session
        if session is None:
            return False
        try:
            return bool(session.is_closed())
        except Exception:  # a session Zenoh no longer knows is a closed one
            return True

    def stats(self) -> LinkStats:
        """A snapshot of the counters."""
        return LinkStats(
            arrived=self._mailbox.arrived, shed=self._mailbox.shed, **dataclasses.asdict(self._n)
        )

    # ----------------------------------------------------------------- Zenoh's threads

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Zenoh's thread: copy and hand over, nothing else (no Zenoh call, no port call).
        try:
            origin = "zenoh"
            info = sample.source_info
            if info is not None:
                origin = f"zenoh session {info.source_id.zid}"
            self._mailbox.offer(str(sample.key_expr), sample.payload.to_bytes(), origin)
        except Exception:  # never let a bad sample kill Zenoh's callback
            log.exception("zenoh: could not take a sample")

    # ----------------------------------------------------------------- our threads

    def _run_requests(self) -> None:
        last_report = self._clock()
        while True:
            item = self._mailbox.take(self._clock)
            if item is None:
                return
            key_expr, payload, origin = item
            self._handle_request(key_expr, payload, origin)
            if self._clock() - last_report >= SHED_REPORT_PERIOD:
                self._report_shed()
                last_report = self._clock()

    def _handle_request(self, key_expr: str, payload: bytes, origin: str) -> None:
        try:
            kind, user, request = parse_request(self.chair_id, key_expr, payload)
        except PayloadError as err:
            self._n.rejected += 1
            self._call_port(self.port.record_rejected, key_expr, str(err))
            return
        self._n.forwarded += 1
        if isinstance(request, PreferencePayload):
            outcome = self._call_port(self.port.request_preference, user, request, origin)
        else:
            outcome = self._call_port(self.port.request_mode, user, request, origin)
        if outcome is not None and outcome.accepted:
            self._n.accepted += 1
        log.debug("zenoh: %s from %s (%s): %s", kind, user, origin, outcome)

    def _call_port(self, method: Callable[..., Any], *args: Any) -> Any:
        start = time.perf_counter()
        try:
            return method(*args)
        except Exception:
            self._n.port_errors += 1
            log.exception(
                "zenoh: the control port raised in %s", getattr(method, "__name__", method)
            )
            return None
        finally:
            self._n.max_port_call = max(self._n.max_port_call, time.perf_counter() - start)

    def _report_shed(self) -> None:
        shed = self._mailbox.shed
        new, self._shed_reported = shed - self._shed_reported, shed
        if new > 0:
            self._call_port(self.port.record_shed, new)

    def _run_status(self) -> None:
        period = self.settings.status_period
        spacing = self.settings.status_min_interval
        last = -math.inf
        while not self._stop.is_set():
            status = self._slot.get(timeout=max(0.0, last + period - self._clock()))
            if self._stop.is_set():
                return
            self._zenoh_closed = self._session_closed()  # for last_fault, off the loop
            # Coalesce: wait out the spacing, then publish the newest status there is.
            gap = last + spacing - self._clock()
            if gap > 0 and self._stop.wait(gap):
                return
            status = self._slot.get(timeout=0) or status
            if status is None:
                status = self._call_port(self.port.status)
                if status is None:
                    last = self._clock()
                    continue
            self._publish(status)
            last = self._clock()

    def _publish(self, status: StatusPayload) -> None:
        stamped = status.model_copy(update={"seq": self._n.published})
        try:
            self._publisher.put(stamped.model_dump_json())
        except Exception:
            self._publish_failures += 1
            if not self._stop.is_set() and self._publish_failures <= PUBLISH_FAILURES:
                log.exception("zenoh: could not publish the status")
            return
        self._publish_failures = 0
        self._n.published += 1

    def _run_queries(self) -> None:
        queryable = self._queryable
        try:
            for query in queryable:
                with query:
                    self._answer(query)
        except Exception:
            if not self._stop.is_set():
                log.exception("zenoh: the policies queryable stopped")

    def _answer(self, query: zenoh.Query) -> None:
        import zenoh  # noqa: PLC0415

        self._n.queries += 1
        reply: BaseModel
        try:
            target = parse_target(query.parameters.get("target"))
            found = self._call_port_raising(self.port.policies, target)
            reply = found if found is not None else ErrorReply(error="no Pareto set is loaded")
        except ValueError as err:
            reply = ErrorReply(error=str(err))
        except Exception:
            log.exception("zenoh: the control port raised in policies")
            reply = ErrorReply(error="the daemon could not answer (internal error)")
        try:
            if isinstance(reply, ErrorReply):
                query.reply_err(reply.model_dump_json(), encoding=zenoh.Encoding.APPLICATION_JSON)
            else:
                query.reply(
                    key(self.chair_id, "policies"),
                    reply.model_dump_json(),
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                )
        except Exception:
            log.exception("zenoh: could not reply to a policies query")

    def _call_port_raising(self, method: Callable[..., Any], *args: Any) -> Any:
        start = time.perf_counter()
        try:
            return method(*args)
        finally:
            self._n.max_port_call = max(self._n.max_port_call, time.perf_counter() - start)
