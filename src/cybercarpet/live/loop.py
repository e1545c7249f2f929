"""The live control loop of paper 1, Fig. 1: tracker -> controller -> supervisor -> drives,
with the virtual-world pose sent to the VR output and every cycle logged.

The jobs around the loop live in their own modules: the clock and the fixed-rate grid in
:mod:`cybercarpet.live.timing`, the operator channel in :mod:`cybercarpet.live.operator`, the
adapter interfaces in :mod:`cybercarpet.live.interfaces`, the controller's half of a cycle
(shared with the replay) in :mod:`cybercarpet.live.cycle`, the virtual-world estimate and the
recorded channels in :mod:`cybercarpet.live.world`, the log thread in
:mod:`cybercarpet.live.recording`.

Cycle order (one place for this rule, see also ``docs/live.md``)
----------------------------------------------------------------
At the start ``t_k`` of cycle ``k`` (each step a method of :class:`LiveLoop`):

1. ``_operator_step``: operator commands queued on the operator socket are applied;
2. ``_read_tracker``: the newest new walker pose is polled (``tracker.poll(t_k)``);
3. ``_read_drives``: the platform state ``theta, v, omega`` is read
   (``platform.read_state(t_k)``);
4. ``_control``: :meth:`Controller.step` -- the very object and step the simulator uses -- on
   the measurement of the sampling rule of :mod:`cybercarpet.live.cycle`, and the command
   becomes the velocity set-point (at acceleration level ``v_sp = v_sent(k-1) + a T``);
5. ``_supervise``: :meth:`SafetySupervisor.step` limits the set-point and judges the sample;
6. ``_drive``: the supervised command is sent (``platform.send``), or the drives are put in
   quick stop when the supervisor says so, or only a SYNC is sent while they are disabled.
   Nothing reaches a drive any other way;
7. ``_publish_vr``: the virtual-world frame is advanced over ``[t_(k-1), t_k]`` with the
   velocities sent in cycle ``k-1`` (:func:`cybercarpet.model.advance_virtual_frame`), and the
   walker's virtual pose, the platform state and the apparent acceleration (paper 2, Sect. V,
   with the walker-frame velocity from the controller's ``V_hat``) are published; every
   ``interval_s`` (40 ms) the same and the supervisor's state also go to the operator console
   (``_publish_console``, :mod:`cybercarpet.console.state`: one UDP datagram, never blocking);
8. ``_log``: the cycle is written to the MCAP log (on the log thread).

Faults: a :class:`~cybercarpet.control.SingularityError` of the controller, or any exception in
a cycle, starts a controlled stop (:meth:`SafetySupervisor.stop`: ramp both axes to zero
within the limits) and records the reason as a ``fault`` event; the controller is not stepped
again.  A second exception while stopping escalates to an emergency stop (drives to quick
stop) and ends the loop.  A stopped loop ends once the drives report standstill (a drive with
a velocity lag is still moving when its set-point reaches zero), at most ``max_stop_s`` after
the stop began.  At the end the drives are closed (quick stop, wait for standstill, disable)
and the log is closed.
"""

from __future__ import annotations

import gc
import json
import math
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from cybercarpet import model as _m
from cybercarpet.console.state import ConsolePublisher, limits_record
from cybercarpet.control import registry as _control_registry
from cybercarpet.control.controllers import (
    Controller,
    Measurement,
    controller_from_names,
)
from cybercarpet.live.config import ControllerConfig
from cybercarpet.live.cycle import ControlCycle, ControlOutput
from cybercarpet.live.interfaces import Platform, TrackerSource, VrOutput
from cybercarpet.live.log import LogWriter
from cybercarpet.live.operator import (
    OPERATOR_COMMANDS,
    OperatorPoll,
    OperatorSocket,
    send_operator_command,
)
from cybercarpet.live.recording import LogThread
from cybercarpet.live.safety import Mode, OperatorResult, SafetyOutput, SafetySupervisor
from cybercarpet.live.timing import Clock, FixedRateScheduler, MonotonicClock
from cybercarpet.live.types import DriveCommand, Limits, PlatformState, TrackerSample
from cybercarpet.live.world import CycleRecorder, WorldEstimate, WorldOutput
from cybercarpet.plant.profiles import PlatformProfile, profile_to_json
from cybercarpet.simulation import SimulationResult, summary_metrics

__all__ = [
    "OPERATOR_COMMANDS",
    "Clock",
    "CycleRecorder",
    "FixedRateScheduler",
    "LiveLoop",
    "LoopResult",
    "MonotonicClock",
    "OperatorSocket",
    "Platform",
    "Tracker",
    "VrOutput",
    "WorldEstimate",
    "build_controller",
    "controller_platform",
    "send_operator_command",
]

#: The tracker interface (an alias kept for old imports; declared in ``live.interfaces``).
Tracker = TrackerSource

