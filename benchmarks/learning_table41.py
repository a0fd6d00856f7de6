"""Table 4.1 of the thesis: the posterior factor alpha (4.118) against a wrong a priori.

The general model (4.1) with m = 2 parameters and N = 10 samples: a random but fixed Phi
and beta, unit noise variance W. In each trial the a priori guess is drawn around the
scaled true value, beta0 ~ N(s_beta beta, P0), the learner is told the scaled covariance
s_P P0, learns from one batch (4.28) and computes alpha (4.118, bounded below by 1). The
table is the mean alpha over the trials. s_P < 1 is an overconfident prior, s_P > 1 an
underconfident one; s_beta != 1 is a true value that moved away from the prior.

    .venv/bin/python benchmarks/learning_table41.py [--trials 1000] [--seed 41]
"""

from __future__ import annotations

import argparse

import numpy as np

from algorithms.learning import information_update, posterior_factor
from tools.progress import bar

SCALINGS = (0.1, 1.0, 10.0)
M, N, W = 2, 10, 1.0
P0 = 0.3 * np.eye(M)
"""Spread of the a priori guesses. The thesis does not give it; with R0 = W P0^-1 = 3.3 I
against R1 = Phi Phi^T of about 10 I the prior carries a quarter of the information, which
puts the table's magnitudes near the thesis's."""


def mean_alpha(trials: int, seed: int = 41) -> np.ndarray:
    """Mean alpha per (beta0 scaling, P0 scaling): rows and columns in SCALINGS order."""
    rng = np.random.default_rng(seed)
    Phi = rng.standard_normal((N, M))
    beta = rng.standard_normal(M)
    L0 = np.linalg.cholesky(P0)
    table = np.zeros((len(SCALINGS), len(SCALINGS)))
    cells = bar(len(SCALINGS) ** 2, f"Table 4.1 cells ({trials} trials each)", "cell")
    for i, s_beta in enumerate(SCALINGS):
        for j, s_p in enumerate(SCALINGS):
            cells.update(1)
            info0 = np.linalg.inv(s_p * P0)
            alphas = np.empty(trials)
            for k in range(trials):
                beta0 = s_beta * beta + L0 @ rng.standard_normal(M)
                y = Phi @ beta + np.sqrt(W) * rng.standard_normal(N)
                beta_n, info = information_update(beta0, info0, Phi, y, W)
                P_n = np.linalg.inv(info)
                error = Phi @ beta_n - y
                trace = float(np.trace(Phi @ P_n @ Phi.T))
                alphas[k] = posterior_factor(float(error @ error), N * W, trace)
            table[i, j] = alphas.mean()
    cells.close()
    return table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=41)
    args = parser.parse_args()
    table = mean_alpha(args.trials, args.seed)
    print(f"Table 4.1: mean alpha over {args.trials} trials (m = {M}, N = {N}, W = {W})")
    print(f"{'beta0 scaling':>14} | " + " ".join(f"P0 x {s:<6g}" for s in SCALINGS))
    for s_beta, row in zip(SCALINGS, table, strict=True):
        print(f"{s_beta:>14g} | " + " ".join(f"{a:>10.3f}" for a in row))


if __name__ == "__main__":
    main()
