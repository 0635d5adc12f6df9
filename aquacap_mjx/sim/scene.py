"""Scene assembly: MJCF parts from models/ plus the parameter data, compiled into one MuJoCo model.

Owns the scene registry (name -> SceneConfig), the scene families of the seed's task suite (pool,
sea, shallow, factory, ancient_wreck, modern_wreck; layouts and water in models/scenes/scenes.toml),
the MjSpec assembly, the explicit contact pairs, the list of bodies in water with their Fossen
parameters, per-task variation of a compiled family (object slots: poses, colours, sizes, masses)
without recompiling, the coverage samples of inspection/scan targets, and the surface boat's path.

Mass properties are always written from the parameter files (params.py), never read from the MJCF,
so `aquacap params` prints what the sim uses. Static structures are worldbody geoms (no joints)
built only from primitives our own ray caster handles (plane, sphere, capsule, cylinder, box,
ellipsoid).

Variation without recompiling. A family's model holds the union of what its tasks need: a target
slot and distractor slots (free cylinders), a mocap boat. A task changes only leaves:
  data:  qpos of the free joints (vehicle and object poses), mocap_pos / mocap_quat (the boat);
  model: VARIED_MODEL_FIELDS (geom_size, geom_aabb, geom_rgba, body_mass, body_inertia,
         body_ipos and the constants MuJoCo derives from them: body_subtreemass, body_invweight0,
         dof_invweight0, dof_M0);
  hydro: the HydroModel rows of the slots (volume, added mass, damping, centre of buoyancy).
No static (numpy, pytree-metadata) field of mjx.Model changes, so a step jitted with the model as an
argument compiles once per family. An unused slot is parked far away on the floor, transparent
(alpha 0: the ray caster must skip it) and out of the water model (zero volume, added mass and
damping).

Does not own: the physics step (world.py), the water physics (hydro.py, water.py), the task data and
trial sampling (aquacap_mjx/tasks/suite.py).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import tomllib
import warnings
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import jax
import jax.numpy as jp
import mujoco
import numpy as np

from aquacap_mjx.sim import collide, frames, params

# MJX's capsule-cylinder contact (SDF gradient descent) tilts the pad normals by degrees and pushes
# held objects along the approach axis; every scene's MJX model uses the exact one (sim/collide.py).
collide.install()

HULL_XML = params.MODELS_DIR / "bluerov2_heavy.xml"
ARM_XML = params.MODELS_DIR / "alpha5_hande.xml"
SCENES_TOML = params.MODELS_DIR / "scenes" / "scenes.toml"
ARM_PREFIX = ""  # arm body and joint names are already unique
FINGER_PADS = ("finger_left_pad", "finger_right_pad")
# Arm home: fingers closing horizontally in front of the hull, inside the front camera's view; grasp
# centre at (0.604, 0, -0.076) m FLU from CO. Finger joint 0 is closed, 0.025 open.
ARM_HOME = {
  "alpha_e": math.pi,
  "alpha_d": 0.9,
  "alpha_c": 2.2,
  "alpha_b": 2.094,
  "hande_left": 0.025,
  "hande_right": 0.025,
}
HOME_GRASP_CENTER_FLU = (0.604, 0.0, -0.076)
# Arm stow: the start pose of the task scenes. At ARM_HOME the gripper sits 12 deg below the front
# camera's axis, on the line of sight to a target on the floor 1.2-1.8 m ahead (19-25 deg down): it
# hid the target in 6 of the 10 grasp start poses (paper.toml [init.grasp]; rays from the camera to
# the target, tests/sim/test_arm_stow.py). Stowed, D and C fold the forearm down so the jaws hang
# level 0.20 m below CO (grasp centre (0.552, 0, -0.200) m FLU, approach 4 deg up): at the bottom
# edge of the image (about row 229 of 240), clear of the line of sight in all 10 poses, the arm's
# lowest point 0.27 m below CO (0.23 m above the floor at the lowest start altitude, 0.5 m).
# align_with_target moves the arm from here to the grasp pose before the vehicle closes in.
ARM_STOW = {
  "alpha_e": math.pi,
  "alpha_d": 0.3,
  "alpha_c": 1.8,
  "alpha_b": 2.094,
  "hande_left": 0.025,
  "hande_right": 0.025,
}
STOW_GRASP_CENTER_FLU = (0.552, 0.0, -0.200)
# Finger pads: stiff, nearly inelastic contacts, so a 65 N squeeze holds a cylinder within 0.3 mm
# (MuJoCo's default solimp lets a squeezed cylinder squirt out). MuJoCo's soft friction lets a
# gripped object creep at v ~ (1 - d) / d x a / b (d: solimp impedance, b = 2 / (dmax timeconst),
# a: the acceleration the load would give the object unresisted): with (0.01, 1) and
# (0.95, 0.99, ...) a lifted 40 mm target crept 0.2 mm/s along the approach axis (measured), off
# the pads' straight part within a minute. timeconst 0.005 s (2.5 physics steps, above MuJoCo's
# 2 dt floor) and d 0.99..0.999 cut the creep ~20x: none measurable over 11 s of lifted hold.
PAD_SOLREF = (0.005, 1.0)
PAD_SOLIMP = (0.99, 0.999, 0.001, 0.5, 2.0)
# Pad pairs: condim 4 adds torsional friction, the pad patch's resistance to the object spinning
# about the contact normal (the grasp axis). Each pad touches a round object at one point
# (models/alpha5_hande.xml), so without it nothing stops the object pivoting about the line through
# the two contacts. Torsional coefficient (a length, torque = coefficient x normal force): a line
# contact of length L across the 21 mm pad under uniform pressure resists spinning with
# mu N L / 4 = 0.8 x 0.021 / 4 = 0.0042 m x N (Coulomb friction over the line, own computation).
PAD_CONDIM = 4
PAD_FRICTION = (0.8, 0.8, 0.0042, 0.0001, 0.0001)
# Objects on the floor: condim 6 adds rolling friction. Without it a lying pipe rolls under any
# side force (MuJoCo's contact resists sliding only): pipe0 rolled 26-28 cm away from the top grasp
# under the current and the vehicle's wash (measured). A cylinder resting on sand or concrete
# touches over a patch, and the normal force's offset across it resists rolling: torque = N x b
# with b the patch's half-width, sqrt(2 r delta) = 6 mm for r = 20 mm sunk delta = 1 mm into sand
# (Hertz-type contact width, own estimate); 5 mm. Under a pyramidal cone a rolling coefficient
# this small is soft (the creep goes with torque / coefficient^2), so it slows rolling rather than
# stopping it: a lying pipe under 0.1-0.55 N sideways crept 3-27 mm in 2 s, against 0.2-1.2 m
# rolled freely with condim 3 (MuJoCo C, tests/sim/test_floor_contact.py). With it pipe0's top
# grasp through the primitives lifted and held (was 261 mm off and closed on nothing). It also
# adds up to 0.005 W to a standing target's W d/2 against tipping.
FLOOR_OBJECT_CONDIM = 6
FLOOR_OBJECT_FRICTION = (0.8, 0.8, 0.005, 0.005, 0.005)

COLORS = {
  "red": (0.85, 0.1, 0.1, 1.0),
  "blue": (0.1, 0.25, 0.9, 1.0),
  "yellow": (0.95, 0.8, 0.1, 1.0),
  "green": (0.1, 0.7, 0.2, 1.0),
  "grey": (0.55, 0.55, 0.55, 1.0),
  "orange": (1.0, 0.5, 0.05, 1.0),
}

# Object slots of the grasp families: the target first, then same-category distractors.
TARGET_SLOT = "target"
DISTRACTOR_SLOTS = ("distractor0", "distractor1")
# Unused slots rest on the floor here, one every PARK_SPACING m east: beyond any camera's range.
PARK_NE = (-60.0, 60.0)
PARK_SPACING = 1.5
# Bounding-sphere radius of every object slot (m): covers objects up to about 1 m long. Only
# MuJoCo's broad phase reads it (MJX's explicit pairs do not), so a generous value costs nothing.
SLOT_RBOUND = 0.5

# Family scenes pair the floor with the three hull boxes only: the side blocks span the hull's full
# length and reach its bottom (as low as the skids), the top block catches a capsized hull; the
# capsules lie inside that envelope, so their pairs (the `grasp` scene keeps them) add contacts but
# no support.
FAMILY_HULL_FLOOR_GEOMS = ("hull_side_left", "hull_side_right", "hull_top")
GRIPPER_FLOOR_GEOMS = ("finger_left_pad", "finger_right_pad", "hande_body_col")
# One sphere stands for the hull against static obstacles: one contact per obstacle, the cheapest
# pair MJX has. Radius 0.30 m >= the hull's half-width 0.2875 m (von Benzon 2022 envelope 0.457 x
# 0.575 x 0.254 m); the corners (half-diagonal 0.37 m) may clip up to 7 cm into a wall at 45 deg.
HULL_PROXY = "hull_proxy"
HULL_PROXY_RADIUS = 0.30

GEOM_TYPES = {
  "plane": mujoco.mjtGeom.mjGEOM_PLANE,
  "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
  "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
  "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
  "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
  "box": mujoco.mjtGeom.mjGEOM_BOX,
}
# Primitive pairs MJX 3.17 collides (mujoco/mjx/_src/collision_driver.py _COLLISION_FUNC). Missing
# among primitives: box-cylinder, box-ellipsoid, plane-plane; put_model would raise on them.
_MJX_PAIRS = frozenset(
  frozenset(p)
  for p in [
    ("plane", "sphere"),
    ("plane", "capsule"),
    ("plane", "box"),
    ("plane", "ellipsoid"),
    ("plane", "cylinder"),
    ("sphere",),
    ("sphere", "capsule"),
    ("sphere", "cylinder"),
    ("sphere", "ellipsoid"),
    ("sphere", "box"),
    ("capsule",),
    ("capsule", "box"),
    ("capsule", "ellipsoid"),
    ("capsule", "cylinder"),
    ("ellipsoid",),
    ("ellipsoid", "cylinder"),
    ("cylinder",),
    ("box",),
  ]
)


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
  """A free cylinder in the scene (in a family: one object slot).

  pos_ned: (3,) initial position of its CO in world NED, metres. axis: 'z' (standing) or 'x' (lying
  along north) or 'y'; yaw_deg then turns it about the vertical (NED heading, deg). Overrides of
  length/diameter/mass replace the kind's values in objects.toml. active=False parks the slot (see
  the module docstring); pos_ned is then ignored.
  """

  name: str
  kind: str = "target"
  pos_ned: tuple[float, float, float] = (1.0, 0.0, 1.0)
  color: str = "red"
  axis: str = "z"
  length: float | None = None
  diameter: float | None = None
  mass: float | None = None
  yaw_deg: float = 0.0
  active: bool = True


@dataclasses.dataclass(frozen=True)
class StaticGeom:
  """A primitive of the static world: a worldbody geom, no joint.

  pos, quat: MuJoCo world frame (NWU); size: MuJoCo's size triple (half-sizes; capsule/cylinder
  (radius, half-length, 0); plane (half-extents drawn, 0 = infinite, grid)). hits: which movers
  collide with it through explicit pairs: "vehicle" (the hull proxy sphere), "target" (the target
  slot). tag: "inspect" (a line target: coverage samples along its axis) or "scan" (a surface
  target).
  """

  name: str
  type: str
  size: tuple[float, float, float]
  pos: tuple[float, float, float]
  quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
  rgba: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 1.0)
  hits: tuple[str, ...] = ()
  tag: str = ""


@dataclasses.dataclass(frozen=True)
class Landmark:
  """A named point of a scene (a goal, a destination), also a site in the model. pos_ned: (3,) m.
  radius: horizontal radius of the structure about the point (m; 0 for a point), for standoffs."""

  name: str
  pos_ned: tuple[float, float, float]
  radius: float = 0.0


@dataclasses.dataclass(frozen=True)
class BoatSpec:
  """A surface boat: a mocap body whose pose the task sets each tick (boat_pose, set_mocap_pose)."""

  name: str = "boat"
  center_ne: tuple[float, float] = (0.0, 0.0)
  length: float = 4.0
  beam: float = 1.6
  draft: float = 0.25


@dataclasses.dataclass(frozen=True)
class SceneWater:
  """The water of a scene for the cameras and the current (scenes.toml, with sources).

  jerlov: Jerlov water type; kd: (4,) diffuse attenuation, 1/m, at wavelengths_nm.
  current_speed: (lo, hi) range of the per-trial mean current speed, m/s.
  """

  jerlov: str
  kd: tuple[float, float, float, float]
  wavelengths_nm: tuple[float, float, float, float]
  current_speed: tuple[float, float]
  source: str


@dataclasses.dataclass(frozen=True)
class SceneConfig:
  """What a scene contains. Depths are NED z (positive down), metres.

  Fields past `ls_iterations` serve the scene families; their defaults keep `open_water` and `grasp`
  as they were. hull_floor_geoms: hull geoms paired with the floor (None: all of them).
  object_pairs: "all" object-object pairs, or "target" (target slot with each other slot only).
  gripper_floor: pair the finger pads and the gripper body with the floor.
  hull_proxy_radius: > 0 adds the hull proxy sphere, paired with statics that `hit` "vehicle".
  arm_start: the arm's initial pose, "home" (ARM_HOME, the side-grasp pose) or "stow" (ARM_STOW,
  out of the front camera's line of sight; the task scenes start there).
  """

  name: str
  vehicle: bool = True
  arm: bool = False
  floor_depth: float | None = None
  objects: tuple[ObjectSpec, ...] = ()
  vehicle_pos_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
  timestep: float = 0.002
  solver_iterations: int = 4
  ls_iterations: int = 6
  description: str = ""
  floor_rgba: tuple[float, float, float, float] = (0.55, 0.5, 0.4, 1.0)
  floor_half_size: float = 20.0
  statics: tuple[StaticGeom, ...] = ()
  landmarks: tuple[Landmark, ...] = ()
  boat: BoatSpec | None = None
  water: SceneWater | None = None
  hull_floor_geoms: tuple[str, ...] | None = None
  object_pairs: str = "all"
  gripper_floor: bool = False
  hull_proxy_radius: float = 0.0
  arm_start: str = "home"


def open_water() -> SceneConfig:
  """The bare vehicle, no arm, no floor, at rest at the origin."""
  return SceneConfig(name="open_water")


def grasp() -> SceneConfig:
  """Vehicle + arm + gripper just above the floor, a standing target between the open fingers."""
  x, _, z = HOME_GRASP_CENTER_FLU
  return SceneConfig(
    name="grasp",
    arm=True,
    floor_depth=-z + 0.075 + 0.001,
    objects=(ObjectSpec(name="target", kind="target", pos_ned=(x, 0.0, -z)),),
  )


# -- geometry helpers (NED in, MuJoCo NWU out) -----------------------------------------------------


def rot_ned(roll_deg: float = 0.0, pitch_deg: float = 0.0, yaw_deg: float = 0.0) -> np.ndarray:
  """(3, 3) rotation local FRD -> world NED, Fossen's zyx Euler angles in degrees."""
  r, p, y = np.radians([roll_deg, pitch_deg, yaw_deg])
  rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
  ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
  rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
  return rz @ ry @ rx


