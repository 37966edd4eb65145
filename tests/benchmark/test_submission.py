"""Submission archives: submit -> validate round trips on real records, and every kind of
tampering refused in one sentence that names the archive member and the field."""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from benchmark import runner, submission
from benchmark.data.format import open_dataset
from benchmark.errors import SubmissionError
from benchmark.fileio import dumps_json
from benchmark.results import FORECASTS, read_record, read_table, record_path
from tests.helpers import write_tiny_dataset

COMMITTED = Path(__file__).resolve().parents[2] / "leaderboard" / "records"
COUNTS = {"train": 32, "val": 8, "test": 120}
DIPA = "records/tiny/dipa.json"
DIPA_VALUES = "records/tiny/dipa.instances.parquet"
SEED_1_VALUES = "records/tiny/dipa@seed-1.instances.parquet"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> tuple[Path, Path]:
    """(dataset folder, results folder) with records of cv and of dipa seeds 0 and 1."""
    root = tmp_path_factory.mktemp("submission")
    dataset = write_tiny_dataset(root / "tiny", crop_size=None, counts=COUNTS)
    results = root / "results"
    for name, seed, config in (("cv", 0, {}), ("dipa", 0, {"epochs": 1}),
                               ("dipa", 1, {"epochs": 1})):
        runner.run(runner.RunConfig(predictor=name, dataset=dataset, results_dir=results,
                                    config=config, seed=seed, progress=False))
    return dataset, results


@pytest.fixture(scope="module")
def dipa_archive(tiny, tmp_path_factory) -> Path:
    dataset, results = tiny
    out = tmp_path_factory.mktemp("archives") / "dipa.zip"
    submission.submit(results, "tiny", "dipa", out, description="one epoch of dipa",
                      fingerprint=open_dataset(dataset).fingerprint)
    return out


def _members(archive: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(archive) as z:
        return {info.filename: z.read(info) for info in z.infolist()}


def _write(members: dict[str, bytes], out: Path) -> Path:
    with zipfile.ZipFile(out, "w") as z:
        for name, payload in members.items():
            z.writestr(zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0)), payload)
    return out


def _sha(payload: bytes) -> str:
    return hashlib.sha256(payload).hexdigest()


def _tampered(archive: Path, out: Path, edit: Callable[[dict[str, bytes]], None], *,
              rebind: bool = True) -> Path:
    """``archive`` with ``edit`` applied to its members; with ``rebind`` every digest is
    made to match again (each record's per-instance SHA-256, then submission.json's list),
    as a tamperer who knows the format would."""
    members = _members(archive)
    edit(members)
    if rebind:
        for name in [m for m in members if m.startswith("records/") and m.endswith(".json")]:
            record = json.loads(members[name])
            values = name.rpartition("/")[0] + "/" + record["per_instance"]["file"]
            if values in members:
                record["per_instance"]["sha256"] = _sha(members[values])
                members[name] = dumps_json(record).encode()
        info = json.loads(members[submission.PROVENANCE])
        info["members"] = {m: _sha(p) for m, p in members.items()
                           if m != submission.PROVENANCE}
        members[submission.PROVENANCE] = dumps_json(info).encode()
    return _write(members, out)


def _edit_json(member: str, change: Callable[[dict], None]):
    def edit(members: dict[str, bytes]) -> None:
        data = json.loads(members[member])
        change(data)
        members[member] = dumps_json(data).encode()
    return edit


def _edit_value(members: dict[str, bytes]) -> None:
    """Lower the first instance's minADE at 3 s in dipa's per-instance file by 1 m."""
    table = pq.read_table(pa.BufferReader(members[DIPA_VALUES]))
    column = "value/minADE/3.0"
    values = table.column(column).to_numpy().copy()
    values[0] -= 1.0
    table = table.set_column(table.column_names.index(column), column,
                             pa.array(values, pa.float32()))
    buffer = io.BytesIO()
    pq.write_table(table, buffer)
    members[DIPA_VALUES] = buffer.getvalue()


def _swap(a: str, b: str):
    """Put member ``b``'s bytes in ``a``'s place."""
    def edit(members: dict[str, bytes]) -> None:
        members[a] = members[b]
    return edit


def _refusal(archive: Path, dataset=None) -> str:
    with pytest.raises(SubmissionError) as caught:
        submission.validate(archive, dataset=dataset)
    message = str(caught.value)
    assert message.startswith(f"{archive}: ") and "\n" not in message
    return message


# --- round trips ---------------------------------------------------------------------------


def test_the_default_fingerprint_is_the_committed_default_world_records():
    prints = {read_record(p).dataset.fingerprint
              for p in sorted((COMMITTED / "synthetic").glob("*.json"))}
    assert prints == {submission.DEFAULT_FINGERPRINT}
    assert submission.KNOWN_FINGERPRINTS == {"synthetic": submission.DEFAULT_FINGERPRINT}


