"""The learner on the SITL plant: Monte Carlo statistics, the four missions of 5.5.1 with a
changed thruster gain, and the `usv learn` command."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from algorithms.model import PARAM_INDEX
from algorithms.plan_io import parse_plan
from algorithms.scenario import load_scenario
from tools.cli import main as usv
from tools.commands.learn import fly_missions, parse_changes

SCENARIO = """
name = "passage"
vessel = "icebreaker"
noise_scale = 0.1
start = [0.0, 0.0, 0.0]
goal = [6.0, -1.0]
"""
B3 = PARAM_INDEX["b3"]


@pytest.fixture
def scenario_file(tmp_path: Path) -> Path:
    path = tmp_path / "passage.toml"
    path.write_text(SCENARIO)
    return path


def _benchmark():
    path = Path(__file__).parents[2] / "benchmarks" / "learning_montecarlo.py"
    spec = importlib.util.spec_from_file_location("learning_montecarlo", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass looks its module up
    spec.loader.exec_module(module)
    return module


def test_montecarlo_estimates_unbiased_and_covariance_as_reported() -> None:
    """300 runs instead of the benchmark's 2,000. The variance of a 300-run sample variance
    is 2/300 relative, so +-30% is about 3.7 sigma; the mean error must stay within 3.5
    standard errors (the benchmark's 6,000-run bias is at most 0.07 sd, 1.2 SE here)."""
    mc = _benchmark().learning_montecarlo(300, seed=3)
    excited = mc.excited()
    assert excited.sum() >= 6
    ratio = mc.empirical_var() / mc.reported_var()
    assert np.all(np.abs(ratio[excited] - 1.0) < 0.3), ratio
    z = mc.mean_error() / mc.standard_error()
    assert np.all(np.abs(z[excited]) < 3.5), z


def test_four_missions_learn_b3_and_flag_its_change(scenario_file: Path) -> None:
    """5.5.1: b3 alone, a priori -0.0527 with sd 0.05; the true b3 doubles before mission 3.
    The learner reads true velocities (no acceleration-sensor noise), so W is the process
    noise's W_nu / dt (4.34); with A.4's W_s one mission barely moves b3 off its prior."""
    scenario = load_scenario(scenario_file)
    start_letter, items = parse_plan("ecaabaw")
    records = list(fly_missions(
        scenario, start_letter, items, None, scenario.vessel.beta, {"b3": 0.05}, missions=4,
        changes=parse_changes(["b3*2@mission3"], 4), sensor_scale=0.0, seed=11,
    ))
    truth = [r.truth[B3] for r in records]
    assert truth == pytest.approx([-0.0527, -0.0527, -0.1054, -0.1054])
    final = [r.posterior.final for r in records]
    for k in (0, 1):  # near the truth, and far more certain than the prior
        assert abs(final[k].beta[B3] - truth[k]) < 0.1 * abs(truth[k])
        assert final[k].std[B3] < 0.1 * 0.05
    alpha = [r.posterior.alpha[2] for r in records]
    assert alpha[2] > 5.0
    assert records[3].prior.std[B3] > final[2].std[B3]  # confidence was reduced
    assert abs(final[3].beta[B3] - truth[3]) < abs(final[2].beta[B3] - truth[3])
    assert abs(final[3].beta[B3] - truth[3]) < 0.15 * abs(truth[3])
    assert all(not r.refused for r in records)


def test_usv_learn_prints_the_table_and_a_png(scenario_file: Path, tmp_path: Path,
                                              capsys) -> None:
    truth = tmp_path / "truth.toml"
    truth.write_text("[parameters]\nb3 = -0.06\na33 = -0.12\n")
    png = tmp_path / "out" / "learn.png"
    code = usv(["learn", str(scenario_file), "--plan", "ebdb", "--truth", str(truth),
                "--missions", "2", "--learn", "b3=0.05,a33=0.2", "--change", "b3*1.5@mission2",
                "--png", str(png)])
    assert code == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:4] == ["Mission", "Motion", "plan", "T"]
    rows = [line.split() for line in out[1:5]]
    assert [r[0] for r in rows[::2]] == ["1", "2"] and rows[0][1] == "ebdb"
    assert [r[-1] for r in rows] == ["-0.12", "-0.06", "-0.12", "-0.09"]  # truth column
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--change", "b3x2@mission3"], "is not NAME*X@missionK"),
        (["--change", "b4*2@mission3"], "unknown parameter 'b4'"),
        (["--change", "b3*2@mission9"], "mission 9 is not in 1..4"),
        (["--change", "b3=0@mission2"], "b1 and b3 must be non-zero"),
        (["--learn", "b3"], "is not NAME=STD"),
        (["--learn", "b3=-1"], "must be > 0"),
        (["--missions", "0"], "at least 1"),
        (["--rate", "0.3"], "must divide"),
        (["--plan", "eq"], "does not parse"),
    ],
)
def test_usv_learn_rejects_bad_arguments_in_one_line(scenario_file: Path, capsys, argv,
                                                     message) -> None:
    base = ["learn", str(scenario_file), "--plan", "ebb"]
    if "--plan" in argv:
        base = base[:2] + argv
    else:
        base += argv
    assert usv(base) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
