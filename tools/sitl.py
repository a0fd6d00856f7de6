"""Software in the loop: the true plant with its device twins, and the daemon flying missions.

:class:`SitlWorld` is the water and the hardware: the nonlinear plant of ``sim.plant``
(one run) stepping in real time scaled by ``speed``, the compass and positioning twins
writing their wire formats into pseudo-terminals from the plant's true pose, an SBUS
receiver twin carrying the pilot's sticks and switch, and a sysfs PWM tree whose pulses
(as the real output driver writes them) are the plant's throttle and azimuth.
:func:`sitl_config` writes a daemon configuration whose ports are those twins, with its
MAVLink and zenoh links on loopback ports of their own (:class:`SitlTelemetry`).
:class:`ScaledClock` is the daemon's clock at that speed; the twins' rates are scaled to
match, so every rate is its real one in simulated time.

:func:`fly` arms through the RC stick gesture once the planner is ready, switches to AUTO
with the RC switch, waits for the plan and the mission's end, collects what the daemon
published, and between missions puts the vessel back at the start (the crew carrying the
boat back).
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import json
import re
import shutil
import socket
import tempfile
import time
import tomllib
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from algorithms.allocation import applied_force
from algorithms.control import wrap_angle
from algorithms.model import ActuatorLimits, VesselModel, load_vessel
from algorithms.scenario import Scenario, load_scenario
from daemon.bus import Bus
from daemon.mavlink_streams import Origin
from daemon.messages import MissionResult, ModelMessage, PlanMessage
from drivers.actuators import ActuatorCalibration
from drivers.positioning import Baseline
from drivers.rc import RcConfig, SwitchPosition
from sim.plant import Plant, PlantState
from sim.twins.actuators import PwmSysfsTwin
from sim.twins.compass import CompassTruth, CompassTwin
from sim.twins.positioning import PositioningTwin
from sim.twins.rc import SbusTwin
from tools.progress import status

PLANT_DT = 0.02
COMPASS_HZ = 8.0
POSITIONING_HZ = 1.75
MISSION_TIMEOUT_S = 400.0
"""Simulated time a mission may take, planning included, before the harness gives up."""
WARM_UP_TIMEOUT_S = 300.0
"""Wall-clock time the planner worker may take to load (or compile) its kernels."""
HEADING_NOISE_DEG = 0.5
SITL_ORIGIN = Origin(63.43, 10.39)
"""Latitude and longitude of the SITL tank's origin (for GLOBAL_POSITION_INT)."""
RANGE_NOISE_M = 0.01
DEFAULT_PRIOR_STD = {"b3": 0.01}
"""The SITL daemon's ``[learning]`` free parameters unless ``usv sitl --learn`` gives them."""


