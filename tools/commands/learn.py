"""`usv learn`: repeated missions in the SITL plant, learning after each maneuver (thesis 4.1, 4.5).

    usv learn SCENARIO --plan PLAN [--truth TRUTH.toml] [--missions N]
              [--change "b3*2@mission3"] [--learn b3=0.05] [--png FILE]

Each mission builds the plan on the current estimate, designs its LQR controllers, and runs
it once on the true plant (``sim.plant``: nonlinear terms, thruster saturation and slew,
process noise). The learner gets one sample per 1/rate seconds: the finite-difference
acceleration of the true velocity plus acceleration-measurement noise drawn from the
vessel's W_s (A.4, scaled by ``--sensor-scale``), with interval means of nu, the applied
thrust and the heading as regressors. After every maneuver it updates (guarded by the
controller's closed-loop check) and redesigns the controllers; after the mission it applies
the posterior adjustment of 4.5 and starts the next mission from there. The table printed
after each mission has the layout of Tables 5.2-5.4.

TRUTH.toml holds a ``[parameters]`` table with any of the ten parameters that differ from
the scenario's vessel. ``--change NAME{*,+,=}VALUE@missionK`` alters the truth before
mission K (repeatable, or comma-separated), and the change stays for later missions.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from algorithms.control import ControlError, Controller, stability_check
from algorithms.error_stats import plan_controllers
from algorithms.learning import (
    CHANNEL_MASK,
    LearningData,
    ParameterEstimate,
    Posterior,
    a_priori,
    end_mission,
    learn,
    start_mission,
)
from algorithms.maneuvers import PlanError, PlanItem, build_plan, trim_library
from algorithms.model import PARAM_INDEX, PARAM_NAMES, ModelError, VesselModel
from algorithms.plan_io import read_plan_argument
from algorithms.scenario import Scenario, ScenarioError, load_scenario
from algorithms.toml_file import check_keys, read_toml
from daemon.errors import UserError
from tools.commands._shared import check_learning_rate, parse_learn, prior_of
from tools.learning_runs import PLANT_DT, sitl_learning_runs
from tools.progress import bar

if TYPE_CHECKING:
    from matplotlib.figure import Figure

# ------------------------------------------------------------------------ arguments

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_CHANGE = re.compile(rf"^(?P<name>\w+)(?P<op>[*+=])(?P<value>{_NUMBER})@mission(?P<k>\d+)$")


@dataclass(frozen=True)
class Change:
    """A change of one true parameter before a mission: NAME op VALUE @ missionK."""

    name: str
    op: str
    value: float
    mission: int

    def apply(self, beta: np.ndarray) -> np.ndarray:
        """beta with this change applied."""
        out = beta.copy()
        i = PARAM_INDEX[self.name]
        out[i] = {"*": out[i] * self.value, "+": out[i] + self.value, "=": self.value}[self.op]
        return out


def parse_changes(texts: list[str], missions: int) -> tuple[Change, ...]:
    """``--change`` arguments, e.g. ``b3*2@mission3`` or ``a33=-0.5@mission2,b3+0.01@mission4``."""
    changes = []
    for text in texts:
        for part in text.split(","):
            compact = re.sub(r"\s+", "", part)
            m = _CHANGE.match(compact)
            if m is None:
                raise UserError(
                    f"--change '{part.strip()}' is not NAME*X@missionK, NAME+X@missionK or "
                    "NAME=X@missionK (e.g. b3*2@mission3)"
                )
            name, k = m.group("name"), int(m.group("k"))
            if name not in PARAM_INDEX:
                raise UserError(f"--change '{compact}': unknown parameter '{name}'; "
                                f"known: {', '.join(PARAM_NAMES)}")
            if not 1 <= k <= missions:
                raise UserError(f"--change '{compact}': mission {k} is not in 1..{missions}")
            changes.append(Change(name, m.group("op"), float(m.group("value")), k))
    return tuple(changes)


def read_truth(path: Path, vessel: VesselModel) -> np.ndarray:
    """The true beta: the scenario vessel's, with the ``[parameters]`` of a truth file."""
    data = read_toml(Path(path), "truth", UserError)
    check_keys(data, ("parameters",), f"truth file {path}", UserError)
    params = data.get("parameters")
    if not isinstance(params, dict) or not params:
        raise UserError(f"truth file {path}: needs a [parameters] table")
    check_keys(params, PARAM_INDEX, f"truth file {path}", UserError, "parameters")
    beta = vessel.beta.copy()
    for name, value in params.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise UserError(f"truth file {path}: '{name}' must be a number")
        beta[PARAM_INDEX[name]] = float(value)
    return beta


