"""AquaCap-Perception end to end (paper Sec. III-B): camera frames -> structured observation.

Owns `Perception` (Frames of one env -> the "target" and "landmarks" fields of the structured
observation of CONTRACTS.md section 2, with the tracking state of the last accepted estimate per
env) and `PerceptionEstimates` (the robot API's EstimateSource over a running backend and a
renderer: `estimate(env, target)` and `observation(env)`). Modes:

  geometric: OpenCV colour identification in the front image (or inside a VLM box when a vision
    client is given), the front depth for a coarse position, then the wrist-depth protrusion mask,
    back-projection, filtering, PCA and ICP with gates (nearfield.py); T_BO = T_BC T_CO.
  vlm_only: the seed's ablation: a box (from the VLM; without a client, the OpenCV box), its centre
    back-projected with depth (wrist depth where the centre falls in the wrist image, else the front
    depth); no protrusion mask, no ICP, so no axis.

Does not own rendering (aquacap_mjx/render), the robot state (the backend), the primitives (robot
api), or any ground truth: nothing here reads object poses from the simulator.
"""

from __future__ import annotations

import functools
import math
import threading
from typing import Any

import jax
import numpy as np

from aquacap_mjx.perception import landmarks as landmarks_lib
from aquacap_mjx.perception import nearfield, segment, vlm, vocab
from aquacap_mjx.sim import frames as sim_frames

MODES = ("geometric", "vlm_only")
_CONF_COARSE = 0.5  # confidence factor of a position without accepted near-field geometry


@functools.cache
def _jitted_estimate(cfg: nearfield.NearfieldConfig):
  """One jitted near-field estimate per configuration, shared by every Perception."""
  return jax.jit(functools.partial(nearfield.estimate, cfg=cfg))


# The per-env host path calls these once per observation: jitted, they are one dispatch each
# instead of a few dozen eager ops (which, over dozens of env threads, serialise on the GIL).
_project = jax.jit(nearfield.project)


def _np(x) -> np.ndarray | None:
  return None if x is None else np.asarray(x)


def _round(v, nd=3):
  return None if v is None else [round(float(a), nd) for a in v]


