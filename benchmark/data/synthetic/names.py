"""Which real nuScenes scene names the synthetic scenes borrow, so the builder's split rule
(official val scenes -> test; official train scenes -> train/val by instance) applies."""

from __future__ import annotations

import json
from importlib import resources

import numpy as np


def official_scene_names() -> dict[str, list[str]]:
    """The official nuScenes ``train`` and ``val`` scene-name lists shipped with pedbench."""
    text = resources.files("benchmark.data").joinpath("nuscenes_splits.json").read_text()
    splits = json.loads(text)
    return {"train": list(splits["train"]), "val": list(splits["val"])}


def val_scene_count(scenes: int, available_val: int, available_train: int) -> int:
    """About one scene in four is an official val scene (at least one from two scenes on)."""
    n_val = min(available_val, (scenes + 2) // 4)
    return max(n_val, scenes - available_train)


def scene_names(scenes: int, seed: int, test_scenes: int | None = None) -> list[tuple[str, str]]:
    """[(scene name, official split)] for every scene index of a world.

    Indices 0 .. scenes - 1 are the ``scenes``-scene world: its val scenes (one in four) are
    spread evenly among the indices, and the names are a seeded draw from each official list.
    With ``test_scenes`` above that world's val count, the extra val (test) scenes follow at
    indices scenes, scenes + 1, ..., named by the same draw continued. A scene's seed and
    tokens derive from its index and name only, so the train/val scenes of a world do not
    change when test scenes are added (the spacing of the val scenes depends on ``scenes``,
    which is why the added ones are appended rather than spread).
    """
    official = official_scene_names()
    n = scenes
    n_val = val_scene_count(n, len(official["val"]), len(official["train"]))
    extra = 0 if test_scenes is None else test_scenes - n_val
    if extra < 0 or n_val + extra > len(official["val"]):
        raise ValueError(f"test_scenes must be from {n_val} (the val scenes of a {n}-scene "
                         f"world) to {len(official['val'])}, got {test_scenes}")
    val_indices = {int((k + 0.5) * n / n_val) for k in range(n_val)} if n_val else set()
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0]))
    train = [official["train"][i] for i in rng.permutation(len(official["train"]))]
    val = [official["val"][i] for i in rng.permutation(len(official["val"]))]
    names = []
    for index in range(n):
        split = "val" if index in val_indices else "train"
        names.append(((val if split == "val" else train).pop(0), split))
    names += [(val.pop(0), "val") for _ in range(extra)]
    return names
