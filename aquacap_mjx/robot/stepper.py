"""The batched stepper: B envs in lockstep ticks, one command slot per env, the MJX batch as a backend.

Owns the per-env set-points (where the vehicle, arm and gripper are told to be), the active command of
each env with its jitted completion check, pausing (masking) envs, fault isolation, the host-side
futures that let each env's program block on its primitive, and the per-env task machinery a trial
needs inside the jitted tick: each env's own model leaves (one compiled scene family, tasks differ in
leaves: `EnvTask`), the surface boat moved along its env's path at every control step, a monitor (the
trial's grader) updated after every control step, and a hard per-env deadline plus "closing" an env
whose trial is over. Does not own the control laws (control/), the meaning of primitives
(robot/api.py) or the success criteria (tasks/grading.py; eval/trial.py builds the monitor from them):
a command here is just "these set-points, done when this predicate holds, timed out at this sim time".

Time. An env advances only while it has a command and is not paused; an idle env (its program
computing on the host) and a paused one (waiting on an LLM) keep their state bit for bit. So an env's
trajectory depends on its own command sequence only, never on how fast the host threads run.

The `Backend` protocol is the hardware seam: a real vehicle can implement it in place of the MJX batch.
"""

from __future__ import annotations

import concurrent.futures
import copy
import dataclasses
import threading
from collections.abc import Callable
from typing import Any, Protocol

import jax
import jax.numpy as jp
import mujoco
import numpy as np

from aquacap_mjx.sim import frames, scene
from aquacap_mjx.sim import world as world_lib

# Command kinds: which predicate completes the command.
IDLE, VEHICLE, ARM, GRIPPER, WAIT = 0, 1, 2, 3, 4
KIND_NAMES = {IDLE: "idle", VEHICLE: "vehicle", ARM: "arm", GRIPPER: "gripper", WAIT: "wait"}
# Statuses a command resolves with.
RUNNING, DONE, TIMEOUT, FAULT = 0, 1, 2, 3
STATUS_NAMES = {RUNNING: "running", DONE: "done", TIMEOUT: "timeout", FAULT: "fault"}
# Host-side status of a command ended because its env's trial is over (close()).
CLOSED = "closed"
# HydroModel fields a trial varies per env (the object slots' rows; the rest is the family's).
VARIED_HYDRO_FIELDS = ("added_mass", "linear_damping", "quadratic_damping", "volume", "r_b")


