"""Vehicle controller: feed-forward terms against hand-derived Fossen values, the control law's
modes and limits, and closed-loop step responses in a 0.2 m/s current (open water; with the arm:
slow tests), and, with the arm, turns in place in the Sea's 0.49 m/s current.

Step figures are printed (pytest -s shows them): settling time to 5 cm / 2 deg, overshoot,
cross-axis deviation, tilt, peak speed and the least allocation scale.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from aquacap_mjx.control import vehicle as vc
from aquacap_mjx.sim import frames, hydro, params, scene, world
from tests.control import closed_loop as cl

SECONDS = cl.WARM_UP + 12.0
MAX_SETTLE = 8.0  # s, the requirement
MAX_OVERSHOOT = 0.10  # m
MAX_YAW_OVERSHOOT = 2.0  # deg: the settling band; a heading step must not leave it on the far side
G = 9.81


def _skew(v):
  return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _rot(roll, pitch, yaw):
  """Fossen's R_zyx (body FRD -> NED), written out independently of the library."""
  cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (math.cos, math.sin))
  return np.array(
    [
      [cy * cp, -sy * cr + cy * sp * sr, sy * sr + cy * cr * sp],
      [sy * cp, cy * cr + sr * sp * sy, -cy * sr + sp * sy * cr],
      [-sp, cp * sr, cp * cr],
    ]
  )


def _quat(roll, pitch, yaw):
  cr, sr = math.cos(roll / 2), math.sin(roll / 2)
  cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
  cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
  return np.array(
    [
      cr * cp * cy + sr * sp * sy,
      sr * cp * cy - cr * sp * sy,
      cr * sp * cy + sr * cp * sy,
      cr * cp * sy - sr * sp * cy,
    ]
  )


@pytest.fixture(scope="module")
def bare_params(open_water_current):
  return vc.vehicle_params(open_water_current)


# -- feed-forward terms ----------------------------------------------------------------------------
def test_inertia_is_fossens_rigid_body_plus_added_mass(bare_params):
  """M = M_RB + M_A about CO (Fossen 2011, eq. 3.44) from the toml values, not from the library."""
  m, r_g = 11.5, np.array([0.0, 0.0, 0.02])
  i_o = np.diag([0.16] * 3) - m * _skew(r_g) @ _skew(r_g)
  m_rb = np.block([[m * np.eye(3), -m * _skew(r_g)], [m * _skew(r_g), i_o]])
  m_a = np.diag([5.5, 12.7, 14.57, 0.12, 0.12, 0.12])
  np.testing.assert_allclose(np.asarray(bare_params.inertia), m_rb + m_a, atol=1e-5)


def test_restoring_feedforward_cancels_weight_and_buoyancy(bare_params):
  """Fossen's g(eta): W = 112.8 N (m g), B = 114.8 N, r_g = (0, 0, 0.02), r_b = 0, any attitude."""
  wgt, buoy = 11.5 * G, 114.8
  assert float(bare_params.buoyancy) == pytest.approx(buoy, rel=1e-6)
  assert float(bare_params.weight) == pytest.approx(wgt, rel=1e-6)
  rng = np.random.default_rng(0)
  for roll, pitch, yaw in rng.uniform(-1.2, 1.2, (20, 3)):
    th, ph = pitch, roll
    g_eta = np.array(
      [  # Fossen 2011, eq. 4.6 with x_g = y_g = 0, r_b = 0
        (wgt - buoy) * math.sin(th),
        -(wgt - buoy) * math.cos(th) * math.sin(ph),
        -(wgt - buoy) * math.cos(th) * math.cos(ph),
        0.02 * wgt * math.cos(th) * math.sin(ph),
        0.02 * wgt * math.sin(th),
        0.0,
      ]
    )
    ff = vc.restoring_feedforward(bare_params, jp.asarray(_rot(roll, pitch, yaw), jp.float32))
    np.testing.assert_allclose(np.asarray(ff), g_eta, atol=1e-4)


