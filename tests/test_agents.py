"""The default-ego rule (OpenCOOD's agent order) and its use by the input pipeline."""

from __future__ import annotations

import numpy as np
import pytest

from gair_jax import agents
from gair_jax.data import pipeline

# A frame's agents as the reader stores them (sorted by integer id): an RSU-style
# negative id, ids of three and four digits, and a UAV.
IDS = np.array([-1, 986, 1043, 9000])
KINDS = np.array([agents.VEHICLE, agents.VEHICLE, agents.VEHICLE, agents.UAV])


def test_opencood_order_sorts_ids_as_strings_and_moves_a_leading_negative_id_last():
  # As strings "-1" < "1043" < "9000" < "986"; the leading "-1" then goes to the end.
  assert IDS[agents.opencood_order(IDS)].tolist() == [1043, 9000, 986, -1]
  assert IDS[::-1][agents.opencood_order(IDS[::-1])].tolist() == [1043, 9000, 986, -1]  # any input order
  # "-1" < "-3" as strings, and only the leading negative id moves.
  assert agents.opencood_order([-3, -1]).tolist() == [0, 1]


def test_default_ego_is_the_first_vehicle_in_opencood_order():
  assert IDS[agents.default_ego(IDS, KINDS)] == 1043  # not 986, the lowest positive id
  assert IDS[agents.default_ego(IDS, KINDS, agents.UAV)] == 9000
  assert IDS[agents.default_ego(IDS[:2], KINDS[:2])] == 986
  assert agents.default_ego([7, 12], [agents.UAV, agents.VEHICLE]) == 1
  assert agents.default_ego([5], [agents.UAV]) is None


@pytest.mark.parametrize(
  "ego_kind, all_egos, egos",
  [
    ("vehicle", False, [1043]),
    ("vehicle", True, [1043, 986, -1]),
    ("uav", False, [9000]),
  ],
)
def test_pipeline_samples_take_the_default_ego(ego_kind, all_egos, egos):
  source = [{"agent_ids": IDS, "agent_kinds": KINDS}]
  index = pipeline.build_index(source, ego_kind, all_egos)
  assert index[:, 0].tolist() == [0] * len(egos)
  assert IDS[index[:, 1]].tolist() == egos


def test_frames_without_a_vehicle_have_no_ego_and_bad_kind_names_are_refused():
  source = [{"agent_ids": np.array([9000, 9001]), "agent_kinds": np.array([agents.UAV, agents.UAV])}]
  assert pipeline.build_index(source, "uav", True).shape == (0, 2)  # no vehicle to measure offsets from
  with pytest.raises(ValueError, match="data.ego_kind is 'car'"):
    pipeline.build_index(source, "car", True)
