"""Scripted-expert demonstrations for TransferCube / Insertion, written as one LeRobot v3.0 dataset.

Per task, episodes are seeds start_seed, start_seed + 1, ...; only successful ones are kept, until
`num_episodes` successes per task (or `max_attempts` seeds). Resumable: every finished seed (success or
failure) is staged under `<root>.staging/` and is not redone on a rerun; the dataset is written from the
staged episodes at the end. Each episode carries its task's prompt, so one dataset can mix both tasks.

What a writer may delete: only what it made itself. The dataset is written into `<root>.staging/partial/`
and renamed to `<root>` once finished, so `<root>` is either absent, a finished dataset or the user's; a
`<root>` that is neither absent, empty nor a finished dataset is refused (`DemoFolderError`), as is a
`<root>.staging/` that holds files but no writer's settings.json.
"""

from __future__ import annotations

from collections.abc import Iterator
import contextlib
import dataclasses
import json
import pathlib
import shutil

import numpy as np

from priorvla_jax.data import demo_meta
from priorvla_jax.errors import SettingError, UserError

IMAGE_WRITER_THREADS = 2


class DemoFolderError(UserError, FileExistsError):
    """A demo writer's folder holds something it did not make (the user's files are never deleted)."""


class StagingSettingsError(UserError, ValueError):
    """A staging folder was made with other settings than a rerun asks for."""


def staging_dir(root: pathlib.Path) -> pathlib.Path:
    """Where the finished seeds of the dataset at `root` are staged."""
    return root.parent / f"{root.name}.staging"


SETTINGS = "settings.json"  # in the staging folder: what its episodes were made with; marks it as a writer's
OWNER = "writer.json"  # marks a staging folder made by a writer called without settings (write_dataset alone)
PARTIAL = "partial"  # in the staging folder: the dataset being written, renamed to root when finished


def _is_writers(staging: pathlib.Path) -> bool:
    return (staging / SETTINGS).is_file() or (staging / OWNER).is_file()


def is_complete(root: pathlib.Path) -> bool:
    """Whether `root` holds a finished dataset (written whole, then renamed into place)."""
    return (pathlib.Path(root) / "meta" / "info.json").is_file()


def check_writable(out: pathlib.Path) -> None:
    """Refuses (DemoFolderError) a dataset root or staging folder a writer did not make: `out` must be absent,
    an empty folder or a finished dataset; its staging folder absent, empty or holding a writer's settings."""
    out = pathlib.Path(out)
    if out.exists() and not is_complete(out) and (not out.is_dir() or any(out.iterdir())):
        raise DemoFolderError(f"{out} exists and is not a finished LeRobot dataset (no meta/info.json); a demo "
                              f"writer never deletes what it did not make: pass another root, or move {out} away")
    staging = staging_dir(out)
    if staging.exists() and not _is_writers(staging) and (not staging.is_dir() or any(staging.iterdir())):
        raise DemoFolderError(f"{staging} exists but holds no demo writer's {SETTINGS}; a demo writer never deletes "
                              f"what it did not make: pass another root, or move {staging} away")


@contextlib.contextmanager
def publishing(root: pathlib.Path) -> Iterator[pathlib.Path]:
    """Yields the folder to write the dataset of `root` into (`<root>.staging/partial/`, a killed run's
    leftover removed: the writer made it); when the block finishes, that folder becomes `root`."""
    root = pathlib.Path(root)
    check_writable(root)
    staging = staging_dir(root)
    staging.mkdir(parents=True, exist_ok=True)
    if not _is_writers(staging):
        (staging / OWNER).write_text(json.dumps({"dataset": str(root)}))
    partial = staging / PARTIAL
    if partial.exists():
        shutil.rmtree(partial)
    yield partial
    check_writable(root)  # nothing appeared at root meanwhile
    if root.is_dir():
        root.rmdir()  # empty (checked): the rename needs the name free
    partial.rename(root)


# In the staging folder: the wall time the dataset took, over the calls that simulated and wrote it.
ELAPSED_FILE = "elapsed.json"


def demo_seconds(root: pathlib.Path) -> float | None:
    """Seconds that simulating and writing the dataset at `root` took (None: not recorded)."""
    path = staging_dir(pathlib.Path(root)) / ELAPSED_FILE
    return json.loads(path.read_text())["seconds"] if path.is_file() else None


