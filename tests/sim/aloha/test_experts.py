"""Hard changes the pixels, yet the scripted experts still succeed."""

import numpy as np
import pytest

from priorvla_jax.sim.aloha import experts


def test_hard_changes_pixels(make_env):
    easy, hard = make_env(), make_env(mode="hard")
    a, b = easy.reset(5), hard.reset(5)
    for cam in ("cam_high", "cam_left_wrist"):
        diff = np.abs(a["images"][cam].astype(int) - b["images"][cam].astype(int))
        assert diff.mean() > 10, cam  # backgrounds, table and light differ over much of the frame
    # The eval pool looks different from the train pool for the same seed.
    ev = make_env(mode="hard", pool="eval").reset(5)
    assert np.abs(ev["images"]["cam_high"].astype(int) - b["images"]["cam_high"].astype(int)).mean() > 5


@pytest.mark.parametrize("mode", ["easy", "hard"])
def test_transfer_cube_expert_succeeds(make_env, mode):
    env = make_env(task="transfer_cube", mode=mode, cameras=())
    for seed in (0, 1):
        ep = experts.run_expert(env, seed)
        assert ep.success, (mode, seed, ep.max_reward)
        assert ep.actions.shape == ep.states.shape == (400, 14)
        # A real handover, not a bump: at the end the cube is still lifted and the left gripper holds it (in
        # Hard scenes whose table stood 15 mm too high the left finger knocked it down after touching it).
        box = env.object_poses()[0]
        assert box[2] > env.scene.table_dz + 0.1, (mode, seed, box)
        assert env._contacts.reward(env.data) == 4, (mode, seed)


@pytest.mark.parametrize("mode", ["easy", "hard"])
def test_insertion_expert_succeeds(make_env, mode):
    env = make_env(task="insertion", mode=mode, cameras=())
    # Easy seeds 4 and 6 failed open-loop (the peg caught the socket's rim); the alignment feedback fixes them.
    for seed in (0, 4, 6):
        ep = experts.run_expert(env, seed)
        assert ep.success, (mode, seed, ep.max_reward)


# Run in a fresh interpreter: the Hard scene of seed 4 and both tasks' whole plans, saved to argv[1].
_FRESH_PLANS = """
import sys
import numpy as np
from priorvla_jax.sim.aloha import env as env_lib, experts, scenes
plans = {}
for task in ("transfer_cube", "insertion"):
    env = env_lib.AlohaSimEnv(env_lib.SimConfig(task=task, cameras=(), scene=scenes.SceneConfig(mode="hard")))
    env.reset(4)
    plans[task] = experts.plan(task, 4, env.scene)
np.savez(sys.argv[1], **plans)
"""


def test_expert_plan_is_the_same_in_a_fresh_process(make_env, tmp_path):
    """The plans of a fresh interpreter (another hash seed, nothing cached, no earlier episodes) equal this
    process's bit for bit, after it has run other plans: demos are staged by worker processes and reruns,
    and a kept seed must be the same episode in every one."""
    import os
    import subprocess
    import sys

    hash_seed = "1" if os.environ.get("PYTHONHASHSEED") == "2" else "2"
    out = tmp_path / "plans.npz"
    subprocess.run([sys.executable, "-c", _FRESH_PLANS, str(out)], check=True, timeout=300,
                   env={**os.environ, "PYTHONHASHSEED": hash_seed, "MUJOCO_GL": "egl"})
    with np.load(out) as fresh:
        for task in ("transfer_cube", "insertion"):
            env = make_env(task=task, mode="hard", cameras=())
            env.reset(3)
            experts.plan(task, 3, env.scene)  # other work first: no state may carry over to the next plan
            env.reset(4)
            np.testing.assert_array_equal(experts.plan(task, 4, env.scene), fresh[task], err_msg=task)


def test_expert_starts_at_the_env_start_pose_without_a_jump(make_env):
    """The recorded joints begin at START_ARM_POSE and move at most ~1 degree per step in the first 20
    steps (a mocap start off the grippers' pose jumped the shoulders by ~0.6 rad in 4 steps)."""
    from priorvla_jax.sim.aloha import env as env_lib

    start = env_lib.START_ARM_POSE
    start14 = np.concatenate([start[:6], [0.0], start[8:14], [0.0]])
    for task in ("transfer_cube", "insertion"):
        env = make_env(task=task, mode="hard", cameras=())
        ep = experts.run_expert(env, 3)
        arms = experts.ARM_JOINTS
        np.testing.assert_allclose(ep.actions[0, arms], start14[arms], atol=0.01, err_msg=task)
        assert np.abs(np.diff(ep.actions[:20, arms], axis=0)).max() < 0.02, task
        assert ep.success, task


