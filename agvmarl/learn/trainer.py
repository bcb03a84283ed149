"""The training loop and the run directory it writes, once for every learner family.

:class:`Trainer` owns a run's lifecycle: the run directory and its lock, ``status.json``,
signals, the evaluation cadence, checkpoints, divergence checks and logging. What a training
step is belongs to the run's *family* (:data:`agvmarl.learn.families.FAMILIES`, chosen by the
``family`` key of its algorithm preset): the off-policy Q family
(:class:`agvmarl.learn.offpolicy.QFamily`: ε-greedy collection into a replay buffer, one TD
update per training step; budgets in training steps) or the on-policy PPO family
(:class:`agvmarl.learn.ppo.PPOFamily`: one rollout of all environments and its epochs of
updates per training step; budgets in environment steps). Each time the family's clock
passes a multiple of its ``eval_every`` ``eval_episodes`` greedy episodes are run (and once
before training, as step 0).

The run directory (:mod:`agvmarl.rundir`): ``config.yaml`` (the resolved TrainConfig),
``metrics.csv`` (one row per evaluation: the means of its episodes), ``episodes.csv`` (one
row per evaluation episode, with its seed), ``status.json`` (state, counters, timings),
``tb/`` (TensorBoard scalars against training steps; ``tb/by_env_steps/`` the evaluation
scalars against environment steps) and ``checkpoints/`` (``model.pt``, the networks;
``last.pt``, everything, for ``--resume``).

Ctrl-C (SIGINT) finishes the current training step, saves ``last.pt`` and marks the run
interrupted; resuming continues exactly where it stopped (same results as a run that was
never interrupted) for our warehouse, whose state ``last.pt`` holds as arrays. A PettingZoo
env's state cannot be stored so: its episodes in progress restart from fresh resets
(``exact_resume`` false in ``status.json``).

Nothing is lost, nothing mixed up (docs/learners.md, "Checkpoints and resuming"):

* the run directory is locked while a trainer writes it (:func:`agvmarl.rundir.lock_run`);
* a run that diverges (a NaN or infinite loss, Q-value or gradient) or cannot write its
  files (a full disk) stops with a :class:`TrainingFailed`, marks ``status.json`` failed with
  the reason, and keeps its last good checkpoint: no checkpoint is written after the error,
  and none ever holds non-finite parameters;
* a run that stopped before its first checkpoint is started over, by ``train`` or
  ``train --resume``.
"""

from __future__ import annotations

import copy
import math
import shutil
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import torch

from agvmarl import rundir
from agvmarl.config import from_mapping, to_mapping
from agvmarl.errors import AgvmarlError, CheckpointError, ConfigError
from agvmarl.learn import checkpoint as ckpt
from agvmarl.learn.config import TrainConfig
from agvmarl.learn.envs import EnvSpec
from agvmarl.learn.family import Budget, Family, Timers
from agvmarl.learn.offpolicy import episode_steps, epsilon_at, memory_estimate
from agvmarl.learn.policy import EVAL_MAX_STEPS, LearnedPolicy
from agvmarl.limits import check_memory
from agvmarl.provenance import software_versions
from agvmarl.sim.episodes import EvalResult, evaluate


class TrainingFailed(AgvmarlError):
    """A run stopped by an error it cannot train on from: it diverged, or a file could not
    be written. ``status.json`` says ``failed`` with the same message as ``reason``; the last
    good checkpoint is kept, so ``--resume`` continues from there."""


def _warn(text: str) -> None:
    print(f"agvmarl: warning: {text}", file=sys.stderr, flush=True)


__all__ = [
    "Budget",
    "Family",
    "Timers",
    "Trainer",
    "TrainingFailed",
    "epsilon_at",
    "episode_steps",
    "memory_estimate",
]