def _yaw_of_quat(q) -> float:
  w, x, y, z = (float(a) for a in q)
  return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class Perception:
  """Frames -> target and landmark observations for one task (no backend, no ground truth).

  spec: a TargetSpec (or an instruction string, parsed). mode: "geometric" | "vlm_only".
  vlm_client: a ChatClient with a "vlm" role model (aquacap_mjx.llm), or None (OpenCV only).
  landmarks: {scene landmark name: LandmarkSpec} to report (see `landmarks_for_scene`).
  """

  def __init__(
    self,
    spec: vocab.TargetSpec | str,
    *,
    mode: str = "geometric",
    vlm_client: Any = None,
    landmarks: dict[str, vocab.LandmarkSpec] | None = None,
    instruction: str | None = None,
    config: nearfield.NearfieldConfig | None = None,
    track_timeout_s: float = 3.0,
  ):
    if mode not in MODES:
      raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if isinstance(spec, str):
      instruction = instruction or spec
      spec = vocab.parse_instruction(spec)
    self.spec = spec
    self.instruction = instruction
    self.mode = mode
    self.vlm_client = vlm_client
    self.cfg = config or nearfield.NearfieldConfig.from_data()
    self.landmark_specs = dict(landmarks or {})
    self.track_timeout_s = float(track_timeout_s)
    self._nf = _jitted_estimate(self.cfg)
    self._tracks: dict[Any, tuple[np.ndarray, float]] = {}
    self._landmark_filter = landmarks_lib.LandmarkFilter()
    self._lock = threading.Lock()

  # -- identification --------------------------------------------------------------------------------
  def _identify(self, f) -> tuple[segment.Detection, tuple[int, int, int, int] | None, str]:
    rgb = _np(f.rgb)
    depth = _np(f.front_depth)
    k = _np(f.K_front)
    size = self.spec.size
    box = None
    source = "perception"
    if self.vlm_client is not None:
      box = vlm.locate(self.vlm_client, rgb, self.instruction or self._describe())
      source = "vlm"
      if box is None:
        return segment.Detection(False, "vlm_not_found", 0.0), None, source
    det = segment.detect(
      rgb,
      self.spec.colour,
      size=size,
      depth=depth,
      intrinsics=k,
      roi=box,
      exclude=_np(getattr(f, "front_self", None)),
    )
    return det, box, source

  def _describe(self) -> str:
    c = f"{self.spec.colour} " if self.spec.colour else ""
    return f"the {c}{self.spec.cls}"

  # -- one env's target --------------------------------------------------------------------------------
  def target(
    self, f, *, vehicle: np.ndarray | None = None, time_s: float = 0.0, key: Any = 0
  ) -> tuple[dict[str, Any], dict[str, Any]]:
    """The observation's "target" field for one env's Frames, and internals (poses, detection).

    vehicle: (13,) NED vehicle state (position, quaternion, body velocity) for range and bearing
    relative to the heading (None: relative to the front camera). time_s: sim time (tracking).
    key: the tracking slot (the env index).
    """
    spec = self.spec
    out: dict[str, Any] = {
      "name": "target",
      "class": spec.cls,
      "colour": spec.colour,
      "visible": False,
      "confidence": 0.0,
      "range_m": None,
      "bearing_deg": None,
      "position": None,
      "axis": None,
      "quality": {"accepted": False, "reason": "", "fitness": None, "rmse_m": None, "points": 0},
      "source": "perception",
    }
    internals: dict[str, Any] = {}
    if spec.size is None:
      out["quality"]["reason"] = "no_object_class"
      return out, internals
    t_wf = np.asarray(f.T_world_front, np.float64)
    t_ww, k_w = np.asarray(f.T_world_wrist, np.float64), np.asarray(f.K_wrist, np.float64)
    det, box, source = self._identify(f)
    out["source"] = source
    internals["detection"] = det
    front_pos = None
    if det.visible:
      front_pos = self._front_position(f, det, box)
    # Wrist seed: the wrist RGB when there is one (not in water the front image finds too turbid:
    # colour there is no identification), else the front estimate projected, else the last
    # accepted estimate (tracking).
    seed_px, seed_ok = np.zeros(2), False
    wrist_rgb = _np(getattr(f, "wrist_rgb", None))
    if self.mode == "geometric" and wrist_rgb is not None and det.reason != "too_turbid":
      wdet = segment.detect(
        wrist_rgb,
        spec.colour,
        size=spec.size,
        depth=_np(f.wrist_depth),
        intrinsics=k_w,
        turbidity=False,  # its reason is not used; the front image judges the water
        exclude=_np(getattr(f, "wrist_self", None)),
      )
      if wdet.visible:
        seed_px, seed_ok = np.asarray(wdet.blob.centroid), True
    track = self._track(key, time_s)
    if not seed_ok and front_pos is not None:
      uv, front = _project(k_w.astype(np.float32), t_ww.astype(np.float32), np.float32(front_pos))
      seed_px, seed_ok = np.asarray(uv), bool(front)
    if not seed_ok and track is not None:
      uv, front = _project(
        k_w.astype(np.float32), t_ww.astype(np.float32), np.float32(track[:3, 3])
      )
      seed_px, seed_ok = np.asarray(uv), bool(front)

    pos = axis = None
    accepted = False
    reason = det.reason if not det.visible else "ok"
    conf = det.confidence
    if self.mode == "vlm_only":
      pos = self._vlm_only_position(f, seed_px, seed_ok) if det.visible else None
      if pos is None and det.visible:
        pos, reason = front_pos, "ok" if front_pos is not None else "no_depth"
      accepted = pos is not None
      reason = "ok" if accepted else reason
    elif seed_ok:
      warm = np.eye(4)
      if track is not None:
        warm = np.linalg.inv(t_ww) @ track
      vert = t_ww[:3, :3].T @ np.array([0.0, 0.0, 1.0])
      # Host arrays straight into the jitted call (one transfer each, no eager conversions).
      res = self._nf(
        np.asarray(f.wrist_depth, np.float32),
        k_w.astype(np.float32),
        np.asarray(seed_px, np.float32),
        np.bool_(True),
        np.float32(spec.size[0]),
        np.float32(spec.size[1]),
        vert.astype(np.float32),
        np.int32(nearfield.POSES.get(spec.pose, 0)),
        warm.astype(np.float32),
        np.bool_(track is not None),
        self_mask=_np(getattr(f, "wrist_self", None)),
      )
      res = jax.device_get(res)
      internals["nearfield"] = res
      nf_reason = nearfield.REASONS[int(res.reason)]
      out["quality"].update(
        fitness=round(float(res.fitness), 4),
        rmse_m=round(float(res.rmse), 5),
        points=int(res.points),
      )
      if bool(res.accepted):
        t_co = np.asarray(res.pose, np.float64)
        t_wo = t_ww @ t_co
        t_bo = np.asarray(f.T_body_wrist, np.float64) @ t_co  # eq. (3): T_BO = T_BC T_CO
        internals.update(T_world_obj=t_wo, T_body_obj=t_bo, T_cam_obj=t_co)
        pos, axis = t_wo[:3, 3], t_wo[:3, 2]
        axis = axis * (1.0 if axis[np.argmax(np.abs(axis))] >= 0 else -1.0)
        accepted = True
        reason = "ok"
        conf = max(conf, 0.5) * float(np.clip(res.fitness, 0, 1))
        with self._lock:
          self._tracks[key] = (t_wo, time_s)
      else:
        reason = nf_reason
        pos = front_pos
        conf *= _CONF_COARSE
    else:
      pos = front_pos
      if det.visible:
        reason = "out_of_wrist_view" if front_pos is not None else "no_depth"
        conf *= _CONF_COARSE
    visible = det.visible or accepted
    out["visible"] = bool(visible)
    out["confidence"] = round(float(conf if visible else 0.0), 3)
    out["position"] = _round(pos)
    out["axis"] = _round(axis)
    out["quality"]["accepted"] = bool(accepted)
    out["quality"]["reason"] = reason
    if pos is not None:
      rng, brg = self._range_bearing(np.asarray(pos), vehicle, t_wf)
      out["range_m"], out["bearing_deg"] = round(rng, 3), round(brg, 2)
    elif not visible and det.cue_px is not None:
      # Too small to be the target from here: the bearing of its colour, a place to look closer.
      ray = np.linalg.solve(np.asarray(f.K_front, np.float64), [*det.cue_px, 1.0])  # z = 1
      ray_w = t_wf[:3, :3] @ ray
      brg = sim_frames.wrap_deg(
        math.degrees(math.atan2(ray_w[1], ray_w[0]) - self._heading(vehicle, t_wf))
      )
      out["quality"]["cue_bearing_deg"] = round(brg, 2)
      # ... and its elevation (deg, + = above the horizontal): a cue low in the view is lost by
      # closing in at the same depth.
      elev = math.degrees(math.atan2(-ray_w[2], math.hypot(ray_w[0], ray_w[1])))  # NED: z down
      out["quality"]["cue_elevation_deg"] = round(elev, 2)
      if det.cue_depth_m is not None:  # range from the front camera along that ray
        out["quality"]["cue_range_m"] = round(float(det.cue_depth_m * np.linalg.norm(ray)), 3)
    internals["front_position"] = front_pos
    internals["seed_px"] = seed_px if seed_ok else None
    return out, internals

  def _front_position(self, f, det, box) -> np.ndarray | None:
    """World position of the detected blob: the median of its back-projected front-depth points,
    or (no depth) along the centroid ray at the range the known size implies."""
    depth, k = np.asarray(f.front_depth), np.asarray(f.K_front, np.float64)
    t_wf = np.asarray(f.T_world_front, np.float64)
    pts = landmarks_lib.backproject(depth, k, det.mask)
    if len(pts) >= 5:
      return landmarks_lib.to_world(t_wf, np.median(pts, axis=0))
    length, dia = self.spec.size
    x, y, w, h = det.blob.bbox
    z = k[0, 0] * math.hypot(length, dia) / max(math.hypot(w, h), 1.0)
    u, v = det.blob.centroid
    ray = np.linalg.inv(k) @ np.array([u, v, 1.0])
    return landmarks_lib.to_world(t_wf, ray * z)

  def _vlm_only_position(self, f, seed_px, seed_ok) -> np.ndarray | None:
    """The seed's ablation: the box centre's depth, back-projected (wrist when it sees it)."""
    if not seed_ok:
      return None
    d = np.asarray(f.wrist_depth)
    h, w = d.shape
    u, v = int(round(seed_px[0])), int(round(seed_px[1]))
    if not (0 <= u < w and 0 <= v < h):
      return None
    win = d[max(0, v - 2) : v + 3, max(0, u - 2) : u + 3]
    win = win[win > 0]
    if win.size == 0:
      return None
    z = float(np.median(win))
    k = np.asarray(f.K_wrist, np.float64)
    p = np.linalg.inv(k) @ np.array([u, v, 1.0]) * z
    return landmarks_lib.to_world(np.asarray(f.T_world_wrist, np.float64), p)

  def _track(self, key, time_s) -> np.ndarray | None:
    with self._lock:
      t = self._tracks.get(key)
    if t is None or time_s - t[1] > self.track_timeout_s or time_s < t[1]:
      return None
    return t[0]

  def reset_track(self, key: Any = None) -> None:
    with self._lock:
      if key is None:
        self._tracks.clear()
      else:
        self._tracks.pop(key, None)
    self._landmark_filter.reset(key)

  @staticmethod
  def _heading(vehicle, t_wf) -> float:
    """Yaw (rad) bearings are relative to: the vehicle's, else the front camera's."""
    if vehicle is not None:
      return _yaw_of_quat(vehicle[3:7])
    fwd = t_wf[:3, 2]
    return math.atan2(fwd[1], fwd[0])

  @staticmethod
  def _range_bearing(p, vehicle, t_wf) -> tuple[float, float]:
    origin = np.asarray(vehicle[:3], np.float64) if vehicle is not None else t_wf[:3, 3]
    yaw = Perception._heading(vehicle, t_wf)
    d = p - origin
    rng = float(np.linalg.norm(d))
    brg = sim_frames.wrap_deg(math.degrees(math.atan2(d[1], d[0]) - yaw))
    return rng, brg

  # -- landmarks -------------------------------------------------------------------------------------
  def landmarks(
    self,
    f,
    *,
    vehicle: np.ndarray | None = None,
    time_s: float | None = None,
    key: Any = 0,
    zimg: np.ndarray | None = None,
  ) -> dict[str, dict[str, Any]]:
    """The observation's "landmarks" field (perception/landmarks.py: size-gated detections in the
    front image, ranged by the front depth or the known size; with time_s, static landmarks fused
    over time per tracking slot `key`). zimg: the frame's landmarks.world_depth, when known."""
    return landmarks_lib.observe(
      f,
      self.landmark_specs,
      self._range_bearing,
      vehicle=vehicle,
      time_s=time_s,
      key=key,
      tracker=self._landmark_filter,
      zimg=zimg,
    )


