"""LeRobot source + loader: shapes, dtypes, masks, chunk padding at episode ends, prompts from tasks,
determinism in (seed, step), host sharding, workers, episode selection, and missing-dataset errors."""

import json

import numpy as np
import pytest

from priorvla_jax.data.batch import Observation, validate_batch
from priorvla_jax.data.compute_norm_stats import compute_stats
from priorvla_jax.data.data_config import DataConfig, LoaderConfig
from priorvla_jax.data.errors import DataKeyError, DatasetNotFoundError
from priorvla_jax.data.lerobot_source import DatasetSpec, LeRobotSource, resolve_root, select_episodes
from priorvla_jax.data.loader import DataLoader, sample_indices, sample_positions
from priorvla_jax.data.tokenizer import TINY_TOKENIZER_PATH

B = 6


@pytest.fixture(scope="module")
def data_config(tiny_dataset):
    return DataConfig(dataset=DatasetSpec(root=str(tiny_dataset.root)), policy="libero", repack=tiny_dataset.repack,
                      action_horizon=tiny_dataset.horizon, tokenizer_path=str(TINY_TOKENIZER_PATH), max_token_len=48)


@pytest.fixture(scope="module")
def stats(data_config):
    return compute_stats(data_config, progress=False)


@pytest.fixture(scope="module")
def loader(data_config, stats):
    return DataLoader(data_config, LoaderConfig(global_batch_size=B, seed=3), norm_stats=stats)


def _frame_facts(ds):
    """(episode, t, length, task) of every frame, in dataset order."""
    return [(ep, t, n, task) for ep, (n, task) in enumerate(ds.episodes) for t in range(n)]


def test_batch_shapes_dtypes_and_masks(loader, tiny_dataset):
    batch = loader.batch_at(0)
    validate_batch(batch, action_dim=32, action_horizon=tiny_dataset.horizon)
    assert batch["tokenized_prompt"].shape == (B, 48)
    for cam in ("base_0_rgb", "left_wrist_0_rgb", "right_wrist_0_rgb"):
        img = batch["images"][cam]
        assert img.shape == (B, 224, 224, 3) and img.dtype == np.float32
        assert img.min() >= -1.0 and img.max() <= 1.0
    assert batch["image_masks"]["base_0_rgb"].all() and batch["image_masks"]["left_wrist_0_rgb"].all()
    assert not batch["image_masks"]["right_wrist_0_rgb"].any()
    assert np.all(batch["images"]["right_wrist_0_rgb"] == -1.0)  # zero image in [-1, 1]
    # 48x64 base camera resized with padding: 168 rows of image, 28-row black bars top and bottom.
    base = batch["images"]["base_0_rgb"]
    assert np.all(base[:, :28] == -1.0) and np.all(base[:, -28:] == -1.0) and base[:, 28:196].std() > 0.1
    assert not batch["state"][:, 8:].any() and not batch["actions"][:, :, 7:].any()
    obs = Observation.from_batch(batch)
    assert obs.state is batch["state"] and set(obs.images) == set(batch["images"])


def test_chunks_padded_and_flagged_at_episode_ends(loader, tiny_dataset, stats):
    facts = _frame_facts(tiny_dataset)
    q01, q99 = stats["actions"].q01, stats["actions"].q99
    h = tiny_dataset.horizon
    seen_short_episode = False
    for step in range(8):  # 48 examples > 42 frames: covers every frame at least once
        batch = loader.batch_at(step)
        for row, idx in enumerate(loader.indices_at(step)):
            ep, t, n, task = facts[idx]
            steps = np.minimum(t + np.arange(h), n - 1)  # LeRobot repeats the last frame
            want = np.array([[tiny_dataset.action_value(ep, s, d) for d in range(7)] for s in steps])
            want_norm = (want - q01) / (q99 - q01 + 1e-6) * 2 - 1
            np.testing.assert_allclose(batch["actions"][row, :, :7], want_norm, atol=2e-5)
            np.testing.assert_array_equal(batch["action_is_pad"][row], t + np.arange(h) >= n)
            seen_short_episode |= n < h
    assert seen_short_episode
    # The 3-frame episode: even its first frame's chunk has 2 padded steps.
    first_of_short = sum(n for n, _ in tiny_dataset.episodes[:1])
    item = loader._builder.source.sample(first_of_short)
    assert item["action_is_pad"].tolist() == [False, False, False, True, True]


