"""Foxglove's well-known channels of the live log: frame transforms and a 3D scene.

Besides its own JSON channels (:data:`cybercarpet.live.log.CHANNELS`) the live log carries two
channels of Foxglove's *well-known schemas*, so that a log opens in Foxglove's 3D panel:

``/tf`` (``foxglove.FrameTransforms``), the frames (z up, metres, radians)::

    world     the absolute frame (X0, Y0) of paper 1, Fig. 2: origin at the platform centre
    platform  the turntable frame (X_T, Y_T): world rotated by theta about the centre
    belt      the belt's surface: platform shifted along X_T by -(s mod pitch), where
              s = integral of v dt is the belt travel (the surface moves along -X_T at v,
              eq. (1): x' = -v cos(theta) + ...), so the stripes drawn in it move with the belt
    walker    the walker: world translated to (x, y), rotated by the heading theta_w

``/scene`` (``foxglove.SceneUpdate``), entities: ``platform`` (the disc and the belt axis X_T,
in ``platform``), ``belt`` (stripes across the belt, in ``belt``), ``safe_radius`` (the ring,
in ``world``), ``walker`` (a body and a heading arrow, in ``walker``) and ``trail`` (the
walker's path over the last :attr:`FoxgloveScene.trail_s` seconds, in ``world``).

Encoding: JSON, with the official JSON Schemas of those types (``cybercarpet/data/foxglove``,
copies of the foxglove-sdk repository's ``schemas/jsonschema``): Foxglove decodes
jsonschema-encoded well-known schemas like the protobuf ones, and the project's reader
(:func:`cybercarpet.live.log.read_log`) reads them like every other channel, with no
dependency on the Foxglove SDK.

Rates: transforms at ``tf_rate_hz`` (default 50 Hz) and the scene at ``scene_rate_hz``
(10 Hz), not every cycle: the log thread shares the interpreter with the control cycle, and
a 3D view needs no more (the scene's entities in moving frames are ``frame_locked``, so they
follow the 50 Hz transforms).  A cycle with a non-finite value (a faulted drive's theta, a
walker not yet seen) leaves the frames it would move out of that message.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from typing import Any

__all__ = ["FOXGLOVE_CHANNELS", "FoxgloveScene", "foxglove_schema"]

#: Topic -> Foxglove well-known schema name of the channel.
FOXGLOVE_CHANNELS: Mapping[str, str] = {"/tf": "foxglove.FrameTransforms",
                                        "/scene": "foxglove.SceneUpdate"}

_SCHEMA_FILES = {"foxglove.FrameTransforms": "FrameTransforms.json",
                 "foxglove.SceneUpdate": "SceneUpdate.json"}

#: stripe pitch of the belt drawing, m (the belt frame's offset is the travel modulo it)
BELT_PITCH_M = 0.25
_LINE_STRIP, _LINE_LOOP, _LINE_LIST = 0, 1, 2  # foxglove.LinePrimitive.type
_RING_POINTS = 96
_IDENTITY_Q = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_ZERO_DURATION = {"sec": 0, "nsec": 0}  # lifetime 0: until replaced


@cache
def foxglove_schema(name: str) -> bytes:
    """The official JSON Schema of well-known type ``name`` (e.g. ``foxglove.SceneUpdate``),
    as the bytes shipped with the package."""
    return (resources.files("cybercarpet") / "data" / "foxglove"
            / _SCHEMA_FILES[name]).read_bytes()


def _stamp(ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _yaw(angle_rad: float) -> dict[str, float]:
    """Quaternion of a rotation by ``angle_rad`` about z."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * angle_rad), "w": math.cos(0.5 * angle_rad)}


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0,
          yaw_rad: float = 0.0) -> dict[str, Any]:
    return {"position": {"x": x, "y": y, "z": z},
            "orientation": _yaw(yaw_rad) if yaw_rad else dict(_IDENTITY_Q)}


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


def _point(x: float, y: float, z: float = 0.0) -> dict[str, float]:
    """A drawn point, to 0.1 mm (shorter JSON: its encoding is most of the scene's cost)."""
    return {"x": round(x, 4), "y": round(y, 4), "z": z}


