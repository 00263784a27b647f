"""``paretochair run``: the controller daemon.

::

    paretochair run --config FILE [--chair-id ID] [--zenoh-listen ENDPOINT ...]
                    [--manual-only] [--duration S]
    paretochair run --config FILE --sim WORLD [--sim-speed real-time|max|F] [--sim-log FILE]
                    [--joystick USER] [--enable-button] [--no-reset] [--duration S] ...
    paretochair run --config FILE --sim-clock [--duration S] ...

Without ``--sim`` the daemon opens the bus the config names (socketcan ``can0`` on the
chair) and ticks on the monotonic clock; simulated-time frames are ignored. With
``--sim WORLD`` the simulated chair (the HIL node) runs in the same process on a python-can
``virtual`` channel and the daemon ticks on its clock frames: the embedded default that
needs no hardware (``--sim-log`` writes every frame on that channel to a python-can log).
With ``--sim-clock`` the daemon opens the config's bus but ticks on the ``SimClock`` frames
of an external simulator on it (``paretochair sim run`` in another process, as in the
real-SocketCAN tier) instead of the monotonic clock: for simulation only, so it is refused
with ``--sim`` and on any bus but a ``vcan*`` SocketCAN interface or python-can's
``virtual`` one (on the chair, whoever sends clock frames would own the daemon's time).
The simulated person holds the e-stop reset key once at start (so the latch, which
starts set, clears) unless ``--no-reset``; SIGUSR1 holds it again, SIGUSR2 presses /
releases the e-stop.

Both serve the Zenoh contract (``zenoh:`` in the config; ``--zenoh-listen`` replaces its
``listen`` endpoints, with the same beyond-loopback check) and talk to systemd when
``$NOTIFY_SOCKET`` is set (READY=1 after the first command frame, WATCHDOG=1 after every
completed tick, STATUS=, RELOADING=1, STOPPING=1).

Signals are handled by a thread of their own (they are blocked in every other thread, so
no handler ever interrupts the control loop): SIGTERM and SIGINT stop the daemon — it
holds the chair on the hold ramp until standstill, sends three more hold frames in
standby and exits 0; SIGHUP reloads the config and the Pareto set, swapped in at
standstill (:meth:`~paretochair.daemon.service.Daemon.reload`). Exit 1: the config, the
limits or the bus could not be used (the message says which and where).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import logging
import math
import os
import signal
import threading
from collections.abc import Callable, Iterable, Mapping
from types import FrameType
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np

from ...sim.joystick import USERS, make_user
from ...sim.world import World, builtin_worlds, load_world
from ..config import LoadedConfig, load_config
from ..errors import DaemonError
from ..loop import TickReport
from ..notify import Notifier
from ..service import Daemon
from ..zenoh_config import override_listen
from . import help_of

if TYPE_CHECKING:  # the simulator (pymunk) is imported only by a run that drives one
    from ..simulation import InProcessChair

SubParsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"

log = logging.getLogger(__name__)

#: When the simulated person holds the reset key at start, and for how long (s).
RESET_AT, RESET_HOLD = 0.3, 0.3


def register(sub: SubParsers) -> None:
    """Add the ``run`` sub-command."""
    p = sub.add_parser("run", help=help_of("run"))
    p.add_argument("--config", required=True, help="the daemon's YAML config file")
    p.add_argument("--chair-id", default=None, help="override the config's chair_id")
    p.add_argument(
        "--zenoh-listen",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help="replace the config's zenoh.listen (repeat for several; beyond loopback only "
        "with the config's tls, auth and acl)",
    )
    p.add_argument(
        "--manual-only", action="store_true", help="ignore the Pareto set (the fallback unit)"
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        help="stop after S seconds (simulated with --sim or --sim-clock)",
    )
    p.add_argument(
        "--sim-clock",
        action="store_true",
        help="simulation only: tick on the SimClock frames of an external simulator on the "
        "config's bus (a vcan* or virtual bus only); --duration is then simulated seconds",
    )
    p.add_argument(
        "--sim",
        metavar="WORLD",
        default=None,
        help=f"drive a simulated chair in this process ({', '.join(builtin_worlds())} or a file)",
    )
    p.add_argument(
        "--sim-speed", default="real-time", help="with --sim: real-time, max, or a factor"
    )
    p.add_argument(
        "--sim-log",
        metavar="FILE",
        default=None,
        help="with --sim: write every frame on the simulated bus to FILE (.blf, .asc, ...)",
    )
    p.add_argument(
        "--joystick",
        default="none",
        choices=sorted(USERS),
        help="with --sim: the scripted user at the joystick (default none)",
    )
    p.add_argument(
        "--enable-button",
        action="store_true",
        help="with --sim: hold the enable / dead-man button (autonomous mode drives)",
    )
    p.add_argument(
        "--no-reset", action="store_true", help="with --sim: do not reset the e-stop at start"
    )
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """Run the daemon until its duration is over or a stop signal."""
    try:
        return _run(args)
    finally:
        # The interpreter's last garbage collections at exit walk every object numpy,
        # pydantic and pymunk made (~0.5 s here): freezing them keeps the exit within
        # the unit's promise of 1 s after standstill.
        gc.freeze()


def _run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.sim is None:
        used = [
            flag
            for flag, given in (
                ("--sim-speed", args.sim_speed != "real-time"),
                ("--sim-log", args.sim_log is not None),
                ("--joystick", args.joystick != "none"),
                ("--enable-button", args.enable_button),
                ("--no-reset", args.no_reset),
            )
            if given
        ]
        if used:
            raise DaemonError(f"{', '.join(used)} need --sim WORLD")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise DaemonError(f"--duration must be > 0 s, got {args.duration}")
    load = config_loader(args.config, args.chair_id, args.zenoh_listen)
    loaded = load()
    if args.sim_clock:
        check_sim_clock_bus(loaded, args.sim is not None)
    # From before the daemon exists until it is closed: a signal is never lost, and a
    # second SIGTERM while the daemon closes never kills it on the default action.
    with SignalThread() as signals:
        if args.sim is not None:
            return _run_simulated(args, loaded, load, signals)
        with Daemon(
            loaded,
            simulation=args.sim_clock,
            manual_only=args.manual_only,
            remote=True,
            notifier=Notifier(),
            reload_config=load,
        ) as daemon:
            signals.handle(_daemon_handlers(daemon))
            stop = lambda: daemon.request_stop("duration over")  # noqa: E731
            timer = None
            if args.sim_clock:
                _stop_at_sim_time(daemon, args.duration, stop)
            else:
                timer = _stop_after(args.duration, stop)
            try:
                daemon.run()
            finally:
                if timer is not None:
                    timer.cancel()
    return 0


def check_sim_clock_bus(loaded: LoadedConfig, with_sim: bool) -> None:
    """Refuse ``--sim-clock`` where it could be a chair's bus, or together with ``--sim``.

    Raises:
        DaemonError: naming the option and the bus.
    """
    if with_sim:
        raise DaemonError("--sim-clock and --sim exclude each other (--sim ticks on its own clock)")
    bus = loaded.config.bus
    if bus.interface == "virtual" or (
        bus.interface == "socketcan" and bus.channel.startswith("vcan")
    ):
        return
    raise DaemonError(
        f"--sim-clock is for simulation only: bus {bus.interface} {bus.channel!r} is neither "
        "a vcan* SocketCAN interface nor python-can's virtual bus"
    )


def _stop_at_sim_time(daemon: Daemon, duration: float | None, stop: Callable[[], None]) -> None:
    """With ``--sim-clock``: stop once the simulated clock reaches ``duration``."""
    if duration is None:
        return
    fired = [False]

    def on_report(report: TickReport) -> None:
        if not fired[0] and daemon.ticker.clock() >= duration:
            fired[0] = True
            stop()

    daemon.loop.observe(on_report)


def config_loader(
    path: str, chair_id: str | None, listen: list[str] | None
) -> Callable[[], LoadedConfig]:
    """Reads the config with the command line's overrides (at start and at every reload).

    Raises (when called):
        ConfigError: the file, or an override, is refused (``--zenoh-listen`` beyond
            loopback without the config's tls, auth and acl, naming the flag).
    """

    def load() -> LoadedConfig:
        overrides = {} if chair_id is None else {"chair_id": chair_id}
        loaded = load_config(path, **overrides)
        if listen:
            zenoh = override_listen(loaded.config.zenoh, listen)
            loaded = LoadedConfig(loaded.config.model_copy(update={"zenoh": zenoh}), loaded.source)
        return loaded

    return load


def simulated_chair(
    world: World,
    loaded: LoadedConfig,
    speed: float,
    *,
    joystick: str,
    enable: bool,
    seed: int = 0,
    log_path: str | None = None,
) -> InProcessChair:
    """The in-process simulated chair for ``loaded``'s daemon, its user starting neutral.

    The scripted user takes the stick only after the start-up checks could pass (a stick
    deflected at switch-on would, rightly, block the chair).
    """
    from ...sim.hil import HilConfig  # noqa: PLC0415
    from ..simulation import InProcessChair  # noqa: PLC0415

    chair = InProcessChair(
        world,
        HilConfig(joystick="none", speed=speed, enable_button=enable, seed=seed),
        0.02,
        log_path=log_path,
    )
    if joystick != "none":
        rng = np.random.default_rng(seed)
        user = make_user(joystick, world, rng)
        chair.at(RESET_AT + RESET_HOLD + 0.8, "user takes the stick", lambda: _hand(chair, user))
    return chair


def _hand(chair: InProcessChair, user: object) -> None:
    chair.node.user = user  # type: ignore[assignment]


def _run_simulated(
    args: argparse.Namespace,
    loaded: LoadedConfig,
    load: Callable[[], LoadedConfig],
    signals: SignalThread,
) -> int:
    from ...sim.hil import parse_speed  # noqa: PLC0415

    world = load_world(args.sim)
    speed = parse_speed(args.sim_speed)
    with (
        simulated_chair(
            world,
            loaded,
            speed,
            joystick=args.joystick,
            enable=args.enable_button,
            log_path=args.sim_log,
        ) as chair,
        Daemon(
            loaded,
            bus=chair.daemon_bus(),
            simulation=True,
            manual_only=args.manual_only,
            remote=True,
            notifier=Notifier(),
            reload_config=load,
        ) as daemon,
    ):
        if not args.no_reset:
            chair.at(RESET_AT, "reset key", lambda: chair.node.hold_estop_reset(RESET_HOLD))
        if args.duration is not None:
            chair.at(args.duration, "duration over", lambda: daemon.request_stop("duration over"))
        signals.handle({**_daemon_handlers(daemon), **_sim_handlers(chair)})
        chair.start(daemon.loop)
        daemon.run()
        chair.stop()
        summary = chair.node.summary()
    for line in summary.lines():
        print(line, flush=True)
    return 0


# --------------------------------------------------------------------------- signals

#: The signals ``paretochair run`` handles (the simulator's are ignored without --sim).
HANDLED = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGUSR1, signal.SIGUSR2)

SignalHandler = Callable[[signal.Signals], None]


def _no_op(signum: int, frame: FrameType | None) -> None:
    """The Python-level handler: nothing (the signal thread does the work)."""


class SignalThread:
    """Turns signals into calls from a thread of its own, for the ``with`` block.

    STYLE.md: signals become events of the daemon. A Python signal handler runs in the
    main thread between two bytecodes of whatever it is doing — with a lock of the
    notifier, the audit log or an ``Event`` held, for instance — so the handler installed
    here does nothing, and the C-level handler's wake-up byte
    (:func:`signal.set_wakeup_fd`) tells this thread which signal came; it calls that
    signal's handler. Masking the signals instead would not do: threads that exist before
    ``run`` (numpy's BLAS pool) would still take them, on the default action.

    Signals that arrive before the first :meth:`handle` are kept and handled then; later
    ones without a handler (SIGUSR1 without ``--sim``) are logged and ignored. Must be
    entered from the main thread.
    """

    def __init__(self, signals: Iterable[signal.Signals] = HANDLED) -> None:
        """Take ``signals`` (their handlers come with :meth:`handle`)."""
        self._signals = tuple(signals)
        self._handlers: dict[signal.Signals, SignalHandler] = {}
        self._early: list[signal.Signals] | None = []  # None once handlers are given
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="paretochair-signals", daemon=True)
        self._read = self._write = -1
        self._old_fd = -1
        self._old: dict[signal.Signals, Any] = {}

    def handle(self, handlers: Mapping[signal.Signals, SignalHandler]) -> None:
        """Call ``handlers[sig](sig)`` for each signal taken from now on (and before)."""
        with self._lock:
            self._handlers.update(handlers)
            early, self._early = self._early or [], None
        for sig in early:
            self._dispatch(sig)

    def __enter__(self) -> SignalThread:
        self._read, self._write = os.pipe()
        os.set_blocking(self._write, False)  # the C handler must never block
        self._old_fd = signal.set_wakeup_fd(self._write, warn_on_full_buffer=False)
        self._old = {sig: signal.signal(sig, _no_op) for sig in self._signals}
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, previous in self._old.items():
            signal.signal(sig, previous)
        signal.set_wakeup_fd(self._old_fd)
        os.write(self._write, b"\0")  # not a signal number: the thread's end
        self._thread.join()
        os.close(self._write)
        os.close(self._read)

    def _run(self) -> None:
        while True:
            data = os.read(self._read, 64)
            for number in data:
                if number == 0:
                    return
                with contextlib.suppress(ValueError):
                    self._dispatch(signal.Signals(number))

    def _dispatch(self, sig: signal.Signals) -> None:
        with self._lock:
            handler = self._handlers.get(sig)
            if handler is None and self._early is not None:
                self._early.append(sig)
                return
        if handler is None:
            log.warning("%s received and ignored", sig.name)
            return
        log.info("%s received", sig.name)
        try:
            handler(sig)
        except Exception:
            log.exception("handling %s failed", sig.name)


def _daemon_handlers(daemon: Daemon) -> dict[signal.Signals, SignalHandler]:
    def stop(sig: signal.Signals) -> None:
        daemon.request_stop(sig.name)

    def reload(sig: signal.Signals) -> None:
        daemon.request_reload()  # checked in a thread of its own: SIGTERM is never behind it

    return {signal.SIGTERM: stop, signal.SIGINT: stop, signal.SIGHUP: reload}


def _sim_handlers(chair: InProcessChair) -> dict[signal.Signals, SignalHandler]:
    pressed = [False]

    def reset(sig: signal.Signals) -> None:
        chair.node.hold_estop_reset(RESET_HOLD)

    def toggle(sig: signal.Signals) -> None:
        pressed[0] = not pressed[0]
        (chair.node.press_estop if pressed[0] else chair.node.release_estop)()

    return {signal.SIGUSR1: reset, signal.SIGUSR2: toggle}


def _stop_after(seconds: float | None, stop: Callable[[], None]) -> threading.Timer | None:
    if seconds is None:
        return None
    timer = threading.Timer(seconds, stop)
    timer.daemon = True
    timer.start()
    return timer
