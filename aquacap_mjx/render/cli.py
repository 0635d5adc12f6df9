"""`aquacap render`: both cameras of a trial's initial state, written as PNGs for people to look at.

Owns the subcommand (register/run, wired into aquacap_mjx/cli.py) and the image files: front RGB,
front and wrist depth as colour maps (black = no return), optionally the wrist RGB and the
segmentation ids (a fixed random palette; black = water), plus frames.json (intrinsics, camera
poses, pixel counts per visible geom). Does not own the renderer or the trial setup (tasks/suite.py).

--pose pregrasp places the vehicle (arm at home, same heading) so that the grasp centre stands
--standoff m in front of the target along the approach direction: the view the wrist camera has just
before a grasp. Grasp tasks only.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np


def _res(text: str) -> tuple[int, int]:
  try:
    w, h = (int(v) for v in text.lower().split("x"))
  except ValueError:
    raise argparse.ArgumentTypeError(f"resolution must look like 160x120, got {text!r}") from None
  if not (1 <= w <= 4096 and 1 <= h <= 4096):
    raise argparse.ArgumentTypeError(f"resolution must be within 1..4096 per side, got {text!r}")
  return w, h


def register(sub) -> None:
  p = sub.add_parser("render", help="write PNGs of both cameras at a trial's initial state")
  p.add_argument("--task", required=True, help="task id (aquacap tasks)")
  p.add_argument("--trial", type=int, default=0)
  p.add_argument("--out", type=Path, default=Path("render_out"))
  p.add_argument(
    "--optics", default=None, help="clear|coastal|turbid or a Jerlov type (default: the scene's)"
  )
  p.add_argument(
    "--front", type=_res, default=(320, 240), help="front camera WxH (default 320x240)"
  )
  p.add_argument(
    "--wrist", type=_res, default=(192, 144), help="wrist camera WxH (default 192x144)"
  )
  p.add_argument("--seg", action="store_true", help="also write the segmentation images")
  p.add_argument("--pose", choices=("start", "pregrasp"), default="start")
  p.add_argument("--standoff", type=float, default=0.3, help="m, grasp centre to target (pregrasp)")
  p.add_argument("--seed", type=int, default=0, help="PRNG seed of snow and noise")
  p.add_argument("--no-noise", action="store_true", help="no sensor noise, no marine snow")


_PALETTE = np.random.default_rng(7).integers(40, 256, (4096, 3)).astype(np.uint8)


def seg_image(seg: np.ndarray) -> np.ndarray:
  """(H, W, 3) uint8 RGB of segmentation ids: one fixed colour per id, black for water (-1)."""
  out = _PALETTE[np.maximum(seg, 0) % len(_PALETTE)]
  out[seg < 0] = 0
  return out


def depth_image(depth: np.ndarray, max_range: float | None = None) -> np.ndarray:
  """(H, W, 3) uint8 RGB colour map of a depth image (turbo, near = blue, max_range = red; None:
  the 98th percentile of the valid depths), black where invalid."""
  import cv2

  valid = depth > 0
  if max_range is None:  # scale to what the image holds
    max_range = float(np.percentile(depth[valid], 98)) if valid.any() else 1.0
  x = np.clip(np.nan_to_num(depth) / max(max_range, 1e-6), 0.0, 1.0)
  col = cv2.applyColorMap((x * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]
  col = col.copy()
  col[~(depth > 0)] = 0
  return col


def _write(path: Path, rgb: np.ndarray) -> None:
  import cv2

  if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1])):
    raise OSError(f"could not write {path}")


def pregrasp_vehicle_pos(init, standoff: float) -> tuple[float, float, float]:
  """Vehicle CO (NED) that puts the home grasp centre `standoff` m short of the target centre along
  the vehicle's heading, at the target's depth."""
  from aquacap_mjx.sim import scene

  tgt = init.objects[0]
  x, _, z_flu = scene.HOME_GRASP_CENTER_FLU
  yaw = math.radians(init.vehicle_yaw_deg)
  fwd = np.array([math.cos(yaw), math.sin(yaw), 0.0])
  p = np.asarray(tgt.pos_ned) - (x + standoff) * fwd - np.array([0.0, 0.0, -z_flu])
  return tuple(float(v) for v in p)  # type: ignore[return-value]


def with_arm_home(mj_model, qpos: np.ndarray) -> np.ndarray:
  """qpos with the arm's joints at scene.ARM_HOME (the grasp pose; the task scenes start with the
  arm stowed, and align_with_target moves it to this pose before closing in)."""
  import mujoco

  from aquacap_mjx.sim import scene

  q = np.array(qpos, dtype=np.float64, copy=True)
  for name, val in scene.ARM_HOME.items():
    j = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, name)
    if j >= 0:
      q[mj_model.jnt_qposadr[j]] = val
  return q


def run(args: argparse.Namespace) -> int:
  import jax

  from aquacap_mjx.render import CameraSpec, Renderer, wrist_spec
  from aquacap_mjx.sim import scene
  from aquacap_mjx.sim.world import World
  from aquacap_mjx.tasks import suite

  try:
    task = suite.get_task(args.task)
  except KeyError as e:
    print(f"aquacap render: {e.args[0] if e.args else e}", file=sys.stderr)
    return 2
  if not 0 <= args.trial < task.trials:
    print(f"aquacap render: task {task.id} has trials 0..{task.trials - 1}", file=sys.stderr)
    return 2
  if args.pose == "pregrasp" and task.family not in ("grasping", "transporting"):
    print("aquacap render: --pose pregrasp needs a grasp or transport task", file=sys.stderr)
    return 2
  if not args.standoff >= 0:
    print("aquacap render: --standoff must be >= 0", file=sys.stderr)
    return 2
  from aquacap_mjx.render import optics as optics_lib

  if args.optics is not None:
    try:
      optics_lib.load(args.optics)
    except ValueError as e:
      print(f"aquacap render: {e}", file=sys.stderr)
      return 2
  out: Path = args.out
  if out.exists() and not out.is_dir():
    print(f"aquacap render: --out {out} is not a folder", file=sys.stderr)
    return 2
  out.mkdir(parents=True, exist_ok=True)

  init = suite.trial_init(task, args.trial)
  world = World(task.scene)
  model, _, qpos = suite.apply_trial(world, init)
  if args.pose == "pregrasp":
    qpos = scene.initial_qpos(
      world.scene, init.objects, pregrasp_vehicle_pos(init, args.standoff), init.vehicle_yaw_deg
    )
    qpos = with_arm_home(world.mj_model, qpos)
  state = suite.reset_trial(world, init, qpos)
  (fw, fh), (ww, wh) = args.front, args.wrist
  r = Renderer(
    world,
    front=CameraSpec("front", fw, fh, max_range=30.0),
    wrist=wrist_spec(ww, wh, rgb=True),
    optics=args.optics,
    snow=not args.no_noise,
    noise=not args.no_noise,
  )
  f = jax.device_get(r.render(state.data, jax.random.PRNGKey(args.seed), model))
  files = {
    "front_rgb": out / "front_rgb.png",
    "front_depth": out / "front_depth.png",
    "wrist_depth": out / "wrist_depth.png",
    "wrist_rgb": out / "wrist_rgb.png",
  }
  _write(files["front_rgb"], np.asarray(f.rgb))
  _write(files["front_depth"], depth_image(np.asarray(f.front_depth)))
  _write(files["wrist_depth"], depth_image(np.asarray(f.wrist_depth)))
  _write(files["wrist_rgb"], np.asarray(f.wrist_rgb))
  if args.seg:
    files["front_seg"] = out / "front_seg.png"
    files["wrist_seg"] = out / "wrist_seg.png"
    _write(files["front_seg"], seg_image(np.asarray(f.front_seg)))
    _write(files["wrist_seg"], seg_image(np.asarray(f.wrist_seg)))

  m = world.mj_model
  target_geom = world.scene.object_geoms[0] if world.scene.object_geoms else -1

  def counts(seg: np.ndarray) -> dict[str, int]:
    ids, n = np.unique(seg[seg >= 0], return_counts=True)
    return {(m.geom(int(i)).name or f"geom{int(i)}"): int(c) for i, c in zip(ids, n, strict=True)}

  meta = {
    "task": task.id,
    "trial": args.trial,
    "scene": task.scene,
    "pose": args.pose,
    "optics": r.optics.jerlov,
    "vehicle_pos_ned": list(init.vehicle_pos_ned)
    if args.pose == "start"
    else list(pregrasp_vehicle_pos(init, args.standoff)),
    "vehicle_yaw_deg": init.vehicle_yaw_deg,
    "K_front": np.asarray(f.K_front).tolist(),
    "K_wrist": np.asarray(f.K_wrist).tolist(),
    "T_world_front": np.asarray(f.T_world_front).tolist(),
    "T_world_wrist": np.asarray(f.T_world_wrist).tolist(),
    "T_body_wrist": np.asarray(f.T_body_wrist).tolist(),
    "target_pixels_front": None
    if target_geom < 0
    else int(np.sum(np.asarray(f.front_seg) == target_geom)),
    "target_pixels_wrist": None
    if target_geom < 0
    else int(np.sum(np.asarray(f.wrist_seg) == target_geom)),
    "wrist_valid_depth_share": float(np.mean(np.asarray(f.wrist_depth) > 0)),
    "front_geoms": counts(np.asarray(f.front_seg)),
    "wrist_geoms": counts(np.asarray(f.wrist_seg)),
    "files": {k: str(v) for k, v in files.items()},
  }
  (out / "frames.json").write_text(json.dumps(meta, indent=2) + "\n")
  json.dump(
    {k: meta[k] for k in ("task", "trial", "optics", "target_pixels_front", "target_pixels_wrist")}
    | {"files": meta["files"]},
    sys.stdout,
    indent=2,
  )
  sys.stdout.write("\n")
  return 0
