"""The DDPG update's gradients by the networks' closed-form backward passes (no autograd graph).

Both networks are ReLU MLPs, ``z_i = h_{i-1} W_iᵀ + b_i``, ``h_i = max(z_i, 0)``,
so their gradients are a handful of matrix products:

.. math::

    \\frac{\\partial L}{\\partial W_i} = g_iᵀ h_{i-1}, \\qquad
    \\frac{\\partial L}{\\partial b_i} = \\textstyle\\sum_{\\text{batch}} g_i, \\qquad
    g_{i-1} = (g_i W_i) \\odot [h_{i-1} > 0]

with ``g_i = ∂L/∂z_i``.  Written out, the update does exactly the work it needs
and nothing else: the critic step (Algorithm 1, line 11) takes the critic's
weight gradients, the actor step (line 12) takes only ``∂Q/∂a`` through the
critic (no critic weight gradients) and the actor's weight gradients; the
weight gradients are formed as ``h_{i-1}ᵀ g_i`` (contiguous, a fifth of the
transposed product's cost on the CPU).  :class:`rl.DDPG` uses this by default
(``DDPGConfig.manual_backward``), with :class:`FlatAdam` taking the step; the
tests check both against torch autograd and ``torch.optim.Adam``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["linears", "mlp_forward", "mlp_backward", "critic_update_grads", "actor_update_grads", "FlatAdam",
           "adam_step", "flatten_parameters", "attach_parameters", "ADAM_BETAS", "ADAM_EPS"]

ADAM_BETAS = (0.9, 0.999)
"""Adam's moment decays β₁, β₂ (torch.optim.Adam's defaults), for every learning step (torch's and rl.fused's)."""
ADAM_EPS = 1e-8
"""Adam's ϵ (torch.optim.Adam's default)."""

_relu_grad = torch.ops.aten.threshold_backward  # g ⊙ [h > 0], the ReLU's own backward kernel


def linears(net: nn.Sequential) -> list[nn.Linear]:
    """The Linear layers of an MLP built as Linear, ReLU, …, Linear."""
    return [m for m in net if isinstance(m, nn.Linear)]


def mlp_forward(layers: list[nn.Linear], x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """Output of the MLP (before any output squashing) and the input of every layer."""
    inputs = []
    h = x
    last = len(layers) - 1
    for i, lin in enumerate(layers):
        inputs.append(h)
        h = torch.addmm(lin.bias, h, lin.weight.t())  # z_i = h_{i-1} W_iᵀ + b_i
        if i < last:
            h.clamp_(min=0.0)  # h_i = max(z_i, 0)
    return h, inputs


def mlp_backward(layers: list[nn.Linear], inputs: list[torch.Tensor], g: torch.Tensor, *,
                 weights: bool = True, input_cols: slice | None = None):
    """Back-propagate ``g = ∂L/∂(output)`` through the MLP.

    Parameters
    ----------
    layers, inputs : from :func:`mlp_forward`
    g : (batch, out) tensor
    weights : bool
        Form the weight and bias gradients (False: only propagate).
    input_cols : slice, optional
        Also return ``∂L/∂x[:, input_cols]`` (the critic's action columns).

    Returns
    -------
    grads : list of tensors
        ``[∂W_0, ∂b_0, ∂W_1, ∂b_1, …]`` in the order of ``nn.Module.parameters()`` (empty unless ``weights``).
    dx : tensor or None
    """
    grads: list[torch.Tensor] = []
    dx = None
    for i in range(len(layers) - 1, -1, -1):
        W = layers[i].weight
        if weights:
            grads.append(g.sum(0))  # ∂b_i = Σ g_i
            grads.append(torch.mm(inputs[i].t(), g).t())  # ∂W_i = (h_{i-1}ᵀ g_i)ᵀ, a transposed view
        if i > 0:
            g = _relu_grad(torch.mm(g, W), inputs[i], 0.0)  # g_{i-1} = (g_i W_i) ⊙ [h_{i-1} > 0]
        elif input_cols is not None:
            dx = torch.mm(g, W[:, input_cols])
    grads.reverse()  # built last layer first as (∂b, ∂W): now [∂W_0, ∂b_0, ∂W_1, …], parameters() order
    return grads, dx


@torch.no_grad()
def critic_update_grads(critic: list[nn.Linear], actor_t: list[nn.Linear], critic_t: list[nn.Linear],
                        s: torch.Tensor, a: torch.Tensor, r: torch.Tensor, s2: torch.Tensor, d: torch.Tensor,
                        gamma: float) -> tuple[list[torch.Tensor], torch.Tensor]:
    """Gradients of the critic loss (Algorithm 1, lines 10–11) and the loss.

    .. math::

        y = r + γ (1 − d) Q'(s', μ'(s')), \\qquad L = \\frac{1}{B} \\sum (y − Q(s, a))^2
    """
    pre, _ = mlp_forward(actor_t, s2)
    q2, _ = mlp_forward(critic_t, torch.cat([s2, torch.sigmoid(pre)], dim=1))
    y = torch.addcmul(r, (1.0 - d), q2, value=gamma)  # line 10
    q, inputs = mlp_forward(critic, torch.cat([s, a], dim=1))
    err = q - y
    loss = torch.mean(err * err)  # line 11
    grads, _ = mlp_backward(critic, inputs, err.mul_(2.0 / q.shape[0]))  # ∂L/∂Q = 2 (Q − y) / B
    return grads, loss


@torch.no_grad()
def actor_update_grads(actor: list[nn.Linear], critic: list[nn.Linear], s: torch.Tensor,
                       obs_dim: int) -> tuple[list[torch.Tensor], torch.Tensor]:
    """Gradients of the actor loss ``−mean Q(s, μ(s))`` (Algorithm 1, line 12) and the loss.

    Only ``∂Q/∂a`` is propagated through the critic: its weight gradients are never formed.

    .. math::

        ∇_{θ^μ} J ≈ \\frac{1}{B} \\sum ∇_a Q(s, a)|_{a = μ(s)} ∇_{θ^μ} μ(s)
    """
    pre, a_inputs = mlp_forward(actor, s)
    mu = torch.sigmoid(pre)
    q, c_inputs = mlp_forward(critic, torch.cat([s, mu], dim=1))
    B = s.shape[0]
    g_q = torch.full_like(q, -1.0 / B)  # ∂L/∂Q for L = −mean Q
    _, dq_da = mlp_backward(critic, c_inputs, g_q, weights=False, input_cols=slice(obs_dim, None))
    g = dq_da.mul_(mu * (1.0 - mu))  # sigmoid' = μ (1 − μ)
    grads, _ = mlp_backward(actor, a_inputs, g)
    return grads, -q.mean()


@torch.no_grad()
def flatten_parameters(params) -> torch.Tensor:
    """Re-point ``params`` at consecutive slices of one new flat buffer (their values copied) and return it.

    The parameters stay their module's (``state_dict``/``load_state_dict`` work as before); the buffer sees
    every change to them and they see every change to it.
    """
    params = list(params)
    flat = torch.cat([p.detach().reshape(-1) for p in params])
    attach_parameters(params, flat)
    return flat


@torch.no_grad()
def attach_parameters(params, flat: torch.Tensor) -> None:
    """Copy ``params``' values into ``flat`` and make them its consecutive views: how a copied network is
    re-attached to its copied buffer (a deep copy or a pickle copies each parameter on its own)."""
    off = 0
    for p in params:
        k = p.numel()
        flat[off: off + k].copy_(p.detach().reshape(-1))
        p.data = flat[off: off + k].view_as(p)
        off += k


class FlatAdam:
    """Adam over one flat buffer that holds all of a module's parameters: a handful of vector operations per step.

    The parameters are re-pointed at slices of the buffer (they stay the
    module's parameters; ``state_dict``/``load_state_dict`` work as before).
    The arithmetic is ``torch.optim.Adam``'s (Kingma & Ba, bias-corrected),
    without its per-call bookkeeping, which costs more than the step itself
    for networks this small.

    .. math::

        m ← β_1 m + (1 − β_1) g, \\quad v ← β_2 v + (1 − β_2) g^2, \\quad
        θ ← θ − \\frac{α}{1 − β_1^t} \\frac{m}{\\sqrt{v / (1 − β_2^t)} + ϵ}
    """

    def __init__(self, params, lr: float, betas: tuple[float, float] = ADAM_BETAS, eps: float = ADAM_EPS) -> None:
        params = list(params)
        if not params:
            raise ValueError("FlatAdam needs at least one parameter")
        self.lr, self.betas, self.eps = float(lr), betas, float(eps)
        self.flat = flatten_parameters(params)
        self.grad = torch.zeros_like(self.flat)
        self.m = torch.zeros_like(self.flat)
        self.v = torch.zeros_like(self.flat)
        self.t = 0
        self._point_grads(params)

    def _point_grads(self, params) -> None:
        self._grad_views = []
        off = 0
        for p in params:
            self._grad_views.append(self.grad[off: off + p.numel()].view_as(p))
            off += p.numel()

    def attach(self, params) -> None:
        """Make ``params`` (a copy's: their values kept) views of this optimiser's buffer again, and its gradient
        views views of its gradient buffer (a pickle copies every view on its own)."""
        params = list(params)
        attach_parameters(params, self.flat)
        self._point_grads(params)

    @torch.no_grad()
    def step(self, grads: list[torch.Tensor]) -> None:
        """One Adam step with ``grads`` given in the parameters' order."""
        for view, g in zip(self._grad_views, grads):
            view.copy_(g)
        self.t += 1
        adam_step(self.flat, self.grad, self.m, self.v, self.t, self.lr, self.betas, self.eps)


@torch.no_grad()
def adam_step(flat: torch.Tensor, grad: torch.Tensor, m: torch.Tensor, v: torch.Tensor, t: int, lr: float,
              betas: tuple[float, float] = ADAM_BETAS, eps: float = ADAM_EPS) -> None:
    """Adam's ``t``-th step on the flat parameters ``flat`` in place (its moments ``m``, ``v`` updated too)."""
    b1, b2 = betas
    m.lerp_(grad, 1.0 - b1)  # m ← β1 m + (1 − β1) g
    v.mul_(b2).addcmul_(grad, grad, value=1.0 - b2)  # v ← β2 v + (1 − β2) g²
    denom = (v.sqrt() / math.sqrt(1.0 - b2**t)).add_(eps)
    flat.addcdiv_(m, denom, value=-lr / (1.0 - b1**t))  # θ ← θ − α m̂ / (√v̂ + ϵ)
