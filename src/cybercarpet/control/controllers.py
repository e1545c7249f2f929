"""The compiled controller: the law specifications (:mod:`cybercarpet.control.specs`)
composed into one :class:`Controller` with explicit state and a single ``step`` -- the
numba kernel :func:`cybercarpet.control.step.controller_step` -- and
:func:`controller_from_names`, which builds any registered law by name
(:mod:`cybercarpet.control.registry`).

:class:`Controller` is one :class:`~cybercarpet.control.interface.StepController`; the
simulator runs it in its compiled loop.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from cybercarpet.control import layout as _L
from cybercarpet.control import registry as _registry
from cybercarpet.control import step as _k
from cybercarpet.control.interface import (
    LEVELS,
    Command,
    Measurement,
    SingularityError,
    StepController,
)
from cybercarpet.control.registry import ACCELERATION_LAWS, FEEDBACK_LAWS

if TYPE_CHECKING:
    from cybercarpet.plant.profiles import PlatformProfile
from cybercarpet.control.specs import (
    AccelerationSpec,
    BacksteppingLaw,
    CascadedLaw,
    DeadZone,
    DecouplingLaw,
    DecouplingPILaw,
    FeedbackSpec,
    Feedforward,
    NoControl,
    SignLaw,
    SmoothLaw,
    _positive,
)

__all__ = [
    "ACCELERATION_LAWS",
    "FEEDBACK_LAWS",
    "BacksteppingLaw",
    "CascadedLaw",
    "Command",
    "Controller",
    "ControllerState",
    "DeadZone",
    "DecouplingLaw",
    "DecouplingPILaw",
    "Feedforward",
    "Measurement",
    "NoControl",
    "SignLaw",
    "SingularityError",
    "SmoothLaw",
    "StepController",
    "controller_from_names",
    "law_spec",
    "singular_message",
]

FeedbackLaw = FeedbackSpec


# --- controller state --------------------------------------------------------------------------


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
    """A complete compiled platform controller, sampled at ``rate_hz`` (default 1 kHz).

    ``feedback`` is one of the compiled velocity laws (a registered
    :class:`~cybercarpet.control.specs.FeedbackSpec` with a ``kernel_id``); ``deadzone``
    applies to its terms only; ``feedforward`` adds eq. (13) with the observer (14)-(15);
    ``acceleration`` selects the acceleration level (paper 2) with a cascaded (20) or
    backstepping (16) law on top of the smooth velocity law.  The sample time lives here and
    nowhere else: the simulator and the live loop take it from the controller.
    """

    feedback: FeedbackSpec = field(default_factory=SmoothLaw)
    deadzone: DeadZone | None = None
    feedforward: Feedforward | None = field(default_factory=Feedforward)
    acceleration: AccelerationSpec | None = None
    rate_hz: float = 1000.0
    params: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _positive("Controller", "rate_hz", self.rate_hz)
        fb = self.feedback
        if not isinstance(fb, FeedbackSpec) or fb.kernel_id is None:
            raise ValueError(
                f"Controller.feedback must be a compiled feedback law (one with a kernel_id), "
                f"got {fb!r}; a law written in Python builds its own controller (build())"
            )
        if not fb.composable and (self.feedforward or self.deadzone or self.acceleration):
            raise ValueError(
                f"Controller: {type(fb).__name__} keeps the platform still; give it no "
                "feedforward, dead zone or acceleration law"
            )
        acc = self.acceleration
        if acc is not None and not isinstance(acc, AccelerationSpec):
            raise ValueError(f"Controller.acceleration must be an acceleration law, got {acc!r}")
        if acc is not None and not fb.acceleration_base:
            raise ValueError(
                "Controller.acceleration needs the smooth law (10)-(11) as velocity reference "
                f"(paper 2, Sect. VI), got feedback={type(fb).__name__}"
            )
        p = np.zeros(_L.N_PARAMS)
        dt = 1.0 / float(self.rate_hz)
        p[_L.P_LAW] = fb.kernel_id
        _pack_block(p, _L.P_FB, _L.N_FB_PARAMS, fb)
        if self.deadzone is not None:
            p[_L.P_DZ] = 1.0
            p[_L.P_ROFF] = self.deadzone.r_off_m
            p[_L.P_RON] = self.deadzone.r_on_m
        ff = self.feedforward or Feedforward()
        p[_L.P_FF] = 1.0 if self.feedforward is not None else 0.0
        p[_L.P_KW] = ff.k_w
        p[_L.P_WFMAX] = ff.wf_max_rad_s
        p[_L.P_BETA] = math.exp(-ff.k_w * dt)
        if acc is not None:
            p[_L.P_LEVEL] = _L.LEVEL_ACCELERATION
            p[_L.P_ACC] = acc.kernel_id
            _pack_block(p, _L.P_AC, _L.N_AC_PARAMS, acc)
        p[_L.P_DT] = dt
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


def _pack_block(p: np.ndarray, first: int, size: int, spec: Any) -> None:
    values = tuple(float(v) for v in spec.pack())
    if len(values) > size:
        raise ValueError(
            f"{type(spec).__name__}.pack() gives {len(values)} parameters; the kernel's block "
            f"holds {size} (cybercarpet.control.layout)"
        )
    p[first : first + len(values)] = values


def law_spec(law: str, params: Mapping[str, Any] | None = None) -> FeedbackSpec:
    """The specification of the feedback law ``law`` with the fields ``params`` set (the
    others at their defaults).  Raises ValueError naming an unknown field (with the law's
    fields) or a bad value (the spec's own check names the field)."""
    cls = _registry.feedback_law(law)
    fields = _registry.law_fields(law)
    params = dict(params or {})
    unknown = [n for n in params if n not in fields]
    if unknown:
        raise ValueError(
            f"law {law!r} has no parameter {unknown[0]!r}; its parameters are "
            f"{', '.join(fields) or 'none'}"
        )
    try:
        return cls(**params)  # type: ignore[no-any-return]
    except (TypeError, ValueError) as e:
        given = ", ".join(f"{n}={v!r}" for n, v in params.items())
        raise ValueError(f"law {law!r}: bad parameter ({given}): {e}") from None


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
    platform: PlatformProfile | None = None,
    params: Mapping[str, Any] | None = None,
) -> StepController:
    """The controller that the command line and the live config describe by name: ``law``
    and ``accel_law`` are names in the registry (:mod:`cybercarpet.control.registry`); the
    law's specification builds it (a :class:`Controller` for a compiled law).

    A parameter left at None takes its class default (paper values); ``K`` may leave either
    gain None; a gain the law does not have (``k_i`` of the sgn law) is not used.  A law
    that is not ``composable`` (``none``, and every standalone law) takes no dead zone and no
    feedforward.  ``params`` sets fields of the law's specification by name (every field of a
    standalone law, e.g. ``perceptual``'s gains; any field of a compiled one); ``platform``
    (a :class:`~cybercarpet.plant.profiles.PlatformProfile`) is given to the law's
    ``build()``: a standalone law respects its bounds by design, a compiled law ignores it.
    Raises ValueError naming what is wrong.
    """
    cls = _registry.feedback_law(law)
    if level not in LEVELS:
        raise ValueError(f"level must be 'velocity' or 'acceleration', got {level!r}")
    gains = {"k": k, "k_i": k_i}
    fields = set(_registry.law_fields(law))
    given = {n: v for n, v in gains.items() if v is not None and n in fields}
    feedback = law_spec(law, {**given, **dict(params or {})})
    if not cls.composable:
        return feedback.build(rate_hz=rate_hz, platform=platform)
    ff = None
    if feedforward:
        kw = {"k_w": k_w, "wf_max_rad_s": wf_max_rad_s}
        ff = Feedforward(**{n: v for n, v in kw.items() if v is not None})
    acceleration = None
    if level == "acceleration":
        acc_cls = _registry.acceleration_law(accel_law)
        default = acc_cls().K
        gains_k = tuple(d if g is None else g for g, d in zip(K or (None, None), default,
                                                              strict=True))  # fmt: skip
        acceleration = acc_cls(K=gains_k)
    # a composable law written in Python before build() took a platform may not take one
    blocks: dict[str, Any] = {} if platform is None else {"platform": platform}
    return feedback.build(
        rate_hz=rate_hz,
        deadzone=DeadZone(*deadzone) if deadzone is not None else None,
        feedforward=ff,
        acceleration=acceleration,
        **blocks,
    )