def record_seconds(root: pathlib.Path, seconds: float) -> None:
    """Adds a call's `seconds` to the time recorded for the dataset at `root`."""
    total = (demo_seconds(root) or 0.0) + seconds
    (staging_dir(pathlib.Path(root)) / ELAPSED_FILE).write_text(json.dumps({"seconds": round(total, 1)}))


def stage_path(staging: pathlib.Path, task: str, seed: int) -> pathlib.Path:
    return staging / f"{task}_seed_{seed:010d}.npz"


def staged_seeds(root: pathlib.Path, task: str) -> list[int]:
    """The seeds of `task` simulated for the dataset at `root` (successes and failures), sorted."""
    return sorted(int(p.stem.rsplit("_", 1)[1]) for p in staging_dir(root).glob(f"{task}_seed_*.npz"))


def open_staging(out: pathlib.Path, settings: dict, *, fixup=None, hint=None) -> pathlib.Path | None:
    """The staging folder of the dataset at `out`, made with `settings` (refused when something else is staged
    there, a finished dataset included: other data is never reused), or None when the dataset is complete.
    A root or staging folder the writer did not make is refused (check_writable); nothing is deleted here.

    fixup: staged settings -> settings (defaults of keys older stagings lack); hint: (staged, settings) ->
    text appended to the refusal."""
    out = pathlib.Path(out)
    staging = staging_dir(out)
    settings_file = staging / SETTINGS
    staged = json.loads(settings_file.read_text()) if settings_file.is_file() else None
    if staged is not None and fixup is not None:
        staged = fixup(staged)
    if staged is not None and staged != settings:
        changed = sorted(k for k in staged.keys() | settings.keys() if staged.get(k) != settings.get(k))
        raise StagingSettingsError(
            f"{staging} was staged with other settings ({', '.join(f'{k}: {staged.get(k)!r}' for k in changed)}; "
            f"asked for {', '.join(f'{k}: {settings.get(k)!r}' for k in changed)})"
            f"{hint(staged, settings) if hint else ''}: use another root, or delete {out} and {staging}")
    check_writable(out)
    if is_complete(out):
        print(f"dataset already complete at {out}; nothing to do")
        return None
    staging.mkdir(parents=True, exist_ok=True)
    settings_file.write_text(json.dumps(settings))
    return staging


def stage_until(staging: pathlib.Path, name: str, seeds, num_episodes: int, run) -> list[int]:
    """Stages the episodes `run(seed)` of `name` in seed order (reusing staged ones) until `num_episodes` of
    them succeeded; returns the successful seeds."""
    kept = []
    for seed in seeds:
        path = stage_path(staging, name, seed)
        if not path.is_file():
            save_staged(path, run(seed))
        with np.load(path) as z:
            if bool(z["success"]):
                kept.append(seed)
        if len(kept) == num_episodes:
            break
    return kept


def save_staged(path: pathlib.Path, ep) -> None:
    tmp = path.with_suffix(".tmp.npz")
    arrays = {f"image_{c}": v for c, v in ep.images.items()} if ep.success else {}  # failures: no pixels
    np.savez_compressed(tmp, states=ep.states, actions=ep.actions, success=ep.success, prompt=ep.prompt, **arrays)
    tmp.replace(path)  # atomic: a killed run never leaves a half-written episode


def read_staged(path: pathlib.Path, cameras: tuple[str, ...]) -> tuple[str, np.ndarray, np.ndarray, dict]:
    """(prompt, states [T, S], actions [T, A], {camera: images [T, H, W, 3]}) of a staged episode, checked.

    Any state and action sizes (ALOHA's 14, Meta-World's 4-D actions) and any camera names: the dataset's
    features are whatever the staged episodes hold."""
    with np.load(path) as z:  # each z[key] decompresses the whole array: read every array once
        missing = [k for k in ("prompt", "states", "actions", *(f"image_{c}" for c in cameras)) if k not in z.files]
        if missing:
            raise SettingError(f"staged episode {path} lacks {missing}: expected prompt, states [T, S], actions "
                             f"[T, A] and image_<camera> [T, 3, H, W] for the cameras {list(cameras)}")
        prompt, states, actions = str(z["prompt"]), z["states"], z["actions"]
        images = {c: z[f"image_{c}"] for c in cameras}
    n = len(states)
    if states.ndim != 2 or actions.ndim != 2 or len(actions) != n or n == 0:
        raise SettingError(f"staged episode {path}: expected states [T, S] and actions [T, A] with the same T > 0, "
                         f"got {states.shape} and {actions.shape}")
    for c, img in images.items():
        if img.dtype != np.uint8 or img.ndim != 4 or img.shape[:2] != (n, 3):
            raise SettingError(f"staged episode {path}: expected image_{c} uint8 [{n}, 3, H, W], got {img.dtype} "
                             f"{img.shape}")
    # Channel-last per frame, as LeRobot's image features are stored (height, width, channels).
    return prompt, states.astype(np.float32), actions.astype(np.float32), {
        c: img.transpose(0, 2, 3, 1) for c, img in images.items()}


