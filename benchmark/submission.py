"""Submissions: one archive of a predictor's run group that checks itself (DESIGN §9).

``pedbench submit`` packs every seed's record of one predictor on one dataset, their
per-instance files, a forecast-file record's forecasts and a provenance file into one zip
archive; ``pedbench validate`` recomputes and checks all of it; ``pedbench leaderboard
--submissions DIR`` renders the archives that pass. Layout (docs/submissions.md)::

    submission.json                          provenance, and the SHA-256 of every other member
    records/<dataset>/<predictor>.json       seed 0 (or the only record)
    records/<dataset>/<predictor>@seed-<s>.json
    records/<dataset>/<record stem>.instances.parquet
    forecasts/<predictor>.seed-<s><suffix>   forecast-file records only

The archive's bytes depend only on its members: they are sorted, every timestamp is
1980-01-01 00:00 and every mode 0644, so submitting the same records twice gives the same
file. Nothing in ``submission.json`` that the records say is taken on trust: validate builds
the provenance again from the records and refuses any difference.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import stat
import tempfile
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from benchmark import __version__, estimates, paths
from benchmark.compare import SUMMARY_TOLERANCE, RunGroup, load_group
from benchmark.errors import PedbenchError, SubmissionError
from benchmark.exchange.scoring import FORECASTS_FILE_KEY, FORECASTS_SHA256_KEY, score_forecasts
from benchmark.fileio import atomic_file, dumps_json, sha256_file
from benchmark.results import (
    INSTANCES_SUFFIX,
    PLUGIN,
    InstanceTable,
    Record,
    parse_record_name,
    record_path,
)

#: Version of the archive layout and of ``submission.json``.
FORMAT = 1
PROVENANCE = "submission.json"
RECORDS_DIR = "records"
FORECASTS_DIR = "forecasts"
#: The fingerprint of the embedded default world (:data:`benchmark.paths.DEFAULT_DATASET`),
#: the build the committed records in ``leaderboard/records/synthetic`` score; a test checks
#: that the two agree, and ``test_committed_leaderboard`` that the world builds to it.
DEFAULT_FINGERPRINT = "e61117116037f856290cfbe354379d3f2295e1bcbc2e60d7f27ed7ab64e2547c"
#: Datasets whose build validate knows without being given it: name -> fingerprint.
KNOWN_FINGERPRINTS = {paths.DEFAULT_DATASET: DEFAULT_FINGERPRINT}
#: Most bytes an archive may unpack to: far above the 3-seed default world (about 40 MB
#: with its forecasts), far below a disk.
MAX_UNPACKED_BYTES = 8 * 2**30
#: Fixed member timestamp (the earliest a zip can state) and mode, for repeatable bytes.
_DATE_TIME = (1980, 1, 1, 0, 0, 0)
_MODE = stat.S_IFREG | 0o644
_CHUNK = 1 << 22


# --- the archive -------------------------------------------------------------------------


def record_member(dataset: str, file_name: str) -> str:
    """The archive name of a file beside a record: ``records/<dataset>/<file>``."""
    return f"{RECORDS_DIR}/{dataset}/{file_name}"


def forecasts_member(record: Record) -> str:
    """The archive name of a forecast-file record's forecasts: ``forecasts/``, the
    predictor, its seed and the forecast file's suffix (``forecasts/mine.seed-1.parquet``),
    so each seed's file has its own name and the record alone says which it is."""
    suffix = Path(str(record.predictor.config.get(FORECASTS_FILE_KEY, ""))).suffix
    return f"{FORECASTS_DIR}/{record.predictor.name}.seed-{record.seed or 0}{suffix}"


