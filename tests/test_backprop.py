"""The update's closed-form gradients and flat Adam against torch autograd and torch.optim.Adam."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from rl.backprop import FlatAdam, actor_update_grads, critic_update_grads, linears
from rl.ddpg import DDPG, Actor, Critic, DDPGConfig


def _batch(B=64, obs=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    s, s2 = torch.rand(B, obs, generator=g), torch.rand(B, obs, generator=g)
    a, r = torch.rand(B, 1, generator=g), torch.randn(B, 1, generator=g)
    d = (torch.rand(B, 1, generator=g) < 0.2).float()
    return s, a, r, s2, d


@pytest.mark.parametrize("hidden", [(400,), (64, 32), (16, 16, 8)])
def test_critic_gradients_equal_autograd(hidden):
    torch.manual_seed(1)
    critic, critic_t, actor_t = Critic(3, 1, hidden), Critic(3, 1, hidden), Actor(3, 1, hidden)
    s, a, r, s2, d = _batch()
    grads, loss = critic_update_grads(linears(critic.net), linears(actor_t.net), linears(critic_t.net),
                                      s, a, r, s2, d, 0.99)
    with torch.no_grad():
        y = r + 0.99 * (1 - d) * critic_t(s2, actor_t(s2))
    ref = torch.mean((y - critic(s, a)) ** 2)
    ref_grads = torch.autograd.grad(ref, list(critic.parameters()))
    assert float(loss) == pytest.approx(float(ref.detach()), rel=1e-6)
    assert len(grads) == len(ref_grads)
    for g, h in zip(grads, ref_grads):
        assert g.shape == h.shape
        assert torch.allclose(g, h, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("hidden", [(400,), (64, 32)])
def test_actor_gradients_equal_autograd_and_form_no_critic_gradient(hidden):
    torch.manual_seed(2)
    actor, critic = Actor(3, 1, hidden), Critic(3, 1, hidden)
    s = _batch()[0]
    grads, loss = actor_update_grads(linears(actor.net), linears(critic.net), s, 3)
    ref = -critic(s, actor(s)).mean()
    ref_grads = torch.autograd.grad(ref, list(actor.parameters()))
    assert float(loss) == pytest.approx(float(ref.detach()), rel=1e-6)
    for g, h in zip(grads, ref_grads):
        assert torch.allclose(g, h, rtol=1e-5, atol=1e-8)
    assert all(p.grad is None for p in critic.parameters())


def test_flat_adam_equals_torch_adam_and_keeps_the_module_parameters():
    torch.manual_seed(3)
    a, b = Critic(3, 1, (32,)), Critic(3, 1, (32,))
    b.load_state_dict(a.state_dict())
    flat = FlatAdam(a.parameters(), lr=1e-2)
    ref = torch.optim.Adam(b.parameters(), lr=1e-2)
    x = torch.rand(16, 4)
    for _ in range(50):
        grads = torch.autograd.grad(a.net(x).pow(2).mean(), list(a.parameters()))
        flat.step(list(grads))
        ref.zero_grad()
        b.net(x).pow(2).mean().backward()
        ref.step()
    for p, q in zip(a.parameters(), b.parameters()):
        assert torch.allclose(p, q, rtol=1e-5, atol=1e-6)
    first = next(a.parameters())  # the parameters live in the flat buffer; state_dict loads in place
    assert first.data_ptr() == flat.flat.data_ptr()
    a.load_state_dict(b.state_dict())
    assert torch.equal(flat.flat[: first.numel()], next(b.parameters()).detach().reshape(-1))


def test_ddpg_updates_equal_with_closed_form_and_autograd_gradients():
    cfg = DDPGConfig(batch_size=64, learning_starts=64, hidden=(48,), seed=4, target_update_every=1, tau=0.05,
                     actor_lr=1e-3, critic_lr=1e-3)
    agents = [DDPG(3, 1, replace(cfg, manual_backward=m)) for m in (True, False)]
    rng = np.random.default_rng(0)
    for _ in range(200):
        s, a, s2 = rng.random(3), rng.random(1), rng.random(3)
        r, done = rng.normal(), rng.random() < 0.1
        for ag in agents:
            ag.remember(s, a, r, s2, done)
    for _ in range(40):
        losses = [ag.update() for ag in agents]
        assert losses[0]["critic_loss"] == pytest.approx(losses[1]["critic_loss"], rel=1e-4)
    for (k, va), (_, vb) in zip(agents[0].state_tensors().items(), agents[1].state_tensors().items()):
        assert torch.allclose(va, vb, rtol=1e-4, atol=1e-6), k
    obs = np.array([0.4, 0.5, 0.6])
    assert agents[0].act(obs)[0] == pytest.approx(agents[1].act(obs)[0], abs=1e-5)
