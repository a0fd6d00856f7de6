"""Ground commands answered by the daemon's own machinery: the one task that acts on them.

Every command of ``daemon.vehicle_commands`` that a link (MAVLink, zenoh) hands over is
answered once, through the same rules the RC obeys, so no ground command can bypass them:

* Arm / disarm: ``ModeManager.command_arm`` (arming only in HOLD with no failsafe in force;
  with the RC switch in MANUAL the mode is MANUAL, so arming is refused).
* SetMode: ``ModeManager.command_mode`` (MANUAL only from the RC; nothing while the RC is
  in MANUAL; AUTO refused without a mission or disarmed, since the mode manager would
  refuse it one period later anyway).
* SetMission, ClearMission: accepted unless a mission runs (AUTO): the plan being flown and its
  controllers were made for the current mission, so a new one waits until the vehicle is
  in HOLD; the link publishes the accepted mission.
* StartMission: AUTO as above; the control loop requests the plan as it enters AUTO.
  Replan: the control loop plans again from the current state (AUTO only). Both are
  answered when the planner publishes the plan of that request (correlated by the
  request id the control loop published) or refused with its failure, with a newer
  request superseding it, or when the vehicle leaves AUTO first.
* SetParameter: the value is checked against its bounds and when it may change
  (``daemon.tuning``); on accept the link stores it and the daemon reads it from the store
  where it is used.

The mode manager belongs to the control loop, which a crash replaces: ``control`` returns
the one running now (None while it restarts, and then every command is refused).
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable

from algorithms.model import ModelError
from daemon.bus import Bus, Subscription
from daemon.control_loop import ControlLoop
from daemon.messages import Mode
from daemon.parameters import ParameterError, ParameterStore
from daemon.tuning import AT_START, LQR, PLANNING, control_weights
from daemon.vehicle_commands import (
    Arm,
    ClearMission,
    CommandChannel,
    PendingCommand,
    Replan,
    SetMission,
    SetMode,
    SetParameter,
    StartMission,
)

REQUEST_WAIT_PERIODS = 5
REQUEST_WAIT_S = 1.0
"""How long to wait for the plan request that AUTO or a re-plan makes: this many control
periods, at least this many seconds."""
PLAN_MARGIN_S = 5.0
"""Beyond FS_PLAN_TMO, how long a plan may take before the command is refused."""


class GroundCommands:
    """The command-handling task (see the module docstring)."""

    def __init__(self, bus: Bus, commands: CommandChannel, params: ParameterStore,
                 control: Callable[[], ControlLoop | None]) -> None:
        self.bus, self.commands, self.params, self.control = bus, commands, params, control
        self._waits: set[asyncio.Task[None]] = set()

    async def run(self) -> None:
        """Answer commands until cancelled; a command being answered then is refused."""
        pending: PendingCommand | None = None
        try:
            while True:
                pending = await self.commands.next()
                self._answer(pending)
                pending = None
        finally:
            if pending is not None:
                pending.reject("the daemon's command handler stopped")
            for task in self._waits:
                task.cancel()

    def _answer(self, pending: PendingCommand) -> None:
        control = self.control()
        if control is None:
            pending.reject("the control loop is restarting; try again")
            return
        modes, command = control.modes, pending.command
        match command:
            case Arm(armed=armed, source=source):
                self._reply(pending, modes.command_arm(armed, source or "ground"))
            case SetMode(mode=Mode.AUTO, source=source) | StartMission(source=source):
                if isinstance(command, StartMission) and modes.mode is Mode.AUTO:
                    self._plan(pending, control, replan=True)
                    return
                refusal = (modes.mode_refusal(Mode.AUTO) or self._auto_refusal(control)
                           or modes.command_mode(Mode.AUTO, source or "ground"))
                if refusal is not None or isinstance(command, SetMode):
                    self._reply(pending, refusal)
                else:
                    self._plan(pending, control, replan=False)
            case SetMode(mode=mode, source=source):
                self._reply(pending, modes.command_mode(mode, source or "ground"))
            case Replan():
                if modes.mode is not Mode.AUTO:
                    pending.reject(f"re-plan only in AUTO (mode is {modes.mode})")
                else:
                    self._plan(pending, control, replan=True)
            case SetMission() | ClearMission():
                self._reply(pending, "a mission is running (AUTO): switch to HOLD before "
                            "replacing it" if modes.mode is Mode.AUTO else None)
            case SetParameter(name=name, value=value):
                self._reply(pending, self._parameter_refusal(name, value, modes.mode))

    @staticmethod
    def _reply(pending: PendingCommand, refusal: str | None) -> None:
        if refusal is None:
            pending.accept()
        else:
            pending.reject(refusal)

    def _auto_refusal(self, control: ControlLoop) -> str | None:
        if self.bus["mission"].latest is None:
            return "no mission: upload one first"
        if not control.modes.armed:
            return "not armed"
        return None

    def _parameter_refusal(self, name: str, value: float, mode: Mode) -> str | None:
        try:
            self.params.check(name, value)
            if name in LQR:
                control_weights({**self.params.values(), name: value})
        except (ParameterError, ModelError) as exc:
            return str(exc)
        if name in AT_START:
            return f"{name} takes effect only at start: set it in the daemon's config"
        if name in PLANNING and mode is Mode.AUTO:
            return f"{name} shapes the plan: it cannot change while a mission runs (AUTO)"
        return None

    # --- planning commands ----------------------------------------------------------

    def _plan(self, pending: PendingCommand, control: ControlLoop, *, replan: bool) -> None:
        """Subscribe before acting, so the plan request that follows is not missed."""
        subs = {name: self.bus[name].subscribe(16)
                for name in ("plan_request", "plan", "plan_failure", "mode")}
        if replan:
            control.replan()
        task = asyncio.get_running_loop().create_task(self._await_plan(pending, control, subs))
        self._waits.add(task)
        task.add_done_callback(self._waits.discard)

    async def _await_plan(self, pending: PendingCommand, control: ControlLoop,
                          subs: dict[str, Subscription]) -> None:
        try:
            wait_s = max(REQUEST_WAIT_S, REQUEST_WAIT_PERIODS * control.period_ns / 1e9)
            try:
                async with asyncio.timeout(wait_s):
                    request_id = (await subs["plan_request"].get()).value.request_id
            except TimeoutError:
                pending.reject(f"no plan requested: the vehicle is in {control.modes.mode}")
                return
            while subs["mode"].get_nowait() is not None:
                pass  # mode messages from before the request
            try:
                async with asyncio.timeout(self.params["FS_PLAN_TMO"] + PLAN_MARGIN_S):
                    refusal = await self._outcome(request_id, subs)
            except TimeoutError:
                refusal = f"plan request {request_id} got no answer from the planner"
            self._reply(pending, refusal)
        finally:
            for sub in subs.values():
                sub.close()

    async def _outcome(self, request_id: int, subs: dict[str, Subscription]) -> str | None:
        """None once the plan of ``request_id`` is published, else why it will not be."""
        while True:
            waiters = {asyncio.ensure_future(sub.get()): name for name, sub in subs.items()}
            done, rest = await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
            for task in rest:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
            for task in done:
                name, value = waiters[task], task.result().value
                if name == "plan" and value.request_id == request_id:
                    return None
                if name == "plan_failure" and value.request_id == request_id:
                    return f"planning failed: {value.reason}"
                if name == "plan_request" and value.request_id != request_id:
                    return f"superseded by plan request {value.request_id}"
                if name == "mode" and value.mode is not Mode.AUTO:
                    return (f"the vehicle left AUTO ({value.failsafe or value.mode}) "
                            "before the plan arrived")
