"""bail: Best-Action Imitation Learning for batch deep reinforcement learning.

``bail.fit(data, algo="bail", **settings)`` trains from Python (:func:`bail.api.fit`) and
``bail.load_policy(path)`` reads a trained policy (:func:`bail.rundir.load_policy`); both are
imported on first use, so that ``import bail`` stays light. The stages are in ``bail.returns``,
``bail.envelope``, ``bail.selection`` and ``bail.imitation``.
"""

__version__ = "0.1.0"

_LAZY = {"fit": "bail.api", "load_policy": "bail.rundir"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'bail' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_LAZY])