def test_a_committed_record_submits_and_validates_against_the_default_world(tmp_path):
    first, again = tmp_path / "a" / "cv.zip", tmp_path / "b" / "cv.zip"
    done = submission.submit(COMMITTED, "synthetic", "cv", first, description="constant")
    submission.submit(COMMITTED, "synthetic", "cv", again, description="constant")
    assert first.read_bytes() == again.read_bytes()  # deterministic bytes
    assert done.sha256 == _sha(first.read_bytes())
    with zipfile.ZipFile(first) as z:
        assert z.namelist() == ["records/synthetic/cv.instances.parquet",
                                "records/synthetic/cv.json", "submission.json"]
        assert {i.date_time for i in z.infolist()} == {(1980, 1, 1, 0, 0, 0)}
    found = submission.validate(first)
    assert found.group.name == "cv" and found.group.seeds == (0,)
    record = read_record(COMMITTED / "synthetic" / "cv.json")
    assert found.group.record == record
    assert found.provenance["dataset"]["fingerprint"] == submission.DEFAULT_FINGERPRINT
    assert "valid: cv (pedbench" in found.summary()


def test_a_two_seed_run_group_round_trips_with_its_provenance(tiny, dipa_archive):
    dataset, results = tiny
    found = submission.validate(dipa_archive, dataset=open_dataset(dataset))
    info = found.provenance
    assert found.group.seeds == (0, 1)
    assert info["description"] == "one epoch of dipa"
    assert info["predictor"]["source"] == "plugin"
    assert info["predictor"]["config"]["epochs"] == 1
    assert info["predictor"]["inputs"] == ["positions"]
    assert info["predictor"]["parameters"] > 0
    assert [s["seed"] for s in info["seeds"]] == [0, 1]
    for seed in info["seeds"]:
        runtime = seed["runtime"]
        assert runtime["train_s"] > 0 and runtime["predict_s"] > 0
        assert runtime["device"] == "cpu" and runtime["hardware"]
    stored = json.loads(_members(dipa_archive)[submission.PROVENANCE])
    assert sorted(stored["members"]) == [DIPA_VALUES, DIPA, SEED_1_VALUES,
                                         "records/tiny/dipa@seed-1.json"]
    for seed, path in zip((0, 1), found.group.paths, strict=True):
        original = record_path(results, "tiny", "dipa", seed)
        assert str(path) == f"records/tiny/{original.name}"
        table = read_table(original, read_record(original))
        assert np.array_equal(found.group.tables[seed].values["minADE"]["3.0"],
                              table.values["minADE"]["3.0"])


def test_submit_refuses_records_of_another_build(tiny, tmp_path):
    _, results = tiny
    with pytest.raises(SubmissionError, match="dataset.fingerprint is .* of the --dataset"):
        submission.submit(results, "tiny", "cv", tmp_path / "cv.zip", fingerprint="0" * 64)
    assert not (tmp_path / "cv.zip").exists()


# --- tampering -----------------------------------------------------------------------------


