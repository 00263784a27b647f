"""The Pareto set file: one versioned, self-describing, checksummed (optionally signed) file.

Format (version 1) — UTF-8 JSON with an envelope around the content::

    {
      "format": "paretochair.pareto-set",
      "version": 1,
      "sha256": "<hex SHA-256 of canonical_json(content)>",
      "signature": null | {"alg": "hmac-sha256", "key_id": "<16 hex>", "value": "<64 hex>"},
      "content": {
        "objectives":  [{"name", "sense": "min"|"max", "unit", "description"}, ...],
        "constraints": [{"name", "description"}, ...],
        "policy": {"kind": "rnn", "n_hidden", "weight_bound",
                   "inputs":  [{"name", "full_scale", "unit"}, ...],
                   "outputs": [{"name", "low", "high", "unit"}, ...]}
                | {"kind": "fsc", "n_nodes", "logit_bound", "actions": [...],
                   "observations": [...]},
        "control_period": <seconds> | null,
        "limits": {"v_max" m/s, "omega_max" rad/s, "accel_max" m/s^2,
                   "alpha_max" rad/s^2} | null,
        "provenance": {"problem", "seed", "evaluations", "code_version", "created",
                       "world_sha256", "config"},
        "policies": [{"params": [...],
                      "mean": {objective: value}, "std": {objective: value},
                      "violations": {constraint: value}}, ...]
      }
    }

Why this shape:

* Per-policy values are keyed by objective and constraint name rather than stored as bare
  columns, so a file read by a person (or a diff) says what every number is, and a file
  whose columns were shuffled cannot be read silently wrong.
* Floats are written with ``repr`` precision (Python's JSON encoder), so a round trip is
  bit-exact (``-0.0`` and subnormals included). NaN and infinities are refused.
* ``sha256`` covers :func:`canonical_json` of the *parsed* content (sorted keys, no
  whitespace, UTF-8), so pretty-printing the file does not change it, while any change of
  a value does: accidental corruption is detected.
* ``signature`` (optional) is HMAC-SHA256 under a shared secret key over the domain
  string ``paretochair.pareto-set\\0v<version>\\0`` followed by the canonical content. The
  prefix binds the format and version into what is signed, so signed content cannot be
  replayed under another format or version. A checksum alone stops accidents; only the
  signature stops deliberate tampering, and only when the reader is given the key: with a
  key configured, an unsigned or wrongly signed file is refused. Without a key a signature
  is checked for shape but cannot be verified (:attr:`SetFile.verified` says so).

Reading checks, in order: size, UTF-8, JSON syntax (truncation is named as such),
duplicate keys, the envelope (format name, then version — the error lists the versions
this build reads), the checksum, the signature, then every key, type, shape and value of
the content. The :class:`~paretochair.policies.paretoset.ParetoSet` is built only after
every check passed, so a bad file is never half-loaded.

Writing is atomic (:func:`write_set`): the bytes go to a temporary file in the target's
directory, are flushed and ``fsync``-ed, renamed over the target with ``os.replace``, and
the directory is ``fsync``-ed so the rename itself is durable. A reader therefore sees the
old file or the new one, never a mix, whenever the writer dies. Writers to one directory
serialise on an ``flock`` of the directory itself (no lock file to leave behind). A writer
killed between creating its temporary file and renaming it leaves a stale
``.<name>.<16 hex>.tmp``; nothing ever reads it, and the next :func:`write_set` to the same
name deletes it (under the lock, so no live writer can still own it).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import hmac
import json
import math
import os
import re
import secrets
import stat
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from .errors import ParetoSetError, PolicyConfigError
from .fsc_spec import FSCSpec
from .objectives import Constraint, Objective
from .paretoset import ChairLimits, ParetoSet, PolicySpec, Provenance
from .rnn import InputSpec, OutputSpec, RNNSpec

#: The ``format`` value of every Pareto set file.
FORMAT = "paretochair.pareto-set"
#: The version this build writes.
VERSION = 1
#: The versions this build reads.
READABLE_VERSIONS: tuple[int, ...] = (1,)
#: The only signature algorithm.
SIGNATURE_ALG = "hmac-sha256"
#: Files larger than this are refused before parsing (a real set is well under 10 MiB).
MAX_FILE_BYTES = 64 * 1024 * 1024
#: Shortest signing key accepted, bytes (RFC 2104 advises at least the hash's 32 bytes).
MIN_KEY_BYTES = 16
#: How long a writer waits for another writer to the same directory, seconds.
LOCK_TIMEOUT_S = 30.0

_ENVELOPE_KEYS = ("format", "version", "sha256", "signature", "content")
_CONTENT_KEYS = (
    "objectives",
    "constraints",
    "policy",
    "control_period",
    "limits",
    "provenance",
    "policies",
)
_PROVENANCE_KEYS = (
    "problem",
    "seed",
    "evaluations",
    "code_version",
    "created",
    "world_sha256",
    "config",
)
_LIMIT_KEYS = ("v_max", "omega_max", "accel_max", "alpha_max")
_HEX64 = re.compile(r"^[0-9a-f]{64}$")
_HEX16 = re.compile(r"^[0-9a-f]{16}$")
_T = TypeVar("_T")
#: Width up to which a record of scalars is written on one line.
_LINE = 100


@dataclass(frozen=True, eq=False)
class SetFile:
    """A Pareto set read from a file, with what the envelope said about it."""

    pset: ParetoSet
    """The set itself."""
    source: str
    """Where it was read from (a path, or a label for bytes)."""
    version: int
    """The file format version."""
    sha256: str
    """Hex SHA-256 of the canonical content (see :func:`digest`)."""
    key_id: str | None
    """Id of the key that signed the file, or None if it is unsigned."""
    verified: bool
    """True only if a key was given and the signature checked out against it."""


# --------------------------------------------------------------------------- public API


def canonical_json(content: Any) -> bytes:
    """The canonical bytes of a JSON value: sorted keys, no whitespace, UTF-8.

    This is what the checksum and the signature cover. Floats keep ``repr`` precision.
    """
    return json.dumps(
        content, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=True
    ).encode("utf-8")


def digest(pset: ParetoSet) -> str:
    """Hex SHA-256 of the set's canonical content: the same for equal sets, in any file."""
    return hashlib.sha256(canonical_json(set_to_content(pset))).hexdigest()