def _mat_to_quat(mat: np.ndarray) -> tuple[float, float, float, float]:
  q = np.zeros(4)
  mujoco.mju_mat2Quat(q, np.asarray(mat, dtype=np.float64).reshape(-1))
  return tuple(float(x) for x in q)


def _quat_ned_to_nwu(r_ned: np.ndarray) -> tuple[float, float, float, float]:
  # Both the world (NED -> NWU) and the local frame (FRD -> FLU) flip y and z.
  return _mat_to_quat(frames.F @ r_ned @ frames.F)


def _quat_z_to(axis_nwu: np.ndarray) -> tuple[float, float, float, float]:
  """The shortest rotation taking local z onto axis_nwu."""
  z = np.asarray(axis_nwu, dtype=np.float64)
  z = z / np.linalg.norm(z)
  ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
  x = np.cross(ref, z)
  x /= np.linalg.norm(x)
  y = np.cross(z, x)
  return _mat_to_quat(np.stack([x, y, z], axis=1))


def yaw_quat_nwu(yaw_deg: float) -> np.ndarray:
  """(4,) NWU quaternion of a body FLU frame with NED heading yaw_deg (clockwise from north, seen
  from above): a rotation of -yaw about the world's up axis."""
  h = -math.radians(yaw_deg) / 2.0
  return np.array([math.cos(h), 0.0, 0.0, math.sin(h)])


def _rgba(x: Sequence[float]) -> tuple[float, float, float, float]:
  v = tuple(float(c) for c in x)
  if len(v) != 4:
    raise ValueError(f"rgba must have 4 entries, got {x!r}")
  return v  # type: ignore[return-value]


def prim(
  name: str,
  type: str,
  size: Sequence[float],
  pos_ned: Sequence[float],
  rot: np.ndarray | None = None,
  rgba: Sequence[float] = (0.5, 0.5, 0.5, 1.0),
  hits: tuple[str, ...] = (),
  tag: str = "",
) -> StaticGeom:
  """A static primitive from NED inputs. rot: (3, 3) local FRD -> NED (default: aligned)."""
  if type not in GEOM_TYPES:
    raise ValueError(f"static geom {name}: type {type!r} is not one of {sorted(GEOM_TYPES)}")
  s = tuple(float(v) for v in size) + (0.0,) * (3 - len(size))
  return StaticGeom(
    name=name,
    type=type,
    size=s[:3],  # type: ignore[arg-type]
    pos=tuple(float(v) for v in frames.F @ np.asarray(pos_ned, dtype=np.float64)),  # type: ignore[arg-type]
    quat=_quat_ned_to_nwu(np.eye(3) if rot is None else rot),
    rgba=_rgba(rgba),
    hits=hits,
    tag=tag,
  )


def segment(
  name: str,
  type: str,
  radius: float,
  a_ned: Sequence[float],
  b_ned: Sequence[float],
  rgba: Sequence[float] = (0.5, 0.5, 0.5, 1.0),
  hits: tuple[str, ...] = (),
  tag: str = "",
) -> StaticGeom:
  """A capsule or cylinder from point a to point b (NED), like MJCF's fromto."""
  if type not in ("capsule", "cylinder"):
    raise ValueError(f"static segment {name}: type must be capsule or cylinder, got {type!r}")
  a = frames.F @ np.asarray(a_ned, dtype=np.float64)
  b = frames.F @ np.asarray(b_ned, dtype=np.float64)
  half = float(np.linalg.norm(b - a)) / 2.0
  if half <= 0:
    raise ValueError(f"static segment {name}: its end points coincide")
  return StaticGeom(
    name=name,
    type=type,
    size=(float(radius), half, 0.0),
    pos=tuple(float(v) for v in (a + b) / 2.0),  # type: ignore[arg-type]
    quat=_quat_z_to(b - a),
    rgba=_rgba(rgba),
    hits=hits,
    tag=tag,
  )


def _landmark(name: str, pos_ned: Sequence[float], radius: float = 0.0) -> Landmark:
  p = tuple(float(v) for v in pos_ned)
  return Landmark(name, p, float(radius))  # type: ignore[arg-type]


@dataclasses.dataclass(frozen=True)
class _Frame:
  """A local frame on the floor: origin NED, axes (forward, starboard, down) turned by rot."""

  origin: np.ndarray
  rot: np.ndarray

  @staticmethod
  def on_floor(
    center_ne: Sequence[float], floor_depth: float, yaw_deg: float = 0.0, roll_deg: float = 0.0
  ) -> _Frame:
    o = np.array([float(center_ne[0]), float(center_ne[1]), float(floor_depth)])
    return _Frame(o, rot_ned(roll_deg, 0.0, yaw_deg))

  def at(self, fwd: float, stbd: float, up: float) -> np.ndarray:
    """NED point of a local offset (forward, starboard, up), metres."""
    return self.origin + self.rot @ np.array([fwd, stbd, -up])


