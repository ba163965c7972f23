"""Shared fixtures: one generated `tiny` dataset per test session.

`tiny_raw` is an OPV2V-layout folder written by the synthetic generator;
`tiny_tfds` is the `opv2v_air` TFDS build of it. Both are made once per
pytest session and shared read-only by every test that asks for them.

Two tiers: `@pytest.mark.slow` marks the end-to-end and long tests (those that
train a model, run a study on the tiny Table II workdir, the demo's CLI or
several processes, compile the whole model to check one feature of it, or fuzz);
`pytest -m "not slow"` runs the others, the unit tests, and `pytest` runs both. A test that uses `tiny_table2` without the mark is refused at
collection, so the fast tier never waits for that fixture.

While developing, `GAIR_TEST_CACHE=DIR pytest ...` keeps `tiny_raw`, `tiny_tfds`
and `tiny_table2` in DIR and reuses them in later sessions (delete DIR after
changing the generator within one world version, the model or the training; the
generator's `WORLD_VERSION` is part of the cached folders' names); CI never sets it.

The suite runs on several workers (pytest-xdist, `pyproject.toml`): every test
module on one worker, and every test of the tiny Table II workdir on one, as one
group; the shared fixtures are built once, by the first worker that needs them,
in a folder all workers see (the others wait on its lock).

Every XLA program the session compiles (in this process and in the CLI
subprocesses it starts) goes to one persistent compilation cache, so a program
that a later module, a subprocess or the module after `jax.clear_caches()`
needs again is loaded instead of compiled: `DIR/xla` with GAIR_TEST_CACHE, a
temporary folder otherwise, or the caller's own JAX_COMPILATION_CACHE_DIR. And
every program compiles with most of XLA's optimisation passes off
(JAX_DISABLE_MOST_OPTIMIZATIONS), unless the caller set that variable.
"""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import json
import os
import pathlib
import shutil
import tempfile
import time

import pytest


