"""The vessel's dynamic model: parameter vector beta, a, b, f(psi) and noise (thesis 3.2, 4.1.1).

The planner, the controller and the learner all use the linear model of (4.2), the
linearisation of (3.4) around nu = 0:

    nu_dot = a nu + b tau + f(psi) + w_nu,   nu = [u, v, r],  tau = [tau_x, tau_y]

with the ten parameters beta = [a11, b1, a22, a23, b2, a32, a33, b3, fU, fV] (4.4):

    a = [[a11, 0, 0], [0, a22, a23], [0, a32, a33]]     b = [[b1, 0], [0, b2], [0, b3]]
    f(psi) = [fU cos psi + fV sin psi, -fU sin psi + fV cos psi, 0]   (global force, body frame)

The true plant in `sim/` adds the Coriolis and quadratic-drag terms of (3.3); their
coefficients live in the vessel file's `[plant]` table (see `vessels/icebreaker.toml`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path

import numpy as np

from algorithms.toml_file import check_keys, parse_toml, read_toml

PARAM_NAMES: tuple[str, ...] = ("a11", "b1", "a22", "a23", "b2", "a32", "a33", "b3", "fU", "fV")
"""Order of the parameter vector beta (thesis 4.4)."""

TABLES = ("name", "parameters", "noise", "plant", "limits", "control")
"""The top-level keys of a vessel file."""
NOISE_KEYS = ("process_variance", "process_sample_rate_hz", "sensor_variance")
LIMIT_KEYS = ("thrust_max", "azimuth_max_deg", "azimuth_rate_deg_s")

N_PARAMS = len(PARAM_NAMES)
PARAM_INDEX: dict[str, int] = {name: i for i, name in enumerate(PARAM_NAMES)}


class ModelError(ValueError):
    """A vessel file or parameter vector that cannot describe a vessel."""


@dataclass(frozen=True)
class PlantTerms:
    """Nonlinear terms of the true plant (3.3)-(3.5), per unit mass, zero at the linear model.

    m11, m22, m33 are the mass and inertia that scale the Coriolis terms of C(nu); du2, dv2,
    dvr, drv, dr2 are the quadratic drag coefficients of D(nu) divided by the matching mass.
    Their linearisation at nu = 0 vanishes, so the plant's linearisation at rest is the
    parameter vector's linear model.
    """

    m11: float = 1.0
    m22: float = 1.0
    m33: float = 1.0
    du2: float = 0.0
    dv2: float = 0.0
    dvr: float = 0.0
    drv: float = 0.0
    dr2: float = 0.0
    coriolis: bool = False


@dataclass(frozen=True)
class ActuatorLimits:
    """Limits of the azimuthing thruster: thrust magnitude (model units) and servo slew."""

    thrust_max: float = np.inf
    azimuth_max_rad: float = np.pi
    azimuth_rate_rad_s: float = np.deg2rad(95.0)

    def __post_init__(self) -> None:
        # NaN fails every comparison, so each check is written to reject it
        if not self.thrust_max > 0:
            raise ModelError(f"[limits] thrust_max must be positive, got {self.thrust_max}")
        if not 0 < self.azimuth_max_rad <= np.pi + 1e-12:
            raise ModelError("[limits] azimuth_max_deg must be in (0, 180], got "
                             f"{np.degrees(self.azimuth_max_rad):g}")
        if not self.azimuth_rate_rad_s > 0:
            raise ModelError("[limits] azimuth_rate_deg_s must be positive, got "
                             f"{np.degrees(self.azimuth_rate_rad_s):g}")


@dataclass(frozen=True)
class ControlWeights:
    """LQR weights of A.5-A.7: state costs with and without position feedback, input cost;
    and the exceedance target by which each maneuver scales its input cost
    (``control.scaled_gain``)."""

    q_position: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 2.0, 1.0)
    q_velocity: tuple[float, ...] = (2.0, 2.0, 2.0)
    r: tuple[float, ...] = (0.05, 0.05)
    exceedance: float = 0.05

    def __post_init__(self) -> None:
        for name, size in (("q_position", 6), ("q_velocity", 3), ("r", 2)):
            value = tuple(float(x) for x in getattr(self, name))
            if len(value) != size or min(value) < 0:
                raise ModelError(f"[control] {name} must be {size} non-negative numbers")
            object.__setattr__(self, name, value)
        if min(self.r) <= 0:
            raise ModelError("[control] r must be positive")
        object.__setattr__(self, "exceedance", float(self.exceedance))
        if not 0.0 < self.exceedance <= 1.0:
            raise ModelError(f"[control] exceedance must be in (0, 1], got {self.exceedance:g}")


@dataclass(frozen=True)
class VesselModel:
    """A vessel: its parameter vector, its noise models, its plant terms and its limits.

    ``W_nu`` is the continuous-time intensity of the process noise w_nu (units of
    acceleration^2 per Hz), ``W_s`` the acceleration-measurement noise of A.4.
    """

    name: str
    beta: np.ndarray
    W_nu: np.ndarray
    W_s: np.ndarray
    plant: PlantTerms = field(default_factory=PlantTerms)
    limits: ActuatorLimits = field(default_factory=ActuatorLimits)
    control: ControlWeights = field(default_factory=ControlWeights)

    def __post_init__(self) -> None:
        beta = np.asarray(self.beta, dtype=float)
        if beta.shape != (N_PARAMS,) or not np.all(np.isfinite(beta)):
            raise ModelError(f"beta must be {N_PARAMS} finite numbers {PARAM_NAMES}, got {beta}")
        if beta[PARAM_INDEX["b1"]] == 0.0 or beta[PARAM_INDEX["b3"]] == 0.0:
            raise ModelError("b1 and b3 must be non-zero: surge and yaw must respond to thrust")
        object.__setattr__(self, "beta", beta)
        for name in ("W_nu", "W_s"):
            W = np.asarray(getattr(self, name), dtype=float)
            if W.shape != (3, 3) or not np.allclose(W, W.T):
                raise ModelError(f"{name} must be a symmetric 3x3 matrix")
            if np.min(np.linalg.eigvalsh(W)) < 0.0:
                raise ModelError(f"{name} must be positive semi-definite")
            object.__setattr__(self, name, W)

    @property
    def a(self) -> np.ndarray:
        """State matrix a of the linear model (3.6), from beta."""
        return a_matrix(self.beta)

    @property
    def b(self) -> np.ndarray:
        """Input matrix b (3x2) of the azimuthing-thruster vessel, from beta."""
        return b_matrix(self.beta)

    def f_body(self, psi: float | np.ndarray) -> np.ndarray:
        """Mean environmental force in the body frame at heading psi (4.6)."""
        return f_body(self.beta, psi)

    def with_beta(self, beta: np.ndarray) -> VesselModel:
        """The same vessel with another parameter vector."""
        return replace(self, beta=np.asarray(beta, dtype=float))

    def with_noise_scale(self, scale: float) -> VesselModel:
        """The same vessel with its process noise intensity multiplied by ``scale``."""
        if scale < 0.0 or not np.isfinite(scale):
            raise ModelError(f"noise scale must be a finite number >= 0, got {scale}")
        return replace(self, W_nu=self.W_nu * scale)

    def param(self, name: str) -> float:
        """One parameter of beta by its thesis name."""
        return float(self.beta[PARAM_INDEX[name]])


def a_matrix(beta: np.ndarray) -> np.ndarray:
    """a of (4.2): [[a11, 0, 0], [0, a22, a23], [0, a32, a33]]."""
    a11, _, a22, a23, _, a32, a33, _, _, _ = beta
    return np.array([[a11, 0.0, 0.0], [0.0, a22, a23], [0.0, a32, a33]])


def b_matrix(beta: np.ndarray) -> np.ndarray:
    """b of (4.2) for inputs (tau_x, tau_y): [[b1, 0], [0, b2], [0, b3]]."""
    _, b1, _, _, b2, _, _, b3, _, _ = beta
    return np.array([[b1, 0.0], [0.0, b2], [0.0, b3]])


def f_body(beta: np.ndarray, psi: float | np.ndarray) -> np.ndarray:
    """The global mean force (fU, fV) rotated into the body frame, J(psi)^T [fU, fV, 0] (4.6).

    For an array of headings the result has shape (..., 3).
    """
    fU, fV = beta[8], beta[9]
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([fU * c + fV * s, -fU * s + fV * c, np.zeros_like(c)], axis=-1)


def rotation(psi: float) -> np.ndarray:
    """J(psi) of (3.10): body velocities to global rates."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _matrix3(table: dict, key: str, where: str) -> np.ndarray:
    """A 3x3 matrix from a vessel-file value: either three diagonal entries or nine rows."""
    if key not in table:
        raise ModelError(f"{where}: missing key '{key}'")
    value = np.asarray(table[key], dtype=float)
    if value.shape == (3,):
        return np.diag(value)
    if value.shape == (3, 3):
        return value
    raise ModelError(f"{where}: '{key}' must be 3 diagonal entries or a 3x3 matrix")


