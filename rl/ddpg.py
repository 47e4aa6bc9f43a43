"""DDPG (§4.2, Table I, Algorithm 1) in torch: the actor, the critic and their targets, and the learning step.

Table I fixes the learning rates (α_a = α_c = 1e-4), the network sizes
(N_a = N_c = 400 nodes), γ = 0.99, the batch (256), τ = 0.001 and the target
update frequency UF = 3.  We read "400 nodes" as one hidden layer of 400 units
in each network (``DDPGConfig.hidden = (400,)``); ``hidden=(400, 400)`` gives
the two-layer variant.  The actor ends in a sigmoid, so its output spans the
action interval [0, 1] exactly (ω̂ ∈ [0, 1], Eq. 6) instead of a symmetric tanh
clipped afterwards.  The exploration noise and the replay buffer are in
:mod:`rl.experience`, the closed-form gradients in :mod:`rl.backprop`, the
checkpoint file in :mod:`rl.checkpoint`.
"""

from __future__ import annotations

import contextlib
import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn

from . import backprop as bp
from .backprop import FlatAdam, actor_update_grads, critic_update_grads, linears
from .checkpoint import FORMAT_VERSION, CheckpointError, load_checkpoint, save_checkpoint
from .experience import OUNoise, ReplayBuffer

__all__ = ["DDPGConfig", "DDPG", "NumpyActor", "ReplayBuffer", "OUNoise", "CheckpointError", "FORMAT_VERSION"]

MAX_LAYER_WIDTH = 4096
"""Widest hidden layer an agent may have (a checkpoint asking for more is refused before anything is built)."""
MAX_LAYERS = 8
"""Most hidden layers an agent may have."""


@dataclass(frozen=True)
class DDPGConfig:
    """DDPG hyperparameters; defaults from the paper's Table I where it gives them."""

    actor_lr: float = 1e-4
    """α_a, actor learning rate (Table I)."""
    critic_lr: float = 1e-4
    """α_c, critic learning rate (Table I)."""
    hidden: tuple[int, ...] = (400,)
    """Hidden layer widths of both networks; Table I: N_a = N_c = 400 nodes."""
    gamma: float = 0.99
    """Discount factor γ (Table I)."""
    batch_size: int = 256
    """Minibatch size BS (Table I)."""
    tau: float = 0.001
    """Soft target update coefficient τ (Table I, Eqs. 12a–b)."""
    target_update_every: int = 3
    """UF: apply the soft target update every this many learning steps (Table I)."""
    buffer_size: int = 100_000
    """Replay buffer capacity (transitions)."""
    learning_starts: int = 256
    """Transitions collected before the first update."""
    ou_theta: float = 0.15
    """Ornstein–Uhlenbeck mean reversion θ (per step)."""
    ou_sigma: float = 0.2
    """Ornstein–Uhlenbeck noise scale σ (action units)."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this before learning (keeps Q small for the critic; the optimum is unchanged)."""
    noise_decay: float = 1.0
    """Multiply σ by this at every episode reset (1: constant exploration)."""
    noise_min: float = 0.02
    """Lower bound on σ after decay."""
    seed: int = 0
    """Seed of the networks, the noise and the buffer sampling."""
    device: str = "cpu"
    """torch device ("cpu", or "cuda" where one exists)."""
    bf16: bool = False
    """Run the networks under bfloat16 autocast (CPU with AVX512-BF16/AMX, or CUDA)."""
    threads: int = 1
    """torch intra-op threads on CPU (small networks are fastest on one)."""
    manual_backward: bool = True
    """Closed-form gradients and a flat-buffer Adam step (``rl.backprop``); False: autograd and ``torch.optim.Adam``."""
    fused_step: bool = True
    """With the closed-form step on the CPU in float32 and one hidden layer: run it compiled (``rl.fused``)."""
    updates_per_step: int = 1
    """Learning steps per environment step (Algorithm 1: one). More spend each window's simulation, which costs about
    as much as a learning step, on more updates (docs/benchmarks.md: the environment's share of training)."""

    def __post_init__(self) -> None:
        for name in ("actor_lr", "critic_lr", "tau"):
            v = getattr(self, name)
            if not (0 < v <= 1):
                raise ValueError(f"DDPGConfig.{name} must lie in (0, 1], got {v!r}")
        if not (0 <= self.gamma < 1):
            raise ValueError(f"DDPGConfig.gamma must lie in [0, 1), got {self.gamma!r}")
        k = self.updates_per_step
        if type(k) is not int or not 1 <= k <= 64:
            raise ValueError(f"DDPGConfig.updates_per_step must be an integer in [1, 64], got {k!r}")
        for name in ("batch_size", "target_update_every", "buffer_size", "threads"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"DDPGConfig.{name} must be a positive integer, got {v!r}")
        if not (isinstance(self.hidden, tuple) and 1 <= len(self.hidden) <= MAX_LAYERS
                and all(isinstance(h, int) and not isinstance(h, bool) and 1 <= h <= MAX_LAYER_WIDTH
                        for h in self.hidden)):
            raise ValueError(f"DDPGConfig.hidden must be 1 to {MAX_LAYERS} integer layer widths in "
                             f"[1, {MAX_LAYER_WIDTH}], got {self.hidden!r}")
        try:
            kind = torch.device(self.device).type if isinstance(self.device, str) else None
        except (RuntimeError, ValueError):
            kind = None
        if kind not in ("cpu", "cuda"):
            raise ValueError(f"DDPGConfig.device must be 'cpu' or 'cuda' (or 'cuda:N'), got {self.device!r}")
        if not (self.reward_scale > 0):
            raise ValueError(f"DDPGConfig.reward_scale must be > 0, got {self.reward_scale!r}")
        if self.ou_sigma < 0 or self.ou_theta < 0:
            raise ValueError("DDPGConfig.ou_sigma and ou_theta must be >= 0")

    def to_json(self) -> str:
        """The configuration as JSON (sorted keys), as a checkpoint stores it."""
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> DDPGConfig:
        raw = json.loads(text)
        known = {f.name for f in fields(cls)}
        unknown = set(raw) - known
        if unknown:
            raise CheckpointError(f"checkpoint config has unknown fields {sorted(unknown)}")
        raw["hidden"] = tuple(raw.get("hidden", (400,)))
        return cls(**raw)