_NAN = math.nan
#: Below these reported speeds the platform is at standstill and a stopped loop may end.
STANDSTILL_M_S = 0.02
STANDSTILL_RAD_S = 0.02


# ---------------------------------------------------------------------------- controller
def build_controller(cfg: ControllerConfig, rate_hz: float,
                     platform: PlatformProfile | None = None) -> Controller:
    """The :class:`Controller` that the config's ``[controller]`` section describes, sampled
    at the loop rate (the sample time lives in the controller: it must be the loop's).

    Gains left out of the file are not passed, so the controller's own defaults apply.
    ``kw`` is the observer gain ``k_w`` of eqs. (14)-(15), ``wf_max`` the saturation of
    the feedforward ``omega_f`` of eq. (13) (paper 1).  A standalone law (``perceptual``,
    ``mpc``) takes its ``params`` and ``platform`` (:func:`controller_platform`: the bounds it
    respects by design).

    Raises:
        ValueError: a combination the core rejects (names the key).
    """
    g = dict(cfg.gains)
    try:
        return controller_from_names(  # type: ignore[return-value]
            cfg.law, rate_hz=rate_hz, k=g.get("k"), k_i=g.get("k_i"), deadzone=cfg.deadzone,
            feedforward=cfg.feedforward is not False, k_w=g.get("kw"),
            wf_max_rad_s=g.get("wf_max"), level=cfg.level, accel_law=cfg.accel_law,
            K=(g.get("K1"), g.get("K2")), params=dict(cfg.params) or None,
            platform=platform if _control_registry.feedback_law(cfg.law).standalone() else None,
        )  # fmt: skip
    except ValueError as exc:
        raise ValueError(f"controller: {exc}") from None


def controller_platform(profile: PlatformProfile | None, limits: Limits) -> PlatformProfile:
    """The platform a standalone law is built for in the live loop: the simulated platform's
    profile (``[sim] platform``: its drives' lag and dead time, its tracker) with each bound the
    tighter of the profile's and the supervisor's ``[limits]`` (which clip every command
    anyway); for real drives, or the ideal profile, the supervisor's limits alone."""
    import dataclasses

    from cybercarpet.plant.profiles import DriveModel
    from cybercarpet.plant.profiles import PlatformProfile as _Profile

    bounds = {"v_max_m_s": limits.v_max_m_s, "a_max_m_s2": limits.a_max_m_s2,
              "omega_max_rad_s": limits.omega_max_rad_s,
              "eta_max_rad_s2": limits.eta_max_rad_s2}  # fmt: skip
    if profile is None or profile.ideal:
        return _Profile("limits", DriveModel(**bounds),
                        description="the live supervisor's [limits]")  # fmt: skip
    d = profile.drives
    tight = {k: min(v, getattr(d, k)) for k, v in bounds.items()}
    return dataclasses.replace(profile, drives=dataclasses.replace(d, **tight))


def controller_kwargs_json(cfg: ControllerConfig) -> str:
    """The ``[controller]`` section as JSON (stored in the log so a replay rebuilds it)."""
    d = cfg.as_kwargs()
    if "deadzone" in d:
        d["deadzone"] = list(d["deadzone"])
    return json.dumps(d, sort_keys=True)


def controller_config_from_json(text: str) -> ControllerConfig:
    """Inverse of :func:`controller_kwargs_json`."""
    from types import MappingProxyType

    from cybercarpet.live.config import CONTROLLER_GAINS

    d = json.loads(text)
    gains = {k: float(d[k]) for k in CONTROLLER_GAINS if k in d}
    dz = d.get("deadzone")
    return ControllerConfig(
        law=d["law"], level=d.get("level", "velocity"), accel_law=d.get("accel_law", "cascaded"),
        gains=MappingProxyType(gains),
        deadzone=None if dz is None else (float(dz[0]), float(dz[1])),
        feedforward=d.get("feedforward"), params=MappingProxyType(dict(d.get("params", {}))),
    )


# ---------------------------------------------------------------------------- result
@dataclass
class LoopResult:
    """What :meth:`LiveLoop.run` returns.

    ``data``: the channels of :data:`cybercarpet.simulation.CHANNELS` over the cycles in which
    the controller was stepped (``t`` from the loop start; ``v, omega`` the supervised
    set-points sent; ``a, eta`` their change per period; ``vw_x, vw_y`` the observer's
    ``V_hat``; ``omega_w`` unknown, NaN).  ``lateness_s``: start minus deadline of every
    cycle; ``cycle_s``: duration of every cycle; ``step_s``: controller step times.
    """

    data: dict[str, np.ndarray]
    level: str
    rate_hz: float
    boundary_m: float
    controller: str
    walker: str
    cycles: int
    overruns: int
    skipped: int
    final_mode: str
    stop_reason: str
    faults: list[str]
    counters: dict[str, int]
    lateness_s: np.ndarray
    cycle_s: np.ndarray
    step_s: np.ndarray
    latency_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: one line: what the log holds and, if writing it failed, what was lost
    log: str = ""
    log_failed: bool = False
    log_cycles_lost: int = 0

    def metrics(self) -> dict[str, float | bool | None]:
        """The summary of ``simulate --json`` (:func:`cybercarpet.simulation.summary_metrics`);
        raises ValueError if the controller never ran."""
        if len(self.data["t"]) == 0:
            raise ValueError("the controller never ran (no valid measurement)")
        return summary_metrics(self.data, self.level, self.boundary_m)

    def to_simulation_result(self) -> SimulationResult:
        """A :class:`SimulationResult` of the recorded channels (for plotting and CSV)."""
        return as_simulation_result(self.data, self.walker, self.controller, self.level,
                                    self.rate_hz, self.boundary_m)