def _line(kind: int, points: list[dict[str, float]], color: dict[str, float],
          thickness_m: float, pose: dict[str, Any] | None = None) -> dict[str, Any]:
    return {"type": kind, "pose": pose or _pose(), "thickness": thickness_m,
            "scale_invariant": False, "points": points, "color": color, "colors": [],
            "indices": []}


def _arrow(length_m: float, color: dict[str, float], z: float = 0.0,
           yaw_rad: float = 0.0) -> dict[str, Any]:
    """An arrow along +x of its frame (rotated by ``yaw_rad``), ``length_m`` long."""
    head = min(0.25, 0.4 * length_m)
    return {"pose": _pose(z=z, yaw_rad=yaw_rad), "shaft_length": length_m - head,
            "shaft_diameter": 0.04, "head_length": head, "head_diameter": 0.12,
            "color": color}


def _entity(ns: int, frame_id: str, entity_id: str, *, frame_locked: bool,
            **primitives: list[dict[str, Any]]) -> dict[str, Any]:
    """A ``foxglove.SceneEntity`` (every field present, as its schema requires)."""
    out: dict[str, Any] = {"timestamp": _stamp(ns), "frame_id": frame_id, "id": entity_id,
                           "lifetime": dict(_ZERO_DURATION), "frame_locked": frame_locked,
                           "metadata": []}
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts",
                 "models"):
        out[kind] = primitives.get(kind, [])
    return out


