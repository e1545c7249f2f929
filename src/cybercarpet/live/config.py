"""Configuration of the live system: one TOML file per platform, validated at start.

:func:`load_config` reads a file (or, with ``None``, the embedded default
``cybercarpet/data/default-live.toml``: simulated platform, simulated walker, "square"
scenario) with :mod:`tomllib` and turns it into frozen dataclasses.  Every problem -- malformed
TOML, unknown key, missing key, wrong type, value out of range, inconsistent values -- raises a
:class:`ConfigError` whose message names the file and the dotted key and says what is valid.
Every key is documented in ``docs/live-config.md``.

Network addresses default to ``127.0.0.1``: nothing listens on or sends to another machine
unless the file says so.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import os
import re
import tomllib
import types as _types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from cybercarpet.control import registry as _control_registry
from cybercarpet.live.safety import SafetyConfig
from cybercarpet.live.types import Limits
from cybercarpet.plant.profiles import (
    IDEAL,
    PROFILES,
    PlatformError,
    PlatformProfile,
    load_platform,
)

if TYPE_CHECKING:
    from cybercarpet.simulation import Start

__all__ = [
    "ACCEL_LAWS",
    "CONTROLLER_GAINS",
    "CONTROL_LAWS",
    "CONTROL_LEVELS",
    "DEFAULT_CONFIG_RESOURCE",
    "CanopenConfig",
    "ConfigError",
    "ControllerConfig",
    "DrivesConfig",
    "LiveConfig",
    "LogConfig",
    "LoopConfig",
    "PlatformConfig",
    "SafetySection",
    "SimConfig",
    "TrackerConfig",
    "TrackerSourceSection",
    "UdpEndpoint",
    "VrConfig",
    "load_config",
    "parse_config",
    "resolve_log_path",
]

DEFAULT_CONFIG_RESOURCE = "default-live.toml"

CONTROL_LAWS: tuple[str, ...] = tuple(_control_registry.FEEDBACK_LAWS)
CONTROL_LEVELS: tuple[str, ...] = ("velocity", "acceleration")
ACCEL_LAWS: tuple[str, ...] = tuple(_control_registry.ACCELERATION_LAWS)
#: Controller gains accepted in ``[controller]``: name -> (minimum, minimum inclusive?).
CONTROLLER_GAINS: Mapping[str, tuple[float, bool]] = MappingProxyType(
    {"k": (0.0, False), "k_i": (0.0, True), "kw": (0.0, False), "wf_max": (0.0, False),
     "K1": (0.0, False), "K2": (0.0, False)}
)
TRACKER_SOURCES: tuple[str, ...] = ("sim", "udp", "natnet")
#: ``[sim] path_interp``: :data:`cybercarpet.scenarios.PATH_INTERPOLATIONS` (written out here
#: so that loading a config need not import numba; a test holds them equal).
PATH_INTERPOLATIONS: tuple[str, ...] = ("spline", "linear")
DRIVE_BACKENDS: tuple[str, ...] = ("sim", "canopen")
LOCALHOST = "127.0.0.1"


class ConfigError(ValueError):
    """A configuration problem; ``file`` and ``key`` (dotted, may be "") name where."""

    def __init__(self, file: str, key: str, message: str) -> None:
        self.file = file
        self.key = key
        where = f"{file}: {key}: " if key else f"{file}: "
        super().__init__(where + message)


# ---------------------------------------------------------------------------- dataclasses
@dataclass(frozen=True, slots=True)
class PlatformConfig:
    """``[platform]``: geometry of the walkable disc."""

    radius_m: float
    safe_radius_m: float


@dataclass(frozen=True, slots=True)
class LoopConfig:
    """``[loop]``: control loop rate."""

    rate_hz: float = 500.0

    def __post_init__(self) -> None:  # the one check of the loop rate (config and --rate)
        r = self.rate_hz
        if isinstance(r, bool) or not isinstance(r, int | float) or not 1.0 <= r <= 1000.0:
            raise ValueError(f"LoopConfig.rate_hz must be a number of Hz in 1 ... 1000, "
                             f"got {r!r}")

    @property
    def dt_s(self) -> float:
        """Control period, 1/rate_hz."""
        return 1.0 / self.rate_hz


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """``[controller]``: which law and its parameters, as a plain validated mapping.

    ``gains`` holds only the gains present in the file (names from :data:`CONTROLLER_GAINS`);
    the controller applies its own defaults for the others.
    """

    law: str
    level: str = "velocity"
    accel_law: str = "cascaded"
    gains: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    deadzone: tuple[float, float] | None = None  # (R_off, R_on)
    feedforward: bool | None = None  # None: the controller's default
    #: a standalone law's parameters (fields of its specification) given in the file
    params: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    def as_kwargs(self) -> dict[str, Any]:
        """Everything given in the file as one flat dict (law, level, accel_law, gains,
        deadzone and feedforward if set, a standalone law's ``params`` as a dict)."""
        out: dict[str, Any] = {"law": self.law, "level": self.level, "accel_law": self.accel_law}
        out.update(self.gains)
        if self.deadzone is not None:
            out["deadzone"] = self.deadzone
        if self.feedforward is not None:
            out["feedforward"] = self.feedforward
        if self.params:
            out["params"] = dict(self.params)
        return out


@dataclass(frozen=True, slots=True)
class SafetySection:
    """``[safety]``: tracker checks of the safety supervisor."""

    tracker_stale_s: float = 0.1
    tracker_max_age_s: float = 0.05
    walker_max_speed_m_s: float = 3.0
    tracker_jump_tolerance_m: float = 0.05


@dataclass(frozen=True, slots=True)
class UdpEndpoint:
    """A host/port pair (``[tracker.udp]``, ``[vr.udp]``, ``[vr.osc]``)."""

    host: str
    port: int
    enabled: bool = True


@dataclass(frozen=True, slots=True)
class AdapterSection:
    """A TOML table mapped onto an adapter's own configuration dataclass (the schema).

    ``config`` is the adapter's validated dataclass (``UdpJsonTrackerConfig``,
    ``NatNetConfig``, ``Cia402Config``, ``VrOutConfig``), built from the keys of the file;
    ``given`` names the fields the file set or the loader chose (a default that follows the
    loop rate, VR outputs off); the others are the adapter's defaults.
    Fields read as attributes (``section.port``) or items (``section["port"]``).
    """

    config: Any
    given: frozenset[str] = frozenset()

    def as_kwargs(self) -> dict[str, Any]:
        """The fields the file set, as keyword arguments for the adapter's dataclass."""
        return {name: getattr(self.config, name) for name in sorted(self.given)}

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.config, name)

    def __getitem__(self, key: str) -> Any:
        return getattr(self.config, key)

    def get(self, key: str, default: Any = None) -> Any:
        """The field ``key`` of the adapter's config (``default`` if it has none)."""
        return getattr(self.config, key, default)