def test_prompt_comes_from_episode_task(loader, tiny_dataset, data_config):
    facts = _frame_facts(tiny_dataset)
    tok = data_config.make_tokenizer()
    batch = loader.batch_at(1)
    for row, idx in enumerate(loader.indices_at(1)):
        text = tok.decode(batch["tokenized_prompt"][row], batch["tokenized_prompt_mask"][row])
        assert text.startswith(f"Task: {facts[idx][3]}, State: ") and text.endswith(";\nAction: ")
        assert len(text.split("State: ")[1].split(";")[0].split(" ")) == 8  # native state dim, not 32


def test_same_seed_and_step_same_batch_and_resume(loader, data_config, stats):
    a, b = loader.batch_at(4), loader.batch_at(4)
    for key in ("state", "actions", "tokenized_prompt"):
        np.testing.assert_array_equal(a[key], b[key])
    np.testing.assert_array_equal(a["images"]["base_0_rgb"], b["images"]["base_0_rgb"])
    # A threaded loader started at step 4 (a resumed run) yields the same batches as steps 4, 5.
    threaded = DataLoader(data_config, LoaderConfig(global_batch_size=B, seed=3, num_workers=2, prefetch=3), norm_stats=stats)
    with threaded:
        got = list(threaded.iterate(start_step=4, num_steps=2))
    np.testing.assert_array_equal(got[0]["actions"], a["actions"])
    np.testing.assert_array_equal(got[1]["images"]["left_wrist_0_rgb"], loader.batch_at(5)["images"]["left_wrist_0_rgb"])
    other = DataLoader(data_config, LoaderConfig(global_batch_size=B, seed=4), norm_stats=stats)
    assert not np.array_equal(other.indices_at(4), loader.indices_at(4))


def test_sampler_visits_each_frame_once_per_epoch():
    pos = np.concatenate([sample_positions(s, global_batch_size=6) for s in range(7)])  # 42 = one epoch
    idx = sample_indices(pos, seed=0, num_samples=42)
    assert sorted(idx.tolist()) == list(range(42))
    nxt = sample_indices(np.arange(42, 84), seed=0, num_samples=42)
    assert sorted(nxt.tolist()) == list(range(42)) and not np.array_equal(nxt, idx)


def test_early_frames_repeat_within_each_epoch(data_config, stats, tiny_dataset, loader):
    facts = _frame_facts(tiny_dataset)
    cfg = LoaderConfig(global_batch_size=2, seed=3, early_frames=2, early_frame_repeat=3)
    early = DataLoader(data_config, cfg, norm_stats=stats)
    n_early = sum(min(n, 2) for n, _ in tiny_dataset.episodes)
    assert early.num_samples == len(facts) + 2 * n_early == 58
    # One epoch (29 steps of 2): each frame's visits, counted against the (episode, t) facts.
    seen = np.concatenate([early.indices_at(s) for s in range(29)])
    want = [3 if t < 2 else 1 for _, t, _, _ in facts]
    assert np.bincount(seen, minlength=len(facts)).tolist() == want
    # A batch holds the samples of its source indices, whatever the epoch's repeats.
    idx = early.indices_at(5)
    np.testing.assert_array_equal(early.batch_at(5)["actions"], loader._builder.build(idx)["actions"])
    with pytest.raises(ValueError, match="early_frame_repeat"):
        LoaderConfig(early_frames=5, early_frame_repeat=0)


def test_host_slices_concatenate_to_global_batch(data_config, stats, loader):
    parts = [DataLoader(data_config, LoaderConfig(global_batch_size=B, seed=3, host_index=h, host_count=2), norm_stats=stats)
             for h in range(2)]
    got = np.concatenate([p.batch_at(2)["actions"] for p in parts])
    np.testing.assert_array_equal(got, loader.batch_at(2)["actions"])


def test_process_workers_give_the_same_batches(data_config, stats, loader):
    cfg = LoaderConfig(global_batch_size=B, seed=3, num_workers=2, worker_type="process", prefetch=2)
    with DataLoader(data_config, cfg, norm_stats=stats) as procs:
        got = list(procs.iterate(start_step=1, num_steps=2))
    np.testing.assert_array_equal(got[1]["state"], loader.batch_at(2)["state"])
    np.testing.assert_array_equal(got[0]["images"]["base_0_rgb"], loader.batch_at(1)["images"]["base_0_rgb"])


