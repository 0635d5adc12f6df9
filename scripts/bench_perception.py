#!/usr/bin/env python3
"""ICP throughput: clouds/s versus batch size (vmapped, jitted), compile time reported apart.

Each cloud is the camera-facing part of a closed cylinder (20 cm x 5 cm, random pose 0.5-0.7 m
away) padded to N slots with masked-out garbage, with Gaussian noise; ICP starts from the PCA centre
and axis and fits a closed-cylinder model of about M points (paper Sec. III-B(b)). `--shape box`
fits a box with three distinct sides from a start 10 deg / 1 cm off instead, scoring full rotation.
On CPU, Open3D's point-to-point `registration_icp` runs on the same clouds, with the same start,
iteration cap and correspondence distance, and both are scored against the known transforms.
Prints a table and one JSON document (device kind, versions, figures).

  python3 scripts/bench_perception.py --batches 1,16,64 --out bench_perception.json

`--whole` benchmarks whole perception instead: R's renderer (front RGB + depth, wrist depth) and the
batched perception path (perception/batch.py: JAX colour identification, front localisation, the
wrist-depth protrusion mask, back-projection, filtering, PCA, ICP from five starts, gates) for B
envs of one suite task at its pre-grasp pose, in one jit; frames/s for render alone and for render +
perception, compile apart, and the position/axis error of the accepted estimates against the sim's
ground truth (the benchmark may read it; the product path never does).

  python3 scripts/bench_perception.py --whole --batches 1,8,32,128 --out bench_whole.json
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from aquacap_mjx import jaxcfg  # noqa: E402

# Compile times are reported, so by default they must not come from the persistent cache.
jaxcfg.setup(persistent_cache="--warm-cache" in sys.argv)

import jax  # noqa: E402
import numpy as np  # noqa: E402

from aquacap_mjx import perception  # noqa: E402
from tests.perception import clouds  # noqa: E402  (the test suite's known-pose cloud generators)

try:
  import open3d as o3d
except ImportError:  # also raised when a system library it links (libusb, libGL) is missing
  o3d = None


def make_clouds(shape: str, batch: int, n: int, m: int, noise: float, outliers: float, seed: int):
  """Clouds (B, N, 3), masks (B, N), truths (B, 4, 4), start poses (B, 4, 4), model (M', 3)."""
  rng = np.random.default_rng(seed)
  truth = np.stack([clouds.random_pose(rng) for _ in range(batch)])
  if shape == "cylinder":
    n_around = 32
    cap_points = (
      perception.cylinder_model_points(1.0, 1.0, 2, n_around, caps=True).shape[0] - 2 * n_around
    )
    n_axial = max(2, round((m - cap_points) / n_around))
    model = perception.cylinder_model_points(
      clouds.CYL_LENGTH, clouds.CYL_DIAMETER, n_axial, n_around, caps=True
    )
    views = [clouds.visible_cylinder_view(n, rng, t) for t in truth]
    src, mask = np.stack([v[0] for v in views]), np.stack([v[1] for v in views])
  else:
    # Grid step giving about m points on the surface.
    model = clouds.box_model_points(
      float(np.sqrt(2 * np.sum(np.prod(clouds.BOX_DIMS) / clouds.BOX_DIMS) / m))
    )
    src = np.stack([clouds.transform(t, clouds.sample_box(n, rng)) for t in truth])
    mask = np.ones((batch, n), bool)
  for i, t in enumerate(truth):
    k = int(mask[i].sum())
    src[i, :k] = clouds.add_noise_and_outliers(
      src[i, :k], rng, t[:3, 3], sigma=noise, outlier_share=outliers
    )
  if shape == "cylinder":
    init = np.asarray(_pca_init(np.where(mask[..., None], src, 0.0), mask))
  else:
    init = np.stack([clouds.perturb(t, rng) for t in truth])
  return src.astype(np.float32), mask, truth, init.astype(np.float32), np.asarray(model, np.float32)


@jax.jit
@jax.vmap
def _pca_init(points, mask):
  center, axis, _ = perception.pca_center_axis(points, mask)
  return perception.pose_from_center_axis(center, axis)


def accuracy(shape: str, poses, truth) -> dict:
  """Errors against the known transforms: axis + centre for a cylinder, full pose for the box."""
  poses = np.asarray(poses, np.float64)
  if shape == "cylinder":
    rot = [clouds.axis_error_deg(p, t) for p, t in zip(poses, truth, strict=True)]
  else:
    rot = [
      clouds.rotation_error_deg(p[:3, :3], t[:3, :3]) for p, t in zip(poses, truth, strict=True)
    ]
  pos = np.array([clouds.centre_errors_m(p, t) for p, t in zip(poses, truth, strict=True)])
  out = {
    "rotation_metric": "axis direction (deg)" if shape == "cylinder" else "full rotation (deg)",
    "rot_err_deg_median": float(np.median(rot)),
    "rot_err_deg_max": float(np.max(rot)),
    "pos_err_mm_median": float(np.median(pos[:, 0]) * 1e3),
    "pos_err_mm_max": float(np.max(pos[:, 0]) * 1e3),
  }
  if shape == "cylinder":  # along the axis only a visible end constrains the fit
    out["pos_across_axis_mm_max"] = float(np.max(pos[:, 2]) * 1e3)
    out["pos_along_axis_mm_max"] = float(np.max(pos[:, 1]) * 1e3)
  return out


def bench_jax(args, batch: int) -> dict:
  src, mask, truth, init, model = make_clouds(
    args.shape, batch, args.points, args.model_points, args.noise, args.outliers, args.seed
  )
  fn = functools.partial(
    perception.icp,
    max_iterations=args.iterations,
    max_correspondence_distance=args.max_distance,
    chunk_size=args.chunk,
  )
  run = jax.jit(jax.vmap(lambda s, t, k: fn(s, model, t, source_mask=k)))
  dev = (jax.device_put(src), jax.device_put(init), jax.device_put(mask))
  t0 = time.perf_counter()
  compiled = run.lower(*dev).compile()
  compile_s = time.perf_counter() - t0
  times, out = [], None
  for _ in range(args.reps):
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*dev))
    times.append(time.perf_counter() - t0)
  run_s = statistics.median(times)
  out = jax.tree_util.tree_map(np.asarray, out)
  return {
    "impl": "aquacap_mjx (jax)",
    "batch": batch,
    "model_points": int(model.shape[0]),
    "valid_points_mean": float(mask.sum(1).mean()),
    "compile_s": compile_s,
    "run_s": run_s,
    "run_s_all": times,
    "clouds_per_s": batch / run_s,
    "converged": int(out.converged.sum()),
    "fitness_mean": float(out.fitness.mean()),
    "rmse_mm_mean": float(out.inlier_rmse.mean() * 1e3),
    **accuracy(args.shape, out.pose, truth),
    "_clouds": (src, mask, truth, init, model, out),
  }