class ScaledClock:
    """Monotonic time running ``speed`` times faster than the wall clock (from creation)."""

    def __init__(self, speed: float = 1.0) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be positive, got {speed}")
        self.speed = speed
        self._t0 = time.monotonic_ns()

    def now_ns(self) -> int:
        """Scaled monotonic time in ns."""
        return self._t0 + int((time.monotonic_ns() - self._t0) * self.speed)

    async def sleep_until(self, deadline_ns: int) -> None:
        """Sleep until the scaled clock reaches ``deadline_ns``."""
        delay = (deadline_ns - self.now_ns()) / 1e9 / self.speed
        if delay > 0:
            await asyncio.sleep(delay)

    async def sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` of scaled time."""
        await asyncio.sleep(seconds / self.speed)


def scenario_baseline(scenario: Scenario) -> Baseline:
    """Two pilots 2 m beyond the mission area's +Y edge, facing it, spanning it in X, but
    no wider than keeps every point of the scenario within 95% of their range."""
    pts = [scenario.start[:2], np.array(scenario.goal)]
    for poly in scenario.obstacles:
        pts += [np.array(c) for c in poly.exterior.coords]
    pts = np.array(pts)
    y = float(pts[:, 1].max()) + 2.0
    x0, x1 = float(pts[:, 0].min()), float(pts[:, 0].max())
    centre, reach = 0.5 * (x0 + x1), 0.95 * Baseline().max_range_m
    in_range = np.sqrt(np.maximum(reach**2 - (y - pts[:, 1]) ** 2, 0.0)) - abs(pts[:, 0] - centre)
    half = max(min(0.5 * (x1 - x0) + 1.5, float(in_range.min())), 0.5)
    a, b = (centre + half, y), (centre - half, y)
    return Baseline(ids=(1, 2), positions=(a, b), water_side="left")


def vessel_ref(scenario_path: Path) -> str:
    """The scenario file's ``vessel`` key as the daemon config should name it."""
    data = tomllib.loads(Path(scenario_path).read_text(encoding="utf-8"))
    ref = data.get("vessel", "icebreaker")
    candidate = Path(scenario_path).parent / ref
    return str(candidate.resolve()) if candidate.suffix == ".toml" else ref


class SitlWorld:
    """The plant and its twins; run :meth:`run` as a task."""

    def __init__(self, scenario: Scenario, limits: ActuatorLimits, workdir: Path,
                 clock: ScaledClock, *, seed: int = 0, vehicle_id: str = "sitl") -> None:
        self.scenario = scenario
        self.truth: VesselModel = replace(scenario.vessel, limits=limits)
        self.clock = clock
        self.workdir = Path(workdir)
        self.plant = Plant(self.truth, np.random.default_rng(seed), dt=PLANT_DT)
        self.state = PlantState.at(1, scenario.start)
        self.calibration = ActuatorCalibration.from_limits(limits)
        self.baseline = scenario_baseline(scenario)
        self.compass = CompassTwin(lambda: CompassTruth(float(self.pose_now()[2])),
                                   heading_noise_deg=HEADING_NOISE_DEG,
                                   link_path=self.workdir / "compass", seed=seed + 1)
        self.positioning = PositioningTwin(
            lambda: (float(self.pose_now()[0]), float(self.pose_now()[1])),
            baseline=self.baseline, range_noise_m=RANGE_NOISE_M, drop_probability=0.03,
            link_path=self.workdir / "positioning", seed=seed + 2)
        self.rc_config = RcConfig()
        self.rc = SbusTwin(self.workdir / "rc", self.rc_config)
        self.pwm = PwmSysfsTwin(self.workdir / "pwm", self.calibration)
        self.t = 0.0
        self._start_ns = clock.now_ns()
        self.track: list[tuple[float, float, float, float]] = []
        self.telemetry = SitlTelemetry.free(vehicle_id)

    async def run(self) -> None:
        """Step the plant and run the twins until cancelled."""
        self._start_ns = self.clock.now_ns()
        async with asyncio.TaskGroup() as group:
            for twin in (self.compass, self.positioning, self.rc, self.pwm):
                group.create_task(twin.run())
            group.create_task(self._step())

    def change_truth(self, beta: np.ndarray) -> None:
        """The true vessel's parameters become ``beta`` (a thruster swapped between missions,
        the thesis's 5.5 mission 3)."""
        self.truth = self.truth.with_beta(beta)
        self.plant.model = self.truth

    def teleport(self, pose: np.ndarray) -> None:
        """Put the vessel at ``pose``, at rest (carried back to the start)."""
        self.state = PlantState.at(1, pose)

    def force(self) -> np.ndarray:
        """The force the thruster applies as the PWM pulses command it (zero until both
        channels pulse)."""
        inputs = self.pwm.inputs()
        if inputs is None:
            return np.zeros((1, 2))
        thrust = inputs.throttle * float(self.truth.limits.thrust_max)
        return applied_force(np.array([thrust]), np.array([inputs.azimuth_rad]))

    def advance(self) -> None:
        """Step the plant up to the clock's time now."""
        now = (self.clock.now_ns() - self._start_ns) / 1e9
        while self.t + PLANT_DT <= now:
            self.plant.step(self.state, self.force())
            self.t += PLANT_DT

    def pose_now(self) -> np.ndarray:
        """The true pose at the clock's time now, as the sensors see it: the plant is
        advanced first, so a late event loop never hands the twins an old pose (it lagged
        the clock by up to 3.7 s at load 10 on 2 cores, and the fixes of that old truth,
        stamped now, were rejected)."""
        self.advance()
        return self.state.eta[0]

    async def _step(self) -> None:
        while True:
            self.compass.rate_hz = COMPASS_HZ * self.clock.speed  # the start-up sp=8 resets it
            self.positioning.rate_hz = POSITIONING_HZ * self.clock.speed
            self.advance()
            self.track.append((self.t, *map(float, self.state.eta[0])))
            await self.clock.sleep(PLANT_DT * 2)


def mavlink_system_id(vehicle_id: str) -> int:
    """The MAVLink system id of a vehicle id: its trailing number if that is in 1..255
    (``usv7`` -> 7, ``12`` -> 12), else 1."""
    digits = re.search(r"[0-9]+$", vehicle_id)
    number = int(digits.group()) if digits else 0
    return number if 1 <= number <= 255 else 1


@dataclass(frozen=True)
class SitlTelemetry:
    """Where a SITL daemon's links talk: MAVLink to a ground station listening on
    ``udpin:127.0.0.1:<mavlink_port>``, zenoh listening on ``tcp/127.0.0.1:<zenoh_port>``;
    the vehicle is ``usv/<vehicle_id>/...`` on zenoh and MAVLink system ``system_id``."""

    mavlink_port: int
    zenoh_port: int
    vehicle_id: str = "sitl"
    system_id: int = 1
    connect: tuple[str, ...] = ()
    """zenoh endpoints the daemon connects to (other vehicles', a router's)."""

    @classmethod
    def free(cls, vehicle_id: str = "sitl") -> SitlTelemetry:
        """Ports nobody uses now, so several SITL daemons run side by side."""
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp, socket.socket() as tcp:
            udp.bind(("127.0.0.1", 0))
            tcp.bind(("127.0.0.1", 0))
            return cls(udp.getsockname()[1], tcp.getsockname()[1], vehicle_id,
                       mavlink_system_id(vehicle_id))

    @property
    def zenoh_endpoint(self) -> str:
        """The daemon's zenoh endpoint (``usv gcs --connect`` it)."""
        return f"tcp/127.0.0.1:{self.zenoh_port}"


def sitl_config(world: SitlWorld, scenario_path: Path, out: Path, *,
                control_rate_hz: float = 10.0, extra: str = "",
                signing_key_file: Path | None = None,
                prior_std: dict[str, float] | None = None) -> Path:
    """Write the daemon's configuration for ``world`` into its work directory; its MAVLink
    and zenoh links talk on loopback at ``world.telemetry`` (signed with the key file's
    key if one is given). ``prior_std``: the ``[learning]`` free parameters and their a
    priori sds (default DEFAULT_PRIOR_STD); only when they are given does the planner plan
    with their uncertainty (``[learning] quadrature``)."""
    signing = ("" if signing_key_file is None
               else f'signing_key_file = "{Path(signing_key_file).resolve()}"')
    a, b = world.baseline.positions
    tm = world.telemetry
    prior = ", ".join(f"{n} = {sd!r}" for n, sd in (prior_std or DEFAULT_PRIOR_STD).items())
    text = f"""# Written by usv sitl: the daemon's devices are the SITL twins.
vessel = "{vessel_ref(scenario_path)}"
mission = "{Path(scenario_path).resolve()}"

[control]
rate_hz = {control_rate_hz}

[compass]
port = "{world.workdir / 'compass'}"
heading_sigma_deg = 1.0

[positioning]
port = "{world.workdir / 'positioning'}"
pilots = [[{a[0]}, {a[1]}], [{b[0]}, {b[1]}]]
water_side = "left"

[rc]
port = "{world.workdir / 'rc'}"
protocol = "sbus"

[actuators]
backend = "sysfs"
sysfs_root = "{world.workdir / 'pwm'}"

[learning]
prior_std = {{ {prior} }}
quadrature = {0 if prior_std is None else 2}

[paths]
state_dir = "{out / 'state'}"
log_dir = "{out / 'log'}"

[mavlink]
enabled = true
url = "udpout:127.0.0.1:{tm.mavlink_port}"
system_id = {tm.system_id}
{signing}

[mavlink.origin]
lat_deg = {SITL_ORIGIN.lat_deg}
lon_deg = {SITL_ORIGIN.lon_deg}

[zenoh]
enabled = true
vehicle_id = "{tm.vehicle_id}"
listen = ["{tm.zenoh_endpoint}"]
connect = {json.dumps(list(tm.connect))}
{extra}"""
    path = world.workdir / "usv.toml"
    path.write_text(text, encoding="utf-8")
    return path


WORKDIR_PREFIX = "usv-sitl-"
_OWNER_LOCK = "owner.lock"


def remove_stale_workdirs(root: Path | None = None) -> list[Path]:
    """Remove the ``usv-sitl-*`` work directories under ``root`` (the system temp dir)
    whose owner is gone (killed by SIGKILL before it could clean up); the ones removed.

    A running harness holds an exclusive flock on its directory's lock file, which the
    kernel releases when the process dies, so a lock that can be taken is a dead owner's.
    Directories without a lock file are another program's (or a running older one's):
    left alone."""
    removed = []
    for workdir in Path(root or tempfile.gettempdir()).glob(f"{WORKDIR_PREFIX}*"):
        try:
            with open(workdir / _OWNER_LOCK, "rb") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # no lock file, or its owner runs
            continue
        shutil.rmtree(workdir, ignore_errors=True)
        removed.append(workdir)
    return removed


@contextlib.contextmanager
def sitl_workdir() -> Iterator[Path]:
    """A fresh ``usv-sitl-*`` temporary directory, locked while in use and removed after;
    first removes those that killed harnesses left behind (:func:`remove_stale_workdirs`)."""
    remove_stale_workdirs()
    with tempfile.TemporaryDirectory(prefix=WORKDIR_PREFIX, ignore_cleanup_errors=True) as tmp:
        workdir = Path(tmp)
        with open(workdir / f".{_OWNER_LOCK}", "wb") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            Path(lock.name).rename(workdir / _OWNER_LOCK)  # appears already locked
            yield workdir


@contextlib.asynccontextmanager
async def sitl_daemon(scenario_path: Path, out: Path, *, speed: float, rate: float = 10.0,
                      seed: int = 0, extra: str = "", vehicle_id: str = "sitl",
                      stop: asyncio.Event | None = None, zenoh_connect: tuple[str, ...] = (),
                      signing_key_file: Path | None = None,
                      prior_std: dict[str, float] | None = None
                      ) -> AsyncIterator[tuple[SitlWorld, Bus]]:
    """The world and the daemon (in this process, on its bus) running; both stopped and the
    ptys closed on exit. ``extra`` is appended to the daemon's config; ``vehicle_id`` is
    the zenoh vehicle id (and gives the MAVLink system id, :func:`mavlink_system_id`).
    ``stop`` is the daemon's stop event, which it also sets on SIGTERM and SIGINT (watch it
    to end early). ``zenoh_connect``: endpoints its zenoh session connects to (a fleet's).
    ``signing_key_file``: the MAVLink link signs with this key and drops unsigned input.
    ``prior_std``: the daemon's free parameters and their a priori sds (``sitl_config``)."""
    from daemon.app import declare_topics, run_daemon  # the daemon runs on the SITL's bus
    from daemon.config import load_config

    scenario = load_scenario(scenario_path)
    limits = load_vessel(vessel_ref(scenario_path)).limits
    clock = ScaledClock(speed)
    bus = Bus(clock)
    declare_topics(bus)
    with sitl_workdir() as tmp:
        world = SitlWorld(scenario, limits, tmp, clock, seed=seed, vehicle_id=vehicle_id)
        world.telemetry = replace(world.telemetry, connect=tuple(zenoh_connect))
        config = load_config(sitl_config(world, scenario_path, Path(out).resolve(),
                                         control_rate_hz=rate, extra=extra,
                                         signing_key_file=signing_key_file,
                                         prior_std=prior_std))
        stop = stop or asyncio.Event()
        world_task = asyncio.create_task(world.run())
        daemon = asyncio.create_task(run_daemon(config, bus, stop))
        try:
            yield world, bus
        finally:
            stop.set()
            await daemon
            world_task.cancel()
            await asyncio.gather(world_task, return_exceptions=True)
            for device in (world.positioning.device, world.compass.device, world.rc.device):
                device.unplug()


@dataclass
class MissionSummary:
    """What one SITL mission did, from the daemon's messages and the plant's truth."""

    mission: int
    plan: PlanMessage | None
    result: MissionResult | None
    model: ModelMessage | None
    true_distance: float
    track: list[tuple[float, float, float, float]] = field(default_factory=list)
    """The true (t, X, Y, psi) from the switch to AUTO to the end of this mission."""
    prior: ModelMessage | None = None
    """The model in force when the mission was planned (``model`` is the one after it)."""
    truth: np.ndarray | None = None
    """The true parameter vector the plant flew this mission with."""


class HarnessTimeoutError(TimeoutError):
    """The harness waited in vain for the daemon (the message names what for)."""


async def wait_for(condition, clock: ScaledClock, timeout_s: float, what: str) -> None:
    """Poll ``condition`` until true; HarnessTimeoutError naming ``what`` after
    ``timeout_s`` of simulated time."""
    deadline = clock.now_ns() + timeout_s * 1e9
    while not condition():
        if clock.now_ns() > deadline:
            raise HarnessTimeoutError(f"SITL: timed out after {timeout_s:g} s waiting for {what}")
        await asyncio.sleep(0.01)


CARRY_TOLERANCE = (0.3, 0.1)
"""How close (m, rad) the state estimate must come to the true pose after a carry."""


def estimate_agrees(world: SitlWorld, bus: Bus) -> bool:
    """The control-rate state estimate is within CARRY_TOLERANCE of the plant's true pose."""
    pose = np.array(bus["state"].latest.value.pose)
    true = world.state.eta[0]
    turned = float(wrap_angle(pose[2] - true[2]))
    return bool(np.hypot(*(pose[:2] - true[:2])) < CARRY_TOLERANCE[0]
                and abs(turned) < CARRY_TOLERANCE[1])


async def carry_to_start(world: SitlWorld, bus: Bus, timeout_s: float = 30.0) -> None:
    """Put the vessel back at the start, as the crew carries it, and wait until the estimator
    has found it there. Set down at rest, the vessel drifts and turns under the process
    noise while the estimator re-initialises (about 3 s of rejected fixes), so the estimate
    is compared with where the vessel is, not with the start it has left meanwhile."""
    world.teleport(world.scenario.start)
    await wait_for(lambda: estimate_agrees(world, bus), world.clock, timeout_s,
                   "the estimate of the vessel carried back to the start")


async def arm(world: SitlWorld, bus: Bus) -> None:
    """Once the planner is ready (AUTO is refused until then), the RC stick gesture: switch
    at HOLD, throttle centred, azimuth full right."""

    def planner_ready() -> bool:
        readiness = bus["planner_readiness"].latest
        return readiness is not None and readiness.value.ready

    await wait_for(planner_ready, world.clock, WARM_UP_TIMEOUT_S * world.clock.speed,
                   "the planner to load its compiled kernels")
    world.rc.set(switch=SwitchPosition.LOW, throttle=0.0, azimuth=1.0)
    await wait_for(lambda: bus["mode"].latest is not None and bus["mode"].latest.value.armed,
                   world.clock, 10.0, "arming")
    world.rc.set(azimuth=0.0)


async def _planning_status(bus: Bus, mission: int) -> None:
    """A status line on a terminal until the mission's plan (or its failure) arrives."""
    arrived = [bus[name].subscribe(1) for name in ("plan", "plan_failure")]
    waits = [asyncio.create_task(sub.get()) for sub in arrived]
    try:
        with status(f"mission {mission}: waiting for the planner"):
            await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in waits:
            task.cancel()
        for sub in arrived:
            sub.close()


class MissionFailedError(RuntimeError):
    """A mission the daemon gave up before flying it (the planner's reason)."""

    def __init__(self, mission: int, reason: str) -> None:
        super().__init__(f"mission {mission}: {reason}")
        self.mission, self.reason = mission, reason


async def fly(world: SitlWorld, bus: Bus, missions: int,
              on_end: Callable[[MissionSummary], None] | None = None,
              first_number: int = 1,
              before: Callable[[int], None] | None = None) -> list[MissionSummary]:
    """Fly ``missions`` missions to the scenario's goal, numbered from ``first_number``; a
    summary of each, also handed to ``on_end`` as each mission ends (then only that one has
    its track, so a long run does not keep every mission's); ``before`` is called with each
    mission's number in this run (1, 2, ...) before it starts (e.g. to change the truth).
    MissionFailedError as soon as the daemon reports that it could not plan one (it holds
    then: nothing more would happen)."""
    clock = world.clock
    await wait_for(lambda: bus["state"].latest is not None, clock, 30.0, "a state estimate")
    await arm(world, bus)
    summaries = []
    for k in range(first_number, first_number + missions):
        if k > first_number:
            await carry_to_start(world, bus)
        if before is not None:
            before(k - first_number + 1)
        prior = bus["model"].latest
        world.track.clear()  # this mission's from here: kept whole, a soak's grew 1 MB a minute
        results = bus["mission_result"].subscribe(4)
        failures = bus["plan_failure"].subscribe(4)
        plans = bus["plan"].subscribe(4)
        models = bus["model"].subscribe(4)
        world.rc.set(switch=SwitchPosition.HIGH)
        ended = [asyncio.create_task(sub.get()) for sub in (results, failures)]
        planning = asyncio.create_task(_planning_status(bus, k))
        done, _ = await asyncio.wait(ended, timeout=MISSION_TIMEOUT_S / clock.speed,
                                     return_when=asyncio.FIRST_COMPLETED)
        for task in (*ended, planning):
            task.cancel()
        await asyncio.gather(planning, return_exceptions=True)
        if ended[1] in done:
            world.rc.set(switch=SwitchPosition.LOW)
            raise MissionFailedError(k, f"the planner failed: {ended[1].result().value.reason}")
        if not done:
            raise HarnessTimeoutError(
                f"SITL: mission {k} did not end within {MISSION_TIMEOUT_S:g} s")
        result = ended[0].result().value
        plan_item = plans.get_nowait()
        plan = plan_item.value if plan_item else None
        model = None
        with contextlib.suppress(TimeoutError):
            model = (await asyncio.wait_for(models.get(), timeout=30.0 / clock.speed)).value
        world.rc.set(switch=SwitchPosition.LOW)
        goal = np.array(world.scenario.goal)
        true_distance = float(np.hypot(*(world.state.eta[0, :2] - goal)))
        summary = MissionSummary(k, plan, result, model, true_distance, list(world.track),
                                 None if prior is None else prior.value,
                                 world.truth.beta.copy())
        if on_end is not None:
            on_end(summary)
            summary = replace(summary, track=[])  # on_end had it: a soak keeps no tracks
        summaries.append(summary)
        for sub in (results, failures, plans, models):
            sub.close()
        await wait_for(lambda: bus["mode"].latest.value.mode.value != "AUTO", clock, 10.0,
                       "HOLD after the mission")
    return summaries
