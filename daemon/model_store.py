"""The learned model between missions: beta_hat, its covariance, mission count and alpha history.

One JSON file (``learned_model.json``) under the state directory, indented so a person can
read it. It is written atomically: a temporary file in the same directory is written,
flushed and fsynced, renamed over the old file, and the directory is fsynced, so a power
cut or kill -9 leaves either the old or the new file. Reading validates every field; a
missing or damaged file gives the vessel's a priori model and one warning line.

The daemon is the only writer; a save removes temporary files that earlier killed writers
left behind.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from algorithms.learning import CHANNELS
from algorithms.model import N_PARAMS, PARAM_INDEX, PARAM_NAMES, VesselModel
from daemon.atomic_file import write_atomically

MODEL_FILE = "learned_model.json"
FORMAT = "usv-learned-model"
VERSION = 1

log = logging.getLogger(__name__)


class ModelFileError(ValueError):
    """A model file that does not describe a learned model for this vessel."""


@dataclass(frozen=True, eq=False)
class StoredModel:
    """What persists between missions.

    ``beta`` (10,) and ``cov`` (10, 10) are the estimate for the next mission (after the
    posterior adjustment of 4.5.2); ``alpha_history`` (missions, 3) holds alpha per channel
    (surge, sway, yaw) of each mission, NaN where a channel had no free parameter.
    """

    vessel: str
    beta: np.ndarray
    cov: np.ndarray
    missions: int = 0
    alpha_history: np.ndarray = field(default_factory=lambda: np.zeros((0, len(CHANNELS))))

    def __post_init__(self) -> None:
        beta = np.array(self.beta, dtype=float)
        cov = np.array(self.cov, dtype=float)
        alpha = np.array(self.alpha_history, dtype=float).reshape(-1, len(CHANNELS))
        if beta.shape != (N_PARAMS,) or not np.all(np.isfinite(beta)):
            raise ModelFileError(f"beta must be {N_PARAMS} finite numbers")
        if beta[PARAM_INDEX["b1"]] == 0.0 or beta[PARAM_INDEX["b3"]] == 0.0:
            raise ModelFileError("b1 and b3 must be non-zero")
        if cov.shape != (N_PARAMS, N_PARAMS) or not np.all(np.isfinite(cov)):
            raise ModelFileError(f"covariance must be a finite {N_PARAMS}x{N_PARAMS} matrix")
        scale = max(float(np.max(np.abs(cov))), np.finfo(float).tiny)
        if not np.allclose(cov, cov.T, rtol=0.0, atol=1e-12 * scale):
            raise ModelFileError("covariance is not symmetric")
        if np.min(np.linalg.eigvalsh(0.5 * (cov + cov.T))) < -1e-9 * scale:
            raise ModelFileError("covariance is not positive semi-definite")
        if not isinstance(self.missions, int) or self.missions < 0:
            raise ModelFileError("missions must be a whole number >= 0")
        if alpha.shape[0] != self.missions:
            raise ModelFileError(
                f"alpha history has {alpha.shape[0]} missions, the count says {self.missions}"
            )
        if np.any(alpha[~np.isnan(alpha)] < 1.0):
            raise ModelFileError("alpha values must be >= 1 (4.118) or null")
        for name, value in (("beta", beta), ("cov", cov), ("alpha_history", alpha)):
            value.flags.writeable = False
            object.__setattr__(self, name, value)

    @property
    def std(self) -> np.ndarray:
        """Standard deviation of each parameter."""
        return np.sqrt(np.clip(np.diag(self.cov), 0.0, None))

    @staticmethod
    def a_priori(vessel: VesselModel, cov: np.ndarray) -> StoredModel:
        """The vessel file's beta with an a priori covariance, before any mission."""
        return StoredModel(vessel=vessel.name, beta=vessel.beta, cov=cov)

    def after_mission(self, beta: np.ndarray, cov: np.ndarray, alpha: np.ndarray) -> StoredModel:
        """The model after one more mission with posterior ``beta``, ``cov`` and ``alpha``."""
        return StoredModel(
            vessel=self.vessel,
            beta=beta,
            cov=cov,
            missions=self.missions + 1,
            alpha_history=np.vstack([self.alpha_history, np.reshape(alpha, (1, -1))]),
        )


