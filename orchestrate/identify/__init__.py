"""Offline identification on the host side (spec §4.5, §4.6): nothing here ships inside an FMU.

* :mod:`orchestrate.identify.procedures` — the procedures (numpy least squares on the estimator's
  filtered regressors, the LuGre velocity–friction curve and pre-sliding fits) over any ``step(u) -> x``;
* :mod:`orchestrate.identify.experiments` — ``orchestrate identify``: the experiments on the Plant FMU
  (or its core), the estimates beside the plant's true values.
"""