def bench_open3d(args, jax_result: dict) -> dict:
  src, mask, truth, init, model, ours = jax_result["_clouds"]
  k = min(len(src), args.o3d_clouds)
  reg = o3d.pipelines.registration
  target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(model.astype(np.float64)))
  sources = [
    o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src[i][mask[i]].astype(np.float64)))
    for i in range(k)
  ]
  crit = reg.ICPConvergenceCriteria(
    relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=args.iterations
  )
  est = reg.TransformationEstimationPointToPoint()
  poses, fits, rmses = [], [], []
  t0 = time.perf_counter()
  for i in range(k):
    # Open3D moves the observations onto the model: it returns T_OC, the inverse of our T_CO.
    r = reg.registration_icp(
      sources[i], target, args.max_distance, np.linalg.inv(init[i].astype(np.float64)), est, crit
    )
    poses.append(np.linalg.inv(r.transformation))
    fits.append(r.fitness)
    rmses.append(r.inlier_rmse)
  run_s = time.perf_counter() - t0
  poses = np.stack(poses)
  # A cylinder's roll is unobservable, so the two fits may differ in it freely: compare axes there.
  if args.shape == "cylinder":
    ours_rot = [clouds.axis_error_deg(a, b) for a, b in zip(poses, ours.pose[:k], strict=True)]
  else:
    ours_rot = [
      clouds.rotation_error_deg(a[:3, :3], b[:3, :3])
      for a, b in zip(poses, ours.pose[:k], strict=True)
    ]
  return {
    "impl": f"open3d {o3d.__version__} (KD-tree, one cloud at a time)",
    "batch": k,
    "run_s": run_s,
    "clouds_per_s": k / run_s,
    "fitness_mean": float(np.mean(fits)),
    "rmse_mm_mean": float(np.mean(rmses) * 1e3),
    **accuracy(args.shape, poses, truth[:k]),
    "vs_ours_max_rot_deg": float(np.max(ours_rot)),
    "vs_ours_max_pos_mm": float(
      np.max(np.linalg.norm(poses[:, :3, 3] - ours.pose[:k, :3, 3], axis=-1)) * 1e3
    ),
    "vs_ours_max_rmse_rel": float(np.max(np.abs(np.asarray(rmses) / ours.inlier_rmse[:k] - 1))),
  }


