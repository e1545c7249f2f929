"""The specifications of the papers' control laws: validated, immutable, numba-free.

One frozen dataclass per law.  It checks its parameters once, at construction, with an
error that names the field; it carries its registry ``name``, a one-line ``help`` and its
``equation`` reference; and ``pack()`` returns its parameters in the order its branch of the
compiled step reads them from its block of the parameter array
(:mod:`cybercarpet.control.layout`).  The arithmetic lives in
:mod:`cybercarpet.control.laws` and :func:`cybercarpet.control.step.controller_step`.

Every class here is registered once, with :func:`cybercarpet.control.registry.register`.
To add a law, derive from :class:`FeedbackSpec` (or :class:`AccelerationSpec`), give
``kind``-specific class attributes and either a ``kernel_id`` (a compiled law: its scalar
kernel in ``laws.py`` and its branch in ``controller_step``) or a ``build()`` that returns a
:class:`~cybercarpet.control.interface.StepController` written in Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

from cybercarpet.control import layout as _L
from cybercarpet.control.registry import register

if TYPE_CHECKING:
    from cybercarpet.control.interface import StepController
    from cybercarpet.plant.profiles import PlatformProfile


def _positive(owner: str, name: str, value: float) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.{name} must be a number, got {value!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{owner}.{name} must be a finite number > 0, got {value!r}")
    return value


# --- the kinds of specification ------------------------------------------------------------


class FeedbackSpec:
    """Base of the velocity-level (feedback) laws.

    Class attributes: ``name`` (registry and ``--law`` name), ``help`` (one line),
    ``equation`` (where the papers give it), ``kernel_id`` (its branch of the compiled step,
    ``None`` for a law that is not compiled and overrides :meth:`build`),
    ``acceleration_base`` (True if paper 2's acceleration laws can be built on it: its
    ``pack()`` must then start with the gain ``k`` of the smooth law's rate),
    ``composable`` (False for a law that takes no feedforward and no dead zone),
    ``default_deadzone_m`` (the dead zone ``(r_off, r_on)`` the command line gives the law
    unless told otherwise, or None), ``level`` (the command level of the controller
    :meth:`build` returns: ``"velocity"`` for the compiled laws here, whose acceleration level
    is an :class:`AccelerationSpec` on top), ``tunable`` (the fields holding gains that the
    benchmark's tuner may scale, :func:`cybercarpet.analysis.bench.tune`).

    A **standalone** law -- a controller written in Python (or built on a solver) rather than
    a branch of the compiled step -- has ``kernel_id = None`` and ``composable = False``: it
    takes no dead zone, feedforward or acceleration law of the papers, its own fields are its
    parameters (``--param NAME=VALUE``, the keys of the live config's ``[controller]``), and
    :meth:`build` returns its :class:`~cybercarpet.control.interface.StepController`, given
    the platform profile whose bounds it is to respect by design.
    """

    kind: ClassVar[str] = "feedback"
    name: ClassVar[str]
    help: ClassVar[str]
    equation: ClassVar[str]
    kernel_id: ClassVar[int | None] = None
    acceleration_base: ClassVar[bool] = False
    composable: ClassVar[bool] = True
    default_deadzone_m: ClassVar[tuple[float, float] | None] = None
    level: ClassVar[str] = "velocity"
    tunable: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def standalone(cls) -> bool:
        """True for a law that builds its own controller (class doc): not compiled, not
        composable with the papers' building blocks."""
        return cls.kernel_id is None and not cls.composable

    def pack(self) -> tuple[float, ...]:
        """The law's parameters in the order its kernel branch reads them."""
        return ()

    def build(
        self,
        *,
        rate_hz: float = 1000.0,
        platform: PlatformProfile | None = None,
        deadzone: DeadZone | None = None,
        feedforward: Feedforward | None = None,
        acceleration: AccelerationSpec | None = None,
    ) -> StepController:
        """The controller running this law at ``rate_hz``: for a compiled law the
        :class:`~cybercarpet.control.Controller` (imported here: it compiles kernels), which
        ignores ``platform`` (the platform's drives bound what it commands, the supervisor
        clips it live); a standalone law overrides this and reads its bounds from
        ``platform`` (None: the ideal, unbounded platform)."""
        from cybercarpet.control.controllers import Controller

        return Controller(
            feedback=self,  # type: ignore[arg-type]
            deadzone=deadzone,
            feedforward=feedforward,
            acceleration=acceleration,  # type: ignore[arg-type]
            rate_hz=rate_hz,
        )


class AccelerationSpec:
    """Base of the acceleration-level laws of paper 2 (on top of a velocity law whose class
    has ``acceleration_base``); ``pack()`` gives the kernel's ``K1, K2`` block."""

    kind: ClassVar[str] = "acceleration"
    name: ClassVar[str]
    help: ClassVar[str]
    equation: ClassVar[str]
    kernel_id: ClassVar[int]
    K: tuple[float, float]

    def pack(self) -> tuple[float, ...]:
        return tuple(self.K)


# --- feedback laws -------------------------------------------------------------------------


@register
@dataclass(frozen=True)
class NoControl(FeedbackSpec):
    """No control at all: the platform stays still (the baseline both papers quote)."""

    name = "none"
    help = "no control: the platform stays still"
    equation = "the baseline of both papers"
    kernel_id = _L.LAW_NONE
    composable = False


@register
@dataclass(frozen=True)
class DecouplingLaw(FeedbackSpec):
    """Input-output decoupling law, eqs. (4)-(5) of paper 1: ``v = kR/cos(alpha)``,
    ``omega = k tan(alpha)``.

    Singular on the Y_T axis: :meth:`Controller.step` and the simulator raise
    :class:`SingularityError` when ``|cos(alpha)| <= singular_tol`` or ``R = 0``.
    """

    k: float = 1.0
    singular_tol: float = 1e-6
    name = "iol"
    help = "input-output decoupling law; singular where R cos(alpha) = 0 (Y_T axis, origin)"
    equation = "(4)-(5) of paper 1"
    kernel_id = _L.LAW_IOL

    def __post_init__(self) -> None:
        _positive(type(self).__name__, "k", self.k)
        _positive(type(self).__name__, "singular_tol", self.singular_tol)

    def pack(self) -> tuple[float, ...]:
        return (self.k, self.singular_tol)


@register
@dataclass(frozen=True)
class DecouplingPILaw(FeedbackSpec):
    """Eqs. (4)-(5) with the integral action that paper 1 recalls (Sect. 3.3): a PI,
    ``u = -k p - k_i int p dt``, on the decoupled integrators ``p' = u``.

    ``k_i`` defaults to ``k^2 / 4`` (a critically damped double pole at ``-k/2``).
    """

    k: float = 1.0
    k_i: float | None = None
    singular_tol: float = 1e-6
    name = "iol-integral"
    help = "decoupling law plus integral action, k_i = k^2/4 by default"
    equation = "(4)-(5) and Sect. 3.3 of paper 1"
    kernel_id = _L.LAW_IOL_PI

    def __post_init__(self) -> None:
        _positive(type(self).__name__, "k", self.k)
        k_i = self.k**2 / 4.0 if self.k_i is None else self.k_i
        object.__setattr__(self, "k_i", _positive(type(self).__name__, "k_i", k_i))
        _positive(type(self).__name__, "singular_tol", self.singular_tol)

    def pack(self) -> tuple[float, ...]:
        assert self.k_i is not None  # set in __post_init__
        return (self.k, self.k_i, self.singular_tol)


@register
@dataclass(frozen=True)
class SignLaw(FeedbackSpec):
    """Sign-modified law, eqs. (6)-(7) of paper 1: ``v = kR sgn(cos alpha)``,
    ``omega = k sin(alpha) sgn(cos alpha)``; closed loop eq. (8)."""

    k: float = 1.0
    name = "sgn"
    help = "sign-modified law (dead zone 0.05/0.1 m on by default at the command line)"
    equation = "(6)-(7) of paper 1"
    kernel_id = _L.LAW_SGN
    default_deadzone_m = (0.05, 0.1)  # as in paper 1, Fig. 3

    def __post_init__(self) -> None:
        _positive(type(self).__name__, "k", self.k)

    def pack(self) -> tuple[float, ...]:
        return (self.k,)


@register
@dataclass(frozen=True)
class SmoothLaw(FeedbackSpec):
    """Smooth law, eqs. (10)-(11) of paper 1 (eqs. (7)-(8) of paper 2):
    ``v = kR^2 sgn(cos alpha)``, ``omega = kR sin(alpha) sgn(cos alpha)``; closed loop
    eq. (12).  The velocity reference of paper 2's acceleration laws."""

    k: float = 1.0
    name = "smooth"
    help = "smooth law, the velocity reference of paper 2's acceleration laws"
    equation = "(10)-(11) of paper 1 = (7)-(8) of paper 2"
    kernel_id = _L.LAW_SMOOTH
    acceleration_base = True

    def __post_init__(self) -> None:
        _positive(type(self).__name__, "k", self.k)

    def pack(self) -> tuple[float, ...]:
        return (self.k,)


# --- building blocks -----------------------------------------------------------------------


@register
@dataclass(frozen=True)
class DeadZone:
    """Dead zone with hysteresis around the origin, paper 1, Sect. 3.2.1: the feedback terms
    switch off when ``R < r_off_m`` and back on when ``R > r_on_m``; the feedforward is not
    affected.  The switch starts off, so the first sample turns it on if ``R > r_on_m``."""

    r_off_m: float = 0.05
    r_on_m: float = 0.1
    kind: ClassVar[str] = "block"
    name: ClassVar[str] = "deadzone"
    help: ClassVar[str] = "dead zone with hysteresis R_off/R_on on the feedback terms"
    equation: ClassVar[str] = "Sect. 3.2.1 of paper 1"

    def __post_init__(self) -> None:
        _positive("DeadZone", "r_off_m", self.r_off_m)
        _positive("DeadZone", "r_on_m", self.r_on_m)
        if self.r_on_m < self.r_off_m:
            raise ValueError(f"DeadZone.r_on_m ({self.r_on_m}) must be >= r_off_m ({self.r_off_m})")


@register
@dataclass(frozen=True)
class Feedforward:
    """Feedforward (13) of paper 1 fed by the velocity observer (14)-(15):
    ``v_f = [cos, sin] V_hat``, ``omega_f = sat([-sin, cos] V_hat / R)`` with
    ``|omega_f| <= wf_max_rad_s``; observer gain ``k_w`` [1/s]."""

    k_w: float = 10.0
    wf_max_rad_s: float = 2.0
    kind: ClassVar[str] = "block"
    name: ClassVar[str] = "feedforward"
    help: ClassVar[str] = "feedforward with the walker-velocity observer, |omega_f| saturated"
    equation: ClassVar[str] = "(13) and (14)-(15) of paper 1"

    def __post_init__(self) -> None:
        _positive("Feedforward", "k_w", self.k_w)
        _positive("Feedforward", "wf_max_rad_s", self.wf_max_rad_s)


# --- acceleration level ---------------------------------------------------------------------


def _gain_pair(owner: str, value: tuple[float, float]) -> tuple[float, float]:
    try:
        k1, k2 = (float(g) for g in value)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.K must be two numbers (K1, K2), got {value!r}") from None
    _positive(owner, "K[0]", k1)
    _positive(owner, "K[1]", k2)
    return k1, k2


@register
@dataclass(frozen=True)
class CascadedLaw(AccelerationSpec):
    """Cascaded acceleration law, eq. (20) of paper 2: ``u = xi1_d' - K (xi1 - xi1_d)``,
    ``K = diag(K1, K2)``, with the analytic ``xi1_d'`` of the smooth law plus feedforward."""

    K: tuple[float, float] = (20.0, 20.0)
    name = "cascaded"
    help = "cascaded acceleration law, K = diag(K1, K2)"
    equation = "(20) of paper 2"
    kernel_id = _L.ACC_CASCADED

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", _gain_pair("CascadedLaw", self.K))


@register
@dataclass(frozen=True)
class BacksteppingLaw(AccelerationSpec):
    """Backstepping acceleration law, eq. (16) of paper 2, with ``V1 = (x^2 + y^2) / 2``:
    ``u = xi1_d' - K (xi1 - xi1_d) - A^T dV1/dxi^T``; ``V2`` of eq. (13) is non-increasing
    for a standing walker."""

    K: tuple[float, float] = (20.0, 20.0)
    name = "backstepping"
    help = "backstepping acceleration law, K = diag(K1, K2)"
    equation = "(16) of paper 2"
    kernel_id = _L.ACC_BACKSTEPPING

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", _gain_pair("BacksteppingLaw", self.K))


# the standalone laws derive from FeedbackSpec: imported here, once it exists, so that they
# register whichever of specs and the registry is imported first
from cybercarpet.control import perceptual as _perceptual  # noqa: E402,F401,I001
from cybercarpet.control import predictive as _predictive  # noqa: E402,F401
