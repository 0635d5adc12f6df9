"""The perception vocabulary: instruction parsing into a target spec, colour ranges, landmark sizes.

Owns models/params/perception.toml (the one place for words, HSV ranges, landmark dimensions and the
near-field gates), `TargetSpec`, `parse_instruction` and `spec_for_task` (the task's configured L
and d, paper Sec. III-B(b)). Does not own segmentation (segment.py), geometry (nearfield.py) or the
task data itself (aquacap_mjx/tasks/suite.py, models/tasks/paper.toml).
"""

from __future__ import annotations

import dataclasses
import functools
import re
import tomllib
from collections.abc import Mapping
from typing import Any

from aquacap_mjx.sim import params

PERCEPTION_TOML = params.PARAMS_DIR / "perception.toml"


@functools.cache
def data() -> dict[str, Any]:
  """models/params/perception.toml, parsed."""
  if not PERCEPTION_TOML.exists():
    raise FileNotFoundError(f"perception data file {PERCEPTION_TOML} is missing")
  with PERCEPTION_TOML.open("rb") as f:
    return tomllib.load(f)


@dataclasses.dataclass(frozen=True)
class ColourRange:
  """An OpenCV HSV range: hue intervals (inclusive, 0..179), saturation and value bounds (0..255)."""

  name: str
  hue: tuple[tuple[int, int], ...]
  sat_min: int = 0
  sat_max: int = 255
  val_min: int = 0
  val_max: int = 255

  def contains(self, h: float, s: float, v: float) -> bool:
    in_hue = any(lo <= h <= hi for lo, hi in self.hue)
    return in_hue and self.sat_min <= s <= self.sat_max and self.val_min <= v <= self.val_max


@functools.cache
def colours() -> dict[str, ColourRange]:
  out = {}
  for name, t in data()["colours"].items():
    hue = tuple((int(a), int(b)) for a, b in t["hue"])
    for lo, hi in hue:
      if not 0 <= lo <= hi <= 179:
        raise ValueError(f"perception.toml colours.{name}: hue interval {lo}..{hi} not in 0..179")
    out[name] = ColourRange(
      name,
      hue,
      int(t.get("sat_min", 0)),
      int(t.get("sat_max", 255)),
      int(t.get("val_min", 0)),
      int(t.get("val_max", 255)),
    )
  return out


def colour_range(name: str) -> ColourRange:
  c = colours()
  if name not in c:
    raise KeyError(f"unknown colour {name!r}; perception.toml knows {sorted(c)}")
  return c[name]


@dataclasses.dataclass(frozen=True)
class LandmarkSpec:
  """A landmark or large target: its scene Landmark name, mask colour and known dimensions (m)."""

  key: str
  landmark: str
  colour: str
  width_m: float
  height_m: float
  sat_min: int | None = None  # a lower saturation floor for its colour in this scene (or None)


@dataclasses.dataclass(frozen=True)
class TargetSpec:
  """What the instruction asks perception to find.

  cls: object class ("cylinder", "pipe") or landmark key ("charge_station", "water_tower", "pipe",
    "ship", "boat", "basket") when `landmark` is set. colour: a perception.toml colour, or None (any).
  size: (length, diameter) in metres of a graspable object (the configured L and d), or None.
  pose: "standing" | "lying" | "any": the expected axis direction (a gate). task: the verb family
  ("grasp", "transport", "navigate", "inspect", "scan", "track") or None. destination: a landmark
  key for transport tasks ("basket"). landmark: the LandmarkSpec of a navigation/inspection target.
  """

  cls: str
  colour: str | None = None
  size: tuple[float, float] | None = None
  pose: str = "any"
  task: str | None = None
  destination: str | None = None
  landmark: LandmarkSpec | None = None

  def to_json(self) -> dict[str, Any]:
    return {
      "class": self.cls,
      "colour": self.colour,
      "size": None if self.size is None else list(self.size),
      "pose": self.pose,
      "task": self.task,
      "destination": self.destination,
      "landmark": None if self.landmark is None else self.landmark.landmark,
    }


def _words(text: str) -> list[str]:
  return [
    w[:-1] if len(w) > 3 and w.endswith("s") and not w.endswith("ss") else w
    for w in re.findall(r"[a-z]+", text.lower())
  ]


def _phrase_in(phrase: str, words: list[str]) -> int:
  """Index of the first occurrence of a (possibly multi-word) phrase in words, else -1."""
  p = _words(phrase)
  for i in range(len(words) - len(p) + 1):
    if words[i : i + len(p)] == p:
      return i
  return -1


@functools.cache
def landmark_specs() -> dict[str, LandmarkSpec]:
  return {
    k: LandmarkSpec(
      k, str(t["landmark"]), str(t["colour"]), float(t["width_m"]), float(t["height_m"])
    )
    for k, t in data()["landmarks"].items()
  }


