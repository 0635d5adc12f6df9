"""Manipulation primitives (robot/manipulation.py) on the MJX backend: argument checks, refusals
with reasons, and full grasps through the primitives with the privileged estimate source, judged
by the task grader (tasks/grading.py grasp_update: lifted >= 5 cm and held 5 s) and by the slip of
the object in the gripper over 20 s of lifted station keeping; the side grasps also by MuJoCo's
gripper-floor contacts (the scene pairs the pads and the Hand-E body with the floor, as the task
families' scenes do).

One compiled scene holds one object of every class the grasp tasks use (models/tasks/paper.toml
[objects]: red/blue = objects.toml `target` standing, pipe0 = `pipe` lying, pipe1 = a shorter,
thinner `pipe` standing; blue differs from red in colour only), 3 m apart on the floor. Envs 0-2 of
the batch grasp object i each in still water; env 3 grasps the red target again in a current along
the approach and lifts it as far as the transfer task does. All four share one compile.
"""

from __future__ import annotations

import math
import threading

import jax
import jax.numpy as jp
import mujoco
import numpy as np
import pytest

from aquacap_mjx.robot import api as api_lib
from aquacap_mjx.robot import control_law
from aquacap_mjx.robot import stepper as st
from aquacap_mjx.sim import contacts, frames, scene, world
from aquacap_mjx.tasks import grading

FLOOR = 1.2  # m, NED depth of the floor; the vehicle starts 0.5 m deep above the origin
# (name, kind, axis, NED position of the CO, overrides): rests on the floor, 3 m apart east.
OBJECTS = (
  ("target", "target", "z", (0.9, 0.1, FLOOR - 0.0755), {}),
  ("distractor0", "pipe", "y", (0.9, 3.1, FLOOR - 0.0205), {}),
  (
    "distractor1",
    "pipe",
    "z",
    (0.9, 6.1, FLOOR - 0.1255),
    {"length": 0.25, "diameter": 0.035, "mass": 1.048},  # paper.toml [objects.pipe1]
  ),
)
LIFT = 0.1  # m
TRANSFER_LIFT = 0.3  # m: the transfer task's lift (llm/heuristic.py LIFT_M)
# Env i of the batch: (object index in OBJECTS, mean current NED m/s, lift m). The vehicle starts
# south of every object, so it heads north to each: env 3's 0.2 m/s flows along its approach, from
# behind. In it the red target's side grasp ended with its axis 7.6 mm toward the palm from the
# pads' middle, past their straight part (then +-6.5 mm), and the squeeze pushed it out of the
# fingers 7.8 s into the 0.3 m lift (2026-12-25, before manipulation.py's ARM_SETTLE;
# transfer_red_shallow trials 0 and 2 lost it so in the Shallow current). With it: +0.6 mm, held.
STILL = (0.0, 0.0, 0.0)
ENVS = ((0, STILL, LIFT), (1, STILL, LIFT), (2, STILL, LIFT), (0, (0.2, 0.0, 0.0), TRANSFER_LIFT))
CLASSES = ("red target", "pipe0 (lying)", "pipe1 (standing)", "red target, 0.2 m/s along")
HOLD_S = 20.0  # s of lifted station keeping the brief asks for
LOW_M = 0.41  # m above the floor the lying pipe's align starts from (pick_pipe0_shallow trial 0)


def _scene_config() -> scene.SceneConfig:
  objs = tuple(
    scene.ObjectSpec(
      name=n, kind=k, axis=a, pos_ned=p, color="red" if k == "target" else "orange", **o
    )
    for n, k, a, p, o in OBJECTS
  )
  # gripper_floor: the pads and the Hand-E body collide with the floor, as in the task families'
  # scenes (scene.py family configs), so a grasp that puts them on the floor is felt and counted.
  return scene.SceneConfig(
    name="manip_test",
    arm=True,
    floor_depth=FLOOR,
    objects=objs,
    vehicle_pos_ned=(0.0, 0.0, 0.5),
    gripper_floor=True,
  )