def as_simulation_result(data: dict[str, np.ndarray], walker: str, controller: str,
                         level: str, rate_hz: float, boundary_m: float) -> SimulationResult:
    """Wrap recorded channels in a :class:`SimulationResult` (no plant state: NaN)."""
    return SimulationResult(data=data, walker=walker, controller=controller, level=level,
                            rate_hz=rate_hz, boundary_m=boundary_m,
                            final_state=np.full(_m.N_STATE, _NAN),
                            metrics_raw=np.zeros(8))


# ---------------------------------------------------------------------------- the loop
class LiveLoop:
    """The fixed-rate live loop (see the module docstring for the cycle order).

    Args:
        controller: the controller; its ``rate_hz`` is the loop rate.
        supervisor: the safety supervisor; its ``dt_s`` must be the loop period.
        tracker: polled once per cycle.
        platform: the drives; connected and enabled by :meth:`run`, closed at its end.
        vr: VR output (or None).
        log: MCAP log writer (or None); closed at the end of :meth:`run`.
        operator: operator socket (or None).
        clock: time source (default ``time.monotonic``).
        auto_start: arm and start at launch (as soon as the drives are ok and a tracker
            sample is accepted).
        status: called with a one-line status about once per second (or None).
        walker: name of the walk, for the result.
        boundary_m: platform radius, for ``left_platform`` in the metrics.
        on_cycle: instrumentation hook ``(loop, k, t_start)`` called at the end of a cycle.
        console: the operator console's publisher
            (:class:`~cybercarpet.console.state.ConsolePublisher`, or None); closed at the end.

    While :meth:`run` runs, the objects that exist at its start are frozen out of the garbage
    collector (shorter collection pauses; undone at the end), and the log is written by a
    background thread.  The interpreter's thread switch interval is left at its default: a
    shorter one was measured to cause more overruns (the threads that receive what the loop
    sends -- drives, CAN notifier, VR -- then preempt the cycle more often).
    """

    def __init__(
        self,
        controller: Controller,
        supervisor: SafetySupervisor,
        tracker: TrackerSource,
        platform: Platform,
        *,
        vr: VrOutput | None = None,
        log: LogWriter | None = None,
        operator: OperatorSocket | None = None,
        clock: Clock | None = None,
        auto_start: bool = True,
        status: Callable[[str], None] | None = None,
        walker: str = "live",
        boundary_m: float | None = None,
        on_cycle: Callable[[LiveLoop, int, float], None] | None = None,
        console: ConsolePublisher | None = None,
    ) -> None:
        dt = controller.dt_s
        if not math.isclose(supervisor.config.dt_s, dt, rel_tol=1e-12):
            raise ValueError(
                f"the supervisor's dt_s ({supervisor.config.dt_s}) must be the controller's "
                f"sample time 1/rate_hz ({dt}): the loop runs both at one rate")
        self.controller = controller
        self.supervisor = supervisor
        self.tracker = tracker
        self.platform = platform
        self.vr = vr
        self.log = log
        self.operator = operator
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.auto_start = auto_start
        self.status = status
        self.walker = walker
        self.boundary_m = (supervisor.config.platform_radius_m if boundary_m is None
                           else float(boundary_m))
        self.on_cycle = on_cycle
        self.console = console
        self._console_limits: dict[str, float] | None = None
        self.dt_s = dt
        self.scheduler = FixedRateScheduler(dt, self.clock)
        lim = supervisor.config.limits
        # the supervisor's ramp, plus 1 s for the drives to settle (lag) after it
        self.max_stop_s = max(lim.v_max_m_s / lim.a_max_m_s2,
                              lim.omega_max_rad_s / lim.eta_max_rad_s2) + 1.0
        self._stop_request: str | None = None
        self._lock = threading.Lock()
        self._step: list[float] = []
        #: the controller's half of every cycle (shared with the replay)
        self.cycle = ControlCycle(controller, step_times=self._step)
        # run state
        self._drives_enabled = False
        self._ending = False  # a stop that ends the run has begun (since _ending_since)
        self._ending_since = _NAN
        self._failed = False  # a fault happened: a second one escalates
        self._started_once = False
        self._next_arm_s = -math.inf
        self._next_status_s = -math.inf
        self._last_out: SafetyOutput | None = None
        self._last_state: PlatformState | None = None
        self._t0 = _NAN
        self.faults: list[str] = []
        self._lateness: list[float] = []
        self._cycle: list[float] = []
        #: per stepped cycle: (sample stamp_s, time the command left) -- latency measurement
        self.sent_after_sample: list[tuple[float, float]] = []
        self._latency_stamp = _NAN
        self._logq: LogThread | None = None
        #: a controller that solves an optimisation online (mpc) reports each solve for the
        #: log's /solver channel (None: it does not)
        self._solver_record = getattr(self.controller, "solver_record", None)
        self._frozen = False
        self.log_backlog_max = 0
        self._prev_start = _NAN  # start of the previous cycle (gap detection)
        self._operator_backlog = False  # the last operator poll used up its budget
        self._skipped_seen = 0  # scheduler.skipped as of the last operator poll
        self._operator_pending: list[OperatorPoll] = []  # read between cycles, not yet applied
        #: one line on the log at the end of run(): what was written, what was lost
        self.log_summary = ""
        self.log_cycles_lost = 0
        self.log_failed = False
        self._log_failure_seen = False

    @property
    def world(self) -> WorldEstimate:
        """The virtual-world estimate (of :attr:`cycle`)."""
        return self.cycle.world

    @property
    def recorder(self) -> CycleRecorder:
        """The recorded channels (of :attr:`cycle`)."""
        return self.cycle.recorder

    # ------------------------------------------------------------------ control from outside
    def request_stop(self, reason: str = "stop requested") -> None:
        """Ask for a controlled stop and the end of :meth:`run` (thread- and signal-safe)."""
        with self._lock:
            if self._stop_request is None:
                self._stop_request = reason

    @property
    def t0_s(self) -> float:
        """Monotonic start of the first cycle, the origin of ``LoopResult.data["t"]``."""
        return self._t0

    # ------------------------------------------------------------------ run
    def warm_up(self) -> None:
        """Load (or, the first time, compile) the numerical kernels the cycle calls, so the
        first real-time cycle does not pay for it.  Touches no adapter; :meth:`run` calls it
        too (a second call is cheap)."""
        from cybercarpet.scenarios import still
        from cybercarpet.simulation import Plant

        self.controller.step(self.controller.initial_state(),
                             Measurement(0.0, 0.3, 0.1, 0.1, 0.0, 0.0))
        world = WorldEstimate(self.dt_s)
        world.update(0.0, 0.0, 0.1, 0.1, 0.3, 0.1, 0.0, 0.0, 0.0)
        world.update(self.dt_s, 0.0, 0.1, 0.1, 0.3, 0.1, 0.0, 0.0, 0.0)
        Plant(still()).advance(0.0, self.dt_s)
        self.supervisor.warm_up()

    def run(self, duration_s: float | None = None) -> LoopResult:
        """Connect and enable the drives, run cycles until ``duration_s`` (then a controlled
        stop), a stop request, an operator ``quit`` or a fault; close everything; return the
        result.  Without ``duration_s`` it runs until stopped."""
        if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"duration_s must be a finite number > 0, got {duration_s!r}")
        try:
            # everything slow comes before enable(): the drives' RPDO watchdog starts then
            self.warm_up()
            start_background = getattr(self.controller, "start_background", None)
            if callable(start_background):  # mpc: its solves run beside the cycle, never in it
                start_background()
            if self.log is not None:
                self._logq = LogThread(self.log)
            gc.collect()
            gc.freeze()  # objects made so far are never scanned again: shorter GC pauses
            self._frozen = True
            self.platform.connect()
            self.platform.enable()
            self._drives_enabled = True
            t_begin = self.scheduler.begin()
            if self.log is not None:  # the origin of /events.run_s
                self.log.run_start_s = t_begin
            self.cycle.t0_s = t_begin  # and of the times faults name
            self._log_event(t_begin, "info", f"loop started at {1 / self.dt_s:g} Hz; "
                            f"controller {self.controller.describe()}")
            end_at = math.inf if duration_s is None else t_begin + duration_s
            while True:
                k, _deadline, start = self.scheduler.wait()
                self._lateness.append(start - _deadline)
                if start >= end_at:
                    self.request_stop(f"duration {duration_s:g} s reached")
                try:
                    out = self._cycle_once(k, start)
                except Exception as exc:  # noqa: BLE001 - every fault ends in a stop
                    if self._failed:
                        self._escalate(f"second fault while stopping: {exc!r}", start)
                        break
                    self._fault(f"exception in control cycle: {exc!r}", start)
                    out = None
                end = self.clock.now()
                self._cycle.append(end - start)
                self.scheduler.end(end)
                if self.on_cycle is not None:
                    self.on_cycle(self, k, start)
                if out is not None and self._finished(out, start):
                    break
                self._drain_operator_backlog()
        finally:
            self._shutdown()
        return self._result()

    def _finished(self, out: SafetyOutput, now: float) -> bool:
        """The loop ends once a stop was asked for, the supervisor commands zero outside
        RUNNING/STOPPING, and the drives report standstill (:data:`STANDSTILL_M_S`,
        :data:`STANDSTILL_RAD_S`): drives with a velocity lag are still moving when their
        set-point reaches zero, and those cycles are supervised and logged too.  A drive that
        is not ok cannot be waited for (its own quick stop governs).  Past ``max_stop_s`` the
        stop escalates to the emergency stop."""
        if not self._ending:
            return False
        still = out.command.v_m_s == 0.0 and out.command.omega_rad_s == 0.0
        if still and out.mode not in (Mode.RUNNING, Mode.STOPPING):
            p = self._last_state
            if (p is None or not p.ok or not (math.isfinite(p.v_m_s)
                                              and math.isfinite(p.omega_rad_s))):
                return True
            if abs(p.v_m_s) <= STANDSTILL_M_S and abs(p.omega_rad_s) <= STANDSTILL_RAD_S:
                return True
        if now - self._ending_since > self.max_stop_s:
            self._escalate(f"controlled stop did not end within {self.max_stop_s:g} s", now)
            return True
        return False

    # ------------------------------------------------------------------ one cycle
    def _cycle_once(self, k: int, now: float) -> SafetyOutput:
        """One cycle: the blocks of Fig. 1 in order (module docstring)."""
        if self._t0 != self._t0:  # time origin of the record: the first cycle's start
            self._t0 = now
        self._check_gap(now)
        self._operator_step(now)
        sample = self._read_tracker(now)
        state = self._read_drives(now)
        self._last_state = state
        ctl = self._control(now)
        out = self._supervise(ctl, sample, state, now)
        if out.tracker_accepted and sample is not None:
            self.tracker.accept(sample)  # only an accepted sample advances the tracker's gate
        self._drive(out)
        self._note_latency(ctl)
        derived = self.cycle.advance(now, now - self._t0, sample, state,
                                     bool(out.tracker_accepted), out.command, ctl,
                                     float(out.velocity_scale < 1.0 or out.accel_scale < 1.0))
        self._publish_vr(now, state, out, derived)
        self._publish_console(now, state, out, derived)
        self._log(now, sample, out, state, ctl, derived)
        self._last_out = out
        self._auto_start(out, now)
        self._print_status(out, now)
        return out

    def _operator_step(self, now: float) -> None:
        """1. Operator commands, then a pending stop request."""
        self._operator_commands(now)
        with self._lock:
            reason = self._stop_request
        if reason is not None and not self._ending:
            self._begin_end(reason, now)

    def _check_gap(self, now: float) -> None:
        """A gap longer than ``tracker_stale_s`` since the previous cycle started (the
        process was stopped, the host stalled) starts a controlled stop that the operator must
        re-arm from: whatever the sockets hold now was not seen while it was fresh, and the
        drives ran unsupervised meanwhile."""
        prev, self._prev_start = self._prev_start, now
        stale = self.supervisor.config.tracker_stale_s
        if prev == prev and now - prev > stale:
            self._hold_stop(f"{now - prev:.3f} s without a control cycle (more than "
                            f"tracker_stale_s = {stale:g} s): the process or host stalled", now)

    def _hold_stop(self, reason: str, now: float) -> None:
        """A controlled stop after which only the operator's ``arm`` (and ``start``) moves
        the platform again (no automatic start); logged with its reason."""
        self._started_once = True  # the automatic start never re-arms
        self.supervisor.stop(reason)
        self._log_event(now, "stop", f"controlled stop: {reason}")

    def _read_tracker(self, now: float) -> TrackerSample | None:
        """2. The newest new walker pose (or None); the tracker's events are logged, and a
        change of sender stops the platform until the operator re-arms."""
        sample = self.tracker.poll(now)
        for kind, message in self.tracker.drain_events():
            self._log_event(now, "tracker", f"{kind}: {message}")
            if kind == "sender_changed":
                self._hold_stop(f"tracker sender changed ({message}); re-arm to trust "
                                f"the new sender", now)
        return sample

    def _read_drives(self, now: float) -> PlatformState:
        """3. The platform state."""
        return self.platform.read_state(now)

    def _control(self, now: float) -> ControlOutput:
        """4. Controller and set-point (:meth:`ControlCycle.control`): the sample accepted in
        the previous cycle with the platform state read in that cycle (d = 1)."""
        ctl = self.cycle.control()
        if ctl.fault:
            self._fault(ctl.fault, now)
        return ctl

    def _supervise(self, ctl: ControlOutput, sample: TrackerSample | None,
                   state: PlatformState, now: float) -> SafetyOutput:
        """5. The supervisor limits the set-point and judges the sample."""
        return self.supervisor.step(ctl.v_cmd_m_s, ctl.omega_cmd_rad_s, sample, state, now)

    def _drive(self, out: SafetyOutput) -> None:
        """6. The drives: only the supervisor's output."""
        p = self.platform
        if out.quick_stop:
            p.quick_stop()
            self._drives_enabled = False
            return
        if not self._drives_enabled and out.mode in (Mode.ARMED, Mode.RUNNING):
            p.enable()  # re-arm after a quick stop: SDO, takes a few ms (counted overrun)
            self._drives_enabled = True
        if self._drives_enabled:
            p.send(out.command)
        else:
            p.sync()

    def _note_latency(self, ctl: ControlOutput) -> None:
        pose = self.cycle.pose
        if ctl.command is None or pose is None:
            return
        stamp = pose.stamp_s
        if stamp == stamp and stamp != self._latency_stamp:
            self._latency_stamp = stamp
            self.sent_after_sample.append((stamp, self.clock.now()))

    def _publish_vr(self, now: float, state: PlatformState, out: SafetyOutput,
                    d: WorldOutput) -> None:
        """7. The walker's virtual pose to the VR output."""
        if self.vr is None:
            return
        x, y, tw = self.cycle.evaluated_pose
        self.vr.publish(stamp_s=now, virtual_x_m=d.virtual_x_m, virtual_y_m=d.virtual_y_m,
                        virtual_heading_rad=d.virtual_heading_rad, walker_x_m=x, walker_y_m=y,
                        walker_heading_rad=tw, theta_rad=state.theta_rad,
                        v_m_s=out.command.v_m_s, omega_rad_s=out.command.omega_rad_s,
                        acc_xw_m_s2=d.acc_xw, acc_yw_m_s2=d.acc_yw)

    def _publish_console(self, now: float, state: PlatformState, out: SafetyOutput,
                         d: WorldOutput) -> None:
        """7b. Every ``console.interval_s``: the frame of :data:`cybercarpet.console.state.
        FRAME_FIELDS` to the console process (one comparison in the other cycles)."""
        console = self.console
        if console is None or not console.due(now):
            return
        try:
            if self._console_limits is None:
                cfg = self.supervisor.config
                self._console_limits = limits_record(cfg.limits, self.boundary_m,
                                                     cfg.safe_radius_m)
            x, y, tw = self.cycle.evaluated_pose
            pose = self.cycle.pose
            counters = out.counters
            cmd = out.command
            console.send({
                "t": now - self._t0, "mode": out.mode.value, "stop_reason": out.stop_reason,
                "fault": self.faults[-1] if self.faults else "",
                "x": x, "y": y, "heading": tw, "theta": state.theta_rad,
                "v_cmd": cmd.v_m_s, "omega_cmd": cmd.omega_rad_s,
                "v": state.v_m_s, "omega": state.omega_rad_s,
                "vx": d.virtual_x_m, "vy": d.virtual_y_m, "vheading": d.virtual_heading_rad,
                "R": math.hypot(x, y), "acc": math.hypot(d.acc_xw, d.acc_yw),
                "age": now - pose.taken_s if pose is not None else _NAN,
                "rejected": sum(v for k, v in counters.items() if k.startswith("rejected")),
                "overruns": self.scheduler.overruns, "limits": self._console_limits,
            })
        except Exception:  # noqa: BLE001 - the console is best effort, never a fault
            console.stats["encode_error"] += 1

    def _log(self, now: float, sample: TrackerSample | None, out: SafetyOutput,
             state: PlatformState, ctl: ControlOutput, d: WorldOutput) -> None:
        """8. The cycle to the log (enqueued for the log thread)."""
        if self._logq is None:
            return
        if self._logq.error is not None and not self._log_failure_seen:
            self._log_failure_seen = True  # an event, not a fault: control goes on
            if self.status is not None:
                self.status(f"log failed ({self._logq.error!r}); control goes on without "
                            f"a log")
        events = self.supervisor.drain_events()
        if events:
            self._logq.put(("events", events))
        meas = ctl.measurement
        _x, _y, tw = self.cycle.evaluated_pose
        # /walker x_m, y_m: the pose the controller was stepped on (the replay pairs it again)
        x, y = (meas.x_m, meas.y_m) if meas is not None else (_x, _y)
        self._logq.put(("cycle", now, sample, out, state, ctl.v_cmd_m_s, ctl.omega_cmd_rad_s,
                        meas.t_s if meas is not None else _NAN, x, y, tw, d))
        if self._solver_record is not None:
            record = self._solver_record()
            if record is not None:
                self._logq.put(("solver", now, record))

    def _log_event(self, t_s: float, kind: str, message: str) -> None:
        if self._logq is not None:
            try:
                # the supervisor's events so far (stamped with its
                # last step, <= t_s) go first, so /events stays in time order
                events = self.supervisor.drain_events()
                if events:
                    self._logq.put(("events", events))
                self._logq.put(("event", t_s, kind, message))
            except Exception:  # noqa: BLE001 - the log itself may be what failed
                pass

    # ------------------------------------------------------------------ operator, start, stop
    def _operator_commands(self, now: float) -> None:
        """Apply what the operator channel let through (:mod:`cybercarpet.live.operator`:
        authenticated, within its time budget); an e-stop first, and an e-stop read in the
        same poll as an ``arm`` or ``start`` refuses them."""
        if self.operator is None:
            return
        sup = self.supervisor
        op = self.operator
        # the first cycle reads everything queued while the loop was starting (an e-stop in
        # it counts); later cycles read within the socket's budget (its largest after a stall)
        skipped = self.scheduler.skipped
        if now == self._t0:
            polled = op.poll(0.05, 1 << 20)  # what queued up while the loop was starting
        elif skipped != self._skipped_seen:  # after a stall: a backlog, the largest budget
            polled = op.poll(op.max_budget_s)
        else:
            polled = op.poll()
        self._skipped_seen = skipped
        self._operator_backlog = polled.budget_exhausted
        estop = polled.estop or any(p.estop for p in self._operator_pending)
        commands = [c for p in self._operator_pending for c in p.commands] + polled.commands
        self._operator_pending.clear()
        for c in commands:
            name, addr = c.name, c.sender
            if name == "quit":
                self.request_stop("operator quit")
                self._log_event(now, "operator", "operator socket: quit")
                op.reply(addr, "ok quit")
                continue
            if name == "status":
                op.reply(addr, "status " + self.status_line(now))
                continue
            if name == "estop":
                r = sup.emergency_stop()
            elif name == "stop":
                r = sup.stop()
            elif estop:
                r = OperatorResult(False, "an estop came in the same cycle")
            elif name == "arm":
                r = sup.arm()
                if r:
                    self._release_sender(now)
            else:  # start
                r = sup.start()
            self._log_event(now, "operator", f"operator socket: {name}"
                            + ("" if r else f" refused: {r.reason}"))
            op.reply(addr, f"ok {name}" if r else f"refused {name}: {r.reason}")

    def _drain_operator_backlog(self) -> None:
        """After a cycle whose operator poll used up its budget (a flood), read on in the time
        left before the next deadline (keeping a fifth of the period free): an e-stop found
        takes effect at once (the next cycle's output is the quick stop), other commands wait
        for the next cycle's operator step."""
        op = self.operator
        if op is None or not self._operator_backlog:
            return
        left = self.scheduler.deadline(self.scheduler.k) - self.clock.now() - 0.2 * self.dt_s
        if left <= 0.0:
            return
        polled = op.poll(min(left, op.max_budget_s))
        self._operator_backlog = polled.budget_exhausted
        if polled.estop:
            self.supervisor.emergency_stop()
        if polled.commands:
            self._operator_pending.append(polled)

    def _release_sender(self, now: float) -> None:
        """After a successful arm the tracker may trust the next sender."""
        self.tracker.release_sender()
        self._log_event(now, "tracker", "operator arm: the next tracker sender is trusted")

    def _auto_start(self, out: SafetyOutput, now: float) -> None:
        if not self.auto_start or self._started_once or self._ending:
            return
        sup = self.supervisor
        if out.mode is Mode.DISARMED and now >= self._next_arm_s:
            self._next_arm_s = now + 0.5  # a refused arm is retried twice a second
            sup.arm()
        elif out.mode is Mode.ARMED and out.tracker_accepted:
            if sup.start():
                self._started_once = True
        elif out.mode is Mode.RUNNING:
            self._started_once = True

    def _begin_end(self, reason: str, now: float) -> None:
        self._ending = True
        self._ending_since = now
        self.supervisor.stop(reason)
        self._log_event(now, "stop", f"controlled stop: {reason}")

    def _fault(self, message: str, now: float) -> None:
        """A fault: controlled stop through the supervisor, controller no longer stepped."""
        self._failed = True
        self.cycle.enabled = False
        self.faults.append(self._at_run_time(message, now))  # run time, not monotonic time
        self.request_stop(message)
        if not self._ending:
            self._begin_end(message, now)
        self._log_event(now, "fault", message)

    def _escalate(self, message: str, now: float) -> None:
        """Emergency stop: zero set-points and drive quick stop at once, then the loop ends."""
        self.faults.append(self._at_run_time(message, now))
        self.supervisor.emergency_stop()
        try:
            state = self.platform.read_state(now)
            out = self.supervisor.step(0.0, 0.0, None, state, now)
            self._last_out = out
        except Exception:  # noqa: BLE001
            pass
        try:
            self.platform.quick_stop()
        except Exception:  # noqa: BLE001
            pass
        self._drives_enabled = False
        self._log_event(now, "fault", f"emergency stop: {message}")

    def _run_origin(self) -> float:
        """Start of the run: the log's run start, else the first cycle."""
        return self.log.run_start_s if self.log is not None else self._t0

    def _at_run_time(self, message: str, now: float) -> str:
        """``at 1.234 s: message``, the time since the run started."""
        t = now - self._run_origin()
        return f"at {t:.3f} s: {message}" if t == t else message

    def _shutdown(self) -> None:
        if self._frozen:
            self._frozen = False
            gc.unfreeze()
        errors: list[str] = []
        try:
            self.platform.close()  # quick stop, wait for standstill, disable, release
        except Exception as exc:  # noqa: BLE001
            errors.append(f"closing the drives: {exc!r}")
        close_controller = getattr(self.controller, "close", None)
        if callable(close_controller):  # e.g. the MPC's solver thread
            try:
                close_controller()
            except Exception as exc:  # noqa: BLE001
                errors.append(f"closing the controller: {exc!r}")
        if self._logq is not None:  # never raises: a failed log is reported, not a fault
            logq = self._logq
            logq.put(("events", self.supervisor.drain_events()))
            for e in errors:
                self._log_event(self.clock.now(), "fault", e)
            self._log_event(self.clock.now(), "info", "loop ended, drives closed")
            logq.close()
            self.log_backlog_max = logq.max_backlog
            self.log_summary = logq.summary(self._t0 if self._t0 == self._t0 else 0.0)
            self.log_cycles_lost = logq.cycles_lost
            self.log_failed = logq.failed
            self._logq = None
        elif self.log is not None:
            try:
                self.log.close()
            except Exception as exc:  # noqa: BLE001
                self.log_failed = True
                self.log_summary = f"closing the log failed: {exc!r}"
        for closer in (self.tracker, self.vr, self.operator, self.console):
            if closer is not None:
                try:
                    closer.close()
                except Exception as exc:  # noqa: BLE001
                    errors.append(f"closing {type(closer).__name__}: {exc!r}")
        self.faults.extend(errors)

    # ------------------------------------------------------------------ status and result
    def status_line(self, now: float | None = None) -> str:
        """``t=.. s  mode=..  radius=.. m  v=.. omega=..  overruns=..`` for the operator."""
        now = self.clock.now() if now is None else now
        out = self._last_out
        acc = self.cycle.pose
        r = math.hypot(acc.x_m, acc.y_m) if acc is not None else _NAN
        mode = out.mode.value if out is not None else "DISARMED"
        cmd = out.command if out is not None else DriveCommand(0.0, 0.0)
        text = (f"t={now - self._t0:7.1f} s  mode={mode:<8}  radius={r:5.2f} m  "
                f"v={cmd.v_m_s:+5.2f} m/s  omega={cmd.omega_rad_s:+5.2f} rad/s  "
                f"overruns={self.scheduler.overruns}")
        if out is not None and out.stop_reason:
            text += f"  stop: {out.stop_reason}"
        if self._log_failure_seen:
            text += "  LOG FAILED"
        return text

    def _print_status(self, out: SafetyOutput, now: float) -> None:
        if self.status is None or now < self._next_status_s:
            return
        if self._next_status_s == -math.inf:
            self._next_status_s = now + 1.0
            return
        self._next_status_s += 1.0
        self.status(self.status_line(now))

    def _result(self) -> LoopResult:
        out = self._last_out
        return LoopResult(
            data=self.recorder.data(),
            level=self.controller.level,
            rate_hz=self.controller.rate_hz,
            boundary_m=self.boundary_m,
            controller=self.controller.describe(),
            walker=self.walker,
            cycles=len(self._cycle),
            overruns=self.scheduler.overruns,
            skipped=self.scheduler.skipped,
            final_mode=out.mode.value if out is not None else "DISARMED",
            stop_reason=out.stop_reason if out is not None else "",
            faults=list(self.faults),
            counters=self.supervisor.counters,
            lateness_s=np.array(self._lateness),
            cycle_s=np.array(self._cycle),
            step_s=np.array(self._step),
            latency_s=np.array([s - r for r, s in self.sent_after_sample]),
            log=self.log_summary,
            log_failed=self.log_failed,
            log_cycles_lost=self.log_cycles_lost,
        )


def log_metadata(controller_cfg: ControllerConfig, controller: Controller,
                 boundary_m: float, walker: str, source: str,
                 platform: PlatformProfile | None = None,
                 safe_radius_m: float | None = None) -> Mapping[str, str]:
    """The metadata a replay needs to rebuild the controller and the channels; ``platform``:
    the profile a standalone law was built for (:func:`controller_platform`), so that the
    replay rebuilds it for the same bounds, drive lag and tracker; ``safe_radius_m``: the
    platform's safe radius (``animate`` and ``view`` draw it)."""
    extra = {} if platform is None else {"controller_platform": profile_to_json(platform)}
    if safe_radius_m is not None:
        extra["safe_radius_m"] = repr(float(safe_radius_m))
    return extra | {
        "controller_config": controller_kwargs_json(controller_cfg),
        "controller": controller.describe(),
        "level": controller.level,
        "rate_hz": repr(controller.rate_hz),
        "boundary_m": repr(boundary_m),
        "walker": walker,
        "config": source,
    }