def test_noise_moves_the_executed_arm_but_records_the_plan(make_env):
    """Noise-injected replay: the recorded actions equal the noise-free plan exactly; the measured states
    differ (the executed commands were offset) and the offsets are smooth and zero on the grippers."""
    clean_env, noisy_env = make_env(mode="hard", cameras=()), make_env(mode="hard", cameras=())
    clean = experts.run_expert(clean_env, 2)
    noisy = experts.run_expert(noisy_env, 2, noise=0.01)
    np.testing.assert_array_equal(noisy.actions, clean.actions)
    gap = np.abs(noisy.states - clean.states)[:, experts.ARM_JOINTS]
    assert 0.002 < gap.mean() < 0.05, gap.mean()
    offsets = experts.joint_noise("transfer_cube", 2, 400, 0.01)
    assert np.all(offsets[:, [6, 13]] == 0)
    assert 0.006 < offsets.std() * np.sqrt(14 / 12) < 0.014  # the arm joints' std is the requested 0.01
    assert np.abs(np.diff(offsets, axis=0)).std() < 0.4 * offsets.std()  # correlated, not white
    fade = experts.joint_noise("insertion", 2, 400, 0.01)
    stop = int(np.ceil(experts.NOISE_UNTIL["insertion"] * 400 / experts.TIMING_STEPS))
    assert np.all(fade[stop:] == 0) and np.any(fade[: stop - 40] != 0)


def test_window_noise_is_larger_in_the_free_motion_windows_only(make_env):
    """The noise's standard deviation is window_noise inside the task's free-motion windows (measured over
    many seeds), the base noise between them, ramped linearly at the edges; Insertion's noise still stops
    before its precise phase. A window-noise replay still records the plan and completes the task."""
    # 300 steps: the step index is the TIMING_STEPS index. TransferCube's windows: (0, 50), (120, 165).
    env = experts.noise_envelope("transfer_cube", 300, 0.01, 0.03)
    np.testing.assert_allclose(env[[0, 20, 40, 130, 155]], 0.03)
    np.testing.assert_allclose(env[[50, 80, 110, 120, 165, 250]], 0.01)
    np.testing.assert_allclose(env[45], 0.015)  # halfway down the ramp: 0.03 x 0.5, above the 0.01 base
    ins = experts.noise_envelope("insertion", 300, 0.01, 0.03)
    np.testing.assert_allclose(ins[[10, 60]], 0.03)
    assert np.all(ins[175:] == 0) and ins[100] == 0.01
    offsets = np.stack([experts.joint_noise("transfer_cube", s, 300, 0.01, 0.03) for s in range(64)])
    arms = offsets[..., experts.ARM_JOINTS]
    assert 0.025 < arms[:, :40].std() < 0.035 and 0.025 < arms[:, 130:155].std() < 0.035
    assert 0.008 < arms[:, 60:110].std() < 0.012 and 0.008 < arms[:, 175:].std() < 0.012
    assert np.all(offsets[..., [6, 13]] == 0)
    # With window_noise 0 (or below the base) the offsets are the v7 demos' schedule, computed here
    # independently: an AR(1) of std 0.01 from the episode's stream, faded over NOISE_FADE before NOISE_UNTIL.
    rng, rho = np.random.default_rng([3, 0x6E6F697365]), experts.NOISE_CORRELATION
    old, x = np.zeros((400, 14)), rng.normal(size=12) * 0.01
    for t in range(400):
        x = rho * x + np.sqrt(1 - rho**2) * 0.01 * rng.normal(size=12)
        old[t, experts.ARM_JOINTS] = x
    s = 400 / experts.TIMING_STEPS
    old *= np.clip((experts.NOISE_UNTIL["insertion"] * s - np.arange(400)) / (experts.NOISE_FADE * s), 0, 1)[:, None]
    for window in (0.0, 0.005):
        np.testing.assert_allclose(experts.joint_noise("insertion", 3, 400, 0.01, window), old, rtol=0, atol=1e-12)
    clean = experts.run_expert(make_env(mode="hard", cameras=()), 4)
    noisy = experts.run_expert(make_env(mode="hard", cameras=()), 4, noise=0.01, window_noise=0.03)
    np.testing.assert_array_equal(noisy.actions, clean.actions)
    assert noisy.success


