"""Estimation algorithms of spec §4, as plain scalar-Python objects with explicit state.

* :mod:`.gradient` — gradient-type adaptation (§4.1);
* :mod:`.rls` — recursive least squares with excitation gating and projection (§4.2);
* :mod:`.diarc` — RLS plus a directly adapted constant ``d_l`` (§4.3);
* :mod:`.batch_mass` — the batch least-squares mass estimate m* with fixed or automatic N (§4.4, §8.1).

They know nothing about FMI nor about which signals feed them; :mod:`fmus.estimator.block` builds the
regressors and calls them once per sample.
"""
