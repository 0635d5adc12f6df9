"""Landmark bearing and range from the front camera on analytic scenes, against the known layout."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from aquacap_mjx.perception import estimates, segment, vocab
from aquacap_mjx.sim import scene
from tests.perception import synth


def _tower(n, e, colour="orange", radius=0.4, height=1.6, floor=3.0):
  return synth.Cyl(
    np.array([n, e, floor - height / 2]),
    np.array([0.0, 0.0, 1.0]),
    height,
    2 * radius,
    scene.COLORS[colour][:3],
    9,
  )


def test_landmark_range_and_bearing_from_front_depth():
  lm = vocab.LandmarkSpec("thing", "thing", "orange", 0.8, 1.6)
  per = estimates.Perception("Pick up the red object", landmarks={"thing": lm})
  c = _tower(4.0, 1.0)
  cam = np.array([0.0, 0.0, 2.0])
  front = synth.look_at(cam, cam + np.array([1.0, 0.0, 0.15]))  # heading north, tilted down
  f = synth.frames(front, front, [c])
  out = per.landmarks(f)["thing"]
  assert out["visible"]
  true_brg = math.degrees(math.atan2(1.0, 4.0))  # + = right of the heading
  assert abs(out["bearing_deg"] - true_brg) < 2.0
  # The nearest visible surface: the axis distance less about a radius.
  true_rng = np.linalg.norm(c.center - cam)
  assert true_rng - 0.6 < out["range_m"] < true_rng + 0.1
  assert np.linalg.norm(np.asarray(out["position"])[:2] - c.center[:2]) < 0.6


def test_landmark_not_in_view():
  lm = vocab.LandmarkSpec("thing", "thing", "orange", 0.8, 1.6)
  per = estimates.Perception("Pick up the red object", landmarks={"thing": lm})
  cam = np.array([0.0, 0.0, 2.0])
  front = synth.look_at(cam, cam + np.array([-1.0, 0.0, 0.15]))  # facing away
  f = synth.frames(front, front, [_tower(4.0, 1.0)])
  out = per.landmarks(f)["thing"]
  assert not out["visible"] and out["position"] is None


def test_landmarks_for_scene_names():
  pool = estimates.landmarks_for_scene(scene.SCENES["pool"](), "pool")
  assert {"charge_station", "pool_pipe_start"} <= set(pool)
  assert pool["pool_pipe_start"].colour == "orange"
  sea = estimates.landmarks_for_scene(scene.SCENES["sea"](), "sea")
  assert {"water_tower", "sea_pipe_start", "boat"} <= set(sea)
  assert sea["sea_pipe_start"].colour == "yellow"
  shallow = estimates.landmarks_for_scene(scene.SCENES["shallow"](), "shallow")
  assert "basket" in shallow


# --- size gating, fusion over time, clearance (perception/landmarks.py) ---------------------------

from aquacap_mjx.perception import landmarks  # noqa: E402

DOCK = vocab.LandmarkSpec("charge_station", "charge_station", "yellow", 0.6, 0.6)


def _pipe(n0, n1, e, colour, floor=3.0, dia=0.16):
  """A pipe lying on the floor along north from n0 to n1 at east e."""
  return synth.Cyl(
    np.array([(n0 + n1) / 2, e, floor - dia / 2]),
    np.array([1.0, 0.0, 0.0]),
    abs(n1 - n0),
    dia,
    scene.COLORS[colour][:3],
    7,
  )


def _marker(n, e, floor=3.0):
  """A 0.6 m yellow disc standing 0.3 m off the floor (the docking marker's size)."""
  return synth.Cyl(
    np.array([n, e, floor - 0.15]), np.array([0.0, 0.0, 1.0]), 0.3, 0.6,
    scene.COLORS["yellow"][:3], 8,
  )  # fmt: skip


def test_a_yellow_stretch_of_a_long_pipe_is_not_the_docking_marker():
  # A pipe whose near 0.8 m looks yellow continues 4.8 m in orange (water and white balance shift
  # a far pipe's hue this way). Its yellow stretch is a blob well over the minimum area, so the
  # largest yellow blob alone would be taken for the marker; grown into its orange continuation it
  # spans metres, far more than the 0.6 m marker.
  import cv2

  cam = np.array([0.0, 0.0, 1.8])
  front = synth.look_at(cam, cam + np.array([1.0, 0.0, 0.45]))
  pipe_y = _pipe(1.2, 2.0, 0.45, "yellow", dia=0.3)
  pipe_o = _pipe(2.0, 6.8, 0.45, "orange", dia=0.3)
  per = estimates.Perception("Go to the charge station", landmarks={"charge_station": DOCK})
  f = synth.frames(front, front, [pipe_y, pipe_o])
  yellow = segment.colour_mask(segment.white_balance(f.rgb), "yellow")
  areas = cv2.connectedComponentsWithStats(yellow.astype(np.uint8), 8)[2][1:, cv2.CC_STAT_AREA]
  assert areas.max() >= 5 * vocab.segmentation_config()["min_area_px"]
  assert not per.landmarks(f)["charge_station"]["visible"]
  # With the real marker in view it is found, at its place (its near face is 0.3 m from its centre).
  marker = _marker(3.0, -1.0)
  out = per.landmarks(synth.frames(front, front, [pipe_y, pipe_o, marker]))["charge_station"]
  assert out["visible"]
  assert np.linalg.norm(np.asarray(out["position"])[:2] - marker.center[:2]) < 0.45


def test_a_short_orange_piece_with_a_yellow_end_is_not_the_docking_marker():
  # What the pool's front camera sees of the pipe's end or of a stretch cut by the image border
  # (goto_charge_station trials 3, 5, 7): a yellowed end and its orange rest, 0.85 m in all, so
  # the grown region fits the marker's 1.3 m gate. Yellow is a third of its length (the real
  # marker's detections: 94-100 % yellow), so it is not the marker; the marker beside it is.
  cam = np.array([0.0, 0.0, 1.8])
  front = synth.look_at(cam, cam + np.array([1.0, 0.0, 0.45]))
  piece = [_pipe(2.0, 2.25, 0.45, "yellow", dia=0.3), _pipe(2.25, 2.85, 0.45, "orange", dia=0.3)]
  per = estimates.Perception("Go to the charge station", landmarks={"charge_station": DOCK})
  f = synth.frames(front, front, piece)
  yellow = segment.colour_mask(segment.white_balance(f.rgb), "yellow")
  assert yellow.sum() >= 3 * vocab.segmentation_config()["min_area_px"]
  assert not per.landmarks(f)["charge_station"]["visible"]
  marker = _marker(3.0, -1.0)
  out = per.landmarks(synth.frames(front, front, [*piece, marker]))["charge_station"]
  assert out["visible"]
  assert np.linalg.norm(np.asarray(out["position"])[:2] - marker.center[:2]) < 0.45


def test_a_far_pipe_broken_into_pieces_is_not_the_docking_marker():
  # The pool pipe's far leg (a scripted search in goto_charge_station trial 7, session 13): an
  # orange pipe 6 m away in clear water reads yellow after white balance, and its thin line breaks
  # into pieces 1 px apart. Each 0.5 m piece is a yellow blob over the minimum area that, alone,
  # fits the 0.6 m marker's size gate; bridged across the gaps (perception.toml
  # landmark_bridge_px), the grown region is the whole 4.7 m leg. The front depth here is nearly
  # noise-free, as the simulator's front camera (render/camera.py depth_noise off).
  import cv2

  cam = np.array([0.0, 0.0, 1.8])
  front = synth.look_at(cam, cam + np.array([1.0, 0.0, 0.2]))
  piece, gap, n = 0.5, 0.03, 9  # 1 px = 6.0 m / 190.7 px = 3.1 cm across the view
  pieces = [
    synth.Cyl(
      np.array([6.0, -2.3 + i * (piece + gap) + piece / 2, 3.0 - 0.08]),
      np.array([0.0, 1.0, 0.0]),
      piece,
      0.16,
      scene.COLORS["orange"][:3],
      10 + i,
    )
    for i in range(n)
  ]

  def frames(cyls):
    return synth.frames(front, front, cyls, front_depth_sigma_per_m2=0.002)

  per = estimates.Perception("Go to the charge station", landmarks={"charge_station": DOCK})
  f = frames(pieces)
  bal = segment.white_balance(f.rgb)
  yellow = segment.colour_mask(bal, "yellow")
  grown = yellow | segment.colour_mask(bal, "orange")
  _, _, stats, _ = cv2.connectedComponentsWithStats(grown.astype(np.uint8), 8)
  big = stats[1:, cv2.CC_STAT_AREA] >= vocab.segmentation_config()["min_area_px"]
  # in pieces, each narrower than the gate: 41 px x 3.1 cm = 1.3 m (perception.toml max_extent_m)
  assert big.sum() >= 3 and stats[1:, cv2.CC_STAT_WIDTH][big].max() < 41
  assert not per.landmarks(f)["charge_station"]["visible"]
  # The real marker nearer by, in the same view, is still found at its place.
  marker = _marker(3.5, -1.2)
  out = per.landmarks(frames([*pieces, marker]))["charge_station"]
  assert out["visible"]
  assert np.linalg.norm(np.asarray(out["position"])[:2] - marker.center[:2]) < 0.45


def test_fusion_is_inverse_variance_and_ignores_a_far_outlier():
  filt = landmarks.LandmarkFilter()
  truth = np.array([8.3, 0.0, 3.8])
  a, b = truth + [0.4, 0.0, 0.0], truth - [0.1, 0.0, 0.0]
  p, vis, age = filt.update(0, "dock", a, 10.0, 0.0)
  assert vis and age == 0.0 and p == pytest.approx(a)
  p, vis, _ = filt.update(0, "dock", b, 2.0, 1.0)
  s1, s2 = 0.05 + 0.03 * 10.0, 0.05 + 0.03 * 2.0  # the documented sigma(range)
  w1, w2 = 1 / s1**2, 1 / s2**2
  assert vis and p == pytest.approx((w1 * a + w2 * b) / (w1 + w2))
  # A detection 5 m away (another yellow thing) starts its own hypothesis; the fused one stays.
  p2, vis2, age2 = filt.update(0, "dock", truth + [-5.0, 3.0, 0.0], 6.0, 2.0)
  assert not vis2 and p2 == pytest.approx(p) and age2 == pytest.approx(1.0)
  # Out of view: the last fused position, with its age.
  p3, vis3, age3 = filt.update(0, "dock", None, None, 4.0)
  assert not vis3 and p3 == pytest.approx(p) and age3 == pytest.approx(3.0)
  filt.reset(0)
  assert filt.update(0, "dock", None, None, 5.0) == (None, False, None)


def test_a_near_view_replaces_a_wrong_far_first_guess():
  filt = landmarks.LandmarkFilter()
  wrong, right = np.array([1.0, -3.5, 3.9]), np.array([8.3, 0.0, 3.8])
  for t in range(3):  # three far sightings of the wrong thing at 15 m
    filt.update(0, "dock", wrong, 15.0, float(t))
  p, vis, _ = filt.update(0, "dock", right, 2.0, 3.0)  # one look from 2 m outweighs them
  assert vis and p == pytest.approx(right)


def test_tracked_landmark_stays_in_the_observation_out_of_view():
  per = estimates.Perception("Go to the charge station", landmarks={"charge_station": DOCK})
  cam = np.array([0.0, 0.0, 1.8])
  marker = _marker(4.0, 0.5)
  seen = synth.look_at(cam, cam + np.array([1.0, 0.0, 0.35]))
  away = synth.look_at(cam, cam + np.array([-1.0, 0.0, 0.35]))
  o1 = per.landmarks(synth.frames(seen, seen, [marker]), time_s=0.0, key=3)["charge_station"]
  o2 = per.landmarks(synth.frames(away, away, [marker]), time_s=2.5, key=3)["charge_station"]
  assert o1["visible"] and not o2["visible"]
  assert o2["tracked"] and o2["seen_s_ago"] == pytest.approx(2.5)
  assert o2["position"] == o1["position"]
  assert o2["range_m"] == pytest.approx(np.linalg.norm(np.asarray(o1["position"]) - cam), abs=0.01)
  per.reset_track(3)  # a new trial in that env: nothing remembered
  o3 = per.landmarks(synth.frames(away, away, [marker]), time_s=0.0, key=3)["charge_station"]
  assert o3["position"] is None


def test_moving_landmarks_are_not_fused():
  import dataclasses

  boat = dataclasses.replace(vocab.landmark_specs()["boat"], colour="orange", height_m=1.6)
  assert landmarks.landmark_limits("boat") == (None, True)
  assert landmarks.landmark_limits("charge_station")[1] is False
  per = estimates.Perception("Follow the boat", landmarks={"boat": boat})
  cam = np.array([0.0, 0.0, 2.0])
  hull = synth.Cyl(np.array([5.0, -1.5, 0.1]), np.array([1.0, 0.0, 0.0]), 3.0, 0.5,
                   scene.COLORS["orange"][:3], 6)  # an orange stand-in, floating  # fmt: skip
  seen = synth.look_at(cam, cam + np.array([1.0, 0.0, -0.1]))
  away = synth.look_at(cam, cam + np.array([-1.0, 0.0, -0.1]))
  o1 = per.landmarks(synth.frames(seen, seen, [hull], floor_z=None), time_s=0.0)["boat"]
  o2 = per.landmarks(synth.frames(away, away, [hull], floor_z=None), time_s=1.0)["boat"]
  assert o1["visible"] and "tracked" not in o1
  assert o2 == {"visible": False, "range_m": None, "bearing_deg": None, "position": None}


def test_clearance_is_the_free_water_ahead():
  d = np.full((120, 160), 7.0, np.float32)
  d[60:, 60:100] = 0.4  # the arm, in front of the lens
  assert landmarks.clearance(d) == pytest.approx(7.0)
  d[:, :] = 0.0  # no return anywhere: open water up to the depth's range
  assert landmarks.clearance(d, max_range=30.0) == pytest.approx(30.0)
  d[42:66, :] = 2.0  # a wall 2 m ahead across the horizon rows
  assert landmarks.clearance(d) == pytest.approx(2.0)


def test_a_floating_landmark_is_looked_for_at_the_surface():
  # The boat and a tower are both grey in the sea scene; the boat floats (max_depth_m), so the
  # nearer, bigger blob below the surface is not it. Orange stand-ins: only the depth gate matters.
  import dataclasses

  boat = dataclasses.replace(vocab.landmark_specs()["boat"], colour="orange")
  assert landmarks.landmark_max_depth("boat") == pytest.approx(1.0)
  per = estimates.Perception("Follow the boat", landmarks={"boat": boat})
  cam = np.array([0.0, 0.0, 2.0])
  front = synth.look_at(cam, cam + np.array([1.0, 0.0, -0.1]))
  deep = _tower(4.0, 1.0, radius=0.6, height=2.0, floor=4.5)  # spans 2.5..4.5 m deep
  hull = synth.Cyl(np.array([5.0, -1.5, 0.1]), np.array([1.0, 0.0, 0.0]), 3.0, 0.5,
                   scene.COLORS["orange"][:3], 6)  # fmt: skip
  f = synth.frames(front, front, [deep, hull], floor_z=None)
  out = per.landmarks(f, time_s=0.0)["boat"]
  assert out["visible"] and out["position"][2] < 1.0
  assert np.linalg.norm(np.asarray(out["position"])[:2] - hull.center[:2]) < 1.6
  f2 = synth.frames(front, front, [deep], floor_z=None)
  assert not per.landmarks(f2, time_s=1.0)["boat"]["visible"]


def test_an_extended_structure_cut_in_two_is_one_sighting_without_its_far_leg():
  # A pipe across the view 2.5 m ahead, cut in the middle (as the arm in front of the lens cuts
  # it), and a parallel far leg 7 m further: the sighting is the near pipe's two pieces together
  # (median between them), its nearest surface the near pipe's, and the far leg left out.
  # (colour: the analytic renderer's sand floor white-balances this orange into the yellow range)
  spec = dataclasses.replace(
    vocab.landmark_for_scene("pipe", "pool"), landmark="pool_pipe_start", colour="yellow"
  )
  assert landmarks.landmark_limits("pipe") == (None, False)
  cam = np.array([0.0, 0.0, 2.8])
  front = synth.look_at(cam, cam + np.array([1.0, 0.0, 0.42]))

  def across(n, e0, e1):
    return synth.Cyl(np.array([n, (e0 + e1) / 2, 2.92]), np.array([0.0, 1.0, 0.0]), e1 - e0, 0.16,
                     scene.COLORS["orange"][:3], 4)  # fmt: skip

  left, right, far = across(2.5, -3.0, -0.3), across(2.5, 0.3, 3.0), across(9.5, -3.0, 3.0)
  per = estimates.Perception("Inspect the pipe", landmarks={"pool_pipe_start": spec})
  out = per.landmarks(synth.frames(front, front, [left, right, far]))["pool_pipe_start"]
  assert out["visible"]
  p = np.asarray(out["position"])
  assert abs(p[0] - 2.5) < 0.3 and abs(p[1]) < 0.6  # between the two pieces, not on the far leg
  crown = np.array([2.5 - 0.08, 0.0, 2.84])  # nearest point of the near pipe (straight ahead)
  assert out["seen"]["nearest_m"] == pytest.approx(np.linalg.norm(crown - cam), abs=0.25)
  assert out["seen"]["top_depth_m"] == pytest.approx(2.84, abs=0.05)


def test_a_grey_landmark_is_a_surface_beyond_the_arm_not_the_open_water():
  # After white balance the open water is grey, and so is the arm in front of the lens: a grey
  # landmark counts only pixels with a depth return beyond the arm. Frames built by hand: grey
  # everywhere, a surface 6 m ahead in one block, the arm 0.5 m ahead in another, no return
  # elsewhere (open water).
  import types

  tower = dataclasses.replace(vocab.landmark_specs()["water_tower"], height_m=0.1)  # no floor test
  k = synth.intrinsics(160, 120, 80.0)
  rng = np.random.default_rng(0)
  rgb = np.clip(128 + rng.normal(0, 3, (120, 160, 3)), 0, 255).astype(np.uint8)
  depth = np.zeros((120, 160), np.float32)
  depth[20:50, 100:140] = 6.0  # the structure, up right
  depth[80:120, 60:100] = 0.5  # the arm, low centre
  pose = np.eye(4)
  pose[:3, :3] = [[0, 0, 1], [1, 0, 0], [0, 1, 0]]  # looking north, level (optical -> NED)
  pose[:3, 3] = [0.0, 0.0, 5.0]  # 5 m deep: the block is in the tank's 2..7.5 m depth band
  f = types.SimpleNamespace(rgb=rgb, front_depth=depth, K_front=k, T_world_front=pose)
  per = estimates.Perception("Go to the water tower", landmarks={"water_tower": tower})
  out = per.landmarks(f)["water_tower"]
  assert out["visible"]
  v, u = np.mgrid[20:50, 100:140]
  centre = (
    pose[:3, :3] @ (np.linalg.inv(k) @ np.array([u.mean(), v.mean(), 1.0]) * 6.0) + pose[:3, 3]
  )
  assert np.asarray(out["position"]) == pytest.approx(centre, abs=0.1)
  depth[20:50, 100:140] = 0.0  # only the arm and open water left: nothing
  assert not per.landmarks(f)["water_tower"]["visible"]
  depth[100:120, 0:40] = 6.0  # a surface low in the view, 8.2 m deep (the sand under the tank)
  assert not per.landmarks(f)["water_tower"]["visible"]


def test_a_hull_is_looked_for_in_its_extra_colours():
  assert landmarks.landmark_colours("ship", "orange") == ("orange", "red")
  assert landmarks.landmark_colours("charge_station", "yellow") == ("yellow",)


def test_an_extended_structure_fuses_to_the_middle_of_what_was_seen():
  # Two sightings of a hull's two ends, one from 2 m and one from 10 m: the middle, not the
  # nearer end (they are different parts, not noisy views of one point).
  filt = landmarks.LandmarkFilter()
  a, b = np.array([-5.0, -3.0, 11.0]), np.array([5.0, 3.0, 11.0])
  filt.update(0, "wreck", a, 2.0, 0.0, gate_min=landmarks.EXTENDED_GATE_M)
  p, vis, _ = filt.update(0, "wreck", b, 10.0, 1.0, gate_min=landmarks.EXTENDED_GATE_M)
  assert vis and p == pytest.approx((a + b) / 2)