class StopRequest:
    """SIGINT or SIGTERM -> finish the step, checkpoint, stop. A second one stops at once.

    SIGTERM is what ``kill``, cluster schedulers and preemption send before SIGKILL, so a
    run stopped that way keeps its progress too.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.requested = False
        self.signum: int | None = None  # the last stop signal received
        self._old: dict[int, Any] = {}

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        self.signum = signum
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()


class Trainer:
    """Trains one run into ``out``.

    Args:
        cfg: the resolved config.
        env: how to build the environment batches.
        out: the run directory (created and locked; must hold no run unless ``resume``,
            except one that stopped before its first checkpoint, which is started over).
        resume: continue from ``out/checkpoints/last.pt``.
        progress: show a rich progress bar.
    """

    def __init__(
        self,
        cfg: TrainConfig,
        env: EnvSpec,
        out: str | Path,
        resume: bool = False,
        progress: bool = True,
    ) -> None:
        self.cfg, self.spec, self.out = cfg, env, Path(out)
        self.progress = progress
        self.device = ckpt.resolve_device(cfg.device)
        self.files = rundir.files(self.out)
        if resume and not self.out.is_dir():
            raise CheckpointError(f"{self.files.last}: no checkpoint to resume")
        # Before anything is read: what is there stays so while we hold the lock.
        self._lock = rundir.lock_run(self.out, "agvmarl train")
        try:
            resume = self._check_out(resume)
            self._build(resume)
        except BaseException:
            self._lock.release()
            raise

    def _check_out(self, resume: bool) -> bool:
        """Whether to resume: refuse an ``out`` that holds another run, start over one that
        stopped before its first checkpoint (nothing to resume there)."""
        if self._lock.found_killed:
            _warn(self._lock.found_killed)
        if self.files.last.is_file():
            if not resume:
                raise ConfigError(f"{self.out} already holds a run; use --resume or another --out")
            return True
        state = self._unfinished_attempt()
        if state is None:  # nothing there
            if resume:
                raise CheckpointError(f"{self.files.last}: no checkpoint to resume")
            return False
        _warn(
            f"{self.out}: the run there stopped before its first checkpoint ({state}); "
            "starting it over"
        )
        for path in (self.files.config, self.files.status, self.files.metrics, self.files.episodes):
            path.unlink(missing_ok=True)
        for folder in (self.files.tensorboard, self.files.checkpoints):
            if folder.is_dir():
                shutil.rmtree(folder)
        return False

    def _unfinished_attempt(self) -> str | None:
        """The state of the learner run in ``out`` that never wrote a checkpoint; None if
        ``out`` holds no run; ConfigError if it holds what is not a learner run of ours
        (a planner run, someone's own ``config.yaml``), which is never replaced."""
        f = self.files
        if not any(p.exists() for p in (f.config, f.status, f.metrics, f.episodes, f.checkpoints)):
            return None
        try:
            config = rundir.read_config(self.out)
        except AgvmarlError:
            config = {}
        if "algo" not in config or not set(config) <= set(TrainConfig.__dataclass_fields__):
            raise ConfigError(f"{self.out} already holds a run; use --resume or another --out")
        return str(rundir.read_status(self.out).get("state", "no status.json"))

    def _build(self, resume: bool) -> None:
        cfg, env = self.cfg, self.spec
        torch.set_num_threads(cfg.torch_threads())
        torch.manual_seed(cfg.seed)
        self.env = env.make(cfg.num_envs)
        self._eval_envs: dict[int, Any] = {}  # batch size -> env batch
        self.pending: list[dict[str, Any]] = []  # evaluation snapshots not yet run
        self._columns: list[str] | None = None  # of metrics.csv, from its first row
        self._episode_columns: list[str] | None = None  # of episodes.csv, likewise
        e = self.env
        self.shapes = {
            "obs_shape": list(e.obs_shape),
            "state_shape": list(e.state_shape),
            "n_agents": e.n_agents,
            "n_actions": e.n_actions,
        }
        from agvmarl.learn.families import FAMILIES

        if cfg.family not in FAMILIES:  # a preset naming a family that does not exist
            raise ConfigError(
                f"algo {cfg.algo}: family must be one of {', '.join(FAMILIES)}; got {cfg.family!r}"
            )
        family_cls = FAMILIES[cfg.family]
        # Before the networks, the buffer and the evaluation batches are allocated.
        check_memory(
            family_cls.memory_estimate(cfg, env, e),
            f"this run ({cfg.algo} on {env.name})",
            family_cls.memory_advice,
        )
        self.timers = Timers()
        self.family: Family = family_cls(cfg, e, self.device, self.timers)
        self.collector = self.family.collector
        self.step = 0
        self.evals = 0
        self.wall_offset = 0.0
        self.cpu_offset = 0.0
        self._main_cpu_start = time.thread_time()  # reset when training starts (run())
        self.last_eval: dict[str, float] = {}
        self.last_stats: dict[str, float] = {}
        self.exact_resume = True
        self.checkpoint_step: int | None = None  # the training step last.pt holds
        # Config keys a resume changed (e.g. a lower lr after a divergence), with their step.
        self.config_changes: list[dict[str, Any]] = []
        self._stop = StopRequest()
        self.writer: Any = None
        self.env_steps_writer: Any = None  # TensorBoard's evaluation scalars by env steps
        if resume:
            self._load()

    @property
    def stop_signal(self) -> int | None:
        """The signal (SIGINT, SIGTERM) that stopped the run, if one did."""
        return self._stop.signum

    @property
    def learner(self) -> Any:
        """The family's learner (networks, optimiser)."""
        return self.family.learner  # type: ignore[attr-defined]

    @property
    def buffer(self) -> Any:
        """The Q family's replay buffer (AttributeError for an on-policy family)."""
        return self.family.buffer  # type: ignore[attr-defined]

    # ------------------------------------------------------------------ paths and files

    def wall_time(self) -> float:
        return self.wall_offset + (time.perf_counter() - self._t_start)

    def _write_status(self, state: str, reason: str | None = None) -> None:
        wall = self.wall_time()
        t = self.timers
        sim = self.collector.sim_time + t.eval_sim
        sim_cpu = self.collector.sim_cpu + t.eval_sim_cpu
        main_cpu = t.main_cpu + time.thread_time() - self._main_cpu_start
        status = {
            "state": state,
            **({"reason": reason} if reason else {}),
            "algo": self.cfg.algo,
            "env": self.spec.name,
            "warehouse": self.spec.warehouse,
            "training_step": self.step,
            "checkpoint_step": self.checkpoint_step,
            "total_steps": self.cfg.total_steps,
            "budget": {"total": self.budget.total, "unit": self.budget.unit},
            "env_steps": self.collector.env_steps,
            "wall_time_s": round(wall, 3),
            # CPU seconds of this process (all threads): on a shared machine the honest
            # measure of the work, as wall time also counts other people's processes.
            "cpu_time_s": round(self.cpu_offset + time.process_time() - self._cpu_start, 3),
            "seconds_per_training_step": round(t.update / max(self.step, 1), 5),
            "env_steps_per_s": round(self.collector.env_steps / max(wall, 1e-9), 1),
            "sim_fraction": round(sim / max(wall, 1e-9), 4),
            "timings_s": {
                "sim_rollout": round(self.collector.sim_time, 3),
                "sim_eval": round(t.eval_sim, 3),
                "act": round(self.collector.act_time, 3),
                "sample": round(t.sample, 3),
                "update": round(t.update, 3),
                "eval_total": round(t.eval, 3),
                "store": round(t.store, 3),
                "checkpoint": round(t.checkpoint, 3),
            },
            # The main thread's CPU seconds: what the loop costs on an otherwise idle machine
            # (prefetch runs on a second core), immune to other processes' load.
            "main_thread_cpu_s": {
                "total": round(main_cpu, 3),
                "update_per_training_step": round(t.update_cpu / max(self.step, 1), 5),
                "sim": round(sim_cpu, 3),
                "sim_fraction": round(sim_cpu / max(main_cpu, 1e-9), 4),
                "eval": round(t.eval_cpu, 3),
            },
            **self.family.status(),
            "exact_resume": self.exact_resume,
            **({"config_changes": self.config_changes} if self.config_changes else {}),
            "last_eval": self.last_eval,
            "software": software_versions(),  # of the process that wrote this file last
        }
        rundir.write_status(self.out, status)

    def _append_metrics(self, row: dict[str, float]) -> None:
        if self._columns is None:
            self._columns = list(row)
        # Rounded: the means of a few noisy episodes carry no more digits.
        rundir.append_metrics(self.out, self._columns, [row], digits=6)

    def _append_episodes(self, rows: list[dict[str, float]]) -> None:
        if self._episode_columns is None:
            self._episode_columns = list(rows[0])
        rundir.append_episodes(self.out, self._episode_columns, rows, digits=6)

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(self) -> None:
        """Write ``model.pt`` and ``last.pt`` (together, atomically); TrainingFailed instead
        if a network holds a NaN or infinity: a checkpoint is always one to go on from."""
        bad = self._non_finite_tensor()
        if bad is not None:
            raise self._diverged(f"{bad} became non-finite")
        self.flush_evals()  # checkpoints never hold pending evaluations
        self.family.before_checkpoint()
        now = time.thread_time()
        self.timers.main_cpu += now - self._main_cpu_start
        self._main_cpu_start = now
        t0 = time.perf_counter()
        cfg_map = to_mapping(self.cfg)
        model = {
            "config": cfg_map,
            "shapes": self.shapes,
            "env": self.spec.name,
            "warehouse": self.spec.warehouse,
            "training_step": self.step,
            "agent": self.family.agent.state_dict(),
            **self.family.model_state(),
        }
        last = {
            "config": cfg_map,
            "shapes": self.shapes,
            "step": self.step,
            "evals": self.evals,
            "wall_time": self.wall_time(),
            "cpu_time": self.cpu_offset + time.process_time() - self._cpu_start,
            "timers": to_mapping(self.timers),
            **self.family.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "columns": self._columns,
            "episode_columns": self._episode_columns,
            "last_eval": self.last_eval,
            "config_changes": self.config_changes,
        }
        ckpt.save_together([(model, self.files.model), (last, self.files.last)])
        self.checkpoint_step = self.step
        self.timers.checkpoint += time.perf_counter() - t0

    def _non_finite_tensor(self) -> str | None:
        """The name of a network parameter or optimiser state holding a NaN or infinity."""
        for what, module in self.family.modules().items():
            if module is None:
                continue
            for name, tensor in module.named_parameters():
                if not bool(torch.isfinite(tensor).all()):
                    return f"{what} parameter {name}"
        for state in self.family.optimizer.state.values():
            for name, tensor in state.items():
                if torch.is_tensor(tensor) and not bool(torch.isfinite(tensor).all()):
                    return f"optimiser state {name}"
        return None

    def _load(self) -> None:
        path = self.files.last
        # Onto the CPU: the networks and the optimiser copy their tensors to their own
        # device, and the arrays (the replay buffer) are NumPy's.
        d = ckpt.load(path, "cpu", formats=ckpt.RESUME_FORMATS)
        if d.get("shapes") != self.shapes:
            raise CheckpointError(
                f"{path}: environment sizes {d.get('shapes')} differ from {self.shapes}"
            )
        try:
            self.exact_resume = self.family.load_state_dict(d)
        except CheckpointError:
            raise
        except Exception as exc:
            raise CheckpointError(
                f"{path}: does not match the configuration "
                f"({type(exc).__name__}: {str(exc).splitlines()[0][:120]})"
            ) from None
        if not self.exact_resume:
            _warn(
                f"{path}: the episodes in progress restart from fresh resets (a PettingZoo "
                "env's state is not stored in checkpoints): the run goes on, but not as it "
                "would have without the stop"
            )
        # A resume may change how the optimiser steps (agvmarl.learn.cli.RESUME_MAY_CHANGE):
        # the config's values win over the ones saved with the optimiser's state.
        for group in self.family.optimizer.param_groups:
            group["lr"], group["eps"] = self.cfg.lr, self.cfg.adam_eps
        torch.set_rng_state(d["torch_rng"].cpu())  # map_location may have moved it
        self.step, self.evals = int(d["step"]), int(d["evals"])
        self.checkpoint_step = self.step
        self.config_changes = list(d.get("config_changes") or [])
        saved, now = dict(d.get("config") or {}), to_mapping(self.cfg)
        changes = {k: [saved.get(k), v] for k, v in now.items() if saved.get(k, v) != v}
        if changes:
            self.config_changes.append({"training_step": self.step, "changes": changes})
        self.wall_offset = float(d["wall_time"])
        self.cpu_offset = float(d.get("cpu_time", 0.0))
        self.timers = from_mapping(Timers, d["timers"])
        self.last_eval = dict(d.get("last_eval") or {})
        if d.get("columns"):
            self._columns = list(d["columns"])
        if d.get("episode_columns"):
            self._episode_columns = list(d["episode_columns"])
        # Rows after the checkpoint are recomputed; a row half written by a killed run goes.
        for warning in rundir.truncate_metrics(self.out, self.step):
            _warn(warning)
        for warning in rundir.truncate_episodes(self.out, self.step):
            _warn(warning)

    # ------------------------------------------------------------------ evaluation
    def evaluate(self) -> None:
        """Snapshot the agent network now; snapshots are evaluated ``eval_batch`` at a time
        (:meth:`flush_evals`), each on its own seeds, so batching never changes a result."""
        snap = copy.deepcopy(self.family.agent).eval().requires_grad_(False)
        self.pending.append(
            {
                "agent": snap,
                "index": self.evals,
                "training_step": self.step,
                "env_steps": self.collector.env_steps,
                "wall_time_s": round(self.wall_time(), 3),
            }
        )
        self.evals += 1
        if len(self.pending) >= self.cfg.eval_batch:
            self.flush_evals()

    def _eval_env(self, num_envs: int) -> Any:
        """The evaluation batch of ``num_envs`` environments (built once per size)."""
        if num_envs not in self._eval_envs:
            self._eval_envs[num_envs] = self.spec.make(num_envs)
        return self._eval_envs[num_envs]

    def flush_evals(self) -> None:
        """Run the pending evaluations in one batched simulation; write their rows."""
        if not self.pending:
            return
        cfg, E = self.cfg, self.cfg.eval_episodes
        t0, c0 = time.perf_counter(), time.thread_time()
        K = len(self.pending)
        seeds = [s for p in self.pending for s in rundir.eval_seeds(cfg.seed, p["index"] * E, E)]
        policy = LearnedPolicy(
            [p["agent"] for p in self.pending],
            cfg.algo,
            self.device,
            unstick_after=cfg.eval_unstick_after,
        )
        result = evaluate(policy, self._eval_env, K * E, seeds, max_steps=EVAL_MAX_STEPS)
        wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
        self.timers.eval_sim += wall - policy.net_time  # the rest is the simulation's
        self.timers.eval_sim_cpu += cpu - policy.net_cpu
        self.timers.eval_cpu += cpu
        self.timers.eval += wall
        for k, p in enumerate(self.pending):
            episodes = result.episodes[k * E : (k + 1) * E]
            means = EvalResult(episodes).mean
            where = {"training_step": p["training_step"], "env_steps": p["env_steps"]}
            self._append_episodes(
                [
                    {
                        **where,
                        "episode": j,
                        "seed": seeds[k * E + j],
                        **{m: ep.get(m, math.nan) for m in means},
                    }
                    for j, ep in enumerate(episodes)
                ]
            )
            row = {key: p[key] for key in rundir.BOOKKEEPING_COLUMNS}
            self._append_metrics({**row, **means})
            self.last_eval = means
            for key, v in means.items():
                if not math.isfinite(v):
                    continue
                if self.writer is not None:
                    self.writer.add_scalar(f"eval/{key}", v, p["training_step"])
                if self.env_steps_writer is not None:
                    self.env_steps_writer.add_scalar(f"eval_by_env_steps/{key}", v, p["env_steps"])
        self.pending = []

    # ------------------------------------------------------------------ the loop
    def run(self, stop_at: int | None = None) -> dict[str, Any]:
        """Train to ``total_steps`` (or until Ctrl-C, or ``stop_at`` training steps, which
        behaves like Ctrl-C there: tests use it). Returns the final status.

        Raises TrainingFailed (after marking the run failed, keeping its last good
        checkpoint) if it diverges or cannot write its files; KeyboardInterrupt after a
        second Ctrl-C (the run is checkpointed and marked interrupted first).
        """
        self._t_start = time.perf_counter()
        self._cpu_start = time.process_time()
        self._main_cpu_start = time.thread_time()
        try:
            rundir.write_config(self.out, to_mapping(self.cfg))
            # A resumed run: TensorBoard hides what the stopped attempt logged after the
            # checkpoint, from one past its training step (its environment steps for the
            # second writer) on; the evaluation made at the checkpoint stays.
            resumed = self.checkpoint_step is not None
            self.writer = _tensorboard(self.files.tensorboard, self.step + 1 if resumed else None)
            self.env_steps_writer = _tensorboard(
                self.files.tensorboard_env_steps,
                self.collector.env_steps + 1 if resumed else None,
            )
            self._write_status("running")
            budget = self.budget
            with self._stop, _Bar(self.progress, budget.total, self.clock) as bar:
                state = self._train(stop_at, bar)
            self._finish(state)
        except KeyboardInterrupt:  # a second Ctrl-C: keep what we have
            try:
                self._finish("interrupted")
            except Exception as exc:
                raise self._failed(exc) from exc
            raise
        except Exception as exc:
            error = self._failed(exc)
            if error is exc:
                raise
            raise error from exc
        finally:
            for writer in (self.writer, self.env_steps_writer):
                if writer is not None:
                    writer.close()
            self.family.close()
            self._lock.release()
        return rundir.read_status(self.out)

    def _train(self, stop_at: int | None, bar: _Bar) -> str:
        """The loop; returns ``finished`` or ``interrupted`` (a stop request, ``stop_at``)."""
        cfg, stop = self.cfg, self._stop
        # The step-0 evaluation is inside: a stop during it still leaves a checkpoint to
        # resume from, like any later one.
        if self.step == 0 and self.evals == 0:
            # A family's start before its first step (bc-ppo: behaviour cloning), so that
            # the step-0 evaluation shows where training starts from.
            start = getattr(self.family, "before_training", None)
            if start is not None:
                start()
            self.evaluate()
        last_log = (time.perf_counter(), self.collector.env_steps, self.step)
        budget = self.budget
        while self.clock < budget.total:
            if stop.requested or (stop_at is not None and self.step >= stop_at):
                return "interrupted"
            before = self.clock
            stats = self.family.train_step()
            if stats is None:  # no training step yet (the Q family fills its buffer)
                bar.update(self.clock, self.family.waiting_text())
                continue
            self.last_stats = stats
            self.step += 1
            self._check_finite(self.last_stats)
            now = self.clock

            def passed(every: int, now: int = now, before: int = before) -> bool:
                # The clock passed a multiple of ``every`` in this training step (a Q step
                # advances it by one: ``step % every == 0``).
                return now // every > before // every

            if self.step % cfg.log_every == 0:
                last_log = self._log(last_log)
            if passed(budget.eval_every):
                self.evaluate()
                if not self.pending:  # a batch of evaluations was just written
                    self._write_status("running")
            if passed(budget.checkpoint_every) and now < budget.total:
                self.save_checkpoint()
                self._write_status("running")
            bar.update(now, self._bar_text())
        return "finished"

    def _finish(self, state: str) -> None:
        """Checkpoint and write the final ``status.json``."""
        self.save_checkpoint()
        signum = self.stop_signal
        reason = f"stopped by {signal.Signals(signum).name}" if signum is not None else None
        self._write_status(state, reason if state == "interrupted" else None)

    # ------------------------------------------------------------------ failures
    def _check_finite(self, stats: dict[str, float]) -> None:
        """TrainingFailed if a training step's loss, Q-values or gradient norm is NaN or
        infinite: its update has spoilt the networks, and nothing after it can be kept."""
        bad = [key for key, value in stats.items() if not math.isfinite(value)]
        if bad:
            key = "loss" if "loss" in bad else bad[0]
            value = stats[key]
            raise self._diverged(f"{key} became {'NaN' if math.isnan(value) else value}")

    def _keep_text(self, action: str, options: str = "") -> str:
        """What is kept of the run, and ``action``, the advice, with the command to run."""
        command = f"agvmarl train --out {self.out} --resume{options}"
        if self.checkpoint_step is None:
            return (
                f"no checkpoint was written before it: {action}, e.g. {command} "
                "(it starts the run over)"
            )
        return (
            f"the last good checkpoint (training step {self.checkpoint_step}) is kept: "
            f"{action}, e.g. {command}"
        )

    def _diverged(self, what: str) -> TrainingFailed:
        cfg = self.cfg
        cause = f"the learning rate may be too high (lr={cfg.lr:g})"
        if cfg.grad_clip <= 0:
            cause += " and gradients are not clipped (grad_clip=0)"
        keep = self._keep_text("resume with a lower lr", f" --set lr={cfg.lr / 10:g}")
        return TrainingFailed(f"{what} at training step {self.step}: {cause}; {keep}")

    def _failed(self, exc: Exception) -> Exception:
        """Mark the run failed in ``status.json`` because of ``exc``; returns what to raise:
        a one-line TrainingFailed for a divergence or a file that cannot be written, ``exc``
        itself otherwise (an AgvmarlError says enough; anything else is a bug)."""
        error: Exception = exc
        if isinstance(exc, TrainingFailed):
            reason = str(exc)
        elif isinstance(exc, ValueError) and "NaN" in str(exc):
            # The environment refuses NaN Q-values (env.choose): networks that overflow.
            outputs = "Q-values" if self.cfg.family == "q" else "policy logits"
            error = self._diverged(f"the {outputs} became NaN")
            reason = str(error)
        elif isinstance(exc, (OSError, ckpt.CheckpointWriteError)):
            if isinstance(exc, OSError):
                what = f"cannot write {exc.filename or self.out}: {exc.strerror or exc}"
            else:
                what = str(exc)
            reason = f"{what}; {self._keep_text('once that is fixed, continue')}"
            error = TrainingFailed(reason)
        else:
            reason = f"{type(exc).__name__}: {exc}"
        try:
            self._write_status("failed", reason)
        except OSError as status_exc:
            note = f" ({self.files.status} could not be written either: {status_exc.strerror})"
            error = TrainingFailed(f"{reason}{note}") if error is not exc else exc
        return error

    @property
    def budget(self) -> Budget:
        return self.family.budget()

    @property
    def clock(self) -> int:
        """The run's progress in its budget's unit (training steps or env steps)."""
        return self.family.clock(self.step)

    def _log(self, last: tuple[float, int, int]) -> tuple[float, int, int]:
        now, env_steps = time.perf_counter(), self.collector.env_steps
        if self.writer is None:
            return now, env_steps, self.step
        w, s = self.writer, self.step
        for k, v in self.last_stats.items():
            group = (
                "loss"
                if k.startswith("loss")
                else "q"
                if k.startswith(("q", "target"))
                else "train"
            )
            w.add_scalar(f"{group}/{k}", v, s)
        dt = max(now - last[0], 1e-9)
        w.add_scalar("throughput/env_steps_per_s", (env_steps - last[1]) / dt, s)
        w.add_scalar("throughput/training_steps_per_s", (s - last[2]) / dt, s)
        wall = max(self.wall_time(), 1e-9)
        w.add_scalar(
            "throughput/sim_fraction", (self.collector.sim_time + self.timers.eval_sim) / wall, s
        )
        self.family.log(w, s)
        return now, env_steps, s

    def _bar_text(self) -> str:
        e = self.last_eval
        parts = [self.family.bar_text()]
        for key, label in (
            ("deliveries", "deliveries"),
            ("episode_reward", "reward"),
            ("avg_path_length", "path"),
        ):
            if key in e and math.isfinite(e[key]):
                parts.append(f"{label} {e[key]:.2f}")
        if "loss" in self.last_stats:
            parts.append(f"loss {self.last_stats['loss']:.4f}")
        return "  ".join(parts)


def _tensorboard(path: Path, purge_step: int | None) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception:  # tensorboard missing: train without scalars
        return None
    return SummaryWriter(str(path), purge_step=purge_step)


class _Bar:
    """A rich progress bar (steps, elapsed, ETA, latest metrics), or nothing."""

    def __init__(self, enabled: bool, total: int, start: int) -> None:
        self.enabled = enabled
        if enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.progress = Progress(
                TextColumn("[bold]train"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                TextColumn("{task.fields[info]}"),
            )
            self.task = self.progress.add_task("train", total=total, completed=start, info="")

    def __enter__(self) -> _Bar:
        if self.enabled:
            self.progress.start()
        return self

    def update(self, step: int, info: str) -> None:
        if self.enabled:
            self.progress.update(self.task, completed=step, info=info)

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            self.progress.stop()
