"""The acting path: :class:`DuelingForward` (NumPy) against the torch modules on the shipped policies,
and the intent model's inference path against its module forward on the shipped checkpoint.

Random observations (inside the clip bound) and real ones (a world's decision inputs, encoded
as each expert reads them, S_aug through the policy's own intent stage), batch 1 and batch 100.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from icsrl_mav.agents.ensemble import EnsemblePolicy, Expert, expert_outputs, load_ensemble, switch
from icsrl_mav.agents.network import DuelingForward, DuelingQNetwork, StackedDuelingForward, acting_forward
from icsrl_mav.env import OBS_BOUND
from icsrl_mav.errors import ConfigError, InputError
from icsrl_mav.intent.predictor import IntentPredictor
from icsrl_mav.intent.stage import IntentStage
from icsrl_mav.methods import REPO_ROOT
from icsrl_mav.scenario import get_scenario
from icsrl_mav.world import World

TOLERANCE = 1e-5
"""The issue's agreement bound with torch: absolute on real inputs (Q-values of order 1-10,
positions in units of 10 m), relative to the row's Q scale on random ones."""
SHIPPED = [("ics", "static"), ("ddqn", "static")]


def _policy(method: str, scenario: str) -> EnsemblePolicy:
    return load_ensemble(REPO_ROOT / "policies" / method, get_scenario(scenario))


