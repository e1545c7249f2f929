"""Platform profiles: the drives and the tracker of one platform, by name or from a file.

A profile has two parts, each a frozen, validated dataclass:

* :class:`DriveModel` -- each axis (belt ``v``, turntable ``omega``) follows its velocity
  set-point after a dead time of ``dead_time_cycles`` bus cycles through a first-order lag
  of time constant ``lag_s``, bounded in velocity and acceleration (belt ``|v| <=
  v_max_m_s``, ``|a| <= a_max_m_s2``; turntable ``|omega| <= omega_max_rad_s``, ``|eta| <=
  eta_max_rad_s2``); set-points pass through the one direction-keeping scaling of
  :mod:`cybercarpet.plant.bounds` first (:mod:`cybercarpet.plant.drives`).
* :class:`SensingModel` -- the tracker: its rate (``None``: at the control rate, at the
  control instants), a latency from when a pose is taken to when the loop can use it
  (``latency_s`` plus a per-sample extra drawn uniformly from ``[0, jitter_s]``), white
  position and heading noise (standard deviations), the probability that a sample is lost
  (``dropout``) or is an outlier (``outlier``: position off by ``outlier_m`` in a random
  direction), and the tracked point's offset from the body's centre in the walker's frame
  (``offset_fwd_m`` forward, ``offset_lat_m`` to the left: a head-mounted marker sits ahead
  of the body's vertical axis) (:mod:`cybercarpet.plant.sensing`).

Built-in profiles (:data:`PROFILES`):

``ideal``
    the papers' assumptions: unbounded drives that deliver any velocity at once, a perfect
    tracker at the control rate.  The default everywhere, so every reproduced figure stays as
    it is.
``prototype``
    a built platform: belt ``|v| <= 2 m/s`` and turntable ``|omega| <= 2 rad/s`` (top
    speeds of a built prototype: its belt stops at about 2 m/s; 2 rad/s is also the papers'
    feedforward saturation ``|omega_f| <= 2 rad/s``), ``|a| <= 2 m/s^2``, ``|eta| <= 4
    rad/s^2``, drive lag 0.05 s and one bus cycle of dead time, tracker at 120 Hz with 0.02 s
    latency (+ up to 2 ms jitter), 2 mm / 0.5 deg noise, 1 % dropped samples, 0.1 % outliers
    of 0.3 m, the tracked point 0.08 m ahead of the body's centre.  Apart from the top speeds
    every figure is an assumption of this project (typical of industrial servo drives and
    optical trackers), not a measurement of a platform.

A profile file (TOML) sets any of these; the rest come from ``base`` (default ``ideal``)::

    name = "our-rig"            # optional: default the file's stem
    base = "prototype"          # optional: the built-in profile it starts from
    description = "..."         # optional
    [drives]
    v_max_m_s = 1.8
    lag_s = 0.08
    [sensing]
    rate_hz = 240
    position_noise_m = 0.001

Every problem (unreadable file, bad TOML, unknown key, wrong type, value out of range) is a
:class:`PlatformError` that names the file and the key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

__all__ = [
    "IDEAL",
    "PROFILES",
    "PROTOTYPE",
    "DriveModel",
    "PlatformError",
    "PlatformProfile",
    "SensingModel",
    "load_platform",
    "profile_from_json",
    "profile_to_json",
]


class PlatformError(ValueError):
    """A platform profile name or file that cannot be used; the message names it."""


def _real(owner: str, name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PlatformError(f"{owner}.{name} must be a number, got {value!r}")
    return float(value)


def _positive(owner: str, name: str, value: object, *, inf_ok: bool = True) -> float:
    x = _real(owner, name, value)
    if math.isnan(x) or x <= 0.0 or (math.isinf(x) and not inf_ok):
        allowed = "> 0 (inf: unbounded)" if inf_ok else "finite and > 0"
        raise PlatformError(f"{owner}.{name} must be {allowed}, got {value!r}")
    return x


def _non_negative(owner: str, name: str, value: object) -> float:
    x = _real(owner, name, value)
    if not (math.isfinite(x) and x >= 0.0):
        raise PlatformError(f"{owner}.{name} must be finite and >= 0, got {value!r}")
    return x


def _probability(owner: str, name: str, value: object) -> float:
    x = _real(owner, name, value)
    if not (0.0 <= x < 1.0):
        raise PlatformError(f"{owner}.{name} must be a probability in [0, 1), got {value!r}")
    return x


@dataclass(frozen=True)
class DriveModel:
    """The drives of both axes (module doc).  The defaults are the ideal drive: unbounded,
    no lag, no dead time."""

    v_max_m_s: float = math.inf
    a_max_m_s2: float = math.inf
    omega_max_rad_s: float = math.inf
    eta_max_rad_s2: float = math.inf
    lag_s: float = 0.0
    dead_time_cycles: int = 0

    def __post_init__(self) -> None:
        for name in ("v_max_m_s", "a_max_m_s2", "omega_max_rad_s", "eta_max_rad_s2"):
            object.__setattr__(self, name, _positive("drives", name, getattr(self, name)))
        object.__setattr__(self, "lag_s", _non_negative("drives", "lag_s", self.lag_s))
        d = self.dead_time_cycles
        if isinstance(d, bool) or not isinstance(d, int) or not 0 <= d <= 100:
            raise PlatformError(
                f"drives.dead_time_cycles must be an integer in 0..100, got {d!r}"
            )

    @property
    def bounded(self) -> bool:
        """True if any velocity or acceleration bound is finite."""
        return any(
            math.isfinite(x)
            for x in (self.v_max_m_s, self.a_max_m_s2, self.omega_max_rad_s, self.eta_max_rad_s2)
        )

    @property
    def ideal(self) -> bool:
        """True for the papers' drive: unbounded, no lag, no dead time."""
        return not self.bounded and self.lag_s == 0.0 and self.dead_time_cycles == 0


