#!/usr/bin/env python3
"""Camera throughput: frames/s versus batch size, both cameras per frame (front RGB + wrist RGB-D).

A batch of envs of one scene family (default: shallow, task pick_red_shallow) at its trial-0 state,
each env's vehicle nudged to a different pose so the views differ; one jitted `render_batch` call
renders the front RGB camera (ray cast, shading, water, marine snow, noise) and the wrist depth
camera (ray cast, depth noise, holes) of every env. Compile time is reported apart (cold by
default); the run time is the median of --reps calls. A batch size is skipped once the time budget
is spent, and the JSON is rewritten after every result, so a cut-off run keeps what it measured.

  python3 scripts/bench_render.py --batches 1,16,64,256 --out bench_render.json
  python3 scripts/bench_render.py --front 320x240 --wrist 192x144 --batches 1,64,256 --chunk 64
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from aquacap_mjx import jaxcfg  # noqa: E402

jaxcfg.setup(persistent_cache="--warm-cache" in sys.argv)

import jax  # noqa: E402
import jax.numpy as jp  # noqa: E402
import numpy as np  # noqa: E402


def _res(text: str) -> tuple[int, int]:
  w, h = (int(v) for v in text.lower().split("x"))
  return w, h


def main() -> int:
  p = argparse.ArgumentParser(
    description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
  )
  p.add_argument("--task", default="pick_red_shallow")
  p.add_argument("--batches", default="1,16,64,256")
  p.add_argument("--front", type=_res, default=(160, 120))
  p.add_argument("--wrist", type=_res, default=(192, 144), help="wrist depth WxH (the agent's)")
  p.add_argument(
    "--wrist-rgb",
    choices=("default", "on", "off"),
    default="default",
    help="the wrist colour image (default: optics.toml [depth] rgb, the agent's)",
  )
  p.add_argument("--reps", type=int, default=5)
  p.add_argument("--chunk", type=int, default=None, help="lax.map chunk size for big batches")
  p.add_argument("--budget-s", type=float, default=200.0, help="stop starting new sizes after this")
  p.add_argument("--warm-cache", action="store_true", help="allow the persistent compile cache")
  p.add_argument("--out", type=Path, default=None)
  args = p.parse_args()

  from aquacap_mjx.render import CameraSpec, Renderer, wrist_spec
  from aquacap_mjx.sim.world import World
  from aquacap_mjx.tasks import suite

  t_start = time.perf_counter()
  task = suite.get_task(args.task)
  init = suite.trial_init(task, 0)
  world = World(task.scene)
  model, _, qpos = suite.apply_trial(world, init)
  state = suite.reset_trial(world, init, qpos)
  r = Renderer(
    world,
    front=CameraSpec("front", *args.front, max_range=30.0),
    wrist=wrist_spec(
      *args.wrist, rgb=None if args.wrist_rgb == "default" else args.wrist_rgb == "on"
    ),
  )
  n_geoms = int(r.candidates.sum())
  adr = world.mj_model.jnt_qposadr[world.mj_model.body_jntadr[world.scene.vehicle_body]]
  result = {
    "meta": jaxcfg.run_metadata(),
    "task": task.id,
    "scene": task.scene,
    "optics": r.optics.jerlov,
    "front": list(args.front),
    "wrist": list(args.wrist),
    "wrist_rgb": r.wrist.spec.rgb,
    "candidate_geoms": n_geoms,
    "rays_per_frame": args.front[0] * args.front[1] + args.wrist[0] * args.wrist[1],
    "chunk": args.chunk,
    "results": [],
  }
  print(
    f"{task.scene}: {n_geoms} visible geoms, {result['rays_per_frame']} rays per frame", flush=True
  )
  print(f"{'batch':>6} {'compile_s':>10} {'run_ms':>9} {'frames/s':>10} {'Mrays/s':>9}", flush=True)
  for b in [int(x) for x in args.batches.split(",")]:
    if time.perf_counter() - t_start > args.budget_s:
      print(f"budget of {args.budget_s} s spent; skipping batch {b} and larger", flush=True)
      result["skipped_from_batch"] = b
      break
    rng = np.random.default_rng(b)
    q = np.tile(np.asarray(qpos), (b, 1))
    q[:, adr : adr + 3] += rng.normal(scale=[0.2, 0.2, 0.05], size=(b, 3))
    data = jax.tree_util.tree_map(lambda a, b=b: jp.broadcast_to(a, (b, *a.shape)), state.data)
    data = data.replace(qpos=jp.asarray(q, dtype=data.qpos.dtype))
    keys = jax.random.split(jax.random.PRNGKey(0), b)
    t0 = time.perf_counter()
    out = jax.block_until_ready(r.render_batch(data, keys, model, chunk=args.chunk))
    compile_s = time.perf_counter() - t0
    times = []
    for i in range(args.reps):
      keys = jax.random.split(jax.random.PRNGKey(i + 1), b)
      t0 = time.perf_counter()
      out = jax.block_until_ready(r.render_batch(data, keys, model, chunk=args.chunk))
      times.append(time.perf_counter() - t0)
    run_s = statistics.median(times)
    row = {
      "batch": b,
      "compile_s": compile_s,
      "run_s": run_s,
      "run_s_all": times,
      "frames_per_s": b / run_s,
      "mrays_per_s": b * result["rays_per_frame"] / run_s / 1e6,
      "wrist_valid_share": float(np.mean(np.asarray(out.wrist_depth) > 0)),
    }
    result["results"].append(row)
    print(
      f"{b:>6} {compile_s:>10.1f} {run_s * 1e3:>9.1f} {row['frames_per_s']:>10.1f} "
      f"{row['mrays_per_s']:>9.2f}",
      flush=True,
    )
    if args.out:
      args.out.write_text(json.dumps(result, indent=2) + "\n")
  print(
    json.dumps({k: v for k, v in result.items() if k != "results"} | {"results": result["results"]})
  )
  return 0


if __name__ == "__main__":
  sys.exit(main())
