"""What ``pedbench experiment leak`` does, fixed before any work starts: the validated plan,
its variants, and the experiment folder it owns.

A plan names a world (the synthetic one, or a real nuScenes dataroot), the smoothing levels
and anchors that make its variants, and the predictors, seeds and training budget run on
each. :meth:`LeakPlan.key` is what makes two runs the same experiment (everything but the
predictors and the number of seeds, which a later run may extend); it is stored as
``experiment.json`` in the experiment folder, and a folder holding another key is refused.

Layout of an experiment folder ``OUT``::

    experiment.json            the plan's key
    dataroots/render/          the rendered world (synthetic only)
    dataroots/s<S>/            one annotation variant per smoothing level (hard links)
    datasets/<variant>/        one ordinary dataset per (smoothing, anchor)
    results/seed-<N>/<variant>/<predictor>.json   ordinary result records
    leak.json                  the measured leak per variant (synthetic only)
    timings.json               seconds per stage, as each stage finished
    LEAK.md, leak.tex, leak.png  the answer
"""

from __future__ import annotations

import difflib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from benchmark.errors import PedbenchError

if TYPE_CHECKING:
    from benchmark.data.synthetic import SynthConfig

#: Smoothing levels must lie in this range, seconds.
SMOOTHING_RANGE_S = (0.0, 5.0)
#: The default experiment (see docs/experiments.md for why these values).
DEFAULT_SMOOTHING_S = (0.0, 1.5, 3.0)
DEFAULT_PREDICTORS = ("dipa", "app_pose")
DEFAULT_SCENES = 20
DEFAULT_EPOCHS = 20
#: The predictor every other one is compared with.
BASELINE = "dipa"
KEY_FILE = "experiment.json"


class ExperimentError(PedbenchError):
    """An experiment option is invalid, or its folder belongs to another experiment."""


@dataclass(frozen=True)
class Variant:
    """One dataset of the experiment: a smoothing level (None: the dataroot as annotated)
    and an anchor."""

    smoothing_s: float | None
    anchor: str

    @property
    def name(self) -> str:
        """The dataset name, e.g. ``leak-s1.5-all`` (``leak-nuscenes-keyframe`` for a real
        dataroot)."""
        level = "nuscenes" if self.smoothing_s is None else f"s{self.smoothing_s:g}"
        return f"leak-{level}-{self.anchor}"


@dataclass(frozen=True)
class LeakPlan:
    """The validated options of one leak experiment (see :func:`make_plan`)."""

    out: Path
    smoothing_s: tuple[float, ...] | None
    anchors: tuple[str, ...]
    predictors: tuple[str, ...]
    seeds: int
    world: SynthConfig | None
    dataroot: Path | None = None
    version: str | None = None
    epochs: int = DEFAULT_EPOCHS
    stride: int = 1

    @property
    def synthetic(self) -> bool:
        return self.world is not None

    @property
    def variants(self) -> tuple[Variant, ...]:
        """Every (smoothing, anchor) pair, anchors innermost."""
        levels: Sequence[float | None] = self.smoothing_s if self.synthetic else (None,)
        return tuple(Variant(s, a) for s in levels for a in self.anchors)

    @property
    def training_config(self) -> dict[str, Any]:
        """Options every predictor is trained with (the same budget in every variant)."""
        return {"epochs": self.epochs}

    def key(self) -> dict[str, Any]:
        """What makes two runs the same experiment (predictors and seeds may be extended)."""
        return {
            "experiment": "leak",
            "world": None if self.world is None else self.world.to_dict(),
            "dataroot": None if self.dataroot is None else str(self.dataroot.resolve()),
            "version": self.version,
            "smoothing_s": None if self.smoothing_s is None else list(self.smoothing_s),
            "anchors": list(self.anchors),
            "stride": self.stride,
            "training": self.training_config,
        }

    # --- folders --------------------------------------------------------------------------
    def render_root(self) -> Path:
        return self.out / "dataroots" / "render"

    def dataroot_of(self, smoothing_s: float | None) -> Path:
        if smoothing_s is None:
            assert self.dataroot is not None
            return self.dataroot
        return self.out / "dataroots" / f"s{smoothing_s:g}"

    def dataset_path(self, variant: Variant) -> Path:
        return self.out / "datasets" / variant.name

    def results_dir(self, seed: int) -> Path:
        return self.out / "results" / f"seed-{seed}"


