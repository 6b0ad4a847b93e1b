"""An actor switches to each newer version and keeps its weights on anything else."""
import numpy as np
import pytest
import torch
import zenoh

from actor.service import EpsilonGreedy
from proto.messages import Weights, encode
from proto.network import QNetwork, to_weights
from proto.rejections import defended


class _Sample:
    def __init__(self, payload: bytes) -> None:
        self.key_expr = "dino/t/weights/broadcast"
        self.payload = zenoh.ZBytes(payload)


def _params(net):
    return {k: v.detach().numpy().copy() for k, v in net.state_dict().items()}


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_switches_to_newer_versions_only():
    policy = EpsilonGreedy(2, 0.0, np.random.default_rng(0))
    torch.manual_seed(1)
    v2, v1 = QNetwork(2), QNetwork(2)
    policy.offer(to_weights(v2, 2))
    policy.offer(to_weights(v1, 1))  # older than what is pending: ignored
    policy.refresh()
    assert policy.version == 2
    assert _same(policy.params, _params(v2))
    policy.offer(to_weights(v1, 2))  # same version again: ignored
    policy.refresh()
    assert _same(policy.params, _params(v2))


def test_rejects_other_architectures_and_corrupt_payloads():
    policy = EpsilonGreedy(2, 0.0, np.random.default_rng(0))
    before = {k: v.copy() for k, v in policy.params.items()}
    handle = defended(Weights, policy.offer, policy.rejections)
    handle(_Sample(encode(to_weights(QNetwork(3), 5))))
    corrupt = bytearray(encode(to_weights(QNetwork(2), 6)))
    corrupt[-100] ^= 0x55
    handle(_Sample(bytes(corrupt)))
    handle(_Sample(b"\x00garbage"))
    policy.refresh()
    assert policy.version == 0
    assert _same(policy.params, before)
    counts = policy.rejections.snapshot()
    assert counts.get("wrong_arch") == 1
    assert sum(counts.values()) == 3


def test_epsilon_greedy():
    policy = EpsilonGreedy(2, 1.0, np.random.default_rng(0))
    obs = np.zeros((4, 80, 80), np.uint8)
    actions = {policy.act(obs) for _ in range(50)}
    assert actions == {0, 1}
    policy.epsilon = 0.0
    assert len({policy.act(obs) for _ in range(10)}) == 1


def test_follows_a_dueling_network_and_acts_greedily_in_it():
    policy = EpsilonGreedy(3, 0.0, np.random.default_rng(0), dueling=True)
    torch.manual_seed(2)
    dueling = QNetwork(3, dueling=True).eval()
    policy.offer(to_weights(dueling, 4))
    policy.refresh()
    assert (policy.version, policy.arch) == (4, dueling.arch)
    stacks = np.random.default_rng(3).integers(0, 256, (20, 4, 80, 80), dtype=np.uint8)
    with torch.no_grad():
        expected = dueling(torch.from_numpy(stacks)).argmax(dim=1).tolist()
    assert [policy.act(s) for s in stacks] == expected


def test_its_initial_random_weights_are_of_the_architecture_asked_for():
    plain = EpsilonGreedy(3, 0.0, np.random.default_rng(0))
    dueling = EpsilonGreedy(3, 0.0, np.random.default_rng(0), dueling=True)
    assert plain.arch == QNetwork(3).arch and dueling.arch == QNetwork(3, dueling=True).arch
    assert dueling.params.keys() == _params(QNetwork(3, dueling=True)).keys()
    assert dueling.act(np.zeros((4, 80, 80), np.uint8)) in (0, 1, 2)


def _diverged(net, version: int, value: float) -> Weights:
    """Weights of ``net`` with one value replaced by ``value``, their checksum right."""
    msg = to_weights(net, version)
    dtype, shape, raw = msg.tensors["head.bias"]
    a = np.frombuffer(raw, "<f4").copy()
    a[0] = value
    msg.tensors["head.bias"] = (dtype, shape, a.tobytes())
    msg.checksum = msg.compute_checksum()
    return msg


def test_refuses_weights_that_are_not_finite_and_keeps_its_own():
    policy = EpsilonGreedy(2, 0.0, np.random.default_rng(0))
    torch.manual_seed(4)
    good = QNetwork(2)
    policy.offer(to_weights(good, 1))
    policy.refresh()
    handle = defended(Weights, policy.offer, policy.rejections)
    for version, value in ((2, float("nan")), (3, float("inf")), (4, float("-inf"))):
        handle(_Sample(encode(_diverged(good, version, value))))
    policy.refresh()
    assert policy.version == 1
    assert _same(policy.params, _params(good))
    assert policy.rejections.snapshot() == {"bad_field_value": 3}


@pytest.mark.parametrize("dueling", [True, False])
def test_refuses_the_other_architecture_of_the_same_action_count(dueling):
    """A dueling actor refuses the plain network's weights of its action count (and the
    other way round), even at a newer version: it keeps its own and counts wrong_arch."""
    policy = EpsilonGreedy(3, 0.0, np.random.default_rng(0), dueling=dueling)
    torch.manual_seed(5)
    own, other = QNetwork(3, dueling=dueling), QNetwork(3, dueling=not dueling)
    assert other.arch != policy.arch and other.arch.endswith("-a3")
    handle = defended(Weights, policy.offer, policy.rejections)
    handle(_Sample(encode(to_weights(own, 1))))
    policy.refresh()
    handle(_Sample(encode(to_weights(other, 2))))
    policy.refresh()
    assert (policy.version, policy.arch) == (1, own.arch)
    assert _same(policy.params, _params(own))
    assert policy.rejections.snapshot() == {"wrong_arch": 1}
    handle(_Sample(encode(to_weights(own, 3))))  # its own architecture again: taken
    policy.refresh()
    assert policy.version == 3