def _grader(w: world.World, num_envs: int) -> st.Monitor:
  """The task grader (grading.grasp_update, the paper's grasp criterion) for env i's object,
  with `held` as the trial runner defines it: both finger pads touch the object's geom; and
  `floor_ticks`, the control ticks so far with a gripper geom (scene.GRIPPER_FLOOR_GEOMS) in
  contact with the floor, from MuJoCo's contact list."""
  sc = w.scene
  cfg = grading.GraspConfig(control_dt=w.config.control_dt, lift_m=0.05, hold_s=5.0)
  bodies = jp.asarray(sc.object_bodies)
  geoms = jp.asarray(sc.object_geoms)
  pads = [int(w.mj_model.geom(n).id) for n in scene.FINGER_PADS]
  f = jp.asarray(frames.F, jp.float32)
  floor = int(w.mj_model.geom("floor").id)
  grip = jp.asarray([int(w.mj_model.geom(n).id) for n in scene.GRIPPER_FLOOR_GEOMS])

  def on_floor(ws):
    return contacts.touching(ws.data, floor, grip)

  def quantities(ws, obj):
    return f @ ws.data.xpos[bodies[obj]], contacts.held(ws.data, pads, geoms[obj])

  def update(ms, ws, task):
    pos, held = quantities(ws, ms["obj"])
    return {
      "obj": ms["obj"],
      "g": grading.grasp_update(cfg, ms["g"], pos, held),
      "floor_ticks": ms["floor_ticks"] + on_floor(ws).astype(jp.int32),
    }

  init = [
    {
      "obj": jp.asarray(ENVS[i][0], jp.int32),
      "g": grading.grasp_init(jp.asarray(OBJECTS[ENVS[i][0]][3], jp.float32)),
      "floor_ticks": jp.asarray(0, jp.int32),
    }
    for i in range(num_envs)
  ]
  # done() stays False: a latched success would end (close) the env, and the test goes on holding.
  return st.Monitor(update=update, done=lambda ms: jp.array(False), state=st.stack(init))


@pytest.fixture(scope="module")
def manip_world():
  return world.World(_scene_config(), world.WorldConfig(current_noise=True))


def _initial_state(w: world.World) -> world.WorldState:
  """Envs 0-2 as make_backend seeds them for 3 envs (seed 0); env 3 takes env 2's noise stream
  (the stream env 3 lost the target in, above) with its own mean current."""
  keys = jax.random.split(jax.random.PRNGKey(0), 3)
  s = jax.vmap(w.reset)(jp.concatenate([keys, keys[2:]]))
  mean = jp.asarray(np.stack([frames.F @ np.asarray(c) for _, c, _ in ENVS]), jp.float32)
  return s.replace(current=mean, current_mean=mean)


@pytest.fixture(scope="module")
def backend(manip_world):
  n = len(ENVS)
  b = control_law.make_backend(
    manip_world, n, monitor=_grader(manip_world, n), initial_state=_initial_state(manip_world)
  )
  b.start()
  yield b
  b.stop()


def _kinematics(w: world.World, backend, env: int) -> mujoco.MjData:
  """MuJoCo's own kinematics (CPU) of env's joint state now."""
  d = mujoco.MjData(w.mj_model)
  d.qpos[:] = np.asarray(backend.env_data(env).qpos)
  mujoco.mj_kinematics(w.mj_model, d)
  return d


def _api(backend, env):
  est = api_lib.PrivilegedEstimates(backend, i_know_this_is_ground_truth=True)
  return api_lib.RobotAPI(backend, env, est)


