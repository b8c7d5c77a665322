"""bail: Best-Action Imitation Learning for batch deep reinforcement learning."""

__version__ = "0.1.0"
