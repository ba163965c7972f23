"""The pose-noise study (`python -m gair_jax.experiments pose_noise`) on `tiny`.

The same noise draws for every method at a given (sigma, seed) is tested on
the batches the evaluation reads; the study runs on a copy of the session's
tiny Table II workdir.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from configs.experiments import pose_noise as pose_noise_config
from gair_jax import geometry
from gair_jax.data import pipeline
from gair_jax.evaluate import evaluate
from gair_jax.experiments import pose_noise as pose_noise_lib
from gair_jax.experiments import records
from gair_jax.experiments import table2 as table2_lib


def _flat(config) -> dict:
  out = {}

  def walk(prefix, node):
    for key, value in node.items():
      if isinstance(value, dict):
        walk(f"{prefix}{key}.", value)
      else:
        out[f"{prefix}{key}"] = value

  walk("", config.to_dict())
  return out


def _first_batch(config):
  source = pipeline.open_split(config.data.data_dir, config.eval.split)
  index, _ = evaluate.select_frames(config, source)
  _, dataset = evaluate.eval_dataset(config, source, index)
  return next(iter(dataset))


def test_same_noise_draws_for_every_method_and_different_ones_per_seed(tiny_tfds, tmp_path):
  config = pose_noise_config.get_config("tiny")
  config.ours.data_dir = str(tiny_tfds)
  study = pose_noise_lib.PoseNoise(config, tmp_path)
  ours, heal = study.eval_config("opencood_air", 0.6, 0), study.eval_config("heal", 0.6, 0)
  differ = {k for k, v in _flat(ours).items() if _flat(heal)[k] != v}
  assert differ == {"eval.checkpoint_dir"}
  assert ours.eval.checkpoint_dir == str(tmp_path / "merged")
  assert heal.eval.checkpoint_dir == str(tmp_path / "baselines" / "heal" / "train")
  batches = {
    name: _first_batch(study.eval_config(method, sigma, seed))
    for name, (method, sigma, seed) in {
      "ours": ("opencood_air", 0.6, 0),
      "heal": ("heal", 0.6, 0),
      "ours_seed1": ("opencood_air", 0.6, 1),
      "clean": ("opencood_air", 0.0, 0),
      "clean_seed1": ("opencood_air", 0.0, 1),
    }.items()
  }
  group_poses = lambda b: np.concatenate([b["veh_agent_to_ego"], b["uav_agent_to_ego"]], axis=1)
  mask = np.concatenate([batches["ours"]["veh_mask"], batches["ours"]["uav_mask"]], axis=1)
  assert mask[:, 1:].all()  # require_agents: every collaborator slot is filled
  np.testing.assert_array_equal(group_poses(batches["ours"]), group_poses(batches["heal"]))
  collaborators = lambda b: group_poses(b)[:, 1:]
  assert np.abs(collaborators(batches["ours"]) - collaborators(batches["ours_seed1"])).max() > 1e-4
  assert np.abs(collaborators(batches["ours"]) - collaborators(batches["clean"])).max() > 1e-4
  # No noise: every seed gives the clean relative poses; the ego's own slot is never noisy.
  np.testing.assert_array_equal(group_poses(batches["clean"]), group_poses(batches["clean_seed1"]))
  clean = batches["clean"]
  for b in range(len(clean["gt_mask"])):
    for slot in range(clean["uav_pose"].shape[1]):
      expected = geometry.relative_transform(clean["uav_pose"][b, slot], clean["ego_pose"][b])
      np.testing.assert_allclose(clean["uav_agent_to_ego"][b, slot], expected, atol=1e-3)
  np.testing.assert_allclose(
    batches["ours"]["veh_agent_to_ego"][:, 0], np.broadcast_to(np.eye(4), (2, 4, 4)), atol=1e-6
  )
  # The labels never see the noise.
  for name in ("ours", "ours_seed1"):
    np.testing.assert_array_equal(batches[name]["gt_boxes"], clean["gt_boxes"])
    np.testing.assert_array_equal(batches[name]["gt_mask"], clean["gt_mask"])


def test_runs_evaluate_sigma_zero_once_and_config_checks_name_the_field(tmp_path):
  config = pose_noise_config.get_config("tiny")
  study = pose_noise_lib.PoseNoise(config, tmp_path)
  runs = study.runs()
  assert len(runs) == len(config.methods) * (1 + len(config.seeds))
  assert study.run_dir("heal", 0.0, 1) == study.run_dir("heal", 0.0, 0)
  assert study.run_dir("heal", 0.6, 1) != study.run_dir("heal", 0.6, 0)
  small = pose_noise_config.get_config()
  assert small.sigmas == (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6) and len(small.seeds) >= 3
  for field, value in (("sigmas", (0.3, 0.6)), ("seeds", (1, 1)), ("require_agents", (3,))):
    bad = pose_noise_config.get_config("tiny")
    bad[field] = value
    with pytest.raises(ValueError, match=f"field {field}"):
      pose_noise_lib.PoseNoise(bad, tmp_path)


@pytest.mark.slow
def test_pose_noise_tiny_every_method_and_resumes(tiny_tfds, copy_tiny_table2):
  """Every method at every (sigma, seed), the draws shared, a table, a plot; a rerun evaluates nothing."""

  workdir = copy_tiny_table2
  config = pose_noise_config.get_config("tiny")
  config.ours.data_dir = str(tiny_tfds)
  markdown = pose_noise_lib.run(config, workdir)
  data = json.loads((workdir / "pose_noise.json").read_text())
  assert data["checks"] == {
    "same_poses_for_every_method": True,
    "seeds_give_different_poses": True,
    "same_frames_and_labels": True,
  }
  assert list(data["methods"]) == list(config.methods) and data["num_frames"] == 2 and data["num_gt"] > 0
  study = pose_noise_lib.PoseNoise(config, workdir)
  for method, entry in data["methods"].items():
    for key, curve in entry["curves"].items():
      assert curve["sigma"] == [0.0, 0.6]
      assert [len(v) for v in curve["per_seed"]] == [1, 2] and curve["std"][0] == 0.0
      # Each point is its evaluation's AP in %, each mean the seeds' mean.
      mode, threshold = key.split("@")
      for sigma, per_seed, mean in zip(curve["sigma"], curve["per_seed"], curve["mean"]):
        seeds = config.seeds[:1] if sigma == 0.0 else config.seeds
        results = [json.loads(study.results_path(method, sigma, seed).read_text()) for seed in seeds]
        assert per_seed == pytest.approx([100.0 * r["ap"][mode][threshold] for r in results])
        assert mean == pytest.approx(np.mean(per_seed))
      # Beside each mean: one evaluation's interval, its ends averaged over the seeds.
      for sigma, ci in zip(curve["sigma"], curve["ci95"]):
        seeds = config.seeds[:1] if sigma == 0.0 else config.seeds
        ends = [json.loads(study.results_path(method, sigma, s).read_text())["ap_ci95"][mode][threshold] for s in seeds]
        assert ci == pytest.approx(list(100.0 * np.mean(ends, axis=0)))
  text = markdown.read_text()
  for label in ("OpenCOOD-Air (ours)", "HEAL", "V2VNet", "V2X-ViT", "CoBEVT", "Where2comm"):
    assert text.count(f"| {label} |") == len(pose_noise_lib.METRICS)
  assert "| σ = 0 | σ = 0.6 | retained at σ = 0.6 |" in text
  clean = data["methods"]["heal"]["curves"]["bev@0.7"]
  assert f"| HEAL | {clean['mean'][0]:.1f} [{clean['ci95'][0][0]:.1f}, {clean['ci95'][0][1]:.1f}] | " in text
  assert data["dataset"] == records.dataset_identity(tiny_tfds)
  assert (workdir / "pose_noise.png").stat().st_size > 1000
  stamps = {p: p.stat().st_mtime_ns for p in workdir.glob("**/results.json")}
  stamps.update({p: p.stat().st_mtime_ns for p in workdir.glob("**/summary.json")})
  assert len(list((workdir / "pose_noise").glob("*/*/eval/results.json"))) == len(config.methods) * 3
  pose_noise_lib.run(config, workdir)
  assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
  # Recorded: the table comes back from the records alone, every checkpoint and evaluation gone.
  for trained in ("stage1", "stage2", "merged", "baselines", "pose_noise"):
    shutil.rmtree(workdir / trained)
  (workdir / "pose_noise.json").unlink()
  pose_noise_lib.run(config, workdir)
  assert json.loads((workdir / "pose_noise.json").read_text()) == data


@pytest.mark.slow
def test_each_method_is_recorded_before_the_next_one_trains(tiny_tfds, copy_tiny_table2, monkeypatch):
  """A training that stops (CoBEVT's, here) keeps the pose-noise records of the methods before it."""
  workdir = copy_tiny_table2
  config = pose_noise_config.get_config("tiny")
  config.ours.data_dir = str(tiny_tfds)
  table2_lib.Table2(config, workdir).run()  # records every Table II row where the cached fixture predates records
  (workdir / "records" / "table2" / "cobevt.json").unlink()
  shutil.rmtree(workdir / "baselines" / "cobevt")

  def stopped(self, name):
    raise RuntimeError(f"{name}'s training stopped")

  monkeypatch.setattr(table2_lib.Table2, "train_baseline", stopped)
  with pytest.raises(RuntimeError, match="cobevt's training stopped"):
    pose_noise_lib.run(config, workdir)
  before = list(config.methods)[: list(config.methods).index("cobevt")]
  assert sorted(p.stem for p in (workdir / "records" / "pose_noise").glob("*.json")) == sorted(before)