def landmarks_for_scene(
  scene_cfg: Any, scene_name: str | None = None
) -> dict[str, vocab.LandmarkSpec]:
  """The vocabulary landmarks present in a scene (sim/scene.py SceneConfig): the scene landmark
  name (e.g. "charge_station", "pool_pipe_start", "wreck", "basket", "boat") -> its LandmarkSpec."""
  names = [lm.name for lm in getattr(scene_cfg, "landmarks", ())]
  if getattr(scene_cfg, "boat", None) is not None:
    names.append(scene_cfg.boat.name)
  out = {}
  for key, spec in vocab.landmark_specs().items():
    s = vocab.landmark_for_scene(key, scene_name)
    for n in names:
      if n == spec.landmark or (spec.landmark == "pipe" and n.endswith("pipe_start")):
        out[n] = s
  return out


class PerceptionEstimates:
  """The robot API's EstimateSource from perception (never from ground truth).

  backend: a MjxBatchBackend (state(env), wstate, world). renderer: aquacap_mjx.render.Renderer of
  the same world. task_or_spec: a suite TaskSpec (its instruction, configured L and d, scene), a
  TargetSpec, or an instruction string. mode: "geometric" | "vlm_only". vlm_client: ChatClient for
  VLM-prompted identification. models: per-env mjx.Model (task variation) or None (the world's).
  bias_frd: a constant error (m) added to every reported target position, in the vehicle's
  heading frame (forward, right, down: the yaw only), as a camera-to-body calibration error would
  make it; for fault-injection runs (None: no bias). Range and bearing follow the biased position.
  """

  name = "perception"

  def __init__(
    self,
    backend: Any,
    renderer: Any,
    task_or_spec: Any,
    *,
    mode: str = "geometric",
    vlm_client: Any = None,
    models: Any = None,
    seed: int = 0,
    bias_frd: Any = None,
  ):
    instruction = None
    scene_name = None
    if isinstance(task_or_spec, vocab.TargetSpec):
      spec = task_or_spec
    elif isinstance(task_or_spec, str):
      instruction, spec = task_or_spec, vocab.parse_instruction(task_or_spec)
    else:
      instruction = task_or_spec.instruction
      scene_name = getattr(task_or_spec, "scene", None)
      spec = vocab.spec_for_task(task_or_spec)
    self.backend, self.renderer, self.models = backend, renderer, models
    sc = backend.world.scene.config
    self.perception = Perception(
      spec,
      mode=mode,
      vlm_client=vlm_client,
      instruction=instruction,
      landmarks=landmarks_for_scene(sc, scene_name or sc.name),
    )
    self.spec = spec
    self.bias_frd = None if bias_frd is None else np.asarray(bias_frd, np.float64).reshape(3)
    self._key = jax.random.PRNGKey(seed)
    self._count = 0
    self._lock = threading.Lock()
    self._last: dict[int, tuple[float, dict[str, Any]]] = {}
    self._batch_fn = None

  def reset_noise(self, seed: int) -> None:
    """Restarts the sensor-noise key stream at `seed` (a new trial). Also forgets the cached
    observations: they are keyed by sim time, which restarts with each trial, so a new trial's
    first observation could otherwise be the last trial's at the same time."""
    with self._lock:
      self._key = jax.random.PRNGKey(seed)
      self._count = 0
      self._last.clear()

  def _data(self, env: int):
    b = self.backend
    if hasattr(b, "env_data"):
      return b.env_data(env)
    return jax.tree_util.tree_map(lambda a: a[env], b.wstate.data)

  def frames(self, env: int):
    """Renders one env's cameras now (host copies)."""
    with self._lock:
      self._count += 1
      key = jax.random.fold_in(self._key, self._count)
    model = None
    if self.models is not None:
      model = jax.tree_util.tree_map(lambda a: a[env], self.models)
    return jax.device_get(self.renderer.render(self._data(env), key, model))

  def observation(self, env: int) -> dict[str, Any]:
    """The structured observation of CONTRACTS.md section 2 for one env (JSON-able, no images)."""
    s = self.backend.state(env)
    t = float(s["time"])
    with self._lock:
      cached = self._last.get(env)
    if cached is not None and cached[0] == t:
      return cached[1]
    v = np.asarray(s["vehicle"], np.float64)
    f = self.frames(env)
    cams = {"front": _camera_status(f.rgb), "wrist": _camera_status(f.wrist_depth)}
    if cams["front"] == "fault":
      target = {
        "name": "target",
        "class": self.spec.cls,
        "colour": self.spec.colour,
        "visible": False,
        "confidence": 0.0,
        "range_m": None,
        "bearing_deg": None,
        "position": None,
        "axis": None,
        "quality": {
          "accepted": False,
          "reason": "camera_fault",
          "fitness": None,
          "rmse_m": None,
          "points": 0,
        },
        "source": "perception",
      }
    else:
      target = None
    front_ok = cams["front"] == "ok"
    # The front depth's world z, once per frame: the landmarks' floor test and depth bands, and
    # the vehicle's altitude below.
    k_f, t_wf = np.asarray(f.K_front, np.float64), np.asarray(f.T_world_front, np.float64)
    zimg = landmarks_lib.world_depth(np.asarray(f.front_depth), k_f, t_wf) if front_ok else None
    lms = self.perception.landmarks(f, vehicle=v, time_s=t, key=env, zimg=zimg) if front_ok else {}
    if target is not None:
      pass
    elif self.spec.landmark is not None:
      target = self._landmark_target(lms)
    else:
      target, _ = self.perception.target(f, vehicle=v, time_s=t, key=env)
      if self.bias_frd is not None and target.get("position") is not None:
        target = self._biased(target, v)
    opening = float(s.get("gripper_opening", 0.0))
    holding = False
    if self.spec.size is not None:
      holding = abs(opening - self.spec.size[1]) < 0.006
    obs = {
      "time_s": round(t, 3),
      "vehicle": {
        "position": _round(v[:3]),
        "yaw_deg": round(math.degrees(_yaw_of_quat(v[3:7])), 2),
        "depth_m": round(float(v[2]), 3),
        "velocity": _round(v[7:10]),
      },
      "gripper": {"opening_m": round(opening, 4), "holding": bool(holding)},
      "camera": cams,
      "target": target,
      "landmarks": lms,
    }
    # Free water ahead (front depth), for exploration (perception/landmarks.py clearance).
    obs["vehicle"]["clearance_m"] = (
      landmarks_lib.clearance(f.front_depth) if cams["front"] == "ok" else None
    )
    # Height of the front camera above the floor it sees (perception/landmarks.py altitude).
    obs["vehicle"]["altitude_m"] = (
      landmarks_lib.altitude(f.front_depth, k_f, t_wf, zimg=zimg) if front_ok else None
    )
    with self._lock:
      self._last[env] = (t, obs)
    return obs

  def observe_batch(self) -> list[dict[str, Any]]:
    """The "target" field of every env in one jitted call (perception/batch.py: render all envs,
    JAX colour identification, near-field geometry vmapped). Geometric mode, objects only; no
    tracking warm start. For throughput (evaluation, benchmarks); `observation(env)` is the
    per-env path with OpenCV components, landmarks and tracking."""
    from aquacap_mjx.perception import batch as pbatch

    if self._batch_fn is None:
      self._batch_fn = pbatch.make_observe_batch(self.renderer, self.spec, self.perception.cfg)
    with self._lock:
      self._count += 1
      key = jax.random.fold_in(self._key, self._count)
    data = self.backend.wstate.data
    n = jax.tree_util.tree_leaves(data)[0].shape[0]
    _, obs = self._batch_fn(data, jax.random.split(key, n), self.models)
    return pbatch.to_target_dicts(obs, self.spec)

  def _biased(self, target: dict[str, Any], vehicle: np.ndarray) -> dict[str, Any]:
    """The target field with bias_frd added to its position (heading frame), range and bearing
    recomputed from the vehicle."""
    yaw = _yaw_of_quat(vehicle[3:7])
    c, s = math.cos(yaw), math.sin(yaw)
    f, r, d = self.bias_frd
    p = np.asarray(target["position"], np.float64) + np.array([c * f - s * r, s * f + c * r, d])
    rng, brg = Perception._range_bearing(p, vehicle, None)
    return {**target, "position": _round(p), "range_m": round(rng, 3), "bearing_deg": round(brg, 2)}

  def _landmark_target(self, lms: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The "target" field of a navigation/inspection/scan/tracking task: its landmark's fields."""
    key = self.spec.landmark.key
    names = [n for n, s in self.perception.landmark_specs.items() if s.key == key]
    lm = next((lms[n] for n in names if lms.get(n, {}).get("visible")), None)
    if lm is None and names:
      lm = lms.get(names[0])
    lm = lm or {"visible": False, "range_m": None, "bearing_deg": None, "position": None}
    return {
      "name": names[0] if names else key,
      "class": self.spec.cls,
      "colour": self.spec.landmark.colour,
      "visible": bool(lm["visible"]),
      "confidence": 1.0 if lm["visible"] else 0.0,
      "range_m": lm["range_m"],
      "bearing_deg": lm["bearing_deg"],
      "position": lm["position"],
      "axis": None,
      "quality": {
        "accepted": bool(lm["visible"]),
        "reason": "ok" if lm["visible"] else ("not_in_scene" if not names else "not_in_view"),
        "fitness": None,
        "rmse_m": None,
        "points": 0,
      },
      "source": "perception",
    }

  def estimate(self, env: int, target: str = "target"):
    """api.TargetEstimate of the target (or of a landmark by its scene name) from perception."""
    from aquacap_mjx.robot.api import TargetEstimate

    obs = self.observation(env)
    if target in obs["landmarks"]:
      lm = obs["landmarks"][target]
      pos = None if lm["position"] is None else np.asarray(lm["position"])
      return TargetEstimate(
        bool(lm["visible"]), pos, None, 1.0 if lm["visible"] else 0.0, self.name
      )
    t = obs["target"]
    pos = None if t["position"] is None else np.asarray(t["position"])
    axis = None if t["axis"] is None else np.asarray(t["axis"])
    return TargetEstimate(bool(t["visible"]), pos, axis, float(t["confidence"]), self.name)


def _camera_status(img) -> str:
  a = np.asarray(img)
  if a.size == 0 or not np.all(np.isfinite(a.astype(np.float64))):
    return "fault"
  if a.dtype == np.uint8 and a.max() == a.min():
    return "fault"
  return "ok"
