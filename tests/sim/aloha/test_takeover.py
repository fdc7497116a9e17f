"""sim.takeover / sim.takeover_demos: the expert re-planned from another driver's state finishes the task
(from its own states, from a driver that never moved, after a missed grasp); the re-plan's rules on
synthetic states; the takeover dataset's staging, contents and resume."""

import json

import numpy as np
import pytest

from priorvla_jax.sim.aloha import env as env_lib
from priorvla_jax.sim.aloha import experts, scenes, takeover, takeover_demos


def make_env(task, cameras=(), size=32):
    return env_lib.AlohaSimEnv(env_lib.SimConfig(task=task, cameras=cameras, height=size, width=size,
                                                 scene=scenes.SceneConfig(mode="easy")))


class PlanDriver:
    """A 'policy' that replays an action plan per task (each chunk = the plan's next 50 actions), counting
    the steps itself from its queries (execute_steps k, no ensembling)."""

    def __init__(self, plans: dict[str, np.ndarray], k: int):
        self.plans, self.k, self.queries = plans, k, {}

    def infer(self, obs):
        plan = self.plans[obs["prompt"]]
        i = self.queries.get(obs["prompt"], 0)
        self.queries[obs["prompt"]] = i + 1
        t = i * self.k
        chunk = plan[t:t + 50]
        return {"actions": np.concatenate([chunk, np.repeat(plan[-1:], 50 - len(chunk), 0)])}


def expert_plan(env, task, seed, high_grasp=0.0):
    """The expert's plan for seed; high_grasp lifts the right arm's grasp (a grasp that closes above the
    cube) by re-planning with the cube that much higher."""
    env.reset(seed)
    if not high_grasp:
        return experts.plan(task, seed, env.scene)
    original = env_lib.place_objects

    def raised(poses, dz):
        out = original(poses, dz)
        out[0, 2] += high_grasp
        return out

    experts.env_lib.place_objects = raised
    try:
        return experts.plan(task, seed, env.scene)
    finally:
        experts.env_lib.place_objects = original


def sim_state(env):
    """The simulator's own state: joint positions and velocities, actuator commands, object poses, the
    measured state a request carries."""
    return {"qpos": env.data.qpos.copy(), "qvel": env.data.qvel.copy(), "ctrl": env.data.ctrl.copy(),
            "objects": env.object_poses().copy(), "state": env.state().copy()}


def replayed_states(task, plan, steps):
    """{step: sim_state} of a fresh env replaying `plan` open-loop from reset(0) (MuJoCo is deterministic)."""
    env = make_env(task)
    env.reset(0)
    out = {}
    for t, a in enumerate(plan[:max(steps)]):
        env.step(a)
        if t + 1 in steps:
            out[t + 1] = sim_state(env)
    env.close()
    return out


class QueryRecorder:
    """A policy's infer that records the env's step at every query."""

    def __init__(self, env, infer):
        self.env, self._infer, self.steps = env, infer, []

    def infer(self, obs):
        self.steps.append(self.env.t)
        return self._infer(obs)


class StateRecordingEnv(env_lib.AlohaSimEnv):
    """Records sim_state at the given steps as an episode passes them (before the step's action)."""

    def __init__(self, config, steps):
        super().__init__(config)
        self.record_at, self.recorded = set(steps), {}

    def step(self, action, observe=True):
        if self.t in self.record_at:
            self.recorded[self.t] = sim_state(self)
        return super().step(action, observe)


@pytest.mark.parametrize("task,switches", [("transfer_cube", [150, 250]), ("insertion", [180])])
def test_takeover_from_the_experts_own_states_succeeds(task, switches):
    env = make_env(task)
    plan = expert_plan(env, task, 0)
    driver = PlanDriver({env.config.task_prompt: plan}, k=10)
    snaps = takeover.drive(env, driver.infer, 0, switches, 10, None)
    assert sorted(snaps) == switches
    reference = replayed_states(task, plan, switches)
    for step in switches:
        ep = takeover.run_takeover(env, snaps[step])
        assert ep.success, (task, step, ep.max_reward)
        # Only the expert's part is recorded, to the step cap; it starts at the driver's state there.
        assert len(ep.actions) == env.config.max_steps - step
        np.testing.assert_array_equal(ep.states[0], reference[step]["state"])
        # Restoring from elsewhere (the env is at the cap now) puts the simulator itself back: its physical
        # state and the objects' poses equal those of a fresh env that replayed the plan to this step.
        takeover.restore(env, snaps[step])
        assert env.t == step
        for name, value in sim_state(env).items():
            np.testing.assert_array_equal(value, reference[step][name], err_msg=f"{task} {step} {name}")