def _mlp(inp: int, hidden: tuple[int, ...], out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(inp, h), nn.ReLU()]
        inp = h
    layers.append(nn.Linear(inp, out))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """μ(s) ∈ [0, 1]^m: an MLP ending in a sigmoid."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.net = _mlp(obs_dim, hidden, act_dim)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.net(s))


class NumpyActor:
    """A frozen copy of an actor evaluated with numpy: the live server's policy.

    The same layers as :class:`Actor` (float32 weights, the same ReLUs and the
    final sigmoid), without torch's per-call dispatch, which costs hundreds of
    microseconds on a cold CPU cache once per decision.  Equal to the torch
    actor to float32 rounding.
    """

    def __init__(self, actor: Actor, share: bool = False) -> None:
        linears = [m for m in actor.net if isinstance(m, nn.Linear)]
        if share:  # views of the (CPU, float32) parameters: always the actor's current weights
            self.weights = [m.weight.detach().numpy() for m in linears]
            self.biases = [m.bias.detach().numpy() for m in linears]
        else:
            self.weights = [m.weight.detach().cpu().float().numpy().copy() for m in linears]
            self.biases = [m.bias.detach().cpu().float().numpy().copy() for m in linears]

    @property
    def obs_dim(self) -> int:
        """The observation's entries the actor takes (3: the paper's; 8: the forecast observation)."""
        return int(self.weights[0].shape[1])

    def aliases(self, actor: Actor) -> bool:
        """Whether these arrays are still views of ``actor``'s parameters (torch moves a storage when a tensor
        is shared with another process, e.g. pickled into a process pool: the old memory is then freed)."""
        linears = [m for m in actor.net if isinstance(m, nn.Linear)]
        return all(w.ctypes.data == m.weight.data_ptr() and b.ctypes.data == m.bias.data_ptr()
                   for w, b, m in zip(self.weights, self.biases, linears))

    def act(self, obs: np.ndarray) -> np.ndarray:
        """μ(s) for one observation (obs_dim,), shape (act_dim,)."""
        h = np.asarray(obs, dtype=np.float32).reshape(-1)
        last = len(self.weights) - 1
        for i, (W, b) in enumerate(zip(self.weights, self.biases)):
            h = W @ h + b
            if i < last:
                np.maximum(h, 0.0, out=h)  # ReLU
        with np.errstate(over="ignore"):  # a pre-activation below about −88 overflows e^−h to inf: the limit, 0
            return 1.0 / (1.0 + np.exp(-h))  # sigmoid

    def __call__(self, obs: np.ndarray) -> float:
        """The deterministic policy as an ``AuthorityPolicy``: observation → ω̂ ∈ [0, 1]."""
        return float(min(max(self.act(obs)[0], 0.0), 1.0))


class Critic(nn.Module):
    """Q(s, a): an MLP on the concatenated state and action."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.net = _mlp(obs_dim + act_dim, hidden, 1)

    def forward(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([s, a], dim=-1))