@dataclasses.dataclass(frozen=True)
class Layout:
    """The dataset's feature names: LeRobot's convention by default; a benchmark whose public data uses other
    names (openpi's LIBERO data: image, wrist_image, state, actions) gives its own, so that its configs read
    ours as they read theirs.

    Attributes:
        image_key: a camera's image feature, "{camera}" replaced by the camera's name.
        state_key: the state feature.
        action_key: the action feature.
        image_names: the image features' axis names.
        state_names: the state feature's names (None: unnamed).
        action_names: the action feature's names (None: unnamed).
    """

    image_key: str = "observation.images.{camera}"
    state_key: str = "observation.state"
    action_key: str = "action"
    image_names: tuple[str, ...] = ("height", "width", "channels")
    state_names: tuple[str, ...] | None = None
    action_names: tuple[str, ...] | None = None


LEROBOT = Layout()


def _features(states: np.ndarray, actions: np.ndarray, images: dict, layout: Layout) -> dict:
    """LeRobot features of one episode's arrays (as read_staged returns them)."""
    names = lambda n: None if n is None else list(n)  # noqa: E731  (LeRobot stores lists)
    return {
        **{layout.image_key.format(camera=c): {"dtype": "image", "shape": img.shape[1:],
                                               "names": list(layout.image_names)} for c, img in images.items()},
        layout.state_key: {"dtype": "float32", "shape": states.shape[1:], "names": names(layout.state_names)},
        layout.action_key: {"dtype": "float32", "shape": actions.shape[1:], "names": names(layout.action_names)},
    }


def write_dataset(root: pathlib.Path, staged: list[pathlib.Path], cameras: tuple[str, ...], repo_id: str, *,
                  fps: float, layout: Layout = LEROBOT) -> None:
    """LeRobot v3.0 dataset (lerobot's own writer) from staged successful episodes, in the given order.

    Frame t of an episode holds the request seen before step t (its state and images) and the action taken
    at t; the features (state and action sizes, image sizes) are the first episode's, and every other
    episode must have the same. fps: the simulator's control rate (the benchmark's). layout: the feature
    names. Written into the staging folder, then renamed to `root` (publishing)."""
    if not staged:
        raise SettingError(f"no staged episodes to write to {root}")
    with publishing(root) as partial:
        _write_lerobot(partial, staged, tuple(cameras), repo_id, fps, layout)
        if (settings := staging_dir(root) / SETTINGS).is_file():  # the dataset names its own tasks
            shutil.copyfile(settings, partial / demo_meta.PATH)


def _write_lerobot(root: pathlib.Path, staged: list[pathlib.Path], cameras: tuple[str, ...], repo_id: str,
                   fps: float, layout: Layout) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds, features = None, None
    for path in staged:
        prompt, states, actions, images = read_staged(path, cameras)
        if ds is None:
            features = _features(states, actions, images, layout)
            # PNG encoding on writer threads overlaps the rest of LeRobot's per-frame work.
            ds = LeRobotDataset.create(repo_id, fps=fps, features=features, root=root, use_videos=False,
                                       image_writer_threads=IMAGE_WRITER_THREADS)
        elif (shapes := _features(states, actions, images, layout)) != features:
            raise SettingError(f"staged episode {path} has the features {shapes}, expected the first episode's "
                             f"({staged[0]}) {features}")
        for t in range(len(states)):
            frame = {layout.image_key.format(camera=c): images[c][t] for c in cameras}
            frame[layout.state_key] = states[t]
            frame[layout.action_key] = actions[t]
            frame["task"] = prompt
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