def test_augmentation_is_pure_in_seed_and_step(data_config, stats):
    cfg = LoaderConfig(global_batch_size=2, seed=3, augment=True)
    aug = DataLoader(data_config, cfg, norm_stats=stats)
    a, b, c = aug.batch_at(0), aug.batch_at(0), aug.batch_at(1)
    np.testing.assert_array_equal(a["images"]["base_0_rgb"], b["images"]["base_0_rgb"])
    assert a["images"]["base_0_rgb"].min() >= -1 and a["images"]["base_0_rgb"].max() <= 1
    plain = DataLoader(data_config, LoaderConfig(global_batch_size=2, seed=3), norm_stats=stats).batch_at(0)
    assert not np.allclose(a["images"]["base_0_rgb"], plain["images"]["base_0_rgb"])
    assert not np.array_equal(a["images"]["base_0_rgb"], c["images"]["base_0_rgb"])


def test_augmentation_geometry_only_on_non_wrist_cameras():
    import jax.numpy as jnp

    from priorvla_jax.data.augment import augment_images, augmentation_key

    flat = jnp.full((2, 32, 32, 3), 0.2, jnp.float32)
    out = augment_images(augmentation_key(0, 0), {"base_0_rgb": flat, "left_wrist_0_rgb": flat}, jnp.arange(2))
    wrist, base = np.asarray(out["left_wrist_0_rgb"]), np.asarray(out["base_0_rgb"])
    assert np.ptp(wrist[0]) < 1e-5  # colour jitter keeps a flat image flat
    assert np.ptp(base[0]) > 0.1    # rotation brings black corners in


def test_augmentation_without_geometry_moves_no_pixel():
    import jax.numpy as jnp

    from priorvla_jax.data.augment import augment_images, augmentation_key

    # A single bright pixel on a dark image: colour jitter may change its value but never its place.
    img = np.full((2, 32, 32, 3), -0.8, np.float32)
    img[:, 9, 21] = 0.9
    images = {"base_0_rgb": jnp.asarray(img), "left_wrist_0_rgb": jnp.asarray(img)}
    key = augmentation_key(5, 3)
    out = augment_images(key, images, jnp.arange(2), geometric=False)
    for cam in images:
        for b in range(2):
            lum = np.asarray(out[cam][b]).sum(-1)
            assert np.unravel_index(lum.argmax(), lum.shape) == (9, 21), cam
            assert np.ptp(np.delete(lum.ravel(), 9 * 32 + 21)) < 1e-5, cam  # the rest stays flat
    # Same keys as the full augmentation: the wrist camera (never geometric) is identical either way.
    full = augment_images(key, images, jnp.arange(2))
    np.testing.assert_array_equal(np.asarray(full["left_wrist_0_rgb"]), np.asarray(out["left_wrist_0_rgb"]))
    lum = np.asarray(full["base_0_rgb"][0]).sum(-1)
    assert np.ptp(np.delete(lum.ravel(), 9 * 32 + 21)) > 0.1  # with geometry: black corners come in


def test_episode_selection_task_filter_and_seeded_subset(tiny_dataset, tmp_path):
    tasks = {i: [t] for i, (_, t) in enumerate(tiny_dataset.episodes)}
    sel = select_episodes(tasks, DatasetSpec(tasks=("pick up the cube",)))
    assert sel.episodes == (0, 2)
    a = select_episodes(tasks, DatasetSpec(num_episodes=2, episode_seed=7))
    assert a == select_episodes(tasks, DatasetSpec(num_episodes=2, episode_seed=7)) and len(a.episodes) == 2
    assert {select_episodes(tasks, DatasetSpec(num_episodes=2, episode_seed=s)).episodes for s in range(10)} != {a.episodes}
    saved = json.loads(a.save(tmp_path / "run" / "episodes.json").read_text())
    assert saved["episodes"] == list(a.episodes) and saved["episode_seed"] == 7
    with pytest.raises(ValueError, match="asked for 5 episodes but only 4"):
        select_episodes(tasks, DatasetSpec(num_episodes=5))
    with pytest.raises(DataKeyError, match="matches no episode"):
        select_episodes(tasks, DatasetSpec(tasks=("fly",)))
    # Through the real source: only the filtered episodes' frames are served.
    src = LeRobotSource(DatasetSpec(root=str(tiny_dataset.root), tasks=("pick up the cube",)),
                        action_horizon=tiny_dataset.horizon, action_key="action")
    assert len(src) == 12 + 20
    assert {src.sample(i)["task"] for i in range(len(src))} == {"pick up the cube"}



