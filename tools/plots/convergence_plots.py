"""Figure 4-8: each free parameter's predicted standard deviation over a plan, one panel each."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from algorithms.convergence import ConvergencePrediction
from sim.convergence_runs import MeasuredConvergence
from tools.plots.plots import outside_legend, save


def plot_convergence(path: Path, pred: ConvergencePrediction, title: str,
                     measured: MeasuredConvergence | None = None) -> Figure:
    """Predicted sd (correlated, inverse-Wishart) against plan time, with the Monte Carlo
    learner's measured sd and its 95% band if given; maneuver ends marked; the Figure."""
    names = pred.names
    fig = Figure(figsize=(9, 2.6 * len(names)))
    axes = fig.subplots(len(names), 1, squeeze=False, sharex=True)
    for p, (ax, name) in enumerate(zip(axes[:, 0], names, strict=True)):
        t = np.r_[0.0, pred.t]
        if measured is not None:
            ok = np.isfinite(measured.std[:, p])  # samples most runs have
            ax.plot(pred.t[ok], measured.std[ok, p], ".-", color="tab:red", lw=1.2, ms=4,
                    label="Monte Carlo learner's sd")
            ax.fill_between(pred.t[ok], measured.low[ok, p], measured.high[ok, p],
                            color="tab:red", alpha=0.2, lw=0, label="its 95% interval")
        ax.plot(t, np.r_[pred.prior_std[p], pred.std[:, p]], "--", color="tab:blue", lw=1.5,
                label="correlated prediction")
        ax.plot(pred.t, pred.std_iw[:, p], "-.", color="tab:purple", lw=1.2,
                label="inverse Wishart")
        for k, te in enumerate(pred.t[pred.maneuver_end]):
            ax.axvline(te, color="0.8", lw=0.8, zorder=0, gid="maneuver end",
                       label="maneuver end" if k == 0 else None)
        ax.set_ylabel(f"sd of {name}")
        ax.set_ylim(0.0, 1.1 * pred.prior_std[p])
        ax.grid(alpha=0.3)
    for ax in axes[:, 0]:  # each panel its own, so none needs another to be read
        outside_legend(ax)
    axes[-1, 0].set_xlabel("plan time (s)")
    fig.suptitle(title)
    return save(fig, path)
