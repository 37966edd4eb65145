"""The committed leaderboard is exactly what `pedbench leaderboard` renders from the committed
records (regenerate with `pedbench leaderboard --results leaderboard/records --out
leaderboard` after re-running the predictors), and the records stay within their size
budget (DESIGN §8)."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmark import leaderboard
from benchmark.compare import load_groups

BOARD = Path(__file__).resolve().parents[1] / "leaderboard"
#: leaderboard/records/ may hold at most this many bytes (DESIGN §8).
RECORDS_BUDGET = 40 * 2**20


def test_committed_leaderboard_regenerates_byte_identically():
    groups = load_groups(BOARD / "records")
    assert set(groups) >= {"synthetic"}
    md, tex = leaderboard.render(groups)
    assert (BOARD / "LEADERBOARD.md").read_text(encoding="utf-8") == md
    assert (BOARD / "leaderboard.tex").read_text(encoding="utf-8") == tex


def test_every_committed_record_has_its_per_instance_values_and_pedestrians():
    """`pedbench compare` on the committed records needs each record's per-instance file
    (checked against the record's hash, identity and recomputed numbers when it is read),
    with the instance count of every evaluation set and each instance's pedestrian."""
    groups = load_groups(BOARD / "records")
    assert sum(len(g) for g in groups.values()) >= 20  # five on the default world, three per fold
    for members in groups.values():
        for group in members:
            for record, table in zip(group.records, group.tables, strict=True):
                for name, evaluation in record.evaluations.items():
                    values = table.of_set(name)
                    assert len(values.instance_ids) == evaluation.n
                    assert len(set(values.pedestrian_ids.tolist())) == evaluation.pedestrians


def test_committed_records_are_within_their_size_budget():
    size = sum(p.stat().st_size for p in (BOARD / "records").rglob("*") if p.is_file())
    assert size <= RECORDS_BUDGET, f"{size / 2**20:.1f} MB"


@pytest.mark.integration
def test_the_default_world_builds_with_the_committed_records_fingerprint(tmp_path, monkeypatch):
    """The embedded world built here (minutes) is the build the committed records scored: the
    fingerprint is over content only and the generator quantises its positions, so any
    supported machine gets the same one."""
    from benchmark.data.catalog import resolve_dataset

    committed = {g.record.dataset.fingerprint for g in load_groups(BOARD / "records")["synthetic"]}
    assert len(committed) == 1
    monkeypatch.setenv("PEDBENCH_HOME", str(tmp_path))
    monkeypatch.delenv("PEDBENCH_NO_DEFAULT_BUILD", raising=False)
    assert resolve_dataset(None, progress=False).fingerprint == committed.pop()
