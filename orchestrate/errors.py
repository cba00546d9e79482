"""Which of the host's errors a user fixes by changing the input, for the command line and the tools.

Each error type lives beside the code that raises it (:class:`~orchestrate.cosim.ConfigurationError`
with the master's checks, :class:`~orchestrate.scenario.ScenarioError` with the scenario loader, and so
on); this module only groups them. The CLI prints such an error's message, without a traceback, and
exits with status 2; the tuner records it as the candidate's failure instead of stopping.
"""
from __future__ import annotations

from fmus.common.contract import ParameterError
from orchestrate.cosim.types import ConfigurationError
from orchestrate.extras import MissingExtraError
from orchestrate.scenario import ScenarioError
from orchestrate.ssp import SSPError
from orchestrate.runs import SweepError

__all__ = ["USER_ERRORS"]

#: errors a user can fix by changing the input: a configuration that cannot run, an unknown or malformed
#: scenario, system structure or sweep spec, a parameter value out of its range, an optional dependency
#: not installed (the message names the extra that installs it)
USER_ERRORS: tuple[type[Exception], ...] = (ConfigurationError, ScenarioError, SSPError, SweepError, ParameterError,
                                            MissingExtraError)
