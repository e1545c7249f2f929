"""The registry of control laws: every law is registered here once, and everything that
lists, chooses or builds laws by name reads it -- the command line's ``--law`` and
``--accel-law`` (choices and help), ``cybercarpet list``,
:func:`~cybercarpet.control.controller_from_names` and the live config's law names.

Adding a law touches one place: write its specification (a frozen dataclass deriving from
:class:`~cybercarpet.control.specs.FeedbackSpec` or
:class:`~cybercarpet.control.specs.AccelerationSpec`, see there) and decorate it with
:func:`register`.  A law compiled into the controller kernel gives its ``kernel_id`` (its
branch in :func:`cybercarpet.control.step.controller_step`, which reads the parameters its
``pack()`` returns); a law written in Python instead overrides ``build()`` to return its own
:class:`~cybercarpet.control.interface.StepController`, which the simulator, the replay and
the live loop run through the same step interface.

Numba-free (importing this module compiles and imports no kernel).
"""

from __future__ import annotations

from typing import Any

#: Velocity-level (feedback) laws by name, in registration order.
FEEDBACK_LAWS: dict[str, Any] = {}
#: Acceleration-level laws of paper 2 by name, in registration order.
ACCELERATION_LAWS: dict[str, Any] = {}
#: Building blocks that are not laws but are listed with them (dead zone, feedforward).
BLOCKS: dict[str, Any] = {}

_TABLES = {"feedback": FEEDBACK_LAWS, "acceleration": ACCELERATION_LAWS, "block": BLOCKS}


def register(spec: Any) -> Any:
    """Register a law specification class under its ``name`` (a class decorator).

    The class must carry ``kind`` (``"feedback"``, ``"acceleration"`` or ``"block"``), a
    ``name`` usable on the command line, a one-line ``help`` and its ``equation``
    reference.  Raises ValueError for a missing attribute or a name already taken.
    """
    kind = getattr(spec, "kind", None)
    if kind not in _TABLES:
        raise ValueError(f"{spec!r}: kind must be one of {', '.join(_TABLES)}, got {kind!r}")
    for attr in ("name", "help", "equation"):
        value = getattr(spec, attr, None)
        if not (isinstance(value, str) and value.strip()):
            raise ValueError(f"{spec.__name__}.{attr} must be a non-empty string")
    name = spec.name
    if name != name.strip() or " " in name or name.startswith("-"):
        raise ValueError(f"{spec.__name__}.name {name!r} must be one word, usable as an option")
    if kind == "feedback":
        _check_feedback(spec)
    taken = {n for table in _TABLES.values() for n in table}
    if name in taken:
        raise ValueError(f"a law or block named {name!r} is already registered")
    _TABLES[kind][name] = spec
    return spec


def _check_feedback(spec: Any) -> None:
    """A feedback law's class attributes: its ``level`` and its ``tunable`` fields."""
    level = getattr(spec, "level", "velocity")
    if level not in ("velocity", "acceleration"):
        raise ValueError(f"{spec.__name__}.level must be 'velocity' or 'acceleration', "
                         f"got {level!r}")  # fmt: skip
    fields = set(getattr(spec, "__dataclass_fields__", ()))
    tunable = tuple(getattr(spec, "tunable", ()))
    bad = [n for n in tunable if n not in fields]
    if bad:
        raise ValueError(f"{spec.__name__}.tunable names {', '.join(bad)}, not fields of the "
                         f"law (fields: {', '.join(sorted(fields)) or 'none'})")  # fmt: skip


def standalone_laws() -> tuple[str, ...]:
    """The feedback laws that build their own controller (not compiled, not composable:
    :meth:`~cybercarpet.control.specs.FeedbackSpec.standalone`)."""
    return tuple(n for n, s in FEEDBACK_LAWS.items() if s.standalone())


def law_fields(name: str) -> tuple[str, ...]:
    """The parameters (dataclass fields) of the feedback law ``name``: what ``--param`` and
    the live config's ``[controller]`` keys may set."""
    return tuple(getattr(feedback_law(name), "__dataclass_fields__", ()))


def unregister(name: str) -> None:
    """Remove the law or block ``name`` (for tests that register a law of their own)."""
    for table in _TABLES.values():
        table.pop(name, None)


def feedback_law(name: str) -> Any:
    """The feedback-law specification class called ``name``; ValueError names the choices."""
    try:
        return FEEDBACK_LAWS[name]
    except KeyError:
        raise ValueError(
            f"unknown law {name!r}; choose one of {', '.join(FEEDBACK_LAWS)}"
        ) from None


def acceleration_law(name: str) -> Any:
    """The acceleration-law specification class called ``name``."""
    try:
        return ACCELERATION_LAWS[name]
    except KeyError:
        raise ValueError(
            f"unknown acceleration law {name!r}; choose one of {', '.join(ACCELERATION_LAWS)}"
        ) from None


def acceleration_bases() -> tuple[str, ...]:
    """The feedback laws an acceleration law can be built on (paper 2: the smooth law)."""
    return tuple(n for n, s in FEEDBACK_LAWS.items() if s.acceleration_base)


def choices_help(kind: str) -> str:
    """``name: equation`` for every registered law of ``kind``, for an option's help."""
    return "; ".join(f"{n}: {s.equation}" for n, s in _TABLES[kind].items())


def catalogue() -> list[tuple[str, str]]:
    """``(name, one line)`` for every law and block, as ``cybercarpet list`` prints them:
    the feedback laws, the building blocks, then the acceleration laws."""
    return [
        (n, f"{s.help} -- {s.equation}")
        for kind in ("feedback", "block", "acceleration")
        for n, s in _TABLES[kind].items()
    ]


# the laws register themselves on import (at the end: their modules import register); the
# papers' laws (specs) first, then, at the end of specs, the laws built on its base classes
from cybercarpet.control import specs as _papers_laws  # noqa: E402,F401
