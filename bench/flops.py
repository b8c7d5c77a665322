"""FLOP counts of one training step, from the network shapes (multiply-add = 2 FLOPs).

Per sample, a dense forward pass costs its MACs M; the backward pass costs 2M when both weight
and input gradients are needed, M when only input gradients are.
"""


def mlp_macs(sizes: list[int]) -> int:
    return sum(a * b for a, b in zip(sizes[:-1], sizes[1:]))


def bc_update_flops(obs_dim=11, act_dim=3, hidden=(400, 300), batch=100) -> float:
    """Forward + backward of the policy on one minibatch: 3 M per sample."""
    return 2.0 * batch * 3 * mlp_macs([obs_dim, *hidden, act_dim])


def envelope_epoch_flops(n_train=800_000, obs_dim=11, hidden=(128, 128)) -> float:
    """One pass over the training split: forward + backward of V for every sample."""
    return 2.0 * n_train * 3 * mlp_macs([obs_dim, *hidden, 1])


def ddpg_update_flops(obs_dim=11, act_dim=3, batch=100) -> float:
    """Target (actor A + critic C forward), critic fit (3C), actor fit (actor 3A, critic forward and
    input-gradient 2C): 4A + 6C per sample."""
    A = mlp_macs([obs_dim, 400, 300, act_dim])
    C = obs_dim * 400 + (400 + act_dim) * 300 + 300
    return 2.0 * batch * (4 * A + 6 * C)
