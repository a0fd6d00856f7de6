"""The learned-model file: exact round trip, validation with a priori fallback, and a real
kill -9 against a writer process that never leaves a broken file."""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from algorithms.model import PARAM_INDEX, load_vessel
from daemon import model_store as ms

VESSEL = load_vessel("icebreaker")
PRIOR_COV = np.diag(np.where(np.arange(10) == PARAM_INDEX["b3"], 0.05**2, 0.0))


def learned(i: int) -> ms.StoredModel:
    """Version i of a model: fU = i and i % 7 missions, so a mix of two versions shows."""
    rng = np.random.default_rng(i)
    A = rng.normal(size=(10, 10)) * 1e-2
    beta = VESSEL.beta.copy()
    beta[PARAM_INDEX["fU"]] = float(i)
    alpha = np.where(rng.random((i % 7, 3)) < 0.3, np.nan, 1.0 + rng.random((i % 7, 3)) * 30)
    return ms.StoredModel(VESSEL.name, beta, A @ A.T, i % 7, alpha)


def consistent(model: ms.StoredModel) -> bool:
    return model.missions == int(model.beta[PARAM_INDEX["fU"]]) % 7


def test_round_trip_is_exact_and_readable(tmp_path: Path) -> None:
    model = learned(12)
    path = ms.save_model(tmp_path, model)
    back = ms.read_model(path)
    np.testing.assert_array_equal(back.beta, model.beta)
    np.testing.assert_array_equal(back.cov, model.cov)
    np.testing.assert_array_equal(back.alpha_history, model.alpha_history)  # NaN == null
    assert back.missions == 5 and back.vessel == "icebreaker"
    text = path.read_text()
    assert '"b3": -0.0527' in text and "null" in text
    assert len(text.splitlines()) < 80  # one covariance row per line
    assert [p.name for p in tmp_path.iterdir()] == [ms.MODEL_FILE]


def test_after_mission_appends_alpha() -> None:
    start = ms.StoredModel.a_priori(VESSEL, PRIOR_COV)
    one = start.after_mission(VESSEL.beta, PRIOR_COV / 4, [np.nan, np.nan, 1.0])
    two = one.after_mission(VESSEL.beta, PRIOR_COV, [np.nan, np.nan, 23.8])
    assert two.missions == 2 and two.alpha_history[1, 2] == 23.8


def test_missing_file_falls_back_with_one_warning(tmp_path: Path, caplog) -> None:
    fallback = ms.StoredModel.a_priori(VESSEL, PRIOR_COV)
    with caplog.at_level(logging.WARNING, logger="daemon.model_store"):
        assert ms.load_model(tmp_path, fallback) is fallback
    assert len(caplog.records) == 1 and "no learned model" in caplog.records[0].getMessage()


def _edit(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new, 1)


DAMAGE = {
    "truncated": lambda t: t[: len(t) // 2],
    "empty": lambda t: "",
    "not json": lambda t: "model = 3\n",
    "binary": lambda t: "\udcff",
    "wrong format": lambda t: _edit(t, "usv-learned-model", "something-else"),
    "future version": lambda t: _edit(t, '"version": 1', '"version": 2'),
    "nan beta": lambda t: _edit(t, '"b1": 0.04247', '"b1": NaN'),
    "zero b3": lambda t: _edit(t, '"b3": -0.0527', '"b3": 0.0'),
    "missing key": lambda t: _edit(t, '"missions": 5,', ""),
    "count mismatch": lambda t: _edit(t, '"missions": 5', '"missions": 4'),
    "string value": lambda t: _edit(t, '"b1": 0.04247', '"b1": "fast"'),
    "std edited": lambda t: _edit(t, '"std": {\n    "a11": ', '"std": {\n    "a11": 1e3 + '),
}


@pytest.mark.parametrize("damage", DAMAGE.values(), ids=DAMAGE.keys())
def test_damaged_file_falls_back_with_one_warning(tmp_path: Path, caplog, damage) -> None:
    path = ms.save_model(tmp_path, learned(12))
    text = damage(path.read_text())
    path.write_bytes(text.encode("utf-8", "surrogateescape"))
    fallback = ms.StoredModel.a_priori(VESSEL, PRIOR_COV)
    with caplog.at_level(logging.WARNING, logger="daemon.model_store"):
        assert ms.load_model(tmp_path, fallback) is fallback
    assert len(caplog.records) == 1
    message = caplog.records[0].getMessage()
    assert "unusable" in message and "\n" not in message


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda c: c + np.triu(np.full((10, 10), 1e-3), 1), "not symmetric"),
        (lambda c: c - np.eye(10), "positive semi-definite"),
    ],
)
def test_invalid_covariance_is_rejected(change, match) -> None:
    with pytest.raises(ms.ModelFileError, match=match):
        ms.StoredModel(VESSEL.name, VESSEL.beta, change(learned(3).cov))


def test_alpha_below_one_is_rejected() -> None:
    with pytest.raises(ms.ModelFileError, match=">= 1"):
        ms.StoredModel(VESSEL.name, VESSEL.beta, PRIOR_COV, 1, [[np.nan, 0.5, 1.0]])


def test_model_of_another_vessel_falls_back(tmp_path: Path, caplog) -> None:
    model = learned(4)
    ms.save_model(tmp_path, ms.StoredModel("tug", model.beta, model.cov, 4, model.alpha_history))
    fallback = ms.StoredModel.a_priori(VESSEL, PRIOR_COV)
    with caplog.at_level(logging.WARNING, logger="daemon.model_store"):
        assert ms.load_model(tmp_path, fallback) is fallback
    assert "vessel 'tug'" in caplog.records[0].getMessage()


def _writer(state_dir: str, first: int, ready) -> None:
    """Save versions first, first+1, ... forever; signal after the first save."""
    i = first
    while True:
        ms.save_model(Path(state_dir), learned(i))
        if i == first:
            ready.set()
        i += 1


def test_kill_9_never_leaves_a_broken_file(tmp_path: Path) -> None:
    """A forked writer saves in a loop and is SIGKILLed at a random moment, 150 times. The
    file must always parse, validate and be one whole version; some kills must have hit
    a write in progress (a temporary file left behind) or the test proves nothing."""
    ctx = multiprocessing.get_context("fork")
    rng = np.random.default_rng(9)
    ms.save_model(tmp_path, learned(0))
    interrupted, versions = 0, set()
    for k in range(150):
        ready = ctx.Event()
        proc = ctx.Process(target=_writer, args=(str(tmp_path), 1000 * (k + 1), ready))
        proc.start()
        assert ready.wait(10.0)
        ready_at = rng.uniform(0.0, 0.01)
        proc.join(ready_at)
        os.kill(proc.pid, signal.SIGKILL)
        proc.join()
        assert proc.exitcode == -signal.SIGKILL
        interrupted += any(p.name.endswith(".tmp") for p in tmp_path.iterdir())
        model = ms.read_model(tmp_path / ms.MODEL_FILE)
        assert consistent(model)
        versions.add(int(model.beta[PARAM_INDEX["fU"]]))
    assert interrupted >= 5
    assert len(versions) > 100