# -- scene data and builders -----------------------------------------------------------------------


@functools.cache
def scene_data() -> dict[str, Any]:
  """models/scenes/scenes.toml, parsed."""
  if not SCENES_TOML.exists():
    raise FileNotFoundError(f"scene data file {SCENES_TOML} is missing")
  with SCENES_TOML.open("rb") as f:
    return tomllib.load(f)


def _need(table: dict[str, Any], key: str, where: str) -> Any:
  if key not in table:
    raise KeyError(f"{SCENES_TOML.name}: [{where}] lacks {key!r}")
  return table[key]


def _scene_table(name: str) -> dict[str, Any]:
  scenes = scene_data().get("scenes", {})
  if name not in scenes:
    raise KeyError(f"{SCENES_TOML.name} has no [scenes.{name}]; known: {sorted(scenes)}")
  return scenes[name]


def scene_water(name: str) -> SceneWater:
  """The water of a family scene (Jerlov type with its Kd, current speed range, sources)."""
  w = _need(_scene_table(name), "water", f"scenes.{name}")
  jerlov = scene_data()["jerlov"]
  jt = str(_need(w, "jerlov", f"scenes.{name}.water"))
  if jt not in jerlov or jt == "wavelengths_nm":
    raise KeyError(f"scenes.{name}.water: unknown Jerlov type {jt!r}")
  lo, hi = (float(v) for v in _need(w, "current_speed", f"scenes.{name}.water"))
  if not 0.0 <= lo <= hi <= params.water().current_max_speed:
    raise ValueError(
      f"scenes.{name}.water.current_speed must satisfy 0 <= lo <= hi <= "
      f"{params.water().current_max_speed} (water.toml max_speed), got {[lo, hi]}"
    )
  return SceneWater(
    jerlov=jt,
    kd=tuple(float(v) for v in jerlov[jt]),  # type: ignore[arg-type]
    wavelengths_nm=tuple(float(v) for v in jerlov["wavelengths_nm"]),  # type: ignore[arg-type]
    current_speed=(lo, hi),
    source=str(w.get("source", "")),
  )


def _pool_walls(t: dict[str, Any], depth: float) -> list[StaticGeom]:
  """Four inward-facing planes: a convex pool is exactly the intersection of their half-spaces."""
  cn, ce = (float(v) for v in t["center_ne"])
  hl, hw = float(t["length"]) / 2.0, float(t["width"]) / 2.0
  out = []
  # (name, point on the wall NED, inward normal NED, half-length along the wall)
  for name, p, n, half in [
    ("wall_north", (cn + hl, ce), (-1.0, 0.0), hw),
    ("wall_south", (cn - hl, ce), (1.0, 0.0), hw),
    ("wall_east", (cn, ce + hw), (0.0, -1.0), hl),
    ("wall_west", (cn, ce - hw), (0.0, 1.0), hl),
  ]:
    z = frames.F @ np.array([n[0], n[1], 0.0])
    y = np.array([0.0, 0.0, 1.0])
    x = np.cross(y, z)
    pos = frames.F @ np.array([p[0], p[1], depth / 2.0])
    out.append(
      StaticGeom(
        name=name,
        type="plane",
        size=(half, depth / 2.0, 0.5),
        pos=tuple(float(v) for v in pos),  # type: ignore[arg-type]
        quat=_mat_to_quat(np.stack([x, y, z], axis=1)),
        rgba=_rgba(t["rgba"]),
        hits=("vehicle",),
      )
    )
  return out


def _charge_station(t: dict[str, Any], floor: float) -> tuple[list[StaticGeom], list[Landmark]]:
  """A docking platform with a rear frame and a yellow docking marker; the open front faces yaw."""
  yaw = float(t.get("yaw_deg", 0.0))
  f = _Frame.on_floor(t["center_ne"], floor, yaw)
  r = f.rot
  dark, metal = (0.2, 0.22, 0.25, 1.0), (0.6, 0.62, 0.65, 1.0)
  g = [
    prim("station_platform", "box", (0.6, 0.6, 0.1), f.at(0, 0, 0.1), r, dark, hits=("vehicle",)),
    prim(
      "station_post_port", "box", (0.05, 0.05, 0.6), f.at(-0.55, -0.55, 0.8), r, metal, ("vehicle",)
    ),
    prim(
      "station_post_stbd", "box", (0.05, 0.05, 0.6), f.at(-0.55, 0.55, 0.8), r, metal, ("vehicle",)
    ),
    prim(
      "station_top_bar", "box", (0.05, 0.6, 0.05), f.at(-0.55, 0.0, 1.4), r, metal, ("vehicle",)
    ),
    prim("station_marker", "box", (0.3, 0.3, 0.005), f.at(0, 0, 0.205), r, (0.95, 0.8, 0.05, 1.0)),
    prim(
      "station_marker_core",
      "box",
      (0.12, 0.12, 0.006),
      f.at(0, 0, 0.206),
      r,
      (0.05, 0.05, 0.05, 1.0),
    ),
    prim("station_light", "sphere", (0.06,), f.at(-0.49, 0.0, 1.4), None, (0.1, 0.95, 0.2, 1.0)),
  ]
  # The goal: hovering 0.5 m above the marker (a landed hull's CO would sit 0.13 m above it).
  lm = [
    _landmark("charge_station", f.at(0, 0, 0.2)),
    _landmark("charge_station_dock", f.at(0, 0, 0.7)),
  ]
  return g, lm


def _water_tower(t: dict[str, Any], floor: float) -> tuple[list[StaticGeom], list[Landmark]]:
  """A tall tank on four legs, standing on the floor."""
  f = _Frame.on_floor(t["center_ne"], floor)
  rad, h = float(t["tank_radius"]), float(t["tank_height"])
  leg_h, leg_r = float(t["leg_height"]), float(t["leg_radius"])
  grey, rust = (0.62, 0.62, 0.6, 1.0), (0.55, 0.3, 0.2, 1.0)
  g = [
    prim(
      "tower_tank",
      "cylinder",
      (rad, h / 2.0),
      f.at(0, 0, leg_h + h / 2.0),
      None,
      grey,
      ("vehicle",),
    ),
    prim("tower_dome", "ellipsoid", (rad, rad, 0.4 * rad), f.at(0, 0, leg_h + h), None, grey),
  ]
  c = 0.7 * rad
  corners = [(c, c), (c, -c), (-c, -c), (-c, c)]
  for i, (x, y) in enumerate(corners):
    g.append(
      segment(
        f"tower_leg{i}",
        "cylinder",
        leg_r,
        f.at(x, y, 0.0),
        f.at(x, y, leg_h + 0.2),
        rust,
        ("vehicle",),
      )
    )
  for i in range(2):  # cross braces, visual only
    (x0, y0), (x1, y1) = corners[i], corners[i + 2]
    g.append(
      segment(
        f"tower_brace{i}", "capsule", 0.05, f.at(x0, y0, 0.5), f.at(x1, y1, leg_h - 0.5), rust
      )
    )
  lm = [
    _landmark("water_tower", f.at(0, 0, leg_h + h / 2.0), rad),
    _landmark("water_tower_base", f.at(0, 0, 0), rad),
  ]
  return g, lm


def _pipelines(t: dict[str, Any], floor: float) -> tuple[list[StaticGeom], list[Landmark]]:
  """Geoms and landmarks of every pipeline a scene table lists."""
  geoms: list[StaticGeom] = []
  marks: list[Landmark] = []
  for p in t.get("pipelines", []):
    g, lm = _pipeline(p, floor)
    geoms += g
    marks += lm
  return geoms, marks


def _pipeline(t: dict[str, Any], floor: float) -> tuple[list[StaticGeom], list[Landmark]]:
  """A pipe lying on the floor along a polyline: capsule segments (their round ends make the bends),
  flanges at the ends and bends. The segments are the inspection target."""
  name, d = str(t["name"]), float(t["diameter"])
  pts = [np.array([float(p[0]), float(p[1]), floor - d / 2.0]) for p in t["points_ne"]]
  if len(pts) < 2:
    raise ValueError(f"pipeline {name} needs at least two points")
  rgba = t.get("rgba", (0.8, 0.5, 0.1, 1.0))
  g = [
    segment(f"{name}_seg{i}", "capsule", d / 2.0, a, b, rgba, ("vehicle",), "inspect")
    for i, (a, b) in enumerate(zip(pts[:-1], pts[1:], strict=True))
  ]
  for i, p in enumerate(pts):  # flanges: short fat cylinders along the incoming segment
    a, b = (pts[0], pts[1]) if i == 0 else (pts[i - 1], pts[i])
    u = (b - a) / np.linalg.norm(b - a)
    g.append(
      segment(
        f"{name}_flange{i}", "cylinder", 0.6 * d, p - 0.02 * u, p + 0.02 * u, (0.3, 0.3, 0.3, 1.0)
      )
    )
  lm = [_landmark(f"{name}_start", pts[0]), _landmark(f"{name}_end", pts[-1])]
  return g, lm


def _basket(t: dict[str, Any], floor: float) -> tuple[list[StaticGeom], list[Landmark]]:
  """A square basket on the floor: four rim capsules (capsule-cylinder pairs with the target; MJX
  has no box-cylinder collision) around a drawn bottom plate. Its bottom is the floor plane itself
  (a plane geom is infinite in collision, so it cannot be a local bottom)."""
  f = _Frame.on_floor(t["center_ne"], floor)
  a, rr = float(t["inner_half"]), float(t["rim_radius"])
  rgba = t.get("rgba", (0.55, 0.35, 0.15, 1.0))
  e = a + rr  # rim centre lines; the capsules' round ends overlap at the corners
  rims = [((e, -e), (e, e)), ((-e, -e), (-e, e)), ((-e, e), (e, e)), ((-e, -e), (e, -e))]
  g = [
    segment(
      f"basket_rim{i}", "capsule", rr, f.at(p[0], p[1], rr), f.at(q[0], q[1], rr), rgba, ("target",)
    )
    for i, (p, q) in enumerate(rims)
  ]
  g.append(
    prim("basket_bottom", "box", (e, e, 0.002), f.at(0, 0, 0.002), None, (0.35, 0.22, 0.1, 1.0))
  )
  # Destination: the basket centre 5 cm above the floor; anything resting inside lies within 0.29 m.
  return g, [_landmark("basket", f.at(0, 0, 0.05))]


