"""Annotation variants of one rendered world: the same pedestrians and the same images,
other annotations (retrospective smoothing, position noise).

The motion, the images and every table but ``sample_annotation`` depend only on the world's
other knobs, so a variant needs no rendering: its dataroot hard-links every file of the
rendered one (a copy where the filesystem cannot link) and writes its own
``sample_annotation``, ``instance`` and ``synthetic_config.json``, computed scene by scene
without drawing an image (:func:`~benchmark.data.synthetic.scene.scene_annotations`). The
result is byte for byte the dataroot :func:`~benchmark.data.synthetic.generate` writes for
the variant's config, and an ordinary nuScenes-format dataroot for the builder.

As :func:`generate`, the variant is written in a hidden sibling ``.<name>.partial`` and
renamed to its final name when complete; a folder that already holds the variant is
returned as is.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from benchmark.data.synthetic.config import SynthConfig, SynthConfigError
from benchmark.data.synthetic.dataroot import CONFIG_FILE, check_target
from benchmark.data.synthetic.names import scene_names
from benchmark.data.synthetic.scene import scene_annotations
from benchmark.data.synthetic.tables import dumps_table
from benchmark.errors import DatasetError
from benchmark.fileio import write_json_atomic, write_text_atomic

#: The knobs a variant may change: they act on the annotations alone.
ANNOTATION_KNOBS = ("smoothing_s", "position_noise_m")
_OWN_TABLES = ("sample_annotation", "instance")


def _rendered_config(rendered: Path, world: SynthConfig) -> None:
    marker = rendered / world.version / CONFIG_FILE
    try:
        same = json.loads(marker.read_text("utf-8")) == world.to_dict()
    except (OSError, ValueError):
        same = False
    if not same:
        raise DatasetError(f"{rendered} is not the synthetic dataroot of the given world "
                           f"({marker} is missing or records other options)")


def _linked_files(rendered: Path, version: str) -> Iterator[Path]:
    """Paths, relative to ``rendered``, of every file a variant shares with it."""
    own = {Path(version) / f"{name}.json" for name in _OWN_TABLES} | {
        Path(version) / CONFIG_FILE}
    for folder, _, files in os.walk(rendered):
        for name in files:
            relative = Path(folder, name).relative_to(rendered)
            if relative not in own:
                yield relative


def _link(source: Path, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(source, target)
    except OSError:  # another filesystem, or one without hard links
        shutil.copy2(source, target)


def write_variant(rendered: Path, world: SynthConfig, out: Path, **changes: Any) -> Path:
    """Write at ``out`` the dataroot of ``world`` with the annotation knobs ``changes``
    (e.g. ``smoothing_s=1.0``), sharing the images of ``rendered``, the dataroot of
    ``world``. Returns ``out``."""
    unknown = sorted(set(changes) - set(ANNOTATION_KNOBS))
    if unknown:
        raise SynthConfigError(f"an annotation variant can change only "
                               f"{', '.join(ANNOTATION_KNOBS)}, not {', '.join(unknown)}")
    rendered, out = Path(rendered), Path(out).expanduser()
    variant = world.with_options(**changes)
    if check_target(out, variant):
        return out
    _rendered_config(rendered, world)
    partial = out.with_name(f".{out.name}.partial")
    shutil.rmtree(partial, ignore_errors=True)  # seconds of work: redone, not resumed
    for relative in _linked_files(rendered, world.version):
        _link(rendered / relative, partial / relative)
    tables: dict[str, list[dict[str, Any]]] = {name: [] for name in _OWN_TABLES}
    names = scene_names(variant.scenes, variant.seed, variant.test_scenes)
    for index, (name, _) in enumerate(names):
        records = scene_annotations(variant, index, name)
        for table in _OWN_TABLES:
            tables[table] += records[table]
    version_dir = partial / variant.version
    for table in _OWN_TABLES:
        write_text_atomic(version_dir / f"{table}.json", dumps_table(tables[table]))
    write_json_atomic(version_dir / CONFIG_FILE, variant.to_dict())
    if out.exists():
        out.rmdir()  # an empty folder, checked above
    os.replace(partial, out)
    return out
