"""Raw decision points from the native module as Gymnasium observations and infos."""

import numpy as np
from gymnasium import spaces

#: The observation's force bound (N).
MAX_FORCE_N = 1000.0

#: Keys of a raw point that make the observation; every other key goes to ``info``.
_OBSERVATION_KEYS = ("image", "height", "width", "motion", "force_n", "goal")


def observation_space(height, width, goal_count):
    """The observation: the newest B-mode frame, the measured motion since the last decision
    (probe frame: x, y, z in m, then the rotation as a scaled axis in rad), the measured
    normal force (N), and the active goal's index."""
    # Bounds: a translation past a metre or a rotation past half a turn (a scaled axis is at
    # most pi long) cannot be measured between two decisions; the F/T sensor's range is far
    # below 1 kN (the safety monitor stops at 12 N).
    motion_high = np.array([1.0, 1.0, 1.0, np.pi, np.pi, np.pi], dtype=np.float32)
    return spaces.Dict(
        {
            "image": spaces.Box(0, 255, shape=(height, width), dtype=np.uint8),
            "motion": spaces.Box(-motion_high, motion_high, dtype=np.float32),
            "force": spaces.Box(-MAX_FORCE_N, MAX_FORCE_N, shape=(1,), dtype=np.float32),
            "goal": spaces.Discrete(goal_count),
        }
    )


def split(raw, shape):
    """``(observation, info)`` of a raw point; ``shape`` is the image's where none was captured."""
    h, w = raw["height"], raw["width"]
    if h * w:
        image = np.frombuffer(raw["image"], dtype=np.uint8).reshape(h, w).copy()
    else:
        image = np.zeros(shape, dtype=np.uint8)
    obs = {
        "image": image,
        "motion": np.asarray(raw["motion"], dtype=np.float32),
        "force": np.asarray([raw["force_n"]], dtype=np.float32),
        "goal": np.int64(raw["goal"]),
    }
    info = {k: v for k, v in raw.items() if k not in _OBSERVATION_KEYS}
    return obs, info