def _use_a_session_compilation_cache() -> None:
  """Points JAX (here and in child processes, through the environment) at one compilation cache.

  Runs at import of this file, before any test module imports jax, which reads
  these variables when it is imported.
  """
  if "JAX_COMPILATION_CACHE_DIR" in os.environ:
    return
  cache = os.environ.get("GAIR_TEST_CACHE")
  if cache:
    folder = pathlib.Path(cache) / "xla"
    folder.mkdir(parents=True, exist_ok=True)
  else:
    folder = pathlib.Path(tempfile.mkdtemp(prefix="gair_xla_cache_"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
  os.environ["JAX_COMPILATION_CACHE_DIR"] = str(folder)
  # Cache every program that took a tenth of a second or more to compile (JAX's default: 1 s).
  os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")


def _compile_with_most_optimizations_off() -> None:
  """Every program of the session (and of its CLI subprocesses) compiles without XLA's expensive passes.

  A test runs its programs once or a few times, so compiling is its cost: the same options as
  `xla_options.RUN_ONCE_COMPILER_OPTIONS`, for the programs that do not pass them. A test that needs XLA's
  default passes turns the flag off for itself (`jax.config.update("jax_disable_most_optimizations", False)`).
  """
  os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")


_use_a_session_compilation_cache()
_compile_with_most_optimizations_off()


@contextlib.contextmanager
def _cached(name: str, tmp_path_factory):
  """Yields `(folder for fixture `name`, whether it already holds a finished build)`.

  With GAIR_TEST_CACHE, or on a pytest-xdist worker, the folder is shared and
  locked while the fixture checks and builds it, so runs and workers side by side
  wait for one build instead of racing.
  """
  cache = os.environ.get("GAIR_TEST_CACHE")
  if not cache and "PYTEST_XDIST_WORKER" in os.environ:
    cache = tmp_path_factory.getbasetemp().parent / "shared"  # each worker's base folder sits in the session's
  if not cache:
    yield tmp_path_factory.mktemp(name), False
    return
  folder = pathlib.Path(cache) / name
  folder.parent.mkdir(parents=True, exist_ok=True)
  with open(folder.parent / f"{name}.lock", "w") as lock:
    fcntl.flock(lock, fcntl.LOCK_EX)
    yield folder, (folder / ".done").exists()


_TINY_TABLE2_GROUP = "tiny_table2"
# The fixtures that build (or copy) the tiny Table II workdir: only `slow` tests may use them.
_TABLE2_FIXTURES = {"tiny_table2", "copy_tiny_table2"}
# Modules that compile whole-model trainings (one to four minutes each on 2 cores), longest first: they start
# right after the tiny Table II group, so that no worker gets one of them last while the others idle.
_LONG_MODULES = (
  "test_conv",
  "test_multihost",
  # After the two above: by then the tiny Table II fixture has compiled ours' tiny programs, which the
  # demo's CLI run (the same tiny configs) loads from the session's compilation cache.
  "test_demo",
  "test_train_step_dtype",
  "test_train",
  "test_train_synthetic",
  "test_preemption",
  "test_compressor",
)


def pytest_collection_modifyitems(config, items):
  """Groups the tests for pytest-xdist's `loadgroup`: one group per module, one for the tiny Table II's users.

  A module's tests stay on one worker, so its module fixtures are built once;
  the tiny Table II group goes first, being the longest (its fixture trains
  every method), then `_LONG_MODULES`, then the rest in file order.
  """
  del config
  table2_users = [item for item in items if _TABLE2_FIXTURES & set(getattr(item, "fixturenames", ()))]
  unmarked = [item.nodeid for item in table2_users if item.get_closest_marker("slow") is None]
  if unmarked:
    raise pytest.UsageError(
      "these tests use the tiny Table II workdir (tiny_table2, minutes to build) without @pytest.mark.slow, "
      f"which keeps it out of `pytest -m 'not slow'`: {', '.join(unmarked)}"
    )
  table2_modules = {item.module.__name__ for item in table2_users}
  for item in items:
    module = item.module.__name__
    item.add_marker(pytest.mark.xdist_group(_TINY_TABLE2_GROUP if module in table2_modules else module))

  def rank(item) -> int:
    module = item.module.__name__
    if module in table2_modules:
      return -1
    return _LONG_MODULES.index(module) if module in _LONG_MODULES else len(_LONG_MODULES)

  items.sort(key=rank)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
  """With GAIR_TEST_TIMELINE=FILE, appends each test's worker, start and end (setup to teardown) to FILE as a
  JSON line: `python benchmarks/suite_timeline.py FILE` shows where each worker's time went."""
  del nextitem
  start = time.time()
  yield
  path = os.environ.get("GAIR_TEST_TIMELINE")
  if path:
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    with open(path, "a") as timeline:
      timeline.write(json.dumps({"worker": worker, "test": item.nodeid, "start": start, "end": time.time()}) + "\n")


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
  """Drops every compiled XLA program when a test module ends (the next module compiles its own).

  Each XLA:CPU executable holds memory mappings (one small training + evaluation process holds about
  8,800), and the kernel allows 65,530 per process (vm.max_map_count): a whole-suite session that keeps
  every program it compiled got an abort inside an XLA compile after about 250 tests.
  """
  yield
  import gc

  import jax

  jax.clear_caches()
  gc.collect()


def _world_tag() -> str:
  """The synthetic world's and the TFDS builder's versions, part of every cached fixture's name: a cache of another
  world or another build format is not reused."""
  from data_prep.opv2v_air import Opv2vAir
  from data_prep.synth import generator

  return f"world{generator.WORLD_VERSION}_opv2v_air{Opv2vAir.VERSION}"


@pytest.fixture(scope="session")
def tiny_raw(tmp_path_factory) -> pathlib.Path:
  from data_prep import synth

  with _cached(f"tiny_raw_{_world_tag()}", tmp_path_factory) as (out, done):
    if not done:
      synth.generate(preset="tiny", out_dir=out, seed=0)
      (out / ".done").touch()
  return out


@pytest.fixture(scope="session")
def tiny_tfds(tiny_raw, tmp_path_factory) -> pathlib.Path:
  from data_prep import build

  with _cached(f"tiny_tfds_{_world_tag()}", tmp_path_factory) as (data_dir, done):
    if not done:
      build.build_dataset(raw_dir=tiny_raw, data_dir=data_dir)
      (data_dir / ".done").touch()
  return data_dir


@pytest.fixture(scope="session")
def tiny_table2(tiny_tfds, tmp_path_factory) -> pathlib.Path:
  """`python -m gair_jax.experiments table2` on `tiny`, run once: the workdir every experiment test starts from.

  It holds ours' main job (stage 1, stage 2, merged, its evaluations) and every
  baseline's one-stage run (`baselines/NAME/train`), all on `tiny_tfds`.
  Read-only: a test that runs an experiment copies it (`copy_tiny_table2`).
  The tiny configs compile their train steps and detectors with XLA's
  optimisations off (`train.xla_optimizations`, `eval.xla_optimizations`): a
  few steps per method, where compiling costs far more than running.
  """
  from configs.experiments import table2 as table2_config
  from gair_jax.experiments import table2

  config = table2_config.get_config("tiny")
  config.ours.data_dir = str(tiny_tfds)
  with _cached(f"table2_tiny_{_world_tag()}", tmp_path_factory) as (workdir, done):
    if not done:
      table2.run(config, workdir)
      (workdir / ".done").touch()
  return workdir


@pytest.fixture
def forbid_reruns(monkeypatch):
  """A function to call after a study's first run: from then on, generating scenes, building a dataset,
  training or evaluating fails the test (a rerun of a finished study must find every step done)."""

  def arm() -> None:
    from data_prep import build
    from data_prep import synth
    from gair_jax.evaluate import evaluate
    from gair_jax.train import train

    def fail(*args, **kwargs):
      raise AssertionError("a rerun of a finished study ran a step again")

    for module, name in ((synth, "generate"), (build, "build_dataset"), (train, "train"), (evaluate, "evaluate")):
      monkeypatch.setattr(module, name, fail)

  return arm


@pytest.fixture
def copy_tiny_table2(tiny_table2, tmp_path) -> pathlib.Path:
  """A private, writable copy of the `tiny_table2` workdir (checkpoints, evaluations, table)."""
  return pathlib.Path(shutil.copytree(tiny_table2, tmp_path / "experiments"))
