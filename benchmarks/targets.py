"""Issue 8's targets, read off a benchmark's per-run table (not a test).

Usage (from the repository root), after a benchmark with the optimum::

    cybercarpet bench --suite realistic --platform prototype --optimum --out bench
    python -m benchmarks.targets bench/runs.csv
    python -m benchmarks.targets bench/runs.csv --json targets.json

What it prints, one line per target, with the figures behind the verdict:

1. no delivered velocity or acceleration beyond its bound, in any run (the peaks of every
   run against the platform's bounds, named by ``--platform``, default ``prototype``);
2. ``mpc`` never beyond the safe radius (2.2 m) on walks whose intended speed stays within
   1.6 m/s (the walker's peak speed from the scenario, the same seed);
3. ``mpc``'s cost at most 1.25 times the optimum's on every walk, median at most 1.15;
4. ``mpc`` and ``perceptual`` each with a lower cost than every paper law (defaults or
   tuned) on every walk, and a p95 apparent acceleration at most half the best paper law's
   (the paper law of least cost on that walk), within the safe radius.

The verdict of each is PASS or MISS, with by how much.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

SAFE_RADIUS_M = 2.2
SLOW_WALK_M_S = 1.6
NEW_LAWS = ("mpc", "perceptual")


def _rows(path: Path) -> list[dict[str, Any]]:
    with path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        for k, v in list(r.items()):
            if k in ("entry", "level", "gains", "walk", "status"):
                continue
            try:
                r[k] = float(v) if v != "" else math.nan
            except ValueError:
                pass
    return rows


def _law(entry: str) -> str:
    return entry.split(" ")[0]


def walker_peak_speed(walk: str) -> float:
    """The walker's largest intended speed on ``walk`` (``name#seed``) [m/s]."""
    from cybercarpet.scenarios import get_scenario

    name, _, seed = walk.partition("#")
    w = get_scenario(name, seed=int(seed)) if seed else get_scenario(name)
    ts = np.arange(0.0, w.duration_s, 0.02)
    return float(max(math.hypot(i["u_fwd"], i["u_lat"]) + math.hypot(i["vx"], i["vy"])
                     for i in (w.at(t) for t in ts)))  # fmt: skip


def evaluate(rows: list[dict[str, Any]], platform: str = "prototype") -> dict[str, Any]:
    from cybercarpet.plant.profiles import load_platform

    d = load_platform(platform).drives
    bounds = {"peak_v": d.v_max_m_s, "peak_omega": d.omega_max_rad_s, "peak_a": d.a_max_m_s2,
              "peak_eta": d.eta_max_rad_s2}  # fmt: skip
    by_walk: dict[str, dict[str, dict[str, Any]]] = defaultdict(dict)
    for r in rows:
        by_walk[r["walk"]][r["entry"]] = r
    out: dict[str, Any] = {}
    # 1. bounds
    worst = {k: max(float(r[k]) for r in rows if r["entry"] != "optimum") for k in bounds}
    over = {k: worst[k] / b for k, b in bounds.items() if worst[k] > b * (1 + 1e-9)}
    out["bounds"] = {"pass": not over, "worst": worst, "bounds": bounds, "over": over}
    # 2. mpc within the safe radius on walks up to 1.6 m/s
    speeds = {w: walker_peak_speed(w) for w in by_walk}
    slow = [w for w in by_walk if speeds[w] <= SLOW_WALK_M_S]
    mpc_r = {w: float(by_walk[w]["mpc"]["max_radius"]) for w in slow if "mpc" in by_walk[w]}
    beyond = {w: r for w, r in mpc_r.items() if r > SAFE_RADIUS_M}
    out["safe_radius"] = {"pass": bool(mpc_r) and not beyond, "walks": len(mpc_r),
                          "worst_m": max(mpc_r.values(), default=math.nan), "beyond": beyond,
                          "fast_walks": sorted(set(by_walk) - set(slow))}  # fmt: skip
    # 3. mpc against the optimum
    ratios = {w: float(e["mpc"]["cost"]) / float(e["optimum"]["cost"]) for w, e in
              by_walk.items() if "mpc" in e and "optimum" in e}  # fmt: skip
    vals = np.array(list(ratios.values()))
    out["optimum_ratio"] = {
        "pass": bool(vals.size) and vals.max() <= 1.25 and float(np.median(vals)) <= 1.15,
        "median": float(np.median(vals)) if vals.size else math.nan,
        "worst": float(vals.max()) if vals.size else math.nan,
        "best": float(vals.min()) if vals.size else math.nan,
        "walks_within_1_25": int((vals <= 1.25).sum()), "walks": int(vals.size)}
    # 4. the new laws against every paper law, walk by walk
    for law in NEW_LAWS:
        entries = {e for e in rows_entries(rows) if _law(e) == law}
        if not entries:
            continue
        res: dict[str, Any] = {"entries": sorted(entries)}
        for entry in sorted(entries):
            lose, p95_ratio, outside = [], [], []
            for w, e in by_walk.items():
                papers = {k: v for k, v in e.items() if _law(k) not in (*NEW_LAWS, "optimum")
                          and v["status"] == "ok"}  # fmt: skip
                if entry not in e or not papers:
                    continue
                mine = e[entry]
                best = min(papers.values(), key=lambda v: float(v["cost"]))
                if float(mine["cost"]) >= float(best["cost"]):
                    lose.append((w, float(mine["cost"]), best["entry"], float(best["cost"])))
                p95_ratio.append(float(mine["p95_apparent_accel"])
                                 / float(best["p95_apparent_accel"]))
                if float(mine["max_radius"]) > SAFE_RADIUS_M:
                    outside.append((w, float(mine["max_radius"])))
            p = np.array(p95_ratio)
            res[entry] = {"walks_worse_than_a_paper_law": lose,
                          "p95_over_best_paper_law": {"median": float(np.median(p)),
                                                      "worst": float(p.max()),
                                                      "best": float(p.min()),
                                                      "walks_at_most_half": int((p <= 0.5).sum()),
                                                      "walks": int(p.size)},
                          "beyond_safe_radius": outside,
                          "pass": not lose and p.size > 0 and p.max() <= 0.5 and not outside}
        out[law] = res
    return out