#: Kept for code written against the earlier names.
TrackerSourceSection = AdapterSection
CanopenConfig = AdapterSection


@dataclass(frozen=True, slots=True)
class TrackerConfig:
    """``[tracker]``: where walker poses come from."""

    source: str
    udp: AdapterSection | None = None  # config: UdpJsonTrackerConfig
    natnet: AdapterSection | None = None  # config: NatNetConfig


@dataclass(frozen=True, slots=True)
class DrivesConfig:
    """``[drives]``: which drive backend."""

    backend: str
    canopen: AdapterSection | None = None  # config: Cia402Config


@dataclass(frozen=True, slots=True)
class VrConfig:
    """``[vr]``: where the virtual pose is sent (UDP JSON datagrams and/or OSC).

    ``config`` is the adapter's :class:`cybercarpet.live.vr_out.VrOutConfig` (the schema):
    ``[vr.udp]`` maps onto its ``json_*`` fields, ``[vr.osc]`` onto ``osc_*``.
    """

    config: Any

    @property
    def udp(self) -> UdpEndpoint:
        c = self.config
        return UdpEndpoint(c.json_host, c.json_port, c.json_enabled)

    @property
    def osc(self) -> UdpEndpoint:
        c = self.config
        return UdpEndpoint(c.osc_host, c.osc_port, c.osc_enabled)

    @property
    def osc_prefix(self) -> str:
        return str(self.config.osc_prefix)

    @property
    def osc_bundle(self) -> bool:
        return bool(self.config.osc_bundle)

    @property
    def send_buffer_bytes(self) -> int | None:
        return self.config.send_buffer_bytes  # type: ignore[no-any-return]

    def as_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``cybercarpet.live.vr_out.VrOutConfig``."""
        return {f.name: getattr(self.config, f.name) for f in dataclasses.fields(self.config)
                if f.init}


@dataclass(frozen=True, slots=True)
class LogConfig:
    """``[log]``: the MCAP log of every cycle."""

    path: str = "cybercarpet-{timestamp}.mcap"
    flush_interval_s: float = 0.5
    fsync: bool = False
    #: rate of Foxglove's /tf (frame transforms) channel, Hz; 0: none (docs/logs.md)
    foxglove_tf_rate_hz: float = 50.0
    #: rate of Foxglove's /scene (3D scene entities) channel, Hz; 0: none
    foxglove_scene_rate_hz: float = 10.0

    def resolve_path(self, when: _dt.datetime | None = None) -> Path:
        """The log path (see :func:`resolve_log_path`)."""
        return resolve_log_path(self.path, when)


#: File name of a log in a directory given as the log path.
DEFAULT_LOG_NAME = "cybercarpet-{timestamp}.mcap"


def resolve_log_path(spec: str, when: _dt.datetime | None = None) -> Path:
    """The log file of ``spec`` (``[log] path`` or ``run --log``): ``{timestamp}`` replaced by
    ``when`` (default: now, UTC) as ``YYYYmmdd-HHMMSS``; a directory (an existing one, or a
    path ending in ``/``) means the file :data:`DEFAULT_LOG_NAME` in it.  Relative paths are
    relative to the current directory."""
    stamp = (when or _dt.datetime.now(_dt.UTC)).strftime("%Y%m%d-%H%M%S")
    text = spec.replace("{timestamp}", stamp)
    path = Path(text)
    if text.endswith(("/", os.sep)) or path.is_dir():
        path = path / DEFAULT_LOG_NAME.replace("{timestamp}", stamp)
    return path


@dataclass(frozen=True, slots=True)
class SimConfig:
    """``[sim]``: the simulated walker and platform.

    ``start`` is the initial state (``[sim.start]``, the fields of
    :class:`cybercarpet.simulation.Start`; None: the papers' start, walker at (0, 1) m facing
    +y with theta = 0, on the singular set of the decoupling law).  ``path`` is a recorded
    virtual-world path CSV (the format of :func:`cybercarpet.scenarios.load_path_csv`)
    walked instead of ``scenario``; a relative path is relative to the config file's folder.
    ``path_interp`` says how it is interpolated between samples (``load_path_csv(interp=)``).
    ``seed`` also chooses the instance of a human-gait scenario (docs/walks.md).
    ``platform`` is the platform profile as the file names it (a built-in name of
    :data:`cybercarpet.plant.profiles.PROFILES` or a profile ``.toml`` file, relative to the
    config file's folder like ``path``), ``profile`` the loaded
    :class:`~cybercarpet.plant.profiles.PlatformProfile`: the simulated drives and the
    simulated tracker follow it (:func:`cybercarpet.interfaces.live_cli.build_adapters`).
    """

    scenario: str = "square"
    seed: int = 0
    start: Start | None = None  # None: the defaults of cybercarpet.simulation.Start
    path: str | None = None
    path_interp: str = "spline"
    platform: str = "ideal"
    profile: PlatformProfile = IDEAL

    def path_file(self, source: str) -> Path | None:
        """``path`` resolved against the folder of the config file ``source`` (the current
        directory for the embedded default or a string)."""
        if self.path is None:
            return None
        p = Path(self.path)
        if not p.is_absolute() and not source.startswith("<"):
            p = Path(source).parent / p
        return p


@dataclass(frozen=True, slots=True)
class OperatorConfig:
    """``[operator]``: the operator key's file (``cybercarpet.live.operator.load_key``)."""

    key_file: str | None = None


@dataclass(frozen=True, slots=True)
class LiveConfig:
    """The whole validated configuration."""

    source: str  # file name, or "<default>"
    platform: PlatformConfig
    loop: LoopConfig
    controller: ControllerConfig
    limits: Limits
    safety: SafetySection
    tracker: TrackerConfig
    drives: DrivesConfig
    vr: VrConfig
    log: LogConfig
    sim: SimConfig
    operator: OperatorConfig = OperatorConfig()

    def safety_config(self) -> SafetyConfig:
        """The :class:`~cybercarpet.live.safety.SafetyConfig` for the supervisor."""
        return SafetyConfig(
            dt_s=self.loop.dt_s,
            limits=self.limits,
            platform_radius_m=self.platform.radius_m,
            safe_radius_m=self.platform.safe_radius_m,
            tracker_stale_s=self.safety.tracker_stale_s,
            tracker_max_age_s=self.safety.tracker_max_age_s,
            walker_max_speed_m_s=self.safety.walker_max_speed_m_s,
            tracker_jump_tolerance_m=self.safety.tracker_jump_tolerance_m,
        )


# ---------------------------------------------------------------------------- validation
_MISSING = object()
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


class _Table:
    """One TOML table being consumed: typed getters, then :meth:`done` rejects leftovers."""

    def __init__(self, file: str, prefix: str, data: object) -> None:
        self.file = file
        self.prefix = prefix
        if not isinstance(data, dict):
            raise ConfigError(file, prefix, f"must be a table, got {_describe(data)}")
        self.data: dict[str, Any] = dict(data)

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def error(self, name: str, message: str) -> ConfigError:
        return ConfigError(self.file, self.key(name), message)

    def _take(self, name: str, default: object) -> object:
        if name in self.data:
            return self.data.pop(name)
        if default is _MISSING:
            raise self.error(name, "missing (required key)")
        return default

    def table(self, name: str, required: bool = False) -> _Table | None:
        value = self._take(name, _MISSING if required else None)
        if value is None:
            return None
        return _Table(self.file, self.key(name), value)

    def number(self, name: str, default: object = _MISSING, *, lo: float | None = None,
               lo_incl: bool = True, hi: float | None = None, hi_incl: bool = True) -> float:
        value = self._take(name, default)
        valid = _range_text(lo, lo_incl, hi, hi_incl)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(name, f"must be a number {valid}, got {_describe(value)}")
        x = float(value)
        ok = math.isfinite(x)
        if ok and lo is not None:
            ok = x >= lo if lo_incl else x > lo
        if ok and hi is not None:
            ok = x <= hi if hi_incl else x < hi
        if not ok:
            raise self.error(name, f"must be a finite number {valid}, got {value!r}")
        return x

    def integer(self, name: str, default: object = _MISSING, *, lo: int | None = None,
                hi: int | None = None) -> int:
        value = self._take(name, default)
        valid = _range_text(lo, True, hi, True)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"must be an integer {valid}, got {_describe(value)}")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise self.error(name, f"must be an integer {valid}, got {value!r}")
        return value

    def boolean(self, name: str, default: object = _MISSING) -> bool:
        value = self._take(name, default)
        if not isinstance(value, bool):
            raise self.error(name, f"must be true or false, got {_describe(value)}")
        return value

    def string(self, name: str, default: object = _MISSING, *,
               choices: tuple[str, ...] | None = None,
               check: Callable[[str], str] | None = None) -> str:
        value = self._take(name, default)
        if choices is not None:
            allowed = " or ".join(repr(c) for c in choices)
            if not isinstance(value, str) or value not in choices:
                raise self.error(name, f"must be one of {allowed}, got {_describe(value)}")
            return value
        if not isinstance(value, str):
            raise self.error(name, f"must be a string, got {_describe(value)}")
        if check is not None:
            problem = check(value)
            if problem:
                raise self.error(name, f"{problem}, got {value!r}")
        return value

    def done(self) -> None:
        if self.data:
            name = sorted(self.data)[0]
            raise self.error(name, f"unknown key (valid keys are documented in "
                                   f"docs/live-config.md; unknown: {sorted(self.data)})")