def vessel_from_dict(data: dict, where: str = "vessel") -> VesselModel:
    """Build a vessel from the parsed contents of a vessel file, validating every key."""
    check_keys(data, TABLES, where, ModelError)
    for table, keys in (("parameters", PARAM_NAMES), ("noise", NOISE_KEYS),
                        ("plant", [f.name for f in fields(PlantTerms)]), ("limits", LIMIT_KEYS),
                        ("control", [f.name for f in fields(ControlWeights)])):
        if not isinstance(data.get(table, {}), dict):
            raise ModelError(f"{where}: '{table}' must be a table [{table}]")
        check_keys(data.get(table, {}), keys, where, ModelError, table)
    try:
        params = data["parameters"]
    except KeyError:
        raise ModelError(f"{where}: missing table [parameters]") from None
    missing = [name for name in PARAM_NAMES if name not in params]
    if missing:
        raise ModelError(f"{where}: [parameters] is missing {', '.join(missing)}")
    try:
        beta = np.array([float(params[name]) for name in PARAM_NAMES])
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{where}: [parameters] values must be numbers ({exc})") from None
    noise = data.get("noise")
    if noise is None:
        raise ModelError(f"{where}: missing table [noise]")
    W_meas = _matrix3(noise, "process_variance", f"{where} [noise]")
    sample_hz = float(noise.get("process_sample_rate_hz", 0.0))
    if sample_hz <= 0.0:
        raise ModelError(f"{where} [noise]: 'process_sample_rate_hz' must be > 0")
    W_s = _matrix3(noise, "sensor_variance", f"{where} [noise]")
    plant = PlantTerms(**data.get("plant", {}))
    lim = data.get("limits", {})
    try:
        limits = ActuatorLimits(
            thrust_max=float(lim.get("thrust_max", np.inf)),
            azimuth_max_rad=np.deg2rad(float(lim.get("azimuth_max_deg", 180.0))),
            azimuth_rate_rad_s=np.deg2rad(float(lim.get("azimuth_rate_deg_s", 95.0))),
        )
    except ModelError as exc:
        raise ModelError(f"{where} {exc}") from None
    ctl = data.get("control", {})
    return VesselModel(
        name=str(data.get("name", where)),
        control=ControlWeights(**ctl),
        beta=beta,
        W_nu=W_meas / sample_hz,
        W_s=W_s,
        plant=plant,
        limits=limits,
    )


def load_vessel(path_or_name: str | Path = "icebreaker") -> VesselModel:
    """Read a vessel file (TOML); a bare name picks a vessel shipped in ``algorithms/vessels``."""
    path = Path(path_or_name)
    if path.suffix != ".toml" and not path.exists():
        resource = resources.files("algorithms") / "vessels" / f"{path_or_name}.toml"
        if not resource.is_file():
            raise ModelError(f"no vessel file '{path_or_name}' and no built-in vessel by that name")
        where = f"vessel '{path_or_name}'"
        data = parse_toml(resource.read_text(), where, ModelError)
    else:
        where = str(path)
        data = read_toml(path, "vessel", ModelError)
    try:
        return vessel_from_dict(data, where)
    except TypeError as exc:
        raise ModelError(f"{where}: {exc}") from None
