"""Eager-PyTorch reference: the same BC update, envelope epoch and DDPG update written the way the
original authors' code does it (one Python call per update, their batch sizes, torch.optim.Adam).

Prints one JSON line of seconds per step. Needs torch (`pip install torch==2.13.0`), which is not a
dependency of bail.
"""

import json
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

torch.manual_seed(0)
OBS, ACT = 11, 3


def mlp(sizes):
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers[:-1])


def per_step(fn, n):
    for _ in range(min(50, n)):
        fn()
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def bc(n=2000):
    obs, act = torch.randn(100_000, OBS), torch.rand(100_000, ACT) * 2 - 1
    policy = mlp([OBS, 400, 300, ACT])
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3)

    def step():
        idx = torch.randint(0, len(obs), (100,))
        loss = F.mse_loss(torch.tanh(policy(obs[idx])), act[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()

    return per_step(step, n)


def envelope_epoch(m=1_000_000):
    obs, G = torch.randn(m, OBS), torch.randn(m)
    n_train = int(0.8 * m)
    v = mlp([OBS, 128, 128, 1])
    opt = torch.optim.Adam(v.parameters(), lr=3e-3, weight_decay=2e-2)

    def epoch():
        perm = torch.randperm(n_train)
        for i in range(0, n_train - 999, 1000):
            idx = perm[i:i + 1000]
            pred, g = v(obs[idx]).squeeze(-1), G[idx]
            loss = ((pred - g) ** 2 * torch.where(pred >= g, 1.0, 10_000.0)).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()

    epoch()
    t = time.perf_counter()
    epoch()
    return time.perf_counter() - t


class Critic(nn.Module):
    def __init__(self):
        super().__init__()
        self.l1, self.l2, self.l3 = nn.Linear(OBS, 400), nn.Linear(400 + ACT, 300), nn.Linear(300, 1)

    def forward(self, s, a):
        q = F.relu(self.l1(s))
        return self.l3(F.relu(self.l2(torch.cat([q, a], 1))))


def ddpg(n=1000):
    """Fujimoto et al.'s DDPG.py train step (batch 100), on a random 100 k replay buffer."""
    import copy
    s, a, r, s2, d = (torch.randn(100_000, OBS), torch.rand(100_000, ACT), torch.randn(100_000, 1),
                      torch.randn(100_000, OBS), torch.zeros(100_000, 1))
    actor, critic = mlp([OBS, 400, 300, ACT]), Critic()
    actor_t, critic_t = copy.deepcopy(actor), copy.deepcopy(critic)
    a_opt = torch.optim.Adam(actor.parameters(), lr=1e-4)
    c_opt = torch.optim.Adam(critic.parameters(), lr=1e-3, weight_decay=1e-2)

    def step():
        idx = torch.randint(0, 100_000, (100,))
        with torch.no_grad():
            target = r[idx] + 0.99 * (1 - d[idx]) * critic_t(s2[idx], torch.tanh(actor_t(s2[idx])))
        c_loss = F.mse_loss(critic(s[idx], a[idx]), target)
        c_opt.zero_grad(); c_loss.backward(); c_opt.step()
        a_loss = -critic(s[idx], torch.tanh(actor(s[idx]))).mean()
        a_opt.zero_grad(); a_loss.backward(); a_opt.step()
        with torch.no_grad():
            for net, tgt in ((actor, actor_t), (critic, critic_t)):
                for p, tp in zip(net.parameters(), tgt.parameters()):
                    tp.mul_(0.995).add_(0.005 * p)

    return per_step(step, n)


if __name__ == "__main__":
    print(json.dumps({"torch": torch.__version__, "threads": torch.get_num_threads(), "bc_update_s": bc(),
                      "envelope_epoch_1M_s": envelope_epoch(), "ddpg_update_s": ddpg()}))