def _torch_q(network: DuelingQNetwork, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with torch.no_grad():
        out = network(torch.from_numpy(obs))
    return out.q.numpy(), out.value[:, 0].numpy()


def _clipped(observations: list[np.ndarray]) -> list[np.ndarray]:
    return [np.clip(o, -OBS_BOUND, OBS_BOUND).astype(np.float32) for o in observations]


def _flown(method: str, scenario: str, n: int, steps: int) -> list[tuple[object, list[np.ndarray]]]:
    """``(decision, each expert's clipped observations)`` of ``n`` worlds over ``steps`` decisions
    flown by the policy; the observations come from a twin policy fed the same inputs (its intent
    stage then holds the same tracks)."""
    policy, twin = _policy(method, scenario), _policy(method, scenario)
    world = World(policy.config, n, seed=11)
    out = []
    for _ in range(steps):
        x = world.decision_input()
        decision = policy.decide(x)
        out.append((decision, _clipped(twin.observations(x))))
        world.step(decision.command)
    return out


@pytest.mark.parametrize(("method", "scenario"), SHIPPED)
@pytest.mark.parametrize("batch", [1, 100])
def test_numpy_forward_agrees_with_torch_on_random_observations(method: str, scenario: str, batch: int) -> None:
    """Anywhere in the clip range, where Q reaches a few hundred: float32 rounding of a 256-term dot
    product grows with the terms summed, so the bound is 1e-5 of each row's largest |Q| (at least 1)."""
    rng = np.random.default_rng(batch)
    for expert in _policy(method, scenario).experts:
        obs = rng.uniform(-OBS_BOUND, OBS_BOUND, (batch, expert.layout.size)).astype(np.float32)
        q, value = DuelingForward(expert.network)(obs)
        q_ref, value_ref = _torch_q(expert.network, obs)
        assert q.dtype == np.float32 and q.shape == (batch, 15) and value.shape == (batch,)
        scale = np.maximum(1.0, np.abs(q_ref).max(axis=1))
        worst = float((np.abs(q - q_ref).max(axis=1) / scale).max())
        worst = max(worst, float((np.abs(value - value_ref) / scale).max()))
        assert worst <= TOLERANCE, f"{expert.name}: largest difference {worst:.2e} of the row's |Q| (> {TOLERANCE:g})"


@pytest.mark.parametrize(("method", "scenario"), SHIPPED)
@pytest.mark.parametrize("batch", [1, 100])
def test_numpy_forward_agrees_with_torch_on_real_observations(method: str, scenario: str, batch: int) -> None:
    policy = _policy(method, scenario)
    forwards = [DuelingForward(e.network) for e in policy.experts]
    worst = 0.0
    for _, obs in _flown(method, scenario, batch, steps=60 if batch == 1 else 20):
        q, value = expert_outputs(policy.experts, obs)  # the torch modules
        for k, (forward, o) in enumerate(zip(forwards, obs, strict=True)):
            q_np, value_np = forward(o)
            worst = max(worst, float(np.abs(q_np - q[:, k]).max()), float(np.abs(value_np - value[:, k]).max()))
    assert worst <= TOLERANCE, f"largest difference to torch {worst:.2e} (> {TOLERANCE:g})"


def test_a_row_gives_the_same_q_alone_and_inside_a_batch_of_100() -> None:
    network = _policy("ics", "static").experts[1].network
    obs = np.random.default_rng(0).uniform(-1.0, 1.0, (100, network.obs_size)).astype(np.float32)
    forward = DuelingForward(network)
    q_batch, v_batch = forward(obs)
    for i in (0, 37, 99):
        q_one, v_one = forward(obs[i : i + 1])
        np.testing.assert_array_equal(q_one[0], q_batch[i])
        np.testing.assert_array_equal(v_one[0], v_batch[i])


def test_the_policy_decides_as_the_torch_modules_would() -> None:
    """Same actions and experts as the switch over the modules' outputs, on 100 worlds for 60 steps
    (except a near-tie, whose best two scores are closer than the rounding difference)."""
    policy = _policy("ics", "static")
    for d, obs in _flown("ics", "static", 100, 60):
        q, value = expert_outputs(policy.experts, obs)
        ref = switch(q, value, policy.rule, policy.names)
        np.testing.assert_allclose(d.info["q"], q, rtol=TOLERANCE, atol=TOLERANCE)
        score = np.sort((q - value[:, :, None]).reshape(100, -1), axis=1)
        clear = score[:, -1] - score[:, -2] > 2 * TOLERANCE
        assert clear.mean() > 0.9
        np.testing.assert_array_equal(d.action[clear], ref.action[clear])
        np.testing.assert_array_equal(d.expert[clear], ref.expert[clear])


def test_forward_copies_the_weights_and_checks_its_input() -> None:
    network = DuelingQNetwork(4, 3, (8,))
    forward = DuelingForward(network)
    obs = np.ones((2, 4), np.float32)
    before = forward(obs)[0].copy()
    with torch.no_grad():
        network.advantage_head.bias.add_(1.0)  # training further does not reach an exported forward
    np.testing.assert_array_equal(forward(obs)[0], before)
    assert not np.array_equal(DuelingForward(network)(obs)[0], before)
    with pytest.raises(InputError, match=r"need observations \(B, 4\)"):
        forward(np.ones((2, 5), np.float32))


class ConstantQ(DuelingQNetwork):
    """A network with a forward of its own (a test double): Q = 1 for every action."""

    def forward(self, obs: torch.Tensor):  # type: ignore[override]
        from icsrl_mav.agents.network import DuelingOutput

        v = torch.zeros((obs.shape[0], 1))
        a = torch.ones((obs.shape[0], self.n_actions))
        return DuelingOutput(q=v + a, value=v, advantage=a)


def test_a_network_with_its_own_forward_acts_through_it() -> None:
    network = ConstantQ(4, 3, (8,))
    with pytest.raises(ConfigError, match="forward of its own"):
        DuelingForward(network)
    q, value = acting_forward(network)(np.zeros((2, 4), np.float32))
    np.testing.assert_array_equal(q, np.ones((2, 3)))
    np.testing.assert_array_equal(value, np.zeros(2))
    assert isinstance(acting_forward(DuelingQNetwork(4, 3, (8,))), DuelingForward)


@pytest.mark.parametrize("batch", [1, 100])
def test_intent_inference_agrees_with_the_module_forward_on_the_shipped_model(batch: int) -> None:
    """``IntentPredictor.positions`` (features, ``torch.lstm``, decoding) against the module's
    ``forward`` on the same features, on real windows from the policy's own intent stage."""
    from icsrl_mav.intent.features import build_features, decode_positions

    config = get_scenario("static")
    predictor = IntentPredictor.load(REPO_ROOT / "policies" / "intent")
    stage = IntentStage.for_scenario(config, predictor, batch)
    world = World(config, batch, seed=2, measure_all=True)
    compared = 0
    for _ in range(40):
        pos, vel = world.meas_pos, world.meas_vel
        valid = np.isfinite(pos).all(axis=-1)
        x = dataclasses.replace(
            world.decision_input(),
            hostile_valid=valid,
            hostile_pos_m=np.nan_to_num(pos),
            hostile_vel_m_s=np.nan_to_num(vel),
        )
        stage(x)
        wi, ki = np.nonzero(stage.ready)
        if wi.size:
            track, own = stage.history.windows(wi, ki)
            fast = predictor.positions(track, own)
            feats, rot = build_features(track, own)
            with torch.no_grad():
                out = predictor.model(torch.from_numpy(feats)).numpy()
            reference = decode_positions(out, track[:, -1], rot, predictor.layout.lead_s)
            np.testing.assert_allclose(fast / 10.0, reference / 10.0, rtol=0, atol=TOLERANCE)  # in units of 10 m
            compared += wi.size
        world.step(np.tile([[0.0, 0.02]], (batch, 1)))
    assert compared >= 5 * batch


def test_random_windows_through_the_intent_inference_agree_with_the_module() -> None:
    predictor = IntentPredictor.load(REPO_ROOT / "policies" / "intent")
    rng = np.random.default_rng(3)
    window = predictor.layout.window_steps
    for batch in (1, 100):
        start = rng.uniform(0, 10_000, (batch, 1, 2))
        vel = rng.uniform(-15, 15, (batch, 1, 2))
        t = np.arange(window)[None, :, None]
        track = np.concatenate([start + vel * t, np.repeat(vel, window, axis=1)], axis=-1)
        own = np.concatenate([start + 800.0 + 25.0 * t, np.full((batch, window, 2), 25.0)], axis=-1)
        fast = predictor.positions(track, own)
        from icsrl_mav.intent.features import build_features, decode_positions

        feats, rot = build_features(track, own)
        with torch.no_grad():
            out = predictor.model(torch.from_numpy(feats)).numpy()
        reference = decode_positions(out, track[:, -1], rot, predictor.layout.lead_s)
        np.testing.assert_allclose(fast / 10.0, reference / 10.0, rtol=0, atol=TOLERANCE)


def test_expert_layouts_share_one_encoding() -> None:
    policy = _policy("ics", "static")
    x = World(policy.config, 3, seed=1).decision_input()
    obs = policy.observations(x)
    assert [e.name for e in policy.experts] == ["nav", "main", "eva"]
    assert obs[0] is obs[2] and obs[1] is not obs[0]  # nav and eva read the same layout of the same input
    assert isinstance(policy.experts[0], Expert)


@pytest.mark.parametrize("batch", [1, 7, 100])
def test_the_stacked_forward_equals_each_experts_own_forward_bit_for_bit(batch: int) -> None:
    """StackedDuelingForward (the ensemble's acting path): the shipped ics experts, nav and eva sharing
    an input, give the bits of their own DuelingForward, in every row of any batch."""
    policy = _policy("ics", "static")
    assert policy._stack is not None and policy._stack.groups == [[0, 2], [1]]
    forwards = [DuelingForward(e.network) for e in policy.experts]
    rng = np.random.default_rng(batch)
    shared = rng.uniform(-OBS_BOUND, OBS_BOUND, (batch, policy.experts[0].layout.size)).astype(np.float32)
    intent = rng.uniform(-OBS_BOUND, OBS_BOUND, (batch, policy.experts[1].layout.size)).astype(np.float32)
    q, value = policy._stack([shared, intent])
    assert q.shape == (batch, 3, 15) and value.shape == (batch, 3) and q.dtype == np.float32
    for k, o in enumerate((shared, intent, shared)):
        q_k, value_k = forwards[k](o)
        np.testing.assert_array_equal(q[:, k], q_k, err_msg=policy.names[k])
        np.testing.assert_array_equal(value[:, k], value_k, err_msg=policy.names[k])
    with pytest.raises(InputError, match=r"need observations \(B, 42\)"):
        policy._stack([intent, intent])


def test_stacking_needs_equal_widths_and_keeps_each_networks_place() -> None:
    torch.manual_seed(0)
    small, other, wide = DuelingQNetwork(4, 15, (8,)), DuelingQNetwork(6, 15, (8,)), DuelingQNetwork(4, 15, (16,))
    assert StackedDuelingForward.fits([small, other]) and not StackedDuelingForward.fits([small, wide])
    with pytest.raises(ConfigError, match="differ after the first layer"):
        StackedDuelingForward([small, wide], [[0, 1]])
    rng = np.random.default_rng(0)
    obs_small, obs_other = rng.normal(size=(3, 4)).astype(np.float32), rng.normal(size=(3, 6)).astype(np.float32)
    q, value = StackedDuelingForward([small, other], [[1], [0]])([obs_other, obs_small])  # groups out of order
    for k, (network, o) in enumerate(((small, obs_small), (other, obs_other))):
        q_k, value_k = DuelingForward(network)(o)
        np.testing.assert_array_equal(q[:, k], q_k)
        np.testing.assert_array_equal(value[:, k], value_k)