# -- arguments and refusals ------------------------------------------------------------------------
def test_bad_arguments_raise(backend):
  api = _api(backend, 0)
  t = backend.sim_time(0)
  bad = [
    lambda: api.close_gripper(force=api.limits.max_grip_force + 1.0),
    lambda: api.close_gripper(force=0.0),
    lambda: api.close_gripper(force=float("nan")),
    lambda: api.open_gripper(width=0.06),
    lambda: api.open_gripper(width=-0.01),
    lambda: api.move_arm(d=4.0),  # D's range is 0..3.8 rad
    lambda: api.move_arm(e=-0.1),
    lambda: api.move_arm(c="1.0"),
    lambda: api.move_end_effector(0.6, 0.0, float("inf")),
    lambda: api.move_end_effector(0.6, 0.0, 0.1, frame="camera"),
    lambda: api.move_end_effector(0.6, 0.0, 0.1, approach="up"),
    lambda: api.align_with_target("target", height=-0.1),
    lambda: api.align_with_target("", height=0.0),
    lambda: api.lift(height=0.0),
    lambda: api.lift(height=5.0),
    lambda: api.place(0.0, 0.0, True),
  ]
  for call in bad:
    with pytest.raises(api_lib.RobotAPIError):
      call()
  assert backend.sim_time(0) == t  # nothing moved


def test_unreachable_end_effector_targets_are_refused_with_a_reason(backend):
  api = _api(backend, 0)
  t = backend.sim_time(0)
  far = api.move_end_effector(2.0, 0.0, 0.3)
  assert not far.ok and "beyond its reach" in far.reason, far
  inside = api.move_end_effector(0.0, 0.0, 0.0)
  assert not inside.ok and "inside the hull" in inside.reason, inside
  # A world-frame goal 3 m away is as far out of reach.
  v = backend.state(0)["vehicle"][:3]
  world_far = api.move_end_effector(v[0] + 3.0, v[1], v[2], frame="world")
  assert not world_far.ok and "beyond its reach" in world_far.reason, world_far
  # A joint pose that would put the grasp centre inside the hull is refused too.
  folded = api.move_arm(e=0.0, d=0.0, c=0.0)  # folded back over the mount: (0.09, 0, -0.06) m
  assert not folded.ok and "inside the hull" in folded.reason, folded
  assert backend.sim_time(0) == t  # refusals take no sim time


def test_gripper_state_gives_the_grasp_centre_between_the_pads(backend, manip_world):
  """grasp_center_frd against MuJoCo's own kinematics (CPU): the midpoint of the two finger pads,
  in the vehicle body frame FRD, after an arm move to a known body-frame point."""
  api = _api(backend, 2)
  goal = (0.55, 0.05, 0.15)
  r = api.move_end_effector(*goal)
  g = api.gripper_state()
  m = manip_world.mj_model
  d = _kinematics(manip_world, backend, 2)
  mid = np.mean([d.geom_xpos[m.geom(n).id] for n in scene.FINGER_PADS], axis=0)
  vb = m.body("vehicle").id
  ref = frames.F @ (d.xmat[vb].reshape(3, 3).T @ (mid - d.xpos[vb]))
  np.testing.assert_allclose(g["grasp_center_frd"], ref, atol=0.005)
  # The approach: from the gripper's base towards the pads, a unit vector.
  base = frames.F @ (d.xmat[vb].reshape(3, 3).T @ (d.xpos[m.body("hande_base").id] - d.xpos[vb]))
  out = (ref - base) / np.linalg.norm(ref - base)
  assert np.linalg.norm(g["approach_frd"]) == pytest.approx(1.0, abs=1e-3)
  assert float(np.dot(g["approach_frd"], out)) > 0.95, (g["approach_frd"], out)
  assert r.ok and np.linalg.norm(np.asarray(g["grasp_center_frd"]) - goal) < 0.012, (r, g)


