"""The fused learning step: every seed's DDPG update in compiled C, for networks of one hidden layer.

Table I's networks have one hidden layer of 400 units and a one-dimensional action, so a learning step is a
few hundred thousand multiply-adds per network pass; at that size torch's per-operation overhead and its
passes over the batch's activations cost more than the arithmetic.  :func:`fused_step` runs the whole step of
Algorithm 1 (lines 9–13) transition by transition in ``kernels/dualtrain_learn.c`` (``_dualtrain_learn``,
built by ``pip install -e .``): the critic's Adam step on :math:`(Q(s, a) - y)^2` with

.. math::

    y = r + γ (1 - d)\\, Q'(s', μ'(s')),

then the actor's on :math:`-Q(s, μ(s))` through the critic just updated, then the soft target update
:math:`θ' ← θ' + τ(θ - θ')` (Eqs. 12a–b) every UF steps.  The arithmetic is :meth:`rl.DDPG.update`'s, in
float32, with its sums in another order, so the two agree to float rounding (``tests/test_fused.py`` holds
them together step by step).

Seeds are independent, so :class:`FusedStep` runs them on ``threads`` threads at once (the compiled step
runs without the GIL): each seed's numbers are the same whichever thread takes it.  The passes over the
hidden layer run four lanes at a time, or eight on an x86-64 CPU with AVX (chosen at run time); both widths
give the same bits.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch

from rtcore import check_build

from .backprop import ADAM_BETAS, ADAM_EPS

__all__ = ["FusedStep", "supports", "ffi", "lib"]

_ROOT = Path(__file__).resolve().parent.parent
_REBUILD = "rebuild it with `pip install -e .` (or `./run.sh test`, which does)"

try:
    from _dualtrain_learn import ffi, lib
except ImportError as exc:  # pragma: no cover - exercised only on a broken install
    raise ImportError(f"the compiled learning step (_dualtrain_learn) is missing: {_REBUILD}") from exc


def _check_build() -> None:
    # the order of kernels/build_learn.py's source_hash
    files = [_ROOT / "kernels" / f for f in ("dualtrain_learn.h", "dualtrain_learn.c", "dualtrain_learn_lanes.inc")]
    check_build(files, ffi.string(lib.dt_learn_source_hash()).decode(), "learning step", "kernels/")


_check_build()

_CODES = {-1: f"obs_dim must be in [1, {lib.DT_LEARN_MAX_OBS}]",
          -2: f"hidden must be in [1, {lib.DT_LEARN_MAX_HIDDEN}]",
          -3: "batch_size must be at least 1", -4: "gamma, tau and the learning rates must be finite",
          -5: "Adam's betas must be in [0, 1) and its eps positive", -6: "Adam's step count must start at 1",
          -7: "lanes must be 0, 4 or 8", -8: "this CPU cannot run eight lanes (AVX)"}


def supports(config, obs_dim: int, act_dim: int) -> bool:
    """Whether the fused step takes these networks: one hidden layer, a one-dimensional action, float32 on the CPU."""
    return (len(config.hidden) == 1 and int(act_dim) == 1 and 1 <= int(obs_dim) <= lib.DT_LEARN_MAX_OBS
            and config.hidden[0] <= lib.DT_LEARN_MAX_HIDDEN and config.device == "cpu" and not config.bf16)


def _ptr(t) -> object:
    """A ``float *`` to a contiguous float32 tensor's or array's first element (no copy)."""
    if isinstance(t, torch.Tensor):
        if t.dtype != torch.float32 or not t.is_contiguous():
            raise ValueError("the fused step needs contiguous float32 tensors")
        return ffi.cast("float *", t.data_ptr())
    if t.dtype != np.float32 or not t.flags.c_contiguous:
        raise ValueError("the fused step needs contiguous float32 arrays")
    return ffi.cast("float *", t.ctypes.data)


def check_codes(codes) -> None:
    """Raise for the first refusal among the step's return codes (0: done)."""
    if any(codes):
        raise ValueError(f"the fused learning step refused: {_CODES.get(min(codes), min(codes))}")