def _rocks(rows: Iterable[dict[str, Any]], floor: float) -> list[StaticGeom]:
  out = []
  for i, r in enumerate(rows):
    a = [float(v) for v in r["semi_axes"]]
    f = _Frame.on_floor(r["center_ne"], floor, yaw_deg=37.0 * i)
    out.append(
      prim(f"rock{i}", "ellipsoid", a, f.at(0, 0, 0.2 * a[2]), f.rot, (0.42, 0.4, 0.36, 1.0))
    )
  return out


def _factory_statics(t: dict[str, Any], floor: float) -> list[StaticGeom]:
  out = []
  for i, tank in enumerate(t.get("tanks", [])):
    f = _Frame.on_floor(tank["center_ne"], floor)
    h = float(tank["height"])
    out.append(
      prim(
        f"tank{i}",
        "cylinder",
        (float(tank["radius"]), h / 2.0),
        f.at(0, 0, h / 2.0),
        None,
        (0.75, 0.75, 0.7, 1.0),
      )
    )
  m = t["machine"]
  sn, se, sh = (float(v) for v in m["size"])
  f = _Frame.on_floor(m["center_ne"], floor)
  out.append(
    prim(
      "machine", "box", (sn / 2, se / 2, sh / 2), f.at(0, 0, sh / 2), None, (0.2, 0.35, 0.55, 1.0)
    )
  )
  out.append(
    prim(
      "machine_panel",
      "box",
      (0.02, 0.4, 0.3),
      f.at(-sn / 2, 0, sh * 0.6),
      None,
      (0.9, 0.9, 0.2, 1.0),
    )
  )
  rack = t["pipe_rack"]
  a = np.array([*map(float, rack["start_ne"]), floor])
  b = np.array([*map(float, rack["end_ne"]), floor])
  h, pr = float(rack["height"]), float(rack["pipe_radius"])
  up = np.array([0.0, 0.0, -1.0])
  side = np.cross(up, (b - a) / np.linalg.norm(b - a)) * 0.3
  for i, s in enumerate((side, -side)):
    out.append(
      segment(f"rack_pipe{i}", "capsule", pr, a + s + up * h, b + s + up * h, (0.7, 0.3, 0.1, 1.0))
    )
  for i, p in enumerate((a, b)):
    out.append(
      prim(
        f"rack_post{i}", "box", (0.08, 0.45, h / 2), p + up * (h / 2), None, (0.4, 0.4, 0.42, 1.0)
      )
    )
  return out


def _ancient_wreck(t: dict[str, Any], floor: float) -> tuple[list[StaticGeom], list[Landmark]]:
  """A wooden hull as an ellipsoid mound, heeled and 40 % buried; broken mast, ribs, amphorae."""
  length, beam, height = float(t["length"]), float(t["beam"]), float(t["height"])
  f = _Frame.on_floor(t["center_ne"], floor, float(t["heading_deg"]), float(t.get("heel_deg", 0.0)))
  wood, dark = (0.45, 0.32, 0.2, 1.0), (0.3, 0.2, 0.12, 1.0)
  g = [
    prim(
      "wreck_hull",
      "ellipsoid",
      (length / 2, beam / 2, height / 2),
      f.at(0, 0, 0.3),
      f.rot,
      wood,
      ("vehicle",),
      "scan",
    )
  ]
  top = 0.3 + height / 2
  g.append(
    segment(
      "wreck_mast",
      "cylinder",
      0.12,
      f.at(1.0, 0.0, top - 0.3),
      f.at(3.0, 1.6, top + 2.6),
      dark,
      ("vehicle",),
    )
  )
  for i, x in enumerate(np.linspace(-0.3, 0.3, 4) * length):  # ribs standing out of the mound
    half_w = beam / 2 * math.sqrt(max(0.0, 1 - (2 * x / length) ** 2))
    for s, side in ((1, "s"), (-1, "p")):
      g.append(
        segment(
          f"wreck_rib{i}{side}",
          "capsule",
          0.06,
          f.at(x, s * 0.8 * half_w, top - 0.4),
          f.at(x, s * 1.05 * half_w, top + 0.5),
          dark,
        )
      )
  for i in range(5):  # amphorae spilled on the starboard side
    ang = 0.7 * i
    p = f.at(-3.0 + 1.3 * i, beam / 2 + 0.6 + 0.3 * math.sin(3 * i), 0.14)
    g.append(
      prim(
        f"amphora{i}",
        "ellipsoid",
        (0.14, 0.14, 0.3),
        p,
        f.rot @ rot_ned(90.0, 0.0, math.degrees(ang)),
        (0.72, 0.42, 0.28, 1.0),
      )
    )
  return g, [_landmark("wreck", f.at(0, 0, top), beam / 2)]


def _modern_wreck(t: dict[str, Any], floor: float) -> tuple[list[StaticGeom], list[Landmark]]:
  """A steel coaster: box hull with a 45-deg bow wedge, listing; superstructure, funnel, mast."""
  length, beam, height = float(t["length"]), float(t["beam"]), float(t["height"])
  f = _Frame.on_floor(t["center_ne"], floor, float(t["heading_deg"]), float(t.get("list_deg", 0.0)))
  hull, white, black = (0.35, 0.12, 0.1, 1.0), (0.85, 0.85, 0.82, 1.0), (0.1, 0.1, 0.1, 1.0)
  zc = height / 2 - 0.2  # sunk 0.2 m into the sediment
  w = beam / (2 * math.sqrt(2.0))
  g = [
    prim(
      "wreck_hull",
      "box",
      (length / 2, beam / 2, height / 2),
      f.at(0, 0, zc),
      f.rot,
      hull,
      ("vehicle",),
      "scan",
    ),
    prim(
      "wreck_bow",
      "box",
      (w, w, height / 2),
      f.at(length / 2, 0, zc),
      f.rot @ rot_ned(0, 0, 45.0),
      hull,
      ("vehicle",),
      "scan",
    ),
    prim(
      "wreck_superstructure",
      "box",
      (2.0, 0.8 * beam / 2, 1.2),
      f.at(-length / 2 + 3.0, 0, zc + height / 2 + 1.2),
      f.rot,
      white,
      ("vehicle",),
    ),
    segment(
      "wreck_funnel",
      "cylinder",
      0.6,
      f.at(-length / 2 + 2.5, 0, zc + height / 2 + 2.4),
      f.at(-length / 2 + 2.5, 0, zc + height / 2 + 4.0),
      black,
      ("vehicle",),
    ),
    segment(
      "wreck_mast",
      "capsule",
      0.08,
      f.at(length / 4, 0, zc + height / 2),
      f.at(length / 4, 0, zc + height / 2 + 4.0),
      white,
    ),
    prim(
      "wreck_hatch0",
      "box",
      (1.0, 0.8, 0.15),
      f.at(1.0, 0, zc + height / 2 + 0.15),
      f.rot,
      (0.25, 0.25, 0.25, 1.0),
    ),
    prim(
      "wreck_hatch1",
      "box",
      (1.0, 0.8, 0.15),
      f.at(4.0, 0, zc + height / 2 + 0.15),
      f.rot,
      (0.25, 0.25, 0.25, 1.0),
    ),
  ]
  return g, [_landmark("wreck", f.at(0, 0, zc + height / 2), beam / 2)]


def _family(name: str, **kw: Any) -> SceneConfig:
  """Settings common to the family scenes: the full platform, reduced floor pairs, the water."""
  t = _scene_table(name)
  floor = float(_need(t, "floor_depth", f"scenes.{name}"))
  base = dict(
    name=name,
    arm=True,
    floor_depth=floor,
    description=str(t.get("description", "")),
    floor_rgba=_rgba(t.get("floor_rgba", (0.55, 0.5, 0.4, 1.0))),
    floor_half_size=60.0,
    water=scene_water(name),
    hull_floor_geoms=FAMILY_HULL_FLOOR_GEOMS,
    object_pairs="target",
    vehicle_pos_ned=(0.0, 0.0, max(0.5, floor - 1.5)),
    arm_start="stow",
  )
  base.update(kw)
  return SceneConfig(**base)


def _grasp_slots(floor: float) -> tuple[ObjectSpec, ...]:
  """The target slot (compiled as a standing red target in front of the origin) and two parked
  distractor slots. All slots compile as the `target` kind, whose CoG is off the body origin, so no
  inertial shortcut gets baked into the model that another kind would break."""
  h = params.free_object("target").shape["length"] / 2.0
  slots = [ObjectSpec(name=TARGET_SLOT, kind="target", pos_ned=(1.0, 0.0, floor - h), color="red")]
  slots += [
    ObjectSpec(name=n, kind="target", color=c, active=False)
    for n, c in zip(DISTRACTOR_SLOTS, ("blue", "yellow"), strict=True)
  ]
  return tuple(slots)


def pool() -> SceneConfig:
  """Test pool: four walls (planes), a charge station, a U-shaped pipeline on the floor."""
  t = _scene_table("pool")
  floor = float(t["floor_depth"])
  statics = _pool_walls(t["walls"], floor)
  st, lm = _charge_station(t["charge_station"], floor)
  statics += st
  g, l2 = _pipelines(t, floor)
  statics += g
  lm += l2
  half = max(float(t["walls"]["length"]), float(t["walls"]["width"])) / 2.0
  return _family(
    "pool",
    statics=tuple(statics),
    landmarks=tuple(lm),
    hull_proxy_radius=HULL_PROXY_RADIUS,
    floor_half_size=half,
  )


