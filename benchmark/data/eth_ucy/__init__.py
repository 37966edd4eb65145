"""ETH/UCY pedestrian trajectories (Social-GAN text format) as leave-one-scene-out datasets.

``build(path, scene, out)`` writes the fold of one scene, ``build_all(path, out_dir)`` all
five; :class:`WindowOptions` holds the windowing (Social-GAN's protocol by default) and
:mod:`~benchmark.data.eth_ucy.folds` the protocol's scenes and sampling. The protocol
decisions are documented in ``docs/eth_ucy.md``. Names load on first use, so reading
:mod:`~benchmark.data.eth_ucy.folds` does not load the builder.
"""

from __future__ import annotations

import importlib
from typing import Any

#: Each public name and the module it lives in.
_HOMES = {
    "SCENES": "folds",
    "dataset_name": "folds",
    "build": "builder",
    "build_all": "builder",
    "scene_files": "builder",
    "Recording": "reader",
    "read_recording": "reader",
    "WindowOptions": "windows",
    "cut_windows": "windows",
}
__all__ = sorted(_HOMES)


def __getattr__(name: str) -> Any:
    if name in _HOMES:
        return getattr(importlib.import_module(f"{__name__}.{_HOMES[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