def provenance(group: RunGroup, record_files: Sequence[str], *, description: str | None,
               pedbench_version: str = __version__) -> dict[str, Any]:
    """The content of ``submission.json`` for ``group`` (``record_files``: each seed's
    record file name) without its ``members``: what made the forecasts (distribution,
    version, config, inputs, modes, parameter count, source), on which dataset, and per
    seed the members, checkpoint and run time with the device and hardware; validate
    rebuilds it from the records to refuse any edit."""
    first = group.record
    p = first.predictor
    dataset = first.dataset.name
    seeds = []
    for seed, file_name, record in zip(group.seeds, record_files, group.records, strict=True):
        per_instance = record.per_instance.file if record.per_instance else None
        seeds.append({
            "seed": seed,
            "record": record_member(dataset, file_name),
            "per_instance": None if per_instance is None else record_member(dataset,
                                                                            per_instance),
            "forecasts": forecasts_member(record) if record.predictor.from_forecasts
            else None,
            "checkpoint_sha256": record.predictor.checkpoint_sha256,
            "runtime": record.runtime.to_json(),
        })
    return {
        "format": FORMAT,
        "pedbench_version": pedbench_version,
        "description": description,
        "predictor": {
            "name": p.name, "distribution": p.distribution, "version": p.version,
            "config": dict(p.config), "source": p.source or PLUGIN,
            "inputs": None if p.inputs is None else list(p.inputs), "modes": p.modes,
            "parameters": p.parameters,
            "requires": None if p.requires is None else list(p.requires),
        },
        "dataset": {"name": dataset, "fingerprint": first.dataset.fingerprint,
                    "split": first.dataset.split},
        "seeds": seeds,
    }


def _members(info: Mapping[str, Any]) -> list[str]:
    """Every member a provenance's seeds name, but ``submission.json``."""
    return sorted(m for seed in info["seeds"]
                  for m in (seed["record"], seed["per_instance"], seed["forecasts"]) if m)


def _zip_info(name: str) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name, date_time=_DATE_TIME)
    info.create_system = 3  # Unix, so external_attr holds the mode
    info.external_attr = _MODE << 16
    # Parquet and most forecast files are compressed already; JSON is not.
    info.compress_type = zipfile.ZIP_DEFLATED if name.endswith(".json") else zipfile.ZIP_STORED
    return info


def write_archive(out: Path, files: Mapping[str, Path], info: Mapping[str, Any]) -> str:
    """Write the zip of ``files`` (member name -> file) and ``submission.json`` (``info``
    with the members' SHA-256) to ``out`` through a temporary file and a rename; members
    sorted, fixed timestamps and modes. Returns the archive's SHA-256."""
    digests = {name: sha256_file(path) for name, path in sorted(files.items())}
    payload = dumps_json({**info, "members": digests}).encode("utf-8")
    with atomic_file(out) as tmp:
        with zipfile.ZipFile(tmp, "w") as archive:
            for name in sorted([*files, PROVENANCE]):
                zinfo = _zip_info(name)
                if name == PROVENANCE:
                    archive.writestr(zinfo, payload)
                    continue
                zinfo.file_size = files[name].stat().st_size
                with open(files[name], "rb") as source, archive.open(zinfo, "w") as target:
                    shutil.copyfileobj(source, target, _CHUNK)
        digest = sha256_file(tmp)
    return digest


@dataclass(frozen=True)
class Submitted:
    """What ``pedbench submit`` wrote: the archive, its SHA-256, its members and seeds."""

    path: Path
    sha256: str
    members: tuple[str, ...]
    seeds: tuple[int, ...]


