"""Evaluation sets: their names, their titles in tables, and their order (DESIGN §2).

An evaluation set is a named selection of test-split rows. Every dataset has :data:`FULL`
and :data:`MOTION_CHANGES`; a builder may declare more (the nuScenes builder declares
:data:`INITIATION` on a synthetic dataroot). Records, tables and figures list the sets in
:func:`ordered_sets` order. This module imports nothing, so any layer may read it.
"""

from __future__ import annotations

from collections.abc import Iterable

FULL = "full"
MOTION_CHANGES = "motion_changes"
INITIATION = "initiation"
#: The evaluation sets every dataset has, in table order; a dataset may declare more, which
#: follow these in name order (:func:`ordered_sets`).
EVALUATION_SETS = (FULL, MOTION_CHANGES)
#: Titles of the known sets in tables; any other set is titled by :func:`set_title`.
SET_TITLES = {FULL: "Full", MOTION_CHANGES: "Motion changes", INITIATION: "Initiation"}


def ordered_sets(names: Iterable[str]) -> tuple[str, ...]:
    """Evaluation-set names in table order: ``full``, ``motion_changes``, then the others by
    name (the order in which datasets declare and records hold them)."""
    names = set(names)
    return (tuple(s for s in EVALUATION_SETS if s in names)
            + tuple(sorted(names - set(EVALUATION_SETS))))


def set_title(name: str) -> str:
    """Title of an evaluation set in tables: "Full", "Motion changes", "Initiation"; any
    other name as words ("late_start" -> "Late start")."""
    return SET_TITLES.get(name) or name.replace("_", " ").capitalize()
