"""The follow-me application: geometry, estimator, controllers, state machine, the
application loop, recording and replay, and the ``follow`` command line."""

__version__ = "0.1.0"
__all__ = ["__version__"]