def test_align_depth_moves_the_vehicle_goal_along_the_approach(backend, manip_world):
  """`depth` (a grasp that closed on nothing, corrected) moves the alignment's vehicle goal that
  far along the fingers' approach: forward toward a standing target (the heading from the vehicle
  to it), down onto a lying one. The motions are not run: the arm's post succeeds at once and the
  vehicle's is recorded and refused, so only the goal's geometry is compared."""
  from aquacap_mjx.robot.api import Result

  with pytest.raises(api_lib.RobotAPIError, match="depth must be within"):
    _api(backend, 0).align_with_target("target", depth=0.1)
  done = Result(True, "ok", {}, 0.0, {})
  for env, want_dir in ((0, "forward"), (1, "down")):
    name = OBJECTS[ENVS[env][0]][0]
    goals = {}
    for depth in (0.0, 0.03):
      api = _api(backend, env)
      api.open_gripper = lambda *a, **k: done
      api._post_arm = lambda *a, **k: done
      posted = []

      def vehicle(name, args, pos, *a, _posted=posted, **k):
        _posted.append((name, np.asarray(pos, np.float64)))
        return Result(False, "test: not moved", {}, 0.0, {})

      api._post_vehicle = vehicle
      r = api.align_with_target(name, depth=depth)
      assert not r.ok and r.reason == "vehicle: test: not moved", r
      goals[depth] = dict(posted)["align_with_target/vehicle"]
    if want_dir == "forward":
      d = _kinematics(manip_world, backend, env)
      obj = frames.F @ d.xpos[manip_world.mj_model.body(name).id]
      v = np.asarray(backend.state(env)["vehicle"][:3], np.float64)
      yaw = math.atan2(obj[1] - v[1], obj[0] - v[0])
      want = 0.03 * np.array([math.cos(yaw), math.sin(yaw), 0.0])
    else:
      want = np.array([0.0, 0.0, 0.03])
    np.testing.assert_allclose(goals[0.03] - goals[0.0], want, atol=1e-6)


# -- full grasps -----------------------------------------------------------------------------------
def _crossing(w: world.World, backend, env: int, name: str) -> float:
  """Where the object's axis crosses the finger pads, m along the approach from the pads' middle
  (+ out of the jaws, - toward the palm): the closest points of the pad capsules' mid-line and the
  object's axis, from MuJoCo's own kinematics (CPU) of the env's joint state."""
  m = w.mj_model
  d = _kinematics(w, backend, env)
  pads = [m.geom(n).id for n in scene.FINGER_PADS]
  mid = np.mean([d.geom_xpos[g] for g in pads], axis=0)
  ap = d.geom_xmat[pads[0]].reshape(3, 3)[:, 2]  # a capsule's axis: along the approach
  ap = ap if ap @ (mid - d.xpos[m.body("hande_base").id]) > 0 else -ap
  body = m.body(name).id
  ax = d.xmat[body].reshape(3, 3)[:, 2]  # the cylinder's axis
  w0 = mid - d.xpos[body]
  b = float(ap @ ax)
  return float((b * (ax @ w0) - ap @ w0) / (1.0 - b * b))


def _grasp_program(w, backend, env, out):
  api = _api(backend, env)
  name = OBJECTS[ENVS[env][0]][0]
  lift = ENVS[env][2]
  rec = {"steps": []}
  out[env] = rec

  def log(step, r):
    rec["steps"].append((step, r.ok, r.reason, r.elapsed_s, r.errors, r.data.get("gripper")))
    return r

  try:
    log("settle", api.hold_station(1.0))
    rec["p0"] = np.asarray(backend.object_pose(env, name)[:3]).copy()
    log("approach", api.approach_target(name, standoff=0.8))
    if CLASSES[env] == "pipe0 (lying)":
      # From LOW_M above the floor (where an approach that keeps a lying target in the front
      # camera's view ends): the top grasp's arm hangs about 0.5 m below the hull, so the align
      # must rise before moving it out. (This flat floor does not jam the arm even from 0.3 m
      # without the rise, tried: the Shallow trial's did, so the order itself is what is checked.)
      v = api._vehicle()
      log("low", api.move_to(float(v[0]), float(v[1]), FLOOR - LOW_M, timeout=20.0))
      rec["low_z"] = float(api._vehicle()[2])
    n_calls = len(api.calls)
    floor_ticks = [int(backend.monitor_state(env)["floor_ticks"])]
    log("align", api.align_with_target(name))
    rec["align_calls"] = [(c["primitive"], c["result"]["reason"]) for c in api.calls[n_calls:]]
    rec["close"] = log("close", api.close_gripper())
    floor_ticks.append(int(backend.monitor_state(env)["floor_ticks"]))
    rec["floor_ticks"] = floor_ticks  # before the align, after the close

    def rel():
      gc, _ = api._grasp_center()
      vp, vr = api._vehicle_pose()
      return vr.T @ (np.asarray(backend.object_pose(env, name)[:3]) - vp) - gc

    rec["rel0"] = rel()
    rec["crossing"] = [_crossing(w, backend, env, name)]  # after the close, then per hold
    rec["t_lift0"] = backend.sim_time(env)
    rec["lift"] = log("lift", api.lift(lift))
    rec["holds"] = []
    for _ in range(int(HOLD_S / 5.0)):
      api.hold_station(5.0)
      g = api.gripper_state()
      p = np.asarray(backend.object_pose(env, name)[:3])
      rec["holds"].append(
        (g["holding"], float(np.linalg.norm(rel() - rec["rel0"])), float(rec["p0"][2] - p[2]))
      )
      rec["crossing"].append(_crossing(w, backend, env, name))
    rec["grader"] = backend.monitor_state(env)["g"]
  except Exception as e:  # recorded; the test asserts on it
    rec["error"] = repr(e)


