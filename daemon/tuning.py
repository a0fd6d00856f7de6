"""The tunable parameters in force: what the config seeds and what each one changes.

``daemon.parameters`` names the parameters and persists them; this module says where
the daemon uses them. The config seeds them (failsafe timeouts from their config keys, the
nominal speeds and trim duration from the config's mission, the LQR weights from the
vessel file, the learner's a priori standard deviations from ``[learning.prior_std]``), and
a ground station's value, once set, wins. When each takes effect:

* ``PLANNING``: NOM_U, NOM_R_DEG, TRIM_DUR, PLAN_CW and the LQR weights shape the next plan
  and its controllers (and the learner's redesign of them); they cannot change while a
  mission runs, so a plan and its controllers always come from one set of values.
* ``LIVE``: FS_CMP_TMO and FS_POS_TMO are read by the failsafes every control period,
  FS_PLAN_TMO by the planner service for every request, PLAN_STALE_M and PLAN_STALE_DEG
  by the control loop as each plan arrives (``daemon.control_loop``, the stale start).
* ``AT_START``: FS_RC_TMO is the RC receiver's timeout (the driver reads it when it starts)
  and LRN_SD_* shape only the a priori model (the learned model carries its own
  covariance); they are shown, but changed in the config, not from the ground.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from algorithms.model import PARAM_NAMES, ControlWeights, VesselModel
from algorithms.scenario import Scenario
from daemon.parameters import ParameterStore

if TYPE_CHECKING:  # the workers import this module: not the config's links (memory)
    from daemon.config import DaemonConfig

LQR = tuple(f"LQR_{group}{k}" for group, n in (("QP", 6), ("QV", 3), ("R", 2))
            for k in range(1, n + 1))
PLANNING = frozenset({"NOM_U", "NOM_R_DEG", "TRIM_DUR", "PLAN_CW", *LQR})
LIVE = frozenset({"FS_CMP_TMO", "FS_POS_TMO", "FS_PLAN_TMO", "PLAN_STALE_M", "PLAN_STALE_DEG"})
AT_START = frozenset({"FS_RC_TMO", *(f"LRN_SD_{name.upper()}" for name in PARAM_NAMES)})


def config_defaults(config: DaemonConfig) -> dict[str, float]:
    """The parameter values the configuration implies."""
    weights = config.vessel.control
    values = {
        "FS_CMP_TMO": config.compass.stale_s,
        "FS_POS_TMO": config.positioning.stale_s,
        "FS_RC_TMO": config.rc.config.timeout_s,
        **{f"LRN_SD_{name.upper()}": config.prior_std.get(name, 0.0) for name in PARAM_NAMES},
        **dict(zip(LQR, (*weights.q_position, *weights.q_velocity, *weights.r), strict=True)),
    }
    if config.mission is not None:
        values.update(NOM_U=config.mission.U, NOM_R_DEG=math.degrees(config.mission.R),
                      TRIM_DUR=config.mission.trim_duration)
    return values


def control_weights(values: dict[str, float]) -> ControlWeights:
    """The LQR weights of these parameter values (ModelError if an input weight is 0)."""
    qp, qv, r = LQR[:6], LQR[6:9], LQR[9:]
    return ControlWeights(tuple(values[n] for n in qp), tuple(values[n] for n in qv),
                          tuple(values[n] for n in r))


def tuned_vessel(vessel: VesselModel, params: ParameterStore) -> VesselModel:
    """``vessel`` with the LQR weights in force (its exceedance target kept)."""
    weights = control_weights(params.values())
    return replace(vessel, control=replace(weights, exceedance=vessel.control.exceedance))


def planning_base(base: Scenario | None, vessel: VesselModel,
                  params: ParameterStore) -> Scenario:
    """The planning problem's fixed part: nominal speeds and trim duration in force (the
    goal and obstacles come with the mission)."""
    return Scenario(
        name=base.name if base is not None else "ground mission", vessel=vessel,
        start=base.start if base is not None else np.zeros(3), goal=(0.0, 0.0),
        goal_tolerance=1.0, U=params["NOM_U"], R=math.radians(params["NOM_R_DEG"]),
        trim_duration=params["TRIM_DUR"], obstacles=())
