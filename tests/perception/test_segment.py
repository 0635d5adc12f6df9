"""Target identification on analytic test scenes (tests/perception/synth.py): right colour among
same-category distractors, and the reasons for not finding one."""

from __future__ import annotations

import numpy as np
import pytest

from aquacap_mjx.perception import segment, vocab
from aquacap_mjx.sim import scene
from tests.perception import synth

FLOOR = 3.0
UP = np.array([0.0, 0.0, 1.0])


def _cyl(n, e, colour, geom, length=0.15, dia=0.04):
  return synth.Cyl(
    np.array([n, e, FLOOR - length / 2]), UP, length, dia, scene.COLORS[colour][:3], geom
  )


def _pixel(k, t_world_cam, p):
  pc = np.linalg.inv(t_world_cam) @ np.append(p, 1.0)
  uvw = k @ pc[:3]
  return uvw[:2] / uvw[2]


def _scene(target, distractors, water="clear"):
  objs = [_cyl(1.5, 0.0, target, 5)] + [
    _cyl(1.5, e, c, 6 + i) for i, (e, c) in enumerate(zip((0.35, -0.35), distractors, strict=False))
  ]
  front = synth.look_at([0.0, 0.0, 2.3], [1.5, 0.0, 2.9])
  wrist = synth.look_at([1.2, 0.0, 2.6], [1.5, 0.0, 2.9])
  return synth.frames(front, wrist, objs, water=water), objs


@pytest.mark.parametrize(
  "target,distractors", [("red", ("blue", "yellow")), ("blue", ("red", "green"))]
)
@pytest.mark.parametrize("water", ["clear", "coastal"])
def test_picks_the_requested_colour(target, distractors, water):
  f, objs = _scene(target, distractors, water)
  det = segment.detect(f.rgb, target, size=(0.15, 0.04), depth=f.front_depth, intrinsics=f.K_front)
  assert det.visible and det.reason == "ok"
  truth_px = _pixel(f.K_front, f.T_world_front, objs[0].center)
  # Coastal water dims the red lower part first: the blob may be the upper part of the target.
  assert np.linalg.norm(np.asarray(det.blob.centroid) - truth_px) < 8.0
  # The mask lies on the target's pixels (the renderer's segmentation, an independent reference).
  assert np.mean(f.front_seg[det.mask] == 5) > 0.9
  for i, c in enumerate(distractors):
    d = segment.detect(f.rgb, c, size=(0.15, 0.04), depth=f.front_depth, intrinsics=f.K_front)
    assert d.visible and np.mean(f.front_seg[d.mask] == 6 + i) > 0.9


def test_absent_colour_is_not_in_view():
  f, _ = _scene("red", ("blue", "yellow"))
  det = segment.detect(f.rgb, "green", size=(0.15, 0.04), depth=f.front_depth, intrinsics=f.K_front)
  assert not det.visible and det.reason == "not_in_view"


def test_camera_looking_away_is_not_in_view():
  objs = [_cyl(1.5, 0.0, "red", 5)]
  front = synth.look_at([0.0, 0.0, 2.3], [-1.5, 0.5, 2.9])
  f = synth.frames(front, front, objs)
  det = segment.detect(f.rgb, "red", size=(0.15, 0.04), depth=f.front_depth, intrinsics=f.K_front)
  assert not det.visible and det.reason == "not_in_view"


def test_tiny_target_is_too_small():
  # A 3 cm x 1.5 cm red object 1.5 m away covers a few pixels: seen, but too small to confirm.
  objs = [_cyl(1.5, 0.0, "red", 5, length=0.03, dia=0.015)]
  front = synth.look_at([0.0, 0.0, 2.6], [1.5, 0.0, 2.95])
  f = synth.frames(front, front, objs)
  assert 0 < np.sum(f.front_seg == 5) < 12  # the renderer shows it, a few pixels
  det = segment.detect(f.rgb, "red", size=(0.15, 0.04), depth=f.front_depth, intrinsics=f.K_front)
  assert not det.visible and det.reason == "too_small"
  # The cue to look closer: the centroid of the colour's clump, on the rendered object's pixels.
  vs, us = np.nonzero(f.front_seg == 5)
  assert det.cue_px is not None
  assert abs(det.cue_px[0] - us.mean()) <= 2.0 and abs(det.cue_px[1] - vs.mean()) <= 2.0


def test_turbid_water_is_too_turbid():
  f, _ = _scene("red", ("blue", "yellow"), water="turbid")
  det = segment.detect(f.rgb, "red", size=(0.15, 0.04), depth=f.front_depth, intrinsics=f.K_front)
  assert not det.visible and det.reason == "too_turbid"


def test_same_colour_structure_of_wrong_size_is_ignored():
  # A long orange pipe beside a 0.3 m orange pipe (apart in the image): the known size picks the
  # small one. (Same-colour blobs that overlap in the image merge; the size then rejects both.)
  pipe = synth.Cyl(
    np.array([1.5, 0.0, FLOOR - 0.02]),
    np.array([0.0, 1.0, 0.0]),
    0.30,
    0.04,
    scene.COLORS["orange"][:3],
    5,
  )
  long = synth.Cyl(
    np.array([2.2, 2.6, FLOOR - 0.08]),
    np.array([0.0, 1.0, 0.0]),
    3.0,
    0.16,
    scene.COLORS["orange"][:3],
    6,
  )
  front = synth.look_at([0.0, 0.0, 2.3], [1.5, 0.0, 2.9])
  f = synth.frames(front, front, [pipe, long])
  det = segment.detect(
    f.rgb, "orange", size=(0.30, 0.04), depth=f.front_depth, intrinsics=f.K_front
  )
  assert det.visible and np.mean(f.front_seg[det.mask] == 5) > 0.9