@pytest.fixture(scope="module")
def grasps(manip_world, backend):
  out: dict[int, dict] = {}
  threads = [
    threading.Thread(target=_grasp_program, args=(manip_world, backend, i, out))
    for i in range(len(ENVS))
  ]
  for t in threads:
    t.start()
  for t in threads:
    t.join(timeout=3600)
  for i, cls in enumerate(CLASSES):
    r = out.get(i, {})
    print(f"\n{cls}:")
    for s in r.get("steps", []):
      print("  ", s)
    for k, h in enumerate(r.get("holds", [])):
      print(
        f"   {5 * (k + 1):3d} s lifted: holding {h[0]}, slip {h[1] * 1000:.1f} mm, "
        f"lift {h[2] * 100:.1f} cm"
      )
    if "crossing" in r:
      c = ", ".join(f"{v * 1000:+.1f}" for v in r["crossing"])
      print(f"   axis across the pads, mm from their middle (close, then per hold): {c}")
    if "floor_ticks" in r:
      print(
        f"   gripper-floor contact ticks: before align {r['floor_ticks'][0]}, after close "
        f"{r['floor_ticks'][1]}"
      )
    if "grader" in r:
      g = r["grader"]
      print(f"   grader: success {bool(g.success)}, max lift {float(g.max_lift) * 100:.1f} cm")
    if "error" in r:
      print("   error:", r["error"])
  return out


@pytest.mark.slow
@pytest.mark.parametrize("env", range(len(ENVS)), ids=CLASSES)
def test_grasp_lift_and_hold_through_the_primitives(grasps, env):
  """approach -> align -> close -> lift (10 cm; env 3: 30 cm) -> still held 5 s later, lifted
  >= 5 cm, and the task grader (lifted >= 5 cm and held 5 s) reports success after the lift
  began."""
  r = grasps[env]
  assert "error" not in r, r.get("error")
  if "low_z" in r:  # the align started LOW_M above the floor: it rose before moving the arm,
    assert abs(FLOOR - r["low_z"] - LOW_M) < 0.05, r["low_z"]  # which got there (no timeout)
    names = [n for n, _ in r["align_calls"]]
    assert names.index("align_with_target/rise") < names.index("align_with_target/arm"), names
    assert dict(r["align_calls"])["align_with_target/arm"] == "ok", r["align_calls"]
  assert r["close"].ok and r["close"].data["gripper"]["holding"], r["close"]
  assert r["lift"].ok, r["lift"]
  holding, _slip, lift = r["holds"][0]
  assert holding and lift >= 0.05
  # The arm keeps its pose under the object's weight (lift() cancels the servos' sag: pipe1's
  # 7.9 N sagged the pads 6.7 cm), so the object rises with the vehicle, up to its slip.
  assert lift >= ENVS[env][2] - 0.01, lift
  g = r["grader"]
  assert bool(g.success)
  assert float(g.max_lift) >= 0.05
  # Success came 5 s or more after the lift began (lifted 5 cm, then held 5 s), not before it:
  # the grader counts 0.02 s control ticks from t = 0.
  assert float(g.success_tick) * 0.02 >= r["t_lift0"] + 5.0
  assert math.isfinite(float(g.max_lift))