def test_robot_restoring_terms_include_the_arm_and_trim():
  """With the arm, the robot keeps the bare vehicle's +2 N net buoyancy and floats level at home."""
  w = world.World(scene.SceneConfig(name="arm_open", arm=True))
  vp = vc.vehicle_params(w)
  links = params._load("alpha5")["links"]
  arm_mass = sum(float(v["mass"]) for v in links.values())
  assert float(vp.weight) == pytest.approx((11.5 + arm_mass) * G, rel=1e-5)
  assert float(vp.buoyancy - vp.weight) == pytest.approx(114.8 - 11.5 * G, abs=1e-3)
  moment = np.asarray(vp.weight_moment - vp.buoyancy_moment)
  np.testing.assert_allclose(moment[:2], 0.0, atol=1e-4)  # level trim (scene.trimmed_vehicle)
  assert moment[2] > 0.0  # CoG below CoB: self-righting
  # The jax path (MJX data after kinematics, here MuJoCo C's put on the device) gives the host
  # values.
  d = mujoco.MjData(w.mj_model)
  d.qpos[:] = w.scene.home_qpos
  mujoco.mj_kinematics(w.mj_model, d)
  vp2 = vc.with_arm_pose(w, vp, mjx.put_data(w.mj_model, d))
  for a, b in [(vp.weight, vp2.weight), (vp.buoyancy, vp2.buoyancy)]:
    assert float(a) == pytest.approx(float(b), rel=1e-5)
  np.testing.assert_allclose(np.asarray(vp2.weight_moment), np.asarray(vp.weight_moment), atol=1e-4)
  np.testing.assert_allclose(
    np.asarray(vp2.buoyancy_moment), np.asarray(vp.buoyancy_moment), atol=1e-4
  )


@pytest.mark.parametrize("arm", [False, True])
def test_feedforward_cancels_the_sims_gravity_and_buoyancy(arm):
  """At rest in still water the sim's only loads on the vehicle's free joint are gravity (MuJoCo C's
  qfrc_bias) and buoyancy (hydro_terms); the feed-forward must be their negative, at any attitude
  and, with the arm, with the arm's links and the trim foam counted."""
  w = world.World(scene.SceneConfig(name="ff", arm=arm), world.WorldConfig(current_noise=False))
  vp = vc.vehicle_params(w)
  m = w.mj_model
  rng = np.random.default_rng(1)
  for roll, pitch, yaw in rng.uniform(-0.6, 0.6, (3, 3)):
    d = mujoco.MjData(m)
    d.qpos[:] = w.scene.home_qpos
    d.qpos[3:7] = frames.quat_ned_to_nwu(_quat(roll, pitch, yaw))
    mujoco.mj_forward(m, d)
    dj = mjx.put_data(m, d)
    terms = hydro.hydro_terms(w.mjx_model, w.hydro, dj, jp.zeros((w.hydro.num_bodies, 3)))
    qfrc = (
      np.asarray(terms.qfrc)[:6] - d.qfrc_bias[:6]
    )  # free joint: world force, body torque (FLU)
    rot = d.xmat[w.scene.vehicle_body].reshape(3, 3)
    load = frames.twist_frd_to_flu(np.concatenate([rot.T @ qfrc[:3], qfrc[3:]]))
    ff = vc.restoring_feedforward(vp, jp.asarray(_rot(roll, pitch, yaw), jp.float32))
    np.testing.assert_allclose(np.asarray(ff), -load, atol=2e-3)


# -- the control law, open loop --------------------------------------------------------------------
def _state(pos=(0, 0, 0), euler=(0, 0, 0), nu=(0, 0, 0, 0, 0, 0)):
  return jp.asarray(np.concatenate([pos, _quat(*euler), nu]), jp.float32)


def test_speed_and_rate_limits_cap_the_setpoints(bare_params):
  cfg = vc.default_config()
  far = vc.station_keeping((30.0, -40.0, 10.0), math.pi)
  _, _, info = vc.vehicle_control(cfg, bare_params, vc.init_state(), _state(), far, 0.02)
  assert float(jp.linalg.norm(info["vel_setpoint"])) == pytest.approx(cfg.max_speed, rel=1e-5)
  direction = np.array([30.0, -40.0, 10.0]) / np.linalg.norm([30.0, -40.0, 10.0])
  np.testing.assert_allclose(np.asarray(info["vel_setpoint"]) / 0.5, direction, atol=1e-5)
  assert float(info["rate_setpoint"][2]) == pytest.approx(
    -cfg.max_yaw_rate, rel=1e-5
  )  # shorter way
  slow = vc.waypoint((30.0, 0.0, 0.0), 0.0, speed=0.2)
  _, _, info = vc.vehicle_control(cfg, bare_params, vc.init_state(), _state(), slow, 0.02)
  assert float(jp.linalg.norm(info["vel_setpoint"])) == pytest.approx(0.2, rel=1e-5)


