"""The batched cameras of a World: the front RGB camera on the hull and the wrist RGB-D camera.

Owns Renderer (which geoms are seen, the per-camera rays, the jitted render of one env and its vmap
over a batch) and Frames, the pytree every consumer reads (perception, grading, the `render` CLI).
Does not own the intersection kernels (raycast.py), the camera model (camera.py) or the water and
sensor models (optics.py).

What the cameras see. Geoms of MuJoCo's default visible groups (0: the scene, 1, 2: the robot's
visual geoms) whose colour has alpha >= alpha_min. Hidden: the collision geoms (group 3, e.g. the hull
proxy sphere and the hull/arm collision capsules), sites (group 4+), semi-transparent parts (the
acrylic tubes, alpha 0.35; an opaque-only ray caster cannot draw them honestly) and parked object
slots (alpha 0, sim/scene.py). Colours come from the geom's material when it has one (the robot's
MJCF), else from geom_rgba: a per-env model's geom_rgba and geom_size (task variation, scene.py
VARIED_MODEL_FIELDS) are honoured when that model is passed.

Frames (all camera poses in the OpenCV optical frame: x right, y down, z forward):
  rgb (H, W, 3) uint8 front camera; front_depth (H, W) f32 z-depth m, noise-free, 0 = no return;
  wrist_depth (Hw, Ww) f32 z-depth m with sensor noise and holes, 0 = invalid; wrist_rgb (Hw, Ww, 3)
  uint8 on the wrist depth's pixels (None with the wrist spec's rgb off); wrist_self (Hw, Ww)
  and front_self (H, W) bool: pixels that see the robot itself (the gripper's fingers at the
  wrist; the arm and gripper swinging into the front view), the self-filter a robot computes from
  its own model and joint state; front_seg, wrist_seg (H, W) int32 geom id, -1 = water
  (grading/debug only); K_front, K_wrist (3, 3); T_world_front, T_world_wrist (4, 4) camera ->
  world NED; T_body_wrist (4, 4) camera -> vehicle body FRD (arm kinematics through MuJoCo's
  forward kinematics).

Cost. Rays x geoms per camera, nearest hit by a min over geoms, grouped by primitive type (type
lists are static). Geoms welded to a camera's body that no pixel can see are dropped per camera at
construction (on the hull: the vehicle's own geoms, all behind the front camera). Envs are
independent under vmap: a faulted env (NaN poses) renders black with no returns and touches no
other env.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jp
import mujoco
import numpy as np
from mujoco import mjx

from aquacap_mjx.render import camera as cam_lib
from aquacap_mjx.render import optics as optics_lib
from aquacap_mjx.render import raycast
from aquacap_mjx.render.camera import CameraSpec

DEFAULT_FRONT = CameraSpec("front", 160, 120, min_range=0.0, max_range=30.0, rgb=True)
_DEPTH = optics_lib.optics_data()["depth"]
# The wrist depth camera the agent's observation uses (perception's near-field geometry is tuned and
# tested at this resolution); range limits and the colour stream from the sensor's figures,
# optics.toml [depth] (rgb: the D405 streams colour from its depth imager, on the depth's pixels).
DEFAULT_WRIST = CameraSpec(
  "wrist",
  192,
  144,
  min_range=float(_DEPTH["min_range"]),
  max_range=float(_DEPTH["max_range"]),
  rgb=bool(_DEPTH["rgb"]),
  depth_noise=True,
)


def wrist_spec(width: int = 192, height: int = 144, *, rgb: bool | None = None) -> CameraSpec:
  """DEFAULT_WRIST at another resolution; rgb: with a colour image (None: DEFAULT_WRIST's)."""
  rgb = DEFAULT_WRIST.rgb if rgb is None else bool(rgb)
  return dataclasses.replace(DEFAULT_WRIST, width=int(width), height=int(height), rgb=rgb)


VISIBLE_GROUPS = (0, 1, 2)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Frames:
  """One env's camera frames (see the module docstring). A leading batch axis from render_batch."""

  rgb: jax.Array
  front_depth: jax.Array
  wrist_depth: jax.Array
  front_seg: jax.Array
  wrist_seg: jax.Array
  K_front: jax.Array
  K_wrist: jax.Array
  T_world_front: jax.Array
  T_world_wrist: jax.Array
  T_body_wrist: jax.Array
  wrist_rgb: jax.Array | None = None
  wrist_self: jax.Array | None = None
  front_self: jax.Array | None = None


@dataclasses.dataclass(frozen=True)
class _Cam:
  spec: CameraSpec
  cam_id: int
  k: np.ndarray
  dirs: np.ndarray  # (P, 3) unit rays, optical frame
  zscale: np.ndarray  # (P,) z-depth per unit range
  groups: dict[int, np.ndarray]  # geom type -> candidate geom ids for this camera


class Renderer:
  """Ray-cast cameras of a World (sim/world.py), jitted once per world and resolution.

  world: the World (its scene's MuJoCo model fixes which geoms exist and their types). front, wrist:
  CameraSpec of each camera. optics: a preset ("clear", "coastal", "turbid"), a Jerlov type, an
  optics.Optics, or None for the scene's own water (scenes.toml), falling back to "clear".
  snow, noise: marine snow and sensor noise on/off. forward: run MJX kinematics + camlight on the
  data first (poses then match qpos; a data fresh from mjx.make_data has none). cull: drop the
  geoms welded to a camera's body that it cannot see (exact; off only for tests).
  """

  def __init__(
    self,
    world: Any,
    *,
    front: CameraSpec = DEFAULT_FRONT,
    wrist: CameraSpec = DEFAULT_WRIST,
    optics: str | optics_lib.Optics | None = None,
    visible_groups: tuple[int, ...] = VISIBLE_GROUPS,
    alpha_min: float = 0.5,
    snow: bool = True,
    noise: bool = True,
    forward: bool = True,
    cull: bool = True,
  ):
    self.world = world
    m: mujoco.MjModel = world.mj_model
    self.mj_model = m
    self.mjx_model = world.mjx_model
    if optics is None:
      water = getattr(getattr(getattr(world, "scene", None), "config", None), "water", None)
      optics = water.jerlov if water is not None else "clear"
    self.optics = optics if isinstance(optics, optics_lib.Optics) else optics_lib.load(optics)
    if not snow:
      self.optics = self.optics.replace(snow_count=0)
    self.noise = bool(noise)
    self.forward = bool(forward)
    self.alpha_min = float(alpha_min)
    self.front = self._camera(front)
    self.wrist = self._camera(wrist)
    self._home_qpos = getattr(getattr(world, "scene", None), "home_qpos", None)
    # T_body_wrist is relative to the vehicle; a model without one gives it relative to the world.
    self.vehicle_body = max(int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "vehicle")), 0)
    # The robot's own geoms (vehicle and arm: the vehicle's kinematic tree), for the self mask.
    root = np.asarray(m.body_rootid)
    self._robot_geoms = np.zeros(m.ngeom + 1, dtype=bool)  # last entry: water (-1)
    if self.vehicle_body > 0:
      self._robot_geoms[:-1] = root[np.asarray(m.geom_bodyid)] == root[self.vehicle_body]

    groups: dict[int, list[int]] = {}
    unsupported = []
    for g in range(m.ngeom):
      if int(m.geom_group[g]) not in visible_groups:
        continue
      t = int(m.geom_type[g])
      if t not in raycast.SUPPORTED:
        unsupported.append(f"{m.geom(g).name or g} ({mujoco.mjtGeom(t).name})")
        continue
      groups.setdefault(t, []).append(g)
    if unsupported:
      raise ValueError(f"visible geoms the ray caster cannot draw: {', '.join(unsupported)}")
    self.groups = {t: np.asarray(v, dtype=np.int32) for t, v in groups.items()}
    self.candidates = np.zeros(m.ngeom, dtype=bool)
    for v in self.groups.values():
      self.candidates[v] = True
    self.front = self._cull(self.front, cull)
    self.wrist = self._cull(self.wrist, cull)
    # Material colours are static; geom_rgba (per env) applies to geoms without a material.
    matid = np.asarray(m.geom_matid)
    self._has_mat = matid >= 0
    mat_rgba = np.asarray(m.mat_rgba).reshape(-1, 4)
    self._mat_rgba = np.zeros((m.ngeom, 4), dtype=np.float32)
    self._mat_rgba[self._has_mat] = mat_rgba[matid[self._has_mat]]
    self._is_plane = np.asarray(m.geom_type) == raycast.PLANE
    self._render = jax.jit(self._render_one)
    self._render_batch = jax.jit(self._batched, static_argnames=("chunk",))

  def _camera(self, spec: CameraSpec) -> _Cam:
    m = self.mj_model
    cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, spec.name)
    if cid < 0:
      names = [m.cam(i).name for i in range(m.ncam)]
      raise KeyError(f"the model has no camera {spec.name!r}; cameras: {names}")
    fovy = float(m.cam_fovy[cid]) if spec.fovy_deg is None else float(spec.fovy_deg)
    k = cam_lib.intrinsics(fovy, spec.width, spec.height)
    dirs, zs = cam_lib.pixel_rays(k, spec.width, spec.height)
    return _Cam(spec, int(cid), k, dirs, zs, {})

  def _cull(self, c: _Cam, enabled: bool = True) -> _Cam:
    """The camera's candidate geoms: all visible ones, less those welded to the camera's own body
    (no joint between them, so their place in the image never changes) that no pixel ray hits.
    Exact up to float rounding (tested with sizes grown 2 %); on the hull this drops the vehicle's
    own geoms from the front camera, which all lie behind it."""
    if not enabled:
      return dataclasses.replace(c, groups=dict(self.groups))
    m = self.mj_model
    weld = np.asarray(m.body_weldid)
    rigid = weld[np.asarray(m.geom_bodyid)] == weld[m.cam_bodyid[c.cam_id]]
    d = mujoco.MjData(m)
    if self._home_qpos is not None:
      d.qpos[:] = self._home_qpos
    mujoco.mj_kinematics(m, d)
    mujoco.mj_camlight(m, d)
    rot = d.cam_xmat[c.cam_id].reshape(3, 3) @ cam_lib.MJ_TO_CV
    dirs = jp.asarray(c.dirs @ rot.T, jp.float32)
    origin = jp.asarray(d.cam_xpos[c.cam_id], jp.float32)
    out = {}
    for gt, ids in self.groups.items():
      keep = []
      for g in ids:
        if rigid[g]:
          t, _ = raycast.ray_geom(
            gt,
            jp.asarray(d.geom_xpos[g], jp.float32),
            jp.asarray(d.geom_xmat[g].reshape(3, 3), jp.float32),
            jp.asarray(m.geom_size[g] * 1.02, jp.float32),
            origin,
            dirs,
          )
          if not np.any(np.isfinite(np.asarray(t))):
            continue
        keep.append(g)
      if keep:
        out[gt] = np.asarray(keep, dtype=np.int32)
    return dataclasses.replace(c, groups=out)

  # -- public --------------------------------------------------------------------------------------
  def render(self, data: Any, key: jax.Array, model: Any = None) -> Frames:
    """Frames of one env. data: its mjx.Data; key: PRNG key (noise, snow); model: the env's
    mjx.Model when its geom sizes or colours vary (suite.apply_trial), else the world's."""
    size, rgba = self._leaves(model)
    if size.ndim != 2:
      raise ValueError(f"render: model.geom_size must be (ngeom, 3), got {size.shape}")
    return self._render(data, key, size, rgba, self.optics)

  def render_batch(
    self, data: Any, keys: jax.Array, model: Any = None, *, chunk: int | None = None
  ) -> Frames:
    """Frames of a batch: data with a leading env axis, keys (B, 2) (or (B,) typed keys); model
    either shared (leaves (ngeom, 3)) or per env (leaves (B, ngeom, 3)). chunk: render at most this
    many envs at once (lax.map over vmapped chunks), bounding memory for large batches."""
    size, rgba = self._leaves(model)
    nb = jax.tree_util.tree_leaves(data)[0].shape[0]
    if keys.shape[0] != nb:
      raise ValueError(f"render_batch: {keys.shape[0]} keys for {nb} envs")
    if size.ndim == 3 and size.shape[0] != nb:
      raise ValueError(
        f"render_batch: per-env model leaves for {size.shape[0]} envs, data has {nb}"
      )
    if chunk is not None and chunk < 1:
      raise ValueError(f"render_batch: chunk must be >= 1, got {chunk}")
    if chunk is not None and chunk >= nb:
      chunk = None
    return self._render_batch(data, keys, size, rgba, self.optics, chunk=chunk)

  def _batched(self, data, keys, size, rgba, o, chunk=None):
    per_env = size.ndim == 3
    ax = 0 if per_env else None
    fn = jax.vmap(self._render_one, in_axes=(0, 0, ax, ax, None))
    if chunk is None:
      return fn(data, keys, size, rgba, o)
    if per_env:
      return jax.lax.map(
        lambda x: self._render_one(*x, o), (data, keys, size, rgba), batch_size=chunk
      )
    return jax.lax.map(
      lambda x: self._render_one(*x, size, rgba, o), (data, keys), batch_size=chunk
    )

  def _leaves(self, model: Any):
    m = self.mjx_model if model is None else model
    return jp.asarray(m.geom_size), jp.asarray(m.geom_rgba)

  # -- the jitted body -----------------------------------------------------------------------------
  def _colors(self, geom_rgba: jax.Array) -> jax.Array:
    return jp.where(jp.asarray(self._has_mat)[:, None], jp.asarray(self._mat_rgba), geom_rgba)

  def _cast(self, c: _Cam, d: Any, geom_size, visible):
    rot, pos = cam_lib.pose_cv_nwu(d.cam_xpos[c.cam_id], d.cam_xmat[c.cam_id])
    dirs = jp.asarray(c.dirs, dtype=jp.float32) @ rot.T
    origins = jp.broadcast_to(pos, dirs.shape)
    t, n, g = raycast.cast(origins, dirs, c.groups, d.geom_xpos, d.geom_xmat, geom_size, visible)
    return rot, pos, dirs, t, n, g

  def _render_one(self, d: Any, key: jax.Array, geom_size, geom_rgba, o: optics_lib.Optics):
    if self.forward:
      d = mjx.kinematics(self.mjx_model, d)
      d = mjx.camlight(self.mjx_model, d)
    rgba = self._colors(geom_rgba)
    visible = jp.asarray(self.candidates) & (rgba[:, 3] >= self.alpha_min)
    k_front, k_wrist, k_snow, k_noise, k_wsnow, k_wnoise = jax.random.split(key, 6)

    out: dict[str, Any] = {}
    for name, c, ks, kn in (
      ("front", self.front, k_snow, k_noise),
      ("wrist", self.wrist, k_wsnow, k_wnoise),
    ):
      rot, pos, dirs, t, n, g = self._cast(c, d, geom_size, visible)
      spec = c.spec
      hw = (spec.height, spec.width)
      z = t * jp.asarray(c.zscale, dtype=jp.float32)
      in_range = jp.isfinite(z) & (z >= spec.min_range) & (z <= spec.max_range)
      cos_inc = jp.abs(jp.sum(n * dirs, -1))
      if spec.depth_noise:
        depth = optics_lib.depth_sensor(
          k_wrist if name == "wrist" else k_front, z, cos_inc, o, spec.min_range, spec.max_range
        )
      else:
        depth = jp.where(in_range, z, 0.0)
      out[f"{name}_depth"] = depth.reshape(hw)
      out[f"{name}_seg"] = g.reshape(hw)
      out[f"K_{name}"] = jp.asarray(c.k, dtype=jp.float32)
      out[f"T_world_{name}"] = cam_lib.t_world_cam_ned(d.cam_xpos[c.cam_id], d.cam_xmat[c.cam_id])
      if spec.rgb:
        out[f"{name}_rgb"] = self._shade(c, d, rot, pos, dirs, t, n, g, rgba, z, ks, kn, o)
      else:
        out[f"{name}_rgb"] = None
    vb = self.vehicle_body
    robot = jp.asarray(self._robot_geoms)  # geom id -> the robot's own; the last entry: water
    t_bw = cam_lib.t_body_cam_frd(
      d.cam_xpos[self.wrist.cam_id], d.cam_xmat[self.wrist.cam_id], d.xpos[vb], d.xmat[vb]
    )
    return Frames(
      rgb=out["front_rgb"],
      front_depth=out["front_depth"],
      wrist_depth=out["wrist_depth"],
      front_seg=out["front_seg"],
      wrist_seg=out["wrist_seg"],
      K_front=out["K_front"],
      K_wrist=out["K_wrist"],
      T_world_front=out["T_world_front"],
      T_world_wrist=out["T_world_wrist"],
      T_body_wrist=t_bw,
      wrist_rgb=out["wrist_rgb"],
      wrist_self=robot[out["wrist_seg"]],
      front_self=robot[out["front_seg"]],
    )

  def _shade(self, c: _Cam, d, rot, pos, dirs, t, n, g, rgba, z, k_snow, k_noise, o):
    """Linear radiance -> water -> snow -> sensor, for one camera."""
    hit = g >= 0
    tf = jp.where(hit, t, 0.0)
    p_hit = pos + tf[:, None] * dirs
    # Shade the side facing the camera (a ray from inside a geom sees its back face).
    n_front = jp.where((jp.sum(n * dirs, -1) > 0)[:, None], -n, n)
    albedo = (
      rgba[jp.maximum(g, 0), :3]
      * _plane_texture(p_hit, jp.asarray(self._is_plane)[jp.maximum(g, 0)])[:, None]
    )
    # The vehicle's light: at the front camera, along its axis.
    lrot, lpos = cam_lib.pose_cv_nwu(d.cam_xpos[self.front.cam_id], d.cam_xmat[self.front.cam_id])
    j = optics_lib.radiance(albedo, n_front[:, 2], n_front, p_hit, lpos, lrot[:, 2], o)
    cam_depth = -pos[2]
    b_inf = optics_lib.water_veil(cam_depth, dirs[:, 2], o)
    j_bg, rng_bg = optics_lib.surface_background(cam_depth, dirs[:, 2], o)
    j = jp.where(hit[:, None], j, j_bg)
    rng = jp.where(hit, t, rng_bg)
    lin = optics_lib.attenuate(j, rng, o.beta_d, o.beta_b, b_inf)
    # Light on a speck near the camera: the ambient light plus the vehicle light at ~1 m.
    speck_light = optics_lib.irradiance(cam_depth, o) + o.light_power
    scene_z = jp.where(hit, z, jp.inf)
    lin = lin + optics_lib.marine_snow(
      k_snow, jp.asarray(c.k, jp.float32), c.spec.width, c.spec.height, scene_z, speck_light, o
    )
    lin = lin * optics_lib.exposure_gain(cam_depth, o)
    img = optics_lib.sensor(k_noise, lin, o, noise=self.noise)
    return img.reshape(c.spec.height, c.spec.width, 3)


def _plane_texture(p: jax.Array, is_plane: jax.Array) -> jax.Array:
  """(N,) albedo factor of a procedural mottle on planes (floors, walls), 1 elsewhere: a sum of
  sinusoids of the world position at incommensurate frequencies, so a flat floor shows range and
  motion cues like sediment does. Amplitude +-25 %, our choice."""
  x, y, z = p[..., 0], p[..., 1], p[..., 2]
  a = jp.sin(3.1 * x + 1.7 * y) + jp.sin(-2.3 * x + 4.1 * y + 0.5 * z)
  b = jp.sin(11.3 * x - 7.9 * y + 1.3) * 0.5 + jp.sin(0.7 * x + 0.9 * y - 2.1 * z) * 0.8
  t = (a + b) / 3.3
  return jp.where(is_plane, 1.0 + 0.25 * t, 1.0)


def env_data(batched_data: Any, env: int) -> Any:
  """One env's mjx.Data out of a batch (leading env axis)."""
  return jax.tree_util.tree_map(lambda a: a[env], batched_data)
