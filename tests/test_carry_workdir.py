"""A workdir packed for another machine and unpacked there (`experiments.carry_workdir`)."""

from __future__ import annotations

import json
import pathlib

import pytest

from gair_jax.experiments import carry_workdir


def _touch(path: pathlib.Path, text: str = "x") -> None:
  path.parent.mkdir(parents=True, exist_ok=True)
  path.write_text(text)


def _checkpoint(run: pathlib.Path, step: int, finished: bool = True) -> None:
  _touch(run / "checkpoints" / str(step) / "variables" / "data", f"step {step}")
  if finished:
    _touch(run / "checkpoints" / str(step) / "commit_success.txt")


@pytest.fixture
def workdir(tmp_path) -> pathlib.Path:
  """A study's workdir: ours' stages, a merged model, evaluations, a candidate, data and TensorBoard files."""
  root = tmp_path / "runs" / "v3"
  for step in (1500, 1620):
    _checkpoint(root / "stage1", step)
  _checkpoint(root / "stage2", 100)
  _checkpoint(root / "stage2", 200, finished=False)  # a save cut off: the finished 100 is the latest
  _touch(root / "stage2" / "checkpoints" / "300.orbax-checkpoint-tmp-1" / "data")
  _checkpoint(root / "merged", 1620)
  _checkpoint(root / "stage1" / "best", 900)
  for run in ("stage1", "stage2"):
    _touch(root / run / "metrics.jsonl", '{"step": 1}\n')
    _touch(root / run / "cost.json", "{}")
    _touch(root / run / "tb" / "events.out")
  _touch(root / "stage1" / "summary.json", "{}")
  _touch(root / "merged" / "merge_done.json", "{}")
  _touch(root / "eval_v2v2u" / "eval" / "results.json", "{}")
  _touch(root / "eval_v2v2u" / "eval" / "matches.npz")
  _touch(root / "selection" / "cdsc_identity" / "stage2" / "metrics.jsonl")
  _touch(root / "timings.json", "{}")
  _touch(root / "timings.json.tmp")
  _touch(root / "raw" / "train" / "scene" / "0.yaml")
  _touch(root / "tfds" / "opv2v_air" / "shard")
  _touch(root / "seeds" / "w1_t1" / "raw" / "test" / "0.yaml")  # another world's scenes, nested
  return root


def test_pack_keeps_the_latest_finished_checkpoints_and_the_logs_but_not_the_data(workdir, tmp_path):
  dest = tmp_path / "results" / "unfinished" / "v3"
  manifest = carry_workdir.pack(workdir, dest)
  carried = sorted(str(p.relative_to(dest)) for p in dest.rglob("*") if p.is_file() and p.name != "CARRIED.json")
  assert carried == [
    "eval_v2v2u/eval/matches.npz",
    "eval_v2v2u/eval/results.json",
    "merged/checkpoints/1620/commit_success.txt",
    "merged/checkpoints/1620/variables/data",
    "merged/merge_done.json",
    "selection/cdsc_identity/stage2/metrics.jsonl",
    "stage1/best/checkpoints/900/commit_success.txt",
    "stage1/best/checkpoints/900/variables/data",
    "stage1/checkpoints/1620/commit_success.txt",
    "stage1/checkpoints/1620/variables/data",
    "stage1/cost.json",
    "stage1/metrics.jsonl",
    "stage1/summary.json",
    "stage2/checkpoints/100/commit_success.txt",
    "stage2/checkpoints/100/variables/data",
    "stage2/cost.json",
    "stage2/metrics.jsonl",
    "timings.json",
  ]
  assert manifest["files"] == len(carried) and json.loads((dest / "CARRIED.json").read_text()) == manifest
  assert not dest.with_name("v3.tmp").exists()
  carry_workdir.pack(workdir, dest)  # again: replaced whole, the same files
  assert sum(p.is_file() for p in dest.rglob("*")) == len(carried) + 1


def test_unpack_fills_a_fresh_workdir_and_never_overwrites_one_with_progress(workdir, tmp_path):
  dest = tmp_path / "carried"
  carry_workdir.pack(workdir, dest)
  fresh = tmp_path / "elsewhere" / "runs" / "v3"
  _touch(fresh / "raw" / "train" / "scene" / "0.yaml")  # the data made again on the new machine stay
  assert carry_workdir.unpack(dest, fresh) == json.loads((dest / "CARRIED.json").read_text())["files"]
  assert (fresh / "stage1" / "checkpoints" / "1620" / "variables" / "data").read_text() == "step 1620"
  assert not (fresh / "CARRIED.json").exists() and (fresh / "raw" / "train" / "scene" / "0.yaml").exists()
  with pytest.raises(FileExistsError, match=r"elsewhere/runs/v3/eval_v2v2u/eval/matches\.npz: already there"):
    carry_workdir.unpack(dest, fresh)
  with pytest.raises(FileNotFoundError, match=r"CARRIED\.json: missing"):
    carry_workdir.unpack(workdir, tmp_path / "other")
  with pytest.raises(FileNotFoundError, match="no such workdir"):
    carry_workdir.pack(tmp_path / "none", tmp_path / "dest")
