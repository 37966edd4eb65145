"""The ETH/UCY leave-one-scene-out protocol (Social-GAN's): its five scenes, the dataset name
of each scene's fold, and the sampling every fold shares: 2.5 Hz, 8 observed and 12
predicted steps, scored at 1.6, 3.2 and 4.8 s. This module imports nothing, so tables and
the command line read these facts without loading the builder."""

from __future__ import annotations

SCENES = ("eth", "hotel", "univ", "zara1", "zara2")
#: A fold's dataset is named this prefix and its scene (``eth-ucy-hotel``).
DATASET_PREFIX = "eth-ucy-"
RATE_HZ = 2.5
HISTORY_STEPS = 8
FUTURE_STEPS = 12
HORIZONS_S = (1.6, 3.2, 4.8)
#: Windowing defaults: Social-GAN keeps a window with more than one complete pedestrian, and
#: a track's frame ids step by 10 (one annotation every 0.4 s).
MIN_PEDESTRIANS = 2
FRAME_STEP = 10


def dataset_name(scene: str) -> str:
    """The dataset name of ``scene``'s fold, e.g. ``"eth-ucy-hotel"``."""
    return f"{DATASET_PREFIX}{scene}"