def parse_levels(text: str) -> tuple[float, ...]:
    """``"0,1.5,3"`` -> (0.0, 1.5, 3.0), each in :data:`SMOOTHING_RANGE_S`, no repeats."""
    levels = []
    low, high = SMOOTHING_RANGE_S
    for part in text.split(","):
        try:
            value = float(part)
        except ValueError:
            raise ExperimentError(f"--smoothing takes comma-separated seconds, e.g. 0,1.5,3; "
                                  f"got {part.strip()!r}") from None
        if not (math.isfinite(value) and low <= value <= high):
            raise ExperimentError(f"--smoothing level {part.strip()} s is outside "
                                  f"[{low:g}, {high:g}] s")
        levels.append(value)
    if len(set(levels)) != len(levels):
        raise ExperimentError(f"--smoothing names a level twice: {text}")
    return tuple(sorted(levels))


def parse_names(text: str | Sequence[str], what: str, known: Sequence[str]) -> tuple[str, ...]:
    """Comma-separated names, each one of ``known`` (with a did-you-mean), no repeats."""
    names = [n.strip() for n in text.split(",")] if isinstance(text, str) else list(text)
    for name in names:
        if name not in known:
            close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.5)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise ExperimentError(f"unknown {what} {name!r}; {hint}available: "
                                  f"{', '.join(known)}")
    if len(set(names)) != len(names) or not names:
        raise ExperimentError(f"--{what}s must name each {what} once, got {text!r}")
    return tuple(names)


def make_plan(out: Path | str, *, smoothing: str | Sequence[float] | None = None,
              anchors: str | Sequence[str] = ("all", "keyframe"),
              predictors: str | Sequence[str] = DEFAULT_PREDICTORS, seeds: int = 1,
              scenes: int = DEFAULT_SCENES, world_seed: int = 0, epochs: int = DEFAULT_EPOCHS,
              dataroot: Path | str | None = None, version: str | None = None,
              builtin_only: bool | None = None, **world_options: Any) -> LeakPlan:
    """Check every option and return the plan; raises :class:`ExperimentError` (or the
    registry's or the world's error) naming the first bad option. ``world_options`` are
    further knobs of the synthetic world (:class:`SynthConfig` fields, e.g. a smaller
    ``image_width`` in tests)."""
    from benchmark import registry
    from benchmark.data.nuscenes.scene import ANCHORS
    from benchmark.data.synthetic import DEFAULT_CONFIG

    anchor_names = parse_names(anchors, "anchor", ANCHORS)
    names = parse_names(predictors, "predictor", registry.names(builtin_only=builtin_only))
    for name in names:
        registry.resolve(name, builtin_only=builtin_only)  # a duplicate plugin is refused here
    if BASELINE not in names or len(names) < 2:
        raise ExperimentError(f"--predictors must include {BASELINE!r} (the baseline every "
                              f"difference is taken against) and at least one other, got "
                              f"{', '.join(names)}")
    for label, value in (("--seeds", seeds), ("--epochs", epochs)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ExperimentError(f"{label} must be a whole number >= 1, got {value!r}")
    if dataroot is not None:
        if smoothing is not None:
            raise ExperimentError("--smoothing applies to the synthetic world only; on a "
                                  "--dataroot the smoothing is whatever its annotators did")
        if not version:
            raise ExperimentError("--dataroot needs --version (e.g. v1.0-trainval)")
        root = Path(dataroot).expanduser()
        if not (root / version).is_dir():
            raise ExperimentError(f"--dataroot {dataroot}: no table folder {version}/ in it")
        return LeakPlan(Path(out).expanduser(), None, anchor_names, names, seeds, None,
                        dataroot=root, version=version, epochs=epochs)
    if version is not None:
        raise ExperimentError("--version applies to a --dataroot only")
    if isinstance(smoothing, str):
        levels = parse_levels(smoothing)
    else:
        levels = parse_levels(",".join(f"{v!r}" for v in (smoothing or DEFAULT_SMOOTHING_S)))
    world = DEFAULT_CONFIG.with_options(scenes=scenes, seed=world_seed, **world_options)
    return LeakPlan(Path(out).expanduser(), levels, anchor_names, names, seeds, world,
                    epochs=epochs)


def claim(plan: LeakPlan) -> None:
    """Make ``plan.out`` this experiment's folder: refuse one holding another experiment (or
    anything that is not an experiment folder); write the key when the folder is new."""
    from benchmark.fileio import write_json_atomic

    out, key = plan.out, plan.key()
    marker = out / KEY_FILE
    if marker.is_file():
        try:
            held = json.loads(marker.read_text("utf-8"))
        except (OSError, ValueError):
            held = None
        if held != key:
            differs = sorted(k for k in key if not isinstance(held, dict) or held.get(k) != key[k])
            raise ExperimentError(
                f"--out {out} holds another experiment's variants (it differs in "
                f"{', '.join(differs) or 'its format'}); choose another --out, or remove it to "
                "start over")
        return
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ExperimentError(f"--out {out} exists and is not an experiment folder; choose "
                              "another --out or remove it")
    write_json_atomic(marker, key)
