"""Finding datasets: a folder, a name in the cache, or the embedded default.

Without ``--dataset``, commands use the embedded default: the synthetic world, generated as
a nuScenes-format dataroot and built by the same builder as real data, on first use, into
``$PEDBENCH_HOME`` and reused afterwards. A lock file keeps two processes from building it
at once. Its dataset and dataroot folders are proven to lie inside the cache's
``datasets`` and ``dataroots`` folders (resolved, so those may be symlinks to another disk)
before anything there is built, removed or replaced.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

from benchmark import locking, paths, replacing
from benchmark.data.format import (
    FORMAT_VERSION,
    MANIFEST,
    Dataset,
    check_replaceable,
    open_dataset,
)
from benchmark.errors import DatasetError

#: Set in tests so nothing builds the (minutes-long) default dataset by accident.
NO_DEFAULT_BUILD_ENV = "PEDBENCH_NO_DEFAULT_BUILD"


def cached_datasets() -> list[str]:
    root = paths.datasets_dir()
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / MANIFEST).is_file())


def resolve_dataset(spec: str | Path | None, *, progress: bool = True) -> Dataset:
    """Open ``spec``: a dataset folder, the name of a cached dataset, or None for the default."""
    if spec is None or str(spec) == paths.DEFAULT_DATASET:
        return default_dataset(progress=progress)
    path = Path(spec).expanduser()
    replacing.recover(path)  # a kill while it was replaced leaves it under another name
    if path.is_dir():
        return open_dataset(path)
    cached = paths.datasets_dir() / str(spec)
    if os.sep not in str(spec):
        replacing.recover(cached)
    if os.sep not in str(spec) and cached.is_dir():
        return open_dataset(cached)
    available = ", ".join(cached_datasets()) or "none"
    raise DatasetError(
        f"no dataset folder or cached dataset named {str(spec)!r} "
        f"(cached in {paths.datasets_dir()}: {available})"
    )


def default_dataset(*, progress: bool = True) -> Dataset:
    """The embedded synthetic dataset, generated and built on first use."""
    target = paths.datasets_dir() / paths.DEFAULT_DATASET
    replacing.recover(target)
    if (target / MANIFEST).is_file() and _current(target):
        return open_dataset(target)
    if os.environ.get(NO_DEFAULT_BUILD_ENV):
        raise DatasetError(
            f"the default dataset is not built at {target} and {NO_DEFAULT_BUILD_ENV} is set"
        )
    paths.inside(paths.datasets_dir(), target, "the default dataset's folder")
    with locking.hold(paths.home() / ".default-dataset.lock"):
        if (target / MANIFEST).is_file():
            if _current(target):  # another process built it while we waited
                return open_dataset(target)
            print(f"pedbench: the cached default dataset {target} was made by another "
                  "pedbench version (another synthetic world or dataset format); replacing it "
                  "with today's",
                  file=sys.stderr)
            check_replaceable(target)  # never deletes what pedbench did not write there
            shutil.rmtree(target)
        return _build_default(target, progress=progress)


def _current(target: Path) -> bool:
    """Whether the cached default dataset is of today's format version and was generated
    from today's default world (the same knobs and generator version)."""
    from benchmark.data.synthetic import DEFAULT_CONFIG  # late: a heavy import

    manifest = json.loads((target / MANIFEST).read_text())
    if manifest.get("format_version") != FORMAT_VERSION:
        return False
    source = manifest.get("source") or {}
    return source.get("synthetic_config") == _as_json(DEFAULT_CONFIG.to_dict())


def _as_json(value: object) -> object:
    """``value`` as it reads back from JSON (tuples become lists)."""
    return json.loads(json.dumps(value))


def _build_default(target: Path, *, progress: bool) -> Dataset:
    from benchmark.data.nuscenes import build
    from benchmark.data.synthetic import DEFAULT_CONFIG, generate
    from benchmark.data.synthetic.extras import CONFIG_FILE
    from benchmark.data.synthetic.names import scene_names

    scenes = len(scene_names(DEFAULT_CONFIG.scenes, DEFAULT_CONFIG.seed,
                             DEFAULT_CONFIG.test_scenes))
    workers = max(1, min(os.cpu_count() or 1, 8))
    dataroot = paths.inside(paths.dataroots_dir(), paths.dataroots_dir() / paths.DEFAULT_DATASET,
                            "the default dataroot")
    print(
        f"pedbench: first use: generating the embedded synthetic world "
        f"({scenes} scenes, nuScenes format) into {dataroot} and building the "
        f"'{paths.DEFAULT_DATASET}' dataset into {target}; this takes a few minutes once",
        file=sys.stderr,
    )
    config_file = dataroot / DEFAULT_CONFIG.version / CONFIG_FILE
    if (dataroot / DEFAULT_CONFIG.version).is_dir() and not (
            config_file.is_file()
            and json.loads(config_file.read_text()) == _as_json(DEFAULT_CONFIG.to_dict())):
        # made by another pedbench version: the default must be today's world
        shutil.rmtree(dataroot)
    if not (dataroot / DEFAULT_CONFIG.version).is_dir():
        generate(dataroot, DEFAULT_CONFIG, workers=workers, progress=progress)
    return build(dataroot, DEFAULT_CONFIG.version, target, workers=workers,
                 name=paths.DEFAULT_DATASET, progress=progress, pose_backend="oracle")