def test_free_axes_get_no_feedback(bare_params):
  """Heading hold only: a position error and a velocity give no force beyond the feed-forwards."""
  cfg = vc.default_config()
  x = _state(pos=(1.0, 2.0, 3.0), nu=(0.3, -0.2, 0.1, 0, 0, 0))
  _, wrench, _ = vc.vehicle_control(
    cfg, bare_params, vc.init_state(), x, vc.heading_hold(0.0), 0.02
  )
  ff = vc.restoring_feedforward(bare_params, jp.eye(3)) + hydro.added_mass_coriolis(
    bare_params.added_mass, x[7:13]
  )
  np.testing.assert_allclose(np.asarray(wrench), np.asarray(ff), atol=1e-4)
  # Depth hold pushes down (FRD +z) toward a deeper target, nothing along x and y.
  _, wrench, _ = vc.vehicle_control(
    cfg, bare_params, vc.init_state(), _state(), vc.depth_hold(1.0), 0.02
  )
  ff = vc.restoring_feedforward(bare_params, jp.eye(3))
  assert float(wrench[2] - ff[2]) > 1.0
  np.testing.assert_allclose(np.asarray(wrench[:2]), 0.0, atol=1e-4)


def test_integral_runs_only_near_the_target(bare_params):
  cfg = vc.default_config()
  tgt = vc.station_keeping((0.0, 0.0, 0.0), 0.0)
  s, _, _ = vc.vehicle_control(
    cfg, bare_params, vc.init_state(), _state(pos=(0.5, 0, 0)), tgt, 0.02
  )
  np.testing.assert_array_equal(np.asarray(s.lin_integral), 0.0)  # outside integral_zone
  s, _, _ = vc.vehicle_control(
    cfg, bare_params, vc.init_state(), _state(pos=(0.02, 0, 0)), tgt, 0.02
  )
  assert float(s.lin_integral[0]) == pytest.approx(-cfg.pos_integral_gain * 0.02 * 0.02, rel=1e-4)


def test_batch_rank_is_refused(bare_params):
  with pytest.raises(ValueError, match="no batch dimension"):
    vc.vehicle_control(
      vc.default_config(),
      bare_params,
      vc.init_state(),
      jp.zeros((2, 13)),
      vc.heading_hold(0.0),
      0.02,
    )


def test_second_call_compiles_nothing(bare_params):
  f = jax.jit(
    jax.vmap(
      lambda x, t: vc.vehicle_control(vc.default_config(), bare_params, vc.init_state(), x, t, 0.02)
    )
  )
  xs = jp.stack([_state(), _state(pos=(1, 0, 0))])
  t1 = cl.stack([vc.station_keeping((0, 0, 1), 0.0), vc.depth_hold(2.0)])
  t2 = cl.stack([vc.waypoint((3, 1, 0), 1.0), vc.velocity_command((0.1, 0, 0))])
  jax.block_until_ready(f(xs, t1))
  compiles = []
  cb = lambda name, *_a, **_k: compiles.append(name) if "compile" in name else None  # noqa: E731
  jax.monitoring.register_event_duration_secs_listener(cb)
  try:
    jax.block_until_ready(f(xs, t2))
  finally:
    jax.monitoring.unregister_event_duration_listener(cb)
  assert not [c for c in compiles if "backend_compile" in c or "jaxpr_to_mlir" in c], compiles


# -- closed loop, open water -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def open_water_rollout(open_water_current):
  return cl.make_rollout(open_water_current, SECONDS)


STEPS_OPEN = {"x": 1.0, "y": 1.0, "z": 1.0, "yaw": math.radians(45.0)}


def _tilted_qpos(w, roll_deg):
  q = np.asarray(w.scene.home_qpos, np.float64).copy()
  # qpos holds MuJoCo's NWU/FLU quaternion; a roll about x is the same rotation in both conventions.
  q[3:7] = [math.cos(math.radians(roll_deg) / 2), math.sin(math.radians(roll_deg) / 2), 0.0, 0.0]
  return q


