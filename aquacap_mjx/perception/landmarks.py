"""Landmark bearing and range from the front camera: size-gated detections, fused over time.

Owns the "landmarks" field of the structured observation (CONTRACTS.md section 2) for one env:

  detect_points
              one frame: the landmark's colour mask standing out of the floor; each connected
              component, grown into the neighbouring saturated hues (and across 1 px gaps), is
              kept only when the grown blob's 3-D extent fits the landmark's known size
              (perception.toml `max_extent_m`) and the landmark's own colour is most of it
              (`landmark_own_colour_min`), so a far stretch of an orange pipe that water and white
              balance shift into the yellow range, or its yellowed end cut by the image border, is
              not taken for a 0.6 m yellow docking marker. The first kept component (by
              area) is ranged by the front depth (median of its back-projected points) or, beyond
              the depth's range, by the known size (range = f * size / pixels). A floating
              landmark (`max_depth_m`, the boat) must be seen at the surface: a grey water tower
              below it is not the boat (and `min_depth_m` keeps the boat from being the tower).
              A grey landmark counts only pixels with a depth return beyond the vehicle's own
              arm: after white balance the open water is grey too, and so is the arm.
  LandmarkFilter
              per env and static landmark: detections fused into position hypotheses by inverse
              variance (sigma grows with range, so a near view outweighs many far ones); a detection
              joins the nearest hypothesis within its gate or starts a new one, and the heaviest
              hypothesis is what the observation reports. A static landmark seen before keeps its
              fused position (with range and bearing from it) while it is out of view or hidden
              behind the arm: visible False, "tracked" True, "seen_s_ago". Moving landmarks
              (perception.toml `moving = true`, the boat) are reported per frame, unfused.
              An extended structure (no max_extent_m: a hull, a pipe) is one hypothesis, and
              its entry also carries this frame's "seen": bearing, nearest surface range and
              the top's depth, for following it at a standoff; with perception.toml trace_cell_m
              (a pipe, a hull) also a "trace" of the seen surface in horizontal cells (position and
              top), what a pipe inspection and a hull orbit map the structure from.
  clearance   the free range ahead (metres) in the front depth's centre band: what an explorer
              reads to choose open water.
  altitude    the front camera's height above the floor seen in the front depth.

Does not own: colour ranges and landmark dimensions (models/params/perception.toml via vocab.py),
the target's near-field geometry (nearfield.py), the observation's other fields (estimates.py),
or any ground truth: nothing here reads landmark positions from the scene.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import threading
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from aquacap_mjx.perception import segment, vocab

# Detection noise model of a front-depth landmark position (ours): sigma = SIGMA0 + SIGMA_PER_M *
# range. The median of a blob's back-projected front-depth points moves with the visible part of the
# structure (a few decimetres at 10 m) more than with the depth noise.
SIGMA0_M = 0.05
SIGMA_PER_M = 0.03
GATE_MIN_M = 1.0  # a detection within this of a hypothesis always joins it
GATE_SIGMAS = 3.0
# An extended structure (a hull, a pipe: no max_extent_m) shows a different part from each view:
# its sightings are one hypothesis, their fused position the middle of what was seen.
EXTENDED_GATE_M = 1e6
EXTENDED_JOIN_M = 2.0
MAX_HYPOTHESES = 4
# Trace of a pipe (perception.toml trace_cell_m): at most this many cells, each from at least this
# many back-projected points (a few stray pixels are not pipe).
TRACE_MAX_CELLS = 24
TRACE_MIN_POINTS = 5
# Clearance: rows of the front image around the horizon (fraction of the height) and depths
# under this are the vehicle's own arm, not free water.
CLEAR_ROWS = (0.35, 0.55)
OWN_BODY_M = 1.0
# A rim landmark's pixels (perception.toml `rim`) stand this far out of the floor (the front depth
# is noise-free; the objects on the floor are 4-5 cm tall, so their tops fall below the rim band).
RIM_MIN_HEIGHT_M = 0.03


def backproject(depth: np.ndarray, k: np.ndarray, mask: np.ndarray) -> np.ndarray:
  """(N, 3) camera points of the masked pixels with a depth return (host side)."""
  v, u = np.nonzero(mask & (depth > 0) & np.isfinite(depth))
  z = depth[v, u]
  rays = np.stack([u, v, np.ones_like(u)], axis=1).astype(np.float64) @ np.linalg.inv(k).T
  return rays * z[:, None]


def to_world(t: np.ndarray, p: np.ndarray) -> np.ndarray:
  """Points p (..., 3) through the (4, 4) transform t."""
  return p @ t[:3, :3].T + t[:3, 3]


def above_floor(depth, k, t_wf, min_height: float = 0.05, zimg=None) -> np.ndarray | None:
  """(H, W) bool: front-depth pixels standing min_height above the floor, where the floor is the
  lowest robust horizontal layer of world points (the median depth of the deepest 20 %); None
  without enough returns. zimg: world_depth of the frame (computed here when None)."""
  z = world_depth(depth, k, t_wf) if zimg is None else zimg
  floor = floor_depth(z)
  if floor is None:
    return None
  return np.isfinite(z) & (z < floor - min_height)


def floor_depth(zimg: np.ndarray) -> float | None:
  """NED depth (m) of the floor in a frame's world_depth image: the median of the deepest 20 % of
  the returns (the lowest robust horizontal layer); None with under 50 returns."""
  zs = np.asarray(zimg)[np.isfinite(zimg)]
  if len(zs) < 50:
    return None
  return float(np.median(np.sort(zs)[-max(10, len(zs) // 5) :]))


def altitude(depth, k, t_wf, zimg=None) -> float | None:
  """Height (m) of the front camera above the floor seen in its depth image (floor_depth), or None
  when too little of the floor is in view: what a pipe search flies low with. zimg: world_depth of
  the frame (computed here when None)."""
  zimg = world_depth(depth, k, t_wf) if zimg is None else zimg
  floor = floor_depth(zimg)
  if floor is None:
    return None
  return round(floor - float(np.asarray(t_wf)[2, 3]), 2)


def clearance(depth, max_range: float = 30.0) -> float:
  """Free range ahead (m): the 25th percentile of the front depth over the horizon rows, a pixel
  without a return counting as `max_range` (open water) and returns under OWN_BODY_M (the arm)
  left out."""
  d = np.asarray(depth, np.float64)
  h = d.shape[0]
  band = d[int(CLEAR_ROWS[0] * h) : int(math.ceil(CLEAR_ROWS[1] * h))]
  band = np.where(np.isfinite(band) & (band > 0), band, max_range)
  band = band[band >= OWN_BODY_M]
  if band.size == 0:
    return 0.0
  return round(float(np.percentile(band, 25)), 2)


@functools.cache
def neighbour_colours(colour: str) -> tuple[str, ...]:
  """The landmark colour and the saturated perception.toml colours whose hue range touches it (a
  gap of at most 2 hue steps, around the hue circle): where water and white balance can shift a
  surface of one colour into the other. () for an unsaturated colour (grey)."""
  cs = vocab.colours()
  me = cs[colour]
  if me.sat_min <= 0:
    return ()

  def gap(a, b):
    d = max(a[0] - b[1], b[0] - a[1], 0)
    return min(d, 180 - max(a[1], b[1]) + min(a[0], b[0]))

  out = [colour]
  for n, c in cs.items():
    if n != colour and c.sat_min > 0 and c.sat_max >= 255:
      if min(gap(a, b) for a in me.hue for b in c.hue) <= 2:
        out.append(n)
  return tuple(out)


def landmark_limits(key: str) -> tuple[float | None, bool]:
  """(max_extent_m or None, moving) of a perception.toml landmark."""
  t = vocab.data()["landmarks"].get(key, {})
  ext = t.get("max_extent_m")
  return (None if ext is None else float(ext)), bool(t.get("moving", False))


@dataclasses.dataclass(frozen=True)
class RimShape:
  """perception.toml `rim`: a low structure on the floor found by its shape in the front depth, not
  its colour. top_band: (min, max) m, the blob's top (95th-percentile height above the floor).
  span_band: (min, max) m, its horizontal extent (5th to 95th percentile, north-east)."""

  top_band: tuple[float, float]
  span_band: tuple[float, float]


def landmark_rim(key: str) -> RimShape | None:
  """The RimShape of a perception.toml landmark with a `rim` table, or None."""
  t = vocab.data()["landmarks"].get(key, {}).get("rim")
  if t is None:
    return None
  top, span = tuple(map(float, t["top_band_m"])), tuple(map(float, t["span_band_m"]))
  if not (len(top) == len(span) == 2 and 0 < top[0] < top[1] and 0 < span[0] < span[1]):
    raise ValueError(f"perception.toml [landmarks.{key}.rim]: need 0 < min < max bands")
  return RimShape(top, span)


def detect_rim(depth, k, t_wf, rim: RimShape, zimg=None) -> tuple[np.ndarray, np.ndarray] | None:
  """(world position (3,), world points (N, 3)) of a low rim on the floor, or None.

  Candidates are the connected blobs of front-depth pixels standing more than RIM_MIN_HEIGHT_M out
  of the floor (floor_depth), beyond the vehicle's own arm (OWN_BODY_M) and clear of the image's top
  and bottom rows (a rock cut by the frame edge can show only its low flank). A blob is kept when
  its top lies in rim.top_band and its horizontal span in rim.span_band: a rock stands taller, an
  object on the floor is lower or narrower. The position is the middle of the kept blob's
  horizontal extent (3rd to 97th percentile), not its median: the near side of a rim fills more
  pixels than the far side. The largest kept blob wins."""
  depth = np.asarray(depth)
  z = world_depth(depth, k, t_wf) if zimg is None else zimg
  floor = floor_depth(z)
  if floor is None:
    return None
  with np.errstate(invalid="ignore"):
    mask = np.isfinite(z) & (floor - z > RIM_MIN_HEIGHT_M) & (depth > OWN_BODY_M)
  n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), 8)
  min_area = int(vocab.segmentation_config()["min_area_px"])
  h_img = depth.shape[0]
  for i in 1 + np.argsort(-stats[1:, cv2.CC_STAT_AREA], kind="stable"):
    if stats[i, cv2.CC_STAT_AREA] < min_area:
      break
    top_row, rows = stats[i, cv2.CC_STAT_TOP], stats[i, cv2.CC_STAT_HEIGHT]
    if top_row == 0 or top_row + rows >= h_img:
      continue
    blob = labels == i
    top = float(np.percentile(floor - z[blob], 95))
    if not rim.top_band[0] <= top <= rim.top_band[1]:
      continue
    pts = to_world(t_wf, backproject(depth, k, blob))
    ne = pts[:, :2]
    span = float(np.linalg.norm(np.percentile(ne, 95, 0) - np.percentile(ne, 5, 0)))
    if not rim.span_band[0] <= span <= rim.span_band[1]:
      continue
    mid = (np.percentile(ne, 97, 0) + np.percentile(ne, 3, 0)) / 2
    return np.array([mid[0], mid[1], float(np.median(pts[:, 2]))]), pts
  return None


def landmark_trace_cell(key: str) -> float | None:
  """perception.toml `trace_cell_m` of a landmark (a pipe: its seen surface reported as a trace of
  cells for following it), or None."""
  c = vocab.data()["landmarks"].get(key, {}).get("trace_cell_m")
  return None if c is None else float(c)


def trace(pts: np.ndarray, cam: np.ndarray, cell_m: float, max_cells: int = TRACE_MAX_CELLS):
  """A seen extended structure as horizontal cells of cell_m: per occupied cell (at least
  TRACE_MIN_POINTS points) the mean north and east of its points and its top (the 10th percentile
  of their depth), [north, east, top depth] in cm, the max_cells nearest the camera (horizontally)
  first. What a follower maps the structure from (a thin pipe's cells lie along it)."""
  pts = np.asarray(pts, np.float64)
  if len(pts) == 0:
    return []
  ij = np.floor(pts[:, :2] / cell_m).astype(np.int64)
  _, inv, counts = np.unique(ij, axis=0, return_inverse=True, return_counts=True)
  inv = inv.reshape(-1)
  cells = []
  for c in np.nonzero(counts >= TRACE_MIN_POINTS)[0]:
    q = pts[inv == c]
    ne = q[:, :2].mean(axis=0)
    cells.append((float(np.hypot(ne[0] - cam[0], ne[1] - cam[1])), ne, np.percentile(q[:, 2], 10)))
  cells.sort(key=lambda t: t[0])
  return [
    [round(float(ne[0]), 2), round(float(ne[1]), 2), round(float(z), 2)]
    for _, ne, z in cells[:max_cells]
  ]


def landmark_max_depth(key: str) -> float | None:
  """perception.toml `max_depth_m` of a landmark (a floating one), or None."""
  d = vocab.data()["landmarks"].get(key, {}).get("max_depth_m")
  return None if d is None else float(d)


def landmark_colours(key: str, colour: str) -> tuple[str, ...]:
  """The landmark's mask colours: its colour and perception.toml `extra_colours` (a brown or rust
  hull spreads over the orange and red ranges after water and white balance)."""
  extra = vocab.data()["landmarks"].get(key, {}).get("extra_colours", [])
  return (colour, *(str(c) for c in extra if c != colour))


def landmark_min_depth(key: str) -> float | None:
  """perception.toml `min_depth_m` of a landmark (one standing well below the surface), or None."""
  d = vocab.data()["landmarks"].get(key, {}).get("min_depth_m")
  return None if d is None else float(d)


def world_depth(depth, k, t_wf) -> np.ndarray:
  """(H, W) world NED z of each front-depth pixel (NaN without a return)."""
  depth = np.asarray(depth)
  z = np.full(depth.shape, np.nan)
  ret = (depth > 0) & np.isfinite(depth)
  if ret.any():
    z[ret] = to_world(t_wf, backproject(depth, k, ret))[:, 2]
  return z


def detect_points(
  bal, depth, k, t_wf, lm: vocab.LandmarkSpec, above, zimg: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray] | None:
  """(world position (3,), world points (N, 3) of the kept blob, N = 0 when size-ranged), or None.
  zimg: world_depth of the frame (computed here when None and a depth band applies). A landmark
  with a perception.toml `rim` is found by its shape alone (detect_rim), not its colour."""
  depth = np.asarray(depth)
  rim = landmark_rim(lm.key)
  if rim is not None:
    return detect_rim(depth, k, t_wf, rim, zimg)
  colours = landmark_colours(lm.key, lm.colour)
  mask = segment.colour_mask(bal, colours[0], lm.sat_min)
  for c in colours[1:]:
    mask |= segment.colour_mask(bal, c)
  unsaturated = vocab.colours()[lm.colour].sat_min <= 0
  if unsaturated or len(colours) > 1:
    # Grey is also the open water (and the grey arm), and the red range catches speckle in the
    # water: only surfaces beyond the arm count.
    mask &= (depth > OWN_BODY_M) & np.isfinite(depth)
  if above is not None and lm.height_m >= 0.2:
    mask &= above | ~(depth > 0)
  seg = vocab.segmentation_config()  # perception.toml is parsed per call: once per detection
  min_area = int(seg["min_area_px"])
  max_extent, moving = landmark_limits(lm.key)
  max_depth = landmark_max_depth(lm.key)
  min_depth = landmark_min_depth(lm.key)
  if min_depth is not None or max_depth is not None:
    # Pixels outside the landmark's depth band are something else (the floor and legs under a
    # tower's tank, the tower under a boat); pixels without a return keep their chance (size).
    zimg = world_depth(depth, k, t_wf) if zimg is None else zimg
    band = np.ones(mask.shape, bool)
    if min_depth is not None:
      band &= ~(zimg < min_depth)
    if max_depth is not None:
      band &= ~(zimg > max_depth)
    mask &= band
  n, labels, stats, cents = cv2.connectedComponentsWithStats(mask.astype(np.uint8), 8)
  if n <= 1:
    return None
  grown_labels, own_min = None, 0.0
  if max_extent is not None and len(neighbour_colours(lm.colour)) > 1:
    own_min = float(seg["landmark_own_colour_min"])
    grown = mask.copy()
    for c in neighbour_colours(lm.colour)[1:]:
      grown |= segment.colour_mask(bal, c)
    # Connected across gaps of up to `bridge` pixels (a far thin pipe, its pixels alternating
    # between the two hue ranges, breaks into short pieces that each pass the size gate); the
    # region measured is still the grown mask's own pixels.
    bridge = int(seg["landmark_bridge_px"])
    grown = grown.astype(np.uint8)
    linked = cv2.dilate(grown, np.ones((2 * bridge + 1,) * 2, np.uint8)) if bridge > 0 else grown
    _, grown_labels = cv2.connectedComponents(linked, connectivity=8)
    grown_labels = np.where(grown > 0, grown_labels, 0)
  order = 1 + np.argsort(-stats[1:, cv2.CC_STAT_AREA], kind="stable")
  if max_extent is None and not moving:
    hit = _extended(depth, k, t_wf, labels, [i for i in order if stats[i, 4] >= min_area])
    if hit is not None:
      return hit
  for i in order:
    if stats[i, cv2.CC_STAT_AREA] < min_area:
      break
    blob = labels == i
    pts = backproject(depth, k, blob)
    if len(pts) < 5:  # beyond the depth's range: size ranging, no extent test possible
      if unsaturated or len(colours) > 1:
        continue
      w, h = stats[i, cv2.CC_STAT_WIDTH], stats[i, cv2.CC_STAT_HEIGHT]
      z = k[0, 0] * max(lm.width_m / max(w, 1), lm.height_m / max(h, 1))
      u, v = cents[i]
      p = to_world(t_wf, np.linalg.inv(k) @ np.array([u, v, 1.0]) * z)
      if (max_depth is not None and p[2] > max_depth) or (
        min_depth is not None and p[2] < min_depth
      ):
        continue
      return p, np.zeros((0, 3))
    p = to_world(t_wf, np.median(pts, axis=0))
    if max_depth is not None and p[2] > max_depth:  # a floating landmark is at the surface
      continue
    if min_depth is not None and p[2] < min_depth:  # a structure on the floor is not a boat
      continue
    if max_extent is not None:
      region = blob
      if grown_labels is not None:
        ids, counts = np.unique(grown_labels[blob], return_counts=True)
        region = grown_labels == ids[np.argmax(counts)]
      wp = to_world(t_wf, backproject(depth, k, region))
      span = float(np.linalg.norm(np.percentile(wp, 95, 0) - np.percentile(wp, 5, 0)))
      if span > max_extent:
        continue
      own = np.count_nonzero(region & mask) / max(np.count_nonzero(region), 1)
      if own < own_min:  # mostly a neighbouring hue: that colour's object (a pipe's yellowed end)
        continue
    return p, to_world(t_wf, pts)
  return None


def _extended(depth, k, t_wf, labels, ids) -> tuple[np.ndarray, np.ndarray] | None:
  """An extended structure (a hull, a pipe) in pieces (the arm in front of the lens cuts a pipe
  in two; masts and ribs stand apart): the blob nearest the camera with every blob whose nearest
  points are within EXTENDED_JOIN_M of it (not a far leg of the same pipe). None when no blob has
  depth points (the caller falls back to size ranging)."""
  cam = t_wf[:3, 3]
  parts = []
  for i in ids:
    pts = backproject(depth, k, labels == i)
    if len(pts) >= 5:
      w = to_world(t_wf, pts)
      parts.append((float(np.percentile(np.linalg.norm(w - cam, axis=1), 10)), w))
  if not parts:
    return None
  near = min(d for d, _ in parts)
  pts = np.concatenate([w for d, w in parts if d <= near + EXTENDED_JOIN_M])
  return np.median(pts, axis=0), pts


def sigma(range_m: float) -> float:
  """Standard deviation (m) of one detection at `range_m`."""
  return SIGMA0_M + SIGMA_PER_M * max(float(range_m), 0.0)


@dataclasses.dataclass
class _Hypothesis:
  p: np.ndarray
  w: float  # summed inverse variance (1/m^2)
  t: float  # sim time last confirmed
  n: int


class LandmarkFilter:
  """Fused positions of static landmarks, per (env key, landmark name) (see the module doc)."""

  def __init__(self) -> None:
    self._h: dict[tuple[Any, str], list[_Hypothesis]] = {}
    self._lock = threading.Lock()

  def reset(self, key: Any = None) -> None:
    with self._lock:
      if key is None:
        self._h.clear()
      else:
        for k in [k for k in self._h if k[0] == key]:
          del self._h[k]

  def update(
    self,
    key: Any,
    name: str,
    det: np.ndarray | None,
    range_m: float | None,
    time_s: float,
    gate_min: float = GATE_MIN_M,
  ) -> tuple[np.ndarray | None, bool, float | None]:
    """(fused position or None, this frame's detection confirmed it, seconds since confirmed).
    gate_min: a detection within this of a hypothesis always joins it."""
    with self._lock:
      hs = self._h.setdefault((key, name), [])
      joined = None
      if det is not None:
        s = sigma(range_m or 0.0)
        # An extended structure's sightings are of different parts, not noisy views of one point:
        # equal weights, so their mean is the middle of what was seen, not the latest near part.
        w = 1.0 if gate_min >= EXTENDED_GATE_M else 1.0 / (s * s)
        best, best_d = None, math.inf
        for h in hs:
          d = float(np.linalg.norm(det - h.p))
          gate = max(gate_min, GATE_SIGMAS * math.sqrt(s * s + 1.0 / h.w))
          if d <= gate and d < best_d:
            best, best_d = h, d
        if best is None:
          best = _Hypothesis(np.asarray(det, np.float64).copy(), w, time_s, 1)
          hs.append(best)
        else:
          best.p = (best.w * best.p + w * det) / (best.w + w)
          best.w += w
          best.t = time_s
          best.n += 1
        joined = best
        hs.sort(key=lambda h: -h.w)
        del hs[MAX_HYPOTHESES:]
      if not hs:
        return None, False, None
      top = hs[0]
      return top.p.copy(), joined is top, max(0.0, time_s - top.t)


def observe(
  f: Any,
  specs: dict[str, vocab.LandmarkSpec],
  range_bearing: Callable[..., tuple[float, float]],
  *,
  vehicle: np.ndarray | None = None,
  time_s: float | None = None,
  key: Any = 0,
  tracker: LandmarkFilter | None = None,
  zimg: np.ndarray | None = None,
) -> dict[str, dict[str, Any]]:
  """The observation's "landmarks" field for one env's Frames: per landmark visible, range_m,
  bearing_deg, position (fused when a tracker and the sim time are given), and for a tracked
  static landmark "tracked" and "seen_s_ago". range_bearing(p, vehicle, T_world_front). zimg:
  world_depth of the frame (computed here when None)."""
  if not specs:
    return {}
  rgb = np.asarray(f.rgb)
  depth = np.asarray(f.front_depth)
  k = np.asarray(f.K_front, np.float64)
  t_wf = np.asarray(f.T_world_front, np.float64)
  bal = segment.white_balance(rgb)
  if zimg is None:  # once per frame: the floor test and the depth bands
    zimg = world_depth(depth, k, t_wf)
  above = above_floor(depth, k, t_wf, zimg=zimg)
  out = {}
  cam = t_wf[:3, 3]
  for name, lm in specs.items():
    hit = detect_points(bal, depth, k, t_wf, lm, above, zimg)
    p = None if hit is None else hit[0]
    visible = p is not None
    extra: dict[str, Any] = {}
    max_extent, moving = landmark_limits(lm.key)
    extended = max_extent is None and not moving
    if extended and hit is not None and len(hit[1]):
      # An extended structure (hull, pipe): this frame's nearest seen surface and its top, for
      # following it at a standoff (the fused position is the middle of what was seen).
      pts = hit[1]
      rng, brg = range_bearing(p, vehicle, t_wf)
      extra["seen"] = {
        "bearing_deg": round(brg, 2),
        "nearest_m": round(float(np.percentile(np.linalg.norm(pts - cam, axis=1), 10)), 3),
        # (the 20th percentile: a thin mast above the hull is not its top)
        "top_depth_m": round(float(np.percentile(pts[:, 2], 20)), 3),
      }
      cell = landmark_trace_cell(lm.key)
      if cell is not None:
        extra["seen"]["trace"] = trace(pts, cam, cell)
    if tracker is not None and time_s is not None and not moving:
      rng = None if p is None else range_bearing(p, vehicle, t_wf)[0]
      p, visible, age = tracker.update(
        key, name, p, rng, float(time_s), gate_min=EXTENDED_GATE_M if extended else GATE_MIN_M
      )
      if p is not None:
        extra.update(tracked=True, seen_s_ago=round(float(age), 2))
    if p is None:
      out[name] = {"visible": False, "range_m": None, "bearing_deg": None, "position": None}
      continue
    rng, brg = range_bearing(p, vehicle, t_wf)
    out[name] = {
      "visible": bool(visible),
      "range_m": round(rng, 3),
      "bearing_deg": round(brg, 2),
      "position": [round(float(a), 3) for a in p],
      **extra,
    }
  return out
