"""Controller objects: validated, immutable descriptions of each law, composed into one
:class:`Controller` with explicit state and a single ``step``.

Every piece names the equation it implements; the arithmetic lives in
:mod:`cybercarpet.control.laws` and :func:`cybercarpet.control.step.controller_step`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from cybercarpet.control import step as _k


class SingularityError(ArithmeticError):
    """The decoupling law (4)-(5) of paper 1 was asked for a command where it is singular:
    ``x cos(theta) + y sin(theta) = R cos(alpha) = 0`` (walker on the Y_T axis or at the
    origin)."""


def _positive(owner: str, name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{owner}.{name} must be a finite number > 0, got {value!r}")
    return value


# --- feedback laws -------------------------------------------------------------------------


@dataclass(frozen=True)
class NoControl:
    """No control at all: the platform stays still (the baseline both papers quote)."""

    name = "none"
    law_id = _k.LAW_NONE


@dataclass(frozen=True)
class DecouplingLaw:
    """Input-output decoupling law, eqs. (4)-(5) of paper 1: ``v = kR/cos(alpha)``,
    ``omega = k tan(alpha)``.

    Singular on the Y_T axis: :meth:`Controller.step` and the simulator raise
    :class:`SingularityError` when ``|cos(alpha)| <= singular_tol`` or ``R = 0``.
    """

    k: float = 1.0
    singular_tol: float = 1e-6
    name = "iol"
    law_id = _k.LAW_IOL

    def __post_init__(self) -> None:
        _positive(type(self).__name__, "k", self.k)
        _positive(type(self).__name__, "singular_tol", self.singular_tol)


@dataclass(frozen=True)
class DecouplingPILaw:
    """Eqs. (4)-(5) with the integral action that paper 1 recalls (Sect. 3.3): a PI,
    ``u = -k p - k_i int p dt``, on the decoupled integrators ``p' = u``.

    ``k_i`` defaults to ``k^2 / 4`` (a critically damped double pole at ``-k/2``).
    """

    k: float = 1.0
    k_i: float | None = None
    singular_tol: float = 1e-6
    name = "iol-integral"
    law_id = _k.LAW_IOL_PI

    def __post_init__(self) -> None:
        _positive(type(self).__name__, "k", self.k)
        k_i = self.k**2 / 4.0 if self.k_i is None else self.k_i
        object.__setattr__(self, "k_i", _positive(type(self).__name__, "k_i", k_i))
        _positive(type(self).__name__, "singular_tol", self.singular_tol)


@dataclass(frozen=True)
class SignLaw:
    """Sign-modified law, eqs. (6)-(7) of paper 1: ``v = kR sgn(cos alpha)``,
    ``omega = k sin(alpha) sgn(cos alpha)``; closed loop eq. (8)."""

    k: float = 1.0
    name = "sgn"
    law_id = _k.LAW_SGN

    def __post_init__(self) -> None:
        _positive(type(self).__name__, "k", self.k)


@dataclass(frozen=True)
class SmoothLaw:
    """Smooth law, eqs. (10)-(11) of paper 1 (eqs. (7)-(8) of paper 2):
    ``v = kR^2 sgn(cos alpha)``, ``omega = kR sin(alpha) sgn(cos alpha)``; closed loop
    eq. (12)."""

    k: float = 1.0
    name = "smooth"
    law_id = _k.LAW_SMOOTH

    def __post_init__(self) -> None:
        _positive(type(self).__name__, "k", self.k)


FeedbackLaw = NoControl | DecouplingLaw | DecouplingPILaw | SignLaw | SmoothLaw
FEEDBACK_LAWS: dict[str, type] = {
    c.name: c for c in (NoControl, DecouplingLaw, DecouplingPILaw, SignLaw, SmoothLaw)
}


@dataclass(frozen=True)
class DeadZone:
    """Dead zone with hysteresis around the origin, paper 1, Sect. 3.2.1: the feedback terms
    switch off when ``R < r_off_m`` and back on when ``R > r_on_m``; the feedforward is not
    affected.  The switch starts off, so the first sample turns it on if ``R > r_on_m``."""

    r_off_m: float = 0.05
    r_on_m: float = 0.1

    def __post_init__(self) -> None:
        _positive("DeadZone", "r_off_m", self.r_off_m)
        _positive("DeadZone", "r_on_m", self.r_on_m)
        if self.r_on_m < self.r_off_m:
            raise ValueError(
                f"DeadZone.r_on_m ({self.r_on_m}) must be >= r_off_m ({self.r_off_m})"
            )


@dataclass(frozen=True)
class Feedforward:
    """Feedforward (13) of paper 1 fed by the velocity observer (14)-(15):
    ``v_f = [cos, sin] V_hat``, ``omega_f = sat([-sin, cos] V_hat / R)`` with
    ``|omega_f| <= wf_max_rad_s``; observer gain ``k_w`` [1/s]."""

    k_w: float = 10.0
    wf_max_rad_s: float = 2.0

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


@dataclass(frozen=True)
class CascadedLaw:
    """Cascaded acceleration law, eq. (20) of paper 2: ``u = xi1_d' - K (xi1 - xi1_d)``,
    ``K = diag(K1, K2)``, with the analytic ``xi1_d'`` of the smooth law plus feedforward."""

    K: tuple[float, float] = (20.0, 20.0)
    name = "cascaded"
    acc_id = _k.ACC_CASCADED

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", _gain_pair("CascadedLaw", self.K))


