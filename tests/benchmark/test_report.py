"""The terminal tables: one record (every evaluation set, empty ones, the ECE line, K) and a
comparison (K per side, each metric's decimals)."""

from __future__ import annotations

from benchmark import report
from benchmark.compare import Difference
from tests.records import calibration_block, make_record, typed


def _lines(text: str) -> list[str]:
    return text.splitlines()


def test_run_table_shows_every_set_in_order_and_an_empty_one_as_dashes():
    record = make_record("cv", {"RMS": [0.2, 0.5, 0.8]},
                         extra_sets={"late_start": (0, {"RMS": [None] * 3}),
                                     "initiation": (7, {"RMS": [0.4, 1.0, 1.6]})})
    lines = _lines(report.run_table(typed(record)))
    assert lines[0].endswith("Full n = 100, Motion changes n = 20, Initiation n = 7, "
                             "Late start n = 0")
    header = lines[1].split()
    assert header.index("Initiation") < header.index("Late")
    rms = next(line for line in lines if line.startswith("RMS"))
    assert rms.split("  ")[-1].strip() == "—" and rms.count("—") == 3
    assert "0.400 [0.390, 0.410]" in rms
    assert not any(line.startswith("ECE") for line in lines)


def test_run_table_adds_the_ece_of_multimodal_records():
    bins = ([0] * 10, [None] * 10, [None] * 10)
    record = make_record("dipa", {"predRMS": [0.2, 0.5, 0.8]},
                         extra_sets={"initiation": (0, {"predRMS": [None] * 3})},
                         calibration={"full": calibration_block(0.0412, *bins),
                                      "motion_changes": calibration_block(0.1, *bins),
                                      "initiation": calibration_block(None, *bins)})
    table = report.run_table(typed(record), intervals=False)
    assert ("ECE of the mode weights at 3 s: Full 0.041, Motion changes 0.100, Initiation —"
            in _lines(table))


def test_run_table_states_k_and_shows_the_fields_metrics():
    record = make_record("dipa", {"minFDE": [0.1, 0.2, 0.3], "brier-minFDE": [0.5, 0.6, 0.7],
                                  "MR": [0.0, 0.0025, 0.0125]}, modes=6)
    lines = _lines(report.run_table(typed(record)))
    assert lines[0].startswith("dipa (pedbench 0.1.0, K = 6) on synthetic")
    names = [line.split()[0] for line in lines[3:6]]
    assert names == ["minFDE", "brier-minFDE", "MR"]  # METRICS order
    mr = next(line for line in lines if line.startswith("MR"))
    assert "0.0125 [0.0025, 0.0225]" in mr  # MR's 3 decimals + 1, as every row
    assert lines[-1].endswith("MR a fraction of instances")


def _cell(metric: str, a: float, b: float) -> Difference:
    return Difference("full", metric, metric, metric, "3.0", a, b, a - b, (a - b - 0.001,
                      a - b + 0.001), 0.0, 100, 40, (1, 1), p_holm=0.0)


def test_compare_table_heads_each_side_with_its_k_and_uses_each_metrics_decimals():
    table = report.compare_table([_cell("minFDE", 0.31, 0.36), _cell("MR", 0.0061, 0.0153)],
                                 "app_pose", "dipa", (6, 5))
    header, _, minfde, mr = _lines(table)
    assert "app_pose (K = 6)" in header and "dipa (K = 5)" in header
    assert "0.310" in minfde and "-0.050" in minfde  # minFDE: 2 decimals + 1
    assert "0.0061" in mr and "-0.0092" in mr and "[-0.0102, -0.0082]" in mr
    assert "K = ?" in report.compare_table([_cell("MR", 0.1, 0.2)], "a", "b")
