"""Out-of-range arguments of build, synth and keypoints are usage errors (exit 2) before any
work: argparse refuses them, naming the option and the range."""

from __future__ import annotations

import pytest

from benchmark.cli import main


@pytest.mark.parametrize("args, message", [
    (["build", "nuscenes", "--seed", "-1"],
     "--seed: expected a whole number from 0 to 4294967295, got '-1'"),
    (["build", "nuscenes", "--stride", "0"], "--stride: expected a whole number of at least 1"),
    (["build", "nuscenes", "--workers", "-2"],
     "--workers: expected a whole number of at least 1, got '-2'"),
    (["build", "nuscenes", "--crop-size", "4"],
     "--crop-size: expected a whole number from 8 to 512, got '4'"),
    (["build", "nuscenes", "--min-inside-fraction", "1.5"],
     "--min-inside-fraction: expected a number at least 0 and at most 1, got '1.5'"),
    (["build", "nuscenes", "--min-depth-m", "nan"],
     "--min-depth-m: expected a number at least 0, got 'nan'"),
    (["build", "eth-ucy", "--min-pedestrians", "0"],
     "--min-pedestrians: expected a whole number of at least 1, got '0'"),
    (["build", "eth-ucy", "--frame-step", "0"],
     "--frame-step: expected a whole number of at least 1 or 'any', got '0'"),
    (["synth", "--scenes", "0"], "--scenes: expected a whole number of at least 1, got '0'"),
    (["synth", "--seed", "-1"], "--seed: expected a whole number from 0 to 4294967295"),
    (["synth", "--workers", "0"], "--workers: expected a whole number of at least 1, got '0'"),
    (["synth", "--keyframe-hz", "0"], "--keyframe-hz: expected a number above 0, got '0'"),
    (["synth", "--position-noise", "-0.1"],
     "--position-noise: expected a number at least 0, got '-0.1'"),
    (["keypoints", "--pose", "oracle", "--workers", "-1"],
     "--workers: expected a whole number of at least 1, got '-1'"),
], ids=lambda v: v[1] if isinstance(v, list) else None)
def test_an_out_of_range_argument_is_a_usage_error_before_any_work(capsys, tmp_path, args,
                                                                   message):
    required = {"nuscenes": ["--dataroot", str(tmp_path / "root"), "--version", "v1.0-mini",
                             "--out", str(tmp_path / "ds")],
                "eth-ucy": ["--path", str(tmp_path / "src"), "--scene", "eth",
                            "--out", str(tmp_path / "ds")],
                "synth": ["--out", str(tmp_path / "root")], "keypoints": []}
    extra = required[args[1] if args[0] == "build" else args[0]]
    with pytest.raises(SystemExit) as exit_info:
        main(["--no-progress", *args, *extra])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_the_builder_refuses_a_negative_seed_before_any_scene_is_cut(tmp_path):
    from benchmark.data.nuscenes import build
    from benchmark.errors import DatasetError

    with pytest.raises(DatasetError, match=r"seed of the train/val division must be a whole "
                                           r"number from 0 to 4294967295, got -1"):
        build(tmp_path / "no-root", "v1.0-mini", tmp_path / "ds", seed=-1, progress=False)
    assert list(tmp_path.iterdir()) == []