def sea() -> SceneConfig:
  """Open sea floor: a water tower, a pipeline with a bend, a boat at the surface (mocap)."""
  t = _scene_table("sea")
  floor = float(t["floor_depth"])
  statics, lm = _water_tower(t["water_tower"], floor)
  g, l2 = _pipelines(t, floor)
  statics += g
  lm += l2
  b = t["boat"]
  boat = BoatSpec(
    center_ne=tuple(float(v) for v in b["center_ne"]),
    length=float(b["length"]),  # type: ignore[arg-type]
    beam=float(b["beam"]),
    draft=float(b["draft"]),
  )
  return _family(
    "sea",
    statics=tuple(statics),
    landmarks=tuple(lm),
    boat=boat,
    hull_proxy_radius=HULL_PROXY_RADIUS,
  )


def shallow() -> SceneConfig:
  """Shallow sandy coast: rocks, the grasp slots, the transfer basket (its rims stop the target)."""
  t = _scene_table("shallow")
  floor = float(t["floor_depth"])
  statics, lm = _basket(t["basket"], floor)
  statics += _rocks(t.get("rocks", []), floor)
  return _family(
    "shallow",
    statics=tuple(statics),
    landmarks=tuple(lm),
    objects=_grasp_slots(floor),
    gripper_floor=True,
  )


def factory() -> SceneConfig:
  """Flooded industrial hall: tanks, a machine block, a pipe rack (all visual), the grasp slots."""
  t = _scene_table("factory")
  floor = float(t["floor_depth"])
  return _family(
    "factory",
    statics=tuple(_factory_statics(t, floor)),
    objects=_grasp_slots(floor),
    gripper_floor=True,
  )


def ancient_wreck() -> SceneConfig:
  """An ancient wreck mound on a sandy floor; the scan target is its hull ellipsoid."""
  t = _scene_table("ancient_wreck")
  g, lm = _ancient_wreck(t["wreck"], float(t["floor_depth"]))
  return _family(
    "ancient_wreck", statics=tuple(g), landmarks=tuple(lm), hull_proxy_radius=HULL_PROXY_RADIUS
  )


def modern_wreck() -> SceneConfig:
  """A modern steel wreck; the scan target is its hull box with the bow wedge."""
  t = _scene_table("modern_wreck")
  g, lm = _modern_wreck(t["wreck"], float(t["floor_depth"]))
  return _family(
    "modern_wreck", statics=tuple(g), landmarks=tuple(lm), hull_proxy_radius=HULL_PROXY_RADIUS
  )


# Scene families of the paper's suite: one compiled model each, shared by all tasks of the scene.
FAMILIES: dict[str, Callable[[], SceneConfig]] = {
  "pool": pool,
  "sea": sea,
  "shallow": shallow,
  "factory": factory,
  "ancient_wreck": ancient_wreck,
  "modern_wreck": modern_wreck,
}
SCENES: dict[str, Callable[[], SceneConfig]] = {
  "open_water": open_water,
  "grasp": grasp,
  **FAMILIES,
}


def get_scene(name: str) -> SceneConfig:
  if name not in SCENES:
    raise KeyError(f"unknown scene {name!r}; known: {sorted(SCENES)}")
  return SCENES[name]()


def scene_family(name: str) -> SceneConfig:
  """The SceneConfig of a scene family (the union of what its tasks need)."""
  if name not in FAMILIES:
    raise KeyError(f"unknown scene family {name!r}; known: {sorted(FAMILIES)}")
  return FAMILIES[name]()


# -- compiled scenes -------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class CompiledScene:
  """A compiled scene: the MuJoCo model plus the bodies in water and their parameters (FRD).

  object_geoms: geom id of each object slot (order of config.objects). landmarks: name -> (3,) NED
  point. boat_mocap: mocap index of the boat (-1 without one).
  """

  config: SceneConfig
  mj_model: mujoco.MjModel
  hydro_bodies: tuple[params.HydroBody, ...]
  hydro_body_names: tuple[str, ...]
  washed: tuple[bool, ...]
  vehicle_body: int  # -1 without a vehicle
  object_bodies: tuple[int, ...]
  home_qpos: np.ndarray  # (nq,) initial configuration (arm at ARM_HOME or ARM_STOW: arm_start)
  home_ctrl: np.ndarray  # (nu,) actuator targets that hold it
  object_geoms: tuple[int, ...] = ()
  landmarks: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
  boat_mocap: int = -1

  def body_id(self, name: str) -> int:
    i = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, name)
    if i < 0:
      raise KeyError(f"no body {name!r} in scene {self.config.name}")
    return i

  def slot_index(self, name: str) -> int:
    names = [o.name for o in self.config.objects]
    if name not in names:
      raise KeyError(f"scene {self.config.name} has no object slot {name!r}; slots: {names}")
    return names.index(name)


def _set_inertial(body, hb: params.HydroBody) -> None:
  """Writes mass, CoG and inertia from the parameter data (FRD) into a spec body (FLU)."""
  inertia = frames.mat3_frd_to_flu(hb.inertia_cg)
  if not np.allclose(inertia, np.diag(np.diag(inertia))):
    raise ValueError(f"{hb.name}: inertia_cg must be diagonal in the body frame")
  body.explicitinertial = True
  body.mass = hb.mass
  body.ipos = frames.F @ hb.r_g
  body.iquat = [1.0, 0.0, 0.0, 0.0]
  body.inertia = np.diag(inertia)
  body.fullinertia = np.full(6, np.nan)


def _axis_quat(axis: str) -> np.ndarray:
  if axis == "z":
    return np.array([1.0, 0.0, 0.0, 0.0])
  if axis == "x":  # rotate body z onto world x: +90 deg about y
    return np.array([math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0])
  if axis == "y":
    return np.array([math.cos(math.pi / 4), -math.sin(math.pi / 4), 0.0, 0.0])
  raise ValueError(f"object axis must be 'x', 'y' or 'z', got {axis!r}")


def object_quat(o: ObjectSpec) -> np.ndarray:
  """(4,) NWU quaternion of an object: its axis, then turned by yaw_deg about the vertical."""
  q = _axis_quat(o.axis)
  if o.yaw_deg == 0.0:
    return q
  out = np.zeros(4)
  mujoco.mju_mulQuat(out, yaw_quat_nwu(o.yaw_deg), q)
  return out


def park_position_ned(slot_index: int, floor_depth: float, o: ObjectSpec) -> np.ndarray:
  """(3,) NED: where an unused slot rests, far away on the floor, lying along north."""
  floor = float(floor_depth)
  hb = params.free_object(o.kind, length=o.length, diameter=o.diameter, mass=o.mass)
  return np.array(
    [PARK_NE[0], PARK_NE[1] + PARK_SPACING * slot_index, floor - hb.shape["diameter"] / 2.0]
  )


def _parked(o: ObjectSpec, i: int, floor: float | None) -> ObjectSpec:
  if o.active:
    return o
  if floor is None:
    raise ValueError(f"object {o.name}: an inactive slot needs a floor to rest on")
  pos = park_position_ned(i, float(floor), o)
  return dataclasses.replace(o, pos_ned=tuple(float(v) for v in pos), axis="x", yaw_deg=0.0)


def _object_rgba(o: ObjectSpec) -> tuple[float, float, float, float]:
  if o.color not in COLORS:
    raise ValueError(f"object {o.name}: unknown colour {o.color!r}; known: {sorted(COLORS)}")
  r, g, b, a = COLORS[o.color]
  return (r, g, b, a if o.active else 0.0)


def _inactive_hydro(hb: params.HydroBody) -> params.HydroBody:
  """A parked slot leaves the water model: no buoyancy, damping or added mass (it just rests)."""
  z6 = np.zeros((6, 6))
  return dataclasses.replace(
    hb,
    volume=0.0,
    added_mass=z6,
    linear_damping=z6,
    quadratic_damping=np.zeros(6),
    sources={**hb.sources, "slot": "inactive: parked out of the water model"},
  )


def _slot_hydro(o: ObjectSpec) -> params.HydroBody:
  hb = params.free_object(o.kind, length=o.length, diameter=o.diameter, mass=o.mass, name=o.name)
  return hb if o.active else _inactive_hydro(hb)


def arm_link_bodies(mj_model: mujoco.MjModel) -> list[tuple[str, params.HydroBody]]:
  """Simplified hydrodynamics of the arm and gripper links: a cylinder per link (alpha5.toml).

  Buoyancy acts at each link's cylinder centre (alpha5.toml `center`), drag and added mass at the
  link origin.
  """
  data = params._load("alpha5")
  coeffs = {k: float(v) for k, v in params._load("objects")["coefficients"].items()}
  w = params.water()
  out = []
  for name, link in data["links"].items():
    bid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, name)
    if bid < 0:
      raise KeyError(f"alpha5.toml names link {name!r}, which the arm model lacks")
    added, lin, quad = params.cylinder_hydrodynamics(
      float(link["length"]), float(link["diameter"]), coeffs, w.density
    )
    perm = {"z": [0, 1, 2], "x": [2, 1, 0], "y": [0, 2, 1]}[link.get("axis", "z")]
    p6 = perm + [p + 3 for p in perm]
    added, lin, quad = added[np.ix_(p6, p6)], lin[np.ix_(p6, p6)], quad[p6]
    ipos_frd = frames.F @ mj_model.body_ipos[bid]
    center_frd = frames.F @ np.asarray(
      link.get("center", mj_model.body_ipos[bid]), dtype=np.float64
    )
    out.append(
      (
        name,
        params.HydroBody(
          name=name,
          mass=float(mj_model.body_mass[bid]),
          volume=float(link["volume"]),
          r_g=ipos_frd,
          r_b=center_frd,
          inertia_cg=np.diag(mj_model.body_inertia[bid]),  # principal moments (MJCF)
          added_mass=added,
          linear_damping=lin,
          quadratic_damping=quad,
          sources={"link": "models/params/alpha5.toml", "drag": "cylinder per link (objects.toml)"},
          shape={
            "type": "cylinder",
            "length": float(link["length"]),
            "diameter": float(link["diameter"]),
          },
        ),
      )
    )
  return out


def _apply_arm_masses(spec: mujoco.MjSpec) -> None:
  for name, link in params._load("alpha5")["links"].items():
    body = spec.body(name)
    if body is None:
      raise KeyError(f"alpha5.toml names link {name!r}, which the arm model lacks")
    body.mass = float(link["mass"])


