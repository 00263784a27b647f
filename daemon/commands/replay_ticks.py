"""``paretochair replay-ticks FILE``: re-run a tick recording and check every decision.

Rebuilds the controller from the recording's header (config, clinician's limits, the
Pareto set — read again from its path and checked against the recorded SHA-256, or
``--set`` when it has moved — and the latch at start), feeds it every recorded input and
compares each decision with the recorded one, bit for bit. Exit 0: every decision is
reproduced; 1: a mismatch (the first ones are printed, tick by tick), or the recording,
the set or the config cannot be used.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ...drivers.codec import Codec
from ...policies.schema import validate_document
from ...policies.setfile import load_set_file
from ..config import DaemonConfig
from ..errors import ConfigError, DaemonError
from ..limits import ClinicianLimits, LimitsError
from ..recorder import Recording, read_recording, same_decision
from ..service import build_runner
from ..tick import Controller, Decision
from ..timing import derive_timing
from . import help_of

#: Mismatches printed before giving up on listing them.
SHOWN = 5


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``replay-ticks`` sub-command."""
    p = sub.add_parser("replay-ticks", help=help_of("replay-ticks"))
    p.add_argument("file", help="the recording (recorder.path in the state directory)")
    p.add_argument("--set", default=None, help="the Pareto set file, if it has moved")
    p.set_defaults(handler=run)


def controller_for(recording: Recording, set_path: str | None, source: str) -> Controller:
    """The controller the recording was made with."""
    h = recording.header
    config = validate_document(DaemonConfig, h.config, f"{source}: header config", ConfigError)
    limits = validate_document(ClinicianLimits, h.limits, f"{source}: header limits", LimitsError)
    timing = derive_timing(Codec(), config)
    runner = None
    if h.set_sha256 is not None:
        path = Path(set_path or h.set_path or "")
        set_file = load_set_file(path)
        if set_file.sha256 != h.set_sha256:
            raise DaemonError(
                f"{path}: SHA-256 {set_file.sha256[:12]}... is not the recorded set's "
                f"({h.set_sha256[:12]}...)"
            )
        runner = build_runner(set_file.pset, set_file.sha256, config, limits, timing)
    return Controller(config, timing, limits, runner, set_fault=h.set_fault, latched=h.latched)


def run(args: argparse.Namespace) -> int:
    """Replay and compare."""
    recording = read_recording(args.file)
    controller = controller_for(recording, args.set, args.file)
    mismatches = 0
    for i, (inputs, recorded) in enumerate(recording.ticks):
        decided = controller.tick(inputs)
        if not same_decision(decided, recorded):
            mismatches += 1
            if mismatches <= SHOWN:
                print(f"tick {i} (t={inputs.now:.3f} s) differs:")
                for line in _differences(recorded, decided):
                    print(f"  {line}")
    n = len(recording.ticks)
    cut = ", the last record was cut short (ignored)" if recording.truncated else ""
    if mismatches:
        print(f"{args.file}: {mismatches} of {n} decisions differ{cut}")
        return 1
    print(f"{args.file}: all {n} decisions reproduced bit for bit{cut}")
    return 0


def _differences(recorded: Decision, decided: Decision) -> list[str]:
    out = []
    for name in Decision.__dataclass_fields__:
        a, b = getattr(recorded, name), getattr(decided, name)
        if repr(a) != repr(b):
            out.append(f"{name}: recorded {a!r}, replayed {b!r}")
    return out or ["(only in float bits)"]
