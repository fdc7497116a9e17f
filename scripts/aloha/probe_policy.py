"""Open-loop probes of a served ALOHA policy on scripted-expert episodes: does it imitate, and does it look?

    python serve_policy.py --config pi05_sim_base --checkpoint pretrained/pi05_sim_base --param-dtype float32 --port 8011
    python scripts/aloha/probe_policy.py --port 8011 --task transfer_cube --mode hard

Three numbers per (task, mode), on the expert's episodes of `seeds` (train-pool appearances in Hard):
- chunk error: mean |predicted chunk - the expert's next H actions| over queries every 25 steps, beside the
  error of holding the current joints (an imitating policy is far below it). Also per query step and arm
  (`chunk_error_by_step`, each arm's 7 dims): where along the episode the chunks miss, e.g. the instants an
  expert switches from one motion to the next (a grasp closing, a lift starting), which only the timing
  tells apart.
- t = 0 vision: every episode starts from the same joints, so at t = 0 only the images tell the seeds
  apart. Correlation between the predicted and the expert's per-seed deviations from the across-seed mean
  (steps 40-50 of the chunk). Near 0: the policy does not localise the object; near 1: it does.
- image swap at t = 25: images of seed i with the state of seed j; mean error to either seed's chunk. A
  policy that steers by the joint state follows j.
- one-chunk path at t = path_t: from the expert's own state, the chunk's first path_steps actions are
  executed in the simulator; where each arm's fingers end up against where the expert's own actions put
  them (mm per axis), and the slope of the height error on Hard's table height: -1 is a policy that goes to
  the average table's height whatever it sees, 0 one that sees the table. TransferCube's default t = 100
  is the right arm's final descent to the cube.

Only the expert's own observations are used (no closed loop), so the probes cost a few seconds a seed.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from priorvla_jax.serving.client import WebsocketClient
from priorvla_jax.sim.aloha import env as env_lib
from priorvla_jax.sim.aloha import experts, scenes


@dataclasses.dataclass(frozen=True)
class ProbeConfig:
    """Open-loop probes of a served ALOHA policy on the expert's own observations.

    Attributes:
        host: the policy server's host.
        port: the policy server's port.
        task: the task whose expert episodes are probed.
        mode: "easy" or "hard" (train-pool appearances: the probes are for choosing, not for reporting).
        seeds: expert episodes (validation seeds, disjoint from the demos' and from the evaluation seeds).
        size: the image size sent (the demos' and the evaluation's).
        samples: chunks averaged per query (flow sampling is stochastic).
        path_t: the one-chunk path probe's query step.
        path_steps: actions of that chunk executed.
        json_out: also write the numbers here.
    """

    host: str = "127.0.0.1"
    port: int = 8000
    task: str = "transfer_cube"
    mode: str = "hard"
    seeds: tuple[int, ...] = tuple(range(5000, 5010))
    size: int = 112
    samples: int = 3
    path_t: int = 100
    path_steps: int = 40
    json_out: str | None = None


def _request(ep: experts.Episode, t: int, state_from: experts.Episode | None = None) -> dict:
    state = (state_from or ep).states[t]
    return {"state": state, "images": {c: v[t] for c, v in ep.images.items()}, "prompt": ep.prompt}


def _chunk(client: WebsocketClient, request: dict, n: int, samples: int) -> np.ndarray:
    return np.mean([np.asarray(client.infer(request)["actions"])[:n] for _ in range(samples)], axis=0)


def _finger_points_after(env: env_lib.AlohaSimEnv, ep: experts.Episode, t: int, actions: np.ndarray) -> np.ndarray:
    """Replays the expert's first t actions of `ep`, then `actions`; -> each arm's finger point [2, 3] (m)."""
    env.reset(ep.seed)
    for a in np.concatenate([ep.actions[:t], actions]):
        env.step(a)
    return env.finger_points()


def probe(config: ProbeConfig) -> dict:
    scene = scenes.SceneConfig(mode=config.mode, pool="train") if config.mode == "hard" else scenes.SceneConfig()
    env = env_lib.AlohaSimEnv(env_lib.SimConfig(task=config.task, height=config.size, width=config.size, scene=scene))
    episodes = [experts.run_expert(env, s) for s in config.seeds]
    env.close()
    out = {"task": config.task, "mode": config.mode, "seeds": list(config.seeds)}
    with WebsocketClient(config.host, config.port) as client:
        horizon = int(client.get_server_metadata()["action_horizon"])
        err, hold, by_step = [], [], {}
        for ep in episodes:
            for t in range(0, len(ep.actions) - horizon // 2, 25):
                target = ep.actions[t:t + horizon]
                diff = np.abs(_chunk(client, _request(ep, t), len(target), config.samples) - target)
                err.append(diff.mean())
                hold.append(np.abs(ep.states[t] - target).mean())
                by_step.setdefault(t, []).append([diff[:, :7].mean(), diff[:, 7:].mean()])  # left arm, right arm
        out["chunk_error"], out["hold_error"] = float(np.mean(err)), float(np.mean(hold))
        out["chunk_error_by_step"] = {str(t): np.mean(v, axis=0).round(4).tolist() for t, v in by_step.items()}

        pred = np.stack([_chunk(client, _request(ep, 0), horizon, config.samples) for ep in episodes])[:, 40:50]
        expert = np.stack([ep.actions[:horizon] for ep in episodes])[:, 40:50]
        dp, de = (pred - pred.mean(0)).ravel(), (expert - expert.mean(0)).ravel()
        norm = np.sqrt((dp @ dp) * (de @ de))
        out["t0_correlation"] = float(dp @ de / norm) if norm > 0 else 0.0  # one chunk for every seed: blind

        to_image, to_state = [], []
        for i, a in enumerate(episodes):
            for j, b in enumerate(episodes[: min(len(episodes), 4)]):
                if i != j:
                    p = _chunk(client, _request(a, 25, state_from=b), horizon, config.samples)
                    to_image.append(np.abs(p - a.actions[25:25 + horizon]).mean())
                    to_state.append(np.abs(p - b.actions[25:25 + horizon]).mean())
        out["swap_error_to_image_seed"], out["swap_error_to_state_seed"] = float(np.mean(to_image)), float(np.mean(to_state))

        t, n = config.path_t, config.path_steps
        if not 0 <= t <= len(episodes[0].actions) - n or not 0 < n <= horizon:
            raise ValueError(f"path_t={t} / path_steps={n}: need 0 < path_steps <= H = {horizon} and the chunk "
                             f"inside the {len(episodes[0].actions)}-step episode")
        physics = env_lib.AlohaSimEnv(env_lib.SimConfig(task=config.task, cameras=(), scene=scene))
        errors, table_dz = [], []
        for ep in episodes:
            chunk = _chunk(client, _request(ep, t), n, config.samples)
            errors.append(_finger_points_after(physics, ep, t, chunk) - _finger_points_after(physics, ep, t, ep.actions[t:t + n]))
            table_dz.append(physics.scene.table_dz)
        physics.close()
    errors, table_dz = np.asarray(errors), np.asarray(table_dz)  # [seeds, arm, xyz] m, [seeds] m
    out["path_error_mm"] = {arm: (1000 * np.abs(errors[:, i]).mean(0)).round(1).tolist() for i, arm in enumerate(("left", "right"))}
    dz = table_dz - table_dz.mean()
    out["path_z_error_slope_on_table_height"] = (
        {arm: float(dz @ (errors[:, i, 2] - errors[:, i, 2].mean()) / (dz @ dz)) for i, arm in enumerate(("left", "right"))}
        if dz @ dz > 0 else None)  # Easy: one table height
    return out


def main(config: ProbeConfig) -> None:
    r = probe(config)
    print(f"{r['task']} {r['mode']} ({len(r['seeds'])} seeds):")
    print(f"  chunk error {r['chunk_error']:.4f} rad (holding still: {r['hold_error']:.4f})")
    print("  chunk error by query step, left / right arm: " + ", ".join(
        f"{t}: {left:.3f}/{right:.3f}" for t, (left, right) in r["chunk_error_by_step"].items()))
    print(f"  t = 0 vision: correlation of per-seed deviations {r['t0_correlation']:+.2f} (0: blind, 1: localises)")
    print(f"  image swap at t = 25: error to the image's seed {r['swap_error_to_image_seed']:.4f}, "
          f"to the state's seed {r['swap_error_to_state_seed']:.4f}")
    print(f"  one chunk from t = {config.path_t}, {config.path_steps} steps: finger error (mm, x/y/z) {r['path_error_mm']}")
    if r["path_z_error_slope_on_table_height"] is not None:
        slopes = {arm: round(v, 2) for arm, v in r["path_z_error_slope_on_table_height"].items()}
        print(f"  height error per table height {slopes} (-1: ignores the table's height, 0: sees it)")
    if config.json_out:
        with open(config.json_out, "w") as f:
            json.dump(r, f, indent=1)


if __name__ == "__main__":
    from priorvla_jax.errors import run_cli

    run_cli(ProbeConfig, prog="aloha/probe_policy.py", then=main)