def test_excluded_pixels_are_never_the_target():
  # The robot's own pixels (Frames.front_self): a blob of the colour lying only on them is no
  # target, and excluding pixels elsewhere changes nothing.
  f, _ = _scene("red", ("blue", "yellow"))
  on_target = np.asarray(f.front_seg) == 5
  det = segment.detect(
    f.rgb, "red", size=(0.15, 0.04), depth=f.front_depth, intrinsics=f.K_front, exclude=on_target
  )
  assert not det.visible
  elsewhere = np.asarray(f.front_seg) == 6
  det = segment.detect(
    f.rgb, "red", size=(0.15, 0.04), depth=f.front_depth, intrinsics=f.K_front, exclude=elsewhere
  )
  assert det.visible and np.mean(on_target[det.mask]) > 0.9
  with pytest.raises(ValueError, match="exclude must be"):
    segment.detect(f.rgb, "red", exclude=np.zeros((3, 3), bool))


def test_bad_image_raises():
  with pytest.raises(ValueError, match="rgb must be"):
    segment.detect(np.zeros((10, 10), np.uint8), "red")
  with pytest.raises(KeyError, match="unknown colour"):
    segment.detect(np.zeros((10, 10, 3), np.uint8), "mauve")


# -- visibility: an analytic water, I = J exp(-beta z) + B (1 - exp(-beta z)) --------------------

_B = np.array([0.05, 0.12, 0.10])  # veil, linear light
_J = np.array([0.50, 0.45, 0.35])  # the floor's unattenuated radiance


def _analytic_frame(beta, sigma=0.004, seed=0, h=120, w=160):
  """Top half open water (no depth return), bottom half a floor whose range grows geometrically
  from 0.4 m (bottom row) to 12 m (the middle row); Gaussian noise sigma in linear light; 8-bit
  with the cameras' gamma (optics.toml)."""
  rng = np.random.default_rng(seed)
  depth = np.zeros((h, w), np.float32)
  rows = np.arange(h // 2, h)
  z = 12.0 * (0.4 / 12.0) ** ((rows - h // 2) / (h - 1 - h // 2))
  depth[h // 2 :] = z[:, None]
  t = np.exp(-beta * depth)[..., None]
  lin = np.where(depth[..., None] > 0, _J * t + _B * (1 - t), _B)
  lin = lin + sigma * rng.standard_normal(lin.shape)
  g = vocab.camera_gamma()
  rgb = np.round(255 * np.clip(lin, 0, 1) ** (1 / g)).astype(np.uint8)
  return rgb, depth


@pytest.mark.parametrize("beta", [0.6, 1.0, 1.6])
def test_visibility_matches_the_analytic_range(beta):
  # The contrast against the veil is |J - B| exp(-beta z) / |B|: it meets the threshold (5 x the
  # open water's measured noise) at z = ln(|J - B| / (|B| thr)) / beta.
  rgb, depth = _analytic_frame(beta)
  v = segment.visibility(rgb, depth)
  assert v.threshold == pytest.approx(5.0 * v.noise)
  c0 = np.linalg.norm(_J - _B) / np.linalg.norm(_B)
  expect = np.log(c0 / v.threshold) / beta
  print(f"beta {beta}: visibility {v.range_m:.2f} m, analytic {expect:.2f} m, noise {v.noise:.4f}")
  assert abs(v.range_m - expect) < 0.1 * expect


def test_visibility_is_unbounded_in_clear_water_and_unknown_without_open_water():
  rgb, depth = _analytic_frame(0.05)
  assert segment.visibility(rgb, depth).range_m == np.inf  # the 12 m floor still stands out
  all_floor = np.where(depth > 0, depth, 20.0).astype(np.float32)
  assert np.isnan(segment.visibility(rgb, all_floor).range_m)  # no veil to compare with
  with pytest.raises(ValueError, match="must match"):
    segment.visibility(rgb, depth[:-1])


def test_turbid_analytic_water_gives_too_turbid_clear_gives_not_in_view():
  k = synth.intrinsics(160, 120, 80.0)
  for beta, reason in ((1.6, "too_turbid"), (0.05, "not_in_view")):
    rgb, depth = _analytic_frame(beta)
    det = segment.detect(rgb, "red", size=(0.15, 0.04), depth=depth, intrinsics=k)
    assert not det.visible and det.reason == reason, (beta, det.reason, det.visibility_m)


def test_detect_without_the_turbidity_verdict_does_not_judge_the_water():
  # The wrist camera's search (turbidity=False): no visibility fit, so the same turbid frame that
  # gives too_turbid above reads as a plain miss.
  k = synth.intrinsics(160, 120, 80.0)
  rgb, depth = _analytic_frame(1.6)
  det = segment.detect(rgb, "red", size=(0.15, 0.04), depth=depth, intrinsics=k, turbidity=False)
  assert not det.visible and det.reason == "not_in_view" and np.isnan(det.visibility_m)
