"""What the planning commands share: reading a scenario and a plan from the command line."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from algorithms.maneuvers import Plan
from algorithms.model import PARAM_INDEX, PARAM_NAMES
from algorithms.plan_io import read_plan_argument
from algorithms.scenario import Scenario, load_scenario
from daemon.errors import UserError


def add_scenario_and_plan(parser: argparse.ArgumentParser) -> None:
    """SCENARIO and --plan, --png, --json arguments."""
    parser.add_argument("scenario", help="scenario TOML file (see scenarios/)")
    parser.add_argument(
        "--plan", required=True, help="plan string such as eccbaw, or a JSON plan file"
    )
    parser.add_argument("--png", type=Path, help="write a plot to this PNG file")
    parser.add_argument("--json", type=Path, help="write the numbers to this JSON file")


def load_scenario_and_plan(args: argparse.Namespace) -> tuple[Scenario, Plan]:
    """The scenario and the built plan (ScenarioError, PlanError... say what is wrong)."""
    scenario = load_scenario(args.scenario)
    start_letter, items, start = read_plan_argument(args.plan)
    return scenario, scenario.plan(start_letter, items, start)


def check_positive(value: float, flag: str, unit: str) -> None:
    """UserError naming ``flag`` unless ``value`` is a finite number > 0 (of ``unit``)."""
    if not (value > 0 and math.isfinite(value)):
        raise UserError(f"{flag} must be a positive number of {unit}, got {value:g}")


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write a JSON document, creating the parent directory (UserError naming the file if
    it cannot be written)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data, indent=1), encoding="utf-8")
    except OSError as exc:
        raise UserError(f"cannot write {path}: {exc.strerror}") from None


def parse_learn(text: str) -> dict[str, float]:
    """``--learn b3=0.05,a33=0.5``: the free parameters and their a priori standard deviations."""
    out: dict[str, float] = {}
    for part in text.split(","):
        name, sep, value = part.strip().partition("=")
        name = name.strip()
        if not sep or name not in PARAM_INDEX:
            raise UserError(f"--learn '{part.strip()}' is not NAME=STD with NAME one of "
                            f"{', '.join(PARAM_NAMES)}")
        if name in out:
            raise UserError(f"--learn names {name} twice")
        try:
            sd = float(value)
        except ValueError:
            raise UserError(f"--learn '{part.strip()}': '{value}' is not a number") from None
        if not (sd > 0 and math.isfinite(sd)):
            raise UserError(f"--learn '{part.strip()}': standard deviation must be > 0")
        out[name] = sd
    return out


def prior_of(prior_sd: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """The free mask (10,) and the diagonal a priori covariance (10, 10) of ``--learn``."""
    free = np.zeros(len(PARAM_NAMES), dtype=bool)
    sd = np.zeros(len(PARAM_NAMES))
    for name, value in prior_sd.items():
        free[PARAM_INDEX[name]], sd[PARAM_INDEX[name]] = True, value
    return free, np.diag(sd**2)


def check_learning_rate(rate: float, plant_dt: float | None = None) -> None:
    """``--rate``: a positive number of learning samples per second, dividing the plant's rate
    when the data come from the plant (step ``plant_dt``)."""
    if not (rate > 0 and math.isfinite(rate)):
        raise UserError("--rate must be a positive number of samples per second")
    if plant_dt is not None:
        steps = round(1.0 / (rate * plant_dt))
        if steps < 1 or not math.isclose(steps * plant_dt * rate, 1.0, rel_tol=1e-9):
            raise UserError(f"--rate {rate:g} must divide the plant's {1 / plant_dt:g} Hz")