def key_id(key: bytes) -> str:
    """A short public fingerprint of a signing key (16 hex digits), to name it in files."""
    return hashlib.sha256(b"paretochair key id\0" + key).hexdigest()[:16]


def load_key(path: str | os.PathLike[str]) -> bytes:
    """Read a signing key file: its bytes, trailing ASCII whitespace removed.

    Removing the trailing whitespace lets a key made with ``openssl rand -hex 32 > key``
    (which ends in a newline) and one typed in an editor work the same for writer and
    reader.

    Raises:
        ParetoSetError: the file cannot be read, is not a regular file, other users may
            read or write it (``chmod o-rwx`` fixes that), or the key is empty or shorter
            than :data:`MIN_KEY_BYTES`.
    """
    where = os.fspath(path)
    try:
        with open(where, "rb") as fh:
            info = os.fstat(fh.fileno())
            if not stat.S_ISREG(info.st_mode):
                raise ParetoSetError(f"key file {where}: not a regular file")
            if info.st_mode & (stat.S_IROTH | stat.S_IWOTH):
                raise ParetoSetError(
                    f"key file {where}: other users may read or write it "
                    f"(mode {stat.S_IMODE(info.st_mode):04o}); run chmod o-rwx on it"
                )
            key = fh.read(MAX_FILE_BYTES).rstrip(b" \t\r\n")
    except IsADirectoryError as err:
        raise ParetoSetError(f"key file {where}: not a regular file") from err
    except OSError as err:
        raise ParetoSetError(f"key file {where}: cannot read it: {err.strerror}") from err
    if not key:
        raise ParetoSetError(f"key file {where}: the key is empty")
    if len(key) < MIN_KEY_BYTES:
        raise ParetoSetError(
            f"key file {where}: the key has {len(key)} bytes, at least {MIN_KEY_BYTES} needed"
        )
    return key


def encode_set(pset: ParetoSet, key: bytes | None = None) -> bytes:
    """The file's bytes for ``pset``, signed with ``key`` when one is given.

    Raises:
        ParetoSetError: the provenance holds something JSON cannot store exactly.
    """
    return _encode(pset, key)[0]


def _encode(pset: ParetoSet, key: bytes | None) -> tuple[bytes, str]:
    content = set_to_content(pset)
    try:
        body = canonical_json(content)
    except UnicodeEncodeError as err:
        raise ParetoSetError(f"the set holds text that is not valid Unicode: {err}") from err
    signature = None
    if key is not None:
        _check_key(key)
        signature = {
            "alg": SIGNATURE_ALG,
            "key_id": key_id(key),
            "value": _mac(key, VERSION, body),
        }
    sha256 = hashlib.sha256(body).hexdigest()
    envelope = {
        "format": FORMAT,
        "version": VERSION,
        "sha256": sha256,
        "signature": signature,
        "content": content,
    }
    return (_pretty(envelope, 0) + "\n").encode("utf-8"), sha256


