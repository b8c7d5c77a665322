"""bail: Best-Action Imitation Learning for batch deep reinforcement learning.

``bail.fit(data, algo="bail", **settings)`` trains from Python (see :func:`bail.api.fit`); the
stages are in ``bail.returns``, ``bail.envelope``, ``bail.selection`` and ``bail.imitation``.
"""

__version__ = "0.1.0"


def fit(*args, **kwargs):
    """Train a policy from a batch: :func:`bail.api.fit` (imported on first use, so that
    ``import bail`` stays light)."""
    from bail.api import fit as _fit

    return _fit(*args, **kwargs)
