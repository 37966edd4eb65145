"""Exchanging inputs and forecasts with code that is not a pedbench plugin.

A researcher who trains in another framework gets each instance's inputs out of pedbench
(:mod:`benchmark.exchange.export`: exactly what a plugin's ``History`` holds, in ``.npy``
arrays and a Parquet index) and brings a forecast file back
(:mod:`benchmark.exchange.forecast_file`), which :mod:`benchmark.exchange.scoring` checks
with the plugins' validator and scores with their metrics into an ordinary record. Both
formats are described for users in ``docs/forecast-files.md``.
"""