class FusedStep:
    """The learning step of S seeds whose four networks and Adam moments lie one seed per row.

    Parameters
    ----------
    config : rl.DDPGConfig
        The seeds' shared settings (γ, τ, the learning rates, the batch, the hidden width).
    obs_dim : int
    nets : dict of str to tensor
        ``"actor"``, ``"critic"``, ``"actor_target"``, ``"critic_target"``: ``(S, P)`` float32 tensors, row i
        seed i's parameters in ``nn.Module.parameters()`` order.
    moments : dict of str to tensor
        ``"actor_m"``, ``"actor_v"``, ``"critic_m"``, ``"critic_v"``: Adam's moments, shaped as their networks.
    threads : int
        Threads the seeds are spread over (1: the caller's thread only).
    lanes : {0, 4, 8}
        Vector width: 0 the widest this CPU runs (8 with AVX, else 4). Every width gives the same bits.

    Notes
    -----
    The settings (γ, τ, the learning rates) are read once, here. One step runs at a time: a step is not to be
    called from two threads at once (it holds one set of pointers to its minibatches).
    """

    def __init__(self, config, obs_dim: int, nets: dict, moments: dict, threads: int = 1, lanes: int = 0) -> None:
        self._c = ffi.new("dt_learn_config *")
        c = self._c
        c.obs_dim, c.hidden, c.batch = int(obs_dim), int(config.hidden[0]), int(config.batch_size)
        c.gamma, c.tau, c.critic_lr, c.actor_lr = config.gamma, config.tau, config.critic_lr, config.actor_lr
        (c.beta1, c.beta2), c.adam_eps = ADAM_BETAS, ADAM_EPS  # rl.backprop.FlatAdam's
        c.lanes = int(lanes)
        rc = lib.dt_learn_check(c)
        if rc != 0:
            raise ValueError(f"the fused learning step cannot take this configuration: {_CODES[rc]}")
        self.nets, self.moments = nets, moments
        S = nets["actor"].shape[0]
        want = {"actor": lib.dt_learn_actor_floats(c), "critic": lib.dt_learn_critic_floats(c)}
        for name, t in {**nets, **moments}.items():
            if tuple(t.shape) != (S, want[name.split("_")[0]]):
                raise ValueError(f"the fused step's {name} must be ({S}, {want[name.split('_')[0]]}), got "
                                 f"{tuple(t.shape)}")
        self.S = S
        self.lanes = int(lib.dt_learn_lanes(c))
        """The vector width the step runs at."""
        self._work = [np.zeros(lib.dt_learn_work_floats(c), np.float32) for _ in range(S)]
        self._seeds = ffi.new("dt_learn_seed[]", S)
        self._where = None
        threads = max(1, min(int(threads), S))
        self._groups = [range(k * S // threads, (k + 1) * S // threads) for k in range(threads)]
        self._pool = ThreadPoolExecutor(threads - 1, thread_name_prefix="fused-step") if threads > 1 else None

    def _point(self) -> None:
        """Point every seed at its rows (again when a tensor's storage moved, e.g. into shared memory)."""
        where = tuple(t.data_ptr() for t in (*self.nets.values(), *self.moments.values()))
        if where == self._where:
            return
        for i in range(self.S):
            sd = self._seeds[i]
            for name in ("actor", "critic", "actor_target", "critic_target"):
                setattr(sd, name, _ptr(self.nets[name][i]))
            for name in ("actor_m", "actor_v", "critic_m", "critic_v"):
                setattr(sd, name, _ptr(self.moments[name][i]))
            sd.work = _ptr(self._work[i])
        self._where = where

    def _run(self, group: range, t: int, targets: bool) -> int:
        return lib.dt_learn_update(self._c, self._seeds + group.start, len(group), t, int(targets))

    def _set_batch(self, i: int, batch) -> None:
        """Point seed ``i`` at its minibatch ``(s, a, r, s2, d)``, its shapes checked."""
        B, n = self._c.batch, self._c.obs_dim
        s, a, r, s2, d = batch
        if s.shape != (B, n) or s2.shape != (B, n) or a.shape != (B, 1) or r.shape != (B, 1) or d.shape != (B, 1):
            raise ValueError(f"seed {i}'s minibatch must be s, s' ({B}, {n}) and a, r, d ({B}, 1)")
        sd = self._seeds[i]
        sd.s, sd.a, sd.r, sd.s2, sd.d = _ptr(s), _ptr(a), _ptr(r), _ptr(s2), _ptr(d)

    @property
    def has_worker(self) -> bool:
        """Whether the step has a thread of its own beside the caller's (two or more ``threads``)."""
        return self._pool is not None

    def submit(self, i: int, batch, t: int, update_targets: bool) -> Future:
        """Seed ``i``'s step alone, on the step's worker thread (on the caller's without one): Adam's ``t``-th on
        ``batch``; the future gives the step's code (0: done), and ``batch`` must live until it is done.

        Seeds are independent, so seed i's numbers are the same stepped alone as with the others. The caller
        waits for the future before it reads seed i's weights or submits it again, and calls no step meanwhile.
        """
        self._point()
        self._set_batch(i, batch)
        if self._pool is None:
            return self._run_here(i, t, update_targets)
        return self._pool.submit(self._run, range(i, i + 1), t, update_targets)

    def _run_here(self, i: int, t: int, update_targets: bool) -> Future:
        """Seed ``i``'s step on the caller's thread, as a done future."""
        done: Future = Future()
        done.set_result(self._run(range(i, i + 1), t, update_targets))
        return done

    def take_back(self, i: int, future: Future, t: int, update_targets: bool) -> Future | None:
        """Run seed ``i``'s step that :meth:`submit` queued as ``future`` on the caller's thread instead, if the worker
        has not started it (it is then cancelled there); returns the done future, or None where the worker already
        runs it or ran it. The same step on the same minibatch: the same numbers."""
        return self._run_here(i, t, update_targets) if future.cancel() else None

    def __call__(self, batches, t: int, update_targets: bool) -> None:
        """Adam's ``t``-th step of every seed on its minibatch ``batches[i] = (s, a, r, s2, d)`` (float32 arrays)."""
        if len(batches) != self.S:
            raise ValueError(f"the fused step needs one minibatch per seed, got {len(batches)} for {self.S}")
        self._point()
        for i, batch in enumerate(batches):
            self._set_batch(i, batch)
        futures = [self._pool.submit(self._run, g, t, update_targets) for g in self._groups[1:]] if self._pool else []
        codes: list[int] = []
        try:
            codes.append(self._run(self._groups[0], t, update_targets))
        finally:  # the other threads read the minibatches and write the weights: wait for them, even on Ctrl-C
            codes += [f.result() for f in futures]
        check_codes(codes)

    def losses(self, i: int) -> dict[str, float]:
        """Seed ``i``'s losses in the last step: the critic's before its step, the actor's through the new critic."""
        sd = self._seeds[i]
        return {"critic_loss": float(sd.critic_loss), "actor_loss": float(sd.actor_loss)}

    def close(self) -> None:
        """Stop the threads (idempotent)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
