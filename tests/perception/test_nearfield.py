"""Near-field geometry on analytic wrist-depth images (tests/perception/synth.py): accuracy against
the known cylinder poses, the axis hypotheses, region growing among distractors, and every gate."""

from __future__ import annotations

import jax
import jax.numpy as jp
import numpy as np
import pytest

from aquacap_mjx.perception import estimates, nearfield
from aquacap_mjx.sim import scene
from tests.perception import synth

FLOOR = 3.0
CFG = nearfield.NearfieldConfig.from_data()
EST = estimates._jitted_estimate(CFG)
WRIST = (160, 120)


def _run(f, seed_world=None, *, length, dia, pose="any", seed_px=None, seed_valid=True, warm=None):
  k, t = np.asarray(f.K_wrist), np.asarray(f.T_world_wrist, np.float64)
  if seed_px is None:
    uv, _ = nearfield.project(k, t, seed_world)
    seed_px = np.asarray(uv)
  vert = t[:3, :3].T @ np.array([0.0, 0.0, 1.0])
  warm_pose = np.eye(4) if warm is None else warm
  r = EST(
    jp.asarray(f.wrist_depth),
    jp.asarray(k),
    jp.asarray(seed_px, jp.float32),
    jp.asarray(seed_valid),
    jp.float32(length),
    jp.float32(dia),
    jp.asarray(vert, jp.float32),
    jp.int32(nearfield.POSES[pose]),
    jp.asarray(warm_pose, jp.float32),
    jp.asarray(warm is not None),
  )
  r = jax.device_get(r)
  t_wo = t @ np.asarray(r.pose, np.float64)
  return r, t_wo


def _axis_err(a, b):
  return np.degrees(np.arccos(min(1.0, abs(float(np.dot(a, b)) / np.linalg.norm(a)))))


def _wrist_view(centre, range_m, elevation_deg, azimuth_deg=0.0):
  el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
  back = np.array([-np.cos(el) * np.cos(az), -np.cos(el) * np.sin(az), -np.sin(el)])
  return synth.look_at(centre + range_m * back, centre)


def _standing(n=1.0, e=0.0, colour="red", geom=5, length=0.15, dia=0.04):
  return synth.Cyl(
    np.array([n, e, FLOOR - length / 2]),
    np.array([0.0, 0.0, 1.0]),
    length,
    dia,
    scene.COLORS[colour][:3],
    geom,
  )


def _lying(n=1.0, e=0.0, yaw_deg=60.0, length=0.30, dia=0.04):
  a = np.array([np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg)), 0.0])
  return synth.Cyl(np.array([n, e, FLOOR - dia / 2]), a, length, dia, scene.COLORS["orange"][:3], 5)


@pytest.mark.parametrize("range_m", [0.3, 0.45, 0.6])
@pytest.mark.parametrize("elevation", [15.0, 40.0])
def test_standing_cylinder_accuracy(range_m, elevation):
  c = _standing()
  wrist = _wrist_view(c.center, range_m, elevation)
  f = synth.frames(wrist, wrist, [c], wrist_size=WRIST)
  r, t_wo = _run(f, c.center, length=c.length, dia=c.diameter, pose="standing")
  assert bool(r.accepted), nearfield.REASONS[int(r.reason)]
  # The bounds (2 cm, 5 deg); measured: 0.2-0.3 cm at 40 deg, 1.0-1.5 cm at 15 deg (the
  # bottom is cut by the protrusion threshold and the cap is barely seen: the axial position is
  # weakly observed).
  assert np.linalg.norm(t_wo[:3, 3] - c.center) < 0.02
  assert _axis_err(t_wo[:3, 2], c.axis) < 5.0


@pytest.mark.parametrize("range_m", [0.35, 0.55])
def test_lying_pipe_accuracy(range_m):
  c = _lying()
  wrist = _wrist_view(c.center, range_m, 45.0, azimuth_deg=10.0)
  f = synth.frames(wrist, wrist, [c], wrist_size=WRIST)
  r, t_wo = _run(f, c.center, length=c.length, dia=c.diameter, pose="lying")
  assert bool(r.accepted), nearfield.REASONS[int(r.reason)]
  assert np.linalg.norm(t_wo[:3, 3] - c.center) < 0.02
  assert _axis_err(t_wo[:3, 2], c.axis) < 5.0