@pytest.mark.parametrize("temporal_ensemble", [None, 0.01])
def test_drive_queries_and_snapshots_where_evaluation_goes(temporal_ensemble):
    """Switch steps that are not multiples of k: drive queries at 0, k, 2k, ... as rollout.run_episode
    does (a re-query at a switch would shift every later query), and its snapshots hold the states
    run_episode's rollout of the same policy passes through."""
    from priorvla_jax.sim import rollout

    k, switches = 25, [60, 130]
    env = make_env("transfer_cube")
    plan = expert_plan(env, "transfer_cube", 0)
    driving = QueryRecorder(env, PlanDriver({env.config.task_prompt: plan}, k).infer)
    snaps = takeover.drive(env, driving.infer, 0, switches, k, temporal_ensemble)
    assert sorted(snaps) == switches and driving.steps == [0, 25, 50, 75, 100, 125]

    ref_env = StateRecordingEnv(env.config, switches)
    evaluating = QueryRecorder(ref_env, PlanDriver({env.config.task_prompt: plan}, k).infer)
    rollout.run_episode(ref_env, evaluating.infer, "transfer_cube", "easy", 0, k,
                         temporal_ensemble=temporal_ensemble)
    ref_env.close()
    assert driving.steps == evaluating.steps[:len(driving.steps)]
    for step in switches:
        takeover.restore(env, snaps[step])
        assert snaps[step].t == step
        for name, value in sim_state(env).items():
            np.testing.assert_array_equal(value, ref_env.recorded[step][name], err_msg=f"{step} {name}")
        np.testing.assert_array_equal(snaps[step].observation["state"], ref_env.recorded[step]["state"])


def test_a_takeover_that_drops_the_cube_is_not_a_success(monkeypatch):
    """Success is the top reward at the episode's end (the cube still held, lifted), not at any step: an
    expert part that completes the handover and then opens the left gripper is dropped, not kept."""
    env = make_env("transfer_cube")
    plan = expert_plan(env, "transfer_cube", 0)
    snap = takeover.drive(env, PlanDriver({env.config.task_prompt: plan}, k=10).infer, 0, [0], 10, None)[0]
    env.reset(0)
    first = next(t for t, a in enumerate(plan) if env.step(a).success)  # the handover completes here
    dropped = plan.copy()
    dropped[first + 20:, 6] = 1.0  # then the left gripper opens: the cube falls back onto the table
    monkeypatch.setattr(takeover, "finish", lambda env, grippers: dropped[env.t:])
    ep = takeover.run_takeover(env, snap)
    assert ep.max_reward == env_lib.MAX_REWARD and not ep.success
    monkeypatch.setattr(takeover, "finish", lambda env, grippers: plan[env.t:])  # held to the end: kept
    ep = takeover.run_takeover(env, snap)
    assert ep.success and len(ep.actions) == env.config.max_steps


def test_takeover_picks_from_scratch_after_a_driver_that_never_moved():
    env = make_env("transfer_cube")
    still = np.r_[env_lib.START_ARM_POSE[:6], 0, env_lib.START_ARM_POSE[8:14], 0]
    snaps = takeover.drive(env, lambda obs: {"actions": np.repeat(still[None], 50, 0)}, 1, [90], 10, None)
    ep = takeover.run_takeover(env, snaps[90])
    assert ep.success, ep.max_reward
    # The plain expert's waypoints from t = 90 on (no re-planning) would have to jump: the arm is far
    # from where the expert's plan has it at 90.
    assert np.abs(ep.actions[0] - still).max() < 0.05


