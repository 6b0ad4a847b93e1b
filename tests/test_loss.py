import pytest
import torch

from learner.loss import batch_loss, td_target

R = torch.tensor([0.1, 0.1, -1.0])
DONE = torch.tensor([0.0, 0.0, 1.0])
Q_TARGET = torch.tensor([[1.0, 3.0], [4.0, 2.0], [10.0, 20.0]])
Q_ONLINE = torch.tensor([[5.0, 0.0], [0.0, 5.0], [0.0, 1.0]])
EPS = torch.tensor([0.2, 0.5, 0.3])
GAMMA = 0.9


def test_dqn_target_by_hand():
    y = td_target("dqn", R, DONE, GAMMA, Q_TARGET)
    # 0.1 + 0.9 * 3, 0.1 + 0.9 * 4, terminal: -1
    torch.testing.assert_close(y, torch.tensor([2.8, 3.7, -1.0]))


def test_double_dqn_target_by_hand():
    y = td_target("ddqn", R, DONE, GAMMA, Q_TARGET, q_next_online=Q_ONLINE)
    # online argmax picks a=0 then a=1: target values 1 and 2
    torch.testing.assert_close(y, torch.tensor([0.1 + 0.9 * 1.0, 0.1 + 0.9 * 2.0, -1.0]))


def test_expected_sarsa_target_by_hand():
    y = td_target("esarsa", R, DONE, GAMMA, Q_TARGET, next_epsilons=EPS)
    # pi(greedy) = 1 - eps + eps/2, pi(other) = eps/2
    v0 = 0.9 * 3.0 + 0.1 * 1.0
    v1 = 0.75 * 4.0 + 0.25 * 2.0
    torch.testing.assert_close(y, torch.tensor([0.1 + 0.9 * v0, 0.1 + 0.9 * v1, -1.0]))


def test_unknown_algo():
    with pytest.raises(ValueError):
        td_target("sarsa-lambda", R, DONE, GAMMA, Q_TARGET)


class _Fixed(torch.nn.Module):
    def __init__(self, table):
        super().__init__()
        self.table = table
        self.scale = torch.nn.Parameter(torch.tensor(1.0))

    def forward(self, obs):
        return self.table[obs[:, 0, 0, 0].long()] * self.scale


def test_batch_loss_is_mse_against_the_target():
    online_table = torch.tensor([[0.5, 2.0], [1.0, 1.0], [1.0, 3.0], [4.0, 2.0]])
    target_table = torch.tensor([[0.0, 0.0], [0.0, 0.0], [1.0, 3.0], [4.0, 2.0]])
    obs = torch.tensor([0, 1]).view(2, 1, 1, 1).expand(2, 4, 1, 1)
    next_obs = torch.tensor([2, 3]).view(2, 1, 1, 1).expand(2, 4, 1, 1)
    loss, q_mean, td = batch_loss("dqn", _Fixed(online_table), _Fixed(target_table), GAMMA,
                              obs, torch.tensor([1, 0]), R[:2], DONE[:2], next_obs, EPS[:2])
    q = torch.tensor([2.0, 1.0])
    y = torch.tensor([0.1 + 0.9 * 3.0, 0.1 + 0.9 * 4.0])
    torch.testing.assert_close(loss, ((q - y) ** 2).mean())
    torch.testing.assert_close(q_mean, q.mean())
    torch.testing.assert_close(td, (q - y).abs())


def test_importance_weights_scale_each_sample():
    table = torch.tensor([[1.0, 0.0], [2.0, 0.0]])
    obs = torch.tensor([0, 1]).view(2, 1, 1, 1).expand(2, 4, 1, 1)
    zero = torch.zeros(2)
    loss, _, _ = batch_loss("dqn", _Fixed(table), _Fixed(torch.zeros(2, 2)), GAMMA, obs,
                            torch.tensor([0, 0]), zero, zero, obs, zero,
                            weights=torch.tensor([1.0, 0.5]))
    torch.testing.assert_close(loss, torch.tensor((1.0 * 1.0 + 0.5 * 4.0) / 2))


def test_n_step_discount_per_sample():
    y = td_target("dqn", torch.tensor([1.0, 1.0]), torch.zeros(2), torch.tensor([0.81, 0.9]),
                  torch.tensor([[1.0, 2.0], [1.0, 2.0]]))
    torch.testing.assert_close(y, torch.tensor([1.0 + 0.81 * 2.0, 1.0 + 0.9 * 2.0]))