def _describe(value: object) -> str:
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return f"an array {value!r}"
    return f"{type(value).__name__} {value!r}"


def _range_text(lo: float | None, lo_incl: bool, hi: float | None, hi_incl: bool) -> str:
    parts = []
    if lo is not None:
        parts.append(f"{'>=' if lo_incl else '>'} {lo:g}")
    if hi is not None:
        parts.append(f"{'<=' if hi_incl else '<'} {hi:g}")
    return " and ".join(parts) if parts else "(any finite value)"


def _name_problem(value: str) -> str:
    if _NAME_RE.match(value):
        return ""
    return "must be a non-empty name of letters, digits, '_', '-', '.'"


def _nonempty_problem(value: str) -> str:
    return "" if value.strip() else "must be a non-empty string"


# ---------------------------------------------------------------------------- sections
def _loop(t: _Table | None) -> LoopConfig:
    if t is None:
        return LoopConfig()
    return _adapter(t, LoopConfig).config  # type: ignore[no-any-return]


#: ``[controller]`` keys that only the acceleration level uses (paper 2's laws (16), (20)).
ACCELERATION_ONLY_KEYS: tuple[str, ...] = ("accel_law", "K1", "K2")
#: ``[controller]`` keys that only the feedforward (13)-(15) of paper 1 uses.
FEEDFORWARD_ONLY_KEYS: tuple[str, ...] = ("kw", "wf_max")