def test_takeover_retries_a_grasp_that_closed_above_the_cube():
    env = make_env("transfer_cube")
    plan = expert_plan(env, "transfer_cube", 2, high_grasp=0.04)
    driver = PlanDriver({env.config.task_prompt: plan}, k=10)
    snaps = takeover.drive(env, driver.infer, 2, [165], 10, None)
    snap = snaps[165]
    assert snap.max_reward == 0  # the driver's grasp closed 4 cm above the cube: nothing touched yet
    ep = takeover.run_takeover(env, snap)
    assert ep.success, ep.max_reward
    # It went back above the cube (opening) before descending: the right gripper reopened.
    assert ep.actions[:60, 13].max() > 0.9


def test_holds_on_the_experts_episode():
    env = make_env("transfer_cube")
    plan = expert_plan(env, "transfer_cube", 0)
    env.reset(0)
    seen = {}
    for t, a in enumerate(plan):
        env.step(a)
        if t in (100, 200, 350):
            s, f, cube = env.state(), env.finger_points(), env.object_poses()[0, :3]
            seen[t] = [takeover.holds("transfer_cube", arm, a[6 + 7 * arm], s[6 + 7 * arm], f[arm], cube)
                       for arm in (0, 1)]
    assert seen == {100: [False, False], 200: [False, True], 350: [True, False]}


def _line(t0, t1, x0, x1, g0, g1):
    q = np.array([1.0, 0, 0, 0])
    return [experts._wp(t0, x0, q, g0), experts._wp(t1, x1, q, g1)]


def test_resume_arm_finishes_owed_motion_before_a_gripper_change():
    q = np.array([1.0, 0, 0, 0])
    above, down = np.array([0.1, 0.5, 0.2]), np.array([0.1, 0.5, 0.1])
    wps = [experts._wp(0, above, q, 1), experts._wp(40, down, q, 1), experts._wp(70, down, q, 0),
           experts._wp(100, above, q, 0)]
    # At t0 = 50 the arm is still 3 cm above the grasp pose with the gripper half closed.
    now = down + [0, 0, 0.03]
    head, delay = takeover.resume_arm(wps, 50, now, q, 0.5, target=2)
    need = int(np.ceil(0.03 / takeover.SPEED))
    assert [w.t for w in head] == [50, 50 + need, 50 + need + 30]
    assert [w.gripper for w in head] == [0.5, 1.0, 0.0]  # down open first, then the whole close
    np.testing.assert_allclose(head[1].xyz, down)
    assert delay == 50 + need + 30 - 70
    # Close enough already: the close goes on where the arm is, on time.
    head, delay = takeover.resume_arm(wps, 50, down + [0, 0, 0.005], q, 0.5, target=2)
    assert [w.t for w in head] == [50, 70] and delay == 0
    # A move, not a gripper change: reached at its own time unless SPEED forbids it.
    head, delay = takeover.resume_arm(wps, 80, down + [0, 0, 0.05], q, 0.0, target=3)  # 17 steps at SPEED
    assert head[-1].t == 100 and delay == 0
    head, delay = takeover.resume_arm(wps, 95, down, q, 0.0, target=3)
    assert head[-1].t == 95 + int(np.ceil(0.1 / takeover.SPEED)) and delay == head[-1].t - 100


def test_choose_target_rules():
    q = np.array([1.0, 0, 0, 0])
    cube = np.array([0.1, 0.5, 0.02])
    wps = [experts._wp(0, [0.3, 0.5, 0.3], q, 0), experts._wp(80, cube + [0, 0, 0.08], q, 1),
           experts._wp(120, cube, q, 1), experts._wp(150, cube, q, 0), experts._wp(190, [0, 0.5, 0.25], q, 0)]
    choose = lambda t0, xyz, here, anywhere: takeover.choose_target("transfer_cube", 1, wps, t0, np.asarray(xyz),  # noqa: E731
                                                                    here, anywhere)
    assert choose(100, cube + [0, 0, 0.05], False, False) == (2, False)  # on the descent: on
    assert choose(100, cube + [0.03, 0, 0.05], False, False) == (1, False)  # 3 cm off the descent line
    assert choose(160, cube + [0, 0, 0.04], False, False) == (1, False)  # closed on nothing: pick again
    assert choose(160, cube, False, True) == (4, False)  # the other arm holds it: go on
    assert choose(130, cube, True, True) == (4, True)  # holds it early: close here, go on
    assert takeover.off_line(np.array([1.0, 2.0, 5.0]), np.zeros(3), np.array([0, 0, 1.0])) == pytest.approx(5**0.5)