def trimmed_vehicle(
  model: mujoco.MjModel, arm_links: list[tuple[str, params.HydroBody]], home_qpos: np.ndarray
) -> params.HydroBody:
  """The vehicle with massless trim foam for the arm, placed as a pilot would trim it.

  Volume: the whole robot keeps the bare vehicle's net buoyancy. Placement: at the foam's height
  (bluerov2_heavy.toml `foam_r_b`), shifted in x and y so that with the arm at home the robot floats
  level (weight and buoyancy moments about CO cancel). A derived quantity, not a measured one.
  """
  v = params.vehicle()
  w = params.water()
  deficit = sum(b.mass - w.density * b.volume for _, b in arm_links) / w.density  # m^3
  if deficit <= 0:
    return v
  data = mujoco.MjData(model)
  data.qpos[:] = home_qpos
  mujoco.mj_kinematics(model, data)
  vb = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "vehicle")
  rot, origin = data.xmat[vb].reshape(3, 3), data.xpos[vb]

  def in_vehicle_frd(body: int, local_flu: np.ndarray) -> np.ndarray:
    world = data.xpos[body] + data.xmat[body].reshape(3, 3) @ local_flu
    return frames.F @ (rot.T @ (world - origin))

  # Moment balance in x and y (FRD): rho V_f r_f + sum rho V_i r_b,i = sum m_i r_g,i (vehicle
  # included).
  moment_w = v.mass * v.r_g[:2]
  moment_b = w.density * v.volume * v.r_b[:2]
  for name, b in arm_links:
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    moment_w = moment_w + b.mass * in_vehicle_frd(bid, frames.F @ b.r_g)[:2]
    moment_b = moment_b + w.density * b.volume * in_vehicle_frd(bid, frames.F @ b.r_b)[:2]
  r_foam = params.vehicle_trim_foam_r_b().copy()
  r_foam[:2] = (moment_w - moment_b) / (w.density * deficit)
  vol = v.volume + deficit
  r_b = (v.volume * v.r_b + deficit * r_foam) / vol
  src = dict(v.sources)
  src["volume"] = v.sources["buoyancy_force"] + " + trim foam (derived: keeps the net buoyancy)"
  src["r_b"] = (
    v.sources["r_b"] + " + trim foam placed to float level with the arm at home (derived)"
  )
  return dataclasses.replace(
    v,
    volume=vol,
    r_b=r_b,
    sources=src,
    name=v.name + "+arm_trim",
    shape={**v.shape, "trim_foam_volume": deficit, "trim_foam_r_b": r_foam.tolist()},
  )


_log = logging.getLogger(__name__)


def _mujoco_warning(msg: str) -> None:
  # Attached parts keep their own names (no prefix), which MuJoCo warns may hamper saving as XML;
  # every other MuJoCo warning goes to the log instead of a MUJOCO_LOG.TXT in the working folder.
  if "empty prefix" not in msg:
    _log.warning("mujoco: %s", msg)


def build(config: SceneConfig) -> CompiledScene:
  """Assembles and compiles a scene."""
  prev = mujoco.get_mju_user_warning()
  mujoco.set_mju_user_warning(_mujoco_warning)
  try:
    return _build(config)
  finally:
    mujoco.set_mju_user_warning(prev)


def _add_boat(spec: mujoco.MjSpec, b: BoatSpec) -> None:
  """The boat: a mocap body at the waterline (NWU z = 0), visual geoms only."""
  body = spec.worldbody.add_body(
    name=b.name, mocap=True, pos=[b.center_ne[0], -b.center_ne[1], 0.0]
  )
  hh = 0.35  # hull half-height
  zc = hh - b.draft
  box = mujoco.mjtGeom.mjGEOM_BOX
  hull_half = (b.length - b.beam / 2.0) / 2.0
  w = b.beam / (2.0 * math.sqrt(2.0))
  white, grey = [0.92, 0.92, 0.9, 1.0], [0.6, 0.62, 0.66, 1.0]
  body.add_geom(
    name=f"{b.name}_hull",
    type=box,
    size=[hull_half, b.beam / 2.0, hh],
    pos=[-b.beam / 4.0, 0.0, zc],
    rgba=white,
    contype=0,
    conaffinity=0,
  )
  body.add_geom(
    name=f"{b.name}_bow",
    type=box,
    size=[w, w, hh],
    pos=[b.length / 2.0 - b.beam / 2.0, 0.0, zc],
    quat=yaw_quat_nwu(45.0),
    rgba=white,
    contype=0,
    conaffinity=0,
  )
  body.add_geom(
    name=f"{b.name}_cabin",
    type=box,
    size=[0.2 * b.length, 0.35 * b.beam, 0.4],
    pos=[-0.1 * b.length, 0.0, zc + hh + 0.4],
    rgba=grey,
    contype=0,
    conaffinity=0,
  )


def _check_pair(model_types: dict[str, str], g1: str, g2: str) -> None:
  t1, t2 = model_types[g1], model_types[g2]
  if frozenset((t1, t2)) not in _MJX_PAIRS:
    raise ValueError(f"contact pair {g1} ({t1}) - {g2} ({t2}): MJX has no {t1}-{t2} collision")


def _build(config: SceneConfig) -> CompiledScene:
  w = params.water()
  spec = mujoco.MjSpec()
  spec.modelname = config.name
  opt = spec.option
  opt.timestep = config.timestep
  opt.gravity = np.array([0.0, 0.0, -w.gravity])
  opt.density = 0.0  # MuJoCo's own fluid model is off: hydro.py owns the water
  opt.viscosity = 0.0
  opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
  opt.jacobian = mujoco.mjtJacobian.mjJAC_DENSE
  opt.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
  opt.iterations = config.solver_iterations
  opt.ls_iterations = config.ls_iterations
  if config.object_pairs not in ("all", "target"):
    raise ValueError(f"object_pairs must be 'all' or 'target', got {config.object_pairs!r}")
  types: dict[str, str] = {}  # geom name -> primitive type, for the pair check

  hull_geoms: list[str] = []
  if config.vehicle:
    hull = mujoco.MjSpec.from_file(str(HULL_XML))
    frame = spec.worldbody.add_frame(pos=frames.F @ np.asarray(config.vehicle_pos_ned))
    vbody = frame.attach_body(hull.body("vehicle"), "", "")
    vbody.add_freejoint(name="vehicle_root")
    _set_inertial(vbody, params.vehicle())  # trim foam (arm scenes) adds volume, not mass
    hull_geoms = [g.name for g in vbody.geoms if g.name.startswith("hull_")]
    types.update(
      {
        g.name: "box" if g.type == mujoco.mjtGeom.mjGEOM_BOX else "capsule"
        for g in vbody.geoms
        if g.name.startswith("hull_")
      }
    )
    if config.hull_proxy_radius > 0:
      vbody.add_geom(
        name=HULL_PROXY,
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[config.hull_proxy_radius, 0, 0],
        group=3,
        rgba=[0.9, 0.3, 0.3, 0.15],
        contype=0,
        conaffinity=0,
        mass=0.0,
      )
      types[HULL_PROXY] = "sphere"
    if config.arm:
      arm = mujoco.MjSpec.from_file(str(ARM_XML))
      site = vbody.find_child("arm_mount") if hasattr(vbody, "find_child") else None
      mount = spec.site("arm_mount") if site is None else site
      mount.attach_body(arm.body("alpha_base"), ARM_PREFIX, "")
      _apply_arm_masses(spec)
      types.update({n: "capsule" for n in GRIPPER_FLOOR_GEOMS})
  elif config.arm:
    raise ValueError("an arm needs a vehicle")

  if config.floor_depth is not None:
    hs = config.floor_half_size
    spec.worldbody.add_geom(
      name="floor",
      type=mujoco.mjtGeom.mjGEOM_PLANE,
      size=[hs, hs, 0.1],
      pos=[0.0, 0.0, -config.floor_depth],
      rgba=list(config.floor_rgba),
      contype=0,
      conaffinity=0,
    )
    types["floor"] = "plane"

  names = {g.name for g in config.statics}
  if len(names) != len(config.statics):
    raise ValueError(f"scene {config.name}: static geom names must be unique")
  for g in config.statics:
    if g.type not in GEOM_TYPES:
      raise ValueError(f"static geom {g.name}: type {g.type!r} is not one of {sorted(GEOM_TYPES)}")
    spec.worldbody.add_geom(
      name=g.name,
      type=GEOM_TYPES[g.type],
      size=list(g.size),
      pos=list(g.pos),
      quat=list(g.quat),
      rgba=list(g.rgba),
      contype=0,
      conaffinity=0,
    )
    types[g.name] = g.type
  for lm in config.landmarks:
    spec.worldbody.add_site(
      name=lm.name, pos=frames.F @ np.asarray(lm.pos_ned), size=[0.05, 0, 0], group=4
    )
  if config.boat is not None:
    _add_boat(spec, config.boat)

  objects: list[params.HydroBody] = []
  objs = [_parked(o, i, config.floor_depth) for i, o in enumerate(config.objects)]
  for o in objs:
    hb = params.free_object(o.kind, length=o.length, diameter=o.diameter, mass=o.mass, name=o.name)
    body = spec.worldbody.add_body(
      name=o.name, pos=frames.F @ np.asarray(o.pos_ned), quat=object_quat(o)
    )
    body.add_freejoint(name=f"{o.name}_root")
    _set_inertial(body, hb)
    body.add_geom(
      name=f"{o.name}_geom",
      type=mujoco.mjtGeom.mjGEOM_CYLINDER,
      size=[hb.shape["diameter"] / 2.0, hb.shape["length"] / 2.0, 0.0],
      rgba=_object_rgba(o),
      contype=0,
      conaffinity=0,
      mass=0.0,
    )
    types[f"{o.name}_geom"] = "cylinder"
    objects.append(hb if o.active else _inactive_hydro(hb))

  # Explicit contact pairs only: the ones that matter for the tasks.
  obj_geoms = [f"{o.name}_geom" for o in config.objects]
  pairs: list[tuple[str, str]] = []
  if config.floor_depth is not None:
    floor_hull = hull_geoms if config.hull_floor_geoms is None else list(config.hull_floor_geoms)
    pairs += [("floor", g) for g in floor_hull + obj_geoms]
    if config.gripper_floor and config.arm:
      pairs += [("floor", g) for g in GRIPPER_FLOOR_GEOMS]
  if config.arm:
    pairs += [(p, g) for p in FINGER_PADS for g in obj_geoms]
  if config.object_pairs == "all":
    pairs += [(a, b) for i, a in enumerate(obj_geoms) for b in obj_geoms[i + 1 :]]
  else:
    pairs += [(obj_geoms[0], b) for b in obj_geoms[1:]]
  for g in config.statics:
    if "vehicle" in g.hits and config.hull_proxy_radius > 0 and config.vehicle:
      pairs.append((HULL_PROXY, g.name))
    if "target" in g.hits and obj_geoms:
      pairs.append((obj_geoms[0], g.name))
  for g1, g2 in pairs:
    _check_pair(types, g1, g2)
    pad = g1 in FINGER_PADS
    on_floor = g1 == "floor" and g2 in obj_geoms
    spec.add_pair(
      geomname1=g1,
      geomname2=g2,
      condim=PAD_CONDIM if pad else (FLOOR_OBJECT_CONDIM if on_floor else 3),
      friction=list(PAD_FRICTION)
      if pad
      else (list(FLOOR_OBJECT_FRICTION) if on_floor else [0.8, 0.8, 0.005, 0.0001, 0.0001]),
      solref=PAD_SOLREF if pad else [0.02, 1.0],
      solimp=PAD_SOLIMP if pad else [0.9, 0.95, 0.001, 0.5, 2.0],
    )

  with warnings.catch_warnings():
    # Attached parts keep their own names (no prefix); MuJoCo warns that this may hamper saving.
    warnings.filterwarnings("ignore", message="Attaching a spec with an empty prefix")
    model = spec.compile()
  for o in config.objects:  # a bounding sphere for any object a task may put in the slot
    model.geom_rbound[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{o.name}_geom")] = (
      SLOT_RBOUND
    )
  home_qpos = model.qpos0.copy()
  home_ctrl = np.zeros(model.nu)
  if config.arm_start not in ("home", "stow"):
    raise ValueError(f"arm_start must be 'home' or 'stow', got {config.arm_start!r}")
  if config.arm:
    for jname, val in (ARM_HOME if config.arm_start == "home" else ARM_STOW).items():
      j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, jname)
      home_qpos[model.jnt_qposadr[j]] = val
      a = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, jname)
      if a >= 0:
        home_ctrl[a] = val

  hydro: list[params.HydroBody] = []
  names_h: list[str] = []
  washed: list[bool] = []
  vehicle_body = -1
  if config.vehicle:
    arm_links = arm_link_bodies(model) if config.arm else []
    vhb = trimmed_vehicle(model, arm_links, home_qpos) if config.arm else params.vehicle()
    vehicle_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "vehicle")
    hydro.append(vhb)
    names_h.append("vehicle")
    washed.append(False)
    for n, b in arm_links:
      hydro.append(b)
      names_h.append(n)
      washed.append(False)
  object_bodies = []
  for o, hb in zip(config.objects, objects, strict=True):
    hydro.append(hb)
    names_h.append(o.name)
    washed.append(True)
    object_bodies.append(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, o.name))
  object_geoms = tuple(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in obj_geoms)
  boat_mocap = -1
  if config.boat is not None:
    boat_mocap = int(
      model.body_mocapid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, config.boat.name)]
    )

  return CompiledScene(
    config=config,
    home_qpos=home_qpos,
    home_ctrl=home_ctrl,
    mj_model=model,
    hydro_bodies=tuple(hydro),
    hydro_body_names=tuple(names_h),
    washed=tuple(washed),
    vehicle_body=vehicle_body,
    object_bodies=tuple(object_bodies),
    object_geoms=object_geoms,
    landmarks={lm.name: np.asarray(lm.pos_ned, dtype=np.float64) for lm in config.landmarks},
    boat_mocap=boat_mocap,
  )