def rows_entries(rows: list[dict[str, Any]]) -> list[str]:
    return list(dict.fromkeys(r["entry"] for r in rows))


def report(t: dict[str, Any]) -> str:
    def verdict(ok: bool) -> str:
        return "PASS" if ok else "MISS"

    b = t["bounds"]
    lines = [f"1. bounds: {verdict(b['pass'])}: worst peaks "
             + ", ".join(f"{k} {v:.4g} (bound {b['bounds'][k]:g})" for k, v in b["worst"].items())]
    s = t["safe_radius"]
    lines.append(f"2. mpc within {SAFE_RADIUS_M:g} m on the {s['walks']} walks up to "
                 f"{SLOW_WALK_M_S:g} m/s: {verdict(s['pass'])}: worst max R {s['worst_m']:.3g} "
                 f"m; beyond: {s['beyond'] or 'none'}; faster walks left out: "
                 f"{', '.join(s['fast_walks']) or 'none'}")
    o = t["optimum_ratio"]
    lines.append(f"3. mpc cost / optimum: {verdict(o['pass'])}: median {o['median']:.3g} "
                 f"(target <= 1.15), worst {o['worst']:.3g} (target <= 1.25), best "
                 f"{o['best']:.3g}; {o['walks_within_1_25']} of {o['walks']} walks within 1.25")
    for law in NEW_LAWS:
        if law not in t:
            continue
        for entry in t[law]["entries"]:
            r = t[law][entry]
            p = r["p95_over_best_paper_law"]
            lose = r["walks_worse_than_a_paper_law"]
            lines.append(
                f"4. {entry}: {verdict(r['pass'])}: cost above the best paper law on "
                f"{len(lose)} of {p['walks']} walks"
                + (f" (e.g. {lose[0][0]}: {lose[0][1]:.3g} against {lose[0][2]} "
                   f"{lose[0][3]:.3g})" if lose else "")
                + f"; p95 a_app / best paper law's: median {p['median']:.2f}, worst "
                f"{p['worst']:.2f}, best {p['best']:.2f} (target <= 0.5; "
                f"{p['walks_at_most_half']} walks within); beyond the safe radius: "
                f"{r['beyond_safe_radius'] or 'none'}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.targets",
                                 description=__doc__.split("\n")[0])  # fmt: skip
    ap.add_argument("runs", type=Path, help="runs.csv of `cybercarpet bench ... --optimum --out`")
    ap.add_argument("--platform", default="prototype")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    try:
        rows = _rows(args.runs)
    except OSError as e:
        print(f"{ap.prog}: error: {args.runs}: {e.strerror or e}", file=sys.stderr)
        return 2
    t = evaluate(rows, args.platform)
    print(report(t))
    if args.json is not None:
        args.json.write_text(json.dumps(t, indent=2, default=str) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