def test_takeover_plan_delays_both_arms_alike():
    env = make_env("transfer_cube")
    env.reset(3)
    model = experts.ee_model("transfer_cube", env.scene)
    import mujoco

    data = mujoco.MjData(model)
    data.qpos[:16] = env_lib.START_ARM_POSE
    mujoco.mj_forward(model, data)
    start = experts.weld_satisfied_mocap_poses(model, data)
    placed = env_lib.place_objects(env_lib.sample_object_poses("transfer_cube", 3), env.scene.table_dz)
    nominal = experts.nominal_waypoints("transfer_cube", placed, env.scene.table_dz, 400, start)
    # At t0 = 100 both arms are still at their start poses, grippers closed and empty.
    left, right, feedback = takeover.takeover_plan("transfer_cube", 100, start, (0.0, 0.0), (0.1, 0.1),
                                                   env.finger_points(), placed, placed, env.scene.table_dz, 400)
    # Both arms head for their approach poses (the right: above the cube, due at 80; the left: beside the
    # meeting point, due at 100) no faster than SPEED; the later waypoints of both shift by the larger delay,
    # and the arm with the smaller one first waits where it is.
    own = [100 + int(np.ceil(np.linalg.norm(start[a][0] - nominal[a][1].xyz) / takeover.SPEED)) - nominal[a][1].t
           for a in (0, 1)]
    delay = max(own)
    for arm, plan in enumerate((left, right)):
        assert [w.t for w in plan[-len(nominal[arm]) + 1:]] == [w.t + delay for w in nominal[arm][1:]], arm
        if own[arm] < delay:
            assert plan[1].t == 100 + delay - own[arm]
            np.testing.assert_allclose(plan[1].xyz, start[arm][0])
    assert isinstance(feedback, takeover.CubeHandover) and feedback.start == nominal[1][5].t + delay


def test_cube_handover_feedback():
    import types

    fb = takeover.CubeHandover(start=10, stop=20, table_dz=0.0)
    data = types.SimpleNamespace(qpos=np.zeros(23))
    data.qpos[16:19] = fb.expected + [0.0, 0.01, 0.0]  # the cube 1 cm off in y
    assert not fb.update(5, data)[0].any()
    for t in range(10, 20):
        left, right = fb.update(t, data)
    np.testing.assert_allclose(left, [0, 0.01 * (1 - (1 - fb.GAIN) ** 10), 0], atol=1e-12)
    assert not right.any()
    np.testing.assert_array_equal(fb.update(30, data)[0], left)  # held after the close starts
    far = takeover.CubeHandover(0, 100, 0.0)
    data.qpos[16:19] = far.expected + [0.2, 0, 0]
    for t in range(100):
        out = far.update(t, data)[0]
    assert np.linalg.norm(out) == pytest.approx(far.LIMIT)