SIDE = [i for i, e in enumerate(ENVS) if OBJECTS[e[0]][2] == "z"]  # standing objects: side grasps


@pytest.mark.slow
@pytest.mark.parametrize("env", SIDE, ids=[CLASSES[i] for i in SIDE])
def test_a_side_grasp_keeps_the_gripper_off_the_floor(grasps, env):
  """The standing targets' side grasps (their centres 7.55 and 12.55 cm above the floor): from
  the align's start to the end of the close, no finger pad and not the Hand-E body touches the
  floor in MuJoCo's contacts. (Without manipulation.py's SIDE_PREGRASP_RISE and SIDE_GRASP_RISE the
  body's rear hangs 8.8 cm below the grasp centre at the pre-grasp, under the red target's centre
  height: it lay on the floor and the move in timed out, pick_red_factory trial 1. Checked
  2026-12-24 with both rises set to 0: the red target's align and close had 312 control ticks
  with a gripper geom on the floor and the close found nothing between the pads; pipe1, whose
  centre is 5 cm higher, had none.)"""
  r = grasps[env]
  assert "error" not in r, r.get("error")
  before, after = r["floor_ticks"]
  assert after == before, f"{after - before} control ticks with a gripper geom on the floor"


@pytest.mark.slow
@pytest.mark.parametrize("env", range(len(ENVS)), ids=CLASSES)
def test_held_for_20_s_of_lifted_station_keeping(grasps, env):
  """20 s of lifted station keeping: held all along and the object moves < 5 mm in the gripper.
  (Measured 2026-12-14: red target 3.7 mm, pipe0 1.6 mm, pipe1 2.2 mm after 20 s, mostly down
  along the pads under the weight; before sim/collide.py the objects crept out at ~1 mm/s and were
  lost, and before the floor's rolling friction pipe0 rolled away from the top grasp.)"""
  r = grasps[env]
  assert "error" not in r and len(r.get("holds", [])) == int(HOLD_S / 5.0)
  # pipe1 is now a 1.048 kg steel pipe (7.9 N in water, was 1.4 N): the contacts' soft-friction
  # creep grows with the load, and it slid 7.1 mm down through the pads in 20 s (2026-12-14),
  # along its own 0.25 m length, still squeezed with 65 N per pad; allowed 10 mm.
  # Env 3's 0.3 m lift takes 6 s more at 0.05 m/s, under the same creep (the red target's
  # ~0.2 mm/s): 5.4 mm after 20 s (2026-12-25); allowed 7 mm.
  limit = {2: 0.010, 3: 0.007}.get(env, 0.005)
  for holding, slip, lift in r["holds"]:
    assert holding and slip < limit and lift >= 0.05


@pytest.mark.slow
@pytest.mark.parametrize("env", range(len(ENVS)), ids=CLASSES)
def test_the_object_sits_on_the_pads_straight_part(grasps, env, manip_world):
  """After the close, the object's axis crosses the finger pads within 4 mm of their middle along
  the approach, and stays on their straight part (the capsules' segment, +-8.5 mm, read from the
  model) through the lift and 20 s of holding. Off it, on the capsules' rounded ends, the
  contact normal tilts toward the palm and the squeeze pushes the object further in, out of the
  fingers: env 3 before manipulation.py's ARM_SETTLE (see ENVS)."""
  r = grasps[env]
  assert "error" not in r and len(r.get("crossing", [])) == 1 + int(HOLD_S / 5.0), r.get("error")
  m = manip_world.mj_model
  half = float(m.geom_size[m.geom(scene.FINGER_PADS[0]).id][1])  # the capsule's half-length
  assert half == pytest.approx(0.0085)  # models/alpha5_hande.xml: fromto z 0.0285..0.0455
  close, *held = r["crossing"]
  assert abs(close) <= 0.004, f"{close * 1000:+.1f} mm from the pads' middle after the close"
  for c in held:
    assert abs(c) < half, f"{c * 1000:+.1f} mm: off the pads' straight part"