def test_end_on_view_resolves_the_wrong_pca_axis():
  # Straight down onto a standing cylinder's cap: the cloud is a disc, its principal axis lies in
  # the cap (wrong by 90 deg); the end-on hypothesis (least-variance axis) must win.
  c = _standing(length=0.25, dia=0.035)
  wrist = _wrist_view(c.center, 0.35, 89.0)
  f = synth.frames(wrist, wrist, [c], wrist_size=WRIST)
  r, t_wo = _run(f, c.center, length=c.length, dia=c.diameter)
  assert bool(r.accepted), nearfield.REASONS[int(r.reason)]
  assert int(r.hypothesis) == 3
  assert _axis_err(t_wo[:3, 2], c.axis) < 5.0
  assert np.linalg.norm(t_wo[:3, 3] - c.center) < 0.015


def test_region_growing_separates_distractors():
  c = _standing()
  others = [_standing(e=0.35, colour="blue", geom=6), _standing(e=-0.35, colour="yellow", geom=7)]
  wrist = _wrist_view(c.center, 0.6, 35.0)
  f = synth.frames(wrist, wrist, [c, *others], wrist_size=WRIST)
  assert np.sum(f.wrist_seg == 6) > 50 and np.sum(f.wrist_seg == 7) > 50  # all three in view
  r, t_wo = _run(f, c.center, length=c.length, dia=c.diameter, pose="standing")
  assert bool(r.accepted)
  assert int(r.mask_px) <= 1.05 * np.sum(f.wrist_seg == 5)  # no distractor (each > 50 px)
  assert np.linalg.norm(t_wo[:3, 3] - c.center) < 0.01
  # Seeded on a distractor, the same image gives that distractor.
  r2, t2 = _run(f, others[0].center, length=c.length, dia=c.diameter, pose="standing")
  assert bool(r2.accepted) and np.linalg.norm(t2[:3, 3] - others[0].center) < 0.01


def test_warm_start_tracks():
  c = _standing()
  wrist = _wrist_view(c.center, 0.4, 30.0)
  f = synth.frames(wrist, wrist, [c], wrist_size=WRIST)
  truth = np.eye(4)
  truth[:3, 3] = c.center + np.array([0.01, -0.01, 0.0])  # last estimate 1.4 cm off
  warm = np.linalg.inv(np.asarray(f.T_world_wrist, np.float64)) @ truth
  r, t_wo = _run(f, c.center, length=c.length, dia=c.diameter, warm=warm)
  assert bool(r.accepted) and np.linalg.norm(t_wo[:3, 3] - c.center) < 0.01


# -- gates: no estimate rather than a wrong one -------------------------------------------------


def _gate(f, seed, **kw):
  r, _ = _run(f, seed, **kw)
  return nearfield.REASONS[int(r.reason)], bool(r.accepted)


def test_gate_no_prior():
  c = _standing()
  wrist = _wrist_view(c.center, 0.4, 30.0)
  f = synth.frames(wrist, wrist, [c], wrist_size=WRIST)
  assert _gate(f, None, seed_px=(80, 60), seed_valid=False, length=0.15, dia=0.04) == (
    "no_prior",
    False,
  )


def test_gate_out_of_wrist_view():
  c = _standing()
  wrist = _wrist_view(c.center, 0.4, 30.0, azimuth_deg=70.0)
  f = synth.frames(wrist, wrist, [c], wrist_size=WRIST)
  assert _gate(f, None, seed_px=(-40.0, 60.0), length=0.15, dia=0.04) == (
    "out_of_wrist_view",
    False,
  )


def test_gate_no_protrusion_on_bare_floor():
  c = _standing()
  wrist = _wrist_view(c.center, 0.4, 30.0)
  f = synth.frames(wrist, wrist, [], wrist_size=WRIST)
  assert _gate(f, c.center, length=0.15, dia=0.04) == ("no_protrusion", False)


def test_gate_too_few_points_when_small():
  c = _standing(length=0.03, dia=0.012)  # a 3 cm stub: a handful of points
  wrist = _wrist_view(c.center, 0.9, 30.0)
  f = synth.frames(wrist, wrist, [c], wrist_size=(96, 72))
  reason, ok = _gate(f, c.center, length=c.length, dia=c.diameter)
  # Either nothing stands out by more than the noise allows, or too few points remain.
  assert not ok and reason in ("too_few_points", "no_protrusion")


def test_gate_too_few_points_in_turbid_water():
  c = _standing()
  wrist = _wrist_view(c.center, 0.4, 30.0)
  f = synth.frames(wrist, wrist, [c], wrist_size=WRIST, water="turbid")
  reason, ok = _gate(f, c.center, length=0.15, dia=0.04)
  assert not ok and reason in ("too_few_points", "no_protrusion")