def decode_set(data: bytes, source: str = "<bytes>", key: bytes | None = None) -> SetFile:
    """Check and decode a file's bytes; ``source`` names it in error messages.

    Raises:
        ParetoSetError: for any reason the module docstring lists; the message starts
            with ``source`` and names the offending key.
    """
    if key is not None:
        _check_key(key)
    envelope = _parse(data, source)
    version = _check_envelope(envelope, source)
    content = envelope["content"]
    body = canonical_json(content)
    _check_checksum(envelope["sha256"], body, source)
    signed_by, verified = _check_signature(envelope["signature"], key, version, body, source)
    pset = _content_to_set(content, _Where(source))
    return SetFile(
        pset=pset,
        source=source,
        version=version,
        sha256=hashlib.sha256(body).hexdigest(),
        key_id=signed_by,
        verified=verified,
    )


def load_set_file(path: str | os.PathLike[str], key: bytes | None = None) -> SetFile:
    """Read and check a Pareto set file (see :func:`decode_set`)."""
    where = os.fspath(path)
    try:
        with open(where, "rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except OSError as err:
        raise ParetoSetError(f"{where}: cannot read the Pareto set: {err.strerror}") from err
    if len(data) > MAX_FILE_BYTES:
        raise ParetoSetError(f"{where}: larger than {MAX_FILE_BYTES} bytes; not a Pareto set")
    return decode_set(data, where, key)


def read_set(path: str | os.PathLike[str], key: bytes | None = None) -> ParetoSet:
    """Read and check a Pareto set file and return the set."""
    return load_set_file(path, key).pset


def write_set(path: str | os.PathLike[str], pset: ParetoSet, key: bytes | None = None) -> str:
    """Write ``pset`` to ``path`` atomically (see the module docstring); return its digest.

    An existing file keeps its permission bits; a new one gets the usual ``0o666 & ~umask``.

    Raises:
        ParetoSetError: the set cannot be encoded, the directory is missing or not
            writable, or another writer holds the directory for longer than
            :data:`LOCK_TIMEOUT_S`. The old file, if any, is then left untouched.
    """
    data, sha256 = _encode(pset, key)
    atomic_write(path, data)
    return sha256


def atomic_write(path: str | os.PathLike[str], data: bytes) -> None:
    """Replace ``path`` by ``data`` atomically and durably (the primitive of :func:`write_set`).

    Raises:
        ParetoSetError: the directory is missing or not writable, or the lock could not
            be had; the old file, if any, is left untouched and no temp file remains.
    """
    target = Path(path)
    try:
        _atomic_write(target, data)
    except OSError as err:
        raise ParetoSetError(f"{target}: cannot write the Pareto set: {err}") from err


def check_compatible(pset: ParetoSet, control_period: float, limits: ChairLimits) -> None:
    """Refuse a set evolved under another control period or other chair limits.

    A policy evolved at one period is a different policy at another (DESIGN.md §3), and
    limits it never saw make its learned dynamics wrong. Values are compared with a
    relative tolerance of 1e-9, i.e. equal up to decimal-to-binary noise (``1/30`` vs
    ``0.0333333333333``), not "close enough".

    Raises:
        ParetoSetError: naming every mismatch, set value vs daemon value.
    """
    problems: list[str] = []
    if pset.control_period is None:
        problems.append("the set states no control period (policies of a discrete model)")
    elif not _same(pset.control_period, control_period):
        problems.append(
            f"control period {pset.control_period!r} s in the set, {control_period!r} s here"
        )
    if pset.limits is None:
        problems.append("the set states no chair limits")
    else:
        units = {"v_max": "m/s", "omega_max": "rad/s", "accel_max": "m/s²", "alpha_max": "rad/s²"}
        for name in _LIMIT_KEYS:
            ours, theirs = getattr(limits, name), getattr(pset.limits, name)
            if not _same(theirs, ours):
                unit = units[name]
                problems.append(f"{name} {theirs!r} {unit} in the set, {ours!r} {unit} here")
    if problems:
        raise ParetoSetError(
            "the Pareto set was evolved for another chair setup: " + "; ".join(problems)
        )


# --------------------------------------------------------------------------- set -> JSON


def set_to_content(pset: ParetoSet) -> dict[str, Any]:
    """The JSON content (the envelope's ``content``) describing ``pset``.

    Raises:
        ParetoSetError: the provenance holds a value JSON cannot store exactly.
    """
    names = pset.objective_names
    cnames = tuple(c.name for c in pset.constraints)
    policies = [
        {
            "params": pset.params[i].tolist(),
            "mean": dict(zip(names, pset.values[i].tolist(), strict=True)),
            "std": dict(zip(names, pset.spread[i].tolist(), strict=True)),
            "violations": dict(zip(cnames, pset.violations[i].tolist(), strict=True)),
        }
        for i in range(len(pset))
    ]
    limits = None
    if pset.limits is not None:
        limits = {name: float(getattr(pset.limits, name)) for name in _LIMIT_KEYS}
    return {
        "objectives": [
            {"name": o.name, "sense": o.sense, "unit": o.unit, "description": o.description}
            for o in pset.objectives
        ],
        "constraints": [{"name": c.name, "description": c.description} for c in pset.constraints],
        "policy": _spec_to_json(pset.spec),
        "control_period": None if pset.control_period is None else float(pset.control_period),
        "limits": limits,
        "provenance": _provenance_to_json(pset.provenance),
        "policies": policies,
    }


def _spec_to_json(spec: PolicySpec) -> dict[str, Any]:
    if isinstance(spec, RNNSpec):
        return {
            "kind": "rnn",
            "n_hidden": int(spec.n_hidden),
            "weight_bound": float(spec.weight_bound),
            "inputs": [
                {"name": s.name, "full_scale": float(s.full_scale), "unit": s.unit}
                for s in spec.inputs
            ],
            "outputs": [
                {"name": o.name, "low": float(o.low), "high": float(o.high), "unit": o.unit}
                for o in spec.outputs
            ],
        }
    return {
        "kind": "fsc",
        "n_nodes": int(spec.n_nodes),
        "logit_bound": float(spec.logit_bound),
        "actions": list(spec.actions),
        "observations": list(spec.observations),
    }


def _provenance_to_json(prov: Provenance) -> dict[str, Any]:
    where = "provenance"
    for name in ("problem", "code_version", "created", "world_sha256"):
        if not isinstance(getattr(prov, name), str):
            raise ParetoSetError(f"{where}.{name} must be a string")
    if prov.seed is not None and not _is_int(prov.seed):
        raise ParetoSetError(f"{where}.seed must be an integer or None, got {prov.seed!r}")
    if not _is_int(prov.evaluations) or prov.evaluations < 0:
        raise ParetoSetError(f"{where}.evaluations must be an integer >= 0")
    if not isinstance(prov.config, dict):
        raise ParetoSetError(f"{where}.config must be a dict")
    _check_exact_json(prov.config, f"{where}.config")
    return {
        "problem": prov.problem,
        "seed": None if prov.seed is None else int(prov.seed),
        "evaluations": int(prov.evaluations),
        "code_version": prov.code_version,
        "created": prov.created,
        "world_sha256": prov.world_sha256,
        "config": prov.config,
    }


def _check_exact_json(value: object, where: str) -> None:
    """Refuse what JSON would store inexactly (tuples, non-str keys, NaN, numpy scalars)."""
    if value is None or isinstance(value, bool | str):
        return
    if isinstance(value, int):
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ParetoSetError(f"{where} is {value!r}; only finite numbers can be stored")
        return
    if isinstance(value, list):
        for i, item in enumerate(value):
            _check_exact_json(item, f"{where}[{i}]")
        return
    if isinstance(value, dict):
        for k, item in value.items():
            if not isinstance(k, str):
                raise ParetoSetError(f"{where} has the key {k!r}; JSON keys must be strings")
            _check_exact_json(item, f"{where}[{k!r}]")
        return
    raise ParetoSetError(
        f"{where} is a {type(value).__name__}, which JSON cannot store exactly "
        "(use dict, list, str, int, float, bool or None)"
    )


def _pretty(value: Any, depth: int) -> str:
    """Indented JSON that stays readable: a genome or a small record is one line."""
    pad, inner = "  " * depth, "  " * (depth + 1)
    flat = not any(isinstance(v, dict | list) for v in _children(value))
    if isinstance(value, list) and flat:
        return _scalar(value)
    if isinstance(value, dict) and flat and len(pad) + len(_scalar(value)) <= _LINE:
        return _scalar(value)
    if isinstance(value, dict) and value:
        items = [f"{inner}{_scalar(k)}: {_pretty(v, depth + 1)}" for k, v in value.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(value, list) and value:
        items = [inner + _pretty(v, depth + 1) for v in value]
        return "[\n" + ",\n".join(items) + "\n" + pad + "]"
    return _scalar(value)


def _children(value: Any) -> list[Any]:
    if isinstance(value, dict):
        return list(value.values())
    if isinstance(value, list):
        return value
    return []


def _scalar(value: Any) -> str:
    return json.dumps(value, ensure_ascii=False, allow_nan=False, separators=(", ", ": "))


# --------------------------------------------------------------------------- envelope


class _DuplicateKeyError(ValueError):
    pass


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKeyError(k)
        out[k] = v
    return out


def _parse(data: bytes, source: str) -> Any:
    if not data.strip():
        raise ParetoSetError(f"{source}: the file is empty (truncated?)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ParetoSetError(
            f"{source}: not a Pareto set file: not UTF-8 text (byte {err.start})"
        ) from err
    try:
        # NaN/Infinity literals parse (to floats) so that the content checks can name
        # where they are; no key or value check lets a non-finite number through.
        return json.loads(text, object_pairs_hook=_no_duplicates)
    except _DuplicateKeyError as err:
        raise ParetoSetError(
            f"{source}: the key {err.args[0]!r} appears twice in one object"
        ) from err
    except json.JSONDecodeError as err:
        if err.pos >= len(text.rstrip()):
            raise ParetoSetError(
                f"{source}: truncated: the JSON ends early at line {err.lineno} column "
                f"{err.colno} (was the file cut short?)"
            ) from err
        raise ParetoSetError(
            f"{source}: not a Pareto set file: invalid JSON ({err.msg}) at line "
            f"{err.lineno} column {err.colno}"
        ) from err
    except RecursionError as err:
        raise ParetoSetError(f"{source}: not a Pareto set file: JSON nested too deeply") from err


def _check_envelope(envelope: Any, source: str) -> int:
    if not isinstance(envelope, dict):
        raise ParetoSetError(
            f"{source}: not a Pareto set file: the top level is {_kind(envelope)}, not an object"
        )
    fmt = envelope.get("format")
    if fmt != FORMAT:
        raise ParetoSetError(
            f"{source}: not a Pareto set file: format is {fmt!r}, expected {FORMAT!r}"
        )
    version = envelope.get("version")
    readable = ", ".join(str(v) for v in READABLE_VERSIONS)
    if not _is_int(version) or version not in READABLE_VERSIONS:
        raise ParetoSetError(
            f"{source}: format version {version!r} cannot be read by this build, "
            f"which reads version {readable}"
        )
    _exact_keys(envelope, _ENVELOPE_KEYS, _Where(source, "the envelope"))
    if not isinstance(envelope["content"], dict):
        raise ParetoSetError(f"{source}: content must be an object")
    return int(version)


def _check_checksum(recorded: Any, body: bytes, source: str) -> None:
    if not isinstance(recorded, str) or not _HEX64.match(recorded):
        raise ParetoSetError(f"{source}: sha256 must be 64 lowercase hex digits")
    actual = hashlib.sha256(body).hexdigest()
    if not hmac.compare_digest(recorded, actual):
        raise ParetoSetError(
            f"{source}: checksum mismatch: the content is corrupted "
            f"(file says sha256 {recorded[:12]}…, content hashes to {actual[:12]}…)"
        )


def _check_signature(
    signature: Any, key: bytes | None, version: int, body: bytes, source: str
) -> tuple[str | None, bool]:
    if signature is None:
        if key is not None:
            raise ParetoSetError(
                f"{source}: the file is not signed, but a signing key is configured: refused"
            )
        return None, False
    if not isinstance(signature, dict):
        raise ParetoSetError(f"{source}: signature must be null or an object")
    _exact_keys(signature, ("alg", "key_id", "value"), _Where(source, "signature"))
    alg, kid, value = signature["alg"], signature["key_id"], signature["value"]
    if alg != SIGNATURE_ALG:
        raise ParetoSetError(
            f"{source}: signature.alg is {alg!r}; this build knows only {SIGNATURE_ALG!r}"
        )
    if not isinstance(kid, str) or not _HEX16.match(kid):
        raise ParetoSetError(f"{source}: signature.key_id must be 16 lowercase hex digits")
    if not isinstance(value, str) or not _HEX64.match(value):
        raise ParetoSetError(f"{source}: signature.value must be 64 lowercase hex digits")
    if key is None:
        return kid, False
    if kid != key_id(key):
        raise ParetoSetError(
            f"{source}: signed with key {kid}, but the configured key is {key_id(key)}: refused"
        )
    if not hmac.compare_digest(value, _mac(key, version, body)):
        raise ParetoSetError(
            f"{source}: bad signature: the content was changed after signing: refused"
        )
    return kid, True


def _mac(key: bytes, version: int, body: bytes) -> str:
    message = FORMAT.encode() + b"\0v" + str(version).encode() + b"\0" + body
    return hmac.new(key, message, hashlib.sha256).hexdigest()


def _check_key(key: bytes) -> None:
    if not isinstance(key, bytes) or len(key) < MIN_KEY_BYTES:
        raise ParetoSetError(f"a signing key must be at least {MIN_KEY_BYTES} bytes")


# --------------------------------------------------------------------------- JSON -> set


@dataclass(frozen=True)
class _Where:
    """A location in a file, for error messages: ``<source>: <path> <problem>``."""

    source: str
    path: str = "content"

    def at(self, key: str | int) -> _Where:
        step = f"[{key}]" if isinstance(key, int) else f".{key}"
        return _Where(self.source, self.path + step)

    def error(self, problem: str) -> ParetoSetError:
        return ParetoSetError(f"{self.source}: {self.path} {problem}")


def _exact_keys(obj: dict[str, Any], keys: tuple[str, ...], where: _Where) -> None:
    missing = [k for k in keys if k not in obj]
    if missing:
        raise where.error(f"is missing the key{'s' if len(missing) > 1 else ''} {_list(missing)}")
    unknown = sorted(k for k in obj if k not in keys)
    if unknown:
        raise where.error(
            f"has the unknown key{'s' if len(unknown) > 1 else ''} {_list(unknown)} "
            f"(expected: {', '.join(keys)})"
        )


def _obj(value: Any, keys: tuple[str, ...], where: _Where) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise where.error(f"must be an object, got {_kind(value)}")
    _exact_keys(value, keys, where)
    return value


def _arr(value: Any, where: _Where) -> list[Any]:
    if not isinstance(value, list):
        raise where.error(f"must be a list, got {_kind(value)}")
    return value


def _str(value: Any, where: _Where) -> str:
    if not isinstance(value, str):
        raise where.error(f"must be a string, got {_kind(value)}")
    return value


def _int(value: Any, where: _Where, minimum: int) -> int:
    if not _is_int(value):
        raise where.error(f"must be an integer, got {_kind(value)}")
    if value < minimum:
        raise where.error(f"is {value}; it must be >= {minimum}")
    return int(value)


def _num(value: Any, where: _Where) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise where.error(f"must be a number, got {_kind(value)}")
    if not math.isfinite(value):
        raise where.error(f"is {value}; every number must be finite")
    return float(value)


def _positive(value: Any, where: _Where) -> float:
    x = _num(value, where)
    if x <= 0:
        raise where.error(f"is {x!r}; it must be > 0")
    return x


def _content_to_set(content: dict[str, Any], root: _Where) -> ParetoSet:
    _exact_keys(content, _CONTENT_KEYS, root)
    objectives = _read_objectives(content["objectives"], root.at("objectives"))
    constraints = _read_constraints(content["constraints"], root.at("constraints"))
    spec = _read_spec(content["policy"], root.at("policy"))
    period: float | None = None
    if content["control_period"] is not None:
        period = _positive(content["control_period"], root.at("control_period"))
    limits = _read_limits(content["limits"], root.at("limits"))
    if _is_rnn(spec) and period is None:
        raise root.at("control_period").error("is null, but an rnn set must state it")
    if _is_rnn(spec) and limits is None:
        raise root.at("limits").error("is null, but an rnn set must state them")
    provenance = _read_provenance(content["provenance"], root.at("provenance"))
    params, values, spread, violations = _read_policies(
        content["policies"], root.at("policies"), spec, objectives, constraints
    )
    try:
        return ParetoSet(
            objectives=objectives,
            spec=spec,
            params=params,
            values=values,
            spread=spread,
            constraints=constraints,
            violations=violations,
            control_period=period,
            limits=limits,
            provenance=provenance,
        )
    except (ParetoSetError, PolicyConfigError) as err:  # a rule the checks above missed
        raise ParetoSetError(f"{root.source}: {err}") from err


def _is_rnn(spec: PolicySpec) -> bool:
    return isinstance(spec, RNNSpec)


def _names(items: list[dict[str, Any]], where: _Where, kind: str) -> None:
    seen: set[str] = set()
    for i, item in enumerate(items):
        if item["name"] in seen:
            raise where.at(i).at("name").error(f"repeats the {kind} name {item['name']!r}")
        seen.add(item["name"])


def _read_objectives(value: Any, where: _Where) -> tuple[Objective, ...]:
    raw = _arr(value, where)
    if not raw:
        raise where.error("is empty; a set needs at least one objective")
    out = []
    for i, item in enumerate(raw):
        w = where.at(i)
        obj = _obj(item, ("name", "sense", "unit", "description"), w)
        sense = _str(obj["sense"], w.at("sense"))
        if sense not in ("min", "max"):
            raise w.at("sense").error(f"is {sense!r}; it must be 'min' or 'max'")
        out.append(
            _build(
                w,
                Objective,
                name=_str(obj["name"], w.at("name")),
                sense="min" if sense == "min" else "max",
                unit=_str(obj["unit"], w.at("unit")),
                description=_str(obj["description"], w.at("description")),
            )
        )
    _names(raw, where, "objective")
    return tuple(out)


def _read_constraints(value: Any, where: _Where) -> tuple[Constraint, ...]:
    raw = _arr(value, where)
    out = []
    for i, item in enumerate(raw):
        w = where.at(i)
        obj = _obj(item, ("name", "description"), w)
        out.append(
            _build(
                w,
                Constraint,
                name=_str(obj["name"], w.at("name")),
                description=_str(obj["description"], w.at("description")),
            )
        )
    _names(raw, where, "constraint")
    return tuple(out)


def _read_spec(value: Any, where: _Where) -> PolicySpec:
    if not isinstance(value, dict):
        raise where.error(f"must be an object, got {_kind(value)}")
    kind = value.get("kind")
    if kind == "rnn":
        obj = _obj(value, ("kind", "n_hidden", "weight_bound", "inputs", "outputs"), where)
        inputs = []
        for i, item in enumerate(_arr(obj["inputs"], where.at("inputs"))):
            w = where.at("inputs").at(i)
            o = _obj(item, ("name", "full_scale", "unit"), w)
            inputs.append(
                InputSpec(
                    name=_str(o["name"], w.at("name")),
                    full_scale=_positive(o["full_scale"], w.at("full_scale")),
                    unit=_str(o["unit"], w.at("unit")),
                )
            )
        outputs = []
        for i, item in enumerate(_arr(obj["outputs"], where.at("outputs"))):
            w = where.at("outputs").at(i)
            o = _obj(item, ("name", "low", "high", "unit"), w)
            outputs.append(
                OutputSpec(
                    name=_str(o["name"], w.at("name")),
                    low=_num(o["low"], w.at("low")),
                    high=_num(o["high"], w.at("high")),
                    unit=_str(o["unit"], w.at("unit")),
                )
            )
        n_hidden = _int(obj["n_hidden"], where.at("n_hidden"), 1)
        bound = _positive(obj["weight_bound"], where.at("weight_bound"))
        return _build(
            where,
            RNNSpec,
            n_hidden=n_hidden,
            inputs=tuple(inputs),
            outputs=tuple(outputs),
            weight_bound=bound,
        )
    if kind == "fsc":
        obj = _obj(value, ("kind", "n_nodes", "logit_bound", "actions", "observations"), where)
        actions = tuple(
            _str(a, where.at("actions").at(i))
            for i, a in enumerate(_arr(obj["actions"], where.at("actions")))
        )
        observations = tuple(
            _str(z, where.at("observations").at(i))
            for i, z in enumerate(_arr(obj["observations"], where.at("observations")))
        )
        n_nodes = _int(obj["n_nodes"], where.at("n_nodes"), 1)
        bound = _positive(obj["logit_bound"], where.at("logit_bound"))
        return _build(
            where,
            FSCSpec,
            n_nodes=n_nodes,
            actions=actions,
            observations=observations,
            logit_bound=bound,
        )
    raise where.at("kind").error(f"is {kind!r}; this build knows 'rnn' and 'fsc'")


def _read_limits(value: Any, where: _Where) -> ChairLimits | None:
    if value is None:
        return None
    obj = _obj(value, _LIMIT_KEYS, where)
    numbers = {name: _positive(obj[name], where.at(name)) for name in _LIMIT_KEYS}
    return ChairLimits(**numbers)


def _read_provenance(value: Any, where: _Where) -> Provenance:
    obj = _obj(value, _PROVENANCE_KEYS, where)
    seed = None if obj["seed"] is None else _int(obj["seed"], where.at("seed"), -(2**63))
    config = obj["config"]
    if not isinstance(config, dict):
        raise where.at("config").error(f"must be an object, got {_kind(config)}")
    _check_finite_tree(config, where.at("config"))
    return Provenance(
        problem=_str(obj["problem"], where.at("problem")),
        seed=seed,
        evaluations=_int(obj["evaluations"], where.at("evaluations"), 0),
        code_version=_str(obj["code_version"], where.at("code_version")),
        created=_str(obj["created"], where.at("created")),
        world_sha256=_str(obj["world_sha256"], where.at("world_sha256")),
        config=config,
    )


def _check_finite_tree(value: Any, where: _Where) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise where.error(f"is {value}; every number must be finite")
    if isinstance(value, list):
        for i, item in enumerate(value):
            _check_finite_tree(item, where.at(i))
    elif isinstance(value, dict):
        for k, item in value.items():
            _check_finite_tree(item, where.at(k))


def _read_policies(
    value: Any,
    where: _Where,
    spec: PolicySpec,
    objectives: tuple[Objective, ...],
    constraints: tuple[Constraint, ...],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    raw = _arr(value, where)
    if not raw:
        raise where.error("is empty; a set needs at least one policy")
    onames = tuple(o.name for o in objectives)
    cnames = tuple(c.name for c in constraints)
    kind = "rnn" if isinstance(spec, RNNSpec) else "fsc"
    params, values, spread, violations = [], [], [], []
    for i, item in enumerate(raw):
        w = where.at(i)
        obj = _obj(item, ("params", "mean", "std", "violations"), w)
        genome = _arr(obj["params"], w.at("params"))
        # Lengths are checked before any array is sized from the spec, so a file that
        # claims a huge network cannot make the reader allocate for it.
        if len(genome) != spec.n_params:
            raise w.at("params").error(
                f"has {len(genome)} values, the {kind} spec needs {spec.n_params}"
            )
        params.append([_num(x, w.at("params").at(j)) for j, x in enumerate(genome)])
        values.append(_named_numbers(obj["mean"], onames, w.at("mean"), minimum=None))
        spread.append(_named_numbers(obj["std"], onames, w.at("std"), minimum=0.0))
        violations.append(
            _named_numbers(obj["violations"], cnames, w.at("violations"), minimum=0.0)
        )
    p = len(raw)
    return (
        np.array(params, dtype=np.float64).reshape(p, spec.n_params),
        np.array(values, dtype=np.float64).reshape(p, len(onames)),
        np.array(spread, dtype=np.float64).reshape(p, len(onames)),
        np.array(violations, dtype=np.float64).reshape(p, len(cnames)),
    )


def _named_numbers(
    value: Any, names: tuple[str, ...], where: _Where, minimum: float | None
) -> list[float]:
    obj = _obj(value, names, where)
    out = []
    for name in names:
        x = _num(obj[name], where.at(name))
        if minimum is not None and x < minimum:
            raise where.at(name).error(f"is {x!r}; it must be >= {minimum!r}")
        out.append(x)
    return out


def _build(where: _Where, cls: Callable[..., _T], **fields: Any) -> _T:
    """Run a dataclass constructor, naming ``where`` if its own validation refuses."""
    try:
        return cls(**fields)
    except (PolicyConfigError, ParetoSetError) as err:
        raise where.error(f"is invalid: {err}") from err


# --------------------------------------------------------------------------- atomic write


def _atomic_write(target: Path, data: bytes) -> None:
    directory = target.parent if str(target.parent) else Path(".")
    dir_fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        with _locked(dir_fd, directory):
            _remove_stale_temps(directory, target.name)
            tmp = directory / f".{target.name}.{secrets.token_hex(8)}.tmp"
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
            try:
                with contextlib.suppress(FileNotFoundError):
                    os.fchmod(fd, stat.S_IMODE(os.stat(target).st_mode))
                with os.fdopen(fd, "wb", closefd=True) as fh:
                    fh.write(data)
                    fh.flush()
                    os.fsync(fh.fileno())
                os.replace(tmp, target)
            except BaseException:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
                raise
            os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


@contextlib.contextmanager
def _locked(dir_fd: int, directory: Path) -> Iterator[None]:
    deadline = time.monotonic() + LOCK_TIMEOUT_S
    while True:
        try:
            fcntl.flock(dir_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except OSError as err:
            if err.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise
            if time.monotonic() > deadline:
                raise OSError(
                    errno.EWOULDBLOCK, f"another writer has held {directory} for too long"
                ) from err
            time.sleep(0.01)
    try:
        yield
    finally:
        fcntl.flock(dir_fd, fcntl.LOCK_UN)


def stale_temp_files(directory: str | os.PathLike[str], name: str) -> list[Path]:
    """Temporary files a killed writer of ``name`` left in ``directory`` (for tests, ops)."""
    pattern = re.compile(r"^\." + re.escape(name) + r"\.[0-9a-f]{16}\.tmp$")
    return sorted(p for p in Path(directory).iterdir() if pattern.match(p.name))


def _remove_stale_temps(directory: Path, name: str) -> None:
    for path in stale_temp_files(directory, name):
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


# --------------------------------------------------------------------------- helpers


def _same(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=0.0)


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _kind(value: object) -> str:
    if value is None:
        return "null"
    return {
        bool: "a boolean",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "a list",
        dict: "an object",
    }.get(type(value), type(value).__name__)


def _list(names: list[str]) -> str:
    return ", ".join(repr(n) for n in names)
