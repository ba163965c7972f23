"""Generator settings and the `tiny`, `small` and `full` presets."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class SynthConfig:
  """Everything that shapes a generated dataset.

  Attributes:
    image_width, image_height: every camera (vehicle and UAV).
    fov_deg, uav_fov_deg: horizontal field of view of the vehicle cameras / the UAV's nadir camera.
    train_scenarios, validate_scenarios, test_scenarios: scenarios per split.
    timestamps: frames per scenario (10 Hz).
    num_cavs, num_uavs: agents per scenario.
    uav_altitude: mean UAV height above the ground (m; the paper's 50).
    uav_altitude_spread: each UAV's mean height is U(altitude - spread, altitude + spread) per scenario; every
      UAV also bobs by up to 0.5 m.
    uav_max_tilt_deg: each UAV's roll and pitch swing slowly with amplitudes of up to this many degrees; its
      camera, fixed to the body, tilts with it.
    uav_heading: 'free' (each UAV holds its own world heading, drifting) or 'follow' (its CAV's heading plus
      U(-uav_yaw_spread_deg, uav_yaw_spread_deg), drifting).
    uav_yaw_spread_deg: the spread of 'follow' (unused by 'free').
    uav_presence: probability that a UAV is present (writes its files) in a frame; 1 = always.
    cav_radius: every CAV starts within this distance of the first CAV (m).
    uav_max_offset: a UAV hovers at most this far (plus drift) from its CAV (m).
    town_blocks: the town square is about town_blocks street pitches (52-75 m) on a side.
    traffic_density: scales how many vehicles are spawned.
    label_radius: a yaml's `vehicles` lists vehicles within this ground distance of the agent (m).
    visible_min_pixels: instance pixels (over an agent's cameras) for an object to count as visible.
    write_instance, write_lidar: also write `_instance{i}.png` / `.pcd`.
    lidar_channels, lidar_azimuth_steps, lidar_range: LiDAR pattern and range (m).
    shadow_resolution: metres per cell of the ground shadow map.
  """

  image_width: int
  image_height: int
  fov_deg: float
  uav_fov_deg: float
  train_scenarios: int
  validate_scenarios: int
  test_scenarios: int
  timestamps: int
  num_cavs: int
  num_uavs: int
  uav_altitude: float
  uav_altitude_spread: float
  uav_max_tilt_deg: float
  uav_heading: str
  uav_yaw_spread_deg: float
  uav_presence: float
  cav_radius: float
  uav_max_offset: float
  town_blocks: int
  traffic_density: float
  label_radius: float
  visible_min_pixels: int
  write_instance: bool
  write_lidar: bool
  lidar_channels: int
  lidar_azimuth_steps: int
  lidar_range: float
  shadow_resolution: float

  def scenarios_per_split(self) -> dict[str, int]:
    return {"train": self.train_scenarios, "validate": self.validate_scenarios, "test": self.test_scenarios}


_COMMON = dict(
  fov_deg=100.0,
  uav_fov_deg=100.0,
  uav_altitude=50.0,
  uav_altitude_spread=0.0,
  uav_max_tilt_deg=4.0,
  uav_heading="free",
  uav_yaw_spread_deg=10.0,
  uav_presence=1.0,
  cav_radius=25.0,
  uav_max_offset=25.0,
  traffic_density=1.0,
  lidar_channels=64,
  shadow_resolution=0.25,
)

PRESETS = {
  "tiny": SynthConfig(
    image_width=160,
    image_height=120,
    train_scenarios=3,
    validate_scenarios=1,
    test_scenarios=1,
    timestamps=5,
    num_cavs=3,
    num_uavs=2,
    town_blocks=3,
    label_radius=80.0,
    visible_min_pixels=3,
    write_instance=True,
    write_lidar=False,
    lidar_azimuth_steps=512,
    lidar_range=100.0,
    **_COMMON,
  ),
  "small": SynthConfig(
    image_width=320,
    image_height=240,
    train_scenarios=72,
    # Sized for the intervals (issue 34): a scenario's frames are correlated, so an AP's bootstrap interval
    # narrows with the scenarios, not the frames (12 test scenarios gave intervals several times wider).
    # Validate chooses the defaults (selection, validation while training); test is read once per table.
    validate_scenarios=24,
    test_scenarios=96,
    timestamps=3,
    num_cavs=3,
    num_uavs=2,
    town_blocks=4,
    label_radius=80.0,
    visible_min_pixels=6,
    write_instance=True,
    write_lidar=False,
    lidar_azimuth_steps=512,
    lidar_range=100.0,
    # A 60 deg nadir view spans ~58 x 43 m from 50 m, the +-25.6 m grid of the small model
    # (100 deg would spend most of its 320 pixels outside it, 3.7 m per stride-8 feature).
    **{**_COMMON, "uav_fov_deg": 60.0},
  ),
  "full": SynthConfig(
    image_width=800,
    image_height=600,
    train_scenarios=20,
    validate_scenarios=4,
    test_scenarios=6,
    timestamps=40,
    num_cavs=7,
    num_uavs=7,
    town_blocks=6,
    label_radius=120.0,
    visible_min_pixels=20,
    write_instance=True,
    write_lidar=True,
    lidar_azimuth_steps=1024,
    lidar_range=120.0,
    **{**_COMMON, "cav_radius": 35.0},
  ),
}


def get_config(preset: str, **overrides) -> SynthConfig:
  """The named preset with fields replaced by `overrides`; unknown names raise ValueError."""
  if preset not in PRESETS:
    raise ValueError(f"unknown synth preset {preset!r}; expected one of {sorted(PRESETS)}")
  fields = {f.name for f in dataclasses.fields(SynthConfig)}
  unknown = sorted(set(overrides) - fields)
  if unknown:
    raise ValueError(f"unknown synth setting(s) {unknown}; valid: {sorted(fields)}")
  cfg = dataclasses.replace(PRESETS[preset], **overrides)
  if cfg.num_cavs < 1 or cfg.num_uavs < 0 or cfg.timestamps < 1:
    raise ValueError(f"synth preset {preset!r}: need num_cavs >= 1, num_uavs >= 0, timestamps >= 1; got {cfg}")
  if cfg.uav_heading not in ("free", "follow"):
    raise ValueError(f"synth preset {preset!r}: uav_heading must be 'free' or 'follow', got {cfg.uav_heading!r}")
  if not 0.0 <= cfg.uav_presence <= 1.0:
    raise ValueError(f"synth preset {preset!r}: uav_presence must be in [0, 1], got {cfg.uav_presence}")
  if not 0.0 <= cfg.uav_altitude_spread < cfg.uav_altitude:
    raise ValueError(
      f"synth preset {preset!r}: need 0 <= uav_altitude_spread < uav_altitude, got "
      f"{cfg.uav_altitude_spread} and {cfg.uav_altitude}"
    )
  return cfg