def test_gate_axis_direction():
  c = _lying(length=0.15)
  wrist = _wrist_view(c.center, 0.4, 40.0)
  f = synth.frames(wrist, wrist, [c], wrist_size=WRIST)
  assert _gate(f, c.center, length=0.15, dia=0.04, pose="standing") == ("axis_direction", False)
  assert _gate(f, c.center, length=0.15, dia=0.04, pose="lying") == ("ok", True)


def test_gate_wrong_model_is_rejected():
  # A 0.15 m target fitted with a 0.30 m model leaves model surface where the floor is seen.
  c = _lying(length=0.15)
  wrist = _wrist_view(c.center, 0.4, 40.0)
  f = synth.frames(wrist, wrist, [c], wrist_size=WRIST)
  reason, ok = _gate(f, c.center, length=0.30, dia=0.04)
  assert not ok and reason in ("free_space", "low_fitness", "high_rmse", "not_converged")


def test_vmapped_batch_equals_single_calls():
  cs = [_standing(), _lying()]
  fs, args = [], []
  for c in cs:
    wrist = _wrist_view(c.center, 0.45, 35.0)
    f = synth.frames(wrist, wrist, [c], wrist_size=WRIST)
    uv, _ = nearfield.project(f.K_wrist, f.T_world_wrist, c.center)
    vert = np.asarray(f.T_world_wrist)[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    args.append(
      (
        f.wrist_depth,
        f.K_wrist,
        np.asarray(uv),
        True,
        c.length,
        c.diameter,
        vert,
        0,
        np.eye(4, dtype=np.float32),
        False,
      )
    )
    fs.append(f)
  stacked = [
    jp.asarray(
      np.stack(
        [
          np.asarray(a[i], np.float32) if not isinstance(a[i], bool) else np.asarray(a[i])
          for a in args
        ]
      )
    )
    for i in range(10)
  ]
  stacked[7] = stacked[7].astype(jp.int32)
  batch = jax.jit(jax.vmap(lambda *a: nearfield.estimate(*a, cfg=CFG)))(*stacked)
  for i, a in enumerate(args):
    single = EST(
      *[jp.asarray(x) for x in a[:7]], jp.int32(a[7]), jp.asarray(a[8]), jp.asarray(a[9])
    )
    # The observable part of the pose (the roll about a cylinder's axis is arbitrary), to float32
    # rounding carried through the discrete choices (hypothesis, axial grid): 2 mm, 0.3 deg.
    pb, ps = np.asarray(batch.pose[i]), np.asarray(single.pose)
    np.testing.assert_allclose(pb[:3, 3], ps[:3, 3], atol=2e-3)
    assert abs(float(np.dot(pb[:3, 2], ps[:3, 2]))) > np.cos(np.radians(0.3))
    assert int(batch.reason[i]) == int(single.reason)


def test_config_reads_the_data_file():
  assert CFG.depth_sigma_per_m2 > 0 and CFG.min_points >= 10
  with pytest.raises(TypeError):
    nearfield.NearfieldConfig(**{"nonsense": 1})  # type: ignore[arg-type]


def test_leaning_cylinder_is_not_put_upright():
  # The support refit (axis on the floor's normal) must not hide a real lean: an 8 deg lean within
  # support_max_deg, resting on its rim, seen from 0.45 m, where the depth data reject upright.
  tilt = np.radians(8.0)
  axis = np.array([np.sin(tilt), 0.0, -np.cos(tilt)])
  length, dia = 0.15, 0.04
  h = 0.5 * length * np.cos(tilt) + 0.5 * dia * np.sin(tilt)
  c = synth.Cyl(np.array([1.0, 0.0, FLOOR - h]), axis, length, dia, scene.COLORS["red"][:3], 5)
  wrist = _wrist_view(c.center, 0.45, 30.0, azimuth_deg=90.0)
  f = synth.frames(wrist, wrist, [c], wrist_size=WRIST)
  r, t_wo = _run(f, c.center, length=c.length, dia=c.diameter, pose="standing")
  assert bool(r.accepted), nearfield.REASONS[int(r.reason)]
  assert not bool(r.supported)
  assert _axis_err(t_wo[:3, 2], c.axis) < 3.0
  assert np.linalg.norm(t_wo[:3, 3] - c.center) < 0.01
