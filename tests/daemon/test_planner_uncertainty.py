"""The daemon plans with the learned model's uncertainty (Algorithm 11): the config's free
parameters with the covariance of the model in force, and the plan says so."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from algorithms.model import N_PARAMS, PARAM_INDEX
from algorithms.scenario import load_scenario
from daemon.messages import ModelMessage, PlanMessage
from daemon.planner_service import PlanJob, compute_plan, learned_uncertainty, uncertainty_text
from daemon.schemas import decode, encode

ROOT = Path(__file__).resolve().parents[2]
A33, B3 = PARAM_INDEX["a33"], PARAM_INDEX["b3"]


def _model(cov: np.ndarray | None, std: np.ndarray) -> ModelMessage:
    return ModelMessage(0, tuple([0.1] * N_PARAMS), tuple(std), 2, (1.0, 1.0, 1.0),
                        () if cov is None else tuple(cov.ravel()))


def test_before_any_model_the_config_prior_is_planned_with():
    u = learned_uncertainty(None, {"b3": 0.05}, 2, 1.0)
    assert u.names == ("b3",)
    np.testing.assert_allclose(u.covariance, [[0.0025]])
    assert u.order == 2 and u.learning_rate_hz == 1.0


def test_the_learned_covariance_block_in_beta_order_with_its_correlation():
    cov = np.zeros((N_PARAMS, N_PARAMS))
    cov[A33, A33], cov[B3, B3] = 0.04, 1e-4
    cov[A33, B3] = cov[B3, A33] = -1e-3
    std = np.sqrt(np.diag(cov))
    u = learned_uncertainty(_model(cov, std), {"b3": 0.05, "a33": 0.5}, 2, 1.0)
    assert u.names == ("a33", "b3")
    np.testing.assert_allclose(u.covariance, [[0.04, -1e-3], [-1e-3, 1e-4]])
    diagonal = learned_uncertainty(_model(None, std), {"b3": 0.05, "a33": 0.5}, 2, 1.0)
    np.testing.assert_allclose(diagonal.covariance, np.diag([0.04, 1e-4]))


def test_a_free_parameter_the_model_holds_certain_is_not_uncertain():
    std = np.zeros(N_PARAMS)
    std[B3] = 0.02
    u = learned_uncertainty(_model(None, std), {"b3": 0.05, "a33": 0.5}, 2, 1.0)
    assert u.names == ("b3",)
    assert learned_uncertainty(_model(None, np.zeros(N_PARAMS)), {"b3": 0.05}, 2, 1.0) is None
    assert learned_uncertainty(None, {}, 2, 1.0) is None


def test_the_worker_plans_with_the_uncertainty_and_the_message_says_it():
    scenario = load_scenario(ROOT / "scenarios" / "eccbaw.toml")
    u = learned_uncertainty(None, {"b3": 0.01}, 2, 1.0)
    outcome = compute_plan(PlanJob(1, scenario, scenario.start, uncertainty=u))
    assert outcome.plan is not None, outcome.error
    assert len(outcome.end_sd) == 1
    message = PlanMessage(0, "eccbaw", "{}", 30.0, 0.05, 31.0, uncertain=("b3",),
                          uncertain_sd=(0.05,), end_sd=(0.024,), p_hit_known=0.031)
    assert uncertainty_text(message) == "; uncertain b3 sd 0.05 -> 0.024, Phit known-model 3.1%"
    assert decode(PlanMessage, encode(message)) == message  # zenoh's `plan`, the MCAP log
    assert uncertainty_text(PlanMessage(0, "eccbaw", "{}", 30.0, 0.05, 31.0)) == ""


def test_the_config_says_how_many_points_and_a_bad_count_is_one_line(tmp_path):
    from daemon.config import ConfigError, load_config

    example = (ROOT / "examples" / "usv.toml").read_text()
    assert load_config(ROOT / "examples" / "usv.toml").quadrature == 2
    bad = tmp_path / "usv.toml"
    bad.write_text(example.replace("quadrature = 2", "quadrature = 9"))
    try:
        load_config(bad)
    except ConfigError as exc:
        lines = [line for line in str(exc).splitlines() if "quadrature" in line]
        assert len(lines) == 1 and "0..8" in lines[0]
    else:
        raise AssertionError("quadrature = 9 was accepted")