@pytest.mark.parametrize(("edit", "rebind", "says"), [
    pytest.param(_edit_json(DIPA, lambda r: r["evaluations"]["full"]["metrics"]["minADE"]
                            .__setitem__("3.0", 0.001)), True,
                 f"{DIPA}: evaluations.full.metrics.minADE.3.0 is 0.001", id="summary-number"),
    pytest.param(_edit_json(DIPA, lambda r: r["evaluations"]["motion_changes"]["ci95"]
                            ["minFDE"]["2.0"].__setitem__(0, 0.0)), True,
                 f"{DIPA}: evaluations.motion_changes.ci95.minFDE.2.0[0] is 0.0",
                 id="interval"),
    pytest.param(_edit_json(DIPA, lambda r: r["evaluations"]["full"].__setitem__(
        "pedestrians", 1)), True, f"{DIPA}: evaluations.full.pedestrians is 1",
                 id="pedestrian-count"),
    pytest.param(_swap(DIPA_VALUES, SEED_1_VALUES), True,
                 f"{DIPA_VALUES}: belongs to another record (seed 1", id="swapped-seeds"),
    pytest.param(_edit_value, True,
                 f"{DIPA}: evaluations.full.metrics.minADE.3.0 is", id="per-instance-value"),
    pytest.param(lambda m: m.pop(SEED_1_VALUES), False,
                 f"member {SEED_1_VALUES} is listed in submission.json (members) but missing",
                 id="missing-member"),
    pytest.param(lambda m: m.__setitem__("../evil.json", b"{}"), False,
                 "member '../evil.json' has a part that starts with '.'", id="dot-dot"),
    pytest.param(lambda m: m.__setitem__("/etc/evil.json", b"{}"), False,
                 "member '/etc/evil.json' has a part that is empty", id="absolute"),
    pytest.param(lambda m: m.__setitem__("records/tiny/x.txt", b"x"), False,
                 "member 'records/tiny/x.txt' is neither a record nor a per-instance file",
                 id="foreign-file"),
    pytest.param(lambda m: m.__setitem__("records/tiny/cv.json", m[DIPA]), False,
                 "member records/tiny/cv.json is not listed in submission.json",
                 id="unlisted-member"),
    pytest.param(_edit_json(submission.PROVENANCE, lambda i: i["seeds"][1]["runtime"]
                            .__setitem__("train_s", 0.001)), False,
                 "submission.json: field seeds[1].runtime.train_s is 0.001, but the records "
                 "give", id="provenance"),
    pytest.param(_edit_json(submission.PROVENANCE, lambda i: i["predictor"].__setitem__(
        "inputs", ["positions", "crops"])), False,
                 "submission.json: field predictor.inputs is ['positions', 'crops'], but the "
                 "records give ['positions']", id="inputs"),
    pytest.param(lambda m: m.__setitem__(DIPA, m[DIPA].replace(b"\n", b"\n ", 1)), False,
                 f"{DIPA}: its SHA-256 ", id="changed-bytes-same-numbers"),
])
def test_tampering_is_refused_naming_the_member_and_field(dipa_archive, tiny, tmp_path, edit,
                                                          rebind, says):
    """The tamperer of each case but the last few also makes every digest match again, so
    the hashes alone would not catch it; the recomputation and the identities do."""
    archive = _tampered(dipa_archive, tmp_path / "bad.zip", edit, rebind=rebind)
    assert says in _refusal(archive, open_dataset(tiny[0]))


def test_a_per_instance_file_swapped_in_from_another_predictor_is_refused(
        dipa_archive, tiny, tmp_path):
    """cv's per-instance file in dipa's place, dipa's record and the list made to name its
    hash: the identity inside the file says whose it is."""
    cv_values = (tiny[1] / "tiny" / "cv.instances.parquet").read_bytes()
    archive = _tampered(dipa_archive, tmp_path / "bad.zip",
                        lambda m: m.__setitem__(DIPA_VALUES, cv_values))
    assert f"{DIPA_VALUES}: belongs to another record (predictor 'cv' against 'dipa'" in \
        _refusal(archive, open_dataset(tiny[0]))


def test_a_link_member_is_refused(dipa_archive, tmp_path):
    members = _members(dipa_archive)
    out = tmp_path / "link.zip"
    with zipfile.ZipFile(out, "w") as z:
        for name, payload in members.items():
            info = zipfile.ZipInfo(name)
            if name == DIPA:
                info.create_system, info.external_attr = 3, (0o120777 << 16)
            z.writestr(info, payload)
    assert f"member '{DIPA}' is not a plain file" in _refusal(out)


def test_a_file_that_is_no_zip_is_refused(tmp_path):
    path = tmp_path / "notes.zip"
    path.write_text("not an archive")
    assert "not a zip archive made by pedbench submit" in _refusal(path)


# --- the dataset build -----------------------------------------------------------------------


def test_a_dataset_the_validator_does_not_know_needs_dataset(dipa_archive):
    assert (f"{DIPA}: dataset.name is 'tiny', whose build this pedbench does not know; "
            "validate it with --dataset") in _refusal(dipa_archive)


def test_another_build_of_the_dataset_is_a_fingerprint_mismatch(dipa_archive, tmp_path):
    other = open_dataset(write_tiny_dataset(tmp_path / "tiny", seed=1, crop_size=None,
                                            counts=COUNTS))
    message = _refusal(dipa_archive, other)
    assert f"{DIPA}: dataset.fingerprint is " in message
    assert "not that of the build of 'tiny' given" in message


def test_a_record_of_another_world_than_the_default_is_refused(tmp_path):
    """A record claiming the default world's name with another build's fingerprint (its
    per-instance identity made to agree) is refused on the fingerprint."""
    results = tmp_path / "results"
    source = record_path(COMMITTED, "synthetic", "cv")
    record = read_record(source)
    from benchmark.results import write_record

    forged = replace(record, dataset=replace(record.dataset, fingerprint="a" * 64))
    write_record(record_path(results, "synthetic", "cv"), forged, read_table(source, record))
    submission.submit(results, "synthetic", "cv", tmp_path / "cv.zip")
    message = _refusal(tmp_path / "cv.zip")
    assert ("records/synthetic/cv.json: dataset.fingerprint is aaaaaaaaaaaa…, not the default "
            "world's (e61117116037…)") in message


# --- forecast-file submissions ---------------------------------------------------------------


