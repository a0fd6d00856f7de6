"""What the planning commands share: reading a scenario and a plan from the command line."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from algorithms.maneuvers import Plan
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
