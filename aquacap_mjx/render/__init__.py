"""Batched cameras: analytic ray casting, underwater image formation, sensor noise (DESIGN.md Cameras).

Public names: Renderer, Frames, CameraSpec, Optics, load_optics. See renderer.py for what the cameras
see and what Frames holds.
"""

from aquacap_mjx.render.camera import CameraSpec, intrinsics, project
from aquacap_mjx.render.optics import Optics
from aquacap_mjx.render.optics import load as load_optics
from aquacap_mjx.render.renderer import (
  DEFAULT_FRONT,
  DEFAULT_WRIST,
  Frames,
  Renderer,
  env_data,
  wrist_spec,
)

__all__ = [
  "DEFAULT_FRONT",
  "DEFAULT_WRIST",
  "CameraSpec",
  "Frames",
  "Optics",
  "Renderer",
  "env_data",
  "intrinsics",
  "load_optics",
  "project",
  "wrist_spec",
]
