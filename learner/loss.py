"""TD targets of the three update rules, and the loss of one batch."""
from __future__ import annotations

import torch
from torch import nn


def td_target(algo: str, rewards: torch.Tensor, terminals: torch.Tensor,
              gamma: float | torch.Tensor,
              q_next_target: torch.Tensor, q_next_online: torch.Tensor | None = None,
              next_epsilons: torch.Tensor | None = None) -> torch.Tensor:
    """y = r + gamma * (1 - done) * V(s'), with V(s') by the chosen rule.

    For n-step returns ``rewards`` is the discounted sum and ``gamma`` the per-sample
    gamma ** k of the k steps taken.

    dqn: max_a Q_target(s', a). ddqn: Q_target(s', argmax_a Q_online(s', a)).
    esarsa: sum_a pi(a|s') Q_target(s', a), pi epsilon-greedy in Q_target with the
    epsilon the actor used.
    """
    if algo == "dqn":
        v_next = q_next_target.max(dim=1).values
    elif algo == "ddqn":
        greedy = q_next_online.argmax(dim=1, keepdim=True)
        v_next = q_next_target.gather(1, greedy).squeeze(1)
    elif algo == "esarsa":
        n_actions = q_next_target.shape[1]
        eps = next_epsilons.unsqueeze(1)
        pi = eps / n_actions * torch.ones_like(q_next_target)
        greedy = q_next_target.argmax(dim=1, keepdim=True)
        pi = pi.scatter_add(1, greedy, 1.0 - eps)
        v_next = (pi * q_next_target).sum(dim=1)
    else:
        raise ValueError(f"unknown algo {algo!r}")
    return rewards + gamma * (1.0 - terminals) * v_next


def batch_loss(algo: str, online: nn.Module, target: nn.Module, gamma: float | torch.Tensor,
               obs: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor,
               terminals: torch.Tensor, next_obs: torch.Tensor, next_epsilons: torch.Tensor,
               loss: str = "mse", weights: torch.Tensor | None = None,
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """MSE (or Huber) between Q(s, a) and the TD target, weighted per sample by
    ``weights`` (importance sampling) if given; returns (loss, mean Q(s, a), |TD error|)."""
    q = online(obs).gather(1, actions.long().unsqueeze(1)).squeeze(1)
    with torch.no_grad():
        q_next_target = target(next_obs)
        q_next_online = online(next_obs) if algo == "ddqn" else None
        y = td_target(algo, rewards, terminals, gamma, q_next_target, q_next_online, next_epsilons)
    if loss == "mse":
        per_sample = nn.functional.mse_loss(q, y, reduction="none")
    elif loss == "huber":
        per_sample = nn.functional.smooth_l1_loss(q, y, reduction="none")
    else:
        raise ValueError(f"unknown loss {loss!r}")
    value = (per_sample * weights).mean() if weights is not None else per_sample.mean()
    return value, q.detach().mean(), (q.detach() - y).abs()