def test_episode_selection_per_task_subset():
    """episodes_per_task: N seeded episodes of every task (never N of the whole set), the rest as num_episodes."""
    tasks = {i: [("open", "close", "push")[i % 3]] for i in range(30)}  # 10 episodes of each task
    for seed in range(5):
        sel = select_episodes(tasks, DatasetSpec(episodes_per_task=4, episode_seed=seed))
        assert len(sel.episodes) == 12 and list(sel.episodes) == sorted(sel.episodes)
        assert sorted(sum(tasks[i] == [t] for i in sel.episodes) for t in ("open", "close", "push")) == [4, 4, 4]
        assert sel.episodes_per_task == 4 and sel.num_episodes is None
    picks = {select_episodes(tasks, DatasetSpec(episodes_per_task=4, episode_seed=s)).episodes for s in range(5)}
    assert len(picks) > 1  # the seed matters
    assert select_episodes(tasks, DatasetSpec(episodes_per_task=10)).episodes == tuple(range(30))
    sub = select_episodes(tasks, DatasetSpec(tasks=("push",), episodes_per_task=3))
    assert len(sub.episodes) == 3 and all(tasks[i] == ["push"] for i in sub.episodes)
    uneven = {**tasks, 30: ["lift"]}
    with pytest.raises(ValueError, match="fewer of these tasks .*'lift': 1"):
        select_episodes(uneven, DatasetSpec(episodes_per_task=2))
    with pytest.raises(ValueError, match="not both"):
        DatasetSpec(num_episodes=4, episodes_per_task=2)
    with pytest.raises(ValueError, match="episodes_per_task must be positive"):
        DatasetSpec(episodes_per_task=0)

def test_missing_dataset_is_an_error_naming_where_it_looked(tmp_path, monkeypatch, tiny_dataset):
    with pytest.raises(DatasetNotFoundError, match=str(tmp_path / "absent" / "meta" / "info.json")):
        resolve_root(DatasetSpec(root=str(tmp_path / "absent")))
    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "cache"))
    with pytest.raises(DatasetNotFoundError, match=str(tmp_path / "cache" / "someone" / "data")):
        resolve_root(DatasetSpec(repo_id="someone/data"))
    # A repo id resolves to the local cache.
    (tmp_path / "cache" / "me").mkdir(parents=True)
    (tmp_path / "cache" / "me" / "tiny").symlink_to(tiny_dataset.root)
    assert resolve_root(DatasetSpec(repo_id="me/tiny")) == tmp_path / "cache" / "me" / "tiny"
    old = tmp_path / "v21"
    (old / "meta").mkdir(parents=True)
    (old / "meta" / "info.json").write_text(json.dumps({"codebase_version": "v2.1"}))
    with pytest.raises(ValueError, match="convert_dataset_v21_to_v30"):
        resolve_root(DatasetSpec(root=str(old)))


def test_repack_missing_dataset_key_names_it(tiny_dataset, stats):
    bad = DataConfig(dataset=DatasetSpec(root=str(tiny_dataset.root)), policy="libero",
                     repack=((("observation/image",), "observation.images.front"), *tiny_dataset.repack[1:]),
                     action_horizon=tiny_dataset.horizon, tokenizer_path=str(TINY_TOKENIZER_PATH))
    with pytest.raises(DataKeyError, match="observation.images.front"):
        DataLoader(bad, LoaderConfig(global_batch_size=2), norm_stats=stats).batch_at(0)


def test_chunks_equal_lerobots_own_delta_timestamp_query(tiny_dataset):
    """Our in-memory chunks == LeRobotDataset(delta_timestamps=...)[i] for every frame."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    h, fps = tiny_dataset.horizon, tiny_dataset.fps
    ref = LeRobotDataset("test/tiny_libero", root=tiny_dataset.root, delta_timestamps={"action": [k / fps for k in range(h)]})
    src = LeRobotSource(DatasetSpec(root=str(tiny_dataset.root)), action_horizon=h, action_key="action")
    assert len(src) == len(ref) == 42
    for i in range(len(src)):
        want, got = ref[i], src.sample(i)
        np.testing.assert_array_equal(got["action"], want["action"].numpy())
        np.testing.assert_array_equal(got["action_is_pad"], want["action_is_pad"].numpy())
        np.testing.assert_array_equal(got["observation.images.top"], want["observation.images.top"].numpy())
        assert got["task"] == want["task"]