@dataclass(frozen=True)
class SensingModel:
    """The tracker (module doc).  The defaults are the perfect tracker: the true pose of the
    body's centre at the control instants, no delay, no noise, nothing lost."""

    rate_hz: float | None = None
    latency_s: float = 0.0
    jitter_s: float = 0.0
    position_noise_m: float = 0.0
    heading_noise_rad: float = 0.0
    dropout: float = 0.0
    outlier: float = 0.0
    outlier_m: float = 0.3
    offset_fwd_m: float = 0.0
    offset_lat_m: float = 0.0

    def __post_init__(self) -> None:
        if self.rate_hz is not None:
            rate = _positive("sensing", "rate_hz", self.rate_hz, inf_ok=False)
            if rate > 10_000.0:
                raise PlatformError(f"sensing.rate_hz must be <= 10000 Hz, got {rate!r}")
            object.__setattr__(self, "rate_hz", rate)
        for name in ("latency_s", "jitter_s", "position_noise_m", "heading_noise_rad",
                     "outlier_m"):  # fmt: skip
            object.__setattr__(self, name, _non_negative("sensing", name, getattr(self, name)))
        if self.latency_s + self.jitter_s > 1.0:
            raise PlatformError(
                f"sensing.latency_s + sensing.jitter_s must be <= 1 s, got "
                f"{self.latency_s + self.jitter_s!r}"
            )
        for name in ("dropout", "outlier"):
            object.__setattr__(self, name, _probability("sensing", name, getattr(self, name)))
        for name in ("offset_fwd_m", "offset_lat_m"):
            x = _real("sensing", name, getattr(self, name))
            if not (math.isfinite(x) and abs(x) <= 1.0):
                raise PlatformError(f"sensing.{name} must be within +-1 m, got {x!r}")
            object.__setattr__(self, name, x)

    @property
    def perfect(self) -> bool:
        """True for the papers' tracker: the true centre pose at every control instant."""
        return self == SensingModel()


@dataclass(frozen=True)
class PlatformProfile:
    """A named platform: its drives and its tracker."""

    name: str
    drives: DriveModel = field(default_factory=DriveModel)
    sensing: SensingModel = field(default_factory=SensingModel)
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise PlatformError(f"a platform profile needs a name, got {self.name!r}")
        if not isinstance(self.drives, DriveModel):
            raise PlatformError(f"drives must be a DriveModel, got {self.drives!r}")
        if not isinstance(self.sensing, SensingModel):
            raise PlatformError(f"sensing must be a SensingModel, got {self.sensing!r}")

    @property
    def ideal(self) -> bool:
        """True if this is the papers' platform (ideal drives, perfect tracker)."""
        return self.drives.ideal and self.sensing.perfect


