"""The front camera's self-filter on a rendered trial start: in pick_red_factory trial 1 the
gripper, grey under the factory's warm light, sits in the front view and passes the red colour
test. Frames.front_self must mark exactly the pixels of the robot's own geoms (checked against
MuJoCo's body tree), and the target estimate must not be the gripper. Slow: it builds the
Factory's trial batch and renderer on CPU."""

from __future__ import annotations

import numpy as np
import pytest

from aquacap_mjx.agent import method as method_lib
from aquacap_mjx.eval import trial as trial_lib
from aquacap_mjx.perception import segment
from aquacap_mjx.tasks import suite

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def start():
  task = suite.get_task("pick_red_factory")
  tb = trial_lib.TrialBatch([(task.id, 1)], estimates=method_lib.perception_factory())
  tp = tb.estimates_for(0)
  tp.use_task(task, 1)
  src = tp._src()
  name = trial_lib.target_description(task, suite.trial_init(task, 1))["name"]
  return tb, src, src.frames(0), name


def test_front_self_marks_the_robots_own_geoms(start):
  tb, _, f, _ = start
  m = tb.world.mj_model
  vehicle = m.body("vehicle").id
  root = np.asarray(m.body_rootid)
  own = np.append(root[np.asarray(m.geom_bodyid)] == root[vehicle], False)  # -1: water
  seg = np.asarray(f.front_seg)
  np.testing.assert_array_equal(np.asarray(f.front_self), own[seg])
  assert np.asarray(f.front_self).sum() > 50  # this start has the gripper in the front view
  # ... and that gripper is what the colour test alone calls red.
  plain = segment.detect(np.asarray(f.rgb), "red")
  assert plain.visible and np.mean(np.asarray(f.front_self)[plain.mask]) > 0.9


def test_the_target_estimate_is_not_the_gripper(start):
  tb, src, _, name = start
  obs = src.observation(0)["target"]
  s = tb.backend.state(0)
  if obs["position"] is not None:
    p = np.asarray(obs["position"])
    assert np.linalg.norm(p - s["vehicle"][:3]) > 0.8  # the gripper is about 0.5 m ahead
    truth = tb.backend.object_pose(0, name)[:3]
    assert np.linalg.norm(p - truth) < 0.3
  else:
    assert not obs["visible"]