def landmark_for_scene(key: str, scene_name: str | None) -> LandmarkSpec:
  """The landmark spec with its per-scene colour and diameter (pipelines differ between scenes)."""
  t = data()["landmarks"][key]
  base = landmark_specs()[key]
  if scene_name is None:
    return base
  colour = t.get("colour_by_scene", {}).get(scene_name, base.colour)
  dia = t.get("diameter_by_scene", {}).get(scene_name)
  w = float(dia) if dia is not None else base.width_m
  h = float(dia) if dia is not None else base.height_m
  sat = t.get("sat_min_by_scene", {}).get(scene_name)
  sat = None if sat is None else int(sat)
  return dataclasses.replace(base, colour=str(colour), width_m=w, height_m=h, sat_min=sat)


def _default_size(kind: str) -> tuple[float, float]:
  t = params._load("objects")["objects"][kind]
  return float(t["length"]), float(t["diameter"])


def parse_instruction(text: str, *, scene_name: str | None = None) -> TargetSpec:
  """Parses an instruction ("Pick up the red object", "Transfer the red object to the basket",
  "Inspect the pipe", "Go to the charge station") into a TargetSpec.

  Grasp/transport instructions name an object class (perception.toml [classes]) and optionally a
  colour; the size defaults to the class's objects.toml kind (a task's own L and d override it, see
  `spec_for_task`). Navigation, inspection, scanning and tracking instructions name a landmark.
  Raises ValueError when the instruction names nothing perception knows.
  """
  if not isinstance(text, str) or not text.strip():
    raise ValueError("instruction must be a non-empty string")
  d = data()
  w = _words(text)
  task = None
  for fam, verbs in d["verbs"].items():
    if any(v in w for v in verbs):
      task = fam
      break
  colour = next((c for c in colours() if c in w), None)
  # Transport: "<verb> the <object> to the <destination>": the destination is a landmark after "to".
  destination = None
  obj_words = w
  if "to" in w and task in ("transport", None):
    cut = len(w) - 1 - w[::-1].index("to")
    tail = w[cut + 1 :]
    for key in d["landmarks"]:
      if any(_phrase_in(p, tail) >= 0 for p in d["landmarks"][key]["words"]):
        destination = key
        obj_words = w[:cut]
        break
  if task in ("navigate", "inspect", "scan", "track") or (task is None and colour is None):
    hits = []
    for key, t in d["landmarks"].items():
      idx = [_phrase_in(p, w) for p in t["words"]]
      idx = [i for i in idx if i >= 0]
      if idx:
        longest = max(len(p.split()) for p in t["words"] if _phrase_in(p, w) >= 0)
        hits.append((-longest, min(idx), key))
    if hits:
      key = sorted(hits)[0][2]
      return TargetSpec(
        cls=key, colour=None, task=task, landmark=landmark_for_scene(key, scene_name)
      )
    if task is not None:
      raise ValueError(f"instruction {text!r}: no landmark perception knows is named")
  for cls, t in d["classes"].items():
    if any(_phrase_in(p, obj_words) >= 0 for p in t["words"]):
      return TargetSpec(
        cls=cls,
        colour=colour or t.get("default_colour"),
        size=_default_size(str(t["kind"])),
        pose=str(t.get("pose", "any")),
        task=task,
        destination=destination,
      )
  if destination is not None:  # "move to the station": a destination but no object is a goto
    return TargetSpec(
      cls=destination, task="navigate", landmark=landmark_for_scene(destination, scene_name)
    )
  raise ValueError(f"instruction {text!r}: no object class perception knows is named")


def spec_for_task(task: Any) -> TargetSpec:
  """The TargetSpec of a suite task (aquacap_mjx.tasks.suite.TaskSpec): the parsed instruction,
  with the configured L, d and pose of its target object when it has one (the seed's "configured
  target dimensions"). Colour and class still come from the instruction, as an agent would read it.
  """
  spec = parse_instruction(task.instruction, scene_name=getattr(task, "scene", None))
  tgt = getattr(task, "target", None)
  if tgt is None or spec.landmark is not None:
    return spec
  return dataclasses.replace(
    spec, size=(float(tgt.length), float(tgt.diameter)), pose=str(tgt.pose)
  )


@functools.cache
def _sensor_data() -> dict[str, Any]:
  """models/params/optics.toml, for the camera facts perception assumes as known (calibration)."""
  with (params.PARAMS_DIR / "optics.toml").open("rb") as f:
    return tomllib.load(f)


def depth_sensor_sigma_per_m2() -> float:
  """The wrist depth sensor's noise coefficient (sigma_z = a z^2), models/params/optics.toml
  [depth] sigma_per_range2: the sensor's datasheet figure, which perception assumes as known."""
  return float(_sensor_data()["depth"]["sigma_per_range2"])


def camera_gamma() -> float:
  """The cameras' 8-bit encoding, value = 255 I^(1 / gamma) (models/params/optics.toml [lighting]
  gamma): a calibrated camera's response curve, which perception assumes as known."""
  return float(_sensor_data()["lighting"]["gamma"])


def nearfield_config() -> Mapping[str, Any]:
  return data()["nearfield"]


def gates_config() -> Mapping[str, Any]:
  return data()["gates"]


def segmentation_config() -> Mapping[str, Any]:
  return data()["segmentation"]
