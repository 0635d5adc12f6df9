"""Semantic target identification in RGB images (paper Sec. III-B(a)), OpenCV and JAX versions.

Owns: grey-world white balance (removes the water's colour cast per channel), the HSV colour masks
of perception.toml, connected components and the choice of the requested target among same-category
distractors of other colours (and among same-colour blobs by the known size), the visibility reason
("not_in_view", "too_small", "too_turbid") and a confidence; the visibility range of the water
from the front image and depth (`visibility`, which decides "too_turbid"); and `hsv_mask_jax`, the
same colour test in JAX for the batched path (OpenCV's HSV formula, checked against cv2 in the
tests).

Does not own: the instruction vocabulary (vocab.py), geometry (nearfield.py), or rendering. Host
functions here take numpy arrays of ONE image.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import cv2
import jax
import jax.numpy as jp
import numpy as np

from aquacap_mjx.perception import vocab

_MIN_RAW_PX = (
  3  # colour pixels (before the opening) that make a target "too small" rather than absent
)
_MAX_GAIN = 8.0  # white-balance gain cap: a channel almost absorbed stays dark rather than noisy


def white_balance(rgb: np.ndarray, surface: np.ndarray | None = None) -> np.ndarray:
  """Grey-world white balance of a (H, W, 3) uint8 image: each channel scaled to the mean grey
  level (gain capped at _MAX_GAIN). surface: (H, W) bool pixels that see a surface (a depth
  return): the means are taken over them, so the open-water background does not set the gains
  (it would paint the near floor red). Returns uint8."""
  x = np.asarray(rgb, np.float32)
  if x.ndim != 3 or x.shape[-1] != 3:
    raise ValueError(f"rgb must be (H, W, 3); got {x.shape}")
  px = x.reshape(-1, 3)
  if surface is not None and np.count_nonzero(surface) >= 0.05 * surface.size:
    px = px[np.asarray(surface).reshape(-1)]
  means = px.mean(axis=0)
  grey = float(means.mean())
  gains = np.clip(grey / np.maximum(means, 1e-3), 1.0 / _MAX_GAIN, _MAX_GAIN)
  return np.clip(x * gains, 0, 255).astype(np.uint8)


def rms_contrast(rgb: np.ndarray) -> float:
  """RMS contrast (std / mean of the grey level) of an image; turbid water flattens it."""
  g = cv2.cvtColor(np.ascontiguousarray(rgb, np.uint8), cv2.COLOR_RGB2GRAY).astype(np.float32)
  return float(g.std() / max(g.mean(), 1.0))


def _turbidity_config() -> dict[str, Any]:
  return vocab.data()["turbidity"]


@dataclasses.dataclass(frozen=True)
class Visibility:
  """How far the water lets the front camera see (perception.toml [turbidity]).

  range_m: the range beyond which every surface the depth sees is lost in the veil; inf when
  surfaces stay visible as far as the scene goes, nan when the image cannot tell (too little open
  water or too few surfaces, or no-return pixels that are no smooth veil). noise: the median
  contrast of the open-water pixels against the fitted veil (their noise); threshold: the contrast
  a surface needs to count as seen. bins: (lower, upper edge m, pixels, median contrast) per range
  bin with enough pixels.
  """

  range_m: float
  noise: float = math.nan
  threshold: float = math.nan
  bins: tuple[tuple[float, float, int, float], ...] = ()


def visibility(rgb: np.ndarray, depth: np.ndarray) -> Visibility:
  """The visibility range of the water in one front image with its depth (no scene knowledge).

  A surface at range z is seen as I = J exp(-beta_D z) + B (1 - exp(-beta_B z)) (Akkaynak &
  Treibitz 2018), so its difference from the veil B, the colour of open water in the same viewing
  direction, fades with range. In linear light (the camera's gamma undone, a 3 x 3 median against
  speckle and marine snow): B per channel is fitted to the no-return pixels as an affine function
  of the pixel position (the veil brightens smoothly toward the surface), robustly (a refit
  without residuals over 3 times their median); each surface pixel's contrast is |I - B| / |B|;
  the open-water pixels' own median contrast is the noise. The visibility is where the tail of
  range bins whose median contrast stays under snr_k times the noise begins: interpolated in log
  contrast from the last bin above when the two are neighbours, else (no surface in between to
  tell) the nearest lost bin's lower edge. rgb (H, W, 3) uint8; depth (H, W) z-depth m, 0 = no return:
  a long-range depth (the front camera's 30 m) whose no-return pixels are open water."""
  cfg = _turbidity_config()
  rgb = np.asarray(rgb)
  depth = np.asarray(depth, np.float32)
  if rgb.ndim != 3 or rgb.shape[-1] != 3 or depth.shape != rgb.shape[:2]:
    raise ValueError(f"rgb (H, W, 3) and depth (H, W) must match; got {rgb.shape}, {depth.shape}")
  h, w = depth.shape
  water = (depth <= 0).reshape(-1)
  share = float(water.mean())
  min_share = float(cfg["min_water_share"])
  if share < min_share or 1.0 - share < min_share:
    return Visibility(math.nan)
  lin = (cv2.medianBlur(np.ascontiguousarray(rgb, np.uint8), 3).astype(np.float64) / 255.0) ** (
    vocab.camera_gamma()
  )
  lin = lin.reshape(-1, 3)
  v, u = np.mgrid[0:h, 0:w]
  a = np.stack([np.ones(h * w), u.reshape(-1) / w - 0.5, v.reshape(-1) / h - 0.5], axis=1)
  idx = np.flatnonzero(water)
  coef = np.linalg.lstsq(a[idx], lin[idx], rcond=None)[0]
  res = np.linalg.norm(lin[idx] - a[idx] @ coef, axis=1)
  idx = idx[res <= 3.0 * np.median(res)]
  coef = np.linalg.lstsq(a[idx], lin[idx], rcond=None)[0]
  veil = a @ coef
  contrast = np.linalg.norm(lin - veil, axis=1) / np.maximum(np.linalg.norm(veil, axis=1), 1e-4)
  noise = float(np.median(contrast[water]))
  if noise > float(cfg["max_water_residual"]):
    return Visibility(math.nan, noise)
  thr = float(cfg["snr_k"]) * noise
  z = depth.reshape(-1)
  z0, z1, ratio = float(cfg["min_range_m"]), float(cfg["max_range_m"]), float(cfg["bin_ratio"])
  edges = z0 * ratio ** np.arange(int(math.ceil(math.log(z1 / z0) / math.log(ratio))) + 1)
  which = np.digitize(z, edges) - 1  # bin i holds edges[i] <= z < edges[i + 1]
  bins = []
  for i in range(len(edges) - 1):
    m = (which == i) & ~water
    n = int(np.count_nonzero(m))
    if n >= int(cfg["min_bin_px"]):
      bins.append((float(edges[i]), float(edges[i + 1]), n, float(np.median(contrast[m]))))
  if not bins:
    return Visibility(math.nan, noise, thr)
  tail = len(bins)
  while tail > 0 and bins[tail - 1][3] < thr:
    tail -= 1
  if tail == len(bins):
    rng = math.inf  # the farthest surfaces are still seen
  elif tail == 0 or bins[tail - 1][1] < bins[tail][0]:
    rng = bins[tail][0]  # no surface between the last seen and the nearest lost: no closer bound
  else:  # between the last bin seen and the first lost, log contrast linear in range
    (lo0, hi0, _, c0), (lo1, hi1, _, c1) = bins[tail - 1], bins[tail]
    za, zb = math.sqrt(lo0 * hi0), math.sqrt(lo1 * hi1)
    f = (math.log(c0) - math.log(thr)) / max(math.log(c0) - math.log(max(c1, 1e-9)), 1e-9)
    rng = za + min(max(f, 0.0), 1.0) * (zb - za)
  return Visibility(float(rng), noise, thr, tuple(bins))


def colour_mask(rgb_balanced: np.ndarray, colour: str, sat_min: int | None = None) -> np.ndarray:
  """(H, W) bool: pixels of a white-balanced RGB image inside the colour's HSV range. sat_min: a
  lower saturation floor than the colour's own (a landmark's in a scene whose water fades it,
  perception.toml sat_min_by_scene); never raises the colour's floor."""
  c = vocab.colour_range(colour)
  s_lo = c.sat_min if sat_min is None else min(sat_min, c.sat_min)
  hsv = cv2.cvtColor(np.ascontiguousarray(rgb_balanced, np.uint8), cv2.COLOR_RGB2HSV)
  m = np.zeros(hsv.shape[:2], bool)
  for lo, hi in c.hue:
    lower = np.array([lo, s_lo, c.val_min], np.uint8)
    upper = np.array([hi, c.sat_max, c.val_max], np.uint8)
    m |= cv2.inRange(hsv, lower, upper) > 0
  return m


@dataclasses.dataclass(frozen=True)
class Blob:
  """A connected component of a colour mask. centroid (u, v) px; bbox (x, y, w, h) px."""

  label: int
  area: int
  centroid: tuple[float, float]
  bbox: tuple[int, int, int, int]
  extent_m: float | None = None  # metric size (longest side) from depth, when depth is known
  depth_m: float | None = None  # median depth over the blob


@dataclasses.dataclass(frozen=True)
class Detection:
  """The requested target in one image.

  visible: found. reason: "ok" | "not_in_view" | "too_small" | "too_turbid" | "wrong_size".
  confidence: 0..1. blob: the chosen component. mask: (H, W) bool of it (None if not visible).
  candidates: how many components of the requested colour were considered.
  """

  visible: bool
  reason: str
  confidence: float
  blob: Blob | None = None
  mask: np.ndarray | None = None
  candidates: int = 0
  contrast: float = 0.0
  visibility_m: float = math.nan  # the water's visibility range (`visibility`), when computed
  # "too_small": (u, v) centroid of the largest clump of the colour (too small to be the target
  # at this range, a cue of where to look closer); None otherwise.
  cue_px: tuple[float, float] | None = None
  cue_depth_m: float | None = None  # its median front depth (z), when it has depth returns

  def to_json(self) -> dict[str, Any]:
    b = self.blob
    return {
      "visible": self.visible,
      "reason": self.reason,
      "confidence": round(self.confidence, 3),
      "area_px": None if b is None else b.area,
      "centroid_px": None if b is None else [round(b.centroid[0], 1), round(b.centroid[1], 1)],
      "bbox_px": None if b is None else list(b.bbox),
      "candidates": self.candidates,
    }


def _blob_metrics(labels, i, stats, cents, depth, fx) -> Blob:
  x, y, w, h, area = (int(v) for v in stats[i])
  extent = dep = None
  if depth is not None and fx is not None:
    d = depth[labels == i]
    d = d[np.isfinite(d) & (d > 0)]
    if d.size >= max(3, area // 5):
      dep = float(np.median(d))
      extent = float(np.hypot(w, h)) * dep / float(fx)
  return Blob(i, area, (float(cents[i][0]), float(cents[i][1])), (x, y, w, h), extent, dep)


def detect(
  rgb: np.ndarray,
  colour: str | None,
  *,
  size: tuple[float, float] | None = None,
  depth: np.ndarray | None = None,
  intrinsics: np.ndarray | None = None,
  roi: tuple[int, int, int, int] | None = None,
  turbidity: bool = True,
  exclude: np.ndarray | None = None,
) -> Detection:
  """Finds the target of `colour` (and size (L, d), when given with depth) in one RGB image.

  rgb: (H, W, 3) uint8. colour: a perception.toml colour (None: every colour but grey competes).
  depth: (H, W) z-depth of the same camera, m (0 = none), with intrinsics (3, 3): a blob whose
  metric extent cannot be the object (longer than 2 sqrt(L^2 + d^2) or shorter than d / 2) is a
  same-colour structure, not the target. roi: (x, y, w, h) search window (a VLM box), or None.
  Among the remaining blobs the largest wins; its confidence drops with other candidates around.
  No blob: "too_turbid" when the image has almost no contrast or, with depth, the water's
  visibility (`visibility`) is under perception.toml [turbidity] min_visibility_m; else
  "too_small" when pixels of the colour are there, "not_in_view" when none are. turbidity=False
  skips the visibility fit (a short-range camera, e.g. the wrist's, whose empty pixels are not
  open water: the fit would mean nothing and costs about 10 ms a frame). exclude: (H, W) bool
  pixels that are never the target (the robot's own, Frames.front_self / wrist_self: the gripper
  under a warm light passes for red).
  """
  cfg = vocab.segmentation_config()
  rgb = np.asarray(rgb)
  if rgb.ndim != 3 or rgb.shape[-1] != 3:
    raise ValueError(f"rgb must be (H, W, 3) uint8; got {rgb.shape}")
  surface = None if depth is None else (np.asarray(depth) > 0)
  bal = white_balance(rgb, surface)
  fg = None
  if depth is not None and intrinsics is not None:
    fg = foreground(depth, intrinsics)
  contrast = rms_contrast(bal)
  if colour is None:
    names = [c for c in vocab.colours() if c != "grey"]
  else:
    vocab.colour_range(colour)
    names = [colour]
  mask = np.zeros(rgb.shape[:2], bool)
  for c in names:
    mask |= colour_mask(bal, c)
  if fg is not None:  # the target stands out of the floor; no return: colour alone decides
    mask &= fg | ~surface
  if exclude is not None:
    exclude = np.asarray(exclude, bool)
    if exclude.shape != mask.shape:
      raise ValueError(f"exclude must be {mask.shape} like the image; got {exclude.shape}")
    mask &= ~exclude
  if roi is not None:
    x, y, w, h = roi
    keep = np.zeros_like(mask)
    keep[max(0, y) : y + h, max(0, x) : x + w] = True
    mask &= keep
  raw_px, raw_cue = 0, None  # the largest 8-connected clump of the colour before the opening
  if mask.any():
    _, _, raw_stats, raw_cents = cv2.connectedComponentsWithStats(mask.astype(np.uint8), 8)
    if len(raw_stats) > 1:
      j = 1 + int(np.argmax(raw_stats[1:, cv2.CC_STAT_AREA]))
      raw_px, raw_cue = int(raw_stats[j, cv2.CC_STAT_AREA]), tuple(map(float, raw_cents[j]))
  mask = open_mask(mask, int(cfg["open_kernel_px"]))
  n, labels, stats, cents = cv2.connectedComponentsWithStats(mask.astype(np.uint8), 8)
  fx = None if intrinsics is None else float(np.asarray(intrinsics)[0, 0])
  blobs = [_blob_metrics(labels, i, stats, cents, depth, fx) for i in range(1, n)]
  min_area = int(cfg["min_area_px"])
  big = [b for b in blobs if b.area >= min_area]
  if not big:
    if contrast < float(cfg["min_contrast"]):
      return Detection(False, "too_turbid", 0.0, candidates=0, contrast=contrast)
    # Nothing found: is the water hiding it? (Visibility needs the long-range front depth.)
    vis = math.nan if depth is None or not turbidity else visibility(rgb, depth).range_m
    if vis < float(_turbidity_config()["min_visibility_m"]):
      return Detection(False, "too_turbid", 0.0, candidates=0, contrast=contrast, visibility_m=vis)
    # Pixels of the colour that form no blob large enough: something is there but too small.
    cue_blob = max(blobs, key=lambda b: b.area) if blobs else None
    cue = cue_blob.centroid if cue_blob is not None else raw_cue
    if blobs or raw_px >= _MIN_RAW_PX:
      return Detection(
        False, "too_small", 0.0, candidates=len(blobs), contrast=contrast, visibility_m=vis,
        cue_px=cue, cue_depth_m=cue_blob.depth_m if cue_blob is not None else None,
      )  # fmt: skip
    return Detection(
      False, "not_in_view", 0.0, candidates=len(blobs), contrast=contrast, visibility_m=vis
    )
  # With depth, a blob with (almost) no return is the open-water background or beyond range.
  if depth is not None:
    with_depth = [b for b in big if b.depth_m is not None]
    big = with_depth if with_depth else [b for b in big if not _touches_borders(b, rgb.shape)]
    if not big:
      return Detection(False, "not_in_view", 0.0, candidates=0, contrast=contrast)
  sized = big
  if size is not None:
    length, dia = size
    hi, lo = 2.0 * float(np.hypot(length, dia)), 0.5 * dia
    sized = [b for b in big if b.extent_m is None or lo <= b.extent_m <= hi]
    if not sized:
      return Detection(False, "wrong_size", 0.0, candidates=len(big), contrast=contrast)
  best = max(sized, key=lambda b: b.area)
  area_conf = min(1.0, best.area / float(cfg["confidence_area_px"]))
  share = best.area / float(sum(b.area for b in sized))
  contrast_conf = min(1.0, contrast / (3.0 * float(cfg["min_contrast"])))
  conf = area_conf * share * (0.5 + 0.5 * contrast_conf)
  return Detection(
    True, "ok", float(conf), best, labels == best.label, len(sized), contrast=contrast
  )


def open_mask(mask: np.ndarray, k: int) -> np.ndarray:
  """Morphological opening of a (H, W) bool mask with a k x k square: the union of the k x k squares
  that lie inside the mask, pixels outside the image counting as inside (on every side, so a blob
  at the border survives). Even k is not shifted (cv2.morphologyEx anchors an even kernel off
  centre). k <= 1: unchanged."""
  m = np.asarray(mask, bool)
  if k <= 1:
    return m.copy()
  h, w = m.shape
  p = np.pad(m, k - 1, constant_values=True).astype(np.uint8)
  kernel = np.ones((k, k), np.uint8)
  ero = cv2.erode(p, kernel, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT, borderValue=0)
  out = cv2.dilate(
    ero, kernel, anchor=(k - 1, k - 1), borderType=cv2.BORDER_CONSTANT, borderValue=0
  )
  return out[k - 1 : k - 1 + h, k - 1 : k - 1 + w] > 0


def open_mask_jax(mask: jax.Array, k: int) -> jax.Array:
  """open_mask in JAX (k static)."""
  if k <= 1:
    return mask
  h, w = mask.shape
  p = jp.pad(mask, k - 1, constant_values=True)
  ero = jax.lax.reduce_window(p, True, jax.lax.bitwise_and, (k, k), (1, 1), "VALID")
  full = ((k - 1, k - 1), (k - 1, k - 1))
  out = jax.lax.reduce_window(ero, False, jax.lax.bitwise_or, (k, k), (1, 1), full)
  return out[k - 1 : k - 1 + h, k - 1 : k - 1 + w]


@functools.cache
def _foreground_fn():
  from aquacap_mjx.perception import nearfield

  c = vocab.segmentation_config()
  cfg = dataclasses.replace(
    nearfield.NearfieldConfig(),
    protrusion_m=float(c["front_protrusion_m"]),
    protrusion_noise_k=0.0,
    max_depth_m=float(c["front_max_depth_m"]),
  )
  return jax.jit(lambda d, k: nearfield.protrusion_mask(d, k, cfg))


def foreground(depth: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
  """(H, W) bool: front-depth pixels standing out of the dominant background plane (the floor) by
  perception.toml [segmentation] front_protrusion_m: the near floor, however its colour shifts in
  the water, is never a target."""
  d = jp.asarray(np.asarray(depth, np.float32))
  return np.asarray(_foreground_fn()(d, jp.asarray(np.asarray(intrinsics, np.float32))))


def _touches_borders(b: Blob, shape) -> bool:
  x, y, w, h = b.bbox
  hh, ww = shape[:2]
  return sum([x <= 0, y <= 0, x + w >= ww, y + h >= hh]) >= 2


# -- JAX: the same colour test for the batched path ------------------------------------------------


def white_balance_jax(rgb: jax.Array) -> jax.Array:
  """white_balance in JAX: (H, W, 3) uint8 -> (H, W, 3) float32 in 0..255 (not rounded)."""
  x = jp.asarray(rgb, jp.float32)
  means = jp.mean(x.reshape(-1, 3), axis=0)
  gains = jp.clip(jp.mean(means) / jp.maximum(means, 1e-3), 1.0 / _MAX_GAIN, _MAX_GAIN)
  return jp.clip(x * gains, 0.0, 255.0)


def rgb_to_hsv_cv(rgb: jax.Array) -> jax.Array:
  """OpenCV's 8-bit RGB -> HSV (H 0..179 = degrees / 2, S and V 0..255) in JAX, float32 out."""
  x = jp.floor(jp.asarray(rgb, jp.float32))  # uint8 semantics after the balance
  r, g, b = x[..., 0], x[..., 1], x[..., 2]
  v = jp.maximum(jp.maximum(r, g), b)
  mn = jp.minimum(jp.minimum(r, g), b)
  diff = v - mn
  s = jp.where(v > 0, 255.0 * diff / jp.maximum(v, 1e-6), 0.0)
  safe = jp.maximum(diff, 1e-6)
  h = jp.where(
    v == r,
    60.0 * (g - b) / safe,
    jp.where(v == g, 120.0 + 60.0 * (b - r) / safe, 240.0 + 60.0 * (r - g) / safe),
  )
  h = jp.where(h < 0, h + 360.0, h)
  h = jp.where(diff > 0, h, 0.0)
  return jp.stack([jp.round(h / 2.0) % 180.0, jp.round(s), v], axis=-1)


def hsv_mask_jax(hsv: jax.Array, colour: str) -> jax.Array:
  """(H, W) bool of a colour's HSV range on an rgb_to_hsv_cv image (colour is static)."""
  c = vocab.colour_range(colour)
  h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
  in_hue = jp.zeros(h.shape, bool)
  for lo, hi in c.hue:
    in_hue |= (h >= lo) & (h <= hi)
  return in_hue & (s >= c.sat_min) & (s <= c.sat_max) & (v >= c.val_min) & (v <= c.val_max)
