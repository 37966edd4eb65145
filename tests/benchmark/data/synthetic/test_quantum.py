"""The synthetic world is the same everywhere: its written positions are whole multiples of
the position quantum, its fingerprint is pinned, and a build under other CPU dispatch
(numpy, OpenCV and torch on their baseline code paths) gives the same dataroot bytes and
the same fingerprint."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import benchmark
from benchmark.data.nuscenes import build
from benchmark.data.synthetic import SynthConfig, generate
from benchmark.data.synthetic.quantum import POSITION_QUANTUM_M

TINY = SynthConfig(scenes=2, scene_duration_s=6.0, image_width=160, image_height=90,
                   pedestrians_per_scene=3)
#: The fingerprint of TINY built as the default is (oracle keypoints). It changes only when
#: the generator, the builder or the dataset format does: then pin the new value.
TINY_FINGERPRINT = "43d6b851566df33b9af3c3677418018bdaa427811ecafc3eefc31acd4cb9c97e"

_BUILD = """
import hashlib, json, sys
from pathlib import Path
import numpy as np
from benchmark.data.nuscenes import build
from benchmark.data.synthetic import SynthConfig, generate
config = SynthConfig.from_dict(json.loads(sys.argv[2]))
out = Path(sys.argv[1])
root = generate(out / "root", config, progress=False)
dataset = build(root, config.version, out / "tiny", workers=1, progress=False,
                pose_backend="oracle")
features = np._core._multiarray_umath.__cpu_features__
print(json.dumps({"fingerprint": dataset.fingerprint,
                  "features": {k: v for k, v in features.items() if v}}))
"""


def _build(out: Path) -> str:
    root = generate(out / "root", TINY, progress=False)
    return build(root, TINY.version, out / "tiny", workers=1, progress=False,
                 pose_backend="oracle").fingerprint


def _digests(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _baseline_environment() -> tuple[dict[str, str], list[str]]:
    """The environment that puts numpy, OpenCV and torch on their baseline code paths, and
    the numpy dispatch targets it turns off (only those this CPU has: numpy refuses others)."""
    umath = np._core._multiarray_umath
    features = umath.__cpu_features__
    disabled = [target for target in umath.__cpu_dispatch__ if features.get(target)]
    opencv = [f for f in ("AVX", "AVX2", "FMA3", "AVX512F", "AVX512BW", "AVX512CD",
                          "AVX512DQ", "AVX512VL") if features.get(f)]
    env = dict(os.environ, ATEN_CPU_CAPABILITY="default",
               PYTHONPATH=str(Path(benchmark.__file__).parents[1]))
    if disabled:
        env["NPY_DISABLE_CPU_FEATURES"] = " ".join(disabled)
    if opencv:
        env["OPENCV_CPU_DISABLE"] = ",".join(opencv)
    return env, disabled


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("here")
    return out, _build(out)


def test_written_positions_are_whole_quanta(built) -> None:
    tables = built[0] / "root" / TINY.version
    values = []
    for table in ("ego_pose", "sample_annotation", "calibrated_sensor"):
        for record in json.loads((tables / f"{table}.json").read_text()):
            values += record["translation"] + record.get("size", [])
    steps = np.asarray(values) / POSITION_QUANTUM_M
    assert len(values) > 100
    np.testing.assert_array_equal(np.round(steps, 6), np.round(steps))


def test_the_tiny_world_has_its_pinned_fingerprint(built) -> None:
    assert built[1] == TINY_FINGERPRINT


def test_another_cpu_dispatch_builds_the_same_world(built, tmp_path: Path) -> None:
    out, fingerprint = built
    env, disabled = _baseline_environment()
    child = subprocess.run([sys.executable, "-c", _BUILD, str(tmp_path),
                            json.dumps(TINY.to_dict())],
                           env=env, capture_output=True, text=True, timeout=300, check=True)
    result = json.loads(child.stdout.strip().splitlines()[-1])
    assert not any(result["features"].get(target) for target in disabled)
    assert _digests(tmp_path / "root") == _digests(out / "root")  # every table and pixel
    assert result["fingerprint"] == fingerprint
