"""Concurrent clients are all answered correctly: 8 clients x 20 requests with distinct noise seeds and
states against the micro-batching aloha server; every reply equals `Policy.infer` on the same request."""

from __future__ import annotations

import concurrent.futures

import numpy as np

N_CLIENTS = 8
N_REQUESTS = 20
# Parameters are bfloat16, activations float32 (tiny config): a request batched with others differs from
# the same request alone only by float32 summation order, far below this.
ATOL = 1e-5


def _request(base: dict, client: int, i: int) -> dict:
    rng = np.random.default_rng([client, i])
    state = (base["state"] + rng.normal(0, 0.2, base["state"].shape)).astype(np.float32)
    return {**base, "state": state, "noise_seed": 1_000 * client + i}


def test_concurrent_clients_get_their_own_replies(aloha_server, aloha_request, reference_policy):
    def run_client(client: int) -> list[tuple[dict, dict]]:
        out = []
        with aloha_server.connect() as conn:
            for i in range(N_REQUESTS):
                req = _request(aloha_request, client, i)
                out.append((req, conn.infer(req)))
        return out

    with concurrent.futures.ThreadPoolExecutor(N_CLIENTS) as pool:
        results = [r for f in [pool.submit(run_client, c) for c in range(N_CLIENTS)] for r in f.result()]

    assert len(results) == N_CLIENTS * N_REQUESTS
    batch_sizes = []
    served = np.stack([reply["actions"] for _, reply in results])
    for req, reply in results:
        batch_sizes.append(reply["policy_timing"]["batch_size"])
        want = reference_policy.infer(req)["actions"]
        np.testing.assert_allclose(reply["actions"], want, atol=ATOL, rtol=0, err_msg=f"seed {req['noise_seed']}")
    # Distinct inputs give distinct actions, so a mixed-up reply could not pass by accident.
    flat = served.reshape(len(results), -1)
    gaps = np.abs(flat[:, None, :] - flat[None, :, :]).max(-1) + np.eye(len(results)) * 1e9
    assert gaps.min() > 100 * ATOL
    # The server micro-batches (--max-batch 4): replies were really computed next to other clients' requests.
    assert max(batch_sizes) > 1, f"no micro-batch formed: {sorted(set(batch_sizes))}"
