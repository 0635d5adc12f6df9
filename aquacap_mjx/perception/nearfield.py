"""Near-field geometry from the wrist depth image (paper Sec. III-B(b)): mask, cloud, ICP, gates.

Owns, for ONE env with fixed shapes (vmap over envs, jit at the edge): the robust background-plane
fit and the depth-protrusion mask, the region grown from a seed pixel (the target's predicted pixel,
so a distractor 0.35 m away is a separate region), the masked back-projection (eq. 1), depth filter,
packing, statistical outlier removal, the PCA centre/axis with both axis hypotheses (side view: the
principal axis; end-on view: the least-variance axis) plus an optional warm start (tracking), ICP of
each against the model from the configured L and d (eq. 2), the better fit, and the acceptance
gates with a reason code. T_BO = T_BC T_CO (eq. 3) is applied by the caller (estimates.py), which
knows T_BC from Frames.

Does not own: which colour or class is the target (segment.py, vocab.py), the rendering, or the
thresholds (models/params/perception.toml via vocab.py). Camera frame: OpenCV (x right, y down,
z forward); depth is z-depth, 0 = invalid.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jp
from jax import lax

from aquacap_mjx.perception import geometry, vocab
from aquacap_mjx.perception.icp import _correspondences
from aquacap_mjx.perception.icp import icp as _icp

# Reason codes (index into REASONS). "ok" is the only accepted one.
REASONS = (
  "ok",
  "no_prior",  # the target's pixel in the wrist image is unknown (not identified upstream)
  "out_of_wrist_view",  # the predicted target pixel lies outside the wrist image or behind it
  "no_protrusion",  # nothing stands out of the background near the predicted pixel
  "too_few_points",  # insufficient valid points after filtering: no estimate (never a wrong one)
  "too_noisy",  # the depth noise at this range is too large against the diameter (too far)
  "not_converged",  # ICP hit its iteration cap
  "low_fitness",
  "high_rmse",
  "extent_too_small",  # too little of the object is seen to fix its centre along the axis
  "extent_too_large",  # the cloud is larger than the object: merged with something else
  "axis_direction",  # the fitted axis contradicts the expected pose (standing / lying)
  "free_space",  # the fitted model would hide surfaces the depth image sees behind it
)
REASON_CODE = {r: i for i, r in enumerate(REASONS)}
POSES = {"any": 0, "standing": 1, "lying": 2}


@dataclasses.dataclass(frozen=True)
class NearfieldConfig:
  """Static settings (perception.toml [nearfield] and [gates])."""

  min_depth_m: float = 0.15
  max_depth_m: float = 1.6
  cloud_size: int = 768
  sor_k: int = 12
  sor_std_ratio: float = 2.0
  protrusion_m: float = 0.006
  protrusion_noise_k: float = 4.0
  protrusion_smooth_px: int = 1
  refine_iterations: int = 0
  axial_steps: int = 0
  axial_cost_tol: float = 0.01
  sunk_tol_m: float = 0.003
  support_max_deg: float = 0.0
  support_contact_m: float = 0.01
  support_chi2: float = 9.21
  depth_sigma_per_m2: float = 0.02
  rmse_noise_k: float = 1.0
  corr_noise_k: float = 3.0
  plane_iterations: int = 6
  plane_stride: int = 4
  icp_iterations: int = 40
  icp_max_corr_m: float = 0.02
  icp_relative_fitness: float = 1e-3
  icp_relative_rmse_m: float = 1e-4
  model_axial: int = 16
  model_around: int = 24
  prior_radius_px: float = 60.0
  grow_iterations: int = 160
  min_points: int = 40
  min_fitness: float = 0.75
  max_rmse_m: float = 0.006
  min_extent_frac: float = 0.5
  min_cap_share: float = 0.15
  max_extent_frac: float = 1.35
  axis_tol_deg: float = 25.0
  max_free_space: float = 0.1
  max_noise_frac: float = 0.25
  max_noise_se_frac: float = 1e9

  @staticmethod
  def from_data() -> NearfieldConfig:
    """perception.toml [nearfield] and [gates]; the depth noise from the wrist sensor's datasheet
    figure in optics.toml [depth] (one place for the sensor)."""
    d = {**vocab.nearfield_config(), **vocab.gates_config()}
    d["depth_sigma_per_m2"] = vocab.depth_sensor_sigma_per_m2()
    names = {f.name: f.type for f in dataclasses.fields(NearfieldConfig)}
    kw = {}
    for k, v in d.items():
      if k not in names:
        raise KeyError(f"perception.toml: unknown near-field setting {k!r}")
      kw[k] = int(v) if isinstance(getattr(NearfieldConfig, k), int) else float(v)
    return NearfieldConfig(**kw)


class NearfieldResult(NamedTuple):
  """One env's near-field estimate (vmapped: leading batch axis on every field).

  pose: (4, 4) T_CO model -> wrist camera (OpenCV frame). center: (3,) camera m. axis: (3,) unit
  camera frame. accepted: () bool. reason: () int32 index into REASONS. fitness, rmse: ICP's.
  points: () valid points after filtering. extent: () observed extent along the fitted axis, m.
  mask_px: () pixels in the grown region. hypothesis: () 0-2 side (middle, -, + along the axis) /
  3 end-on / 4 warm start. free_space: () the free-space violation of the fit (see the gate).
  supported: () bool, the axis was set to the support plane's normal (standing on it; see estimate).
  """

  pose: jax.Array
  center: jax.Array
  axis: jax.Array
  accepted: jax.Array
  reason: jax.Array
  fitness: jax.Array
  rmse: jax.Array
  points: jax.Array
  extent: jax.Array
  mask_px: jax.Array
  hypothesis: jax.Array
  free_space: jax.Array
  supported: jax.Array


def _fit_plane(points: jax.Array, valid: jax.Array, iterations: int, c0: float = 0.2):
  """Robust plane (normal (3,), offset ()) with n.p = offset, by Tukey-weighted IRLS.

  The background (floor) dominates the view; the scale shrinks each iteration so a protruding
  target of a few cm stops pulling the plane. Returns the normal oriented toward the camera (the
  origin lies on the positive side) and the inlier count at the final scale.
  """
  w = valid.astype(points.dtype)

  def weighted_plane(w):
    sw = jp.maximum(jp.sum(w), 1e-9)
    mu = jp.sum(w[:, None] * points, axis=0) / sw
    c = points - mu
    cov = geometry._matmul((w[:, None] * c).T, c) / sw
    _, vecs = jp.linalg.eigh(cov)
    n = vecs[:, 0]
    return n, jp.dot(n, mu)

  def body(i, w):
    n, off = weighted_plane(w)
    r = geometry._matmul(points, n) - off
    scale = c0 * 0.5**i + 0.01
    u = jp.clip(jp.abs(r) / scale, 0.0, 1.0)
    return jp.where(valid, jp.square(1 - jp.square(u)), 0.0)

  w = lax.fori_loop(0, iterations, body, w)
  n, off = weighted_plane(w)
  # Orient toward the camera: the origin must satisfy n.0 - off > 0.
  flip = jp.where(-off < 0, -1.0, 1.0)
  return n * flip, off * flip, jp.sum(w > 0.5)


def protrusion_mask(depth: jax.Array, intrinsics: jax.Array, cfg: NearfieldConfig) -> jax.Array:
  """(H, W) bool protrusion mask; see `protrusion_and_plane`."""
  return protrusion_and_plane(depth, intrinsics, cfg)[0]


def protrusion_and_plane(depth: jax.Array, intrinsics: jax.Array, cfg: NearfieldConfig):
  """((H, W) bool mask, plane normal (3,), offset (), has_plane ()): valid pixels standing out of
  the background plane toward the camera, and that plane (n.p = offset, n toward the camera).
  See `_protrusion_plane_support`."""
  return _protrusion_plane_support(depth, intrinsics, cfg)[:4]


def _protrusion_plane_support(depth: jax.Array, intrinsics: jax.Array, cfg: NearfieldConfig):
  """protrusion_and_plane and the plane's support (() inlier pixels of the subsampled fit).

  With too little background to fit a plane (under 25 % of the subsampled valid pixels agree), every
  valid return within max_depth counts as protruding (the target seen against open water).
  """
  h, w = depth.shape
  pts, valid = geometry.backproject_depth(depth, intrinsics)
  valid = valid & (pts[:, 2] <= cfg.max_depth_m * 2.0)
  s = cfg.plane_stride  # the plane is fitted on every s-th pixel of every s-th row
  sp = pts.reshape(h, w, 3)[::s, ::s].reshape(-1, 3)
  sv = valid.reshape(h, w)[::s, ::s].reshape(-1)
  n, off, support = _fit_plane(sp, sv, cfg.plane_iterations)
  height = geometry._matmul(pts, n) - off  # signed distance toward the camera
  sigma = cfg.depth_sigma_per_m2 * jp.square(pts[:, 2])
  above = height > cfg.protrusion_m + cfg.protrusion_noise_k * sigma
  k = cfg.protrusion_smooth_px
  if k > 1:
    # Far away the noise buries a thin target's height: also test the mean height of the valid
    # pixels in a k x k window, whose noise is sigma / sqrt(count).
    vm = valid.reshape(h, w).astype(pts.dtype)
    hs = lax.reduce_window(
      (jp.where(valid, height, 0.0)).reshape(h, w), 0.0, lax.add, (k, k), (1, 1), "SAME"
    )
    cnt = lax.reduce_window(vm, 0.0, lax.add, (k, k), (1, 1), "SAME")
    hs = (hs / jp.maximum(cnt, 1.0)).reshape(-1)
    sig_s = sigma / jp.sqrt(jp.maximum(cnt, 1.0)).reshape(-1)
    # (and the pixel itself above protrusion_m: the window must not spread the mask onto the floor
    # around the target)
    smooth = (hs > cfg.protrusion_m + cfg.protrusion_noise_k * sig_s) & (height > cfg.protrusion_m)
    above = above | smooth
  has_plane = support >= 0.25 * jp.maximum(jp.sum(sv), 1)
  near = pts[:, 2] <= cfg.max_depth_m
  m = valid & near & jp.where(has_plane, above, True)
  return m.reshape(h, w), n, off, has_plane, support.astype(pts.dtype)


def _dilate(mask: jax.Array) -> jax.Array:
  return lax.reduce_window(mask, False, lax.bitwise_or, (5, 5), (1, 1), "SAME")


def grow_region(mask: jax.Array, seed_px: jax.Array, iterations: int) -> jax.Array:
  """(H, W) bool: the 8-connected (through 5x5 steps, so 1-pixel holes are bridged) part of `mask`
  containing the mask pixel nearest to seed_px (2,) = (u, v); all False for an empty mask."""
  h, w = mask.shape
  v, u = jp.meshgrid(jp.arange(h), jp.arange(w), indexing="ij")
  d2 = jp.square(u - seed_px[0]) + jp.square(v - seed_px[1])
  d2 = jp.where(mask, d2, jp.inf)
  k = jp.argmin(d2.ravel())
  region = jp.zeros(h * w, bool).at[k].set(jp.any(mask)).reshape(h, w)

  def cond(s):
    i, r, changed = s
    return (i < iterations) & changed

  def body(s):
    i, r, _ = s
    r2 = _dilate(r) & mask
    return i + 1, r2, jp.any(r2 != r)

  _, region, _ = lax.while_loop(cond, body, (0, region, jp.array(True)))
  return region


def _init_pose_side(center, axis, radius):
  """Side view: the surface centroid sits ~0.64 r nearer the camera than the axis."""
  view = center / jp.maximum(jp.linalg.norm(center), 1e-9)
  perp = view - jp.dot(view, axis) * axis
  perp = perp / jp.maximum(jp.linalg.norm(perp), 1e-9)
  return geometry.pose_from_center_axis(center + 0.64 * radius * perp, axis)


def _init_pose_end(center, axis, length):
  """End-on view: the centroid lies on the visible cap, L/2 in front of the centre."""
  s = jp.where(jp.dot(axis, center) < 0, -1.0, 1.0)
  a = axis * s
  return geometry.pose_from_center_axis(center + 0.5 * length * a, a)


def estimate(
  depth: jax.Array,
  intrinsics: jax.Array,
  seed_px: jax.Array,
  seed_valid: jax.Array,
  length: jax.Array,
  diameter: jax.Array,
  vertical_cam: jax.Array,
  pose_code: jax.Array,
  warm_pose: jax.Array,
  warm_valid: jax.Array,
  cfg: NearfieldConfig,
  colour_mask: jax.Array | None = None,
  self_mask: jax.Array | None = None,
) -> NearfieldResult:
  """The near-field estimate of one cylinder-like target from one wrist depth image.

  depth: (H, W) wrist z-depth, m (0 invalid). intrinsics: (3, 3) K_wrist.
  seed_px: (2,) (u, v) predicted target pixel in the wrist image (from the front camera's
    identification or the last accepted estimate); seed_valid: () bool.
  length, diameter: () configured L and d, m. vertical_cam: (3,) world vertical in the camera frame
  (for the axis gate). pose_code: () POSES value. warm_pose: (4, 4) last accepted T_CO in this
  camera frame (tracking); warm_valid: () bool. colour_mask: (H, W) bool from a wrist RGB image, or
  None. self_mask: (H, W) bool pixels that see the robot itself (Frames.wrist_self: the fingers,
  too near for a depth return), or None: behind them nothing is known, so they never count as free
  space. Returns a NearfieldResult; `accepted` False means no estimate (reason says why).
  """
  depth = jp.asarray(depth)
  h, w = depth.shape
  dtype = jp.float32
  seed_px = jp.asarray(seed_px, dtype)
  in_image = (seed_px[0] >= 0) & (seed_px[0] <= w - 1) & (seed_px[1] >= 0) & (seed_px[1] <= h - 1)
  prot, plane_n, plane_off, has_plane, plane_support = _protrusion_plane_support(
    depth, intrinsics, cfg
  )
  if colour_mask is not None:
    prot = prot & colour_mask
  v, u = jp.meshgrid(jp.arange(h, dtype=dtype), jp.arange(w, dtype=dtype), indexing="ij")
  near_seed = jp.square(u - seed_px[0]) + jp.square(v - seed_px[1]) <= cfg.prior_radius_px**2
  seed_ok = jp.any(prot & near_seed)
  region = grow_region(prot & seed_ok, seed_px, cfg.grow_iterations)
  mask_px = jp.sum(region)

  pts, valid = geometry.backproject_depth(depth, intrinsics, region)
  valid = geometry.depth_filter(pts, valid, cfg.min_depth_m, cfg.max_depth_m)
  pts, valid = geometry.compact_points(pts, valid, cfg.cloud_size)
  valid = geometry.statistical_outlier_removal(pts, valid, cfg.sor_k, cfg.sor_std_ratio)
  n_pts = jp.sum(valid)
  center, ax1, ext1 = geometry.pca_center_axis(pts, valid)
  cnt = jp.maximum(n_pts, 1)
  centred = jp.where(valid[:, None], pts - center, 0.0)
  _, vecs = jp.linalg.eigh(geometry._matmul(centred.T, centred) / cnt)
  ax3 = vecs[:, 0]

  radius = diameter / 2.0
  # A partial side view fixes the centre along the axis only up to the unseen part (L - extent),
  # and point-to-point ICP has local minima a few cm along the axis (the cap ring catches the side):
  # start from the middle and from both sides, at least L/6 away.
  slack = jp.maximum(0.5 * jp.maximum(length - ext1, 0.0), length / 6.0)
  inits = jp.stack(
    [_init_pose_side(center + k * slack * ax1, ax1, radius) for k in (0.0, -1.0, 1.0)]
    + [_init_pose_end(center, ax3, length), jp.asarray(warm_pose, dtype)]
  )
  model = geometry.cylinder_model_points(
    length, diameter, cfg.model_axial, cfg.model_around, caps=True
  ).astype(dtype)

  def fit(init):
    return _icp(
      pts,
      model,
      init,
      max_iterations=cfg.icp_iterations,
      max_correspondence_distance=max_corr,
      source_mask=valid,
      relative_fitness=cfg.icp_relative_fitness,
      relative_rmse=cfg.icp_relative_rmse_m,
    )

  # Noise grows with range squared: the correspondence distance and the RMSE gate grow with it.
  z_mean = jp.sum(jp.where(valid, pts[:, 2], 0.0)) / cnt
  sigma = cfg.depth_sigma_per_m2 * jp.square(z_mean)
  max_corr = jp.maximum(cfg.icp_max_corr_m, cfg.corr_noise_k * sigma)
  res = jax.vmap(fit)(inits)
  normals = _model_normals(model, length, radius)

  def quality(p):
    """(fitness, inlier rmse) of a pose moved after ICP, as ICP measures them."""
    return _correspondences(pts, valid, n_pts, model, p, jp.square(max_corr), 1024)[2:]

  if cfg.refine_iterations > 0:
    refined = jax.vmap(
      lambda p: refine_visible(
        pts, valid, model, normals, p, sigma, max_corr, cfg.refine_iterations, length, radius
      )
    )(res.pose)
    fit_r, rmse_r = jax.vmap(quality)(refined)
    res = res._replace(pose=refined, fitness=fit_r, inlier_rmse=rmse_r)
  tol = 3.0 * sigma + 0.01

  def seen_through_of(pose):
    return _free_space_violation(
      pose, model, normals, depth, intrinsics, sigma, cfg.max_depth_m, self_mask
    )

  def sunk_of(pose, tol_):
    # A resting object does not sink into the background surface it stands out of.
    height = geometry._matmul(geometry.transform_points(pose, model), plane_n) - plane_off
    return jp.where(has_plane, jp.mean(height < -tol_), 0.0)

  def violation_of(pose):
    return seen_through_of(pose) + sunk_of(pose, tol)

  if cfg.axial_steps > 1:
    # The plane is fitted to hundreds of background pixels: its height error is far below the
    # per-pixel noise (sigma / sqrt(support)).
    sunk_tol = cfg.sunk_tol_m + 3.0 * sigma / jp.sqrt(jp.maximum(plane_support, 1.0))
    sigma_ax = jp.maximum(sigma, z_mean / intrinsics[0, 0])
    shifts = jp.linspace(-0.5, 0.5, cfg.axial_steps) * length

    def place(pose):
      z_loc = geometry.transform_points(_inv(pose), pts)[:, 2]

      def cost(dz):
        shifted = geometry._matmul(pose, jp.eye(4, dtype=dtype).at[2, 3].set(dz))
        outside = jp.clip((jp.abs(z_loc - dz) - length / 2) / (3.0 * sigma_ax), 0.0, 1.0)
        data = jp.sum(jp.where(valid, outside, 0.0)) / cnt
        return data + seen_through_of(shifted) + sunk_of(shifted, sunk_tol), shifted

      c, shifted = jax.vmap(cost)(shifts)
      near_best = c <= jp.min(c) + cfg.axial_cost_tol
      lo = jp.min(jp.where(near_best, shifts, jp.inf))
      hi = jp.max(jp.where(near_best, shifts, -jp.inf))
      return cost(0.5 * (lo + hi))[1]

    placed = jax.vmap(place)(res.pose)
    fit_p, rmse_p = jax.vmap(quality)(placed)
    res = res._replace(pose=placed, fitness=fit_p, inlier_rmse=rmse_p)

  violation = jax.vmap(violation_of)(res.pose)
  n_h = inits.shape[0]
  usable = (jp.arange(n_h) < n_h - 1) | warm_valid
  # The better fit: high fitness first, then low RMSE (a wrong-axis start converges to a poor fit).
  # and a model that claims space the camera sees through is wrong (the axial slide of a partial
  # view: the depth image shows the floor where the slid model would stand).
  score = res.fitness - res.inlier_rmse / max_corr * 0.5 - 2.0 * violation
  score = jp.where(usable, score, -jp.inf)
  best = jp.argmax(score)
  pose = res.pose[best]
  fitness, rmse, converged = res.fitness[best], res.inlier_rmse[best], res.converged[best]
  free_space = violation[best]
  supported = jp.array(False)
  if cfg.support_max_deg > 0:
    # A cylinder standing on the background surface it stands out of rests on its cap: its axis is
    # that plane's normal. Where the fit's lower end touches the plane and leans less than
    # support_max_deg, refit with the axis on the normal (translation only, then the axial search)
    # and keep it unless the depth data reject it (range residuals: chi-square rise over
    # support_chi2). Far away the depth noise leaves the lean toward the camera to few points
    # (4-5 deg at 1 m for a 40 mm cylinder); the plane's normal comes from hundreds.
    a0 = pose[:3, 2]
    cos_n = jp.abs(jp.dot(a0, plane_n))
    h_c = jp.dot(pose[:3, 3], plane_n) - plane_off
    h_low = h_c - 0.5 * length * cos_n - radius * jp.sqrt(jp.maximum(1.0 - cos_n**2, 0.0))
    contact = has_plane & (cos_n >= jp.cos(jp.deg2rad(cfg.support_max_deg)))
    contact &= jp.abs(h_low) <= cfg.support_contact_m + 2.0 * sigma
    c0 = pose[:3, 3] - (h_c - 0.5 * length) * plane_n
    cand = geometry.pose_from_center_axis(c0, plane_n).astype(dtype)
    cand = refine_visible(
      pts, valid, model, normals, cand, sigma, max_corr, cfg.refine_iterations, length, radius, True
    )
    if cfg.axial_steps > 1:
      cand = place(cand)
    sig_r = jp.maximum(sigma, 1e-3)
    rise = _ray_chi2(pts, valid, cand, radius, length, sig_r) - _ray_chi2(
      pts, valid, pose, radius, length, sig_r
    )
    supported = contact & (rise <= cfg.support_chi2)
    fit_c, rmse_c = quality(cand)
    viol_c = violation_of(cand)
    pose = jp.where(supported, cand, pose)
    fitness = jp.where(supported, fit_c, fitness)
    rmse = jp.where(supported, rmse_c, rmse)
    free_space = jp.where(supported, viol_c, free_space)
  c_fit, a_fit = pose[:3, 3], pose[:3, 2]

  # Visible extent in the fitted object frame.
  local = geometry.transform_points(_inv(pose), pts)
  z = local[:, 2]
  z_lo = jp.min(jp.where(valid, z, jp.inf))
  z_hi = jp.max(jp.where(valid, z, -jp.inf))
  extent = jp.where(n_pts > 0, z_hi - z_lo, 0.0)
  near_cap = valid & (jp.abs(jp.abs(z) - length / 2) < 0.15 * radius + 0.003)
  near_cap &= jp.hypot(local[:, 0], local[:, 1]) < 0.85 * radius
  cap_share = jp.sum(near_cap) / cnt

  vert = jp.asarray(vertical_cam, dtype)
  vert = vert / jp.maximum(jp.linalg.norm(vert), 1e-9)
  cos_v = jp.abs(jp.dot(a_fit, vert))
  tol = jp.cos(jp.deg2rad(cfg.axis_tol_deg))
  axis_ok = jp.select(
    [pose_code == 1, pose_code == 2],
    [cos_v >= tol, cos_v <= jp.sin(jp.deg2rad(cfg.axis_tol_deg))],
    True,
  )
  checks = [
    (~seed_valid, "no_prior"),
    (~in_image, "out_of_wrist_view"),
    (~seed_ok, "no_protrusion"),
    (n_pts < cfg.min_points, "too_few_points"),
    (
      (sigma > cfg.max_noise_frac * diameter)
      | (sigma / jp.sqrt(jp.maximum(n_pts, 1)) > cfg.max_noise_se_frac * diameter),
      "too_noisy",
    ),
    (~converged, "not_converged"),
    (fitness < cfg.min_fitness, "low_fitness"),
    (rmse > cfg.max_rmse_m + cfg.rmse_noise_k * sigma, "high_rmse"),
    (extent > cfg.max_extent_frac * length, "extent_too_large"),
    ((extent < cfg.min_extent_frac * length) & (cap_share < cfg.min_cap_share), "extent_too_small"),
    (~axis_ok, "axis_direction"),
    (free_space > cfg.max_free_space, "free_space"),
  ]
  reason = jp.array(0, jp.int32)
  for cond, name in reversed(checks):  # the first failing check in the list wins
    reason = jp.where(cond, jp.int32(REASON_CODE[name]), reason)
  accepted = reason == 0
  return NearfieldResult(
    pose=pose,
    center=c_fit,
    axis=a_fit,
    accepted=accepted,
    reason=reason,
    fitness=fitness,
    rmse=rmse,
    points=n_pts,
    extent=extent,
    mask_px=mask_px,
    hypothesis=best.astype(jp.int32),
    free_space=free_space,
    supported=supported,
  )


def _model_normals(model: jax.Array, length, radius) -> jax.Array:
  """(M, 3) outward normals of cylinder_model_points: radial on the side and the rims, +-z on the
  inner cap points."""
  rho = jp.hypot(model[:, 0], model[:, 1])
  side = (
    jp.stack([model[:, 0], model[:, 1], jp.zeros_like(rho)], -1) / jp.maximum(rho, 1e-9)[:, None]
  )
  cap = jp.stack([jp.zeros_like(rho), jp.zeros_like(rho), jp.sign(model[:, 2])], -1)
  return jp.where((rho >= radius * 0.999)[:, None], side, cap)


def _free_space_violation(
  pose, model, normals, depth, intrinsics, sigma, max_range, self_mask=None
) -> jax.Array:
  """Share of the model's camera-facing points (inside the image, nearer than max_range, not behind
  the robot's own pixels `self_mask`) that the measured depth sees behind: measured > model z +
  3 sigma + 1 cm, or no return around that pixel at all (nothing is there within the range)."""
  h, w = depth.shape
  p = geometry.transform_points(pose, model)
  n = geometry._matmul(normals, pose[:3, :3].T)
  # Clearly facing points only (within 60 deg of the view ray): silhouette points round onto
  # background pixels.
  facing = jp.sum(n * p, axis=-1) < -0.5 * jp.linalg.norm(p, axis=-1)
  uvw = geometry._matmul(p, jp.asarray(intrinsics).T)
  z = p[:, 2]
  u = jp.round(uvw[:, 0] / jp.maximum(z, 1e-6)).astype(jp.int32)
  v = jp.round(uvw[:, 1] / jp.maximum(z, 1e-6)).astype(jp.int32)
  inside = (z > 1e-3) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
  # The nearest return in a 3x3 neighbourhood: one pixel of rounding never counts as seen-through.
  near = jp.where(depth > 0, depth, jp.inf)
  near = lax.reduce_window(near, jp.inf, lax.min, (3, 3), (1, 1), "SAME")
  d = near[jp.clip(v, 0, h - 1), jp.clip(u, 0, w - 1)]
  # No return anywhere in the neighbourhood (open water within range) is free space too.
  d = jp.where(jp.isfinite(d), d, jp.inf)
  test = facing & inside & (z < max_range)
  if self_mask is not None:
    own = lax.reduce_window(
      jp.asarray(self_mask, bool), False, lax.bitwise_or, (3, 3), (1, 1), "SAME"
    )
    test = test & ~own[jp.clip(v, 0, h - 1), jp.clip(u, 0, w - 1)]
  behind = test & (d > z + 3.0 * sigma + 0.01)
  return jp.sum(behind) / jp.maximum(jp.sum(test), 1)


def _rotvec(w: jax.Array) -> jax.Array:
  """(3, 3) rotation of a rotation vector (Rodrigues)."""
  th = jp.linalg.norm(w)
  k = w / jp.maximum(th, 1e-12)
  kx = jp.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]], w.dtype)
  return jp.eye(3, dtype=w.dtype) + jp.sin(th) * kx + (1.0 - jp.cos(th)) * geometry._matmul(kx, kx)


def ray_cylinder(dirs: jax.Array, pose: jax.Array, radius, length):
  """First hits of rays from the camera origin with a finite solid cylinder (side and caps).

  dirs: (N, 3) ray directions (need not be unit), camera frame. pose: (4, 4) T_CO of the cylinder
  (its z axis the cylinder's axis, origin its centre). Returns (hit (N,) bool, t (N,) ray
  parameter of the hit, normal (N, 3) outward unit normal there).
  """
  c, a = pose[:3, 3], pose[:3, 2]
  da = geometry._matmul(dirs, a)
  d_perp = dirs - da[:, None] * a
  c_perp = c - jp.dot(c, a) * a
  qa = jp.sum(jp.square(d_perp), -1)
  qb = geometry._matmul(d_perp, c_perp)
  qc = jp.dot(c_perp, c_perp) - jp.square(radius)
  disc = jp.square(qb) - qa * qc
  t_side = (qb - jp.sqrt(jp.maximum(disc, 0.0))) / jp.maximum(qa, 1e-12)
  p_side = t_side[:, None] * dirs - c
  ax_side = geometry._matmul(p_side, a)
  side_ok = (disc >= 0) & (qa > 1e-12) & (t_side > 0) & (jp.abs(ax_side) <= length / 2)
  n_side = (p_side - ax_side[:, None] * a) / radius
  # The cap that faces the camera: the one whose outward normal points against the rays.
  sgn = jp.where(jp.dot(c, a) > 0, -1.0, 1.0)
  cap_c = c + sgn * 0.5 * length * a
  t_cap = jp.dot(cap_c, a) / jp.where(jp.abs(da) > 1e-12, da, 1e-12)
  off = t_cap[:, None] * dirs - cap_c
  cap_ok = (jp.abs(da) > 1e-12) & (t_cap > 0) & (jp.sum(jp.square(off), -1) <= jp.square(radius))
  t_cap = jp.where(cap_ok, t_cap, jp.inf)
  t_side = jp.where(side_ok, t_side, jp.inf)
  use_cap = t_cap < t_side
  t = jp.minimum(t_cap, t_side)
  normal = jp.where(use_cap[:, None], jp.broadcast_to(sgn * a, dirs.shape), n_side)
  return jp.isfinite(t), jp.where(jp.isfinite(t), t, 0.0), normal


def refine_visible(
  pts, valid, model, normals, pose, sigma, max_corr, iterations, length, radius, lock_rotation=False
):
  """Point-to-plane refinement of an ICP pose with correspondences along the viewing rays.

  Each iteration pairs every valid point with the first hit of its pixel's ray on the cylinder
  (ray_cylinder), or, where the ray misses it, with the nearest model point among those facing the
  camera, and solves the linearised point-to-plane least squares (Chen & Medioni 1992; Open3D's
  TransformationEstimationPointToPlane) with Tukey weights at 4.685 max(sigma, 2 mm), damped
  (Levenberg) for the unobservable roll about the axis. Why: a depth camera's error lies along the
  ray; nearest-point pairs (ICP) match a point measured behind the visible surface to the back or
  the rim of the model and one measured in front to the front surface, which pulls the fit toward
  the camera once the noise is comparable to the radius (1.7 cm at 1 m, sigma 2 cm, d 4 cm).
  lock_rotation (static): translation only. Returns the refined (4, 4) pose.
  """
  c = 4.685 * jp.maximum(sigma, 0.002)
  lock = jp.array([1e9 if lock_rotation else 0.0] * 3 + [0.0] * 3)
  dirs = pts / jp.maximum(jp.linalg.norm(pts, axis=-1, keepdims=True), 1e-9)

  def body(_, pose):
    rot, t = pose[:3, :3], pose[:3, 3]
    mc = geometry._matmul(model, rot.T) + t
    nc = geometry._matmul(normals, rot.T)
    facing = jp.sum(nc * mc, axis=-1) < 0.0
    d2 = geometry._pairwise_sq_dist(pts, mc)
    d2 = jp.where(facing[None, :], d2, jp.inf)
    idx = jp.argmin(d2, axis=-1)
    dmin = jp.sqrt(jp.min(d2, axis=-1))
    hit, t_hit, n_hit = ray_cylinder(dirs, pose, radius, length)
    m = jp.where(hit[:, None], t_hit[:, None] * dirs, mc[idx])
    n = jp.where(hit[:, None], n_hit, nc[idx])
    dist = jp.where(hit, jp.linalg.norm(pts - m, axis=-1), dmin)
    r = jp.sum((pts - m) * n, axis=-1)
    u = jp.clip(jp.abs(r) / c, 0.0, 1.0)
    w = jp.where(valid & (dist < max_corr), jp.square(1.0 - jp.square(u)), 0.0)
    a = jp.concatenate([jp.cross(m, n), n], axis=-1)  # (N, 6): d r / d (omega, v)
    ata = geometry._matmul((a * w[:, None]).T, a)
    atb = geometry._matmul((a * w[:, None]).T, r)
    lam = 1e-6 * jp.trace(ata) + 1e-12
    damp = lam * (1.0 + lock.astype(ata.dtype))
    x = jp.linalg.solve(ata + jp.diag(damp), atb)
    ok = jp.all(jp.isfinite(x)) & (jp.sum(w) >= 6)
    x = jp.where(ok, x, 0.0)
    dr = _rotvec(x[:3])
    upd = jp.eye(4, dtype=pose.dtype).at[:3, :3].set(dr).at[:3, 3].set(x[3:])
    return geometry._matmul(upd, pose)

  return lax.fori_loop(0, iterations, body, pose)


def _ray_chi2(pts, valid, pose, radius, length, sigma):
  """Sum over valid points of min((range residual / sigma)^2, 9): the measured range along each
  pixel's ray against the model's first hit there (a miss counts 9, a 3-sigma outlier)."""
  rng = jp.linalg.norm(pts, axis=-1)
  dirs = pts / jp.maximum(rng, 1e-9)[:, None]
  hit, t, _ = ray_cylinder(dirs, pose, radius, length)
  r2 = jp.where(hit, jp.square((rng - t) / sigma), 9.0)
  return jp.sum(jp.where(valid, jp.minimum(r2, 9.0), 0.0))


def _inv(t: jax.Array) -> jax.Array:
  r, p = t[:3, :3], t[:3, 3]
  return jp.eye(4, dtype=t.dtype).at[:3, :3].set(r.T).at[:3, 3].set(-r.T @ p)


def project(intrinsics: jax.Array, t_world_cam: jax.Array, p_world: jax.Array):
  """Pixel (u, v) of a world point in a camera (OpenCV frame), and whether it lies in front of it.

  intrinsics: (3, 3). t_world_cam: (4, 4) camera -> world. p_world: (3,). Returns ((2,), () bool).
  """
  p = geometry.transform_points(_inv(jp.asarray(t_world_cam)), jp.asarray(p_world)[None])[0]
  z = p[2]
  uvw = geometry._matmul(jp.asarray(intrinsics), p)
  uv = uvw[:2] / jp.where(jp.abs(z) > 1e-9, z, 1e-9)
  return uv, z > 1e-3
