"""Named geometries of the UAV encoder (`model.uav_encoder.geometry`): the z range and depth range its images lift into.

The UAV encoder (`model.uav_encoder`, a `camera_encoder.CameraEncoder`
section) splats its frustum into one z bin ``zbound = [z_min, z_max, z_max -
z_min]`` of the UAV's own frame and spreads each pixel over LID depth bins
``ddiscr = [d_min, d_max, D]`` (`lift_splat.lid_depth_bins`). Both must hold
the ground and the cars below the drone, so they follow its altitude:

- ``opv2v_air`` (the default; also an unset, None, field): the section's own ``zbound`` and ``ddiscr``,
  set for the synthetic OPV2V-Air drones about 50 m up (`configs/model.py`: z
  in [-60, 10] m; depths 5-80 m in `full` and `tiny`, 40-56 m in `small`).
- ``airv2x``: AirV2X-Perception's drones, which fly far higher. Its drone
  configs (`opencood/hypes_yaml/airv2x/camera/det/airv2x_heal/single/
  airv2x_HEAL_drone_camera.yaml`, ``drone_grid_conf``) use z in [-150, -6] m
  and depths 6-150 m; these replace the section's ``zbound`` and
  ``ddiscr[:2]``. AirV2X spaces 144 depth bins uniformly; here the bins stay
  LID and their count stays the section's D, the vehicle encoder's, since
  stage 2 starts the UAV encoder as a copy of the vehicle encoder parameter
  by parameter (the depth head's width is D).

The name is a field of the section itself, so the merge, which takes stage 2's
whole `uav_encoder` section, keeps it; it is one string, so
``--config.model.uav_encoder.geometry=airv2x`` selects it on the command line
(ml_collections cannot override the list fields themselves). Every reader of
the UAV encoder's geometry (the encoder, its depth targets) goes through
`encoder_config`.
"""

from __future__ import annotations

import ml_collections

DEFAULT = "opv2v_air"
# name -> (zbound [min, max, step] in the UAV frame, m; depth range (d_min, d_max), m), replacing the section's.
PRESETS = {"airv2x": ((-150.0, -6.0, 144.0), (6.0, 150.0))}
NAMES = (DEFAULT, *PRESETS)


def encoder_config(model_config: ml_collections.ConfigDict, group: str) -> ml_collections.ConfigDict:
  """The encoder section of ``group`` ('veh' or 'uav') with the UAV geometry applied.

  The vehicle section and a UAV section whose ``geometry`` is ``opv2v_air``
  (or unset, or absent: configs written before the field) come back as they are; a
  preset's returns a copy with its ``zbound`` and ``ddiscr = [d_min, d_max, D]``
  (D kept).

  Raises:
    ValueError: an unknown ``geometry``.
  """
  section = model_config[f"{group}_encoder"]
  name = section.get("geometry") or DEFAULT
  if name not in NAMES:
    raise ValueError(f"model config: {group}_encoder.geometry must be one of {NAMES}, got {name!r}")
  if name == DEFAULT:
    return section
  if group != "uav":
    raise ValueError(f"model config: {group}_encoder.geometry={name!r}; the geometry presets are the UAV encoder's")
  zbound, (d_min, d_max) = PRESETS[name]
  resolved = ml_collections.ConfigDict(section.to_dict())
  resolved.zbound = list(zbound)
  resolved.ddiscr = [d_min, d_max, section.ddiscr[2]]
  return resolved