@pytest.fixture
def forecast_records(tiny, tmp_path) -> tuple[Path, Path]:
    """(results folder, forecast file): cv's record marked as scored from a forecast file."""
    _, results = tiny
    forecasts = tmp_path / "cv-forecasts.npz"
    forecasts.write_bytes(b"forecasts made elsewhere")
    source = record_path(results, "tiny", "cv")
    record = read_record(source)
    from benchmark.results import write_record

    entry = replace(record.predictor, name="mine", source=FORECASTS, config={
        submission.FORECASTS_FILE_KEY: forecasts.name,
        submission.FORECASTS_SHA256_KEY: _sha(forecasts.read_bytes())})
    out = tmp_path / "results"
    write_record(record_path(out, "tiny", "mine"), replace(record, predictor=entry),
                 read_table(source, record))
    return out, forecasts


def test_a_forecast_file_submission_carries_its_forecasts(forecast_records, tiny, tmp_path,
                                                          monkeypatch):
    results, forecasts = forecast_records
    archive = tmp_path / "mine.zip"
    submission.submit(results, "tiny", "mine", archive, forecasts=[forecasts])
    members = _members(archive)
    assert members["forecasts/mine.seed-0.npz"] == forecasts.read_bytes()
    dataset = open_dataset(tiny[0])

    stored = read_table(record_path(results, "tiny", "mine"),
                        read_record(record_path(results, "tiny", "mine")))
    calls = []

    def scorer(path, data, name, inputs):
        calls.append((path.read_bytes(), data.fingerprint, name, inputs))
        return stored

    monkeypatch.setattr(submission, "forecast_scorer", lambda: scorer)
    found = submission.validate(archive, dataset=dataset)
    assert found.provenance["seeds"][0]["forecasts"] == "forecasts/mine.seed-0.npz"
    assert calls == [(forecasts.read_bytes(), dataset.fingerprint, "mine", ("positions",))]

    edited = {m: {h: v.copy() for h, v in by_h.items()} for m, by_h in stored.values.items()}
    edited["ADE"]["2.0"][3] += 0.5
    monkeypatch.setattr(submission, "forecast_scorer",
                        lambda: lambda *a: replace(stored, values=edited))
    assert (f"records/tiny/mine.instances.parquet: column value/ADE/2.0 of instance "
            f"{int(stored.instance_ids[3])} is") in _refusal(archive, dataset)

    bad = _tampered(archive, tmp_path / "bad.zip",
                    lambda m: m.__setitem__("forecasts/mine.seed-0.npz", b"other forecasts"))
    assert ("forecasts/mine.seed-0.npz: its SHA-256 is not predictor.config.forecasts_sha256 of "
            "records/tiny/mine.json") in _refusal(bad, dataset)


def test_submit_needs_the_forecast_file_a_record_scored(forecast_records, tmp_path):
    results, forecasts = forecast_records
    with pytest.raises(SubmissionError, match="which no --forecasts FILE gives"):
        submission.submit(results, "tiny", "mine", tmp_path / "a.zip")
    other = tmp_path / "other.npz"
    other.write_bytes(b"other")
    with pytest.raises(SubmissionError, match="is not the forecast file of any record"):
        submission.submit(results, "tiny", "mine", tmp_path / "b.zip",
                          forecasts=[forecasts, other])
    assert not list(tmp_path.glob("*.zip"))


# --- a folder of submissions ------------------------------------------------------------------


def test_load_submissions_keeps_the_valid_and_lists_the_refused(tmp_path):
    folder = tmp_path / "submissions"
    submission.submit(COMMITTED, "synthetic", "cv", folder / "cv.zip")
    submission.submit(COMMITTED, "synthetic", "cv", folder / "cv-again.zip")
    submission.submit(COMMITTED, "synthetic", "da", tmp_path / "da.zip")
    _tampered(tmp_path / "da.zip", folder / "da.zip", _edit_json(
        "records/synthetic/da.json",
        lambda r: r["evaluations"]["full"]["metrics"]["RMS"].__setitem__("1.0", 0.01)))
    (folder / ".hidden").write_text("skipped")
    groups, refused = submission.load_submissions(folder)
    assert [g.name for g in groups["synthetic"]] == ["cv"]
    assert [r.archive for r in refused] == ["cv.zip", "da.zip"]
    assert refused[0].reason.startswith("predictor 'cv' on 'synthetic' is already submitted "
                                        "in cv-again.zip")
    assert refused[1].reason.startswith("records/synthetic/da.json: "
                                        "evaluations.full.metrics.RMS.1.0 is 0.01")
    md, tex = submission.with_refused("# board\n", "% board\n", refused)
    assert "## Refused submissions" in md and "- `da.zip`: records/synthetic/da.json" in md
    assert tex.splitlines()[-1].startswith("% Refused submission da.zip: records/")
