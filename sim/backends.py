"""Shuttle-run backends by name, imported only when chosen (python-can's interface registry).

``pymunk`` is the physics-accurate backend of :mod:`paretochair.sim.pymunk_backend`;
``kernel`` is the fast batched kernel of :mod:`paretochair.sim.kernel`, for evolution.
A backend's module is imported when it is first asked for, so choosing ``pymunk`` never
pays for numba, and a backend whose module is missing or broken fails with a message
that says which one and why.
"""

from __future__ import annotations

import importlib
from typing import Any, cast

from .errors import SimError
from .shuttle import Backend

#: name -> (module, class). The class is constructed with the options given by name.
BACKENDS: dict[str, tuple[str, str]] = {
    "pymunk": ("paretochair.sim.pymunk_backend", "PymunkBackend"),
    "kernel": ("paretochair.sim.kernel", "KernelBackend"),
}


class BackendError(SimError, ValueError):
    """An unknown backend name, a backend that cannot be loaded, or bad options for one."""


def backend_names() -> tuple[str, ...]:
    """The registered backend names, sorted."""
    return tuple(sorted(BACKENDS))


def load_backend(name: str, **options: Any) -> Backend:
    """Import and construct the backend registered as ``name``.

    Args:
        name: a key of :data:`BACKENDS`.
        **options: keyword arguments of the backend class's constructor.

    Raises:
        BackendError: for an unknown name (listing the valid ones), a module or class that
            cannot be imported, or options the class does not take.
    """
    if name not in BACKENDS:
        raise BackendError(
            f"unknown shuttle-run backend {name!r}; valid backends: {', '.join(backend_names())}"
        )
    module_name, class_name = BACKENDS[name]
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise BackendError(
            f"shuttle-run backend {name!r} is not available: cannot import {module_name} ({err})"
        ) from err
    cls = getattr(module, class_name, None)
    if cls is None:
        raise BackendError(f"shuttle-run backend {name!r}: {module_name} has no {class_name}")
    try:
        backend = cls(**options)
    except TypeError as err:
        raise BackendError(f"shuttle-run backend {name!r}: bad options {options}: {err}") from err
    return cast(Backend, backend)
