"""Regenerate every figure of both papers and a report of every claim they make about
their simulations (``cybercarpet reproduce --out DIR``).

Paper 1 (feedback/feedforward velocity control): Figs. 3-9.  Paper 2 (acceleration-level
control): Figs. 4-8.  The report (``report.md``) lists each claim, the criterion we apply,
the value this implementation measures and whether the claim holds, then shows the figures.
"""

from __future__ import annotations

import datetime as _dt
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from matplotlib.figure import Figure

from cybercarpet import plotting as P
from cybercarpet.analysis.claims import ClaimResult, Runs, evaluate

#: (file name, caption, maker) for every figure of both papers.
FIGURES: list[tuple[str, str, Callable[[Runs], Figure]]] = [
    ("paper1-fig3.png", "Paper 1, Fig. 3. Virtual straight line: walker absolute locomotion "
     "under controller (13) with the sgn law (6)-(7) and a dead zone with hysteresis.",
     lambda r: P.absolute_path_figure(r.get("fig3"), "Paper 1, Fig. 3: straight line, "
                                      "sgn law (6)-(7) + dead zone + feedforward (13)")),
    ("paper1-fig4.png", "Paper 1, Fig. 4. Linear and angular velocities for Fig. 3.",
     lambda r: P.velocity_figure(r.get("fig3"), "Paper 1, Fig. 4: velocities for Fig. 3")),
    ("paper1-fig5.png", "Paper 1, Fig. 5. Virtual straight line under controller (13) with "
     "the smooth law (10)-(11).",
     lambda r: P.absolute_path_figure(r.get("fig5"), "Paper 1, Fig. 5: straight line, "
                                      "smooth law (10)-(11) + feedforward (13)")),
    ("paper1-fig6.png", "Paper 1, Fig. 6. Linear and angular velocities for Fig. 5.",
     lambda r: P.velocity_figure(r.get("fig5"), "Paper 1, Fig. 6: velocities for Fig. 5")),
    ("paper1-fig7.png", "Paper 1, Fig. 7. Virtual square path, counter-clockwise from Init "
     "(the walker's pose in the virtual world under control; dotted: platform boundary).",
     lambda r: P.virtual_path_figure(r.get("square_vel"), "Paper 1, Fig. 7: virtual square "
                                     "path")),
    ("paper1-fig8.png", "Paper 1, Fig. 8. Virtual square path: walker absolute locomotion "
     "under controller (13) with the smooth law (10)-(11).",
     lambda r: P.absolute_path_figure(r.get("square_vel"), "Paper 1, Fig. 8: square, smooth "
                                      "law (10)-(11) + feedforward (13)")),
    ("paper1-fig9.png", "Paper 1, Fig. 9. Linear and angular velocities for Fig. 8.",
     lambda r: P.velocity_figure(r.get("square_vel"), "Paper 1, Fig. 9: velocities for "
                                 "Fig. 8")),
    ("paper1-no-control.png", "Paper 1, Sect. 4 (not a figure of the paper): the square with "
     "the platform still; the walker leaves the 2.5 m boundary.",
     lambda r: P.absolute_path_figure(r.get("square_none"), "Square without platform control")),
    ("paper2-fig4.png", "Paper 2, Fig. 4. Virtual square path.",
     lambda r: P.virtual_path_figure(r.get("square_acc"), "Paper 2, Fig. 4: virtual square "
                                     "path")),
    ("paper2-fig5.png", "Paper 2, Fig. 5. Walker absolute locomotion under the second-order "
     "controller (20).",
     lambda r: P.absolute_path_figure(r.get("square_acc"), "Paper 2, Fig. 5: square, "
                                      "cascaded acceleration law (20)")),
    ("paper2-fig6.png", "Paper 2, Fig. 6. Linear (top) and angular (bottom) acceleration "
     "commands.",
     lambda r: P.acceleration_figure(r.get("square_acc"), "Paper 2, Fig. 6: acceleration "
                                     "commands of law (20)")),
    ("paper2-fig7.png", "Paper 2, Fig. 7. Carpet velocities under (20) (solid) against the "
     "velocity commands of the first-order controller (7)-(8), (11) on the same walk (dashed).",
     lambda r: P.velocity_comparison_figure(r.get("square_acc"), r.get("square_vel"),
                                            "Paper 2, Fig. 7: carpet velocities vs "
                                            "first-order velocity commands")),
    ("paper2-fig8.png", "Paper 2, Fig. 8. Inertial, centrifugal and Coriolis components of "
     "the apparent acceleration felt by the walker in X_w (top) and Y_w (bottom).",
     lambda r: P.apparent_figure(r.get("square_acc"), "Paper 2, Fig. 8: apparent "
                                 "acceleration components")),
]  # fmt: skip


def _atomic_write(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def report_markdown(
    claims: list[ClaimResult], figures: list[tuple[str, str]], rate_hz: float
) -> str:
    held = sum(c.holds for c in claims)
    lines = [
        "# CyberCarpet: reproduction of both papers",
        "",
        f"Generated by `cybercarpet reproduce` on {_dt.date.today().isoformat()}; "
        f"controllers sampled at {rate_hz:g} Hz with zero-order hold, plant integrated with "
        "RK4 between samples. Paper 1: *Feedback/feedforward schemes for motion control of the "
        "CyberCarpet*; paper 2: *Acceleration-level control of the CyberCarpet*. Default "
        "parameters as in the papers: k = 1, k_w = 10, |omega_f| <= 2 rad/s, K = diag(20, 20), "
        "R_off = 0.05 m, R_on = 0.1 m; walker starting at rest at (0, 1) m, theta = 0, "
        "theta_w = pi/2.",
        "",
        f"**{held} of {len(claims)} claims hold** under the criteria stated.",
        "",
        "| # | paper | where | claim | criterion | measured | holds |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, c in enumerate(claims, 1):
        cells = [str(i), c.paper, c.where, c.claim, c.criterion, c.measured,
                 "yes" if c.holds else "**no**"]  # fmt: skip
        lines.append("| " + " | ".join(x.replace("|", "\\|") for x in cells) + " |")
    lines += ["", "## Figures", ""]
    for name, caption in figures:
        lines += [f"### {name}", "", caption, "", f"![{name}]({name})", ""]
    return "\n".join(lines)


def reproduce(
    out_dir: Path | str, progress: Callable[[str], None] | None = None, rate_hz: float = 1000.0
) -> Path:
    """Write every figure of both papers and ``report.md`` into ``out_dir``; returns the
    report's path.  ``progress`` is called with a short message before each step."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    say = progress or (lambda _msg: None)
    runs = Runs(rate_hz=rate_hz)
    written = []
    for name, caption, make in FIGURES:
        say(f"figure {name}")
        P.save(make(runs), out / name)
        written.append((name, caption))
    say("claims")
    claims = evaluate(runs)
    report = out / "report.md"
    _atomic_write(report, report_markdown(claims, written, rate_hz))
    return report