def _standalone_controller(t: _Table, law: str) -> ControllerConfig:
    """``[controller]`` of a standalone law (``perceptual``, ``mpc``: a law that builds its own
    controller): ``level`` is the law's own (may be left out), every other key a field of the
    law's specification, validated by building it (the error names the key)."""
    from cybercarpet.control.controllers import law_spec

    cls = _control_registry.feedback_law(law)
    level = t.string("level", cls.level, choices=CONTROL_LEVELS)
    if level != cls.level:
        raise t.error("level", f'law = "{law}" runs at level "{cls.level}" (its own); remove '
                               f"the key or set it to \"{cls.level}\"")  # fmt: skip
    fields = _control_registry.law_fields(law)
    params: dict[str, Any] = {}
    for name in sorted(t.data):
        if name not in fields:
            raise t.error(name, f'is not a parameter of law = "{law}" (its parameters: '
                                f"{', '.join(fields) or 'none'}); remove it")  # fmt: skip
        params[name] = t.data.pop(name)
    for name, value in params.items():
        try:
            law_spec(law, {name: value})
        except ValueError as e:
            raise t.error(name, str(e)) from None
    try:
        law_spec(law, params)
    except ValueError as e:  # a combination the spec refuses
        raise t.error(sorted(params)[0] if params else "law", str(e)) from None
    return ControllerConfig(law, level, params=MappingProxyType(params))


def _controller(t: _Table, platform: PlatformConfig) -> ControllerConfig:
    # the registry as it is now, so that a law registered after this module's import counts
    law = t.string("law", choices=tuple(_control_registry.FEEDBACK_LAWS))
    if _control_registry.feedback_law(law).standalone():
        return _standalone_controller(t, law)
    level = t.string("level", "velocity", choices=CONTROL_LEVELS)
    given = set(t.data)
    accel_law = t.string("accel_law", "cascaded", choices=ACCEL_LAWS)
    gains: dict[str, float] = {}
    for name, (lo, incl) in CONTROLLER_GAINS.items():
        if name in t.data:
            gains[name] = t.number(name, lo=lo, lo_incl=incl)
    deadzone: tuple[float, float] | None = None
    if "deadzone" in t.data:
        raw = t.data.pop("deadzone")
        valid = (f"must be an array of two numbers [R_off, R_on] with "
                 f"0 < R_off <= R_on <= platform.safe_radius_m ({platform.safe_radius_m:g}), "
                 "as cybercarpet.control.DeadZone requires")
        if (not isinstance(raw, list) or len(raw) != 2
                or any(isinstance(x, bool) or not isinstance(x, int | float) for x in raw)):
            raise t.error("deadzone", f"{valid}, got {_describe(raw)}")
        r_off, r_on = float(raw[0]), float(raw[1])
        if not (math.isfinite(r_off) and math.isfinite(r_on)
                and 0.0 < r_off <= r_on <= platform.safe_radius_m):
            raise t.error("deadzone", f"{valid}, got {raw!r}")
        deadzone = (r_off, r_on)
    feedforward = t.boolean("feedforward", None) if "feedforward" in t.data else None
    if level == "velocity":  # a key the controller would ignore is a mistake, not a default
        for name in ACCELERATION_ONLY_KEYS:
            if name in given:
                raise t.error(name, 'is used only at controller.level = "acceleration" '
                                    '(this file runs at level "velocity"); remove it or set '
                                    'level = "acceleration"')
    if law == "none":
        for name in (*CONTROLLER_GAINS, "deadzone", "feedforward", "accel_law"):
            if name in given:
                raise t.error(name, 'is not used by law = "none" (no control); remove it')
    if law != "iol-integral" and "k_i" in given:
        raise t.error("k_i", 'is the integral gain of law = "iol-integral" only; remove it')
    if feedforward is False:
        for name in FEEDFORWARD_ONLY_KEYS:
            if name in given:
                raise t.error(name, "is a gain of the feedforward, which this file turns off "
                                    "(controller.feedforward = false); remove it")
    t.done()
    return ControllerConfig(law, level, accel_law, MappingProxyType(gains), deadzone,
                            feedforward)


