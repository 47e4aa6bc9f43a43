"""Several DDPG seeds trained in lockstep, with one batched learning step for all of them.

A seed's learning step (:mod:`rl.backprop`) is a dozen small matrix products over a 256 × 400 batch;
for one seed the per-call overhead is a large share of it.  :class:`BatchedDDPG` holds S agents whose
weights live in stacked tensors, one ``(S, out, in)`` tensor per layer, and takes every seed's step at
once: the products become batched products (``torch.baddbmm``, ``torch.bmm``), the Adam step and the
soft target update one elementwise pass over all seeds' parameters.  Each seed keeps its own replay
buffer, exploration noise and random generator, so its arithmetic is the one of its own
:meth:`rl.DDPG.update` (to float rounding: batched and single products may round differently).

With Table I's networks (one hidden layer, a one-dimensional action) the step is by default the compiled
:class:`rl.fused.FusedStep` instead (``kernel="fused"``), spread over one thread per CPU: the same
arithmetic, transition by transition in C, several times faster than the batched products at this size
(``bench/bench_training.py``).  ``kernel="torch"`` keeps the batched products, which take any depth.

Every agent stays an ordinary :class:`rl.DDPG` whose parameters are views of the stacked tensors:
``batched.agents[i]`` acts, is scored, snapshotted and saved as any agent is.
"""

from __future__ import annotations

from concurrent.futures import wait
from dataclasses import replace

import numpy as np
import torch

from .backprop import adam_step
from .ddpg import DDPG, DDPGConfig, NumpyActor
from .fused import FusedStep, check_codes, supports
from .training import algorithm1, usable_cores

__all__ = ["BatchedDDPG", "train_batched"]

_relu_grad = torch.ops.aten.threshold_backward


class _Stack:
    """One network of every seed in one buffer: layer l's weight is a ``(S, out, in)`` view of it.

    ``seed_major``: a ``(S, P)`` buffer, a seed's parameters one row in ``parameters()`` order (the fused step
    reads a seed's row); else a flat buffer a parameter at a time, each layer's ``(S, …)`` block contiguous (the
    layout torch's batched products are fastest on).  Each seed's module parameters are re-pointed at its
    slices, so the modules see every update.
    """

    def __init__(self, modules: list[torch.nn.Module], seed_major: bool = True) -> None:
        per = [list(m.parameters()) for m in modules]
        S = len(modules)
        n = sum(p.numel() for p in per[0])
        self.flat = torch.empty((S, n) if seed_major else (S * n,), dtype=per[0][0].dtype)
        self.grad = torch.zeros_like(self.flat)
        self.params: list[torch.Tensor] = []  # stacked (S, …) views, in parameters() order
        self.grads: list[torch.Tensor] = []
        off = 0
        with torch.no_grad():
            for j, p0 in enumerate(per[0]):
                k = p0.numel()
                if seed_major:
                    view, gview = (t[:, off: off + k].view(S, *p0.shape) for t in (self.flat, self.grad))
                else:
                    view, gview = (t[off * S: (off + k) * S].view(S, *p0.shape) for t in (self.flat, self.grad))
                for i in range(S):
                    view[i].copy_(per[i][j].detach())
                    per[i][j].data = view[i]
                self.params.append(view)
                self.grads.append(gview)
                off += k

    def layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """(W, b) per layer: ``(S, out, in)`` and ``(S, out)``."""
        return list(zip(self.params[0::2], self.params[1::2]))


