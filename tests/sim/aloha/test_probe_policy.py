"""scripts/aloha/probe_policy.py against stub servers whose answers are known: the scripted expert's own
chunks (every probe at its ideal) and holding the current joints."""

import numpy as np

from scripts.aloha import probe_policy as probe_lib

SEEDS = (5000, 5001)
H = 50


def _expert_episodes(make_env):
    """The scripted expert's episodes of SEEDS, as the probe (size 16, Hard) records them."""
    from priorvla_jax.sim.aloha import experts

    env = make_env(mode="hard", size=16)
    return [experts.run_expert(env, seed) for seed in SEEDS]


def _expert_lookup(episodes):
    """{(state, top image) bytes: the expert's next H actions} over the probed episodes (at t = 0 only the
    image tells the seeds apart)."""
    table = {}
    for ep in episodes:
        padded = np.concatenate([ep.actions, np.repeat(ep.actions[-1:], H, 0)])
        for t, state in enumerate(ep.states):
            table.setdefault(_key(state, ep.images["cam_high"][t]), padded[t:t + H])
            table.setdefault(_key(state), padded[t:t + H])  # the image swap's mixed requests: follow the state
    return table


def _key(state, image=None) -> bytes:
    return np.asarray(state, np.float32).tobytes() + (b"" if image is None else np.asarray(image, np.uint8).tobytes())


def _lookup(table, request):
    return table.get(_key(request["state"], request["images"]["cam_high"]), table[_key(request["state"])])


def test_probe_scores_the_experts_own_chunks_as_perfect_and_holding_still_as_not(stub, make_env):
    episodes = _expert_episodes(make_env)
    table = _expert_lookup(episodes)
    expert = stub(lambda i, r: _lookup(table, r), horizon=H)
    cfg = probe_lib.ProbeConfig(port=expert.port, seeds=SEEDS, size=16, samples=1)
    r = probe_lib.probe(cfg)
    assert r["chunk_error"] < 1e-7 and r["hold_error"] > 0.01
    assert [int(t) for t in r["chunk_error_by_step"]] == list(range(0, 400 - H // 2, 25))
    assert max(max(v) for v in r["chunk_error_by_step"].values()) < 1e-7
    assert r["t0_correlation"] > 0.999
    assert r["swap_error_to_state_seed"] < 1e-7 < r["swap_error_to_image_seed"]  # it steers by the state alone
    # Its chunk replays the expert's path exactly: no finger error, so no dependence on the table's height.
    assert max(max(v) for v in r["path_error_mm"].values()) < 1e-6
    assert all(abs(v) < 1e-6 for v in r["path_z_error_slope_on_table_height"].values())

    hold = stub(lambda i, r: np.repeat(np.asarray(r["state"], np.float32)[None], H, 0), horizon=H)
    r = probe_lib.probe(probe_lib.ProbeConfig(port=hold.port, seeds=SEEDS, size=16, samples=1))
    # From t = 100 the expert's right arm descends onto the cube: a policy that holds still ends centimetres off.
    assert r["path_error_mm"]["right"][2] > 10 and r["chunk_error"] > 0.01
    # Holding still misses by each arm's own motion over the next H steps, computed here from the episodes.
    for t, (left, right) in r["chunk_error_by_step"].items():
        t = int(t)
        moved = np.mean([np.abs(ep.actions[t:t + H] - ep.states[t]).reshape(-1, 2, 7).mean(axis=(0, 2)) for ep in episodes], axis=0)
        np.testing.assert_allclose([left, right], moved, atol=1e-4)
    # The arms move differently (so the split above is checked, not two copies of one number).
    assert max(abs(left - right) for left, right in r["chunk_error_by_step"].values()) > 0.03