class TrialOver(BaseException):  # noqa: N818 (not an error: the end of an env's trial)
  """The env's trial is over (success latched, time limit, fault, or the batch stopped); raised in
  the program that tries to act. A BaseException, so a program's `except Exception` does not
  swallow it."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Setpoints:
  """Per-env targets the low-level controllers track between and during commands.

  vehicle_pos: (3,) NED m. vehicle_yaw: () rad. speed_limit: () m/s. arm_q: (n_arm,) rad.
  gripper_opening: () m between the fingers. grip_force: () N per finger limit.
  vehicle_vel: (3,) NED m/s, tracking mode: the position set-point moves at this velocity from
  vel_t0 (s, sim time), pos(t) = vehicle_pos + vehicle_vel (t - vel_t0), with the velocity as
  feed-forward; zero (the default, reset by every post of vehicle_pos) is a fixed set-point.
  """

  vehicle_pos: jax.Array
  vehicle_yaw: jax.Array
  speed_limit: jax.Array
  arm_q: jax.Array
  gripper_opening: jax.Array
  grip_force: jax.Array
  vehicle_vel: jax.Array = dataclasses.field(default_factory=lambda: jp.zeros(3, jp.float32))
  vel_t0: jax.Array = dataclasses.field(default_factory=lambda: jp.zeros((), jp.float32))

  def replace(self, **changes) -> Setpoints:
    return dataclasses.replace(self, **changes)

  def vehicle_goal(self, t: jax.Array) -> jax.Array:
    """(3,) the position set-point at sim time t (moving in tracking mode)."""
    return self.vehicle_pos + self.vehicle_vel * jp.maximum(t - self.vel_t0, 0.0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Command:
  """The active command of one env: kind, tolerances of its predicate, deadline in sim time."""

  kind: jax.Array  # () int32
  pos_tol: jax.Array  # () m (vehicle) or rad (arm) or m (gripper opening)
  yaw_tol: jax.Array  # () rad
  speed_tol: jax.Array  # () m/s: the vehicle must also have settled
  deadline: jax.Array  # () s of sim time

  @staticmethod
  def idle() -> Command:
    z = np.float32(0.0)  # host scalars: no device transfer until a jitted row write takes them
    return Command(kind=np.int32(IDLE), pos_tol=z, yaw_tol=z, speed_tol=z, deadline=z)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class EnvTask:
  """What makes one env's task differ from its neighbours' in one compiled scene family.

  model: VARIED_MODEL_FIELDS leaves of the env's mjx.Model (scene.variation_leaves). hydro:
  VARIED_HYDRO_FIELDS of its HydroModel. boat: its scene.BoatPath (a still path without a boat).
  boat_t0: () s, sim time at which the boat path's t = 0 is (the trial's publication: the boat waits
  at its start pose while the scene settles).
  """

  model: dict[str, jax.Array]
  hydro: dict[str, jax.Array]
  boat: scene.BoatPath
  boat_t0: jax.Array

  def replace(self, **changes) -> EnvTask:
    return dataclasses.replace(self, **changes)


@dataclasses.dataclass(frozen=True)
class Monitor:
  """A per-env monitor (the trial's grader) run inside the jitted tick after every control step.

  update(state, world_state, env_task) -> state: pure single-env (vmapped by the stepper).
  done(state) -> () bool: the env's trial may end (success latched). state: its batched initial
  value. A paused or idle env's monitor state is kept like the rest of its state.
  """

  update: Callable[[Any, world_lib.WorldState, EnvTask], Any]
  done: Callable[[Any], jax.Array]
  state: Any


@dataclasses.dataclass(frozen=True)
class CommandResult:
  """How a posted command ended (host side)."""

  status: str  # done | timeout | fault | cancelled | closed
  sim_time: float  # s, when it ended
  elapsed: float  # s of sim time since it was posted
  errors: dict[str, float]  # final tracking errors

  @property
  def ok(self) -> bool:
    return self.status == "done"


class Backend(Protocol):
  """What the robot API drives. The MJX batch is one implementation; a real vehicle can be another."""

  num_envs: int

  def post(
    self,
    env: int,
    setpoints: dict[str, Any],
    kind: int,
    *,
    timeout_s: float,
    pos_tol: float = ...,
    yaw_tol: float = ...,
    speed_tol: float = ...,
  ) -> concurrent.futures.Future:
    """Updates env's set-points and starts a command; the future resolves with a CommandResult.
    Raises TrialOver when env's trial is over."""

  def state(self, env: int) -> dict[str, np.ndarray]:
    """The latest robot state of env (vehicle pose/velocity, arm joints, gripper) as numpy arrays."""

  def sim_time(self, env: int) -> float: ...

  def pause(self, env: int) -> None: ...

  def resume(self, env: int) -> None: ...


def yaw_of(quat_wxyz: jax.Array) -> jax.Array:
  w, x, y, z = quat_wxyz
  return jp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


# Row reads and writes are jitted: one dispatch per pytree instead of one per leaf (an mjx.Data has
# about a hundred), which matters when dozens of env threads observe and post at once.
@jax.jit
def put_row(batched, env, value):
  """The batched pytree with row `env` replaced by the single-env pytree `value`."""
  return jax.tree_util.tree_map(lambda a, v: a.at[env].set(jp.asarray(v, a.dtype)), batched, value)


@jax.jit
def take_row(batched, env):
  """Row `env` of a batched pytree."""
  return jax.tree_util.tree_map(lambda a: a[env], batched)


@jax.jit
def _idle_rows(cmds: Command, ended: jax.Array) -> Command:
  """The commands with the rows where `ended` (B,) bool holds set to idle (all zeros)."""
  return jax.tree_util.tree_map(
    lambda a: jp.where(ended.reshape((-1,) + (1,) * (a.ndim - 1)), jp.zeros_like(a), a), cmds
  )


@jax.jit
def _post_rows(sp: Setpoints, cmds: Command, env, changes: dict, cmd: Command):
  """Set-points and command of env rewritten for a post (one dispatch)."""
  sp = sp.replace(**{k: getattr(sp, k).at[env].set(v) for k, v in changes.items()})
  return sp, jax.tree_util.tree_map(lambda a, v: a.at[env].set(v), cmds, cmd)


def stack(items: list[Any]) -> Any:
  """Single-env pytrees stacked along a new leading env axis."""
  return jax.tree_util.tree_map(lambda *a: jp.stack([jp.asarray(x) for x in a]), *items)


def _joint_addresses(
  model: mujoco.MjModel, names: tuple[str, ...]
) -> tuple[np.ndarray, np.ndarray]:
  """qpos and dof addresses of the named joints that exist in the model."""
  ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in names]
  ids = [i for i in ids if i >= 0]
  if ids and len(ids) != len(names):
    raise ValueError(f"model has only some of the joints {names}")
  return (
    np.asarray(model.jnt_qposadr[ids], dtype=np.int32),
    np.asarray(model.jnt_dofadr[ids], dtype=np.int32),
  )