def bench_whole(args, batch: int, ctx: dict) -> dict:
  """Render + perception frames/s for `batch` copies of one pre-grasp state (own noise keys)."""
  from aquacap_mjx.perception import batch as pbatch

  if "world" not in ctx:
    from tests.perception import rendered

    w, task, init, model, st = rendered.state(args.task, 0, args.standoff)
    from aquacap_mjx.render import CameraSpec, Renderer, wrist_spec

    fw, fh = (int(v) for v in args.front.split("x"))
    ww, wh = (int(v) for v in args.wrist.split("x"))
    r = Renderer(
      w,
      front=CameraSpec("front", fw, fh, max_range=30.0),
      wrist=wrist_spec(ww, wh),
      optics=args.optics,
    )
    spec = perception.spec_for_task(task)
    p_true, a_true = rendered.truth(w, st)
    ctx.update(world=w, model=model, state=st, renderer=r, spec=spec, truth=(p_true, a_true))
  r, st, model = ctx["renderer"], ctx["state"], ctx["model"]
  data = jax.tree_util.tree_map(lambda a: np.broadcast_to(a, (batch,) + a.shape), st.data)
  data = jax.device_put(data)
  keys = jax.random.split(jax.random.PRNGKey(args.seed), batch)
  render = jax.jit(lambda d, k: r.render_batch(d, k, model))
  whole = pbatch.make_observe_batch(r, ctx["spec"])
  out = {"impl": "render+perception (jax)", "batch": batch, "task": args.task}
  for name, call in (
    ("render", lambda: render(data, keys)),
    ("whole", lambda: whole(data, keys, model)),
  ):
    t0 = time.perf_counter()
    res = jax.block_until_ready(call())
    out[f"{name}_compile_s"] = time.perf_counter() - t0  # first call: compile + one run
    times = []
    for _ in range(args.reps):
      t0 = time.perf_counter()
      res = jax.block_until_ready(call())
      times.append(time.perf_counter() - t0)
    out[f"{name}_run_s"] = statistics.median(times)
    out[f"{name}_frames_per_s"] = batch / out[f"{name}_run_s"]
    if name == "whole":
      obs = jax.device_get(res[1])
  p_true, a_true = ctx["truth"]
  acc = np.asarray(obs.nearfield.accepted)
  out["accepted"] = int(acc.sum())
  if acc.any():
    pe = np.linalg.norm(np.asarray(obs.position)[acc] - p_true, axis=-1)
    ax = np.asarray(obs.axis)[acc]
    ae = np.degrees(np.arccos(np.clip(np.abs(ax @ a_true), 0, 1)))
    out.update(
      pos_err_cm_median=float(np.median(pe) * 100),
      pos_err_cm_max=float(pe.max() * 100),
      axis_err_deg_median=float(np.median(ae)),
      axis_err_deg_max=float(ae.max()),
    )
  reasons = [perception.REASONS[int(i)] for i in np.asarray(obs.nearfield.reason)]
  out["reasons"] = {k: reasons.count(k) for k in sorted(set(reasons))}
  out["run_s"] = out["whole_run_s"]
  return out


def _whole_row(r: dict) -> str:
  return (
    f"B={r['batch']:5d} render: compile={r['render_compile_s']:6.1f}s "
    f"{r['render_frames_per_s']:9.1f} frames/s | render+perception: "
    f"compile={r['whole_compile_s']:6.1f}s {r['whole_frames_per_s']:9.1f} frames/s | "
    f"accepted {r['accepted']}/{r['batch']} pos err median "
    f"{r.get('pos_err_cm_median', float('nan')):.2f} cm axis {r.get('axis_err_deg_median', float('nan')):.2f} deg"
  )


def _row(r: dict) -> str:
  comp = f"compile={r['compile_s']:6.1f}s " if "compile_s" in r else " " * 16
  return (
    f"{r['impl'][:34]:34s} B={r['batch']:5d} {comp}run={r['run_s']:8.3f}s "
    f"clouds/s={r['clouds_per_s']:10.1f} rmse={r['rmse_mm_mean']:.3f}mm "
    f"rot={r['rot_err_deg_median']:.3f}/{r['rot_err_deg_max']:.3f}deg "
    f"pos={r['pos_err_mm_median']:.2f}/{r['pos_err_mm_max']:.2f}mm (median/max)"
  )