def submit(results_dir: Path, dataset: str, predictor: str, out: Path, *,
           description: str | None = None, forecasts: Sequence[Path] = (),
           fingerprint: str | None = None) -> Submitted:
    """Pack ``predictor``'s run group on ``dataset`` from ``results_dir`` into the archive
    ``out``. The group is read as compare reads it (hashes, identities, one config, every
    stored number recomputed), so an archive validate would refuse is never written; a
    forecast-file record's forecasts come from ``forecasts``, matched by SHA-256; with
    ``fingerprint``, every record must be of that build."""
    group = load_group(results_dir, dataset, predictor)
    for path, record, table in zip(group.paths, group.records, group.tables, strict=True):
        if fingerprint is not None and record.dataset.fingerprint != fingerprint:
            raise SubmissionError(
                f"{path}: dataset.fingerprint is {record.dataset.fingerprint[:12]}…, not "
                f"{fingerprint[:12]}… of the --dataset given; submit records of that build")
        check_numbers(str(path), record, table)
    files: dict[str, Path] = {}
    for path, record in zip(group.paths, group.records, strict=True):
        files[record_member(dataset, path.name)] = path
        files[record_member(dataset, record.per_instance.file)] = \
            path.with_name(record.per_instance.file)
    by_digest = {sha256_file(f): Path(f) for f in forecasts}
    used = set()
    for path, record in zip(group.paths, group.records, strict=True):
        if not record.predictor.from_forecasts:
            continue
        wanted = record.predictor.config.get(FORECASTS_SHA256_KEY)
        if wanted not in by_digest:
            raise SubmissionError(
                f"{path}: scores the forecast file "
                f"{record.predictor.config.get(FORECASTS_FILE_KEY)!r} (predictor.config."
                f"{FORECASTS_SHA256_KEY} {str(wanted)[:12]}…), which no --forecasts FILE "
                "gives; pass that file, unchanged, with --forecasts")
        member = forecasts_member(record)
        problem = member_problem(member)
        if problem is not None:
            raise SubmissionError(
                f"{path}: the forecasts' member name {member!r} {problem}; give the "
                f"forecast file a plain suffix such as .npz (predictor.config."
                f"{FORECASTS_FILE_KEY})")
        files[member] = by_digest[wanted]
        used.add(wanted)
    unused = [str(f) for d, f in by_digest.items() if d not in used]
    if unused:
        raise SubmissionError(
            f"--forecasts {unused[0]} is not the forecast file of any record of "
            f"{predictor!r} (its SHA-256 is no record's predictor.config."
            f"{FORECASTS_SHA256_KEY}); leave it out or submit the predictor that scored it")
    info = provenance(group, [p.name for p in group.paths], description=description)
    digest = write_archive(out, files, info)
    return Submitted(Path(out), digest, tuple(sorted([*files, PROVENANCE])), group.seeds)


# --- checks ------------------------------------------------------------------------------


def _difference(stored: Any, fresh: Any, where: str) -> tuple[str, Any, Any] | None:
    """The first field (dotted path, list index in brackets) where ``stored`` is not
    ``fresh``, with both values; numbers agree within :data:`SUMMARY_TOLERANCE` relative
    (recomputation repeats the same float operations, so only their rounding may differ)."""
    if isinstance(stored, dict) and isinstance(fresh, dict):
        for key in sorted(set(stored) | set(fresh)):
            found = _difference(stored.get(key), fresh.get(key), f"{where}.{key}")
            if found:
                return found
        return None
    if isinstance(stored, list) and isinstance(fresh, list) and len(stored) == len(fresh):
        for i, (a, b) in enumerate(zip(stored, fresh, strict=True)):
            found = _difference(a, b, f"{where}[{i}]")
            if found:
                return found
        return None
    numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool)
                  for v in (stored, fresh))
    if numbers and math.isclose(stored, fresh, rel_tol=SUMMARY_TOLERANCE,
                                abs_tol=SUMMARY_TOLERANCE):
        return None
    return None if stored == fresh else (where, stored, fresh)


def check_numbers(member: str, record: Record, table: InstanceTable) -> None:
    """Refuse a record any of whose numbers (instance and pedestrian counts, every metric
    value and 95 % interval, the calibration bins and ECE with its interval) is not what
    :func:`benchmark.estimates.evaluation` gives from its per-instance values. A record
    upgraded from a schema that kept no mode weights keeps its calibration unchecked, as
    the upgrade kept it."""
    horizon = record.full.horizons[-1]
    for name, kept in record.evaluations.items():
        fresh = estimates.evaluation(table.of_set(name), horizon)
        if table.weights is None:
            fresh = replace(fresh, calibration=kept.calibration)
        found = _difference(kept.to_json(), fresh.to_json(), f"evaluations.{name}")
        if found:
            where, stored, recomputed = found
            raise SubmissionError(
                f"{member}: {where} is {stored}, but its per-instance values give "
                f"{recomputed}; the record was edited after it was scored, so re-run the "
                "predictor and submit again")


