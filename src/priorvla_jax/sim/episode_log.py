"""The resumable record of an evaluation: one JSON line per finished episode, and the settings that define
the episodes (a rerun into the same folder with other settings, or with another policy, is refused)."""

from __future__ import annotations

import json
import pathlib

from priorvla_jax.errors import UserError

EPISODES_FILE = "episodes.jsonl"
SETTINGS_FILE = "settings.json"


def load_records(out_dir: pathlib.Path) -> dict[tuple[str, str, int], dict]:
    """Finished episodes by (task, mode, seed). A truncated last line (a killed run) is ignored."""
    path = out_dir / EPISODES_FILE
    records = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue
            records[(r["task"], r["mode"], int(r["seed"]))] = r
    return records


def append_record(out_dir: pathlib.Path, record: dict) -> None:
    path = out_dir / EPISODES_FILE
    # A line cut short by a killed run is dropped by load_records; start on a fresh line after it.
    prefix = "\n" if path.is_file() and path.stat().st_size and not path.read_bytes().endswith(b"\n") else ""
    with open(path, "a") as f:
        f.write(prefix + json.dumps(record) + "\n")
        f.flush()


# Recorded in settings.json beside the settings, but not part of what must match on resume: the tasks an
# evaluation defaults to (a rerun without --tasks runs the same ones; other tasks may be added) and the
# policy's identity (checked on its own, with a message that says which policies differ).
UNCOMPARED = ("tasks", "policy")


class SettingsMismatchError(UserError, ValueError):
    """An evaluation folder holds episodes run with other settings, or of another policy."""


def bound_settings(out_dir: pathlib.Path) -> dict | None:
    """The settings.json the folder's logged episodes were run with; None for a new folder, or one without
    episodes (a first attempt that failed before its first episode finished binds nothing)."""
    path = out_dir / SETTINGS_FILE
    return json.loads(path.read_text()) if path.is_file() and load_records(out_dir) else None


def check_settings(out_dir: pathlib.Path, settings: dict) -> None:
    """Refuses (SettingsMismatchError) a folder whose logged episodes were run with other settings."""
    bound = bound_settings(out_dir)
    if bound is None:
        return
    recorded = {k: v for k, v in bound.items() if k not in UNCOMPARED}
    asked = {k: v for k, v in settings.items() if k not in UNCOMPARED}
    if recorded != asked:
        changed = sorted(k for k in recorded.keys() | asked.keys() if recorded.get(k) != asked.get(k))
        raise SettingsMismatchError(
            f"{out_dir} holds episodes run with other settings ({', '.join(f'{k}: {recorded.get(k)!r}' for k in changed)}"
            f"; asked for {', '.join(f'{k}: {asked.get(k)!r}' for k in changed)}): use another out_dir, or delete it")


def _policy_text(identity: dict | None) -> str:
    if not identity:
        return "a policy that did not say which it is"
    return (f"{identity.get('config_name')} from {identity.get('checkpoint') or 'parameters given in process'} "
            f"({identity.get('param_dtype')}, {identity.get('num_steps')} denoising steps, parameter digest "
            f"{identity.get('params_digest')})")


def check_policy(out_dir: pathlib.Path, identity: dict | None) -> None:
    """Refuses (SettingsMismatchError) to add episodes of a policy other than the one the folder's logged
    episodes were run with (`identity`: what the server's metadata says, its "policy_id"; None: a server that
    does not say, e.g. openpi's, accepted where the folder pinned none)."""
    pinned = (bound_settings(out_dir) or {}).get("policy")
    if pinned is not None and pinned != identity:
        raise SettingsMismatchError(
            f"{out_dir} holds episodes of {_policy_text(pinned)}, but the policy asked now is {_policy_text(identity)}; "
            f"a folder never mixes two policies: use another out_dir, or evaluate the policy it holds")


def record_settings(out_dir: pathlib.Path, settings: dict, *, tasks=None, identity: dict | None = None) -> None:
    """Writes settings.json (with the default tasks and the policy's identity, where known) once the folder
    holds an episode, or when it has none yet; a pinned identity is kept."""
    path = out_dir / SETTINGS_FILE
    old = bound_settings(out_dir) or {}
    extra = {"tasks": list(tasks) if tasks is not None else old.get("tasks"),
             "policy": old.get("policy") if old.get("policy") is not None else identity}
    out = {**settings, **{k: v for k, v in extra.items() if v is not None}}
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(out, indent=1))
    tmp.replace(path)