@pytest.fixture(scope="module")
def open_water_results(open_water_rollout):
  ro = open_water_rollout
  steps = cl.step_cases(STEPS_OPEN, warm=True) + cl.step_cases(STEPS_OPEN, warm=False)
  hold = vc.station_keeping((0.0, 0.0, 0.0), 0.0)
  extra = [
    {"name": "ff level", "first": hold, "feedback": 0.0, "current": (0.0, 0.0, 0.0)},
    {
      "name": "ff tilted",
      "first": hold,
      "feedback": 0.0,
      "current": (0.0, 0.0, 0.0),
      "qpos0": _tilted_qpos(ro.world, 10.0),
    },
    {"name": "waypoint", "first": vc.waypoint((3.0, 0.0, 0.0), 0.0, speed=0.25)},
    {"name": "velocity", "first": vc.velocity_command((0.0, 0.3, 0.0))},
    {"name": "depth", "first": vc.depth_hold(1.0)},
    {"name": "heading", "first": vc.heading_hold(-1.0)},
  ]
  cases = steps + extra
  out = cl.run_cases(ro, cases, seed=1)
  assert not out["faulted"].any()
  rows = cl.step_figures(ro, out, cases)
  print("\n" + cl.format_figures("open water, 0.2 m/s current (no noise)", rows))
  return {
    "out": out,
    "cases": cases,
    "rows": rows,
    "index": {c["name"]: i for i, c in enumerate(cases)},
  }


def _check_steps(rows):
  for r in rows:
    assert r["settle"] < MAX_SETTLE, r
    limit = MAX_YAW_OVERSHOOT if r["axis"] == "yaw" else MAX_OVERSHOOT
    assert r["overshoot"] < limit, r
    tol = math.degrees(cl.SETTLE_YAW_TOL) if r["axis"] == "yaw" else cl.SETTLE_POS_TOL
    assert r["final_error"] < tol / 2, r
    assert r["cross"] < 0.05, r  # the other axes hold within the settling band
    assert r["tilt"] < 10.0, r
    assert r["scale"] == pytest.approx(1.0), r  # no thruster saturation needed


def test_open_water_steps_settle_without_overshoot(open_water_results):
  _check_steps(open_water_results["rows"])


def test_feedforward_alone_holds_the_vehicle(open_water_results):
  """The restoring feed-forward alone, applied as a wrench with no feedback in still water, makes
  the vehicle neutral: it neither rises (+2 N net buoyancy would lift it ~3 m in 16 s) nor rights
  itself from a 10 deg roll."""
  r = open_water_results
  for name, roll in (("ff level", 0.0), ("ff tilted", 10.0)):
    x = r["out"]["x"][r["index"][name]]
    assert np.abs(x[:, :3]).max() < 1e-3, (name, np.abs(x[:, :3]).max(axis=0))
    eul = np.degrees(cl.euler(x[:, 3:7]))
    assert np.abs(eul[:, 0] - roll).max() < 0.05, (name, eul[-1])
    assert np.abs(eul[:, 1:]).max() < 0.05, (name, eul[-1])


def test_modes_track_their_targets(open_water_results, open_water_rollout):
  r = open_water_results
  x = r["out"]["x"]
  late = open_water_rollout.times > 10.0

  def v_ned(tr):
    rot = np.stack([_rot(*e) for e in cl.euler(tr[:, 3:7])])
    return np.einsum("tij,tj->ti", rot, tr[:, 7:10])

  wp = x[r["index"]["waypoint"]]
  assert np.abs(wp[-1, :3] - [3.0, 0.0, 0.0]).max() < 0.05
  # The setpoint is capped at 0.25 m/s over ground; the following current adds to the drag
  # feed-forward's error, so the measured speed may exceed it a little.
  assert np.linalg.norm(v_ned(wp), axis=1).max() < 0.25 * 1.25
  vel = v_ned(x[r["index"]["velocity"]])
  assert np.abs(vel[late] - [0.0, 0.3, 0.0]).max() < 0.03
  depth = x[r["index"]["depth"]]
  assert abs(depth[-1, 2] - 1.0) < 0.02
  assert depth[-1, 0] > 0.5  # x is free: the current carries the vehicle north
  head = x[r["index"]["heading"]]
  assert abs(cl.euler(head[-1:, 3:7])[0, 2] + 1.0) < math.radians(1.0)


