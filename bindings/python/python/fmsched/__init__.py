"""fmsched: mobile-robot scheduling for multiproduct flexible manufacturing lines.

The Rust library's simulator, dispatching rules, rollout planner, trained
policies and learners, from Python:

* :class:`Line` -- a validated line (``Line.from_file(path)``, ``Line.from_yaml(text)``);
* :class:`Sim` -- one episode (shift), decision epoch by decision epoch;
* :class:`Policy` -- a trained policy file, a rule or the planner;
* :func:`simulate` -- many episodes in parallel, what ``fmsched simulate --json`` prints;
* :func:`train` -- ``fmsched train`` (releases the GIL; Ctrl-C saves, then raises);
* :mod:`fmsched.env` -- PettingZoo AEC and Parallel environments and a Gymnasium one.

Errors are Python exceptions: :class:`FmschedError` (a ``ValueError``) and its
subclasses, ``OSError``/``FileNotFoundError`` for files, ``IndexError`` for a
robot or machine index out of range.
"""

from ._fmsched import (
    ArgumentError,
    FmschedError,
    InfeasibleActionError,
    Line,
    LineError,
    Policy,
    PolicyError,
    Sim,
    TrainError,
    EventBudgetError,
    TrainingCancelled,
    __version__,
    agent_loop_rust,
    simulate,
    train,
)

__all__ = [
    "ArgumentError",
    "FmschedError",
    "InfeasibleActionError",
    "Line",
    "LineError",
    "Policy",
    "PolicyError",
    "Sim",
    "TrainError",
    "EventBudgetError",
    "TrainingCancelled",
    "__version__",
    "agent_loop_rust",
    "simulate",
    "train",
]