@dataclass(frozen=True)
class BacksteppingLaw:
    """Backstepping acceleration law, eq. (16) of paper 2, with ``V1 = (x^2 + y^2) / 2``:
    ``u = xi1_d' - K (xi1 - xi1_d) - A^T dV1/dxi^T``; ``V2`` of eq. (13) is non-increasing
    for a standing walker."""

    K: tuple[float, float] = (20.0, 20.0)
    name = "backstepping"
    acc_id = _k.ACC_BACKSTEPPING

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", _gain_pair("BacksteppingLaw", self.K))


ACCELERATION_LAWS: dict[str, type] = {c.name: c for c in (CascadedLaw, BacksteppingLaw)}


# --- measurement, command, state --------------------------------------------------------------


class Measurement(NamedTuple):
    """What the controller sees at one sample: tracker position, encoder angle, drive
    velocities (a named tuple, cheap to build at 1 kHz).  ``t_s`` is the time of the position
    measurement: the observer and the integral action advance by the interval between
    successive ``t_s`` and not at all when it does not grow (see
    :mod:`cybercarpet.control.step`)."""

    t_s: float
    x_m: float
    y_m: float
    theta_rad: float
    v_m_s: float = 0.0
    omega_rad_s: float = 0.0


class Command(NamedTuple):
    """One sample's output.  At velocity level (``Controller.level``) the command is
    ``(u0, u1) = (v [m/s], omega [rad/s])``; at acceleration level it is
    ``(a [m/s^2], eta [rad/s^2])``.  ``v_ref, omega_ref`` is the velocity law's output
    ``xi1_d`` (feedback + feedforward); ``deadzone_on`` is 1.0 while the feedback acts."""

    u0: float
    u1: float
    v_fb: float
    omega_fb: float
    v_ff: float
    omega_ff: float
    v_ref: float
    omega_ref: float
    vw_hat_x: float
    vw_hat_y: float
    deadzone_on: float


class ControllerState(NamedTuple):
    """The controller's explicit state, immutable: :meth:`Controller.step` returns a new one.

    The field order is the layout ``cybercarpet.control.step.C_*`` of the compiled step.
    """

    initialised: float = 0.0  # 1.0 once the first measurement has been seen
    prev_x_m: float = 0.0  # previous measurement (for the observer)
    prev_y_m: float = 0.0
    prev_theta_rad: float = 0.0
    prev_v_m_s: float = 0.0
    prev_omega_rad_s: float = 0.0
    vw_hat_x_m_s: float = 0.0  # walker-velocity estimate of eqs. (14)-(15)
    vw_hat_y_m_s: float = 0.0
    deadzone_on: float = 0.0  # dead-zone switch, Sect. 3.2.1 (1.0: feedback acting)
    int_x_m_s: float = 0.0  # integrals of x and y (decoupling law with integral action)
    int_y_m_s: float = 0.0
    prev_t_s: float = 0.0  # time of the previous measurement (the interval of the observer)

    @property
    def vw_hat(self) -> tuple[float, float]:
        return self.vw_hat_x_m_s, self.vw_hat_y_m_s

    @property
    def array(self) -> np.ndarray:
        """A fresh float array in the kernel layout."""
        return np.array(self, dtype=np.float64)