IDEAL = PlatformProfile(
    "ideal",
    description="the papers' assumptions: unbounded drives that deliver any velocity at once, "
    "a perfect tracker at the control rate",
)
PROTOTYPE = PlatformProfile(
    "prototype",
    DriveModel(
        v_max_m_s=2.0, a_max_m_s2=2.0, omega_max_rad_s=2.0, eta_max_rad_s2=4.0, lag_s=0.05,
        dead_time_cycles=1,
    ),  # fmt: skip
    SensingModel(
        rate_hz=120.0, latency_s=0.02, jitter_s=0.002, position_noise_m=0.002,
        heading_noise_rad=math.radians(0.5), dropout=0.01, outlier=0.001, outlier_m=0.3,
        offset_fwd_m=0.08,
    ),  # fmt: skip
    "a built platform: belt 2 m/s, 2 m/s^2; turntable 2 rad/s, 4 rad/s^2; drive lag 0.05 s; "
    "tracker 120 Hz, 0.02 s latency, 2 mm / 0.5 deg noise (top speeds from the papers, the "
    "rest assumed)",
)
#: The built-in profiles by name.
PROFILES: dict[str, PlatformProfile] = {p.name: p for p in (IDEAL, PROTOTYPE)}


def _section(path: Path, table: object, cls: type, base: Any) -> Any:
    section = cls.__name__.removesuffix("Model").lower()
    section = {"drive": "drives"}.get(section, section)
    if not isinstance(table, dict):
        raise PlatformError(f"{path}: [{section}] must be a table, got {table!r}")
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(table) - names)
    if unknown:
        raise PlatformError(
            f"{path}: unknown key {section}.{unknown[0]}; valid keys: {', '.join(sorted(names))}"
        )
    try:
        return replace(base, **table)
    except PlatformError as e:
        raise PlatformError(f"{path}: {e}") from None
    except TypeError as e:  # pragma: no cover - replace() with checked names
        raise PlatformError(f"{path}: [{section}]: {e}") from None


def profile_to_json(profile: PlatformProfile) -> str:
    """``profile`` as JSON (every field; an unbounded drive's ``inf`` as JSON's ``Infinity``,
    which :func:`profile_from_json` and Python's json read): what a live log stores so that its
    replay rebuilds a standalone law for the bounds it was run with."""
    import dataclasses
    import json

    return json.dumps(dataclasses.asdict(profile), sort_keys=True)


def profile_from_json(text: str) -> PlatformProfile:
    """Inverse of :func:`profile_to_json`; :class:`PlatformError` names what is wrong."""
    import json

    try:
        d = json.loads(text)
        return PlatformProfile(d["name"], DriveModel(**d["drives"]),
                               SensingModel(**d["sensing"]), d.get("description", ""))
    except (ValueError, KeyError, TypeError) as e:
        raise PlatformError(f"bad platform profile JSON: {e}") from None


def load_platform(spec: str | PlatformProfile) -> PlatformProfile:
    """The profile ``spec`` names: a built-in name (:data:`PROFILES`) or a TOML file (module
    doc; a spec ending in ``.toml`` or naming an existing file is read as one)."""
    if isinstance(spec, PlatformProfile):
        return spec
    if not isinstance(spec, str):
        raise PlatformError(f"a platform is a profile name or a .toml file, got {spec!r}")
    path = Path(spec)
    if spec in PROFILES and not path.is_file():
        return PROFILES[spec]
    if not (spec.lower().endswith(".toml") or path.is_file()):
        raise PlatformError(
            f"unknown platform {spec!r}; choose one of {', '.join(PROFILES)} or give a "
            ".toml profile file"
        )
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise PlatformError(f"cannot read platform file {spec!r}: {e}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise PlatformError(f"{spec}: not valid TOML: {e}") from None
    allowed = {"name", "base", "description", "drives", "sensing"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise PlatformError(
            f"{spec}: unknown key {unknown[0]!r}; valid keys: {', '.join(sorted(allowed))}"
        )
    base_name = data.get("base", "ideal")
    if base_name not in PROFILES:
        raise PlatformError(
            f"{spec}: base must be one of {', '.join(PROFILES)}, got {base_name!r}"
        )
    base = PROFILES[base_name]
    for key in ("name", "description"):
        if key in data and not isinstance(data[key], str):
            raise PlatformError(f"{spec}: {key} must be a string, got {data[key]!r}")
    drives = _section(path, data.get("drives", {}), DriveModel, base.drives)
    sensing = _section(path, data.get("sensing", {}), SensingModel, base.sensing)
    try:
        return PlatformProfile(
            data.get("name", path.stem), drives, sensing,
            data.get("description", f"from {path.name} (base {base_name})"),
        )  # fmt: skip
    except PlatformError as e:
        raise PlatformError(f"{spec}: {e}") from None
