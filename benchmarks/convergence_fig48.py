"""Figure 4-8 (thesis 4.4): predicted parameter convergence against the learner on the plant.

The plan ebbbawaw around one obstacle (scenarios/fig48_ebbbawaw.toml) learns a11, a33, b3 with
a priori variances 0.01, 1, 0.0016 about the truth, W_nu = diag(2e-5, 2e-5, 3e-3) (read at
8 Hz, as the vessel files read (A.3)), W_s = diag(0.001, 0.001, 0.1), data at 1 Hz. Every
Monte Carlo run flies the plan on the nonlinear plant and the learner's batch update takes
its samples one by one from an a priori estimate drawn from N(truth, P0). Printed at every
maneuver end and every 5 s: each parameter's predicted sd (correlated, inverse-Wishart) and
the measured sd with its 95% interval; then the checks of issue 14 at those points: the
correlated prediction within 15% of the measured sd after the first 5 samples, and closer
than inverse-Wishart wherever N <= 20. The same with the prior variances x100, and a plan
with the wind parameters free (scenarios/wind_circle.toml).

``--drag S`` scales the plant's quadratic drag (default 1, the plant as built): it is model
error the learner's linear model cannot represent, which spreads the estimated a11 with each
run's speed; at 0 the learner's model class contains the plant.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/convergence_fig48.py [--runs 10000] \\
        [--drag 1] [--png-dir DIR]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from algorithms.error_stats import plan_controllers
from algorithms.plan_io import format_plan, read_plan_argument
from algorithms.scenario import load_scenario
from sim.convergence_runs import MeasuredConvergence, measure_convergence, sample_points
from sim.plant import with_drag
from tools.commands._shared import parse_learn, prior_of
from tools.commands.predict import plan_convergence
from tools.learning_runs import sitl_learning_runs

ROOT = Path(__file__).resolve().parents[1]
CASES = (
    ("Figure 4-8", "fig48_ebbbawaw", "ebbbaw(4.2,1.0)aw", {"a11": 0.01, "a33": 1.0, "b3": 0.0016}),
    ("Figure 4-8, priors x100", "fig48_ebbbawaw", "ebbbaw(4.2,1.0)aw",
     {"a11": 1.0, "a33": 100.0, "b3": 0.16}),
    ("wind free", "wind_circle", "ebaaaaaaaab", {"a11": 0.01, "fU": 2.5e-5, "fV": 2.5e-5}),
)


def printed_rows(t: np.ndarray, end: np.ndarray) -> list[int]:
    """Every maneuver end, the sample before it (where most runs have ended the maneuver
    before its last nominal sample) and the first sample at or after each multiple of 5 s."""
    rows, next_t = set(), 5.0
    for i in range(len(t)):
        if t[i] >= next_t - 1e-9:
            rows.add(i)
        if end[i]:
            rows.update((i, i - 1))
        while t[i] >= next_t - 1e-9:
            next_t += 5.0
    return sorted(r for r in rows if r >= 0)


def run_case(title: str, scenario_name: str, plan_text: str, variances: dict[str, float],
             runs: int, seed: int, data_cache: dict, png_dir: Path | None,
             drag: float = 1.0) -> bool:
    """Print one table and its checks; True when both checks hold."""
    sc = load_scenario(ROOT / "scenarios" / f"{scenario_name}.toml")
    start_letter, items, start = read_plan_argument(plan_text)
    plan = sc.plan(start_letter, items, start)
    learn = ",".join(f"{k}={np.sqrt(v):.6g}" for k, v in variances.items())
    t0 = time.perf_counter()
    pred = plan_convergence(sc, plan, learn, 1.0, 0.5)
    t_pred = time.perf_counter() - t0
    vessel = sc.vessel
    key = (scenario_name, plan_text)
    if key not in data_cache:
        t0 = time.perf_counter()
        data_cache[key] = sitl_learning_runs(plan, plan_controllers(vessel, plan),
                                             with_drag(vessel, drag), vessel.W_s, runs=runs,
                                             rate_hz=1.0, seed=seed)
        print(f"[{runs} plant runs of {format_plan(plan)}, quadratic drag x{drag:g}: "
              f"{time.perf_counter() - t0:.1f} s]")
    free, P0 = prior_of(parse_learn(learn))
    rows = printed_rows(pred.t, pred.maneuver_end)
    points = sample_points(pred)
    t0 = time.perf_counter()
    meas = measure_convergence(data_cache[key], vessel, vessel.beta, free,
                               P0[np.ix_(free, free)], [points[i] for i in rows],
                               np.random.default_rng(seed + 1))
    t_learn = time.perf_counter() - t0
    print(f"\n== {title}: {format_plan(plan)}, prior sd {learn}; prediction {t_pred:.2f} s, "
          f"learner on {runs} runs {t_learn:.1f} s")
    head = f"{'t (s)':>6} {'N':>3} {'end':>3}"
    for name in pred.names:
        head += f" | {name:>5} {'corr':>9} {'IW':>9} {'measured [95%]':>27} {'corr':>5} {'IW':>5}"
    print(head)
    corr, iw, n = pred.std[rows], pred.std_iw[rows], pred.n[rows]
    ok_rows = np.isfinite(meas.std[:, 0])
    for r, i in enumerate(rows):
        if not ok_rows[r]:
            continue
        line = f"{pred.t[i]:6.1f} {pred.n[i]:3d} {'*' if pred.maneuver_end[i] else '':>3}"
        for p in range(len(pred.names)):
            m = meas.std[r, p]
            line += (f" | {'':>5} {corr[r, p]:9.4g} {iw[r, p]:9.4g} {m:9.4g} "
                     f"[{meas.low[r, p]:7.4g},{meas.high[r, p]:7.4g}] "
                     f"{corr[r, p] / m - 1:+5.0%} {iw[r, p] / m - 1:+5.0%}")
        print(line)
    err = np.abs(corr / meas.std - 1.0)
    late = ok_rows & (n > 5)
    worst = np.nanmax(err[late], axis=0)
    early = ok_rows & (n <= 20)
    closer = np.abs(corr - meas.std) < np.where(np.isfinite(iw), np.abs(iw - meas.std), np.inf)
    n_closer, n_early = int(closer[early].sum()), int(early.sum()) * len(pred.names)
    print("worst |corr/measured - 1| after 5 samples: "
          + ", ".join(f"{n} {w:.1%}" for n, w in zip(pred.names, worst, strict=True))
          + f" -> {'PASS' if np.all(worst <= 0.15) else 'FAIL'} (15%)")
    print(f"correlated closer than inverse-Wishart at N <= 20: {n_closer} of {n_early} "
          f"-> {'PASS' if n_closer == n_early else 'FAIL'}")
    if png_dir is not None:
        from tools.plots.convergence_plots import plot_convergence

        path = png_dir / f"convergence_{title.replace(' ', '_').replace(',', '')}.png"
        full = MeasuredConvergence(*(np.full(pred.std.shape, np.nan) for _ in range(3)),
                                   np.zeros(len(pred.t), dtype=int))
        for x, y in ((full.std, meas.std), (full.low, meas.low), (full.high, meas.high)):
            x[rows] = y
        plot_convergence(path, pred, f"{title}: {format_plan(plan)}, {runs} runs", full)
        print(f"wrote {path}")
    return bool(np.all(worst <= 0.15) and n_closer == n_early)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--png-dir", type=Path)
    parser.add_argument("--drag", type=float, default=1.0,
                        help="scale of the plant's quadratic drag (default 1; 0: none)")
    args = parser.parse_args()
    if not (args.drag >= 0.0):
        parser.error(f"--drag must be a scale >= 0, got {args.drag}")
    cache: dict = {}
    for case in CASES:
        run_case(*case, args.runs, args.seed, cache, args.png_dir, args.drag)


if __name__ == "__main__":
    main()