#: ``SafetyConfig`` field -> its TOML key (None: not a key, it comes from elsewhere).
SAFETY_KEYS: Mapping[str, str | None] = MappingProxyType({
    "dt_s": None, "limits": None,  # 1 / loop.rate_hz, and [limits]
    "platform_radius_m": "platform.radius_m", "safe_radius_m": "platform.safe_radius_m",
})
#: Bounds of the live configuration beyond those the supervisor needs (which
#: ``SafetyConfig`` checks): what a CyberCarpet-type platform can mean.  TOML key -> maximum.
SANITY_MAXIMA: Mapping[str, float] = MappingProxyType({
    "platform.radius_m": 100.0,
    "limits.v_max_m_s": 10.0, "limits.omega_max_rad_s": 10.0,
    "limits.a_max_m_s2": 20.0, "limits.eta_max_rad_s2": 20.0,
    "safety.tracker_stale_s": 5.0, "safety.tracker_max_age_s": 5.0,
    "safety.walker_max_speed_m_s": 20.0, "safety.tracker_jump_tolerance_m": 1.0,
})


def _supervision(platform_t: _Table, limits_t: _Table, safety_t: _Table,
                 loop: LoopConfig) -> SafetyConfig:
    """``[platform]``, ``[limits]`` and ``[safety]`` mapped onto the supervisor's own
    :class:`SafetyConfig` (and :class:`Limits`), which checks every bound it relies on; then
    the :data:`SANITY_MAXIMA`, each checked once, here."""
    limit_names = tuple(f.name for f in dataclasses.fields(Limits))
    limits = _adapter(limits_t, Limits, required=limit_names).config
    d = SafetySection()
    section = _adapter(
        safety_t, SafetyConfig, keys=SAFETY_KEYS, tables={"platform": platform_t},
        required=("platform_radius_m", "safe_radius_m"),
        defaults={"dt_s": loop.dt_s, "limits": limits, "tracker_stale_s": d.tracker_stale_s,
                  "tracker_max_age_s": d.tracker_max_age_s},
        names_in_messages={f"limits.{n}": (limits_t, n) for n in limit_names},
    )
    config: SafetyConfig = section.config
    tables = {"platform": platform_t, "limits": limits_t, "safety": safety_t}
    values = {"platform": config, "limits": config.limits, "safety": config}
    for key, hi in SANITY_MAXIMA.items():
        table, name = key.split(".")
        field_name = "platform_radius_m" if key == "platform.radius_m" else name
        value = getattr(values[table], field_name)
        if value > hi:
            raise tables[table].error(name, f"must be <= {hi:g} (a bound of the live "
                                            f"configuration), got {value!r}")
    return config


# ---------------------------------------------------------------------------- adapter schema
# The adapters' frozen dataclasses are the schema of their tables: a key is a field, its type
# the field's annotation and its bounds the checks of the dataclass's __post_init__ (each
# bound is checked there once; this module adds only the TOML spelling).  A field added to
# an adapter's dataclass is a key of its table with no change here.
_TYPE_WORDS = {int: "an integer", float: "a number", str: "a string", bool: "true or false",
               tuple: "an array"}


def _field_types(cls: type) -> dict[str, tuple[type, ...]]:
    """Field name -> the plain types its annotation admits (``NoneType`` for ``X | None``)."""
    hints = typing.get_type_hints(cls)
    out: dict[str, tuple[type, ...]] = {}
    for f in dataclasses.fields(cls):
        if not f.init or f.name.startswith("_"):
            continue
        hint = hints[f.name]
        args = typing.get_args(hint) if typing.get_origin(hint) in (typing.Union,
                                                                     _types.UnionType) else (hint,)
        out[f.name] = tuple(typing.get_origin(a) or a for a in args)
    return out


def _toml_value(value: object, types: tuple[type, ...]) -> tuple[bool, object]:
    """``(ok, value)``: the TOML value as the field's type (an integer for a float field, an
    array for a tuple, ``""`` for ``None`` in an optional string)."""
    if value == "" and type(None) in types and str in types:
        return True, None
    for t in types:
        if t is float and isinstance(value, int | float) and not isinstance(value, bool):
            return True, float(value)
        if t is int and isinstance(value, int) and not isinstance(value, bool):
            return True, value
        if t is bool and isinstance(value, bool):
            return True, value
        if t is str and isinstance(value, str):
            return True, value
        if t is tuple and isinstance(value, list):
            return True, tuple(value)
    return False, value