def main() -> int:
  p = argparse.ArgumentParser(
    description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
  )
  p.add_argument("--batches", default="1,16,64,256,1024")
  p.add_argument("--shape", choices=("cylinder", "box"), default="cylinder")
  p.add_argument("--points", type=int, default=1024, help="source slots per cloud (N)")
  p.add_argument("--model-points", type=int, default=1024, help="about this many model points (M)")
  p.add_argument("--iterations", type=int, default=30, help="ICP iteration cap (Open3D's default)")
  p.add_argument(
    "--max-distance", type=float, default=0.02, help="max correspondence distance, metres"
  )
  p.add_argument("--noise", type=float, default=0.002, help="Gaussian noise sigma, metres")
  p.add_argument(
    "--outliers", type=float, default=0.0, help="share of points replaced by uniform outliers"
  )
  p.add_argument("--chunk", type=int, default=1024, help="source points per distance block")
  p.add_argument("--reps", type=int, default=3)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument(
    "--o3d-clouds", type=int, default=256, help="clouds Open3D fits (from the largest batch)"
  )
  p.add_argument("--no-open3d", action="store_true")
  p.add_argument(
    "--max-run-s", type=float, default=60.0, help="skip larger batches past this run time"
  )
  p.add_argument("--whole", action="store_true", help="render + perception frames/s instead")
  p.add_argument("--task", default="pick_redx_shallow", help="--whole: the suite task")
  p.add_argument("--standoff", type=float, default=0.3, help="--whole: m, pre-grasp standoff")
  p.add_argument("--optics", default="clear", help="--whole: water preset or Jerlov type")
  p.add_argument("--front", default="160x120", help="--whole: front camera WxH")
  p.add_argument("--wrist", default="192x144", help="--whole: wrist depth camera WxH")
  p.add_argument("--out", type=Path)
  p.add_argument(
    "--warm-cache", action="store_true", help="allow JAX's persistent compilation cache"
  )
  a = p.parse_args()
  meta = {
    **jaxcfg.run_metadata(open3d=o3d.__version__ if o3d is not None else None),
    "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(a).items()},
  }
  print(json.dumps(meta), flush=True)
  results, last = [], None
  if a.whole:
    ctx: dict = {}
    for bsz in [int(x) for x in a.batches.split(",")]:
      r = bench_whole(a, bsz, ctx)
      results.append(r)
      print(_whole_row(r), flush=True)
      if a.out:
        a.out.write_text(json.dumps({"meta": meta, "results": results}, indent=2))
      if r["run_s"] > a.max_run_s:
        print(f"  (skipping larger batches: run took {r['run_s']:.1f}s)", flush=True)
        break
    print(json.dumps({"meta": meta, "results": results}, indent=2))
    return 0
  for bsz in [int(x) for x in a.batches.split(",")]:
    r = bench_jax(a, bsz)
    last = r
    results.append({k: v for k, v in r.items() if not k.startswith("_")})
    print(_row(r), flush=True)
    if a.out:  # written after every result, so a run stopped at its time limit keeps its figures
      a.out.write_text(json.dumps({"meta": meta, "results": results}, indent=2))
    if r["run_s"] > a.max_run_s:
      print(f"  (skipping larger batches: run took {r['run_s']:.1f}s)", flush=True)
      break
  if last is not None and not a.no_open3d:
    if o3d is None:
      print("open3d not importable: skipping the Open3D comparison", flush=True)
    elif meta["platform"] != "cpu":
      print(
        "not on CPU: skipping the Open3D comparison (it would time the host, not the device)",
        flush=True,
      )
    else:
      r = bench_open3d(a, last)
      results.append(r)
      print(_row(r), flush=True)
      print(
        f"  Open3D vs ours on the same {r['batch']} clouds, max differences: "
        f"{r['rotation_metric']} {r['vs_ours_max_rot_deg']:.4f}, "
        f"position {r['vs_ours_max_pos_mm']:.4f} mm, "
        f"RMSE (relative) {r['vs_ours_max_rmse_rel']:.1e}",
        flush=True,
      )
  doc = {"meta": meta, "results": results}
  if a.out:
    a.out.write_text(json.dumps(doc, indent=2))
  print(json.dumps(doc, indent=2))
  return 0


if __name__ == "__main__":
  sys.exit(main())
