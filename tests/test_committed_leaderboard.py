"""The committed leaderboard is exactly what `pedbench leaderboard` renders from the committed
records (regenerate with `pedbench leaderboard --results leaderboard/records --out
leaderboard` after re-running the predictors)."""

from __future__ import annotations

from pathlib import Path

from benchmark import leaderboard
from benchmark.results import load_records, read_instances

BOARD = Path(__file__).resolve().parents[1] / "leaderboard"


def test_committed_leaderboard_regenerates_byte_identically():
    records = load_records(BOARD / "records")
    assert {r.dataset.name for _, r in records} >= {"synthetic"}
    md, tex, _ = leaderboard.render(records)
    assert (BOARD / "LEADERBOARD.md").read_text(encoding="utf-8") == md
    assert (BOARD / "leaderboard.tex").read_text(encoding="utf-8") == tex


def test_every_committed_record_has_its_per_instance_values():
    """`pedbench compare` on the committed records needs each record's per-instance file,
    matching the SHA-256 the record names, with the instance count of every evaluation set."""
    records = load_records(BOARD / "records")
    assert len(records) >= 20  # five on the default world, three on each ETH/UCY fold
    for path, record in records:
        values = read_instances(path, record)
        assert set(values) == set(record.evaluations), path
        for name, per_set in values.items():
            assert len(per_set.instance_ids) == record.evaluations[name].n, (path, name)
