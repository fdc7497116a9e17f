"""Meta-World's noise-injected (DART) demos: the executed action is the expert's plus Gaussian noise of the
requested scale on the hand motion, while the recorded action is the clean expert's at the state reached."""

from __future__ import annotations

import numpy as np

from priorvla_jax.sim.metaworld import env as env_lib
from priorvla_jax.sim.metaworld import experts, scenes

TASK, POLICY, SEEDS, NOISE = "handle-press", "SawyerHandlePressV3Policy", (3, 4, 5), 0.1


def test_noisy_demo_executes_noise_and_records_the_clean_expert():
    """Meta-World's own env is watched: per step, the full observation the expert acted on and the action
    Meta-World's step was given. The recorded states and actions are checked against the former with
    Meta-World's scripted policy itself, the executed actions' offsets against the noise's distribution."""
    import metaworld.policies

    env = env_lib.MetaWorldEnv(env_lib.MetaWorldConfig(task=TASK, cameras=(), scene=scenes.SceneConfig(mode="easy")))
    policy = getattr(metaworld.policies, POLICY)()
    deltas, lagged = [], []
    try:
        env.reset(SEEDS[0])  # builds Meta-World's env, so that its step can be watched (Easy resets keep it)
        inner = env._env
        step = inner.step
        seen, executed = [], []

        def watched_step(action):
            seen.append(env.full_obs.copy())  # the full observation the expert acted on
            executed.append(np.array(action, np.float64))  # what Meta-World's env is given
            return step(action)

        inner.step = watched_step
        for seed in SEEDS:
            seen.clear()
            executed.clear()
            ep = experts.run_expert(env, seed, noise=NOISE)
            assert env._env is inner
            obs, done = np.stack(seen), np.stack(executed)
            T = len(ep.actions)
            assert len(obs) == len(done) == T > 20 and ep.success, (seed, T)
            # (a) The recorded request and action: the state the env was in, and the clean expert's action
            # there, recomputed with Meta-World's scripted policy, clipped to the action space as the env does.
            np.testing.assert_array_equal(ep.states, obs[:, :4].astype(np.float32))
            clean = np.stack([np.clip(policy.get_action(o), -1.0, 1.0) for o in obs]).astype(np.float32)
            np.testing.assert_allclose(ep.actions, clean, rtol=0, atol=1e-6, err_msg=f"seed {seed}")
            # (b) The executed action: the gripper command as recorded, the hand motion offset.
            np.testing.assert_array_equal(done[:, 3], ep.actions[:, 3])
            assert np.all(np.abs(done) <= 1.0)
            offset = done[:, :3] - ep.actions[:, :3]
            inside = np.abs(done[:, :3]) < 1.0
            deltas.append(offset[inside])
            both = inside[1:] & inside[:-1]
            lagged.append(np.stack([offset[1:][both], offset[:-1][both]]))
    finally:
        env.close()
    # The hand-motion offsets are zero-mean noise of standard deviation NOISE. Entries the [-1, 1] clip cut
    # are left out: where the clean action is at a bound only noise towards the inside is kept, whose RMS is
    # still NOISE (its mean is not zero: the mean's bound is loose).
    delta = np.concatenate(deltas)
    assert delta.size > 150, delta.size
    rms = np.sqrt(np.mean(delta**2))
    assert 0.85 * NOISE < rms < 1.15 * NOISE, rms
    assert abs(delta.mean()) < 0.3 * NOISE, delta.mean()
    assert np.abs(delta).max() < 5 * NOISE and 0.2 < np.mean(np.abs(delta) > NOISE) < 0.45  # normal: 0.32
    # Fresh noise every step: successive offsets are uncorrelated.
    pairs = np.concatenate(lagged, axis=1)
    assert abs(np.corrcoef(pairs)[0, 1]) < 0.2, np.corrcoef(pairs)[0, 1]