def test_noisy_demo_executes_offset_commands_and_records_the_plan(make_env):
    """Watched at the env's step: per step, the state the env was in and the joint commands the simulator was
    then given (its ctrl). The recorded states are the former; the recorded actions are the clean plan; the
    executed arm commands are the plan offset by smooth noise of the requested scales (TransferCube: 0.01 rad
    outside its free-motion windows, 0.03 inside; 400 steps, so the windows (0, 50) and (120, 165) of 300
    steps are steps 0-67 and 160-220, ramped over 13 steps inside each edge), the grippers' exactly."""
    arm_ctrl = np.r_[0:6, 8:14]  # the simulator's actuators: 6 arm joints and 2 fingers per arm
    window_core = np.r_[0:53, 174:207]
    between = np.r_[80:147, 234:400]
    offsets = []
    for seed in (2, 3):
        env = make_env(cameras=())
        seen, ctrl = [], []
        step = env.step

        def watched_step(action, env=env, step=step, seen=seen, ctrl=ctrl):
            seen.append(env.state())
            result = step(action)
            ctrl.append(env.data.ctrl.copy())
            return result

        env.step = watched_step
        ep = experts.run_expert(env, seed, noise=0.01, window_noise=0.03)
        ctrl = np.stack(ctrl)
        assert len(seen) == len(ctrl) == len(ep.actions) == 400, seed
        np.testing.assert_array_equal(ep.states, np.stack(seen))
        np.testing.assert_array_equal(ep.actions, experts.plan("transfer_cube", seed, env.scene, 400))
        # The fingers get the recorded gripper command (normalised 0 closed .. 1 open, as metres).
        lo, hi = 0.01844, 0.05800
        for g, (a, b) in ((6, (6, 7)), (13, (14, 15))):
            np.testing.assert_allclose(ctrl[:, a], lo + ep.actions[:, g].astype(np.float64) * (hi - lo),
                                       rtol=0, atol=1e-12)
            np.testing.assert_allclose(ctrl[:, b], -ctrl[:, a], rtol=0, atol=0)
        offsets.append(ctrl[:, arm_ctrl] - ep.actions[:, experts.ARM_JOINTS])
    offsets = np.stack(offsets)  # [seed, step, joint]
    rms = lambda x: float(np.sqrt(np.mean(x**2)))  # noqa: E731
    assert 0.022 < rms(offsets[:, window_core]) < 0.038, rms(offsets[:, window_core])
    assert 0.008 < rms(offsets[:, between]) < 0.012, rms(offsets[:, between])
    assert abs(offsets[:, between].mean()) < 0.004, offsets[:, between].mean()
    # Smooth: successive offsets are strongly correlated (an AR(1) of 0.95 per step), not white noise.
    corr = np.corrcoef(offsets[:, 1:].ravel(), offsets[:, :-1].ravel())[0, 1]
    assert corr > 0.85, corr


@pytest.mark.parametrize("mode", ["easy", "hard"])
def test_mirrored_transfer_is_a_new_task_its_expert_completes(make_env, mode):
    """The downstream task: the cube starts on the left half, the left arm picks it and the right arm ends
    holding it lifted (the mirrored ladder's top reward); its prompt is not a base prompt."""
    from priorvla_jax.sim.aloha import env as env_lib

    env = make_env(task="transfer_cube_mirrored", mode=mode, cameras=())
    for seed in (0, 1):
        ep = experts.run_expert(env, seed)
        assert ep.success and ep.max_reward == 4, (mode, seed, ep.max_reward)
        box = env.object_poses()[0]
        assert box[0] > 0.05 and box[2] > 0.1, box  # at the end it is lifted, right of the middle: handed over
        assert env._contacts.reward(env.data) == 4  # and the right gripper still holds it
    assert env_lib.sample_object_poses("transfer_cube_mirrored", 3)[0, 0] < 0
    np.testing.assert_array_equal(env_lib.sample_object_poses("transfer_cube_mirrored", 3)[0, 1:],
                                  env_lib.sample_object_poses("transfer_cube", 3)[0, 1:])
    assert env_lib.PROMPTS["transfer_cube_mirrored"] not in {env_lib.PROMPTS[t] for t in ("transfer_cube", "insertion")}
