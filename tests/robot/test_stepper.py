"""The batched stepper: commands resolve by their predicates, pausing freezes an env bit for bit,
a fault stays in its env."""

from __future__ import annotations

import jax
import jax.numpy as jp
import numpy as np
import pytest

from aquacap_mjx.robot import stepper as st
from aquacap_mjx.sim import world as world_lib

B = 3


def _quat_to_mat(q):
  w, x, y, z = q
  return jp.array(
    [
      [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
  )


def _make(w: world_lib.World, **kw):
  """A deliberately simple test control law: world-frame PD on position (the moving set-point of
  tracking mode, its velocity fed forward) plus buoyancy feed-forward."""

  def control(sp, cs, ws):
    vs = w.vehicle_state_ned(ws.data)
    rot = _quat_to_mat(vs[3:7])  # body FRD -> NED
    v_ned = rot @ vs[7:10]
    goal = sp.vehicle_goal(ws.data.time)
    f_ned = 40.0 * (goal - vs[:3]) + 30.0 * (sp.vehicle_vel - v_ned) + jp.array([0.0, 0.0, 2.0])
    yaw_err = (sp.vehicle_yaw - st.yaw_of(vs[3:7]) + jp.pi) % (2 * jp.pi) - jp.pi
    torque = jp.array([-2.0 * vs[10], -2.0 * vs[11], 4.0 * yaw_err - 2.0 * vs[12]])
    wrench = jp.concatenate([rot.T @ f_ned, torque])
    return w.zero_action().replace(wrench=wrench), cs

  def sp_init(ws):
    vs = w.vehicle_state_ned(ws.data)
    return st.Setpoints(
      vehicle_pos=vs[:3],
      vehicle_yaw=st.yaw_of(vs[3:7]),
      speed_limit=jp.array(0.5),
      arm_q=jp.zeros(0),
      gripper_opening=jp.array(0.0),
      grip_force=jp.array(0.0),
    )

  return st.MjxBatchBackend(w, B, control, lambda ws: jp.zeros(()), sp_init, **kw)


@pytest.fixture(scope="module")
def backend(open_water_world):
  return _make(open_water_world)


def test_a_committed_initial_state_compiles_the_tick_once(open_water_world):
  """Trial states come committed to a device (tasks.suite.commit); the controller state the
  stepper makes does not: mixed, the second tick compiled the whole tick again."""
  w = open_water_world
  keys = jax.random.split(jax.random.PRNGKey(0), B)
  init = jax.device_put(jax.jit(jax.vmap(w.reset))(keys), jax.devices()[0])
  b = _make(w, initial_state=init)
  for _ in range(3):
    b.tick()
  assert b._tick._cache_size() == 1


def test_vehicle_command_resolves_done_and_wait_times_out(backend):
  fut = backend.post(
    0, {"vehicle_pos": [0.5, 0.0, 0.0]}, st.VEHICLE, timeout_s=30.0, pos_tol=0.05, speed_tol=0.05
  )
  for _ in range(400):
    backend.tick()
    if fut.done():
      break
  r = fut.result(timeout=0)
  assert r.status == "done", r
  assert r.errors["position_m"] <= 0.05 and 0 < r.elapsed < 30
  fut2 = backend.post(1, {}, st.WAIT, timeout_s=1.0)
  for _ in range(20):
    backend.tick()
  r2 = fut2.result(timeout=0)
  assert r2.status == "done" and r2.elapsed == pytest.approx(1.0, abs=0.11)
  fut3 = backend.post(2, {"vehicle_pos": [50.0, 0.0, 0.0]}, st.VEHICLE, timeout_s=0.5)
  for _ in range(10):
    backend.tick()
  assert fut3.result(timeout=0).status == "timeout"


def test_pause_leaves_state_bit_identical(backend):
  before = jax.tree_util.tree_map(lambda x: np.asarray(x[1]).copy(), backend.wstate)
  backend.pause(1)
  futs = [backend.post(e, {}, st.WAIT, timeout_s=0.5) for e in (0, 1)]
  for _ in range(8):
    backend.tick()
  after = jax.tree_util.tree_map(lambda x: np.asarray(x[1]), backend.wstate)
  jax.tree_util.tree_map(np.testing.assert_array_equal, before, after)
  assert futs[0].done() and not futs[1].done()
  backend.resume(1)
  for _ in range(8):
    backend.tick()
  assert futs[1].result(timeout=0).status == "done"


def test_fault_is_isolated_and_reported(open_water_world):
  b = _make(open_water_world)
  qvel = b.wstate.data.qvel.at[2, 0].set(jp.nan)
  b.wstate = b.wstate.replace(data=b.wstate.data.replace(qvel=qvel))
  futs = [b.post(e, {"vehicle_pos": [0.2, 0.0, 0.0]}, st.VEHICLE, timeout_s=20.0) for e in range(B)]
  for _ in range(300):
    b.tick()
    if all(f.done() for f in futs):
      break
  results = [f.result(timeout=0) for f in futs]
  assert [r.status for r in results] == ["done", "done", "fault"]


def test_background_thread_serves_blocking_programs(open_water_world):
  b = _make(open_water_world)
  b.start()
  try:
    fut = b.post(0, {}, st.WAIT, timeout_s=0.3)
    assert fut.result(timeout=120).status == "done"
  finally:
    b.stop()
  with pytest.raises(ValueError):
    b.post(0, {}, 99, timeout_s=1.0)
  with pytest.raises(KeyError):
    b.post(0, {"warp_drive": 1.0}, st.WAIT, timeout_s=1.0)


def _tick_counter(w: world_lib.World):
  """A monitor counting the control steps an env took and its largest north position; done once
  it has counted 30 steps (0.6 s)."""

  def update(ms, ws, task):
    x = w.vehicle_state_ned(ws.data)[0]
    return {"steps": ms["steps"] + 1, "max_x": jp.maximum(ms["max_x"], x)}

  state = {"steps": jp.zeros(B, jp.int32), "max_x": jp.full(B, -jp.inf)}
  return st.Monitor(update=update, done=lambda ms: ms["steps"] >= 30, state=state)


def test_monitor_runs_every_control_step_and_pauses_with_its_env(open_water_world):
  b = _make(open_water_world, monitor=_tick_counter(open_water_world))
  b.arm(0, False)  # env 0's monitor may not close it
  b.pause(2)
  futs = [b.post(e, {}, st.WAIT, timeout_s=1.0) for e in range(B)]
  for _ in range(10):
    b.tick()
  ms = [b.monitor_state(e) for e in range(B)]
  # 0.1 s ticks of 0.02 s control steps: 5 steps per tick; env 0 ran 10 ticks.
  assert int(ms[0]["steps"]) == 50
  # env 1 was closed by its monitor at the first tick past 30 steps (6 ticks), then stood still.
  assert b.closed(1) == "success" and int(ms[1]["steps"]) == 30
  assert futs[1].result(timeout=0).status == st.CLOSED
  # env 2 is paused: no step, monitor untouched, command still pending.
  assert int(ms[2]["steps"]) == 0 and not futs[2].done()
  with pytest.raises(st.TrialOver):
    b.post(1, {}, st.WAIT, timeout_s=1.0)
  b.resume(2)


def test_deadline_caps_commands_and_closes_the_env(open_water_world):
  b = _make(open_water_world)
  b.set_deadline(0, 0.3)
  fut = b.post(0, {}, st.WAIT, timeout_s=5.0)
  for _ in range(5):
    b.tick()
  r = fut.result(timeout=0)
  # The command's own deadline is capped at the env's: it ends at 0.3 s, then the env closes.
  assert r.status == "done" and r.sim_time == pytest.approx(0.3, abs=1e-4)
  assert b.closed(0) == "time limit"
  with pytest.raises(st.TrialOver):
    b.post(0, {}, st.WAIT, timeout_s=1.0)
  assert b.closed(1) is None


def test_tracking_setpoint_moves_with_its_velocity(open_water_world):
  """A set-point moving at 0.2 m/s north: the check compares with the moved set-point, and the
  vehicle ends near where the set-point has got to."""
  b = _make(open_water_world)
  x0 = float(b.state(0)["vehicle"][0])
  fut = b.post(
    0,
    {"vehicle_pos": [x0, 0.0, 0.0], "vehicle_vel": [0.2, 0.0, 0.0]},
    st.WAIT,
    timeout_s=6.0,
  )
  for _ in range(70):
    b.tick()
    if fut.done():
      break
  r = fut.result(timeout=0)
  t = r.sim_time
  # Set-point after 6 s: x0 + 1.2 m; the PD law with the velocity fed forward lags it only by the
  # hull's drag at 0.2 m/s over the 40 N/m gain (a few cm).
  goal = x0 + 0.2 * r.elapsed
  assert r.elapsed == pytest.approx(6.0, abs=0.11) and t > 0
  assert float(b.state(0)["vehicle"][0]) == pytest.approx(goal, abs=0.12)
  assert float(b.state(0)["vehicle"][0]) > x0 + 1.0
  # A plain position post resets the velocity: the set-point stops.
  f2 = b.post(0, {"vehicle_pos": [goal, 0.0, 0.0]}, st.WAIT, timeout_s=0.2)
  for _ in range(3):
    b.tick()
  assert f2.done()
  assert np.asarray(b.setpoints.vehicle_vel)[0].tolist() == [0.0, 0.0, 0.0]


def test_env_data_is_that_envs_row(backend):
  d = backend.env_data(1)
  np.testing.assert_array_equal(np.asarray(d.qpos), np.asarray(backend.wstate.data.qpos[1]))
  assert d.qpos.ndim == 1
  with pytest.raises(IndexError):
    backend.env_data(B)


def test_host_mirror_follows_every_tick(open_water_world):
  # A mirror on the (only) CPU device: after each tick env_data serves the new row, committed
  # there, and env_model the family's model.
  cpu = jax.devices("cpu")[0]
  b = _make(open_water_world, host_device=cpu)
  assert b.host_device == cpu
  b.post(0, {"vehicle_pos": [0.3, 0.0, 0.0]}, st.VEHICLE, timeout_s=5.0)
  for _ in range(2):
    before = np.asarray(b.env_data(0).qpos)
    b.tick()
    d = b.env_data(0)
    assert d.qpos.committed and d.qpos.devices() == {cpu}
    np.testing.assert_array_equal(np.asarray(d.qpos), np.asarray(b.wstate.data.qpos[0]))
    assert not np.array_equal(np.asarray(d.qpos), before)  # the env moved and the mirror with it
  m = b.env_model(0)
  assert m.geom_size.devices() == {cpu}
  np.testing.assert_array_equal(m.geom_size, np.asarray(open_water_world.mjx_model.geom_size))


def test_host_device_refuses_what_is_not_a_device(open_water_world):
  cpu = jax.devices("cpu")[0]
  # "auto" never mirrors, whatever the batch's device (slower on an H100, BENCHMARKS.md s. 10).
  assert st.resolve_host_device("auto") is None
  assert st.resolve_host_device(None) is None
  assert st.resolve_host_device(cpu) is cpu
  for bad in ("cpu", 0, "gpu"):
    with pytest.raises(ValueError, match="host_device"):
      st.resolve_host_device(bad)


def test_several_ticks_per_call_give_each_env_its_single_tick_states(open_water_world):
  # The same commands on a backend ticking one tick per call and one running up to 7 ticks per
  # call: each env stops at the tick that ends its command, so results and states agree (the
  # reference is the single-tick backend; the programs differ, hence round-off tolerance).
  single = _make(open_water_world)
  multi = _make(open_water_world, ticks_per_call=7)
  posts = [
    (0, {"vehicle_pos": [0.4, 0.0, 0.0]}, st.VEHICLE, 30.0),
    (1, {}, st.WAIT, 0.7),
    (2, {"vehicle_pos": [40.0, 0.0, 0.0]}, st.VEHICLE, 1.3),  # times out
  ]
  results = []
  for b in (single, multi):
    futs = [b.post(e, sp, kind, timeout_s=t) for e, sp, kind, t in posts]
    for _ in range(400):
      b.tick()
      if all(f.done() for f in futs):
        break
    results.append([f.result(timeout=0) for f in futs])
  assert multi.ticks < single.ticks / 3  # fewer calls
  for r1, r7 in zip(*results, strict=True):
    assert r1.status == r7.status
    assert r7.sim_time == pytest.approx(r1.sim_time, abs=1e-6)
    assert r7.errors == pytest.approx(r1.errors, rel=1e-4, abs=1e-5)
  assert [r.status for r in results[0]] == ["done", "done", "timeout"]
  for e in range(B):
    np.testing.assert_allclose(
      single.state(e)["vehicle"], multi.state(e)["vehicle"], rtol=1e-5, atol=1e-6
    )
  with pytest.raises(ValueError, match="ticks_per_call"):
    _make(open_water_world, ticks_per_call=0)