def _adapter(t: _Table, cls: type, *, keys: Mapping[str, str | None] | None = None,
             tables: Mapping[str, _Table] | None = None,
             required: tuple[str, ...] = (),
             defaults: Mapping[str, Any] | None = None,
             names_in_messages: Mapping[str, tuple[_Table, str]] | None = None,
             ) -> AdapterSection:
    """Build ``cls`` from table ``t``: one key per field of ``cls``, except that ``keys`` maps
    a field onto a key of another table of ``tables`` (``{"json_port": "udp.port"}``).

    Raises ConfigError naming the dotted key: unknown key, wrong type, missing ``required``
    key, or the message of ``cls.__post_init__`` for a value it rejects.  ``defaults``
    replaces the adapter's default of a field the file leaves out; a field that ``keys``
    maps to None is not a key (``defaults`` gives it).  ``names_in_messages`` maps further
    names an error message may be about (``"limits.v_max_m_s"``) onto their table and key.
    """
    keys = dict(keys or {})
    tables = dict(tables or {})
    types = _field_types(cls)
    where: dict[str, tuple[_Table, str]] = {}
    for name in types:
        spec = keys.get(name, name)
        if spec is None:
            continue
        table_name, _, key = spec.rpartition(".")
        if table_name and table_name not in tables:
            continue  # that table is not in the file: the adapter's defaults
        where[name] = (tables[table_name] if table_name else t, key)
    kwargs: dict[str, Any] = {}
    for name, (table, key) in where.items():
        if key not in table.data:
            if name in required:
                raise table.error(key, "missing (required key)")
            continue
        raw = table.data.pop(key)
        ok, value = _toml_value(raw, types[name])
        if not ok:
            words = " or ".join(_TYPE_WORDS.get(x, x.__name__) for x in types[name]
                                if x is not type(None))
            raise table.error(key, f"must be {words}, got {_describe(raw)}")
        kwargs[name] = value
    for table in [t, *tables.values()]:
        table.done()
    try:
        config = cls(**{**(defaults or {}), **kwargs})
    except (ValueError, TypeError) as exc:
        message = str(exc)
        extra = dict(names_in_messages or {})
        name = _field_named_in(message, [*kwargs, *where, *extra])
        table, key = {**where, **extra}.get(name, (t, "")) if name else (t, "")
        raise ConfigError(t.file, table.key(key) if key else t.prefix, message) from None
    passed = set(kwargs) | set(defaults or {})
    return AdapterSection(config, frozenset(n for n in passed if n in types))


def _field_named_in(message: str, names: list[str]) -> str:
    """The field a dataclass's error message is about: the first field name in it."""
    best, pos = "", len(message) + 1
    for name in sorted(set(names), key=len, reverse=True):
        m = re.search(rf"(?<![A-Za-z0-9_]){re.escape(name)}(?![A-Za-z0-9_])", message)
        if m and m.start() < pos:
            best, pos = name, m.start()
    return best


def _tracker(t: _Table, loop: LoopConfig) -> TrackerConfig:
    from cybercarpet.live.tracker.natnet import NatNetConfig
    from cybercarpet.live.tracker.udp_json import UdpJsonTrackerConfig

    source = t.string("source", choices=TRACKER_SOURCES)
    udp_t = t.table("udp", required=source == "udp")
    natnet_t = t.table("natnet", required=source == "natnet")
    t.done()
    udp = (_adapter(udp_t, UdpJsonTrackerConfig, required=("port",),
                    defaults=_rate_defaults(UdpJsonTrackerConfig, loop)) if udp_t else None)
    natnet = (_adapter(natnet_t, NatNetConfig, required=("rigid_body_id",),
                       defaults=_rate_defaults(NatNetConfig, loop)) if natnet_t else None)
    return TrackerConfig(source, udp, natnet)


def _rate_defaults(cls: type, loop: LoopConfig) -> dict[str, Any]:
    """Defaults that follow the loop rate: a tracker source's ``poll_budget_s`` (if it has
    one) is 20 % of the loop period, not the adapter's default for 500 Hz."""
    names = {f.name for f in dataclasses.fields(cls)}
    return {"poll_budget_s": 0.2 * loop.dt_s} if "poll_budget_s" in names else {}


#: ``[drives.canopen]`` keys the file must give (the drive's geometry and wiring).
CANOPEN_REQUIRED = ("channel", "belt_node_id", "turntable_node_id", "belt_counts_per_rev",
                    "belt_gear_ratio", "belt_metres_per_rev", "turntable_counts_per_rev",
                    "turntable_gear_ratio")


def _drives(t: _Table) -> DrivesConfig:
    backend = t.string("backend", choices=DRIVE_BACKENDS)
    c = t.table("canopen", required=backend == "canopen")
    t.done()
    canopen = None
    if c is not None:
        from cybercarpet.live.drives.cia402 import Cia402Config

        canopen = _adapter(c, Cia402Config, required=CANOPEN_REQUIRED)
    return DrivesConfig(backend, canopen)


