"""The batched perception path: render + identify + near-field geometry for all envs in one jit.

Owns `observe_one` (one env's Frames -> BatchObservation, pure JAX, fixed shapes) and
`make_observe_batch` (renderer.render_batch, then observe_one vmapped over envs, jitted once), and
`to_target_dicts` (arrays -> the "target" fields of the structured observation). The host path
(estimates.Perception) differs in one way: identification here is the JAX colour test of
segment.hsv_mask_jax on the white-balanced image, gated by the front-depth foreground, with no
connected components (every pixel of the requested colour that stands out of the floor counts, so a
same-colour structure in view merges into the blob); same-category distractors of other colours
are excluded as on the host. Near-field geometry is the same nearfield.estimate.

Does not own rendering, tracking state (warm starts are passed in), or the robot API.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jp
import numpy as np

from aquacap_mjx.perception import geometry, nearfield, segment, vocab


class BatchObservation(NamedTuple):
  """Per env (leading batch axis when vmapped): visible () bool, area_px () int32, centroid_px (2,),
  front_position (3,) world NED (NaN without front depth), nearfield NearfieldResult, position (3,)
  world NED of the accepted fit (NaN if rejected), axis (3,) world NED (NaN if rejected)."""

  visible: jax.Array
  area_px: jax.Array
  centroid_px: jax.Array
  front_position: jax.Array
  nearfield: nearfield.NearfieldResult
  position: jax.Array
  axis: jax.Array


@dataclasses.dataclass(frozen=True)
class BatchConfig:
  colour: str
  length: float
  diameter: float
  pose_code: int
  nearfield: nearfield.NearfieldConfig
  front: nearfield.NearfieldConfig
  min_area_px: int
  open_kernel_px: int = 3

  @staticmethod
  def for_spec(spec: vocab.TargetSpec, cfg: nearfield.NearfieldConfig | None = None) -> BatchConfig:
    if spec.size is None or spec.colour is None:
      raise ValueError(f"the batched path needs an object with a colour and a size; got {spec}")
    seg = vocab.segmentation_config()
    cfg = cfg or nearfield.NearfieldConfig.from_data()
    front = dataclasses.replace(
      cfg,
      protrusion_m=float(seg["front_protrusion_m"]),
      protrusion_noise_k=0.0,
      max_depth_m=float(seg["front_max_depth_m"]),
    )
    return BatchConfig(
      spec.colour,
      float(spec.size[0]),
      float(spec.size[1]),
      nearfield.POSES.get(spec.pose, 0),
      cfg,
      front,
      int(seg["min_area_px"]),
      int(seg["open_kernel_px"]),
    )


def _white_balance_surface(rgb, surface):
  x = jp.asarray(rgb, jp.float32).reshape(-1, 3)
  w = surface.reshape(-1).astype(jp.float32)
  use = jp.sum(w) >= 0.05 * w.size
  w = jp.where(use, w, 1.0)
  means = jp.sum(x * w[:, None], axis=0) / jp.maximum(jp.sum(w), 1.0)
  gains = jp.clip(
    jp.mean(means) / jp.maximum(means, 1e-3), 1 / segment._MAX_GAIN, segment._MAX_GAIN
  )
  return jp.clip(jp.asarray(rgb, jp.float32) * gains, 0.0, 255.0)


def observe_one(f: Any, bc: BatchConfig, warm_pose=None, warm_valid=None) -> BatchObservation:
  """One env's Frames -> BatchObservation (pure JAX; vmap over envs)."""
  depth = jp.asarray(f.front_depth, jp.float32)
  surface = depth > 0
  hsv = segment.rgb_to_hsv_cv(jp.floor(_white_balance_surface(f.rgb, surface)))
  fg = nearfield.protrusion_mask(depth, f.K_front, bc.front)
  colour = segment.hsv_mask_jax(hsv, bc.colour) & (fg | ~surface)
  front_self = getattr(f, "front_self", None)
  if front_self is not None:  # the robot's own pixels are never the target
    colour = colour & ~front_self
  mask = segment.open_mask_jax(colour, bc.open_kernel_px)
  area = jp.sum(mask)
  visible = area >= bc.min_area_px
  h, w = mask.shape
  v, u = jp.meshgrid(jp.arange(h, dtype=jp.float32), jp.arange(w, dtype=jp.float32), indexing="ij")
  cnt = jp.maximum(area, 1)
  centroid = jp.stack([jp.sum(jp.where(mask, u, 0.0)), jp.sum(jp.where(mask, v, 0.0))]) / cnt
  pts, valid = geometry.backproject_depth(depth, f.K_front, mask)
  n_d = jp.sum(valid)
  med = jp.nanmedian(jp.where(valid[:, None], pts, jp.nan), axis=0)
  front_pos = geometry.transform_points(f.T_world_front, jp.nan_to_num(med)[None])[0]
  has_front = visible & (n_d >= 5)
  front_pos = jp.where(has_front, front_pos, jp.nan)
  uv, in_front = nearfield.project(f.K_wrist, f.T_world_wrist, jp.nan_to_num(front_pos))
  vert = f.T_world_wrist[:3, :3].T @ jp.array([0.0, 0.0, 1.0])
  if warm_pose is None:
    warm_pose, warm_valid = jp.eye(4, dtype=jp.float32), jp.array(False)
  res = nearfield.estimate(
    f.wrist_depth,
    f.K_wrist,
    uv,
    has_front & in_front,
    jp.float32(bc.length),
    jp.float32(bc.diameter),
    vert,
    jp.int32(bc.pose_code),
    warm_pose,
    warm_valid,
    bc.nearfield,
    self_mask=getattr(f, "wrist_self", None),
  )
  t_wo = f.T_world_wrist @ res.pose
  position = jp.where(res.accepted, t_wo[:3, 3], jp.nan)
  axis = jp.where(res.accepted, t_wo[:3, 2], jp.nan)
  return BatchObservation(visible, area, centroid, front_pos, res, position, axis)