def check_fingerprint(member: str, record: Record, expected: tuple[str, str] | None) -> None:
    """Refuse a record of another build than ``expected`` (dataset name, fingerprint), or,
    without one, than the known build of its dataset (:data:`KNOWN_FINGERPRINTS`)."""
    claimed = record.dataset
    if expected is None:
        known = KNOWN_FINGERPRINTS.get(claimed.name)
        if known is None:
            raise SubmissionError(
                f"{member}: dataset.name is {claimed.name!r}, whose build this pedbench does "
                "not know; validate it with --dataset naming that dataset")
        expected = (claimed.name, known)
    name, fingerprint = expected
    if claimed.name != name:
        raise SubmissionError(f"{member}: dataset.name is {claimed.name!r}, not {name!r} of "
                              "the dataset it is checked against")
    if claimed.fingerprint != fingerprint:
        what = "the default world's" if expected[1] == KNOWN_FINGERPRINTS.get(name) \
            else f"that of the build of {name!r} given"
        raise SubmissionError(
            f"{member}: dataset.fingerprint is {claimed.fingerprint[:12]}…, not {what} "
            f"({fingerprint[:12]}…), so it scored other instances; run the predictor on "
            "that build and submit again")


#: Re-scores a forecast file: (forecast file, dataset, predictor name, inputs) -> the
#: per-instance values ``pedbench score`` stores for it.
Scorer = Callable[[Path, Any, str, Sequence[str]], InstanceTable]


def forecast_scorer() -> Scorer:
    """:func:`benchmark.exchange.scoring.score_forecasts`, giving only the per-instance
    values (the one way validate re-scores a carried forecast file)."""
    return lambda path, dataset, name, inputs: score_forecasts(path, dataset, name, inputs)[1]


def check_rescored(member: str, table: InstanceTable, rescored: InstanceTable) -> None:
    """Refuse per-instance values (of ``member``) that re-scoring the carried forecasts does
    not give exactly, naming the first column and instance that differ."""
    pairs: list[tuple[str, Any, Any]] = [
        ("instance_id", table.instance_ids, rescored.instance_ids),
        ("pedestrian_id", table.pedestrian_ids, rescored.pedestrian_ids)]
    for metric in sorted(set(table.values) | set(rescored.values)):
        for horizon in sorted(set(table.values.get(metric, {}))
                              | set(rescored.values.get(metric, {}))):
            pairs.append((f"value/{metric}/{horizon}", table.values.get(metric, {}).get(horizon),
                          rescored.values.get(metric, {}).get(horizon)))
    pairs += [("weights", table.weights, rescored.weights),
              ("closest", table.closest, rescored.closest)]
    for column, mine, theirs in pairs:
        if mine is None and theirs is None:
            continue
        if mine is None or theirs is None or np.shape(mine) != np.shape(theirs):
            raise SubmissionError(
                f"{member}: column {column} is not what re-scoring the carried forecasts "
                "gives (present in one, absent or of another size in the other); the "
                "per-instance values or the forecasts were edited")
        same = np.asarray(mine) == np.asarray(theirs)
        both_nan = np.isnan(mine) & np.isnan(theirs) if np.issubdtype(
            np.asarray(mine).dtype, np.floating) else False
        bad = np.flatnonzero(~(same | both_nan).reshape(len(same), -1).all(axis=1))
        if bad.size:
            row = int(bad[0])
            raise SubmissionError(
                f"{member}: column {column} of instance {int(table.instance_ids[row])} is "
                f"{np.asarray(mine)[row]}, but re-scoring the carried forecasts gives "
                f"{np.asarray(theirs)[row]}; the per-instance values or the forecasts were "
                "edited")