class _HiddenUntil:
  """The privileged estimates, not visible before sim time `until`: a wrist fit that comes and
  goes between frames (manipulation.py ALIGN_REACQUIRE_S)."""

  name = "privileged"

  def __init__(self, backend, until):
    self._b, self.until = backend, until
    self._p = api_lib.PrivilegedEstimates(backend, i_know_this_is_ground_truth=True)

  def estimate(self, env, target):
    if self._b.sim_time(env) < self.until:
      return api_lib.TargetEstimate(False, None, None, 0.0, self.name)
    return self._p.estimate(env, target)


def test_align_looks_again_for_a_target_not_visible_at_its_start(backend):
  """Last in the file: it moves env 1's arm (after its grasp tests, where those run)."""
  env, name = 1, OBJECTS[ENVS[1][0]][0]
  # Never visible: it holds station for ALIGN_REACQUIRE_S (1 s), then fails without moving.
  api = api_lib.RobotAPI(backend, env, _HiddenUntil(backend, math.inf))
  q0 = np.asarray(backend.state(env)["arm_q"]).copy()
  r = api.align_with_target(name)
  assert not r.ok and r.reason == "target not visible", r
  # Looks last a backend tick or more, so the last one may end up to a tick past 1 s.
  assert 1.0 - 1e-6 <= r.elapsed_s <= 1.0 + 0.25, r
  assert {c["primitive"] for c in api.calls} == {"align_with_target/look"}
  np.testing.assert_allclose(np.asarray(backend.state(env)["arm_q"]), q0, atol=0.02)
  # Visible from 0.25 s on: it looks until then, then the align goes on (a 2 s timeout stops it in
  # its moves, whatever they are).
  t0 = backend.sim_time(env)
  api = api_lib.RobotAPI(backend, env, _HiddenUntil(backend, t0 + 0.25))
  r = api.align_with_target(name, timeout=2.0)
  names = [c["primitive"] for c in api.calls]
  assert r.reason != "target not visible", r
  looks = names.count("align_with_target/look")
  assert looks >= 2 and names[:looks] == ["align_with_target/look"] * looks, names
  assert len(names) > looks, names
  # It stopped at the first look that ended with the target visible (a look lasts the backend's
  # tick or more, 0.1 s at least).
  looked = [c["result"]["elapsed_s"] for c in api.calls[:looks]]
  assert sum(looked[:-1]) < 0.25 <= sum(looked) + 1e-6, looked


def test_a_line_that_never_arrives_ends_with_its_distance(backend, monkeypatch):
  """A straight arm line whose goal jumps between two points 10 cm apart at every reading (as
  between a toppled target's two fits) uses up its waypoints and ends saying how far it is from
  the goal, measured from the grasp centre's state after it (it said nan before)."""
  from aquacap_mjx.robot import manipulation

  monkeypatch.setattr(manipulation, "LINE_MAX_WAYPOINTS", 4)
  api = _api(backend, 1)
  # From a known arm pose between the two goals (the tests before may leave the arm anywhere, on
  # another elbow branch, where the line would be refused at once).
  home = scene.ARM_HOME
  r = api.move_arm(home["alpha_e"], home["alpha_d"], home["alpha_c"], home["alpha_b"], timeout=30.0)
  assert r.ok, r
  c = np.asarray(api.gripper_state()["grasp_center_frd"])  # (0.604, 0, 0.076) at home
  goals = [c + [-0.02, -0.05, 0.0], c + [-0.02, 0.05, 0.0]]
  n = [0]

  def goal():
    n[0] += 1
    return goals[n[0] % 2]

  r, dist = api._line("test_line", goal, None, backend.sim_time(1) + 20.0, fine=False)
  assert r is not None and math.isfinite(dist), (r, dist)
  here = np.asarray(api.gripper_state()["grasp_center_frd"])
  assert dist == pytest.approx(float(np.linalg.norm(goals[n[0] % 2] - here)), abs=0.002)
  assert n[0] >= 5  # four waypoints and the final reading