def make_observe_batch(renderer: Any, spec: vocab.TargetSpec, cfg=None):
  """fn(batched mjx.Data, keys (B, 2), models=None) -> (Frames, BatchObservation), one jit."""
  bc = BatchConfig.for_spec(spec, cfg)

  def run(data, keys, models=None):
    frames = renderer.render_batch(data, keys, models)
    return frames, jax.vmap(lambda f: observe_one(f, bc))(frames)

  return jax.jit(run)


def to_target_dicts(obs: BatchObservation, spec: vocab.TargetSpec) -> list[dict[str, Any]]:
  """The "target" fields (structured observation) of every env of a BatchObservation."""
  o = jax.device_get(obs)
  out = []
  for i in range(len(o.visible)):
    acc = bool(o.nearfield.accepted[i])
    pos = o.position[i] if acc else o.front_position[i]
    pos = None if not np.all(np.isfinite(pos)) else [round(float(a), 3) for a in pos]
    reason = nearfield.REASONS[int(o.nearfield.reason[i])]
    if not bool(o.visible[i]):
      reason = "not_in_view"
    out.append(
      {
        "name": "target",
        "class": spec.cls,
        "colour": spec.colour,
        "visible": bool(o.visible[i]) or acc,
        "confidence": round(float(acc) * float(o.nearfield.fitness[i]), 3)
        if acc
        else (0.25 if bool(o.visible[i]) else 0.0),
        "position": pos,
        "axis": [round(float(a), 3) for a in o.axis[i]] if acc else None,
        "quality": {
          "accepted": acc,
          "reason": reason,
          "fitness": round(float(o.nearfield.fitness[i]), 4),
          "rmse_m": round(float(o.nearfield.rmse[i]), 5),
          "points": int(o.nearfield.points[i]),
        },
        "source": "perception",
      }
    )
  return out
