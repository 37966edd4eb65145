"""Datasets: the on-disk format, its reader and writer, builders and evaluation subsets.

The format's names (``Dataset``, ``DatasetWriter``, ``Split``, ``open_dataset``) load on
first use, so a light module such as :mod:`benchmark.data.sets` imports without numpy or
pandas.
"""

from __future__ import annotations

from typing import Any

__all__ = ["Dataset", "DatasetWriter", "Split", "open_dataset"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from benchmark.data import format as dataset_format

        return getattr(dataset_format, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
