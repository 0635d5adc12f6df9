"""An independent, analytic test renderer: a floor plane and finite cylinders, pinhole cameras.

Written for the perception tests only (numpy ray casting, nothing shared with aquacap_mjx/render):
the scenes are known exactly, so estimates are scored against the true poses. Water: per-channel
attenuation and backscatter, I = J exp(-c t) + B (1 - exp(-c t)) (Akkaynak & Treibitz 2018, the
simple form). Depth: z-depth with noise sigma = a z^2, holes at grazing angles and beyond range.
World frame NED; cameras in the OpenCV optical frame (x right, y down, z forward).
"""

from __future__ import annotations

import dataclasses
import types

import numpy as np

# Beam attenuation c (1/m) for R, G, B and the backscatter colour: clear, coastal, turbid water.
WATER = {
  "clear": (np.array([0.40, 0.07, 0.03]), np.array([0.05, 0.25, 0.32])),
  "coastal": (np.array([0.55, 0.25, 0.40]), np.array([0.08, 0.30, 0.30])),
  "turbid": (np.array([3.0, 2.6, 3.2]), np.array([0.35, 0.42, 0.38])),
}


@dataclasses.dataclass
class Cyl:
  center: np.ndarray  # (3,) NED
  axis: np.ndarray  # (3,) unit NED
  length: float
  diameter: float
  rgb: tuple[float, float, float]
  geom: int = 1


def intrinsics(w: int, h: int, hfov_deg: float) -> np.ndarray:
  f = (w / 2) / np.tan(np.radians(hfov_deg) / 2)
  return np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])


def look_at(pos, target) -> np.ndarray:
  """(4, 4) camera -> world NED for a camera at pos looking at target, image 'down' ~ world down."""
  pos, target = np.asarray(pos, float), np.asarray(target, float)
  z = target - pos
  z /= np.linalg.norm(z)
  down = np.array([0.0, 0.0, 1.0])
  y = down - down.dot(z) * z
  if np.linalg.norm(y) < 1e-6:  # looking straight down: image down = north
    y = np.array([1.0, 0.0, 0.0]) - z[0] * z
  y /= np.linalg.norm(y)
  x = np.cross(y, z)
  t = np.eye(4)
  t[:3, :3] = np.stack([x, y, z], axis=1)
  t[:3, 3] = pos
  return t


def _ray_cylinder(o, d, c: Cyl):
  """Ray parameters and world normals of hits with a closed cylinder (inf where none)."""
  a = c.axis / np.linalg.norm(c.axis)
  r, hl = c.diameter / 2, c.length / 2
  oc = o - c.center
  da, oa = d @ a, oc @ a
  dp = d - da[:, None] * a
  op = oc - oa * a
  qa = np.sum(dp * dp, axis=1)
  qb = 2 * np.sum(dp * op, axis=1)
  qc = op @ op - r * r
  disc = qb * qb - 4 * qa * qc
  t_side = np.full(len(d), np.inf)
  ok = (disc >= 0) & (qa > 1e-12)
  sq = np.sqrt(np.where(ok, disc, 0))
  for sgn in (-1, 1):
    t = (-qb + sgn * sq) / np.where(ok, 2 * qa, 1)
    z = oa + t * da
    hit = ok & (t > 1e-6) & (np.abs(z) <= hl)
    t_side = np.where(hit & (t < t_side), t, t_side)
  t_cap = np.full(len(d), np.inf)
  for s in (-1, 1):
    t = (s * hl - oa) / np.where(np.abs(da) > 1e-12, da, 1e-12)
    p = oc + t[:, None] * d
    radial = p - (p @ a)[:, None] * a
    hit = (t > 1e-6) & (np.sum(radial * radial, axis=1) <= r * r) & (np.abs(da) > 1e-12)
    t_cap = np.where(hit & (t < t_cap), t, t_cap)
  t = np.minimum(t_side, t_cap)
  p = oc + np.where(np.isfinite(t), t, 0)[:, None] * d
  n_side = p - (p @ a)[:, None] * a
  n_side /= np.maximum(np.linalg.norm(n_side, axis=1, keepdims=True), 1e-12)
  n_cap = np.sign(p @ a)[:, None] * a
  n = np.where((t_cap < t_side)[:, None], n_cap, n_side)
  return t, n