class DDPG:
    """Deep deterministic policy gradient agent (Algorithm 1).

    Parameters
    ----------
    obs_dim, act_dim : int
        Observation (3: Φ_Δ, ω, Δ/ε) and action (1: ω̂) sizes.
    config : DDPGConfig, optional
    """

    config_class = DDPGConfig
    """The configuration type a checkpoint's stored configuration is read as (:func:`rl.checkpoint.load_checkpoint`)."""

    def __init__(self, obs_dim: int = 3, act_dim: int = 1, config: DDPGConfig | None = None) -> None:
        self.config = cfg = config or DDPGConfig()
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        if cfg.device.startswith("cuda") and not torch.cuda.is_available():
            raise ValueError("DDPGConfig.device is 'cuda' but no CUDA device is available")
        self.device = torch.device(cfg.device)
        self._manual = cfg.manual_backward and not cfg.bf16
        if self.device.type == "cpu":
            torch.set_num_threads(cfg.threads)
        gen = torch.Generator().manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(torch.randint(0, 2**31 - 1, (1,), generator=gen)))
            self.actor = Actor(self.obs_dim, self.act_dim, cfg.hidden)
            self.critic = Critic(self.obs_dim, self.act_dim, cfg.hidden)
        self.actor_target = Actor(self.obs_dim, self.act_dim, cfg.hidden)
        self.critic_target = Critic(self.obs_dim, self.act_dim, cfg.hidden)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critic_target.load_state_dict(self.critic.state_dict())
        for m in (self.actor, self.critic, self.actor_target, self.critic_target):
            m.to(self.device)
        for p in list(self.actor_target.parameters()) + list(self.critic_target.parameters()):
            p.requires_grad_(False)
        if self._manual:  # the closed-form update steps one flat buffer per network
            self.actor_opt = FlatAdam(self.actor.parameters(), lr=cfg.actor_lr)
            self.critic_opt = FlatAdam(self.critic.parameters(), lr=cfg.critic_lr)
        else:
            self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr, fused=True)
            self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, fused=True)
        self.buffer = ReplayBuffer(cfg.buffer_size, self.obs_dim, self.act_dim, self.rng)
        self.noise = OUNoise(self.act_dim, cfg.ou_theta, cfg.ou_sigma, self.rng)
        self.learn_steps = 0
        self._actor_params = list(self.actor.parameters())
        self._critic_params = list(self.critic.parameters())
        self._ta = list(self.actor_target.parameters())
        self._tc = list(self.critic_target.parameters())
        self.metadata: dict[str, str] = {}
        self._views = NumpyActor(self.actor, share=True) if self.device.type == "cpu" else None
        self._fused = None  # the compiled step (rl.fused), built at the first update that uses it
        self._fusable = False
        if self._manual and cfg.fused_step and self.device.type == "cpu" and len(cfg.hidden) == 1:
            from .fused import supports  # (a configuration it could never take does not need the compiled step)

            self._fusable = supports(cfg, self.obs_dim, self.act_dim)
        if self._fusable:  # the compiled step reads each network as one block
            self._target_flats = {"actor_target": bp.flatten_parameters(self._ta),
                                  "critic_target": bp.flatten_parameters(self._tc)}
        self._lin = {name: linears(m.net) for name, m in (("actor", self.actor), ("critic", self.critic),
                                                           ("actor_target", self.actor_target),
                                                           ("critic_target", self.critic_target))}

    def __deepcopy__(self, memo):
        """A deep copy that acts with its own weights: the numpy views are rebuilt on the copied actor (a plain
        deep copy would leave them a frozen copy of the original's, blind to later loads into the copy)."""
        import copy

        new = self.__class__.__new__(self.__class__)
        memo[id(self)] = new
        for k, v in self.__dict__.items():
            setattr(new, k, None if k in ("_views", "_fused") else copy.deepcopy(v, memo))
        new._reattach()
        new._views = NumpyActor(new.actor, share=True) if self._views is not None else None
        return new

    def _reattach(self) -> None:
        """Attach a copy's parameters (their values kept) to its copied flat buffers again: a deep copy or a pickle
        copies each parameter on its own, which would leave the copy's optimiser stepping buffers its networks no
        longer read."""
        if self._manual:
            self.actor_opt.attach(self._actor_params)
            self.critic_opt.attach(self._critic_params)
        if getattr(self, "_fusable", False):
            bp.attach_parameters(self._ta, self._target_flats["actor_target"])
            bp.attach_parameters(self._tc, self._target_flats["critic_target"])

    def __getstate__(self) -> dict:
        """Pickled without the numpy views (they would arrive as frozen copies); :meth:`__setstate__` rebuilds them
        on the unpickled actor."""
        state = dict(self.__dict__)
        state["_views"] = state["_views"] is not None
        state["_fused"] = None  # threads and C pointers: rebuilt at the next update
        return state

    def __setstate__(self, state: dict) -> None:
        views = state.pop("_views")
        self.__dict__.update(state)
        self._reattach()
        self._views = NumpyActor(self.actor, share=True) if views else None

    # -- acting ---------------------------------------------------------------------
    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        """μ(s) (+ OU noise when exploring), clipped to [0, 1].

        On the CPU one observation goes through numpy views of the actor's own
        weights (the optimiser updates them in place), a tenth of torch's
        per-call cost; elsewhere through torch.
        """
        if self._views is not None:
            if not self._views.aliases(self.actor):  # the actor's storage moved (shared with a process): view it anew
                self._views = NumpyActor(self.actor, share=True)
            a = self._views.act(obs)
        else:
            with torch.no_grad():
                s = torch.as_tensor(np.asarray(obs, np.float32).reshape(1, -1), device=self.device)
                a = self.actor(s).cpu().numpy()[0]
        if explore:
            a = a + self.noise()
        return np.clip(a, 0.0, 1.0)

    def __call__(self, obs: np.ndarray) -> float:
        """The deterministic policy as an ``AuthorityPolicy``: observation → ω̂."""
        return float(self.act(obs)[0])

    def numpy_policy(self) -> NumpyActor:
        """A frozen numpy copy of the current actor, for the live path (see :class:`NumpyActor`)."""
        return NumpyActor(self.actor)

    def reset_noise(self) -> None:
        """Reset the OU process (every episode) and decay its scale."""
        self.noise.reset()
        cfg = self.config
        self.noise.sigma = max(cfg.noise_min, self.noise.sigma * cfg.noise_decay)

    def remember(self, s, a, r, s2, done) -> None:
        """Store a transition (Algorithm 1, line 8); the reward is scaled by ``config.reward_scale``."""
        self.buffer.add(s, a, r * self.config.reward_scale, s2, done)

    # -- learning -------------------------------------------------------------------
    def update(self) -> dict[str, float] | None:
        """One learning step (Algorithm 1, lines 9–13); None until the buffer holds enough transitions.

        The gradients come from the networks' closed-form backward passes
        (:mod:`rl.backprop`), or from autograd with ``manual_backward=False`` or
        under bf16 autocast; both give the same step to float rounding.
        """
        cfg = self.config
        if len(self.buffer) < max(cfg.learning_starts, cfg.batch_size):
            return None
        if self._fusable:
            return self._fused_update(cfg)
        batch = [torch.from_numpy(x).to(self.device) for x in self.buffer.sample(cfg.batch_size)]
        if self._manual:
            losses = self._manual_step(*batch)
        else:
            losses = self._autograd_step(*batch)
        self.learn_steps += 1
        if self.learn_steps % cfg.target_update_every == 0:  # line 13, every UF steps (Eqs. 12a–b)
            with torch.no_grad():
                torch._foreach_lerp_(self._tc, self._critic_params, cfg.tau)
                torch._foreach_lerp_(self._ta, self._actor_params, cfg.tau)
        return losses

    def _fused_update(self, cfg: DDPGConfig) -> dict[str, float]:
        """Lines 9–13 in one call of the compiled step (:mod:`rl.fused`), on the flat buffers the networks live in."""
        if self._fused is None:
            from .fused import FusedStep

            nets = {"actor": self.actor_opt.flat, "critic": self.critic_opt.flat, **self._target_flats}
            moments = {"actor_m": self.actor_opt.m, "actor_v": self.actor_opt.v, "critic_m": self.critic_opt.m,
                       "critic_v": self.critic_opt.v}
            self._fused = FusedStep(cfg, self.obs_dim, {k: t.view(1, -1) for k, t in nets.items()},
                                    {k: t.view(1, -1) for k, t in moments.items()})
        self.critic_opt.t += 1
        self.actor_opt.t += 1
        self.learn_steps += 1
        self._fused([self.buffer.sample(cfg.batch_size)], self.critic_opt.t,
                    self.learn_steps % cfg.target_update_every == 0)
        return self._fused.losses(0)

    def _manual_step(self, s, a, r, s2, d) -> dict[str, float]:
        L = self._lin
        grads, critic_loss = critic_update_grads(L["critic"], L["actor_target"], L["critic_target"],
                                                 s, a, r, s2, d, self.config.gamma)  # lines 10–11
        self.critic_opt.step(grads)
        grads, actor_loss = actor_update_grads(L["actor"], L["critic"], s, self.obs_dim)  # line 12
        self.actor_opt.step(grads)
        return {"critic_loss": float(critic_loss), "actor_loss": float(actor_loss)}

    def _autograd_step(self, s, a, r, s2, d) -> dict[str, float]:
        cfg = self.config
        ctx = torch.autocast(self.device.type, dtype=torch.bfloat16) if cfg.bf16 else contextlib.nullcontext()
        with ctx:
            with torch.no_grad():
                y = r + cfg.gamma * (1.0 - d) * self.critic_target(s2, self.actor_target(s2))  # line 10
            q = self.critic(s, a)
            critic_loss = torch.mean((y.float() - q.float()) ** 2)  # line 11
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        for p in self._critic_params:  # the actor's gradient needs dQ/da only: no critic weight gradients
            p.requires_grad_(False)
        with ctx:
            actor_loss = -self.critic(s, self.actor(s)).float().mean()  # line 12
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        for p in self._critic_params:
            p.requires_grad_(True)
        return {"critic_loss": float(critic_loss.detach()), "actor_loss": float(actor_loss.detach())}

    # -- checkpoints ----------------------------------------------------------------
    def state_tensors(self) -> dict[str, torch.Tensor]:
        """The four networks' tensors by name (on the CPU these are views of the live weights: clone to keep)."""
        out = {}
        for prefix, mod in self._modules_by_prefix():
            for k, v in mod.state_dict().items():
                out[f"{prefix}.{k}"] = v.detach().cpu().contiguous()
        return out

    def load_state_tensors(self, tensors: dict[str, torch.Tensor]) -> None:
        """Copy a :meth:`state_tensors` snapshot into the four networks, in place (the optimiser state is kept)."""
        for prefix, mod in self._modules_by_prefix():
            mod.load_state_dict({k[len(prefix) + 1 :]: v for k, v in tensors.items() if k.startswith(prefix + ".")})

    def _modules_by_prefix(self):
        return (("actor", self.actor), ("critic", self.critic), ("actor_target", self.actor_target),
                ("critic_target", self.critic_target))

    def save(self, path: str | Path, metadata: dict[str, str] | None = None, *, overwrite: bool = False) -> Path:
        """Write weights (safetensors), config, metadata and the tensors' SHA-256; an existing file is kept unless
        ``overwrite`` (:func:`rl.checkpoint.save_checkpoint`)."""
        return save_checkpoint(self, path, metadata, overwrite=overwrite)

    @classmethod
    def load(cls, path: str | Path, device: str | None = None, *, allow_unverified: bool = False) -> DDPG:
        """Load a checkpoint written by :meth:`save`; a corrupt or mismatched file is refused before any network
        is built, never half-loaded (:func:`rl.checkpoint.load_checkpoint`).

        No code is executed: safetensors holds only tensors and string metadata.  A format-1 file (without the
        tensors' SHA-256) is read only with ``allow_unverified``.
        """
        return load_checkpoint(cls, path, device, allow_unverified=allow_unverified)
