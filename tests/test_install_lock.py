"""requirements.lock agrees with pyproject.toml and with the installed environment.

The lock pins every transitive package for Linux x86-64 / CPython 3.11 (README: "Set-up"). These tests fail
when a dependency is added to or changed in pyproject.toml without refreshing the lock, when the lock misses
a package some locked package needs, or when the venv was not installed from the lock.
"""

import importlib.metadata
import pathlib
import tomllib

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = pathlib.Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements.lock"


def parse_lock(text: str) -> dict[str, Version]:
  """`name==version` lines of a uv/pip-compile file -> {canonical name: version}; comments skipped."""
  pins = {}
  for number, raw in enumerate(text.splitlines(), 1):
    line = raw.split("#", 1)[0].strip()
    if not line:
      continue
    req = Requirement(line)
    specs = list(req.specifier)
    if len(specs) != 1 or specs[0].operator != "==":
      raise AssertionError(f"{LOCK.name}:{number}: {raw!r} is not an exact `name==version` pin")
    name = canonicalize_name(req.name)
    if name in pins:
      raise AssertionError(f"{LOCK.name}:{number}: {name} is pinned twice")
    pins[name] = Version(specs[0].version)
  return pins


def direct_requirements() -> list[Requirement]:
  project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
  reqs = list(project["dependencies"])
  for extra in project.get("optional-dependencies", {}).values():
    reqs += extra
  return [Requirement(r) for r in reqs]


def _target_env(extra: str = "") -> dict[str, str]:
  env = default_environment()
  env.update(sys_platform="linux", platform_system="Linux", platform_machine="x86_64",
             python_version="3.11", os_name="posix", implementation_name="cpython",
             platform_python_implementation="CPython", extra=extra)
  return env


def missing_or_outside(reqs, pins, extra: str = "") -> list[str]:
  """Requirements (markers evaluated for the lock's target) that the pins do not satisfy."""
  problems = []
  for req in reqs:
    if req.marker is not None and not req.marker.evaluate(_target_env(extra)):
      continue
    name = canonicalize_name(req.name)
    if name not in pins:
      problems.append(f"{req} is not in {LOCK.name}")
    elif not req.specifier.contains(pins[name], prereleases=True):
      problems.append(f"{req} but {LOCK.name} pins {name}=={pins[name]}")
  return problems


def test_parse_lock_rejects_ranges_and_duplicates():
  assert parse_lock("a==1.0\n    # via b\nB_c==2\n") == {"a": Version("1.0"), "b-c": Version("2")}
  for bad in ("a>=1.0\n", "a==1\nA==2\n"):
    try:
      parse_lock(bad)
    except AssertionError:
      continue
    raise AssertionError(f"accepted {bad!r}")


def test_checker_flags_a_missing_and_an_outside_pin():
  pins = {"numpy": Version("2.4.6")}
  problems = missing_or_outside([Requirement("numpy<2"), Requirement("jax>=0.10")], pins)
  assert len(problems) == 2 and "numpy==2.4.6" in problems[0] and "jax" in problems[1]
  assert missing_or_outside([Requirement("pywin32; sys_platform == 'win32'")], pins) == []


def test_every_direct_dependency_is_pinned_inside_its_range():
  pins = parse_lock(LOCK.read_text())
  assert missing_or_outside(direct_requirements(), pins) == []


def test_every_locked_package_has_its_own_dependencies_locked():
  """The closure: each locked package's requirements (and those of the extras pyproject asks for)."""
  pins = parse_lock(LOCK.read_text())
  extras = {canonicalize_name(r.name): r.extras for r in direct_requirements()}
  problems = []
  for name in pins:
    if name == "priorvla-jax":
      continue
    reqs = [Requirement(r) for r in importlib.metadata.requires(name) or []]
    problems += [f"{name}: {p}" for p in missing_or_outside(reqs, pins)]
    for extra in extras.get(name, ()):
      problems += [f"{name}[{extra}]: {p}" for p in missing_or_outside(reqs, pins, extra)]
  assert problems == []


def test_the_environment_was_installed_from_the_lock():
  pins = parse_lock(LOCK.read_text())
  wrong = {name: (str(v), importlib.metadata.version(name)) for name, v in pins.items()
           if Version(importlib.metadata.version(name)) != v}
  assert wrong == {}, f"installed versions differ from {LOCK.name} (locked, installed): {wrong}"
