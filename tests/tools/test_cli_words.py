"""What a person reads from the CLI: one Phit format, the `usv sitl` mission summary and
its numbering across runs, one line naming the flag or file for every bad argument, a
killed worker named by its signal, and stale SITL work directories cleaned."""

from __future__ import annotations

import multiprocessing
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from algorithms.model import PARAM_INDEX, PARAM_NAMES
from algorithms.plan_io import format_probability
from daemon.messages import MissionResult, ModelMessage, PlanMessage
from daemon.planner_service import exit_description
from tools.cli import main
from tools.commands.sitl import next_mission_number, summary_lines
from tools.sitl import MissionSummary, remove_stale_workdirs, sitl_workdir

ROOT = Path(__file__).resolve().parents[2]
ECCBAW = str(ROOT / "scenarios" / "eccbaw.toml")


@pytest.mark.parametrize(("p", "text"), [
    (0.0, "0%"), (-1e-12, "0%"), (3e-9, "<0.0001%"), (3.1e-5, "0.0031%"), (0.0047, "0.47%"),
    (0.00994, "0.99%"), (0.00999, "1.0%"), (0.0172, "1.7%"), (0.114, "11.4%"),
    (0.995, "99.5%"), (0.99999, ">99.9%"), (1.0, "100%"), (float("nan"), "n/a"),
])
def test_phit_is_a_percentage_with_the_precision_it_deserves(p, text):
    assert format_probability(p) == text


def _summary(mission: int, missions_learned: int) -> MissionSummary:
    std = np.zeros(len(PARAM_NAMES))
    std[PARAM_INDEX["b3"]] = 0.0099
    beta = np.zeros(len(PARAM_NAMES))
    beta[PARAM_INDEX["b3"]] = -0.05283
    return MissionSummary(
        mission, PlanMessage(0, "eccbaw", "{}", 38.8, 0.0172, 39.14, wall_time_s=1.98,
                             planner="algorithms.planner"),
        MissionResult(0, 1, True, 0.05, 69.5, reason="plan complete"),
        ModelMessage(0, tuple(beta), tuple(std), missions_learned, (0.0, 0.0, 1.0)), 0.08)


def test_the_sitl_mission_summary_says_what_each_number_is():
    assert summary_lines(_summary(3, 3)) == [
        "mission 3:",
        "  plan       eccbaw  (algorithms.planner)",
        "  predicted  T = 38.8 s, Phit = 1.7%, cost = 39.1 s, planned in 1.98 s",
        "  outcome    reached the goal: plan complete, 69.5 s, estimate 0.05 m / truth 0.08 m "
        "from the goal",
        "  learned    b3 = -0.05283 +- 0.0099 (1 sd; the model has learned from 3 missions "
        "under --out)",
        "  alpha      1 for b3 (4.118: 1 when this mission's prediction errors were as the "
        "model expected; above 1 its sd was widened by sqrt(alpha))",
    ]


def test_missions_are_numbered_on_across_runs_on_one_out(tmp_path):
    assert next_mission_number(tmp_path) == 1
    for name in ("mission1.png", "mission2.png", "mission10.png", "mission_x.png", "m3.png"):
        (tmp_path / name).write_bytes(b"")
    assert next_mission_number(tmp_path) == 11


@pytest.mark.parametrize(("args", "message"), [
    (["sitl", "--rate", "0"], "usv sitl: error: --rate must be a whole number of Hz in 1..100"),
    (["sitl", "--rate", "2.5"], "usv sitl: error: --rate must be a whole number of Hz"),
    (["predict", ECCBAW, "--plan", "eccbaw", "--dt", "0"],
     "usv predict: error: --dt must be a positive number of seconds, got 0"),
    (["mc", ECCBAW, "--plan", "eccbaw", "--dt", "nan"],
     "usv mc: error: --dt must be a positive number of seconds, got nan"),
    (["gcs", "--once", "--timeout", "-1"],
     "usv gcs: error: --timeout must be a positive number of seconds, got -1"),
    (["predict", ECCBAW, "--plan", "eccbaw", "--png", "/proc/none/p.png"],
     "usv predict: error: cannot write /proc/none/p.png: No such file or directory"),
    (["sitl", "--out", "/proc/none"], "usv sitl: error: --out /proc/none: No such file"),
])
def test_a_bad_argument_is_one_line_naming_the_flag_or_file(args, message, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith(message) and err.count("\n") == 1, err


def test_a_negative_noise_scale_names_the_file_and_the_key(tmp_path, capsys):
    text = Path(ECCBAW).read_text(encoding="utf-8").replace("noise_scale = 1.0",
                                                            "noise_scale = -1.0")
    path = tmp_path / "negative.toml"
    path.write_text(text, encoding="utf-8")
    assert main(["predict", str(path), "--plan", "eccbaw"]) == 2
    assert capsys.readouterr().err == (f"usv predict: error: {path}: 'noise_scale' must be "
                                       ">= 0, got -1\n")


def test_a_killed_worker_is_named_by_its_signal():
    ctx = multiprocessing.get_context("spawn")
    worker = ctx.Process(target=time.sleep, args=(60,), daemon=True)
    worker.start()
    os.kill(worker.pid, signal.SIGKILL)
    worker.join(10.0)
    assert exit_description(worker.exitcode) == "killed by SIGKILL"
    assert exit_description(3) == "exit code 3"


def test_only_work_directories_whose_owner_died_are_removed(tmp_path, monkeypatch):
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    foreign = tmp_path / "usv-sitl-foreign"  # no lock file: not ours to judge
    foreign.mkdir()
    dead = tmp_path / "usv-sitl-dead"  # a lock file nobody holds: its owner was killed
    dead.mkdir()
    (dead / "owner.lock").write_bytes(b"")
    (dead / "compass").write_bytes(b"")
    with sitl_workdir() as live:  # removes the dead one on the way in
        assert not dead.exists() and foreign.exists() and live.exists()
        assert remove_stale_workdirs(tmp_path) == []  # a running harness's is kept
    assert not live.exists()


def test_usv_log_summary_says_which_clock_and_what_the_model_line_means(tmp_path, capsys):
    from mcap.writer import Writer

    path = tmp_path / "empty.mcap"
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        writer.finish()
    assert main(["log", "summary", str(path)]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert text.endswith(
        "Durations are by the vehicle's clock (simulated time under usv sitl), from a file's "
        "first message to its last, planning included. \"model after N missions\": the model "
        "in force when the file ended, learned from N completed missions (0: the a priori "
        "model).")


def test_usv_mc_says_the_along_track_sd_is_a_known_limit_where_it_prints_it(capsys):
    assert main(["mc", ECCBAW, "--plan", "eccbaw", "--runs", "4"]) == 0
    lines = capsys.readouterr().out.splitlines()
    along = next(k for k, line in enumerate(lines) if line.startswith("along "))
    assert lines[along + 1].strip().startswith("(a known limit, see the README: the "
                                               "along-track sd is about 1 cm")