def _field(key: str, value: object) -> str:
    """One top-level entry; a list of rows is written one row per line."""
    if isinstance(value, list) and value and isinstance(value[0], list):
        rows = ",\n".join(f"    {json.dumps(row)}" for row in value)
        return f'  "{key}": [\n{rows}\n  ]'
    if isinstance(value, list):
        return f'  "{key}": {json.dumps(value)}'
    text = json.dumps(value, indent=2).replace("\n", "\n  ")
    return f'  "{key}": {text}'


def _to_json(model: StoredModel) -> str:
    def number(x: float) -> float | None:
        return None if math.isnan(x) else float(x)

    document = {
        "format": FORMAT,
        "version": VERSION,
        "vessel": model.vessel,
        "missions": model.missions,
        "parameters": list(PARAM_NAMES),
        "beta": {name: float(x) for name, x in zip(PARAM_NAMES, model.beta, strict=True)},
        "std": {name: float(x) for name, x in zip(PARAM_NAMES, model.std, strict=True)},
        "covariance": [[float(x) for x in row] for row in model.cov],
        "channels": list(CHANNELS),
        "alpha_history": [[number(x) for x in row] for row in model.alpha_history],
    }
    return "{\n" + ",\n".join(_field(k, v) for k, v in document.items()) + "\n}\n"


def _reject_constant(name: str) -> None:
    raise ModelFileError(f"'{name}' is not a number this file may hold")


def _from_json(text: str) -> StoredModel:
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ModelFileError(f"not a '{FORMAT}' file")
    if doc.get("version") != VERSION:
        raise ModelFileError(f"version {doc.get('version')!r}, this program reads {VERSION}")
    if doc.get("parameters") != list(PARAM_NAMES) or doc.get("channels") != list(CHANNELS):
        raise ModelFileError("parameter or channel order differs from this program's")
    try:
        beta_doc = doc["beta"]
        if set(beta_doc) != set(PARAM_NAMES):
            raise ModelFileError("beta must name exactly the ten parameters")
        alpha = [[np.nan if x is None else x for x in row] for row in doc["alpha_history"]]
        model = StoredModel(
            vessel=doc["vessel"],
            beta=np.array([beta_doc[name] for name in PARAM_NAMES], dtype=float),
            cov=np.array(doc["covariance"], dtype=float),
            missions=doc["missions"],
            alpha_history=np.array(alpha, dtype=float).reshape(-1, len(CHANNELS)),
        )
    except KeyError as exc:
        raise ModelFileError(f"missing key {exc}") from None
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ModelFileError):
            raise
        raise ModelFileError(f"malformed value ({exc})") from None
    if not isinstance(model.vessel, str):
        raise ModelFileError("vessel must be a name")
    std = doc.get("std")
    if not isinstance(std, dict) or set(std) != set(PARAM_NAMES) or not np.allclose(
        [std[name] for name in PARAM_NAMES], model.std, rtol=1e-9, atol=0.0
    ):
        raise ModelFileError("std does not match the covariance's diagonal")
    return model


def save_model(state_dir: Path, model: StoredModel) -> Path:
    """Write ``model`` atomically to ``state_dir/learned_model.json``; returns the path."""
    state_dir = Path(state_dir)
    state_dir.mkdir(parents=True, exist_ok=True)
    path = state_dir / MODEL_FILE
    for stale in state_dir.glob(f".{MODEL_FILE}.*.tmp"):
        stale.unlink(missing_ok=True)
    write_atomically(path, _to_json(model))
    return path


def read_model(path: Path) -> StoredModel:
    """Parse and validate one model file; raises ``ModelFileError`` or ``OSError``."""
    return _from_json(Path(path).read_text(encoding="utf-8"))


def load_model(state_dir: Path, fallback: StoredModel) -> StoredModel:
    """The stored model, or ``fallback`` (the a priori model) with one warning if the file
    is missing, damaged, or for another vessel."""
    path = Path(state_dir) / MODEL_FILE
    try:
        model = read_model(path)
    except FileNotFoundError:
        log.warning("no learned model at %s; using the a priori model", path)
        return fallback
    except (OSError, UnicodeDecodeError, ModelFileError) as exc:
        log.warning("learned model %s is unusable (%s); using the a priori model", path, exc)
        return fallback
    if model.vessel != fallback.vessel:
        log.warning(
            "learned model %s is for vessel '%s', not '%s'; using the a priori model",
            path, model.vessel, fallback.vessel,
        )
        return fallback
    return model
