"""A procedural trail world that records synthetic TOMD sequences.

The world is a gently sloping grassland with low hills, a narrow winding trail
(about 1 m wide, worn a few centimetres into the ground, smoother than the
grass and bordered by taller grass), bushes along its borders and trees in
woodland patches. A Rover-Pro-like robot drives the trail at ~0.2 m/s with
the TOMD rig: an Ouster-like LiDAR (x forward, y left, z up, ~0.5 m above the
ground), a stereo camera placed by the published calibration
(``p_cam = R p_lidar + t``), an IMU, an RTK GNSS, a lux meter and the
tele-operation commands.

All sensors ray-cast one geometry (:mod:`._terrain`, :mod:`._objects`), so
LiDAR points projected with the paper's ``(u, v) = round(K p'/z') − (1, 1)``
land on pixels whose rendered depth matches. Illumination (time of day ×
canopy shade × passing clouds) drives both the lux meter and the camera's
exposure; the LiDAR is blind to it.

Determinism: every random draw comes from ``np.random.default_rng`` seeded by
``(seed, purpose, sequence index, timestamp…)``, so ``generate_sequence(cfg, i)``
is bitwise reproducible. The terrain, trail and objects depend on the seed only
(one route, driven repeatedly like the real dataset); lighting, direction (odd
sequences drive it reversed) and sensor noise depend on the sequence.

The pieces: :mod:`._config` (the settings), :mod:`._geometry` (what a seed's
sequences share), :mod:`._world` (one sequence's world and its sensors) and
:mod:`._sequence` (its events in time order). This module is their public face.
"""

from __future__ import annotations

from tomd_datasets.synth._config import STREAMS, SynthConfig, sequence_name
from tomd_datasets.synth._light import Lighting, lighting_for
from tomd_datasets.synth._motion import GRAVITY, Pose, enu_to_geodetic, geodetic_to_enu
from tomd_datasets.synth._sequence import Event, generate_sequence, mask_stamps
from tomd_datasets.synth._world import ZED_X, RenderResult, TrailWorld, sequence_world

__all__ = [
    "GRAVITY",
    "STREAMS",
    "ZED_X",
    "Event",
    "Lighting",
    "Pose",
    "RenderResult",
    "SynthConfig",
    "TrailWorld",
    "enu_to_geodetic",
    "generate_sequence",
    "geodetic_to_enu",
    "lighting_for",
    "mask_stamps",
    "sequence_name",
    "sequence_world",
]