#: ``VrOutConfig`` field -> its key under ``[vr]``.
VR_KEYS: Mapping[str, str] = MappingProxyType({
    "json_enabled": "udp.enabled", "json_host": "udp.host", "json_port": "udp.port",
    "osc_enabled": "osc.enabled", "osc_host": "osc.host", "osc_port": "osc.port",
    "osc_prefix": "osc.prefix", "osc_bundle": "osc.bundle",
})


def _vr(t: _Table | None, source: str) -> VrConfig:
    from cybercarpet.live.vr_out import VrOutConfig

    t = t if t is not None else _Table(source, "vr", {})
    tables = {"udp": t.table("udp"), "osc": t.table("osc")}
    present = {k: v for k, v in tables.items() if v is not None}
    # nothing is sent anywhere unless the file enables it (the adapter's own default is on)
    return VrConfig(_adapter(t, VrOutConfig, keys=VR_KEYS, tables=present,
                             defaults={"json_enabled": False, "osc_enabled": False}).config)


def _log(t: _Table | None) -> LogConfig:
    if t is None:
        return LogConfig()
    d = LogConfig()
    path = t.string("path", d.path, check=_nonempty_problem)
    if "\x00" in path:
        raise t.error("path", "must not contain NUL characters")
    cfg = LogConfig(
        path=path,
        flush_interval_s=t.number("flush_interval_s", d.flush_interval_s, lo=0.0, lo_incl=False,
                                  hi=10.0),
        fsync=t.boolean("fsync", d.fsync),
        foxglove_tf_rate_hz=t.number("foxglove_tf_rate_hz", d.foxglove_tf_rate_hz, lo=0.0,
                                     hi=1000.0),
        foxglove_scene_rate_hz=t.number("foxglove_scene_rate_hz", d.foxglove_scene_rate_hz,
                                        lo=0.0, hi=100.0),
    )
    t.done()
    return cfg


def _sim(t: _Table | None, source: str) -> SimConfig:
    if t is None:
        return SimConfig()
    if "scenario" in t.data and "path" in t.data:
        raise t.error("path", "give either sim.scenario (a scripted walk) or sim.path (a "
                              "recorded path CSV), not both")
    scenario = t.string("scenario", "square", check=_name_problem)
    seed = t.integer("seed", 0, lo=0, hi=2**63 - 1)
    path = t.string("path", check=_nonempty_problem) if "path" in t.data else None
    path_interp = t.string("path_interp", "spline", choices=PATH_INTERPOLATIONS)
    platform = t.string("platform", "ideal", check=_nonempty_problem)
    start_t = t.table("start")
    t.done()
    profile = _platform_profile(t, platform, source)
    start = None
    if start_t is not None:
        from cybercarpet.simulation import Start

        start = _adapter(start_t, Start).config
    return SimConfig(scenario, seed, start, path, path_interp, platform, profile)


def _platform_profile(t: _Table, spec: str, source: str) -> PlatformProfile:
    """``[sim] platform``: a built-in profile by name, else a profile file (relative to the
    config file's folder, like ``sim.path``); any problem is a ConfigError at ``sim.platform``
    naming the choices."""
    choices = (f"choose one of {', '.join(repr(n) for n in PROFILES)} or a profile .toml "
               "file (docs/live-config.md, [sim])")
    if spec in PROFILES:
        return PROFILES[spec]
    p = Path(spec)
    if not p.is_absolute() and not source.startswith("<"):
        p = Path(source).parent / p
    if not spec.lower().endswith(".toml") and not p.is_file():
        raise t.error("platform", f"unknown platform {spec!r}; {choices}")
    if not p.is_file():
        raise t.error("platform", f"platform file {str(p)!r} not found; {choices}")
    try:
        return load_platform(str(p))
    except PlatformError as exc:
        raise t.error("platform", f"{exc}") from None


def _operator(t: _Table | None) -> OperatorConfig:
    if t is None:
        return OperatorConfig()
    cfg = OperatorConfig(t.string("key_file", check=_nonempty_problem) if "key_file" in t.data
                         else None)
    t.done()
    return cfg


#: ``[limits]`` key -> (the profile's drive bound it must not exceed, what it bounds, unit).
LIMIT_BOUNDS: Mapping[str, tuple[str, str, str]] = MappingProxyType({
    "v_max_m_s": ("v_max_m_s", "belt speed", "m/s"),
    "omega_max_rad_s": ("omega_max_rad_s", "turntable rate", "rad/s"),
    "a_max_m_s2": ("a_max_m_s2", "belt acceleration", "m/s^2"),
    "eta_max_rad_s2": ("eta_max_rad_s2", "turntable acceleration", "rad/s^2"),
})