# -- per-task variation without recompiling --------------------------------------------------------

# Model fields a task may change (all pytree leaves of mjx.Model, never static metadata).
VARIED_MODEL_FIELDS = (
  "geom_size",
  "geom_aabb",
  "geom_rgba",
  "body_mass",
  "body_inertia",
  "body_ipos",
  "body_subtreemass",
  "body_invweight0",
  "dof_invweight0",
  "dof_M0",
)


def _slot_variations(
  sc: CompiledScene, objects: Iterable[ObjectSpec]
) -> list[tuple[int, ObjectSpec]]:
  out = []
  seen = set()
  for o in objects:
    i = sc.slot_index(o.name)
    if o.name in seen:
      raise ValueError(f"object slot {o.name!r} is varied twice")
    seen.add(o.name)
    out.append((i, _parked(o, i, sc.config.floor_depth)))
  return out


def vary_mj_model(sc: CompiledScene, objects: Iterable[ObjectSpec]) -> mujoco.MjModel:
  """A copy of the family's MuJoCo model with the slots' kind (size, mass, inertia) and colour set,
  and the constants MuJoCo derives from masses recomputed (mj_setConst). Same structure as the
  compiled model: mjx.put_model of it has the same static fields, so nothing recompiles.

  Two fields stay as compiled on purpose. geom_rbound: slots compile with SLOT_RBOUND, a bounding
  sphere for any object that fits it (put_model copies rbound into static metadata). body_sameframe:
  mj_setConst would mark a CoG moved onto the body origin as "same frame" (static metadata again);
  slots compile as "rotation only" (the target kind's CoG is off its origin), which stays exact for
  every CoG, so the compiled flag is kept.
  """
  m = _copy_model(sc.mj_model)
  for i, o in _slot_variations(sc, objects):
    hb = params.free_object(o.kind, length=o.length, diameter=o.diameter, mass=o.mass, name=o.name)
    b, g = sc.object_bodies[i], sc.object_geoms[i]
    r, h = hb.shape["diameter"] / 2.0, hb.shape["length"] / 2.0
    if math.hypot(r, h) > m.geom_rbound[g] + 1e-12:
      raise ValueError(
        f"object {o.name}: {o.kind} ({2 * h} m x {2 * r} m) exceeds the slot's bound "
        f"{SLOT_RBOUND} m"
      )
    if m.body_sameframe[b] == mujoco.mjtSameFrame.mjSAMEFRAME_BODY and np.any(hb.r_g):
      raise ValueError(f"object slot {o.name} compiled with its CoG on the origin; cannot move it")
    m.geom_size[g] = [r, h, 0.0]
    m.geom_aabb[g] = [0.0, 0.0, 0.0, r, r, h]
    m.geom_rgba[g] = _object_rgba(o)
    m.body_mass[b] = hb.mass
    m.body_inertia[b] = np.diag(frames.mat3_frd_to_flu(hb.inertia_cg))
    m.body_ipos[b] = frames.F @ hb.r_g
  sameframe, rbound = m.body_sameframe.copy(), m.geom_rbound.copy()
  mujoco.mj_setConst(m, mujoco.MjData(m))  # it recomputes both; keep the compiled ones (see above)
  m.body_sameframe[:] = sameframe
  m.geom_rbound[:] = rbound
  return m


def _copy_model(m: mujoco.MjModel) -> mujoco.MjModel:
  import copy

  return copy.deepcopy(m)


def variation_leaves(sc: CompiledScene, objects: Iterable[ObjectSpec]) -> dict[str, np.ndarray]:
  """VARIED_MODEL_FIELDS of the varied model, full arrays (apply with vary_mjx_model; batch them
  with a leading env axis to give each env its own task)."""
  m = vary_mj_model(sc, objects)
  return {k: np.array(getattr(m, k)) for k in VARIED_MODEL_FIELDS}


def vary_mjx_model(mjx_model: Any, leaves: dict[str, Any]) -> Any:
  """mjx.Model with the given leaves replaced (pure; jit- and vmap-friendly). Unknown fields
  raise."""
  unknown = set(leaves) - set(VARIED_MODEL_FIELDS)
  if unknown:
    raise KeyError(f"not a varied model field: {sorted(unknown)}; allowed: {VARIED_MODEL_FIELDS}")
  new = {}
  for k, v in leaves.items():
    old = getattr(mjx_model, k)
    v = jp.asarray(v, dtype=old.dtype)
    if v.shape[v.ndim - old.ndim :] != old.shape:
      raise ValueError(f"{k}: shape {v.shape} does not end in the model's {old.shape}")
    new[k] = v
  return mjx_model.replace(**new)


def varied_hydro_bodies(
  sc: CompiledScene, objects: Iterable[ObjectSpec]
) -> tuple[params.HydroBody, ...]:
  """The scene's bodies in water with the slots' parameters replaced (same order and count)."""
  bodies = list(sc.hydro_bodies)
  first = len(bodies) - len(sc.config.objects)
  for i, o in _slot_variations(sc, objects):
    bodies[first + i] = _slot_hydro(o)
  return tuple(bodies)


def initial_qpos(
  sc: CompiledScene,
  objects: Iterable[ObjectSpec] = (),
  vehicle_pos_ned: Sequence[float] | None = None,
  vehicle_yaw_deg: float = 0.0,
) -> np.ndarray:
  """(nq,) home configuration (arm at its start pose, SceneConfig.arm_start) with the vehicle and
  object slots placed.

  vehicle_pos_ned: (3,) CO position, NED m (None keeps the compiled one); vehicle_yaw_deg: NED
  heading, level attitude. Objects: slot poses from pos_ned, axis, yaw_deg (parked when inactive).
  """
  m = sc.mj_model
  q = sc.home_qpos.copy()
  if vehicle_pos_ned is not None:
    if sc.vehicle_body < 0:
      raise ValueError(f"scene {sc.config.name} has no vehicle to place")
    adr = m.jnt_qposadr[m.body_jntadr[sc.vehicle_body]]
    q[adr : adr + 3] = frames.F @ np.asarray(vehicle_pos_ned, dtype=np.float64)
    q[adr + 3 : adr + 7] = yaw_quat_nwu(vehicle_yaw_deg)
  for i, o in _slot_variations(sc, objects):
    adr = m.jnt_qposadr[m.body_jntadr[sc.object_bodies[i]]]
    q[adr : adr + 3] = frames.F @ np.asarray(o.pos_ned, dtype=np.float64)
    q[adr + 3 : adr + 7] = object_quat(o)
  return q


