"""Reading and writing forecast files: the .npz fields, read in place when stored
uncompressed, and one sentence naming the file and field for anything else."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from benchmark.exchange.forecast_file import (
    ForecastFileError,
    read_forecast_file,
    write_forecast_file,
)
from benchmark.fileio import sha256_file
from benchmark.protocol import Forecast

N, K, T = 6, 3, 4


def _forecast() -> Forecast:
    rng = np.random.default_rng(0)
    cov = np.zeros((N, K, T, 2, 2))
    cov[..., 0, 0] = cov[..., 1, 1] = 0.5
    return Forecast(rng.normal(size=(N, K, T, 2)), cov, np.full((N, K), 1 / K))


def test_written_file_reads_back_exactly_and_in_place(tmp_path):
    path, forecast, ids = tmp_path / "f.npz", _forecast(), np.arange(N) * 7
    write_forecast_file(path, ids, forecast)
    read = read_forecast_file(path)
    assert read.sha256 == sha256_file(path) and read.path == path
    np.testing.assert_array_equal(read.instance_ids, ids)
    for field in ("means", "covariances", "weights"):
        value = getattr(read.forecast, field)
        np.testing.assert_array_equal(value, getattr(forecast, field))
        assert not value.flags.writeable  # a view of the mapped file, not a copy
    assert [p.name for p in tmp_path.iterdir()] == ["f.npz"]


def test_compressed_files_and_missing_covariances_read_too(tmp_path):
    forecast = _forecast()
    np.savez_compressed(tmp_path / "f.npz", instance_id=np.arange(N), means=forecast.means,
                        weights=forecast.weights)
    read = read_forecast_file(tmp_path / "f.npz")
    assert read.forecast.covariances is None
    np.testing.assert_array_equal(read.forecast.means, forecast.means)


def test_members_that_start_anywhere_in_the_zip_read_right(tmp_path):
    path = tmp_path / "f.npz"
    forecast = _forecast()
    with zipfile.ZipFile(path, "w") as archive:
        for name, value in (("instance_id", np.arange(N)), ("means", forecast.means),
                            ("weights", forecast.weights)):
            info = zipfile.ZipInfo(f"{name}.npy")
            info.extra = b"\x99\x99\x01\x00x"  # a 5-byte extra field: data off alignment
            with archive.open(info, "w") as member:
                np.lib.format.write_array(member, value)
    read = read_forecast_file(path)
    assert not read.forecast.means.flags.aligned
    np.testing.assert_array_equal(read.forecast.means, forecast.means)
    np.testing.assert_array_equal(read.forecast.weights, forecast.weights)


def _npz(path: Path, **fields) -> Path:
    np.savez(path, **fields)
    return path


@pytest.mark.parametrize("fields, message", [
    (dict(instance_id=np.arange(N), means=np.zeros((N, 1, T, 2))),
     r"has no field 'weights'; it needs instance_id, means, weights"),
    (dict(instance_id=np.arange(N), means=np.zeros((N, 1, T, 2)), weights=np.ones((N, 1)),
          mean=np.zeros(3)),
     r"holds 'mean.npy' but it is none of instance_id, means, covariances, weights"),
    (dict(instance_id=np.arange(N) + 0.5, means=np.zeros((N, 1, T, 2)),
          weights=np.ones((N, 1))),
     r"field 'instance_id' must hold \(N,\) integers.*float64 of shape \(6,\)"),
    (dict(instance_id=np.array([object()] * N), means=np.zeros((N, 1, T, 2)),
          weights=np.ones((N, 1))),
     r"field 'instance_id' is not a readable .npy array"),
], ids=["missing-field", "unknown-field", "float-ids", "objects"])
def test_a_malformed_file_is_one_sentence_naming_file_and_field(tmp_path, fields, message):
    if fields["instance_id"].dtype == object:
        np.savez(tmp_path / "f.npz", **fields, allow_pickle=True)
        path = tmp_path / "f.npz"
    else:
        path = _npz(tmp_path / "f.npz", **fields)
    with pytest.raises(ForecastFileError, match=rf"^forecast file {path}.*{message}"):
        read_forecast_file(path)


def test_a_file_that_is_no_npz_or_is_missing_says_so(tmp_path):
    (tmp_path / "f.npz").write_text("instance_id,means\n")
    with pytest.raises(ForecastFileError, match=r"is not an .npz file .*numpy.savez"):
        read_forecast_file(tmp_path / "f.npz")
    with pytest.raises(ForecastFileError, match=r"g.npz does not exist"):
        read_forecast_file(tmp_path / "g.npz")
    (tmp_path / "e.npz").write_bytes(b"")
    with pytest.raises(ForecastFileError, match=r"e.npz is empty"):
        read_forecast_file(tmp_path / "e.npz")
