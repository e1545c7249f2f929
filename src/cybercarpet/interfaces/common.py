"""What every ``cybercarpet`` subcommand shares: errors and exit codes, the parser and help
formatter, the :class:`UI` a handler writes to, and the summary of a run (``simulate``,
``replay`` and ``run`` print the same keys, :data:`JSON_KEYS`).

:mod:`.cli` (``simulate``, ``reproduce``, ``list``, ``main``) and :mod:`.live_cli` (``run``,
``replay``, ``config``) both import this module and nothing of each other's but the
registration functions: ``cli.py`` registers ``live_cli``'s ``add_*`` functions; ``live_cli``
does not import ``cli``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, NoReturn

from cybercarpet import limits as _limits  # numba-free: the bounds of a run
from cybercarpet.analysis.metrics import FELT_METRICS
from cybercarpet.interfaces.progress import Status, StepProgress

if TYPE_CHECKING:
    from cybercarpet.simulation import SimulationResult
    from cybercarpet.walker import Walker

PROG = "cybercarpet"

#: The keys of ``simulate --json`` (and of ``metrics.json``), with their meaning; the felt-motion
#: figures and the cost are those of :data:`cybercarpet.analysis.metrics.FELT_METRICS`.
JSON_KEYS: tuple[tuple[str, str], ...] = (
    ("scenario", "scenario name, or path:FILE for a path file"),
    ("law", "the --law used"),
    ("controller", "description of the controller that ran"),
    ("level", "velocity | acceleration"),
    ("rate_hz", "control rate [Hz]"),
    ("duration_s", "simulated time [s]"),
    ("max_radius", "largest walker distance from the platform centre [m]"),
    ("final_radius", "distance from the centre at the end [m]"),
    ("final_theta", "final turntable angle theta [rad, unwrapped]"),
    ("final_theta_w", "final absolute walker heading theta_w [rad, unwrapped]"),
    ("final_v_ff", "final feedforward v_f [m/s]"),
    ("final_omega_ff", "final feedforward omega_f [rad/s]"),
    ("peak_v", "max |v| [m/s]"),
    ("peak_omega", "max |omega| [rad/s]"),
    ("peak_a", "max |a| [m/s^2]; null at velocity level"),
    ("peak_eta", "max |eta| [rad/s^2]; null at velocity level"),
    ("peak_apparent_accel", "max apparent acceleration felt by the walker [m/s^2] "
                            "(paper 2, Sect. V; at velocity level its inertial part uses "
                            "the command steps divided by the sample period)"),
    ("left_platform", "true if max_radius > --boundary"),
    *FELT_METRICS,
    ("status", "how the run ended: ok | left_platform (max_radius > --boundary) | diverged "
               "(the state or the command stopped being finite: exit 1) | singular (the "
               "decoupling law's singularity: exit 1)"),
    ("warnings", "list of lines, one for each peak beyond physical sense (see below); "
                 "empty for a plausible run"),
)  # fmt: skip
#: Extra key of ``simulate --json`` for a law that solves an optimisation problem online
#: (``mpc``): what its solver did.
JSON_SOLVER_KEYS: tuple[tuple[str, str], ...] = (
    ("solver", "--law mpc only: solves, solve_ms_median, solve_ms_p99, solve_ms_max (wall "
               "time of each solve [ms]), deadline_misses (solves longer than one update "
               "period), failures (solves whose plan was refused: the previous plan stayed in "
               "force), fallback_cycles (cycles commanded by the bounded fallback law)"),
)
#: Extra keys of ``simulate --json`` when the run failed (status diverged or singular; the
#: metrics keys are then absent).
JSON_ERROR_KEYS: tuple[tuple[str, str], ...] = (
    ("error", "the one-line reason, as on stderr"),
    ("failed_at_s", "time of the sample at which the run stopped [s]"),
)

#: Exit codes.
EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


# --- errors --------------------------------------------------------------------------------


class CLIError(Exception):
    """An error to report as one line on stderr, with exit status ``code``."""

    code = EXIT_FAILURE


class UsageError(CLIError):
    """Bad input: exit status 2."""

    code = EXIT_USAGE


class RunError(CLIError):
    """The run failed in a documented way (not a bad input): exit status 1."""

    code = EXIT_FAILURE


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line on stderr (no usage dump), raised as
    :class:`UsageError` so that :func:`main` returns 2 instead of exiting."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(_one_line(message), self.prog)


class _Formatter(argparse.RawDescriptionHelpFormatter):
    def __init__(self, prog: str) -> None:
        super().__init__(prog, max_help_position=30, width=100)

    def add_argument(self, action: argparse.Action) -> None:
        super().add_argument(action)
        # argparse measures the command names without their extra indent, so the longest
        # one ('reproduce') would wrap onto a line of its own in the list of commands
        for sub in getattr(action, "_choices_actions", ()):
            width = len(sub.metavar or sub.dest) + self._current_indent + self._indent_increment
            self._action_max_length = max(self._action_max_length, width)


# --- output directories -----------------------------------------------------------------------


def _directory(text: str) -> Path:
    """The type of a ``--out DIR`` option: a non-empty path (``Path("")`` would silently be
    the current folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("empty directory name (write '.' for the current one)")
    return Path(text)


def _not_a_directory(path: Path) -> str | None:
    """Why ``path`` cannot be (or become) a directory, naming the component in the way: a
    file, or a symbolic link to nothing; None if nothing is in the way."""
    for p in (path, *path.parents):
        if p.is_symlink() and not p.exists():
            return f"'{p}' is a symbolic link to a missing target"
        if p.exists():
            return None if p.is_dir() else f"'{p}' is a file, not a directory"
    return None


def _check_writable_dir(option: str, path: Path) -> Path:
    """Create ``path`` if needed and check that a file can be written in it."""
    in_the_way = _not_a_directory(path)
    if in_the_way:
        raise UsageError(f"{option}: cannot write to directory '{path}': {in_the_way}")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as e:
        reason = e.strerror or type(e).__name__
        raise UsageError(f"{option}: cannot write to directory '{path}': {reason}") from None
    return path


class UI:
    """Where a handler writes: results on ``out`` (stdout), progress on ``err`` (stderr)
    unless ``quiet``."""

    def __init__(self, quiet: bool, out: IO[str] | None = None, err: IO[str] | None = None):
        self.quiet = quiet
        self.out: IO[str] = out if out is not None else sys.stdout
        self.err: IO[str] = err if err is not None else sys.stderr

    def status(self, message: str) -> Status:
        """An elapsed-time status line for a call that may take more than a second."""
        return Status(message, stream=self.err, enabled=not self.quiet)

    def steps(self, desc: str, total: int | None = None) -> StepProgress:
        """Counted progress for named steps."""
        return StepProgress(desc, total=total, stream=self.err, enabled=not self.quiet)

    def print(self, text: str = "") -> None:
        print(text, file=self.out)

    def warn(self, text: str) -> None:
        print(text, file=self.err)


Handler = Callable[[argparse.Namespace, UI], int]


# --- summaries of a run (simulate, replay, run) ----------------------------------------------


def _kernel_message() -> str:
    """What the first simulation of a process does before it runs: load the numba kernels
    from their on-disk cache, or compile them when there is none yet."""
    from cybercarpet._jit import is_cached
    from cybercarpet.simulation import _closed_loop

    if is_cached(_closed_loop):
        return "loading the compiled numerical kernels"
    return "compiling numerical kernels (first run only)"


def _json_safe(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def simulation_summary(result: SimulationResult, scenario: str, law: str) -> dict[str, object]:
    """The object printed by ``simulate --json`` (keys in :data:`JSON_KEYS`)."""
    info: dict[str, object] = {
        "scenario": scenario,
        "law": law,
        "controller": result.controller,
        "level": result.level,
        "rate_hz": float(result.rate_hz),
        "duration_s": float(result["t"][-1]),
    }
    info.update(result.metrics())
    info["status"] = result.status
    info["warnings"] = result.warnings()
    return {k: _json_safe(v) for k, v in info.items()}


def _write_outputs(
    result: SimulationResult, summary: dict[str, object], out_dir: Path, ui: UI, fmt: str = "png"
) -> list[Path]:
    """Write the CSV, the metrics JSON and the plots into ``out_dir``; returns the paths."""
    written: list[Path] = []
    try:
        with ui.status(f"writing {out_dir / 'timeseries.csv'}"):
            written.append(result.to_csv(out_dir / "timeseries.csv"))
        metrics_path = out_dir / "metrics.json"
        from cybercarpet._files import atomic_open

        with atomic_open(metrics_path) as fh:
            fh.write(json.dumps(summary, indent=2) + "\n")
        written.append(metrics_path)
    except OSError as e:
        raise RunError(f"--out: cannot write to '{out_dir}': {e.strerror or e}") from None
    try:
        from cybercarpet.plotting import plot_run
    except ImportError as e:
        raise RunError(
            f"cannot write the plots (wrote {', '.join(str(p) for p in written)}): {e}"
        ) from None
    try:
        with ui.status("writing plots"):
            written.extend(Path(p) for p in plot_run(result, out_dir, fmt))
    except OSError as e:
        raise RunError(f"--out: cannot write the plots to '{out_dir}': {e.strerror or e}") from None
    return written


def _print_summary(ui: UI, s: dict[str, Any], description: str, boundary_m: float) -> None:
    stayed = "LEFT the platform" if s["left_platform"] else "stayed on the platform"
    ui.print(f"scenario   {s['scenario']}: {description}")
    ui.print(f"controller {s['controller']} ({s['level']} level)")
    ui.print(f"simulated  {s['duration_s']:g} s at {s['rate_hz']:g} Hz")
    ui.print(
        f"radius     max {s['max_radius']:.3f} m, final {s['final_radius']:.3f} m: "
        f"{stayed} (radius {boundary_m:g} m)"
    )
    ui.print(
        f"final      theta {s['final_theta']:.4f} rad, theta_w {s['final_theta_w']:.4f} "
        f"rad, v_ff {s['final_v_ff']:.4f} m/s, omega_ff {s['final_omega_ff']:.4f} rad/s"
    )
    peaks = f"v {s['peak_v']:.3f} m/s, omega {s['peak_omega']:.3f} rad/s"
    if s["peak_a"] is not None:
        peaks += f", a {s['peak_a']:.3f} m/s^2, eta {s['peak_eta']:.3f} rad/s^2"
    ui.print(f"peaks      {peaks}, apparent acceleration {s['peak_apparent_accel']:.3f} m/s^2")
    for line in s.get("warnings", []):
        ui.print(f"warning    {line}")


#: The ``--format`` choices of ``simulate`` and ``reproduce``: :data:`cybercarpet.plotting.FORMATS`
#: (written out here so that ``--help`` need not import matplotlib; a test holds them equal).
FIGURE_FORMATS = ("png", "pdf", "svg")
#: The ``--path-interp`` choices: :data:`cybercarpet.scenarios.PATH_INTERPOLATIONS` (written
#: out here so that ``--help`` need not import numba; a test holds them equal).
PATH_INTERPOLATIONS = ("spline", "linear")


def _check_size(what: str, duration_s: float, rate_hz: float, substeps: int) -> None:
    """Refuse a run larger than the limits of :mod:`cybercarpet.limits` (UsageError)."""
    samples = duration_s * rate_hz
    if not samples <= _limits.MAX_SAMPLES:
        raise UsageError(
            f"{what} {duration_s:g} s: at --rate {rate_hz:g} Hz that is {samples:.3g} samples; "
            f"a run has at most {_limits.MAX_SAMPLES:,}: shorten the run or lower --rate"
        )
    if samples * substeps > _limits.MAX_STEPS:
        raise UsageError(
            f"--substeps {substeps} x {samples:.3g} samples is more than "
            f"{_limits.MAX_STEPS:,} integration steps: use fewer substeps"
        )


def load_scenario(
    spec: str, start_heading_rad: float, seed: int = 0, path_interp: str = "spline"
) -> Walker:
    """The walker of ``SCENARIO`` (:func:`cybercarpet.scenarios.resolve_scenario`: a scenario
    name or a path file, an ambiguous name an error).  Raises :class:`UsageError`."""
    from cybercarpet.scenarios import ScenarioError, resolve_scenario

    try:
        return resolve_scenario(
            spec, start_heading_rad=start_heading_rad, seed=seed, path_interp=path_interp
        )
    except ScenarioError as e:
        raise UsageError(f"SCENARIO: {_one_line(e)}") from None


def _with_platform(summary: dict[str, object], platform: str) -> dict[str, object]:
    """``summary`` with the platform profile's name after ``rate_hz``."""
    out: dict[str, object] = {}
    for key, value in summary.items():
        out[key] = value
        if key == "rate_hz":
            out["platform"] = platform
    out.setdefault("platform", platform)
    return out
