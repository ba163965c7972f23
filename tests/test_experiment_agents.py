"""Table III (`python -m gair_jax.experiments agents`) on `tiny`, and the evaluation options it is built on.

`eval.require_agents` (frames with a full team in range), `eval.senders`
(which slots send features) and their helpers are tested on the hand-made
examples of test_data_pipeline.py; the study runs on a copy of the session's
tiny Table II workdir.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_data_pipeline import data_config
from test_data_pipeline import first_batch
from test_data_pipeline import SOURCE

from configs import eval as eval_config_lib
from configs.experiments import agents as agents_config
from gair_jax.data import pipeline
from gair_jax.data.frame import agents_in_range
from gair_jax.data.frame import parse_example
from gair_jax.evaluate import evaluate
from gair_jax.evaluate import matches
from gair_jax.experiments import agents as agents_lib
from gair_jax.experiments import tables


def test_agents_in_range_counts_the_ego_and_stops_at_the_comm_range():
  frame = parse_example(SOURCE[0])  # ego 10; vehicle 11 at 20 m, 12 at 80 m; UAVs 20, 21 within 15 m
  assert agents_in_range(frame, 0, comm_range=70.0) == (2, 2)
  assert agents_in_range(frame, 0, comm_range=10.0) == (1, 1)
  assert agents_in_range(parse_example(SOURCE[3]), 0, comm_range=70.0) == (1, 0)  # a lonely vehicle


def test_require_agents_keeps_the_frames_with_the_team_in_order():
  index = pipeline.build_index(SOURCE, "vehicle", False)  # frames 0, 1, 3 (2 has no vehicle)
  assert index[:, 0].tolist() == [0, 1, 3]
  keep = lambda v, u: pipeline.require_agents(SOURCE, index, 70.0, v, u)[:, 0].tolist()
  assert keep(1, 0) == [0, 1, 3]
  assert keep(2, 2) == [0, 1]
  assert keep(3, 0) == []
  assert pipeline.require_agents(SOURCE, index, 70.0, 2, 2).shape == (2, 2)


def test_mask_senders_masks_and_blanks_the_other_slots_only():
  batch = first_batch(data_config())  # 3 vehicle slots (2 filled), 2 UAV slots
  masked = evaluate.mask_senders(batch, 1, 1)
  assert masked["veh_mask"][:, 1:].sum() == 0 and masked["uav_mask"][:, 1:].sum() == 0
  np.testing.assert_array_equal(masked["veh_mask"][:, 0], batch["veh_mask"][:, 0])
  np.testing.assert_array_equal(masked["uav_mask"][:, 0], batch["uav_mask"][:, 0])
  assert not masked["veh_images"][:, 1:].any() and not masked["uav_images"][:, 1:].any()
  np.testing.assert_array_equal(masked["veh_images"][:, 0], batch["veh_images"][:, 0])
  assert batch["veh_mask"][0, 1] and batch["veh_images"][0, 1].any()  # the input is not changed
  for field in ("gt_boxes", "gt_mask", "veh_agent_to_ego", "uav_agent_to_ego", "veh_ids"):
    np.testing.assert_array_equal(masked[field], batch[field])
  # No vehicle sends: slot 0 still holds the ego's (identity) frame.
  uav_only = evaluate.mask_senders(batch, 0, 2)
  assert not uav_only["veh_mask"].any() and not uav_only["veh_images"].any()
  np.testing.assert_array_equal(uav_only["uav_mask"], batch["uav_mask"])
  np.testing.assert_allclose(uav_only["veh_agent_to_ego"][0, 0], np.eye(4), atol=1e-6)
  assert evaluate.mask_senders(batch, 3, 2)["veh_mask"] is batch["veh_mask"]  # a full team is left as it is


def test_senders_and_require_agents_check_their_fields(tiny_tfds):
  config = eval_config_lib.get_config("tiny")
  config.data.data_dir = str(tiny_tfds)
  assert evaluate.senders(config) == (3, 2)
  config.eval.senders = (0, 1)
  assert evaluate.senders(config) == (0, 1)
  for bad in ((4, 0), (0, 0), (1,), (1, -1)):
    config.eval.senders = bad
    with pytest.raises(ValueError, match="eval.senders"):
      evaluate.senders(config)
  source = pipeline.open_split(tiny_tfds, "test")
  index, record = evaluate.select_frames(config, source)
  assert record["require_agents"] == [] and record["qualifying"] == record["with_vehicle_ego"] == len(index) > 0
  config.eval.require_agents = (3, 2)
  config.eval.max_frames = 1
  index, record = evaluate.select_frames(config, source)
  assert len(index) == record["evaluated"] == 1 and record["require_agents"] == [3, 2]
  assert record["examples"] == index[:, 0].tolist()
  config.eval.require_agents = (9, 0)
  with pytest.raises(ValueError, match="eval.require_agents"):
    evaluate.select_frames(config, source)
  config.eval.require_agents = (3,)
  with pytest.raises(ValueError, match="eval.require_agents"):
    evaluate.select_frames(config, source)


def test_config_checks_name_the_field():
  assert agents_lib.cells(agents_config.get_config("tiny"))[:3] == [(0, 1), (0, 2), (1, 0)]
  config = agents_config.get_config("tiny")
  config.require_agents = (2, 2)
  with pytest.raises(ValueError, match="field require_agents"):
    agents_lib.Agents(config, "unused")
  config = agents_config.get_config("tiny")
  config.vehicles = (0, 1)
  with pytest.raises(ValueError, match="field vehicles"):
    agents_lib.Agents(config, "unused")


@pytest.mark.slow
def test_agents_tiny_same_frames_every_cell_and_resumes(tiny_tfds, copy_tiny_table2):
  """Every cell on the same frames and boxes, a masked slot as a removed one; a rerun evaluates nothing."""
  import jax

  workdir = copy_tiny_table2
  config = agents_config.get_config("tiny")
  config.ours.data_dir = str(tiny_tfds)
  study = agents_lib.Agents(config, workdir)
  markdown = agents_lib.run(config, workdir)
  cells = agents_lib.cells(config)
  assert len(cells) == 2 + 9
  results = {cell: json.loads(study.results_path(*cell).read_text()) for cell in cells}
  assert (
    len({(tuple(r["frames"]["examples"]), r["num_gt"], r["inputs_sha256"]["gt_boxes"]) for r in results.values()}) == 1
  )
  for (vehicles, uavs), r in results.items():
    assert r["agents"]["senders"] == [vehicles, uavs]
    assert r["agents"]["max_vehicles"] == 3 and r["agents"]["max_uavs"] == 2
    assert r["frames"]["require_agents"] == [3, 2] and r["num_frames"] == 2
  summary = json.loads((workdir / "agents.json").read_text())
  assert len(summary["cells"]) == len(cells) and summary["num_gt"] == results[(3, 2)]["num_gt"] > 0
  # Every cell of agents.json is its evaluation's AP.
  assert {(c["vehicles"], c["uavs"]): c["ap"] for c in summary["cells"]} == {k: r["ap"] for k, r in results.items()}
  text = markdown.read_text()
  # The BEV AP@0.7 table's 3 V row: ours in % with its interval, the paper's in parentheses.
  bev07 = (("bev", "0.7"),)
  row_3v = " | ".join(
    f"{tables.results_cells(results[(3, u)], bev07)[0]} ({p})" for u, p in zip((0, 1, 2), (39, 63, 71))
  )
  assert f"| 3 | {row_3v} |" in text and "[" in row_3v
  assert text.count("| V \\ U | 0 | 1 | 2 |") == len(agents_lib.METRICS) + len(agents_lib.PAIRED_METRICS)
  # Every cell's paired difference to 3 V + 0 U, on the same frames and resamples.
  eval_c = config.ours.eval
  reference = matches.load_matches(study.cell_dir(3, 0))
  for vehicles, uavs in cells:
    if (vehicles, uavs) == agents_lib.REFERENCE:
      continue
    own = matches.load_matches(study.cell_dir(vehicles, uavs))
    want = tables.paired_cells(
      own, reference, agents_lib.PAIRED_METRICS, eval_c.bootstrap_samples, eval_c.bootstrap_seed
    )
    got = [summary["paired_to_reference"][f"{m}@{t}"][f"{vehicles},{uavs}"] for m, t in agents_lib.PAIRED_METRICS]
    assert got == want
  assert "## Δ BEV AP@0.7 to 3 V + 0 U (paired)" in text
  for row in ("| 0 | — |", "| 1 |", "| 2 |", "| 3 |"):
    assert row in text
  assert "(63)" in text and "(39)" in text  # the paper's 1 V + 2 U and 3 V + 0 U beside ours
  assert (workdir / "agents.png").stat().st_size > 1000

  # A masked slot is a removed one: the 1 V + 1 U cell's detections equal those of a 1 + 1 slot batch.
  cell_config = study.eval_config(1, 1)
  source = pipeline.open_split(tiny_tfds, "test")
  index, _ = evaluate.select_frames(cell_config, source)
  _, dataset = evaluate.eval_dataset(cell_config, source, index)
  batch = next(iter(dataset))
  run_config, variables, _ = evaluate._load_checkpoint(workdir / "merged")
  settings = evaluate.postprocess.settings_from_config(cell_config)
  detect = evaluate._detector(
    json.dumps(evaluate.checkpoint.config_to_json(run_config.model), sort_keys=True), settings
  )
  masked = jax.device_get(detect(variables, evaluate.mask_senders(batch, 1, 1)))
  removed = {k: v[:, :1] if k.startswith(("veh_", "uav_")) else v for k, v in batch.items()}  # agent axis 1
  removed = jax.device_get(detect(variables, removed))
  np.testing.assert_array_equal(masked["mask"].sum(-1), removed["mask"].sum(-1))
  for i in range(len(masked["mask"])):
    np.testing.assert_allclose(
      np.sort(masked["scores"][i][masked["mask"][i]]), np.sort(removed["scores"][i][removed["mask"][i]]), atol=1e-5
    )

  # A second run evaluates nothing.
  stamps = {p: p.stat().st_mtime_ns for p in workdir.glob("**/results.json")}
  stamps.update({p: p.stat().st_mtime_ns for p in workdir.glob("**/summary.json")})
  agents_lib.run(config, workdir)
  assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