# --- the composed controller -----------------------------------------------------------------


@dataclass(frozen=True)
class Controller:
    """A complete platform controller, sampled at ``rate_hz`` (default 1 kHz).

    ``feedback`` is one of the velocity laws; ``deadzone`` applies to its terms only;
    ``feedforward`` adds eq. (13) with the observer (14)-(15); ``acceleration`` selects the
    acceleration level (paper 2) with a cascaded (20) or backstepping (16) law on top of the
    smooth velocity law.  The sample time lives here and nowhere else: the simulator and the
    live loop take it from the controller.
    """

    feedback: FeedbackLaw = field(default_factory=SmoothLaw)
    deadzone: DeadZone | None = None
    feedforward: Feedforward | None = field(default_factory=Feedforward)
    acceleration: CascadedLaw | BacksteppingLaw | None = None
    rate_hz: float = 1000.0
    params: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _positive("Controller", "rate_hz", self.rate_hz)
        fb = self.feedback
        if not isinstance(fb, NoControl | DecouplingLaw | DecouplingPILaw | SignLaw | SmoothLaw):
            raise ValueError(f"Controller.feedback must be a feedback law, got {fb!r}")
        if isinstance(fb, NoControl) and (self.feedforward or self.deadzone or self.acceleration):
            raise ValueError(
                "Controller: NoControl keeps the platform still; give it no feedforward, "
                "dead zone or acceleration law"
            )
        if self.acceleration is not None and not isinstance(fb, SmoothLaw):
            raise ValueError(
                "Controller.acceleration needs the smooth law (10)-(11) as velocity reference "
                f"(paper 2, Sect. VI), got feedback={type(fb).__name__}"
            )
        p = np.zeros(_k.N_PARAMS)
        dt = 1.0 / float(self.rate_hz)
        p[_k.P_LAW] = fb.law_id
        p[_k.P_K] = getattr(fb, "k", 0.0)
        p[_k.P_KI] = getattr(fb, "k_i", 0.0) or 0.0
        p[_k.P_TOL] = getattr(fb, "singular_tol", 1e-6)
        if self.deadzone is not None:
            p[_k.P_DZ] = 1.0
            p[_k.P_ROFF] = self.deadzone.r_off_m
            p[_k.P_RON] = self.deadzone.r_on_m
        ff = self.feedforward or Feedforward()
        p[_k.P_FF] = 1.0 if self.feedforward is not None else 0.0
        p[_k.P_KW] = ff.k_w
        p[_k.P_WFMAX] = ff.wf_max_rad_s
        p[_k.P_BETA] = math.exp(-ff.k_w * dt)
        if self.acceleration is not None:
            p[_k.P_LEVEL] = _k.LEVEL_ACCELERATION
            p[_k.P_ACC] = self.acceleration.acc_id
            p[_k.P_K1], p[_k.P_K2] = self.acceleration.K
        p[_k.P_DT] = dt
        p.setflags(write=False)
        object.__setattr__(self, "params", p)

    # -- description
    @property
    def level(self) -> str:
        return "velocity" if self.acceleration is None else "acceleration"

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    def describe(self) -> str:
        parts = [f"{self.feedback.name} law"]
        if self.deadzone:
            parts.append(f"dead zone {self.deadzone.r_off_m:g}/{self.deadzone.r_on_m:g} m")
        if self.feedforward:
            parts.append(
                f"feedforward (k_w={self.feedforward.k_w:g}, "
                f"|omega_f|<={self.feedforward.wf_max_rad_s:g})"
            )
        if self.acceleration:
            parts.append(f"{self.acceleration.name} acceleration law K={self.acceleration.K}")
        return ", ".join(parts) + f", {self.rate_hz:g} Hz"

    # -- the step interface
    def initial_state(self) -> ControllerState:
        """A fresh state: the observer starts at rest (``V_hat = 0``, i.e. ``xi(0) = p(0)``)
        on the first measurement, the dead-zone switch off, the integrators at zero."""
        return ControllerState()

    def step(self, state: ControllerState, meas: Measurement) -> tuple[Command, ControllerState]:
        """One sample: returns the command and the new state (``state`` is not modified).

        Raises :class:`SingularityError` for the decoupling law on its singular set.
        """
        # plain tuples cross the boundary (a named tuple costs numba's dispatcher more), and
        # the results are wrapped with tuple.__new__, twice as fast as _make: the live loop
        # calls this at up to 1 kHz
        status, c, out = _k.step_tuples(self.params, _tuple(tuple, state), _tuple(tuple, meas))
        if status != _k.STATUS_OK:
            raise SingularityError(singular_message(meas.t_s, meas.x_m, meas.y_m, meas.theta_rad))
        return _tuple(Command, out), _tuple(ControllerState, c)

    def step_into(self, c: np.ndarray, m: np.ndarray, out: np.ndarray) -> int:
        """Allocation-free step on raw arrays (layouts in :mod:`cybercarpet.control.step`);
        ``c`` is updated in place; returns the status code."""
        return _k.controller_step(self.params, c, m, out)