def render(
  t_world_cam: np.ndarray,
  k: np.ndarray,
  w: int,
  h: int,
  cyls: list[Cyl],
  *,
  floor_z: float | None = 3.0,
  floor_rgb=(0.76, 0.70, 0.52),
  water: str = "clear",
  max_range: float = 3.0,
  depth_sigma_per_m2: float = 0.02,
  seed: int = 0,
):
  """Returns rgb (H, W, 3) uint8, depth (H, W) f32 (0 invalid), seg (H, W) int32 (-1 water, 0 floor)."""
  rng = np.random.default_rng(seed)
  v, u = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
  pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
  rays_c = pix @ np.linalg.inv(k).T  # z = 1
  r = t_world_cam[:3, :3]
  o = t_world_cam[:3, 3]
  d = rays_c @ r.T
  d /= np.linalg.norm(d, axis=1, keepdims=True)
  best = np.full(len(d), np.inf)
  normal = np.zeros_like(d)
  albedo = np.zeros_like(d)
  seg = np.full(len(d), -1, np.int32)
  if floor_z is not None:
    t = (floor_z - o[2]) / np.where(np.abs(d[:, 2]) > 1e-9, d[:, 2], 1e-9)
    hit = t > 1e-6
    best = np.where(hit, t, best)
    normal[hit] = [0, 0, -1.0]
    albedo[hit] = floor_rgb
    seg[hit] = 0
  for c in cyls:
    t, n = _ray_cylinder(o, d, c)
    hit = t < best
    best = np.where(hit, t, best)
    normal[hit] = n[hit]
    albedo[hit] = c.rgb
    seg[hit] = c.geom
  att, back = WATER[water]
  light = np.array([0.3, 0.0, 1.0]) / np.linalg.norm([0.3, 0.0, 1.0])  # from above, NED down
  shade = 0.35 + 0.65 * np.clip(-(normal @ light), 0, 1)
  tt = np.where(np.isfinite(best), best, 50.0)
  direct = albedo * shade[:, None] * np.exp(-att[None] * tt[:, None])
  img = direct + back[None] * (1 - np.exp(-att[None] * tt[:, None]))
  img = np.where(np.isfinite(best)[:, None], img, back[None])
  img = img + rng.normal(0, 0.01, img.shape)
  rgb = np.clip(img * 255, 0, 255).astype(np.uint8).reshape(h, w, 3)
  zc = tt * (d @ r[:, 2])
  cos_inc = np.abs(np.sum(normal * d, axis=1))
  ok = np.isfinite(best) & (tt <= max_range) & (cos_inc > 0.15)
  zn = zc + rng.normal(0, 1, zc.shape) * depth_sigma_per_m2 * zc**2
  depth = np.where(ok, zn, 0.0).astype(np.float32).reshape(h, w)
  return rgb, depth, seg.reshape(h, w)


def frames(
  t_world_front,
  t_world_wrist,
  cyls,
  *,
  front_size=(320, 240),
  wrist_size=(160, 120),
  front_hfov=80.0,
  wrist_hfov=70.0,
  water="clear",
  floor_z=3.0,
  seed=0,
  wrist_rgb=False,
  t_world_body=None,
  front_depth_sigma_per_m2=0.02,
):
  """A Frames-like namespace (the fields of CONTRACTS.md section 1) of both cameras."""
  kf = intrinsics(*front_size, front_hfov)
  kw = intrinsics(*wrist_size, wrist_hfov)
  rgb, fdepth, fseg = render(
    t_world_front,
    kf,
    *front_size,
    cyls,
    water=water,
    floor_z=floor_z,
    max_range=8.0,
    depth_sigma_per_m2=front_depth_sigma_per_m2,
    seed=seed,
  )
  wrgb, wdepth, wseg = render(
    t_world_wrist, kw, *wrist_size, cyls, water=water, floor_z=floor_z, max_range=2.0, seed=seed + 1
  )
  if water == "turbid":  # a depth camera also fails in turbid water: few returns
    wdepth = np.where(np.random.default_rng(seed).random(wdepth.shape) < 0.9, 0.0, wdepth)
  tb = np.eye(4) if t_world_body is None else t_world_body
  return types.SimpleNamespace(
    rgb=rgb,
    front_depth=fdepth,
    wrist_depth=wdepth.astype(np.float32),
    wrist_rgb=wrgb if wrist_rgb else None,
    front_seg=fseg,
    wrist_seg=wseg,
    K_front=kf.astype(np.float32),
    K_wrist=kw.astype(np.float32),
    T_world_front=t_world_front.astype(np.float32),
    T_world_wrist=t_world_wrist.astype(np.float32),
    T_body_wrist=(np.linalg.inv(tb) @ t_world_wrist).astype(np.float32),
  )
