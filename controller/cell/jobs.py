"""The cell's worker jobs: a cycle, the reset procedure, the fault-clearing procedure.

:class:`CellJobs` is what the controller (:mod:`controller.cell.controller`)
runs in its :class:`~controller.cell.runtime.Worker` thread; it owns the cell's
devices and recipes and knows nothing of the PLC loop: the loop decides *when*
(state by state), the jobs say *what*.  Everything here may block; the loop
pre-empts it through the worker's token.  :class:`Recorder` writes one cycle
into the cycle log.

Reset policy (Resetting, after start-up, a STOP or a cleared fault): the robot
must be connected and not stopped; a part still held by the gripper (vacuum
on) is returned by the recipe that last ran (DP: plate back to the feed; drip:
part to the output); the default calibration must load.
Clearing policy per fault code (:class:`~controller.plc_map.FaultCode`):
ROBOT_STOP (2) - a protective stop is unlocked (an emergency stop must be
released at the robot first); ROBOT_LINK_LOST (3) - the robot link is
re-opened; CALIBRATION (5) - the calibration must load; PLC_LINK_LOST (1) - the
PLC heartbeat must be alive (checked by the loop before clearing starts);
others have no lasting cause.
"""

from __future__ import annotations

import logging
import time

from cellctl.errors import CellError, RobotConnectionError, RobotStopped
from controller.cell.motion import Motion
from controller.cell.recipe import CycleContext
from controller.cell.runtime import CancelToken
from controller.devices.base import RobotState
from controller.plc_map import FaultCode

log = logging.getLogger(__name__)

_STOPPED = (RobotState.PROTECTIVE_STOP, RobotState.EMERGENCY_STOP)


class Recorder:
    """Per-cycle writer into the cycle log (thread-safe through the log)."""

    def __init__(self, cyclelog, cycle_id: int | None):
        self.log, self.cycle_id = cyclelog, cycle_id

    def step_started(self, name: str) -> None:
        log.debug("step %s", name)

    def step(self, rec) -> None:
        if self.log is not None and self.cycle_id is not None:
            self.log.add_step(self.cycle_id, rec.name, rec.t_start, rec.t_end, rec.outcome)

    def detection(self, step: str, iteration: int, camera: str, x_px: float, y_px: float,
                  angle_deg: float, score: float, x_mm: float | None = None,
                  y_mm: float | None = None) -> None:
        if self.log is not None and self.cycle_id is not None:
            self.log.add_detection(self.cycle_id, step, iteration, camera, x_px, y_px,
                                   angle_deg, score, x_mm, y_mm)

    def iteration(self, n: int, residual_mm: float, residual_deg: float, dx_mm: float = 0.0,
                  dy_mm: float = 0.0, dtheta_deg: float = 0.0) -> None:
        if self.log is not None and self.cycle_id is not None:
            self.log.add_iteration(self.cycle_id, n, residual_mm, residual_deg, dx_mm, dy_mm,
                                   dtheta_deg)