# ------------------------------------------------------------------------- missions


@dataclass(frozen=True)
class MissionRecord:
    """One mission: the plan flown, the truth, the learner's a priori and posterior, the
    estimate after each maneuver and the refused updates."""

    mission: int
    plan: str
    duration: float
    truth: np.ndarray
    prior: ParameterEstimate
    posterior: Posterior
    history: tuple[tuple[np.ndarray, np.ndarray], ...]
    refused: tuple[str, ...]


def fly_missions(
    scenario: Scenario,
    start_letter: str,
    items: list[PlanItem],
    start: np.ndarray | None,
    truth: np.ndarray,
    prior_sd: dict[str, float],
    *,
    missions: int,
    changes: tuple[Change, ...] = (),
    rate_hz: float = 1.0,
    sensor_scale: float = 1.0,
    seed: int = 0,
) -> Iterator[MissionRecord]:
    """Fly the plan ``missions`` times on the true plant, learning as the daemon does; yields
    each mission's record as it ends."""
    vessel = replace(scenario.vessel, W_s=scenario.vessel.W_s * sensor_scale)
    free, P0 = prior_of(prior_sd)
    prior = a_priori(vessel.beta, P0, free)
    for mission in range(1, missions + 1):
        for change in changes:
            if change.mission == mission:
                truth = change.apply(truth)
        try:
            true_plant = vessel.with_beta(truth)
            model = vessel.with_beta(prior.beta)
            plan = build_plan(
                items, scenario.start if start is None else start,
                trim_library(model, scenario.U, scenario.R),
                trim_duration=scenario.trim_duration, goal=scenario.goal,
                start_letter=start_letter,
            )
            controllers = plan_controllers(model, plan)
        except (ModelError, PlanError, ControlError) as exc:
            raise UserError(f"mission {mission}: {exc}") from None
        check = stability_check({m.letter: m.nu_r for m in plan.maneuvers})
        state = {"learner": start_mission(vessel, prior)}
        history: list[tuple[np.ndarray, np.ndarray]] = []
        refused: list[str] = []

        def on_end(_run: int, k: int, data: LearningData, plan=plan, check=check, state=state,
                   history=history, refused=refused) -> tuple[Controller, ...] | None:
            update = learn(state["learner"], data, check)
            state["learner"] = update.learner
            estimate = update.learner.estimate
            history.append((estimate.beta, estimate.std))
            if update.refused is not None:
                refused.append(f"maneuver {k + 1} ({plan.maneuvers[k].letter}): {update.refused}")
                return None
            return plan_controllers(vessel.with_beta(estimate.beta), plan)

        sitl_learning_runs(
            plan, controllers, true_plant, vessel.W_s, runs=1, rate_hz=rate_hz,
            seed=seed + mission, on_maneuver_end=on_end,
        )
        posterior = end_mission(state["learner"])
        yield MissionRecord(
            mission, start_letter + "".join(m.letter for m in plan.maneuvers), plan.duration,
            truth.copy(), prior, posterior, tuple(history), tuple(refused),
        )
        prior = posterior.adjusted


def parameter_alpha(channel_alpha: Sequence[float] | np.ndarray, name: str) -> float:
    """alpha (4.118) applied to one parameter: its channel's (the larger of surge/sway for
    fU, fV), from the per-channel (surge, sway, yaw) alpha of a posterior or a model."""
    column = CHANNEL_MASK[:, PARAM_INDEX[name]]
    return float(np.nanmax(np.where(column, np.asarray(channel_alpha, dtype=float), np.nan)))


def format_record(record: MissionRecord) -> str:
    """Rows of Tables 5.2-5.4 for one mission, one per free parameter, plus refusals."""
    lines = []
    names = [n for n in PARAM_NAMES if record.prior.free[PARAM_INDEX[n]]]
    for j, name in enumerate(names):
        i = PARAM_INDEX[name]
        post = record.posterior
        head = (f"{record.mission:>7} {record.plan:<14} {record.duration:6.1f}" if j == 0
                else " " * 29)
        lines.append(
            f"{head} {name:<5} {record.prior.beta[i]:>9.4g} {record.prior.std[i]:>9.3g} "
            f"{post.adjusted.beta[i]:>9.4g} {post.adjusted.std[i]:>9.3g} "
            f"{parameter_alpha(post.alpha, name):>7.3g} {record.truth[i]:>9.4g}"
        )
    lines += [f"{'':>7} refused update, {reason}" for reason in record.refused]
    return "\n".join(lines)