_tuple = tuple.__new__


def singular_message(t: float, x: float, y: float, theta: float) -> str:
    return (
        f"the decoupling law (4)-(5) is singular at t = {t:.3f} s: walker at "
        f"(x, y) = ({x:.3g}, {y:.3g}) m with theta = {theta:.3g} rad gives "
        "x cos(theta) + y sin(theta) = R cos(alpha) = 0 (walker on the Y_T axis or at the "
        "origin); use the sgn or smooth law, or start elsewhere"
    )


def controller_from_names(
    law: str = "smooth",
    *,
    rate_hz: float = 1000.0,
    k: float | None = None,
    k_i: float | None = None,
    deadzone: tuple[float, float] | None = None,
    feedforward: bool = True,
    k_w: float | None = None,
    wf_max_rad_s: float | None = None,
    level: str = "velocity",
    accel_law: str = "cascaded",
    K: tuple[float | None, float | None] | None = None,
) -> Controller:
    """A :class:`Controller` from the names the command line and the live config use
    (``law`` in :data:`FEEDBACK_LAWS`, ``accel_law`` in :data:`ACCELERATION_LAWS`).

    A parameter left at None takes its class default (paper values); ``K`` may leave either
    gain None.  Raises ValueError naming what is wrong.
    """
    if law not in FEEDBACK_LAWS:
        raise ValueError(f"unknown law {law!r}; choose one of {', '.join(FEEDBACK_LAWS)}")
    if level not in ("velocity", "acceleration"):
        raise ValueError(f"level must be 'velocity' or 'acceleration', got {level!r}")
    if law == NoControl.name:
        return Controller(feedback=NoControl(), feedforward=None, rate_hz=rate_hz)
    gains = {"k": k, "k_i": k_i}
    cls = FEEDBACK_LAWS[law]
    fields = {name for name in cls.__dataclass_fields__}  # type: ignore[attr-defined]
    feedback = cls(**{n: v for n, v in gains.items() if v is not None and n in fields})
    ff = None
    if feedforward:
        kw = {"k_w": k_w, "wf_max_rad_s": wf_max_rad_s}
        ff = Feedforward(**{n: v for n, v in kw.items() if v is not None})
    acceleration = None
    if level == "acceleration":
        if accel_law not in ACCELERATION_LAWS:
            raise ValueError(
                f"unknown acceleration law {accel_law!r}; choose one of "
                f"{', '.join(ACCELERATION_LAWS)}"
            )
        acc_cls = ACCELERATION_LAWS[accel_law]
        default = acc_cls().K
        gains_k = tuple(d if g is None else g for g, d in zip(K or (None, None), default,
                                                              strict=True))  # fmt: skip
        acceleration = acc_cls(K=gains_k)
    return Controller(
        feedback=feedback,
        deadzone=DeadZone(*deadzone) if deadzone is not None else None,
        feedforward=ff,
        acceleration=acceleration,
        rate_hz=rate_hz,
    )