# --- validate ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Validated:
    """A submission that passed every check: its run group (values in memory; ``paths``
    are archive member names) and its provenance."""

    archive: Path
    group: RunGroup
    provenance: Mapping[str, Any]
    numbers: int  # values and interval ends recomputed

    def summary(self) -> str:
        p, d = self.provenance["predictor"], self.provenance["dataset"]
        seeds = len(self.group.seeds)
        return (f"{self.archive}: valid: {p['name']} ({p['distribution']} {p['version']}, "
                f"{p['source']}), {seeds} seed{'s' * (seeds != 1)} on {d['name']} "
                f"(fingerprint {d['fingerprint'][:12]}…); {self.numbers} numbers recomputed "
                "from the per-instance values, every hash checked")


def member_problem(name: str) -> str | None:
    """Why ``name`` cannot be a member of a submission, as a phrase; None when it can:
    ``submission.json``, ``records/<dataset>/<record or per-instance file>`` or
    ``forecasts/<file>``, every part a name :func:`benchmark.paths.name_problem` accepts
    (so no absolute path, no ``..``, no backslash) but for the ``@seed-<s>`` of a seed's
    record."""
    parts = name.split("/")
    record_file = len(parts) == 3 and parts[0] == RECORDS_DIR
    for part in parts[:2] if record_file else parts:
        problem = paths.name_problem(part)
        if problem is not None:
            return f"has a part that {problem}"
    if name == PROVENANCE or len(parts) == 2 and parts[0] == FORECASTS_DIR:
        return None
    if not record_file:
        return (f"is not {PROVENANCE}, {RECORDS_DIR}/<dataset>/<file> or "
                f"{FORECASTS_DIR}/<file>")
    stem = parts[2].removesuffix(INSTANCES_SUFFIX).removesuffix(".json")
    named = parse_record_name(Path(f"{stem}.json"))
    if stem == parts[2] or named is None or paths.name_problem(named[0]) is not None or \
            record_path(Path("."), parts[1], *named).name != f"{stem}.json":
        return "is neither a record nor a per-instance file"
    return None


def _entries(archive: zipfile.ZipFile) -> dict[str, zipfile.ZipInfo]:
    """The archive's members by name, each a plain file with a name a submission holds."""
    entries: dict[str, zipfile.ZipInfo] = {}
    total = 0
    for info in archive.infolist():
        name = info.filename
        problem = member_problem(name)
        if problem is None and name in entries:
            problem = "appears twice"
        kind = stat.S_IFMT(info.external_attr >> 16)
        if problem is None and (info.is_dir() or kind not in (0, stat.S_IFREG)):
            problem = "is not a plain file (a folder or a link)"
        if problem is None and info.flag_bits & 0x1:
            problem = "is encrypted"
        if problem is not None:
            raise SubmissionError(f"member {name!r} {problem}; pedbench submit makes no "
                                  "such member, so the archive was altered or not made by it")
        entries[name] = info
        total += info.file_size
    if total > MAX_UNPACKED_BYTES:
        raise SubmissionError(f"the members unpack to {total} bytes, more than the "
                              f"{MAX_UNPACKED_BYTES} a submission may hold")
    return entries


def _need(data: Any, key: str, kind: type | tuple[type, ...], where: str = "") -> Any:
    if not isinstance(data, dict) or key not in data:
        raise SubmissionError(f"{PROVENANCE}: field {where}{key} is missing; the archive was "
                              "not made by pedbench submit")
    value = data[key]
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        raise SubmissionError(f"{PROVENANCE}: field {where}{key} has the wrong type")
    return value


