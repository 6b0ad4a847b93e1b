"""Each update rule learns: a small pixel game whose optimal return is known.

MiniDino: an obstacle approaches the dino one column per step. Jumping when it is one
column away clears it; a jump lasts one step and the dino cannot jump while airborne,
so jumping two columns early is a delayed death (the rule must bootstrap to see it).
+0.1 per step alive, -1 on a crash, 10 steps per episode: the optimal return is 1.0.
"""
import numpy as np
import pytest
import torch
from torch import nn

from learner.settings import LearnerSettings
from learner.trainer import Trainer

SIZE = 8
STEPS = 10
OPTIMAL_RETURN = 0.1 * STEPS


class MiniDino:
    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def _obs(self) -> np.ndarray:
        img = np.zeros((1, SIZE, SIZE), np.uint8)
        img[0, SIZE - 1, self.distance] = 255
        img[0, 3 if self.airborne else SIZE - 1, 0] = 255
        return img

    def reset(self) -> np.ndarray:
        self.distance = int(self.rng.integers(3, 7))
        self.airborne = False
        self.t = 0
        return self._obs()

    def step(self, action: int):
        jumping = action == 1 and not self.airborne
        self.airborne = jumping
        self.distance -= 1
        self.t += 1
        if self.distance == 0:
            if not jumping:
                return self._obs(), -1.0, True, False
            self.distance = int(self.rng.integers(3, 7))
        return self._obs(), 0.1, False, self.t >= STEPS


def _small_q_network() -> nn.Module:
    return nn.Sequential(nn.Flatten(), nn.Linear(SIZE * SIZE, 64), nn.ReLU(), nn.Linear(64, 2))


def _greedy_return(net: nn.Module, episodes: int = 20) -> float:
    env = MiniDino(np.random.default_rng(1234))
    returns = []
    for _ in range(episodes):
        obs, total, done = env.reset(), 0.0, False
        while not done:
            with torch.no_grad():
                action = int(net(torch.tensor(obs[None])).argmax())
            obs, reward, terminated, truncated = env.step(action)
            total += reward
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


class _Scaled(nn.Module):
    """Pixels in [0, 255] -> [0, 1], as the real network does inside."""

    def __init__(self, body: nn.Module) -> None:
        super().__init__()
        self.body = body

    def forward(self, x):
        return self.body(x.float() / 255)


def _train(algo: str, updates: int = 800, epsilon: float = 0.3) -> float:
    settings = LearnerSettings(algo=algo, lr=1e-3, gamma=0.9, batch_size=32, target_sync=100,
                               device="cpu", seed=0)
    trainer = Trainer(settings, network=_Scaled(_small_q_network()))
    rng = np.random.default_rng(0)
    env = MiniDino(rng)
    buf = {k: [] for k in ("obs", "action", "reward", "done", "next_obs")}
    obs = env.reset()
    for i in range(updates):
        for _ in range(2):  # two env steps per update, epsilon-greedy on the online network
            if rng.random() < epsilon:
                action = int(rng.integers(2))
            else:
                with torch.no_grad():
                    action = int(trainer.online(torch.tensor(obs[None])).argmax())
            next_obs, reward, terminated, truncated = env.step(action)
            for k, v in zip(buf, (obs, action, reward, float(terminated), next_obs)):
                buf[k].append(v)
            obs = env.reset() if terminated or truncated else next_obs
        idx = rng.integers(0, len(buf["obs"]), settings.batch_size)
        pick = {k: np.asarray([buf[k][j] for j in idx]) for k in buf}
        trainer.step_tensors(torch.tensor(pick["obs"]), torch.tensor(pick["action"]),
                             torch.tensor(pick["reward"], dtype=torch.float32),
                             torch.tensor(pick["done"], dtype=torch.float32),
                             torch.tensor(pick["next_obs"]),
                             torch.full((settings.batch_size,), epsilon))
    return _greedy_return(trainer.online)


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny networks: more threads only contend
    yield
    torch.set_num_threads(threads)


def test_untrained_network_is_not_optimal():
    torch.manual_seed(0)
    assert _greedy_return(_Scaled(_small_q_network())) < OPTIMAL_RETURN - 0.5


@pytest.mark.parametrize("algo", ["dqn", "ddqn", "esarsa"])
def test_rule_reaches_the_optimal_return(algo):
    assert _train(algo) == pytest.approx(OPTIMAL_RETURN)