def _check_platform_profile(source: str, sim: SimConfig, limits: Limits,
                            tracker: TrackerConfig, drives: DrivesConfig, safety: SafetySection,
                            loop: LoopConfig) -> None:
    """``[sim] platform`` against the rest of the file: a profile other than the ideal one
    models the simulated drives and tracker, so it needs ``drives.backend = "sim"``; and the
    supervisor's ``[limits]`` must lie within a bounded profile's drive bounds.

    Why an error and not a warning: the supervisor's guarantees (every command within
    ``[limits]``, the stop ramp at ``a_max_m_s2``/``eta_max_rad_s2``) describe the motion only
    if the drives can follow them.  Limits above the drives' bounds mean the simulated drives
    saturate below what the supervisor allows: stops take longer than the supervisor's ramp,
    the log's set-points are not what the platform did, and the run measures another
    system than the file describes.  A real rig's limits must lie within its drives too.

    Likewise the profile's tracker against ``[safety]``: a latency (plus jitter and the wait
    for the next cycle) beyond ``tracker_max_age_s`` would have every sample rejected as late,
    and a tracker period that, with that latency, exceeds ``tracker_stale_s`` would stop the
    platform between two samples: the run could never walk."""
    profile = sim.profile
    if profile.ideal and sim.platform == "ideal":
        return
    if drives.backend != "sim":
        raise ConfigError(source, "sim.platform",
                          f"platform {sim.platform!r} models the simulated drives and tracker; "
                          f"this file has drives.backend = {drives.backend!r}: remove "
                          f"sim.platform (or set it to \"ideal\") or use drives.backend = "
                          f"\"sim\"")
    for key, (bound, what, unit) in LIMIT_BOUNDS.items():
        limit = getattr(limits, key)
        drive = getattr(profile.drives, bound)
        if limit > drive:
            raise ConfigError(
                source, f"limits.{key}",
                f"{limit:g} {unit} exceeds the {what} the drives of platform "
                f"{profile.name!r} (sim.platform = {sim.platform!r}) can deliver, "
                f"drives.{bound} = {drive:g} {unit}: the simulated drives would saturate below "
                f"what the supervisor allows; set limits.{key} <= {drive:g}")
    sensing = profile.sensing
    if not sensing.perfect and tracker.source == "sim":
        oldest = sensing.latency_s + sensing.jitter_s + loop.dt_s
        if oldest > safety.tracker_max_age_s:
            raise ConfigError(
                source, "safety.tracker_max_age_s",
                f"{safety.tracker_max_age_s:g} s is below the age of the samples of platform "
                f"{profile.name!r}'s tracker (sensing.latency_s + sensing.jitter_s + one loop "
                f"period = {oldest:g} s): every sample would be rejected as late; raise it "
                f"above {oldest:g} s")
        period = 0.0 if sensing.rate_hz is None else 1.0 / sensing.rate_hz
        if period + oldest > safety.tracker_stale_s:
            raise ConfigError(
                source, "safety.tracker_stale_s",
                f"{safety.tracker_stale_s:g} s is below the longest wait for a sample of "
                f"platform {profile.name!r}'s tracker (1/sensing.rate_hz + latency + jitter "
                f"+ one loop period = {period + oldest:g} s): the supervisor would stop "
                f"between two samples; raise it above {period + oldest:g} s")


# ---------------------------------------------------------------------------- entry points
def parse_config(text: str, source: str = "<string>") -> LiveConfig:
    """Parse and validate TOML ``text``; ``source`` names it in error messages."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "", f"malformed TOML: {exc}") from None
    root = _Table(source, "", data)
    platform_t = root.table("platform", required=True)
    loop = _loop(root.table("loop"))
    controller_t = root.table("controller", required=True)
    limits_t = root.table("limits", required=True)
    safety_t = root.table("safety") or _Table(source, "safety", {})
    assert platform_t is not None and controller_t is not None and limits_t is not None
    supervision = _supervision(platform_t, limits_t, safety_t, loop)
    platform = PlatformConfig(supervision.platform_radius_m, supervision.safe_radius_m)
    limits = supervision.limits
    safety = SafetySection(supervision.tracker_stale_s, supervision.tracker_max_age_s,
                           supervision.walker_max_speed_m_s,
                           supervision.tracker_jump_tolerance_m)
    controller = _controller(controller_t, platform)
    tracker = _tracker(root.table("tracker", required=True), loop)  # type: ignore[arg-type]
    drives = _drives(root.table("drives", required=True))  # type: ignore[arg-type]
    vr = _vr(root.table("vr"), source)
    log = _log(root.table("log"))
    sim = _sim(root.table("sim"), source)
    operator = _operator(root.table("operator"))
    root.done()
    _check_platform_profile(source, sim, limits, tracker, drives, safety, loop)
    cfg = LiveConfig(source, platform, loop, controller, limits, safety, tracker, drives, vr,
                     log, sim, operator)
    try:
        cfg.safety_config()
    except ValueError as exc:  # cross-checks not covered above; should not happen
        raise ConfigError(source, "safety", str(exc)) from None
    return cfg


def load_config(path: str | os.PathLike[str] | None = None) -> LiveConfig:
    """Load and validate a configuration file; ``None`` loads the embedded default.

    Raises:
        ConfigError: naming the file and the dotted key, for any problem.
    """
    if path is None:
        source = f"<default {DEFAULT_CONFIG_RESOURCE}>"
        text = (resources.files("cybercarpet") / "data" / DEFAULT_CONFIG_RESOURCE).read_text(
            encoding="utf-8")
        return parse_config(text, source)
    source = os.fspath(path)
    try:
        raw = Path(source).read_bytes()
    except OSError as exc:
        raise ConfigError(source, "", f"cannot read the file: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(source, "", f"not UTF-8 text (TOML must be UTF-8): {exc}") from None
    return parse_config(text, source)