TABLE_HEADER = (
    f"{'Mission':>7} {'Motion plan':<14} {'T (s)':>6} {'Param':<5} {'beta_0':>9} "
    f"{'sd_0':>9} {'beta_N':>9} {'sd_N':>9} {'alpha':>7} {'truth':>9}"
)


def plot_missions(records: list[MissionRecord], path: Path) -> Figure:
    """Estimates after every maneuver with one-sigma bands against the truth (PNG); the
    Figure."""
    from matplotlib.figure import Figure

    from tools.plots.plots import MEASURED, PREDICTED, outside_legend, save

    names = [n for n in PARAM_NAMES if records[0].prior.free[PARAM_INDEX[n]]]
    fig = Figure(figsize=(9, 1.5 + 3.0 * len(names)))
    axes = fig.subplots(len(names), 1, squeeze=False)[:, 0]
    for ax, name in zip(axes, names, strict=True):
        i = PARAM_INDEX[name]
        x0 = 0
        for k, rec in enumerate(records):
            first = k == 0
            beta = np.r_[rec.prior.beta[i], [b[i] for b, _ in rec.history]]
            std = np.r_[rec.prior.std[i], [s[i] for _, s in rec.history]]
            x = np.arange(x0, x0 + len(beta))
            ax.fill_between(x, beta - std, beta + std, color=PREDICTED, alpha=0.2, lw=0,
                            label="estimate +- 1 sd" if first else None, gid="estimate +- 1 sd")
            ax.plot(x, beta, ".-", color=PREDICTED, lw=1, label="estimate" if first else None,
                    gid="estimate")
            ax.plot([x[0], x[-1]], [rec.truth[i]] * 2, "--", color=MEASURED, lw=1.5,
                    label="truth" if first else None, gid="truth")
            ax.axvline(x0, color="0.7", lw=0.8, label="mission start" if first else None,
                       gid="mission start")
            ax.text(x0, 1.0, f" mission {rec.mission}", transform=ax.get_xaxis_transform(),
                    va="bottom", fontsize=8)
            x0 += len(beta)
        ax.set_ylabel(name)
        ax.margins(x=0.03, y=0.1)
        ax.grid(alpha=0.3)
        outside_legend(ax)
    axes[-1].set_xlabel("maneuvers flown (the a priori value, then the estimate after each)")
    fig.suptitle("Learned parameters against the truth")
    return save(fig, path)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `usv learn`."""
    p = subparsers.add_parser(
        "learn", help="fly a plan repeatedly in the SITL plant and learn the model",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--plan", required=True, help="plan string (e.g. ecaabaw) or JSON plan file")
    p.add_argument("--truth", type=Path, help="TOML with a [parameters] table of true values")
    p.add_argument("--missions", type=int, default=4, help="number of missions (default 4)")
    p.add_argument("--change", action="append", default=[],
                   help="change the truth before a mission, e.g. b3*2@mission3")
    p.add_argument("--learn", default="b3=0.05",
                   help="free parameters and their a priori sd, e.g. b3=0.05,a33=0.5 "
                        "(default b3=0.05)")
    p.add_argument("--rate", type=float, default=1.0, help="learning samples per second")
    p.add_argument("--sensor-scale", type=float, default=1.0,
                   help="multiplies the vessel's acceleration-measurement noise W_s (A.4)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--png", type=Path, help="write a plot of the estimates to this file")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    """Run `usv learn`."""
    if args.missions < 1:
        raise UserError("--missions must be at least 1")
    check_learning_rate(args.rate, PLANT_DT)
    if not (args.sensor_scale >= 0 and math.isfinite(args.sensor_scale)):
        raise UserError("--sensor-scale must be a number >= 0")
    try:
        scenario = load_scenario(args.scenario)
        start_letter, items, start = read_plan_argument(args.plan)
    except (ScenarioError, PlanError) as exc:
        raise UserError(str(exc)) from None
    prior_sd = parse_learn(args.learn)
    changes = parse_changes(args.change, args.missions)
    truth = scenario.vessel.beta if args.truth is None else read_truth(args.truth,
                                                                      scenario.vessel)
    print(TABLE_HEADER, flush=True)
    records = []
    with bar(args.missions, "missions flown", "mission") as shown:
        for record in fly_missions(
            scenario, start_letter, items, start, truth, prior_sd, missions=args.missions,
            changes=changes, rate_hz=args.rate, sensor_scale=args.sensor_scale,
            seed=args.seed,
        ):
            shown.write(format_record(record), file=sys.stdout)  # above the bar
            sys.stdout.flush()
            shown.update(1)
            records.append(record)
    if args.png is not None:
        plot_missions(records, args.png)
        print(f"wrote {args.png}")
    return 0
