"""The upper envelope V(s) of the Monte-Carlo returns (eq. 3, Table 2, appendix B.3; docs/design.md
§4.3): the model and its clipping value (``model``), its fit with early stopping (``fit``), and the
fits kept in the cache (``cache``)."""

from bail.envelope.fit import fit_envelope, fit_schedule
from bail.envelope.model import (
    ENSEMBLE_RULES,
    Envelope,
    EnvelopeConfig,
    EnvelopeEnsemble,
    clip_value,
    clip_window,
    combine,
    describe_fit,
    envelope_loss,
    envelope_optimizer,
    envelope_stats,
    init_envelope,
    k_penalty,
)

__all__ = ["ENSEMBLE_RULES", "Envelope", "EnvelopeConfig", "EnvelopeEnsemble", "clip_value", "clip_window", "combine",
           "describe_fit", "envelope_loss", "envelope_optimizer", "envelope_stats", "fit_envelope", "fit_schedule",
           "init_envelope", "k_penalty"]