def env_world(world: world_lib.World, task: EnvTask | None) -> world_lib.World:
  """A shallow copy of `world` whose step uses the env's model and hydro leaves (trace-time only,
  as tasks.suite.step_with_model does; the copy shares everything else)."""
  if task is None:
    return world
  w = copy.copy(world)
  w.mjx_model = scene.vary_mjx_model(world.mjx_model, task.model)
  w.hydro = dataclasses.replace(world.hydro, **task.hydro)
  return w


ControlFn = Callable[[Setpoints, Any, world_lib.WorldState], tuple[world_lib.Action, Any]]


# The arm's joints in the order of the host state's "arm_q" (the default arm_joints).
ARM_JOINTS = ("alpha_e", "alpha_d", "alpha_c", "alpha_b")


class MjxBatchBackend:
  """B envs of one World, stepped in lockstep ticks of `tick_s` sim seconds on a stepper thread.

  control(setpoints, ctrl_state, world_state) -> (action, ctrl_state) is the per-env control law.
  ctrl_init(world_state) -> ctrl_state gives its initial state; setpoints_init(world_state) the
  initial set-points. arm_joints / gripper_joints name the joints the completion checks read (absent
  joints are skipped, e.g. the bare vehicle has neither).

  Trials (eval/trial.py): initial_state (a batched WorldState, e.g. stacked tasks.suite.reset_trial
  states) replaces the seeded World.reset; env_task (a batched EnvTask) gives each env its own model
  leaves and boat path; monitor (a Monitor) is updated after every control step. Without them the
  backend is a plain batch of the World.

  ticks_per_call: ticks run in one jitted call (`_multi_tick`): an env stops at the tick that ends
  its command, so each env's states are those of single ticks, and the host round-trips (and the
  stepper's share of the GIL) drop by up to that factor; the cost is that a finished command is
  seen at the end of the call, up to ticks_per_call - 1 ticks of wall time later. `ticks` counts
  calls.

  host_device: where the per-env reads (env_data, env_model) live. None or "auto" (default): no
  mirror, rows are read from the batch itself. A jax Device: after every tick the batch's
  mjx.Data is mirrored onto it (one device-to-host copy, ~70 kB an env), and env_data /
  env_model serve rows of that mirror, committed there, so the env's own jitted work (a row read,
  an IK iteration, a render) runs there instead of queueing behind the stepper's call in the
  accelerator's stream. Measured on an H100 with 16 host cores (BENCHMARKS.md, session 10), the
  mirror is the slower choice: 96 envs rendering and solving IK on the CPU gave 1.24 env-sim-s
  per wall-s against 10.03 with everything on the card. So "auto" does not mirror.
  """

  # Batched (leading env axis) attributes; sharding helpers place these over devices.
  BATCHED_FIELDS = ("wstate", "cstate", "setpoints", "commands", "env_task", "mstate")

  def __init__(
    self,
    world: world_lib.World,
    num_envs: int,
    control: ControlFn,
    ctrl_init: Callable[[world_lib.WorldState], Any],
    setpoints_init: Callable[[world_lib.WorldState], Setpoints],
    *,
    arm_joints: tuple[str, ...] = ARM_JOINTS,
    gripper_joints: tuple[str, ...] = ("hande_left", "hande_right"),
    tick_s: float = 0.1,
    seed: int = 0,
    initial_state: world_lib.WorldState | None = None,
    env_task: EnvTask | None = None,
    monitor: Monitor | None = None,
    ticks_per_call: int = 1,
    host_device: Any = "auto",
  ):
    if num_envs < 1:
      raise ValueError("num_envs must be at least 1")
    if not isinstance(ticks_per_call, int) or ticks_per_call < 1:
      raise ValueError(f"ticks_per_call must be a positive integer, got {ticks_per_call!r}")
    self.ticks_per_call = ticks_per_call
    n = round(tick_s / world.config.control_dt)
    if n < 1 or abs(n * world.config.control_dt - tick_s) > 1e-9:
      raise ValueError(f"tick_s {tick_s} is not a multiple of control_dt {world.config.control_dt}")
    self.world, self.num_envs, self.tick_s, self._n = world, num_envs, tick_s, n
    self._control = control
    self._arm_adr, _ = _joint_addresses(world.mj_model, arm_joints)
    self._grip_adr, self._grip_dof = _joint_addresses(world.mj_model, gripper_joints)
    if initial_state is None:
      keys = jax.random.split(jax.random.PRNGKey(seed), num_envs)
      self.wstate = jax.jit(jax.vmap(world.reset))(keys)
    else:
      lead = {int(np.shape(x)[0]) for x in jax.tree_util.tree_leaves(initial_state)}
      if lead != {num_envs}:
        raise ValueError(f"initial_state must have a leading env axis of {num_envs}, got {lead}")
      self.wstate = initial_state
    self.cstate = jax.jit(jax.vmap(ctrl_init))(self.wstate)
    self.setpoints = jax.jit(jax.vmap(setpoints_init))(self.wstate)
    self.commands = jax.tree_util.tree_map(lambda x: jp.stack([x] * num_envs), Command.idle())
    self.env_task = env_task
    self._monitor = monitor
    self.mstate = monitor.state if monitor is not None else None
    # The state the tick carries, committed to one device (the world state's). jit keys its
    # compiled program on whether each argument is committed, and the tick's outputs are: a
    # committed initial_state (tasks.suite commits trial states) beside the uncommitted controller
    # state jit returns above made the second tick trace, lower and compile the whole tick again
    # (measured: two ~90 s compiles of the same tick per scene family on a cold cache).
    # The set-points, commands and task leaves go there too: a process whose default device is
    # the host (eval/runner.py's agent_device) would otherwise hand them to every call uncommitted.
    leaf = jax.tree_util.tree_leaves(self.wstate)[0]
    dev = next(iter(leaf.devices())) if isinstance(leaf, jax.Array) else jax.devices()[0]
    placed = (self.wstate, self.cstate, self.mstate, self.setpoints, self.commands, self.env_task)
    placed = jax.device_put(placed, dev)
    self.wstate, self.cstate, self.mstate, self.setpoints, self.commands, self.env_task = placed
    self.host_device = resolve_host_device(host_device)
    self._host_model = (
      None if self.host_device is None else jax.device_put(world.mjx_model, self.host_device)
    )
    self._host_data: Any = None
    self._host_task_src: Any = None
    self._host_task_model: Any = None
    self._boat = world.scene.boat_mocap
    self._tick = jax.jit(jax.vmap(self._env_tick))
    self._multi = jax.jit(self._multi_tick)
    self.object_names = tuple(o.name for o in world.scene.config.objects)
    bodies = world.scene.object_bodies
    vehicle_states = (
      jax.vmap(world.vehicle_state_ned)
      if world.has_vehicle
      else jax.vmap(lambda d: jp.zeros(13, jp.float32))
    )
    object_states = jax.vmap(
      lambda d: (
        jp.stack([world.body_state_ned(d, b) for b in bodies]) if bodies else jp.zeros((0, 13))
      )
    )
    arm_adr, grip_adr, boat = np.asarray(self._arm_adr), np.asarray(self._grip_adr), self._boat

    def host_arrays(ws: world_lib.WorldState, sp: Setpoints) -> dict[str, jax.Array]:
      d = ws.data
      out = {
        "vehicle": vehicle_states(d),
        "objects": object_states(d),  # (B, n_obj, 13)
        "arm_q": d.qpos[:, arm_adr],
        "gripper_opening": d.qpos[:, grip_adr].sum(-1),
        "time": d.time,
        "faulted": ws.faulted,
        "gripper_setpoint": sp.gripper_opening,
      }
      if boat >= 0:
        out["boat"] = d.mocap_pos[:, boat] * jp.asarray(frames.F.diagonal())
        out["boat_quat_nwu"] = d.mocap_quat[:, boat]
      return out

    # What the host reads of every env after a tick, in one jitted call and one transfer.
    self._host_arrays = jax.jit(host_arrays)
    self._lock = threading.Condition()
    self._futures: dict[int, tuple[concurrent.futures.Future, float]] = {}
    self._paused = np.zeros(num_envs, dtype=bool)
    self._deadline = np.full(num_envs, np.inf)
    self._closed: dict[int, str] = {}
    self._monitor_done = np.zeros(num_envs, dtype=bool)
    # Envs whose monitor may end their trial (the trial runner arms an env at publication).
    self._armed = np.ones(num_envs, dtype=bool)
    # Held for a whole tick: who rewrites an env's rows (a trial loading) takes it first, so the
    # tick's write-back cannot undo the change.
    self._tick_mutex = threading.Lock()
    self.ticks = 0
    self._host_state: list[dict[str, np.ndarray]] = [{} for _ in range(num_envs)]
    self._refresh_host_state()
    self._stop = False
    self._thread: threading.Thread | None = None
    self.on_tick: Callable[[MjxBatchBackend], None] | None = None
    self.error: BaseException | None = None

  # -- jitted part ------------------------------------------------------------------------------------
  def _env_tick(
    self, sp: Setpoints, cmd: Command, ws: world_lib.WorldState, cs, active: jax.Array, task, ms
  ):
    w = env_world(self.world, task)
    mon = self._monitor

    def body(_, carry):
      ws, cs, ms = carry
      if task is not None and self._boat >= 0:
        t = jp.maximum(ws.data.time - task.boat_t0, 0.0)
        pos, yaw = scene.boat_pose(t, task.boat)
        ws = ws.replace(data=scene.set_mocap_pose(ws.data, self._boat, pos, yaw))
      action, cs = self._control(sp, cs, ws)
      ws = w.step(ws, action)
      if mon is not None:
        ms = mon.update(ms, ws, task)
      return ws, cs, ms

    ws1, cs1, ms1 = jax.lax.fori_loop(0, self._n, body, (ws, cs, ms))
    status, errors = self._check(sp, cmd, ws1)
    # A paused or idle env keeps its state bit for bit.
    run = active & (cmd.kind != IDLE)
    keep = lambda new, old: jp.where(run, new, old)  # noqa: E731
    ws_out = jax.tree_util.tree_map(keep, ws1, ws)
    cs_out = jax.tree_util.tree_map(keep, cs1, cs)
    ms_out = jax.tree_util.tree_map(keep, ms1, ms)
    status = jp.where(run, status, RUNNING)
    done = mon.done(ms_out) if mon is not None else jp.array(False)
    return ws_out, cs_out, ms_out, status, errors, done

  def _multi_tick(self, sp, cmds, ws, cs, active, task, ms, armed):
    """Up to ticks_per_call ticks of the batch in one call. An env stops advancing at the end of
    the tick that finished its command (done, timeout, fault) or made its armed monitor done, and
    keeps that tick's status, errors and state until the call returns: what the host would have
    seen after that single tick (an idle env does not advance, so a command posted later runs
    from the same state). The call ends early once no env is still running."""
    tick = jax.vmap(self._env_tick)
    shapes = jax.eval_shape(tick, sp, cmds, ws, cs, active, task, ms)
    live = active & (cmds.kind != IDLE)
    status = jp.full(shapes[3].shape, RUNNING, shapes[3].dtype)
    errors = jp.zeros(shapes[4].shape, shapes[4].dtype)
    if self._monitor is not None:
      done = jax.vmap(self._monitor.done)(ms)
    else:
      done = jp.zeros(shapes[5].shape, shapes[5].dtype)

    def cond(c):
      return (c[0] < self.ticks_per_call) & jp.any(c[4])

    def body(c):
      i, ws, cs, ms, live, status, errors, done = c
      ws, cs, ms, s1, e1, d1 = tick(sp, cmds, ws, cs, live, task, ms)
      status = jp.where(live, s1, status)
      errors = jp.where(live[:, None], e1, errors)
      done = jp.where(live, d1, done)
      live = live & (s1 == RUNNING) & ~(d1 & armed)
      return i + 1, ws, cs, ms, live, status, errors, done

    c = jax.lax.while_loop(cond, body, (0, ws, cs, ms, live, status, errors, done))
    return c[1], c[2], c[3], c[5], c[6], c[7]

  def _check(self, sp: Setpoints, cmd: Command, ws: world_lib.WorldState):
    w = self.world
    t = ws.data.time
    if w.has_vehicle:
      vs = w.vehicle_state_ned(ws.data)
      pos_err = jp.linalg.norm(vs[:3] - sp.vehicle_goal(t))
      yaw_err = jp.abs(frames.wrap_rad(yaw_of(vs[3:7]) - sp.vehicle_yaw))
      speed = jp.linalg.norm(vs[7:10])
    else:
      pos_err = yaw_err = speed = jp.array(0.0)
    arm_err = (
      jp.max(jp.abs(ws.data.qpos[self._arm_adr] - sp.arm_q))
      if self._arm_adr.size
      else jp.array(0.0)
    )
    opening = jp.sum(ws.data.qpos[self._grip_adr]) if self._grip_adr.size else jp.array(0.0)
    finger_speed = (
      jp.max(jp.abs(ws.data.qvel[self._grip_dof])) if self._grip_dof.size else jp.array(0.0)
    )
    grip_err = jp.abs(opening - sp.gripper_opening)
    vehicle_ok = (pos_err <= cmd.pos_tol) & (yaw_err <= cmd.yaw_tol) & (speed <= cmd.speed_tol)
    arm_ok = arm_err <= cmd.pos_tol
    # A gripper command is done when it reached its opening or stalled on an object.
    grip_ok = (grip_err <= cmd.pos_tol) | (finger_speed < 1e-3)
    done = jp.select(
      [cmd.kind == VEHICLE, cmd.kind == ARM, cmd.kind == GRIPPER, cmd.kind == WAIT],
      [vehicle_ok, arm_ok, grip_ok, t >= cmd.deadline],
      False,
    )
    status = jp.where(
      ws.faulted, FAULT, jp.where(done, DONE, jp.where(t >= cmd.deadline, TIMEOUT, RUNNING))
    )
    errors = jp.stack([pos_err, yaw_err, speed, arm_err, opening, grip_err])
    return status, errors

  # -- host part --------------------------------------------------------------------------------------
  _ERROR_NAMES = (
    "position_m",
    "yaw_rad",
    "speed_mps",
    "arm_rad",
    "gripper_opening_m",
    "gripper_error_m",
  )

  def _refresh_host_state(self) -> None:
    """The host copies of every env's state (under the lock, after a tick or a row rewrite)."""
    # "objects" and "boat" are privileged: only PrivilegedEstimates and the grader read them.
    h = jax.device_get(self._host_arrays(self.wstate, self.setpoints))
    for i in range(self.num_envs):
      self._host_state[i] = {k: np.asarray(v[i]) for k, v in h.items()}
    if self.host_device is None:
      return
    # Enqueued now, between this call and the next: the copy does not wait behind a tick.
    self._host_data = jax.device_put(self.wstate.data, self.host_device)
    model = None if self.env_task is None else self.env_task.model
    if model is not self._host_task_src:  # rewritten only when a trial loads
      self._host_task_src = model
      self._host_task_model = jax.device_put(model, self.host_device)

  def sim_time(self, env: int) -> float:
    return float(self._host_state[self._env(env)]["time"])

  def state(self, env: int) -> dict[str, np.ndarray]:
    return dict(self._host_state[self._env(env)])

  def object_pose(self, env: int, name: str) -> np.ndarray | None:
    """(7,) NED position and body->NED quaternion of a scene object (privileged), None if absent.
    "boat" names the surface boat (position only meaningful; level, quaternion from its yaw)."""
    if name == "boat" and "boat" in self._host_state[self._env(env)]:
      h = self._host_state[env]
      return np.concatenate([h["boat"], frames_quat_nwu_to_ned(h["boat_quat_nwu"])])
    if name not in self.object_names:
      return None
    return np.asarray(
      self._host_state[self._env(env)]["objects"][self.object_names.index(name)][:7]
    )

  def env_data(self, env: int) -> Any:
    """The single mjx.Data of env (a consistent snapshot, taken under the lock), on host_device
    when there is one."""
    env = self._env(env)
    with self._lock:  # immutable arrays: slicing needs no lock
      data = self.wstate.data if self.host_device is None else self._host_data
    return take_row(data, env)

  def env_model(self, env: int) -> Any:
    """The mjx.Model of env: the family's model with the env's task leaves (object sizes, colours),
    on host_device when there is one."""
    env = self._env(env)
    base = self.world.mjx_model if self.host_device is None else self._host_model
    if self.env_task is None:
      return base
    with self._lock:
      model = self.env_task.model if self.host_device is None else self._host_task_model
    return scene.vary_mjx_model(base, take_row(model, env))

  def monitor_state(self, env: int) -> Any:
    """The env's monitor state as numpy arrays (None without a monitor)."""
    env = self._env(env)
    if self.mstate is None:
      return None
    with self._lock:
      ms = self.mstate
    return jax.tree_util.tree_map(np.asarray, take_row(ms, env))

  def _env(self, env: int) -> int:
    if not 0 <= env < self.num_envs:
      raise IndexError(f"env {env} out of range 0..{self.num_envs - 1}")
    return env

  def pause(self, env: int) -> None:
    with self._lock:
      self._paused[self._env(env)] = True

  def resume(self, env: int) -> None:
    with self._lock:
      self._paused[self._env(env)] = False
      self._lock.notify_all()

  def paused(self, env: int) -> bool:
    return bool(self._paused[self._env(env)])

  # -- trial end ---------------------------------------------------------------------------------------
  def set_deadline(self, env: int, sim_time: float) -> None:
    """No command of env runs past sim_time; at it the env is closed ("time limit")."""
    with self._lock:
      self._deadline[self._env(env)] = float(sim_time)

  def close(self, env: int, reason: str) -> None:
    """Ends env's trial: its running command resolves "closed", later posts raise TrialOver."""
    env = self._env(env)
    with self._lock:
      self._close_locked(env, reason)

  def _close_locked(self, env: int, reason: str) -> None:
    self._closed.setdefault(env, reason)
    if env in self._futures:
      fut, t0 = self._futures.pop(env)
      self.commands = put_row(self.commands, env, Command.idle())
      t = self.sim_time(env)
      fut.set_result(CommandResult(CLOSED, t, t - t0, {}))
    self._lock.notify_all()

  def closed(self, env: int) -> str | None:
    """Why env's trial is over (None while it runs)."""
    return self._closed.get(self._env(env))

  def reopen(self, env: int) -> None:
    """Lets a closed env take commands again (the trial runner's after-program hold)."""
    with self._lock:
      self._closed.pop(self._env(env), None)

  def arm(self, env: int, armed: bool = True) -> None:
    """Whether env's monitor being done closes it (off while a trial loads and settles)."""
    with self._lock:
      self._armed[self._env(env)] = armed

  def exclusive(self) -> Any:
    """A context manager that holds off ticks (for rewriting env rows between ticks); take it
    before, never inside, the backend's lock."""
    return self._tick_mutex

  def env_state(self, env: int) -> world_lib.WorldState:
    """The single WorldState of env (under the lock)."""
    env = self._env(env)
    with self._lock:
      ws = self.wstate
    return take_row(ws, env)

  def monitor_done(self, env: int) -> bool:
    return bool(self._monitor_done[self._env(env)])

  def post(self, env, setpoints, kind, *, timeout_s, pos_tol=0.05, yaw_tol=0.05, speed_tol=0.05):
    env = self._env(env)
    if kind not in KIND_NAMES or kind == IDLE:
      raise ValueError(f"unknown command kind {kind}")
    if not timeout_s > 0:
      raise ValueError("timeout_s must be positive")
    fut: concurrent.futures.Future = concurrent.futures.Future()
    with self._lock:
      if env in self._closed:
        raise TrialOver(f"env {env}: trial over ({self._closed[env]})")
      if env in self._futures:
        raise RuntimeError(f"env {env} already has a command running")
      t0 = self.sim_time(env)
      if t0 >= self._deadline[env] - 1e-6:
        self._close_locked(env, "time limit")
        raise TrialOver(f"env {env}: trial over (time limit)")
      sp = self.setpoints
      fields = {f.name for f in dataclasses.fields(Setpoints)}
      changes = dict(setpoints)
      if "vehicle_pos" in changes:
        changes.setdefault("vehicle_vel", [0.0, 0.0, 0.0])
        changes["vel_t0"] = t0
      rows = {}
      for k, v in changes.items():
        if k not in fields:
          raise KeyError(f"unknown set-point {k!r}")
        arr = getattr(sp, k)
        v = np.asarray(v, arr.dtype)
        if v.shape != arr.shape[1:]:
          raise ValueError(f"set-point {k!r} must have shape {arr.shape[1:]}, got {v.shape}")
        rows[k] = v
      cmd = Command(
        kind=np.int32(kind),
        pos_tol=np.float32(pos_tol),
        yaw_tol=np.float32(yaw_tol),
        speed_tol=np.float32(speed_tol),
        deadline=np.float32(min(t0 + timeout_s, self._deadline[env])),
      )
      self.setpoints, self.commands = _post_rows(sp, self.commands, env, rows, cmd)
      self._futures[env] = (fut, t0)
      self._lock.notify_all()
    return fut

  def tick(self) -> None:
    """One lockstep tick of every active, unpaused env; resolves finished commands, closes envs
    whose monitor is done, which reached their deadline or faulted."""
    with self._tick_mutex:
      self._tick_locked()
    if self.on_tick is not None:
      self.on_tick(self)

  def _tick_locked(self) -> None:
    with self._lock:
      active = jp.asarray(~self._paused)
      armed = jp.asarray(self._armed) if self.ticks_per_call > 1 else None
      sp, cmds, task, ms = self.setpoints, self.commands, self.env_task, self.mstate
      ws, cs = self.wstate, self.cstate
    if self.ticks_per_call > 1:
      ws, cs, ms, status, errors, done = self._multi(sp, cmds, ws, cs, active, task, ms, armed)
    else:
      ws, cs, ms, status, errors, done = self._tick(sp, cmds, ws, cs, active, task, ms)
    status, errors, done = jax.device_get((status, errors, done))
    with self._lock:
      self.wstate, self.cstate, self.mstate = ws, cs, ms
      self.ticks += 1
      self._monitor_done = done.copy()
      self._refresh_host_state()
      finished = [env for env in self._futures if status[env] != RUNNING]
      if finished:
        ended = np.zeros(self.num_envs, dtype=bool)
        ended[finished] = True
        self.commands = _idle_rows(self.commands, ended)
      for env in finished:
        fut, t0 = self._futures.pop(env)
        t = self.sim_time(env)
        fut.set_result(
          CommandResult(
            status=STATUS_NAMES[int(status[env])],
            sim_time=t,
            elapsed=t - t0,
            errors=dict(zip(self._ERROR_NAMES, map(float, errors[env]), strict=True)),
          )
        )
      faulted = [bool(h["faulted"]) for h in self._host_state]  # refreshed above
      for env in range(self.num_envs):
        if env in self._closed:
          continue
        if faulted[env]:
          self._close_locked(env, "fault")
        elif done[env] and self._armed[env]:
          self._close_locked(env, "success")
        elif self.sim_time(env) >= self._deadline[env] - 1e-6:
          self._close_locked(env, "time limit")

  def _busy(self) -> bool:
    return any(not self._paused[e] for e in self._futures)

  def start(self) -> None:
    """Runs ticks on a background thread whenever an unpaused env has a command."""
    if self._thread is not None:
      return

    def loop():
      while True:
        with self._lock:
          while not self._stop and not self._busy():
            self._lock.wait(timeout=0.5)
          if self._stop:
            return
        try:
          self.tick()
        except Exception as e:  # noqa: BLE001 (a broken tick must not hang every program)
          self.error = e
          with self._lock:
            for env in range(self.num_envs):
              self._close_locked(env, f"stepper error: {type(e).__name__}: {e}")
            self._stop = True
          return

    self._stop = False
    self._thread = threading.Thread(target=loop, name="aquacap-stepper", daemon=True)
    self._thread.start()

  def stop(self) -> None:
    with self._lock:
      self._stop = True
      self._lock.notify_all()
      pending = list(self._futures.items())
      self._futures.clear()
    if self._thread is not None:
      self._thread.join(timeout=60)
      self._thread = None
    for env, (fut, t0) in pending:
      fut.set_result(CommandResult("cancelled", self.sim_time(env), self.sim_time(env) - t0, {}))


def host_cpu() -> Any:
  """The CPU device the agents' work goes to. An accelerator's host has one. A process of several
  CPU devices (forced host devices, as the tests run) puts its batch on the first: the last keeps
  the agents off it."""
  return jax.devices("cpu")[-1]


def resolve_host_device(host_device: Any) -> Any:
  """MjxBatchBackend's host_device: "auto" is None (no mirror: see MjxBatchBackend, measured
  slower on a GPU); None or a jax Device is taken as given."""
  if isinstance(host_device, str):
    if host_device != "auto":
      raise ValueError(f'host_device must be "auto", None or a jax Device, got {host_device!r}')
    return None
  if host_device is not None and not isinstance(host_device, jax.Device):
    raise ValueError(f'host_device must be "auto", None or a jax Device, got {host_device!r}')
  return host_device


def frames_quat_nwu_to_ned(q_nwu: np.ndarray) -> np.ndarray:
  """(4,) world-NWU body quaternion of a level-yawed body -> NED/FRD (host side, numpy)."""
  return np.asarray(frames.quat_nwu_to_ned(jp.asarray(q_nwu)), dtype=np.float64)
