"""`python -m gair_jax.experiments selection` on `tiny`: a candidate trains, every one is scored on validate, a rerun does nothing."""

from __future__ import annotations

import json

import pytest

from configs.experiments import selection as selection_config
from gair_jax.experiments import selection
from gair_jax.experiments import tables

OUTPUTS = ("**/summary.json", "**/merge_done.json", "**/eval/results.json")


def _stamps(workdir) -> dict:
  return {p: p.stat().st_mtime_ns for pattern in OUTPUTS for p in workdir.glob(pattern)}


@pytest.mark.slow
def test_selection_tiny_scores_every_candidate_on_validate_and_resumes(tiny_tfds, copy_tiny_table2):
  workdir = copy_tiny_table2
  config = selection_config.get_config("tiny")
  config.ours.data_dir = str(tiny_tfds)
  ours_before = _stamps(workdir)
  markdown = selection.run(config, workdir)
  after_first = _stamps(workdir)
  selection.run(config, workdir)

  assert all(after_first[p] == t for p, t in ours_before.items())  # ours' runs reused, never redone
  assert _stamps(workdir) == after_first  # a second run redoes nothing
  data = json.loads((workdir / "selection.json").read_text())
  rows = {r["name"]: r for r in data["rows"]}
  assert sorted(rows) == sorted(config.candidates) and {"vehicle_ego", "cdsc_identity"} <= set(rows)
  assert all(r["stage2_steps"] == config.ours.stage2_steps for r in rows.values())
  assert rows["cdsc_identity"]["changes"] == {"model.cdsc.start": "identity"}
  assert not (workdir / "selection" / selection_config.DEFAULT / "stage2").exists()  # ours' stage 2 is the default
  # SOPT's Δz is logged from step 1 (every step of the first 300): each candidate's table cell reads it.
  assert all(r["sopt_dz"] and r["sopt_dz"]["step"] == r["stage2_steps"] for r in rows.values())
  for row in rows.values():
    results = json.loads((workdir / "selection" / row["name"] / "eval_validate" / "eval" / "results.json").read_text())
    assert results["split"] == "validate"
    assert row["score"] == pytest.approx(selection.criterion(results["ap"]))
    assert row["ap_ci95"] == results["ap_ci95"]  # each AP printed with its interval
    # AP by heading, from the candidate's match set, with the evaluation's label counts and APs.
    for subset in ("aligned", "angled"):
      assert row["heading"][subset]["num_gt"] == results["heading"]["num_gt"][subset]
      cell = row["heading"][subset]["ap"]["bev@0.5"]
      want = results["heading"]["ap"][subset]["bev"]["0.5"]
      assert (None if cell is None else cell["ap"]) == pytest.approx(want)
  assert data["best"] == max(rows.values(), key=lambda r: r["score"])["name"]
  # Each candidate's score against the default's, paired on the same resamples: the default's own is zero.
  default = rows[selection_config.DEFAULT]
  assert default["score_vs_default"] == {"difference": 0.0, "low": 0.0, "high": 0.0}
  for row in rows.values():
    assert row["score_vs_default"]["difference"] == pytest.approx(row["score"] - default["score"], abs=1e-9)
  # Ours' stage 1 alone (3 V) on validate: the stage-1 table's reference row, from its own evaluation.
  stage1_results = json.loads(
    (workdir / "selection" / selection_config.DEFAULT / "eval_stage1_validate" / "eval" / "results.json").read_text()
  )
  assert stage1_results["split"] == "validate" and stage1_results["agents"]["senders"] == [3, 0]
  assert stage1_results["checkpoint"]["dir"] == str(workdir / "stage1")
  assert rows["vehicle_ego"]["stage1"] is None  # ours' stage 1: no row of its own
  cell = default["stage1"]["cells"]["angled:bev@0.5"]
  want = stage1_results["heading"]["ap"]["angled"]["bev"]["0.5"]
  assert (None if cell is None else cell["ap"]) == pytest.approx(want)
  # With a candidate's own stage 1 beside it, the table prints both and the paired differences to ours'.
  twin = {
    **default,
    "name": "twin",
    "stage1": {**default["stage1"], "vs_default": {"all:bev@0.5": "+0.0 [+0.0, +0.0]", "angled:bev@0.5": "+0.0"}},
  }
  lines = selection.Selection(config, workdir).stage1_table([default, twin])
  assert any(line.startswith("| stage 1 of | BEV AP@0.5 |") for line in lines)
  assert any(line.startswith("| twin |") and line.endswith("| +0.0 [+0.0, +0.0] | +0.0 |") for line in lines)
  assert selection.Selection(config, workdir).stage1_table([default]) == []
  text = markdown.read_text()
  assert "`model.cdsc.start=identity`" in text and "**(best)**" in text and "The test split is not read" in text
  assert "| candidate | aligned: BEV AP@0.5 |" in text and "Δ score to the default" in text
  assert " | ".join(tables.ap_cells(default["ap"], [("bev", "0.3"), ("bev", "0.5")], default["ap_ci95"])) in text
  assert (workdir / "selection.png").stat().st_size > 1000


def test_selection_refuses_the_test_split_and_unknown_fields(tmp_path):
  config = selection_config.get_config("tiny")
  config.split = "test"
  with pytest.raises(ValueError, match="config.split is 'test'"):
    selection.Selection(config, tmp_path).check()
  config = selection_config.get_config("tiny")
  config.candidates = {selection_config.DEFAULT: {}, "bad": {"train": {"stepz": 3}}}
  with pytest.raises(ValueError, match=r"config.candidates.bad.train.stepz is not a field"):
    selection.Selection(config, tmp_path).check()
  yaws = list(config.ours.stage1.model.anchor.yaws_deg)  # ours' own anchors: the candidate would retrain ours
  config.candidates = {
    selection_config.DEFAULT: {},
    "same": {selection_config.OWN_STAGE1: True, "model": {"anchor": {"yaws_deg": tuple(yaws)}}},
  }
  with pytest.raises(ValueError, match=r"config.candidates.same: changes nothing"):
    selection.Selection(config, tmp_path).check()
  config.candidates["same"]["model"]["anchor"]["yaws_deg"] = (*yaws, 45.0)
  selection.Selection(config, tmp_path).check()
