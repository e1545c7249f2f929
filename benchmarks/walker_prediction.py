"""How well can the walker's velocity be predicted over the MPC's horizon? (issue 8)

Usage (from the repository root)::

    python -m benchmarks.walker_prediction            # 7 scenarios x 2 seeds, about 10 s

The MPC predicts the walker's velocity ``W`` in virtual-world axes over its 1.5 s horizon from
the observer's velocity and acceleration (docs/mpc.md).  This measures, on the realistic
walks and with the *true* ``W(t)`` and ``A(t) = dW/dt`` at the moment of prediction (a perfect
observer, so only the predictor is judged), the mean squared error over the horizon,
``mean_tau |W_pred(t + tau) - W(t + tau)|^2`` [m^2/s^2] for ``tau`` = 0, 0.1, ... 1.5 s,
averaged over prediction times every 0.1 s, for:

- ``constant``: ``W(t)`` held;
- ``decay TA``: ``W + TA (1 - exp(-tau / TA)) A`` (the MPC's, ``accel_tau_s`` = 0.15);
- ``turn``: speed held, heading turning at ``(W x A) / |W|^2`` (fading over 1 s);
- ``low-pass FC``: a causal 2nd-order Butterworth low-pass of ``W`` at FC Hz, held
  (ignoring the gait's step-to-step oscillation).

What a causal controller can know about the next 1.5 s is bounded by this: the MPC's gap to
the offline optimum (which knows the whole walk) is the part of the walk no such predictor
sees coming.
"""

from __future__ import annotations

import argparse

import numpy as np

DT_S = 0.02
HORIZON_S = 1.5


def _predictors(w0: np.ndarray, a0: np.ndarray, wl: np.ndarray | None,
                taus: np.ndarray) -> dict[str, np.ndarray]:  # fmt: skip
    out = {"constant": np.repeat(w0[None], len(taus), 0)}
    for ta in (0.15, 0.3, 0.6):
        out[f"decay {ta:g}"] = w0 + (ta * -np.expm1(-taus / ta))[:, None] * a0
    speed = float(np.hypot(*w0))
    if speed < 0.2:
        out["turn"] = out["constant"]
    else:
        rate = float(np.clip((w0[0] * a0[1] - w0[1] * a0[0]) / speed**2, -1.5, 1.5))
        ang = np.arctan2(w0[1], w0[0]) + rate * taus * np.exp(-taus)
        out["turn"] = np.stack([speed * np.cos(ang), speed * np.sin(ang)], 1)
    if wl is not None:
        out["low-pass"] = np.repeat(wl[None], len(taus), 0)
    return out


def measure(seeds: int = 2) -> dict[str, dict[str, float]]:
    from scipy.signal import butter, lfilter

    from cybercarpet.optimal.model import walker_stage_velocities
    from cybercarpet.scenarios import REALISTIC_SCENARIOS, get_scenario

    taus = np.arange(0.0, HORIZON_S + 1e-9, 0.1)
    idx = np.round(taus / DT_S).astype(int)
    b, a = butter(2, 1.0, fs=1.0 / DT_S)
    res: dict[str, dict[str, float]] = {}
    for name in REALISTIC_SCENARIOS:
        for seed in range(seeds):
            walker = get_scenario(name, seed=seed)
            n = int(walker.duration_s / DT_S) - 2
            w = walker_stage_velocities(walker, DT_S, n, 0.0)[:, :, 0]
            acc = np.gradient(w, DT_S, axis=0)
            low = lfilter(b, a, w, axis=0)
            errs: dict[str, list[float]] = {}
            for k in range(100, n - idx[-1] - 1, 5):
                fut = w[k + idx]
                for pname, pred in _predictors(w[k], acc[k], low[k], taus).items():
                    errs.setdefault(pname, []).append(float(np.mean(np.sum((pred - fut) ** 2, 1))))
            res[f"{name}#{seed}"] = {p: float(np.mean(v)) for p, v in errs.items()}
    return res


def report(res: dict[str, dict[str, float]]) -> str:
    names = list(next(iter(res.values())))
    lines = ["mean squared velocity error over the 1.5 s horizon [m^2/s^2] (true W and dW/dt "
             "at the prediction time; low-pass at 1 Hz)",
             "walk".ljust(16) + "".join(n.rjust(12) for n in names)]  # fmt: skip
    for walk, v in res.items():
        lines.append(walk.ljust(16) + "".join(f"{v[n]:12.4f}" for n in names))
    mean = {n: float(np.mean([v[n] for v in res.values()])) for n in names}
    lines.append("mean".ljust(16) + "".join(f"{mean[n]:12.4f}" for n in names))
    lines.append("relative to constant".ljust(16)
                 + "".join(f"{mean[n] / mean['constant']:12.2f}" for n in names))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=2, help="walks per scenario (default 2)")
    args = ap.parse_args(argv)
    print(report(measure(args.seeds)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
