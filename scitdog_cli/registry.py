"""Experiment types by name: one table, filled by the types themselves.

Like python-can's interface table, the rest of the program asks for an experiment type by the
name an experiment file gives (``type: impact``) and never branches on it. A type is an object
(see :class:`scitdog_cli.experiments.base.ExperimentType`) that owns its inputs schema, setup,
controller, per-tick hooks, metrics, figures and tables.

Types register themselves with :func:`register` when their module is imported. Discovery imports
every module of the built-in package ``scitdog_cli.experiments`` (so a new type is one new file
there plus an experiment YAML, with no edit elsewhere) and every entry point of the group
``scitdog.experiment_types`` (a type in another installed package). This module sits at the
bottom of the layers: it imports the plugin modules by name, at run time, only in
:func:`discover`.
"""
from __future__ import annotations

import importlib
import pkgutil
from importlib.metadata import entry_points
from typing import Any

BUILTIN_PACKAGE = "scitdog_cli.experiments"
ENTRY_POINT_GROUP = "scitdog.experiment_types"

_TYPES: dict[str, Any] = {}
_discovered = False


def register(experiment_type: Any) -> Any:
    """Add a type (an object with a ``name``) to the table; returns it (usable as a decorator
    on an instance-returning expression). A second type of the same name replaces the first."""
    name = getattr(experiment_type, "name", None)
    if not isinstance(name, str) or not name:
        raise ValueError(f"an experiment type needs a non-empty name, got {name!r}")
    _TYPES[name] = experiment_type
    return experiment_type


def unregister(name: str) -> None:
    _TYPES.pop(name, None)


def discover() -> None:
    """Import the built-in type modules and the installed entry points (once per process)."""
    global _discovered
    if _discovered:
        return
    _discovered = True
    pkg = importlib.import_module(BUILTIN_PACKAGE)
    for mod in pkgutil.iter_modules(pkg.__path__):
        if not mod.name.startswith("_") and mod.name != "base":
            importlib.import_module(f"{BUILTIN_PACKAGE}.{mod.name}")
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        ep.load()


def experiment_type(name: str) -> Any:
    """The registered type called ``name``; KeyError (with the known names) if there is none."""
    if name not in _TYPES:
        discover()
    try:
        return _TYPES[name]
    except KeyError:
        from .errors import did_you_mean

        raise KeyError(f"unknown experiment type {name!r}{did_you_mean(str(name), _TYPES)}; known: "
                       f"{', '.join(sorted(_TYPES))}") from None


def experiment_types() -> dict[str, Any]:
    discover()
    return dict(_TYPES)