def _forward(layers, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """The S MLPs on ``x`` (S, B, in): output before squashing, and every layer's input."""
    inputs, h, last = [], x, len(layers) - 1
    for i, (W, b) in enumerate(layers):
        inputs.append(h)
        h = torch.baddbmm(b.unsqueeze(1), h, W.transpose(1, 2))  # z_i = h_{i-1} W_iᵀ + b_i, per seed
        if i < last:
            h.clamp_(min=0.0)  # h_i = max(z_i, 0)
    return h, inputs


def _backward(layers, inputs, g: torch.Tensor, weights: bool = True, input_cols: slice | None = None):
    """``∂L/∂(output)`` (S, B, out) back through the S MLPs: [∂W_0, ∂b_0, …] stacked, and ∂L/∂x[..., cols]."""
    grads, dx = [], None
    for i in range(len(layers) - 1, -1, -1):
        W = layers[i][0]
        if weights:
            grads.append(g.sum(1))  # ∂b_i = Σ_batch g_i
            # ∂W_i = g_iᵀ h_{i-1}, the product ordered so that the wider operand is not read transposed (a
            # batched product over a transposed (B, 400) input is several times slower)
            if W.shape[1] < W.shape[2]:
                grads.append(torch.bmm(g.transpose(1, 2), inputs[i]))
            else:
                grads.append(torch.bmm(inputs[i].transpose(1, 2), g).transpose(1, 2))
        if i > 0:
            # g_{i-1} = (g_i W_i) ⊙ [h_{i-1} > 0]; with one output the product is an outer one, a broadcast
            # multiply (the same single products a batched product with an inner size of 1 forms)
            back = g * W if W.shape[1] == 1 else torch.bmm(g, W)
            g = _relu_grad(back, inputs[i], 0.0)
        elif input_cols is not None:
            dx = torch.bmm(g, W[:, :, input_cols])
    grads.reverse()
    return grads, dx


class BatchedDDPG:
    """S DDPG agents, one per seed, learning in one batched step (see the module's text).

    Parameters
    ----------
    seeds : sequence of int
        One agent per seed (``DDPGConfig.seed``); its networks, noise and buffer are those of
        ``DDPG(obs_dim, act_dim, replace(config, seed=s))``.
    obs_dim, act_dim : int
    config : DDPGConfig, optional
        Shared by every seed (CPU, float32, the closed-form step).
    kernel : {"auto", "fused", "torch"}
        The learning step: the compiled one (:mod:`rl.fused`, one hidden layer and a one-dimensional action
        only), torch's batched products (any depth), or "auto": the compiled one where it applies.
    threads : int, optional
        Threads the fused step spreads the seeds over (default: one per CPU this process may run on, at most one
        per seed; each seed's numbers are the same on any number).
    """

    def __init__(self, seeds, obs_dim: int = 3, act_dim: int = 1, config: DDPGConfig | None = None,
                 kernel: str = "auto", threads: int | None = None) -> None:
        cfg = config or DDPGConfig()
        if cfg.device != "cpu" or cfg.bf16:
            raise ValueError("BatchedDDPG runs on the CPU in float32 (DDPGConfig.device 'cpu', bf16 off)")
        self.seeds = [int(s) for s in seeds]
        if not self.seeds:
            raise ValueError("BatchedDDPG needs at least one seed")
        self.config = cfg
        self.obs_dim = int(obs_dim)
        self.agents = [DDPG(obs_dim, act_dim, replace(cfg, seed=s)) for s in self.seeds]
        if kernel not in ("auto", "fused", "torch"):
            raise ValueError(f"BatchedDDPG's kernel must be 'auto', 'fused' or 'torch', got {kernel!r}")
        fits = supports(cfg, obs_dim, act_dim)
        if kernel == "fused" and not fits:
            raise ValueError("the fused learning step takes one hidden layer and a one-dimensional action "
                             f"(DDPGConfig.hidden {cfg.hidden!r}, act_dim {act_dim})")
        self.kernel = "fused" if kernel == "fused" or (kernel == "auto" and fits) else "torch"
        self.stacks = {name: _Stack([getattr(a, name) for a in self.agents], seed_major=self.kernel == "fused")
                       for name in ("actor", "critic", "actor_target", "critic_target")}
        for a in self.agents:  # the agents' numpy views and torch layer lists now read the stacked weights
            a._views = NumpyActor(a.actor, share=True)
        self.m = {k: torch.zeros_like(self.stacks[k].flat) for k in ("actor", "critic")}
        self.v = {k: torch.zeros_like(self.stacks[k].flat) for k in ("actor", "critic")}
        if self.kernel == "fused":  # each agent's own buffers become its rows: it copies, pickles and learns alone
            for i, a in enumerate(self.agents):
                for name, opt in (("actor", a.actor_opt), ("critic", a.critic_opt)):
                    opt.flat, opt.m, opt.v = self.stacks[name].flat[i], self.m[name][i], self.v[name][i]
                a._target_flats = {k: self.stacks[k].flat[i] for k in ("actor_target", "critic_target")}
        self.t = 0
        self.learn_steps = 0
        self._fused = None
        self._pending: dict | None = None  # the seeds' updates in flight in an overlapped step (begin_step)
        self.taken_back = 0  # updates the stepping thread ran itself at a step's end (end_step)
        if self.kernel == "fused":
            self._fused = FusedStep(cfg, self.obs_dim, {k: st.flat for k, st in self.stacks.items()},
                                    {f"{k}_{x}": getattr(self, x)[k] for k in ("actor", "critic") for x in "mv"},
                                    threads=usable_cores() if threads is None else threads)

    def __len__(self) -> int:
        return len(self.agents)

    def close(self) -> None:
        """Stop the fused step's threads (idempotent; the agents stay usable)."""
        if self._fused is not None:
            self._fused.close()

    def _adam(self, name: str, grads: list[torch.Tensor], lr: float) -> None:
        st = self.stacks[name]
        for view, g in zip(st.grads, grads):
            view.copy_(g)
        adam_step(st.flat, st.grad, self.m[name], self.v[name], self.t, lr)  # FlatAdam's step, every seed at once

    @torch.no_grad()
    def update(self) -> bool:
        """One learning step of every seed (Algorithm 1, lines 9–13); False while the buffers warm up."""
        cfg = self.config
        if min(len(a.buffer) for a in self.agents) < max(cfg.learning_starts, cfg.batch_size):
            return False
        draws = [a.buffer.sample(cfg.batch_size) for a in self.agents]  # each seed's own generator
        if self._fused is not None:
            self.t += 1
            self.learn_steps += 1
            self._fused(draws, self.t, self.learn_steps % cfg.target_update_every == 0)  # lines 10–13
            self._sync()
            return True
        s, a, r, s2, d = (torch.from_numpy(np.stack([x[j] for x in draws])) for j in range(5))
        L = {k: st.layers() for k, st in self.stacks.items()}
        self.t += 1
        pre, _ = _forward(L["actor_target"], s2)
        q2, _ = _forward(L["critic_target"], torch.cat([s2, torch.sigmoid(pre)], dim=2))
        y = torch.addcmul(r, (1.0 - d), q2, value=cfg.gamma)  # line 10: y = r + γ(1 − d) Q'(s', μ'(s'))
        q, inputs = _forward(L["critic"], torch.cat([s, a], dim=2))
        grads, _ = _backward(L["critic"], inputs, (q - y).mul_(2.0 / cfg.batch_size))  # line 11
        self._adam("critic", grads, cfg.critic_lr)
        pre, a_inputs = _forward(L["actor"], s)
        mu = torch.sigmoid(pre)
        q, c_inputs = _forward(L["critic"], torch.cat([s, mu], dim=2))
        _, dq_da = _backward(L["critic"], c_inputs, torch.full_like(q, -1.0 / cfg.batch_size), weights=False,
                             input_cols=slice(self.obs_dim, None))
        grads, _ = _backward(L["actor"], a_inputs, dq_da.mul_(mu * (1.0 - mu)))  # line 12
        self._adam("actor", grads, cfg.actor_lr)
        self.learn_steps += 1
        if self.learn_steps % cfg.target_update_every == 0:  # line 13 (Eqs. 12a–b), every UF steps
            self.stacks["critic_target"].flat.lerp_(self.stacks["critic"].flat, cfg.tau)
            self.stacks["actor_target"].flat.lerp_(self.stacks["actor"].flat, cfg.tau)
        self._sync()
        return True

    def begin_step(self) -> bool:
        """Start a training step whose learning overlaps the environments' (see :func:`rl.training.algorithm1`).

        True where this step's :meth:`update` is sure to learn (every buffer already holds a batch: a step only
        adds to them) and the fused step has a worker thread: then :meth:`learn_seed` starts seed i's update as
        soon as seed i has stepped, on that thread, while the caller steps the next seed's environment, and
        :meth:`end_step` completes the step. Each seed's update is its own (its minibatch from its own generator
        and buffer, as :meth:`update` draws it), so the weights are :meth:`update`'s to the bit. False: call
        :meth:`update` after the step, as usual.
        """
        cfg = self.config
        if self._fused is None or not self._fused.has_worker or self._pending is not None:
            return False
        if min(len(a.buffer) for a in self.agents) < max(cfg.learning_starts, cfg.batch_size):
            return False
        self._pending = {}
        return True

    def learn_seed(self, i: int) -> None:
        """Start seed ``i``'s update of the step :meth:`begin_step` began (once per seed, after it stepped)."""
        if self._pending is None or i in self._pending:
            raise RuntimeError(f"learn_seed({i}) outside a step begun by begin_step, or twice in one")
        batch = self.agents[i].buffer.sample(self.config.batch_size)
        self._pending[i] = (self._fused.submit(i, batch, self.t + 1, self._targets_due()), batch)

    def _targets_due(self) -> bool:
        """Whether this step moves the target networks too (line 13's turn, as :meth:`update` counts it)."""
        return (self.learn_steps + 1) % self.config.target_update_every == 0

    def end_step(self, stepped: bool = True) -> bool:
        """Complete the step: the seeds not yet started (those whose episode ended) learn too, every update is
        waited for, and the step counts move on. With ``stepped`` False (no environment ran a window) nothing
        is learnt, as :func:`rl.training.algorithm1` calls no update then (no seed can have started)."""
        if self._pending is None:
            raise RuntimeError("end_step without begin_step")
        if not stepped:
            if self._pending:
                raise RuntimeError("end_step(stepped=False) after seeds started learning")
            self._pending = None
            return False
        try:
            for i in range(len(self.agents)):
                if i not in self._pending:
                    self.learn_seed(i)
            self._take_back()
        finally:
            codes = self.abort_step()
        check_codes(codes)
        self.t += 1
        self.learn_steps += 1
        self._sync()
        return True

    def _take_back(self) -> None:
        """With every seed stepped, this thread would only wait: it runs the updates the worker has not started
        yet, from the last seed back, while the worker runs them from the first (each update its own seed's rows:
        the same bits on either thread); it stops at the first the worker has started."""
        for i in sorted(self._pending, reverse=True):
            future, batch = self._pending[i]
            done = self._fused.take_back(i, future, self.t + 1, self._targets_due())
            if done is None:
                break
            self._pending[i] = (done, batch)
            self.taken_back += 1

    def abort_step(self) -> list[int]:
        """Wait for every update the step started (the worker writes their weights) and end the step; the step
        counts stay. Returns the updates' codes."""
        pending, self._pending = self._pending or {}, None
        futures = [f for f, _ in pending.values()]
        wait(futures)  # every one, before any result is read (one taken back when an interrupt came is cancelled)
        return [f.result() for f in futures if not f.cancelled()]

    def _sync(self) -> None:
        """Every agent's step counts are the batch's (its checkpoint records the steps it learnt; a copy that learns
        on alone goes on with Adam's next step)."""
        for a in self.agents:
            a.learn_steps = self.learn_steps
            a.actor_opt.t = a.critic_opt.t = self.t


def train_batched(envs, config: DDPGConfig | None = None, *, seeds, episodes: int = 200, steps: int | None = None,
                  callback=None, kernel: str = "auto", threads: int | None = None,
                  overlap: bool = True) -> tuple[BatchedDDPG, dict]:
    """Algorithm 1 for every seed at once: seed i on ``envs[i]``, its episodes seeded ``seeds[i] + episode``.

    The loop is :func:`rl.training.algorithm1`, the one :func:`rl.train` runs for one seed: the environments
    step in lockstep (an episode lasts until each has run ``steps`` decisions or ended; an ended one waits);
    after every step all seeds learn in one :meth:`BatchedDDPG.update`, or, with ``overlap`` (the default, where
    the fused step has a worker thread), each seed's update runs on that thread while the next seeds'
    environments step (:meth:`BatchedDDPG.begin_step`: the same weights to the bit).  ``callback(episode,
    batched)`` runs after every episode; ``kernel`` and ``threads`` are :class:`BatchedDDPG`'s.  Returns the
    agents and the time spent in the environments and in learning (s).
    """
    envs = list(envs)
    if len(envs) != len(list(seeds)):
        raise ValueError(f"train_batched needs one environment per seed, got {len(envs)} for {len(list(seeds))}")
    obs_dim = int(np.prod(envs[0].observation_space.shape))
    batched = BatchedDDPG(seeds, obs_dim, 1, config, kernel=kernel, threads=threads)
    try:
        clock = algorithm1(envs, batched.agents, batched.update, episodes=episodes, steps=steps, seeds=batched.seeds,
                           on_episode=None if callback is None else (lambda ep, _runs: callback(ep + 1, batched)),
                           overlap=batched if overlap else None)
    finally:
        batched.close()
    return batched, {"env_seconds": clock.env, "learn_seconds": clock.learn, "reset_seconds": clock.reset}
