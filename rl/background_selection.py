"""Choosing the snapshot beside training: :class:`PolicySelector`'s evaluations in a second process.

Evaluating a snapshot (every validation trainee from every start, :meth:`PolicySelector.evaluate`) takes
a second or two, every ``SelectionConfig.every`` episodes, and the training loop used to wait for it: about a
sixth of the main job's training.  Nothing in training depends on the evaluations (they read the policy and
change neither the agent nor the training environment), so :class:`BackgroundSelector` sends each snapshot's
actor, as a frozen numpy copy (:meth:`rl.DDPG.numpy_policy`, the very arithmetic the agent acts with on the
CPU), to a worker process that holds its own copy of the validation trainees, and training goes on on the
other core.  :meth:`BackgroundSelector.finish` takes the evaluations in episode order and keeps the snapshot
:class:`PolicySelector` would have kept: the same evaluations, the same choice, the same record.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
import threading
from collections.abc import Callable

from .selection import Evaluation, PolicySelector, SelectionConfig

__all__ = ["BackgroundSelector"]


@contextlib.contextmanager
def _ctrl_c_ignored():
    """SIGINT ignored in this process for the block (where that can be set: the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _serve(conn, make_envs: Callable[[], list], config: SelectionConfig) -> None:
    """The worker: build the validation trainees, then evaluate each (policy, episode) received until told to
    stop (None) or the parent goes away."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: it stops this process
    try:
        try:
            selector = PolicySelector(make_envs(), config)
        except Exception as exc:  # sent to the parent, which raises it
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
            return
        conn.send(("ready", None))
        while True:
            msg = conn.recv()
            if msg is None:
                return
            policy, episode = msg
            try:
                reply = ("evaluation", selector.evaluate(policy, episode))
            except Exception as exc:
                reply = ("error", f"{type(exc).__name__}: {exc}")
            conn.send(reply)
    except (EOFError, OSError):  # the parent has gone (stopped, killed): nothing left to answer
        return


class BackgroundSelector:
    """:class:`PolicySelector` with its evaluations in a worker process; a ``train`` callback.

    Parameters
    ----------
    make_envs : callable
        Builds the validation trainees (as :class:`PolicySelector` takes them), in the worker: picklable, a
        module-level function or a ``functools.partial`` of one (e.g. ``partial(validation_envs, seed)``).
    config : SelectionConfig, optional

    The worker starts here and stops at :meth:`finish` (or :meth:`close`).  A failure in it (a validation
    trainee without ω*, a policy of the wrong observation) is raised at the next episode's callback or by
    :meth:`finish`.  The agent must act on the CPU (its numpy views are what the worker's copies compute);
    :func:`rl.reproduce.train_generalist` keeps :class:`PolicySelector` for an agent on another device.
    """

    def __init__(self, make_envs: Callable[[], list], config: SelectionConfig | None = None) -> None:
        self.config = config or SelectionConfig()
        self.history: list[Evaluation] = []
        self.best: Evaluation | None = None
        self._snapshots: dict[int, dict] = {}
        self._sent: list[int] = []
        self._received: list[Evaluation] = []
        self._ready = False
        self._finished = False
        # a fresh interpreter, not a fork of this one (its torch threads, a Ray worker's connections); it starts
        # while the first episodes train, long before the first snapshot is due
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, make_envs, self.config), daemon=True,
                                 name="dualtrain-selection")
        with _ctrl_c_ignored():  # inherited by the new interpreter until its worker takes over
            self._proc.start()
        child.close()

    def __call__(self, episode_log, agent) -> None:
        """The ``train`` callback: evaluate at episodes start, start + every, … (and take what the worker has
        sent, so that a failure in it stops the training now)."""
        self._drain(block=False)
        if self.config.due(episode_log.episode):
            self.consider(agent, episode_log.episode)

    def consider(self, agent, episode: int) -> None:
        """Send ``agent``'s current policy to be evaluated and keep a copy of its networks."""
        if agent.device.type != "cpu":
            raise ValueError("BackgroundSelector evaluates numpy copies of the actor, the arithmetic of an agent "
                             f"on the CPU; this one is on {agent.device} (use PolicySelector)")
        self._drain(block=False)
        self._snapshots[int(episode)] = {k: v.clone() for k, v in agent.state_tensors().items()}
        self._conn.send((agent.numpy_policy(), int(episode)))
        self._sent.append(int(episode))

    def _take(self, msg) -> None:
        kind, value = msg
        if kind == "error":
            self.close()
            raise RuntimeError(f"the selection's worker failed: {value}")
        if kind == "ready":
            self._ready = True
        else:
            self._received.append(value)

    def _drain(self, block: bool) -> None:
        """Take what the worker has sent (with ``block``, until every evaluation sent has come back)."""
        def more() -> bool:
            return len(self._received) < len(self._sent) or not self._ready if block else self._conn.poll()

        while more():
            try:
                msg = self._conn.recv()
            except EOFError:
                self.close()
                raise RuntimeError("the selection's worker ended before it sent every evaluation") from None
            self._take(msg)

    def finish(self, agent, episode: int) -> Evaluation:
        """Evaluate the final policy too (if not just done), wait for every evaluation, keep the best in
        episode order as :class:`PolicySelector` does, load its snapshot into ``agent`` and stop the worker
        (called again, it loads the same snapshot)."""
        if self._finished:
            agent.load_state_tensors(self._snapshots[self.best.episode])
            return self.best
        if not self._sent or self._sent[-1] != episode:
            self.consider(agent, episode)
        self._drain(block=True)
        self.close()
        for ev in self._received:  # in the order sent: the worker answers in turn
            self.history.append(ev)
            if ev.better_than(self.best):
                self.best = ev
        self._finished = True
        agent.load_state_tensors(self._snapshots[self.best.episode])
        return self.best

    def close(self) -> None:
        """Stop the worker (idempotent): it is told to end, and stopped if it is still busy a second later (an
        evaluation cut short on an error or Ctrl-C path)."""
        if self._proc is None:
            return
        try:
            self._conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self._proc.join(timeout=1.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join()
        self._conn.close()
        self._proc = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: nothing left to stop cleanly
            pass