def test_takeover_dataset_staging_contents_and_resume(tmp_path, monkeypatch, capsys, assert_dataset_holds):
    from priorvla_jax.serving import policy as policy_lib

    env = make_env("transfer_cube")
    plans = {env.config.task_prompt: expert_plan(env, "transfer_cube", 1000)}
    driver = PlanDriver(plans, k=10)

    class Stub:
        infer = staticmethod(driver.infer)

    monkeypatch.setattr(policy_lib.Policy, "from_checkpoint", classmethod(lambda cls, *a, **kw: Stub()))
    ckpt = tmp_path / "base"
    (ckpt / "params").mkdir(parents=True)
    root = tmp_path / "takeover"
    kwargs = dict(checkpoint=str(ckpt), tasks=("transfer_cube",), seeds_per_task=1, start_seed=1000,
                  switches=(180, 320), temporal_ensemble=None, height=24, width=32, cameras=("cam_high",),
                  mode="easy", progress=False)
    takeover_demos.generate(root, **kwargs)
    staging = root.parent / "takeover.staging"
    record = json.loads((staging / "transfer_cube_seed_0000001000.json").read_text())
    # The driver (the expert's own plan) succeeds before 320: one takeover, from 180, to the step cap.
    assert record["policy_reached"] == [180] and record["takeovers"]["180"]["success"]
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 1 and info["total_frames"] == 400 - 180
    takeover_file = staging / "transfer_cube_seed_0000001000_from_180.npz"
    assert_dataset_holds(root, [takeover_file], ("cam_high",), "priorvla/aloha_sim_takeover")
    # Killed before writing: the rerun rebuilds from the staged takeovers, driving nothing.
    import shutil

    shutil.rmtree(root)
    queries = dict(driver.queries)
    takeover_demos.generate(root, **kwargs)
    assert driver.queries == queries
    assert json.loads((root / "meta" / "info.json").read_text())["total_frames"] == info["total_frames"]
    with pytest.raises(ValueError, match="other settings"):
        takeover_demos.generate(root, **{**kwargs, "switches": (100,)})
    # With a demos dataset: its staged successes come first (failures, staged without pixels, do not). The
    # demo here is another episode of the same shapes: the takeover's last 50 frames under another prompt.
    from priorvla_jax.sim import demo_writer

    demo_staging = demo_writer.staging_dir(tmp_path / "demos")
    demo_staging.mkdir()
    with np.load(takeover_file) as z:
        np.savez(demo_staging / "transfer_cube_seed_0000000000.npz", states=z["states"][-50:],
                 actions=z["actions"][-50:], image_cam_high=z["image_cam_high"][-50:], success=True,
                 prompt="Hand the cube to the left arm.")
    np.savez(demo_staging / "transfer_cube_seed_0000000001.npz", success=False)
    both = tmp_path / "both"
    driver.queries = {}  # a new staging folder: the seed is driven again from its start
    takeover_demos.generate(both, **kwargs, with_demos=str(tmp_path / "demos"))
    info = json.loads((both / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 2 and info["total_frames"] == 50 + 400 - 180
    assert_dataset_holds(both, [demo_staging / "transfer_cube_seed_0000000000.npz",
                                both.parent / "both.staging" / takeover_file.name], ("cam_high",),
                         "priorvla/aloha_sim_takeover")
    with pytest.raises(ValueError, match="tasks must be among"):
        takeover_demos.generate(tmp_path / "x", **{**kwargs, "tasks": ("transfer_cube_mirrored",)})
    with pytest.raises(FileNotFoundError, match="no policy at"):
        takeover_demos.generate(tmp_path / "y", **{**kwargs, "checkpoint": str(tmp_path / "missing")})
    # Per-task switch steps replace `switches` for that task (and are part of the settings).
    per_task = tmp_path / "per_task"
    driver.queries = {}
    takeover_demos.generate(per_task, **{**kwargs, "task_switches": ("transfer_cube=100",)})
    record = json.loads((per_task.parent / "per_task.staging" / "transfer_cube_seed_0000001000.json").read_text())
    assert record["policy_reached"] == [100] and list(record["takeovers"]) == ["100"]
    assert json.loads((per_task / "meta" / "info.json").read_text())["total_frames"] == 400 - 100


@pytest.mark.parametrize("entries", [("insertion=60",), ("transfer_cube",), ("transfer_cube=a,1",),
                                     ("transfer_cube=-1",), ("transfer_cube=60", "transfer_cube=100")])
def test_task_switches_refuse_what_they_cannot_mean(entries):
    with pytest.raises(ValueError, match="task_switches entry"):
        takeover_demos.parse_task_switches(entries, ("transfer_cube",))
    assert takeover_demos.parse_task_switches(("transfer_cube=130,60",), ("transfer_cube",)) == {"transfer_cube": (60, 130)}