class CellJobs:
    """The jobs of one cell: its config, devices, recipes, calibrations and cycle log.

    Parameters
    ----------
    cfg : dict - the validated config.
    robot : Robot or None; cameras : CameraSet; light : Light or None.
    recipes : {PLC RECIPE number: Recipe}.
    calibrations : CalibrationStore.
    cyclelog : CycleLog or None.
    """

    def __init__(self, cfg: dict, *, robot, cameras, light, recipes: dict, calibrations,
                 cyclelog=None):
        self.cfg = cfg
        self.robot, self.cameras, self.light = robot, cameras, light
        self.recipes = recipes
        self.calibrations = calibrations
        self.cyclelog = cyclelog
        self.last_recipe = None          # the recipe that ran last (it returns a held part)
        self.ctx: CycleContext | None = None   # the running (or last) cycle's context
        #: callable(camera, frame, overlay): what a vision step saw, for the observers
        self.on_frame = None

    # -- helpers -------------------------------------------------------------------------
    def motion(self, token: CancelToken) -> Motion:
        """The guarded robot motion of a job (workspace and per-move limits of the config)."""
        r = self.cfg["robot"]
        return Motion(self.robot, workspace_min_mm=r["workspace_min_mm"],
                      workspace_max_mm=r["workspace_max_mm"],
                      max_correction_mm=r["max_correction_mm"],
                      max_correction_deg=r["max_correction_deg"], vacuum_do=r["vacuum_do"],
                      token=token)

    def robot_problem(self) -> CellError | None:
        """Why the robot cannot work now (stopped, link lost), or None."""
        if self.robot is None:
            return None
        try:
            st = self.robot.status()
        except CellError as exc:
            return exc
        if st.state in _STOPPED:
            return RobotStopped(f"robot in {st.state.value}", device=self.robot.name)
        if st.state == RobotState.DISCONNECTED:
            return RobotConnectionError("robot link lost", device=self.robot.name)
        return None

    # -- a cycle ---------------------------------------------------------------------------
    def cycle_job(self, recipe, product: str, calibration, seq: int, log_id: int | None):
        """The job that runs one cycle of ``recipe``: ``job(token) -> CycleOutcome``."""
        recorder = Recorder(self.cyclelog, log_id)
        self.last_recipe = recipe
        self.ctx = None

        def job(token: CancelToken):
            ctx = CycleContext(cfg=self.cfg, token=token, motion=self.motion(token),
                               cameras=self.cameras, light=self.light, calibration=calibration,
                               product=product, seq=seq, recorder=recorder,
                               on_frame=self.on_frame)
            self.ctx = ctx
            outcome = recipe.run(ctx)
            outcome.motion_s = ctx.motion.motion_s
            outcome.extra["dwell_s"] = round(ctx.motion.dwell_s, 4)
            return outcome
        return job

    def frames(self) -> dict:
        """The last frame per camera of the running (or last) cycle."""
        return dict(self.ctx.frames) if self.ctx is not None else {}

    def log_cycle_end(self, c) -> None:
        """Write cycle report ``c`` into the cycle log (with its images when NG or faulted)."""
        if self.cyclelog is None:
            return
        try:
            if c.log_id is None:
                c.log_id = self.cyclelog.start_cycle(recipe=c.recipe, product=c.product,
                                                     seq=c.seq, cycle_index=c.cycle)
            o = c.outcome
            self.cyclelog.finish_cycle(
                c.log_id, status=c.result, result_code=c.result_code, fault_code=c.fault_code,
                message=c.message, cycle_s=c.cycle_s,
                iterations=o.iterations if o else 0, residual_mm=o.residual_mm if o else None,
                residual_deg=o.residual_deg if o else None, x_mm=o.x_mm if o else None,
                y_mm=o.y_mm if o else None, theta_deg=o.theta_deg if o else None,
                parts_found=o.parts_found if o else None,
                parts_upper=o.parts_upper if o else None, vision_ms=o.vision_ms if o else None)
            if c.result in ("ng", "fault") and self.ctx is not None and self.ctx.frames:
                self.cyclelog.save_images_async(c.log_id, dict(self.ctx.frames))
        except CellError as exc:
            log.error("cycle log: %s", exc)

    # -- reset / clear -----------------------------------------------------------------------
    def reset_job(self, token: CancelToken) -> None:
        """Resetting: robot usable, a held part returned, the default calibration loads."""
        if self.robot is not None:
            motion = self.motion(token)
            motion.check_robot()
            if motion.holding():
                recipe = self.last_recipe or self.recipes.get(1)
                log.warning("gripper holds a part (vacuum on): returning it by the %s recipe",
                            recipe.NAME if recipe else "?")
                if recipe is not None:
                    ctx = CycleContext(cfg=self.cfg, token=token, motion=motion,
                                       cameras=self.cameras, light=self.light, calibration=None,
                                       product="", seq=0)
                    recipe.return_held_part(ctx)
        self.calibrations.get()

    def clear_job(self, token: CancelToken, code: int) -> None:
        """Clearing fault ``code``: remove its lasting cause (or raise why it stays)."""
        if code in (FaultCode.ROBOT_STOP, FaultCode.ROBOT_LINK_LOST) and self.robot is not None:
            if code == FaultCode.ROBOT_LINK_LOST:
                try:
                    lost = self.robot.status().state == RobotState.DISCONNECTED
                except CellError:
                    lost = True
                if lost:
                    self.robot.close()
                    self.robot.open()
            st = self.robot.status()
            if st.state in _STOPPED:
                # a released e-stop is recovered like a protective stop (unlock, power on,
                # brakes); the driver refuses while the e-stop is still engaged
                try:
                    self.robot.unlock_protective_stop()
                except RobotStopped:
                    if st.state == RobotState.EMERGENCY_STOP:
                        raise RobotStopped("emergency stop still active: release it at the "
                                           "robot, then FAULT_RESET", device=self.robot.name
                                           ) from None
                    raise
                deadline = time.monotonic() + 3.0
                while self.robot.status().state in _STOPPED:
                    if time.monotonic() > deadline:
                        raise RobotStopped("protective stop could not be unlocked",
                                           device=self.robot.name)
                    token.sleep(0.05)
            err = self.robot_problem()
            if err is not None:
                raise err
        if code == FaultCode.CALIBRATION:
            self.calibrations.get()
