"""The waypoint experts: a LIBERO-Goal task whose target is a region of an object (the stove's cook region)
reaches LIBERO's success from a benchmark state and from a fresh placement (the demos' scenes), goals that
are not pick-and-place are refused by name, and the orientation servo's axis-angle error turns the current
rotation into the goal."""

from __future__ import annotations

import numpy as np
import pytest

from priorvla_jax.sim.libero import env as env_lib
from priorvla_jax.sim.libero import experts


@pytest.fixture(scope="module")
def goal_env():
    env = env_lib.LiberoEnv(env_lib.LiberoConfig(suite="libero_goal", task_id=1, cameras=False))  # bowl on stove
    yield env
    env.close()


def test_region_target_reaches_success(goal_env):
    ep = experts.run_expert(goal_env, 1)
    assert goal_env.task.language == "put the bowl on the stove"
    assert experts.goal_of(goal_env.raw) == experts.Goal("on", "akita_black_bowl_1", "flat_stove_1",
                                                         "flat_stove_1_cook_region")
    assert ep.success and len(ep.actions) < 200
    assert ep.actions.shape == (len(ep.states), 7) and ep.states.shape[1] == 8
    assert np.all(np.abs(ep.actions) <= 1.0)  # within OSC_POSE's input range


def test_a_fresh_placement_reaches_success():
    """The experts read the scene from the simulator: a fresh placement (LIBERO's samplers, none of the
    benchmark states; tests/sim/libero/test_env.py) of the same task is solved too."""
    env = env_lib.LiberoEnv(env_lib.LiberoConfig(suite="libero_goal", task_id=1, cameras=False, init_states="fresh"))
    try:
        ep = experts.run_expert(env, 0)
    finally:
        env.close()
    assert ep.success and len(ep.actions) < 200 and np.all(np.abs(ep.actions) <= 1.0)


def test_non_pick_and_place_goals_are_refused():
    class Raw:
        class env:  # noqa: N801  (LIBERO's attribute layout)
            parsed_problem = {"goal_state": [["turnon", "flat_stove_1"]]}
            obj_body_id, object_sites_dict = {}, {}

    with pytest.raises(experts.ExpertError, match="turnon"):
        experts.goal_of(Raw)


def test_rotation_error_turns_current_into_goal():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    for _ in range(20):
        goal, current = Rotation.random(random_state=rng), Rotation.random(random_state=rng)
        err = experts.rotation_error(goal.as_matrix(), current.as_matrix())
        assert np.linalg.norm(err) <= np.pi + 1e-9  # the short way round
        np.testing.assert_allclose((Rotation.from_rotvec(err) * current).as_matrix(), goal.as_matrix(), atol=1e-9)