# -- coverage samples of inspection and scan targets -----------------------------------------------


def _geom_rot(g: StaticGeom) -> np.ndarray:
  r = np.zeros(9)
  mujoco.mju_quat2Mat(r, np.asarray(g.quat, dtype=np.float64))
  return r.reshape(3, 3)


def _grid(n_len: float, spacing: float) -> np.ndarray:
  """Cell centres in [-1, 1] for a side of length n_len at about `spacing`."""
  k = max(1, int(round(n_len / spacing)))
  return (np.arange(k) + 0.5) / k * 2.0 - 1.0


def _surface(g: StaticGeom, spacing: float) -> tuple[np.ndarray, np.ndarray]:
  """Points and outward normals (geom frame) covering a box's faces or an ellipsoid's surface."""
  s = np.asarray(g.size, dtype=np.float64)
  if g.type == "box":
    pts, nrm = [], []
    for ax in range(3):
      u, v = [a for a in range(3) if a != ax]
      for sign in (-1.0, 1.0):
        gu, gv = np.meshgrid(_grid(2 * s[u], spacing) * s[u], _grid(2 * s[v], spacing) * s[v])
        p = np.zeros((gu.size, 3))
        p[:, u], p[:, v], p[:, ax] = gu.ravel(), gv.ravel(), sign * s[ax]
        n = np.zeros_like(p)
        n[:, ax] = sign
        pts.append(p)
        nrm.append(n)
    return np.concatenate(pts), np.concatenate(nrm)
  if g.type == "ellipsoid":
    a = s
    mer = math.pi * float(np.mean(a))  # half meridian, roughly
    th = (_grid(mer, spacing) + 1.0) / 2.0 * math.pi
    pts, nrm = [], []
    for t in th:
      ring = 2 * math.pi * math.sin(t) * float(np.mean(a[:2]))
      ph = (_grid(max(ring, spacing), spacing) + 1.0) * math.pi
      u = np.stack(
        [np.sin(t) * np.cos(ph), np.sin(t) * np.sin(ph), np.full_like(ph, math.cos(t))], axis=1
      )
      p = u * a
      n = u / a
      pts.append(p)
      nrm.append(n / np.linalg.norm(n, axis=1, keepdims=True))
    return np.concatenate(pts), np.concatenate(nrm)
  raise ValueError(f"scan geom {g.name}: surface sampling supports box and ellipsoid, not {g.type}")


def _inside(g: StaticGeom, p_world: np.ndarray, margin: float = 1e-3) -> np.ndarray:
  """(N,) whether world points lie inside a (box, ellipsoid, cylinder, capsule) geom."""
  local = (p_world - np.asarray(g.pos)) @ _geom_rot(g)
  s = np.asarray(g.size, dtype=np.float64)
  if g.type == "box":
    return np.all(np.abs(local) < s - margin, axis=1)
  if g.type == "ellipsoid":
    return np.sum((local / s) ** 2, axis=1) < 1.0 - margin
  if g.type == "cylinder":
    return (np.hypot(local[:, 0], local[:, 1]) < s[0] - margin) & (
      np.abs(local[:, 2]) < s[1] - margin
    )
  if g.type == "capsule":
    z = np.clip(local[:, 2], -s[1], s[1])
    return np.linalg.norm(local - np.stack([0 * z, 0 * z, z], axis=1), axis=1) < s[0] - margin
  return np.zeros(len(p_world), dtype=bool)


def coverage_points(
  config: SceneConfig,
  tag: str,
  spacing: float,
  around_deg: Sequence[float] = (0.0,),
  normal_elevation_range_deg: Sequence[float] = (-90.0, 90.0),
) -> tuple[np.ndarray, np.ndarray]:
  """Coverage samples of a scene's inspection ("inspect") or scan ("scan") target, world NED.

  "inspect" (pipes: capsules/cylinders): every `spacing` m along each tagged geom's axis, one point
  on its surface per angle in around_deg (0 = the crown, the side facing up; +- turns about the
  axis), with the outward normal there. "scan" (boxes/ellipsoids): points about `spacing` m apart on
  the surfaces, outward normals. Both drop points buried in the floor (less than 5 cm above it),
  points inside another tagged geom, and points whose normal's elevation lies outside
  normal_elevation_range_deg (deg from the horizontal, + up).
  Returns (points (N, 3), unit normals (N, 3)).
  """
  geoms = [g for g in config.statics if g.tag == tag]
  if not geoms:
    raise ValueError(f"scene {config.name} has no static geom tagged {tag!r}")
  if spacing <= 0:
    raise ValueError(f"spacing must be positive, got {spacing}")
  lo, hi = (float(v) for v in normal_elevation_range_deg)
  pts, nrm, owner = [], [], []
  for gi, g in enumerate(geoms):
    rot, pos = _geom_rot(g), np.asarray(g.pos)
    if tag == "inspect":
      if g.type not in ("capsule", "cylinder"):
        raise ValueError(f"inspect geom {g.name} must be a capsule or cylinder")
      radius, half = g.size[0], g.size[1]
      axis = rot[:, 2]
      up = np.array([0.0, 0.0, 1.0]) - axis[2] * axis
      if np.linalg.norm(up) < 1e-6:  # a vertical pipe: start from north
        up = np.array([1.0, 0.0, 0.0]) - axis[0] * axis
      up /= np.linalg.norm(up)
      side = np.cross(axis, up)
      k = max(2, int(math.floor(2 * half / spacing)) + 1)
      centres = pos + np.linspace(-half, half, k)[:, None] * axis
      for a in np.radians(np.asarray(around_deg, dtype=np.float64)):
        n = math.cos(a) * up + math.sin(a) * side
        pts.append(centres + radius * n)
        nrm.append(np.broadcast_to(n, centres.shape))
        owner.append(np.full(len(centres), gi))
    else:
      p, n = _surface(g, spacing)
      pts.append(pos + p @ rot.T)
      nrm.append(n @ rot.T)
      owner.append(np.full(len(p), gi))
  p, n, own = np.concatenate(pts), np.concatenate(nrm), np.concatenate(owner)
  keep = np.ones(len(p), dtype=bool)
  if config.floor_depth is not None:
    keep &= p[:, 2] > -config.floor_depth + 0.05
  for i, other in enumerate(
    geoms
  ):  # hidden inside another part (a bend, the bow wedge): no surface
    keep &= ~(_inside(other, p) & (own != i))
  elev = np.degrees(np.arcsin(np.clip(n[:, 2], -1.0, 1.0)))
  keep &= (elev >= lo - 1e-9) & (elev <= hi + 1e-9)
  d = frames.F.diagonal()
  return d * p[keep], d * n[keep]  # NWU -> NED


# -- the surface boat ------------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class BoatPath:
  """A Lissajous path of the boat on the surface, plus a steady drift (all NED, north/east):

    ne(t) = center + amplitude * sin(omega * t + phase) + drift * t

  center_ne, amplitude_ne: (2,) m. omega_ne: (2,) rad/s. phase_ne: (2,) rad. drift_ne: (2,) m/s.
  yaw0: () heading (rad) kept while the boat stands still. Ellipse: equal omegas, phases 90 deg
  apart; figure eight: omega_e = 2 omega_n; straight transit: zero amplitude, non-zero drift.
  """

  center_ne: jax.Array
  amplitude_ne: jax.Array
  omega_ne: jax.Array
  phase_ne: jax.Array
  drift_ne: jax.Array
  yaw0: jax.Array

  @staticmethod
  def make(
    center_ne=(0.0, 0.0),
    amplitude_ne=(0.0, 0.0),
    omega_ne=(0.0, 0.0),
    phase_ne=(0.0, 0.0),
    drift_ne=(0.0, 0.0),
    yaw0=0.0,
  ) -> BoatPath:
    f = lambda x: jp.asarray(x, dtype=jp.float32)  # noqa: E731
    return BoatPath(f(center_ne), f(amplitude_ne), f(omega_ne), f(phase_ne), f(drift_ne), f(yaw0))


def boat_pose(t: jax.Array, path: BoatPath) -> tuple[jax.Array, jax.Array]:
  """The boat's pose at time t (s): (pos (3,) NED at the waterline, z = 0; yaw () rad, NED heading
  along its velocity). Pure JAX; vmap over t or over paths."""
  t = jp.asarray(t, dtype=jp.float32)
  arg = path.omega_ne * t + path.phase_ne
  ne = path.center_ne + path.amplitude_ne * jp.sin(arg) + path.drift_ne * t
  vel = path.amplitude_ne * path.omega_ne * jp.cos(arg) + path.drift_ne
  speed2 = jp.sum(vel * vel)
  moving = speed2 > 1e-12
  yaw = jp.where(moving, jp.arctan2(vel[1], jp.where(moving, vel[0], 1.0)), path.yaw0)
  return jp.concatenate([ne, jp.zeros(1, dtype=ne.dtype)]), yaw


def set_mocap_pose(d: Any, mocap_id: int, pos_ned: jax.Array, yaw: jax.Array) -> Any:
  """mjx.Data with mocap body `mocap_id` at pos_ned (3,) NED and NED heading yaw (rad), level."""
  pos = jp.asarray(pos_ned, dtype=d.mocap_pos.dtype) * jp.array(
    [1.0, -1.0, -1.0], dtype=d.mocap_pos.dtype
  )
  h = -0.5 * jp.asarray(yaw, dtype=d.mocap_quat.dtype)
  quat = jp.stack([jp.cos(h), 0.0 * h, 0.0 * h, jp.sin(h)])
  return d.replace(
    mocap_pos=d.mocap_pos.at[mocap_id].set(pos), mocap_quat=d.mocap_quat.at[mocap_id].set(quat)
  )