def _read_provenance(archive: zipfile.ZipFile, entries: Mapping[str, zipfile.ZipInfo]
                     ) -> dict[str, Any]:
    if PROVENANCE not in entries:
        raise SubmissionError(f"member {PROVENANCE} is missing; it is not a pedbench "
                              "submission")
    try:
        info = json.loads(archive.read(PROVENANCE).decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise SubmissionError(f"{PROVENANCE}: not valid JSON ({exc})") from None
    if _need(info, "format", int) != FORMAT:
        raise SubmissionError(f"{PROVENANCE}: format {info['format']}, this pedbench reads "
                              f"format {FORMAT}; validate it with the pedbench that made it")
    _need(_need(info, "predictor", dict), "name", str, "predictor.")
    _need(_need(info, "dataset", dict), "name", str, "dataset.")
    members = _need(info, "members", dict)
    for name, digest in members.items():
        if not isinstance(digest, str):
            raise SubmissionError(f"{PROVENANCE}: field members.{name} has the wrong type")
    _need(info, "seeds", list)
    _need(info, "pedbench_version", str)
    if info.get("description") is not None:
        _need(info, "description", str)
    return info


def _unpack(archive: zipfile.ZipFile, entries: Mapping[str, zipfile.ZipInfo],
            root: Path) -> dict[str, str]:
    """Write every member but ``submission.json`` under ``root`` (names already checked;
    each path is proven inside ``root`` again); returns their SHA-256."""
    digests = {}
    for name, info in sorted(entries.items()):
        if name == PROVENANCE:
            continue
        target = paths.inside(root, root / name, f"member {name!r}", error=SubmissionError)
        target.parent.mkdir(parents=True, exist_ok=True)
        digest, size = hashlib.sha256(), 0
        try:
            with archive.open(info) as source, open(target, "wb") as out:
                while chunk := source.read(_CHUNK):
                    size += len(chunk)
                    if size > info.file_size:
                        raise zipfile.BadZipFile("more bytes than its declared size")
                    digest.update(chunk)
                    out.write(chunk)
        except (zipfile.BadZipFile, EOFError, ValueError) as exc:
            raise SubmissionError(f"member {name}: cannot be read ({exc}); the archive is "
                                  "damaged, so copy it again") from None
        digests[name] = digest.hexdigest()
    return digests


class _InArchive:
    """Rewrites the unpacking folder out of messages, so they name archive members."""

    def __init__(self, root: Path) -> None:
        self.prefixes = sorted({f"{root}/", f"{root.resolve()}/"}, key=len, reverse=True)

    def __call__(self, message: str) -> str:
        for prefix in self.prefixes:
            message = message.replace(prefix, "")
        return message


def validate(archive: Path, *, dataset: Any = None, label: str | None = None) -> Validated:
    """Check a submission archive; raises SubmissionError, one sentence starting with
    ``label`` (default: the archive's path) and naming the member and field.

    In order: the member names and kinds; ``submission.json``'s fields and that the
    archive holds exactly the members it lists; each record's schema, its per-instance
    file's hash and identity (:func:`benchmark.results.read_table`) and the run group
    (:func:`benchmark.compare.load_group`); each record's dataset fingerprint against
    ``dataset`` (an opened dataset) or the known build; every number and interval
    recomputed (:func:`check_numbers`); the provenance rebuilt from the records; a
    forecast-file record's forecasts against its hash and re-scored
    (:func:`check_forecasts`); last, every member's SHA-256 against ``submission.json``."""
    archive = Path(archive)
    label = str(archive) if label is None else label
    try:
        return _validate(archive, dataset)
    except PedbenchError as exc:
        raise SubmissionError(f"{label}: {exc}") from None


def _validate(archive: Path, dataset: Any) -> Validated:
    try:
        zipped = zipfile.ZipFile(archive)
    except FileNotFoundError:
        raise SubmissionError("no such submission archive") from None
    except (zipfile.BadZipFile, IsADirectoryError):
        raise SubmissionError("not a zip archive made by pedbench submit") from None
    expected = None if dataset is None else (dataset.name, dataset.fingerprint)
    with zipped, tempfile.TemporaryDirectory(prefix="pedbench-validate-") as tmp:
        entries = _entries(zipped)
        info = _read_provenance(zipped, entries)
        listed = {*info["members"], PROVENANCE}
        missing = sorted(listed - set(entries))
        if missing:
            raise SubmissionError(f"member {missing[0]} is listed in {PROVENANCE} (members) "
                                  "but missing from the archive")
        extra = sorted(set(entries) - listed)
        if extra:
            raise SubmissionError(f"member {extra[0]} is not listed in {PROVENANCE} "
                                  "(members); it was added after pedbench submit")
        name, dataset_name = info["predictor"]["name"], info["dataset"]["name"]
        stray = next((m for m in info["members"] if m.startswith(f"{RECORDS_DIR}/")
                      and m.split("/")[1] != dataset_name), None)
        if stray is not None:
            raise SubmissionError(f"member {stray} lies outside {RECORDS_DIR}/{dataset_name}/ "
                                  f"of the dataset {PROVENANCE} names (dataset.name)")
        root = Path(tmp)
        digests = _unpack(zipped, entries, root)
        in_archive = _InArchive(root)
        try:
            validated = _check_records(root, info, name, dataset_name, expected)
            _check_forecasts(root, validated, dataset)
        except PedbenchError as exc:
            raise SubmissionError(in_archive(str(exc))) from None
        for member, digest in sorted(digests.items()):
            if info["members"][member] != digest:
                listed = info["members"][member]
                raise SubmissionError(
                    f"{member}: its SHA-256 {digest[:12]}… is not the {listed[:12]}… "
                    f"{PROVENANCE} lists (members.{member}); the member was changed after "
                    "pedbench submit")
        return replace(validated, archive=archive)


def _check_records(root: Path, info: Mapping[str, Any], name: str, dataset_name: str,
                   expected: tuple[str, str] | None) -> Validated:
    records_dir = root / RECORDS_DIR
    for member in sorted(m for m in info["members"]
                         if m.startswith(f"{RECORDS_DIR}/") and m.endswith(".json")):
        try:
            entry = json.loads((root / member).read_text(encoding="utf-8")).get("per_instance")
        except (ValueError, UnicodeDecodeError, AttributeError):
            continue  # read_record names what is wrong with it
        file_name = entry.get("file") if isinstance(entry, dict) else None
        if isinstance(file_name, str) and (
                "/" in file_name or record_member(dataset_name, file_name) not in info["members"]):
            raise SubmissionError(f"{member}: per_instance.file {file_name!r} is not a member "
                                  f"beside it in the archive")
    try:
        group = load_group(records_dir, dataset_name, name)
    except PedbenchError as exc:
        raise SubmissionError(str(exc)) from None
    files = [p.name for p in group.paths]
    members = [record_member(dataset_name, f) for f in files]
    numbers = 0
    for member, record, table in zip(members, group.records, group.tables, strict=True):
        check_fingerprint(member, record, expected)
        check_numbers(member, record, table)
        numbers += sum(1 + 2 for e in record.evaluations.values()
                       for by_h in e.metrics.values() for _ in by_h)
    fresh = provenance(group, files, description=info.get("description"),
                       pedbench_version=info["pedbench_version"])
    stored = {k: v for k, v in info.items() if k != "members"}
    found = _difference(stored, fresh, "")
    if found:
        where, mine, theirs = found
        raise SubmissionError(f"{PROVENANCE}: field {where.lstrip('.')} is {mine!r}, but the "
                              f"records give {theirs!r}; the provenance was edited after "
                              "pedbench submit")
    unexpected = sorted(set(info["members"]) - set(_members(fresh)))
    if unexpected:
        raise SubmissionError(f"member {unexpected[0]} belongs to no record of {name!r}'s "
                              "run group")
    return Validated(root, replace(group, paths=tuple(Path(m) for m in members)), fresh,
                     numbers)


def _check_forecasts(root: Path, validated: Validated, dataset: Any) -> None:
    """Every forecast-file record's carried forecasts: their SHA-256 against the record's
    config, then re-scored (:func:`check_forecasts`)."""
    group = validated.group
    for seed, record, table in zip(validated.provenance["seeds"], group.records, group.tables,
                                   strict=True):
        if seed["forecasts"] is None:
            continue
        member = seed["forecasts"]
        wanted = record.predictor.config.get(FORECASTS_SHA256_KEY)
        if sha256_file(root / member) != wanted:
            raise SubmissionError(
                f"{member}: its SHA-256 is not predictor.config.{FORECASTS_SHA256_KEY} of "
                f"{seed['record']}, so these are not the forecasts that were scored")
        check_forecasts(root / member, seed["per_instance"], record, table, dataset)


def check_forecasts(forecasts: Path, member: str, record: Record, table: InstanceTable,
                    dataset: Any) -> None:
    """Re-score a carried forecast file on ``dataset`` (None: the default world) and refuse
    per-instance values (of ``member``) that it does not give exactly."""
    scorer = forecast_scorer()
    if dataset is None:
        from benchmark.data.catalog import resolve_dataset

        dataset = resolve_dataset(None)
    rescored = scorer(forecasts, dataset, record.predictor.name,
                      tuple(record.predictor.inputs or ()))
    check_rescored(member, table, rescored)


# --- leaderboard of submissions ------------------------------------------------------------


@dataclass(frozen=True)
class Refused:
    """An archive validate refused, and the sentence why."""

    archive: str  # file name in the submissions folder
    reason: str  # the sentence validate gave, after the archive's name


def load_submissions(folder: Path, *, dataset: Any = None,
                     progress: Callable[[str], None] | None = None
                     ) -> tuple[dict[str, list[RunGroup]], list[Refused]]:
    """The run groups of every archive in ``folder`` that passes :func:`validate` (by
    dataset, as :func:`benchmark.compare.load_groups` gives them to
    :func:`benchmark.leaderboard.render`), and the refused ones with their reasons. Every
    file not starting with '.' is taken for an archive; a second archive of the same
    predictor on the same dataset is refused."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SubmissionError(f"--submissions {folder} is not a folder of submission archives")
    groups: dict[str, list[RunGroup]] = {}
    holder: dict[tuple[str, str], str] = {}
    refused: list[Refused] = []
    for path in sorted(p for p in folder.iterdir() if not p.name.startswith(".")):
        if progress is not None:
            progress(path.name)
        try:
            if not path.is_file():
                raise SubmissionError(f"{path.name}: is not a file")
            found = validate(path, dataset=dataset, label=path.name)
            key = (found.group.record.dataset.name, found.group.name)
            if key in holder:
                raise SubmissionError(
                    f"{path.name}: predictor {key[1]!r} on {key[0]!r} is already submitted "
                    f"in {holder[key]}; keep one of the two archives")
        except SubmissionError as exc:
            refused.append(Refused(path.name, str(exc).removeprefix(f"{path.name}: ")))
            continue
        holder[key] = path.name
        groups.setdefault(key[0], []).append(found.group)
    return groups, refused


def refused_markdown(refused: Sequence[Refused]) -> str:
    """The Markdown section that lists refused archives with their reasons."""
    lines = ["## Refused submissions", "",
             "These archives did not pass `pedbench validate` and are not in the tables:", ""]
    lines += [f"- `{r.archive}`: {r.reason}" for r in refused]
    return "\n".join(lines) + "\n"


def refused_latex(refused: Sequence[Refused]) -> str:
    """Refused archives as LaTeX comment lines (the tables hold only what passed)."""
    return "".join(f"% Refused submission {r.archive}: {' '.join(r.reason.split())}\n"
                   for r in refused)


def with_refused(markdown: str, latex: str, refused: Sequence[Refused]) -> tuple[str, str]:
    """The leaderboard's Markdown and LaTeX with the refused archives listed."""
    if not refused:
        return markdown, latex
    return (markdown.rstrip("\n") + "\n\n" + refused_markdown(refused),
            latex + refused_latex(refused))