# -- closed loop, with the arm (slow: the arm scenes compile for a minute on two cores) ------------
# The Sea scenes' mean current (scenes.toml, up to water.toml's 0.5 m/s cap), here as in
# inspect_pipe_sea trial 2 (0.49 m/s toward 201 deg): across the arm it turns the robot, by a moment
# that depends on the heading, so the new heading's bias must be learnt after every turn.
SEA_CURRENT_NED = (-0.46, -0.18, 0.0)
SEA_HEADINGS_DEG = tuple(range(45, 360, 45))


@pytest.fixture(scope="module")
def arm_open_results(arm_open_current):
  """One batch (one compile) of the arm scene: the 0.2 m/s step cases, and turns in place to
  every 45 deg heading in the Sea's 0.49 m/s current after station keeping at heading 0."""
  ro = cl.make_rollout(arm_open_current, SECONDS)
  steps = {"x": 1.0, "y": 1.0, "z": 1.0, "yaw": math.radians(45.0)}
  cases = cl.step_cases(steps, warm=True) + cl.step_cases(steps, warm=False)
  origin = vc.station_keeping((0.0, 0.0, 0.0), 0.0)
  for h in SEA_HEADINGS_DEG:
    cases.append(
      {
        "name": f"sea turn {h}",
        "turn_deg": h,
        "first": origin,
        "second": vc.station_keeping((0.0, 0.0, 0.0), math.radians(h)),
        "switch": cl.WARM_UP,
        "current": SEA_CURRENT_NED,
      }
    )
  out = cl.run_cases(ro, cases, seed=2)
  return ro, cases, out


@pytest.mark.slow
def test_arm_open_steps_settle_without_overshoot(arm_open_results):
  ro, cases, out = arm_open_results
  assert not out["faulted"].any()
  rows = cl.step_figures(ro, out, cases)
  print("\n" + cl.format_figures("vehicle + arm (no floor), 0.2 m/s current (noise on)", rows))
  _check_steps(rows)
  # The arm holds its home pose (static-load compensation) through every manoeuvre (of the 0.2 m/s
  # cases; the Sea cases, in a current 2.5x as fast, are not held to this bound).
  steps = [i for i, c in enumerate(cases) if "axis" in c]
  assert np.abs(out["arm_q"][steps] - np.asarray(ro.arm.home)).max() < 0.02


@pytest.mark.slow
def test_turns_in_place_settle_at_every_heading_in_the_sea_current(arm_open_results):
  """A turn in place must end within the robot API's heading tolerance (3 deg) wherever the
  current comes from. With the yaw integral confined to 3 deg of the goal, the current's moment
  held the heading 3.8-5.5 deg off at 45, 90 and 225 deg, outside the integral's zone, for good:
  turn_to timed out there and the Sea's searches spent their time turning (inspect_pipe_sea
  trial 2 never found the pipe)."""
  ro, cases, out = arm_open_results
  t = ro.times
  after = t > cl.WARM_UP + 1e-9
  for i, c in enumerate(cases):
    if "turn_deg" not in c:
      continue
    yaw = cl.euler(out["x"][i][after][:, 3:7])[:, 2]
    err = np.degrees(np.abs(np.angle(np.exp(1j * (yaw - math.radians(c["turn_deg"]))))))
    m = cl.step_metrics(t[after] - cl.WARM_UP, err, 0.0, 0.0, math.degrees(cl.SETTLE_YAW_TOL))
    print(c["name"], f"settle {m['settle']:.2f} s, final error {err[-1]:.2f} deg")
    assert m["settle"] < SECONDS - cl.WARM_UP, (c["name"], m)
    assert err[-1] < math.degrees(cl.SETTLE_YAW_TOL), (c["name"], err[-1])


@pytest.mark.slow
def test_grasp_scene_steps_up_without_overshoot(grasp_rollout_results):
  rows = grasp_rollout_results["rows"]
  print(
    "\n" + cl.format_figures("grasp scene (arm, floor 0.15 m below, target), 0.2 m/s current", rows)
  )
  assert rows
  _check_steps(rows)