def _transform(ns: int, parent: str, child: str, x: float, y: float,
               yaw_rad: float) -> dict[str, Any]:
    return {"timestamp": _stamp(ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": {"x": x, "y": y, "z": 0.0}, "rotation": _yaw(yaw_rad)}


@dataclass
class FoxgloveScene:
    """Turns the cycles of a run into ``/tf`` and ``/scene`` messages (module docstring).

    Args:
        platform_radius_m: radius of the walkable disc.
        safe_radius_m: the supervisor's safe radius (a walker beyond it stops the platform).
        tf_rate_hz: rate of ``/tf`` messages (at most one per cycle); 0: none.
        scene_rate_hz: rate of ``/scene`` messages; 0: none.
        trail_s: length of the walker's trail, s.
    """

    platform_radius_m: float
    safe_radius_m: float
    tf_rate_hz: float = 50.0
    scene_rate_hz: float = 10.0
    trail_s: float = 5.0
    belt_travel_m: float = field(default=0.0, init=False)
    _trail: deque[tuple[float, float, float]] = field(default_factory=deque, init=False)
    _next_tf_s: float = field(default=-math.inf, init=False)
    _next_scene_s: float = field(default=-math.inf, init=False)
    _last_s: float = field(default=math.nan, init=False)
    _static: dict[str, Any] | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        for name in ("platform_radius_m", "safe_radius_m", "trail_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"FoxgloveScene.{name} must be a finite number > 0, "
                                 f"got {value!r}")
        for name in ("tf_rate_hz", "scene_rate_hz"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"FoxgloveScene.{name} must be a finite number >= 0 (0: "
                                 f"none), got {value!r}")

    @property
    def topics(self) -> tuple[str, ...]:
        """The channels this scene writes (those whose rate is not 0)."""
        return tuple(t for t, rate in (("/tf", self.tf_rate_hz), ("/scene", self.scene_rate_hz))
                     if rate > 0)

    def cycle(self, t_s: float, ns: int, theta_rad: float, v_m_s: float, x_m: float,
              y_m: float, theta_w_rad: float) -> list[tuple[str, dict[str, Any]]]:
        """The messages of one cycle at loop time ``t_s`` (log time ``ns``): the turntable
        angle and belt velocity of the drives, the walker's pose.  Usually none: messages
        come at their rates."""
        platform_ok = math.isfinite(theta_rad) and math.isfinite(v_m_s)
        walker_ok = math.isfinite(x_m) and math.isfinite(y_m) and math.isfinite(theta_w_rad)
        if platform_ok and self._last_s == self._last_s:
            self.belt_travel_m += v_m_s * (t_s - self._last_s)  # s = integral of v dt
        self._last_s = t_s
        out: list[tuple[str, dict[str, Any]]] = []
        if self.tf_rate_hz > 0 and t_s >= self._next_tf_s:
            self._next_tf_s = max(self._next_tf_s + 1.0 / self.tf_rate_hz, t_s)
            tfs = []
            if platform_ok:
                offset = -math.fmod(self.belt_travel_m, BELT_PITCH_M)
                tfs.append(_transform(ns, "world", "platform", 0.0, 0.0, theta_rad))
                tfs.append(_transform(ns, "platform", "belt", offset, 0.0, 0.0))
            if walker_ok:
                tfs.append(_transform(ns, "world", "walker", x_m, y_m, theta_w_rad))
            if tfs:
                out.append(("/tf", {"transforms": tfs}))
        if walker_ok and (not self._trail or t_s - self._trail[-1][0] >= 0.05):
            self._trail.append((t_s, x_m, y_m))
        while self._trail and t_s - self._trail[0][0] > self.trail_s:
            self._trail.popleft()
        if self.scene_rate_hz > 0 and t_s >= self._next_scene_s:
            self._next_scene_s = max(self._next_scene_s + 1.0 / self.scene_rate_hz, t_s)
            out.append(("/scene", self._scene(ns, v_m_s if platform_ok else 0.0)))
        return out

    def _scene(self, ns: int, v_m_s: float) -> dict[str, Any]:
        r = float(self.platform_radius_m)
        grey, red = _color(0.55, 0.57, 0.6, 0.6), _color(0.9, 0.2, 0.15, 0.9)
        ring = [_point(self.safe_radius_m * math.cos(2 * math.pi * k / _RING_POINTS),
                       self.safe_radius_m * math.sin(2 * math.pi * k / _RING_POINTS), 0.005)
                for k in range(_RING_POINTS)]
        n = int(r // BELT_PITCH_M)
        stripes = []
        for k in range(-n, n + 1):
            stripes += [_point(k * BELT_PITCH_M, -r, 0.002), _point(k * BELT_PITCH_M, r, 0.002)]
        belt_axis = [_arrow(r, _color(0.2, 0.4, 0.9), z=0.01)]
        if abs(v_m_s) > 1e-3:  # the belt surface's velocity: -v along X_T, 1 m per m/s
            length = min(abs(v_m_s), r)
            belt_axis.append(_arrow(length, _color(0.95, 0.65, 0.1), z=0.03,
                                    yaw_rad=math.pi if v_m_s > 0 else 0.0))
        trail = [_point(x, y, 0.01) for _, x, y in self._trail]
        entities = [
            _entity(ns, "platform", "platform", frame_locked=True, cylinders=[{
                "pose": _pose(z=-0.01), "size": {"x": 2 * r, "y": 2 * r, "z": 0.02},
                "bottom_scale": 1.0, "top_scale": 1.0, "color": grey}], arrows=belt_axis),
            _entity(ns, "belt", "belt", frame_locked=True,
                    lines=[_line(_LINE_LIST, stripes, _color(0.3, 0.3, 0.35, 0.8), 0.01)]),
            _entity(ns, "world", "safe_radius", frame_locked=False,
                    lines=[_line(_LINE_LOOP, ring, red, 0.03)]),
            _entity(ns, "walker", "walker", frame_locked=True,
                    cylinders=[{"pose": _pose(z=0.85), "size": {"x": 0.4, "y": 0.3, "z": 1.7},
                                "bottom_scale": 1.0, "top_scale": 1.0,
                                "color": _color(0.1, 0.7, 0.3, 0.9)}],
                    arrows=[_arrow(0.6, _color(0.1, 0.5, 0.2), z=1.0)]),
            _entity(ns, "world", "trail", frame_locked=False,
                    lines=[_line(_LINE_STRIP, trail, _color(0.1, 0.7, 0.3, 0.8), 0.02)]
                    if len(trail) >= 2 else []),
        ]
        return {"deletions": [], "entities": entities}

