"""Training one seed of the augmented agent: rollouts, updates, logs and checkpoints.

Each rollout is ``rollout`` decisions of ``num_envs`` envs, made by the one collector
(:mod:`optlib.adaptation.collector`, shared with evaluation, :mod:`optlib.adaptation.evaluation`,
and with annexation's experience recording), stored in the buffer, then one update. A checkpoint
holds everything the loop's future depends on (networks, optimizers, numpy/torch/python RNG
states, each env's episode state, the learned options' generators, the self-imitation replay,
the current observations and the episode log) as plain data in one safetensors file
(:mod:`optlib.adaptation.checkpoint`), so ``resume`` continues a killed run to exactly the
result of an unbroken one, and reading a checkpoint runs no code. The log goes to
``progress.csv`` and, as the same scalars, to TensorBoard event files beside it.

Why one module above 500 lines: the loop's state and its checkpoint are one list of fields
(``state_dict`` / ``load_state_dict`` must name every one the loop keeps), kept side by side.
"""

from __future__ import annotations

import csv
import io
import random
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from optlib.adaptation import checkpoint as ckpt
from optlib.adaptation.agent import AugmentedAgent
from optlib.adaptation.buffer import OptionTrace, RolloutBuffer
from optlib.adaptation.collector import BatchedEnvs, BatchedSMDPEnvs, Collector, SingleEnvs
from optlib.adaptation.config import AgentConfig
from optlib.adaptation.evaluation import evaluate
from optlib.adaptation.networks import numpy_state_dict
from optlib.adaptation.noop import RepeatedNoop
from optlib.adaptation.sil import SelfImitationBuffer
from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.core.locks import folder_lock
from optlib.core.metrics import steps_to_fraction
from optlib.core.progress import progress
from optlib.core.seeding import seed_everything, world_seeds
from optlib.core.version import versions
from optlib.envs.starts import episode_start

CHECKPOINT = ckpt.CHECKPOINT
LOG_CSV = "progress.csv"


@dataclass
class TrainResult:
    """What one trained seed hands back (picklable: worker processes return it)."""

    config: dict[str, Any]
    metrics: dict[str, Any]
    curve: list[dict[str, float]]
    """The log rows: ``step``, ``mean_reward`` (episodes ended in the last ``window`` steps)..."""
    artifacts: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    """``base_actor``, ``base_critic`` (numpy state dicts) and ``base_segments``."""
    window: list[dict[str, Any]] = field(default_factory=list)
    """The episodes of the final window with where each began (``Trainer.window_episodes``):
    experiments replay those worlds for oracle columns."""

    def agent_config(self) -> AgentConfig:
        """The run's :class:`AgentConfig` (``config`` less the networks' ``architecture``)."""
        return AgentConfig.from_dict({k: v for k, v in self.config.items() if k != "architecture"})


def _tensorboard_writer(log_dir: Path, step: int) -> Any:
    """A TensorBoard event writer in ``log_dir`` for a run going on from ``step``.

    Its event file tells TensorBoard to drop what earlier files logged from ``step`` on: those
    of a run started afresh in the same folder, or the points a killed run logged after its
    last checkpoint (logged again by the resumed run). The step in the file's name keeps files
    opened in the same second apart, in order (tensorboardX names them by the second).
    """
    from tensorboardX import SummaryWriter

    return SummaryWriter(
        str(log_dir), purge_step=step, flush_secs=30, filename_suffix=f".step{step:012d}"
    )


def oracle_missing_last_option(api: Any, task: str, options: list[str], state: Any) -> bool:
    """ORACLE (the thesis's base-reward rule, ``base_reward="thesis"``: a named reproduction,
    never a default): whether the last option of the planner's shortest recipe is one the
    agent lacks."""
    plans = api.plan(task, state)
    if not plans:
        return False
    recipe = list(plans[0])
    return bool(recipe) and recipe[-1] not in options


def make_options(api: Any, names: list[str], library: str | None, seed: int = 0) -> list[Any]:
    """The env family's pre-encoded options by name; other names are library refs of learned
    options (loaded from ``library``), else a NotFoundError naming them. A library option of
    another family is refused: it would read states this family's env does not have."""
    shipped = set(api.option_names())
    out, seen = [], {}
    for name in names:
        same = name  # what it is: a pre-encoded option by name, a learnt one by its version
        if name in shipped or library is None:
            out.append(api.make_option(name))
        else:
            from optlib.adaptation.neural_option import load_option
            from optlib.library import OptionLibrary

            with OptionLibrary.open(library) as lib:
                rec = lib.get(name).of_env(api.FAMILY, "option")
                same = rec.ref if rec.kind == "neural" else rec.name
                out.append(load_option(lib, name, seed=seed))
        if same in seen:
            raise InvalidInputError(f"options {seen[same]!r} and {name!r} are the same option")
        seen[same] = name
    return out


SMDP_BATCH_FROM = 64
"""Envs from which training steps the batched SMDP layer unless told: below, numpy's cost per
call outweighs the single envs' Python loop. On the 2-core AMD machine the layer alone
(``optlib bench env --json``, ``smdp_batched``) ran 0.61-0.83x as fast as single envs at 10
worlds, 1.87-1.95x at 64, 2.78-2.88x at 256; training (``experiments/smdp_batched.py``) the
default agent 0.99-1.09x at 10 envs and 1.10-1.14x at 64, an options-only agent 0.91-0.93x and
1.18-1.49x. Either way the run is the same, bit for bit."""


def _check_same_step_vector(api: Any) -> None:
    """Refuse ``batched=True`` where the family's vector env cannot reset a world in the step
    that ended it: the batched collector bootstraps a truncated world from ``final_obs``."""
    import inspect

    import gymnasium as gym
    from gymnasium.envs.registration import load_env_creator

    gym_id = getattr(api, "GYM_ID", None)
    entry = gym.spec(gym_id).vector_entry_point if gym_id else None
    if entry is None:
        raise InvalidInputError(f"batched=True: env family {api.FAMILY!r} has no vector env")
    cls = load_env_creator(entry) if isinstance(entry, str) else entry
    if "autoreset_mode" not in inspect.signature(cls).parameters:
        raise InvalidInputError(
            f"batched=True: {entry} has no same-step autoreset (autoreset_mode), which the "
            "batched collector needs for its truncated worlds"
        )


class Trainer:
    """One seed of the augmented agent on one task (see the module docstring)."""

    def __init__(
        self,
        config: AgentConfig,
        out_dir: str | Path | None = None,
        *,
        batched: bool = False,
        fused: bool = True,
        smdp_batched: bool | None = None,
    ) -> None:
        """``batched``: the flat agent (no options, base on) steps the env family's batched
        numpy env (``vector_entry_point``) instead of ``num_envs`` single envs - the same
        transitions, faster; such a run cannot be checkpointed for ``resume``. ``fused=False``:
        the flat agent's update through torch's autograd instead of ``adaptation.fused``
        (``AugmentedAgent``). ``smdp_batched``: the options and the base network step the
        family's batched SMDP layer (``make_smdp_vector``) where it has one for these options,
        else ``num_envs`` single envs; None (the default) batches from
        :data:`SMDP_BATCH_FROM` envs up. None of the three changes what is learned, so none is in
        the config."""
        from optlib.envs.catalog import check_task, family, move_offsets, reverse_moves
        from optlib.envs.smdp import SMDPEnv

        config.validate()
        if batched and (config.options or not config.base):
            raise InvalidInputError("batched=True is for the flat agent: no options, base on")
        if batched:
            _check_same_step_vector(family(config.env))
        if batched and config.sil.enabled and config.base:
            raise InvalidInputError(
                "base_sil (self-imitation, on in the default agent) needs single envs, not "
                "batched=True: turn it off (base_sil=False)"
            )
        self.config = config
        self.out_dir = Path(out_dir) if out_dir is not None else None
        torch.set_num_threads(config.run.threads)
        self.rng = seed_everything(config.run.seed)
        self.api = family(config.env)
        check_task(self.api, config.task)
        self.options = make_options(self.api, config.options, config.run.library, config.run.seed)
        self.envs = [
            SMDPEnv(
                self.api.make_env(config.task),
                self.options,
                mode=config.mode,
                base=config.base,
            )
            for _ in range(config.num_envs)
        ]
        inner = self.envs[0].env.unwrapped
        if self.out_dir is not None and not all(
            callable(getattr(inner, m, None)) for m in ("state_dict", "load_state_dict")
        ):  # refused now, not when the run's last checkpoint is written
            raise InvalidInputError(
                f"the {config.env} env cannot be checkpointed (its env has no state_dict / "
                "load_state_dict: docs/envs/plugins.md), so it trains without --out"
            )
        self.vec = None
        make_smdp = getattr(self.api, "make_smdp_vector", None)
        self.smdp = (
            make_smdp(
                config.task,
                self.options,
                num_envs=config.num_envs,
                mode=config.mode,
                base=config.base,
                traces=config.offpolicy.enabled,  # primitive mode's traces: single envs
            )
            if (config.num_envs >= SMDP_BATCH_FROM if smdp_batched is None else smdp_batched)
            and not batched
            and make_smdp is not None
            else None
        )
        seeds = world_seeds(config.run.seed, "train", config.num_envs)
        if self.smdp is not None:
            # world i of the batched SMDP layer behaves as single env i reset with seeds[i]
            self.obs = np.asarray(self.smdp.reset(seeds), dtype=np.float32)
        elif batched:
            import gymnasium as gym

            # Sub-env i of the batched env behaves as a single env reset with seed base + i.
            self.vec = gym.make_vec(
                self.api.GYM_ID,
                num_envs=config.num_envs,
                vectorization_mode="vector_entry_point",
                task=config.task,
                autoreset_mode="same_step",
            )
            self.obs = np.asarray(self.vec.reset(seed=seeds)[0], dtype=np.float32)
        else:
            self.obs = np.stack(
                [
                    np.asarray(env.reset(seed=seed)[0], dtype=np.float32)
                    for seed, env in zip(seeds, self.envs, strict=True)
                ]
            )
        self.obs_dim = int(self.obs.shape[1])
        if abs(self.envs[0].gamma - config.gamma) > 1e-12:
            raise InvalidInputError(
                f"gamma {config.gamma} differs from the {config.env} env's {self.envs[0].gamma}"
            )
        self.n_primitive = self.envs[0].n_primitive
        if config.base and config.base_reward == "thesis" and config.base_missing_last is None:
            # The thesis's rule needs to know which option is missing: read it off the planner
            # (privileged, as the thesis's rule is; an ablation, never a default). The caller's
            # config is left as it is: this run's copy records it.
            config = self.config = config.replace(
                base_missing_last=oracle_missing_last_option(
                    self.api,
                    config.task,
                    config.options,
                    self.envs[0].state if self.smdp is None else self.smdp.world(0),
                )
            )
        self.agent = AugmentedAgent(config, self.obs_dim, self.n_primitive, fused=fused)
        self.buf = RolloutBuffer(
            config.rollout,
            config.num_envs,
            self.obs_dim,
            n_choices=self.agent.n_choices,
            n_actions=self.n_primitive,
        )
        self.noop = (
            RepeatedNoop(
                config.num_envs,
                self.n_primitive,
                noop=config.masks.repeated_noop,
                back=reverse_moves(config.env) if config.masks.backtrack else None,
                offsets=(
                    move_offsets(config.env) if config.masks.revisit or config.masks.tried else None
                ),
                revisit=config.masks.revisit,
                tried=config.masks.tried,
            )
            if config.base and config.masks_base_actions
            else None
        )
        self.sil = (
            SelfImitationBuffer(
                config.num_envs,
                self.obs_dim,
                self.n_primitive,
                config.sil.capacity,
                config.run.seed,
            )
            if config.sil.enabled and config.base
            else None
        )
        envs: SingleEnvs | BatchedSMDPEnvs | BatchedEnvs
        if self.vec is not None:
            envs = BatchedEnvs(self.vec, config.gamma)
        elif self.smdp is not None:
            envs = BatchedSMDPEnvs(
                self.smdp,
                self.rng,
                relocate=config.relocate_after_option,
                starts=[{"seed": seed} for seed in seeds],
            )
        else:
            envs = SingleEnvs(
                self.envs,
                self.rng,
                relocate=config.relocate_after_option,
                starts=[
                    episode_start(env, seed) for seed, env in zip(seeds, self.envs, strict=True)
                ],
            )
        self.collector = Collector(self.agent, envs, self.rng, self.noop, config.masks_options)
        self.step = 0
        self.ep_return = np.zeros(config.num_envs)
        self.ep_rav = np.zeros(config.num_envs)
        self.ep_len = np.zeros(config.num_envs, dtype=np.int64)
        self.episodes: list[tuple[int, float, bool, int, float]] = []
        """(training step at its end, undiscounted return, success, primitive length, R_av: the
        sum of each decision's reward discounted over that decision's own length, the thesis's
        Table 2 accounting)."""
        self.window_starts: deque[tuple[int, dict[str, Any]]] = deque()
        """(index into ``episodes``, where it began: ``envs.starts``) of the episodes ended in the
        last ``window`` steps (single envs only): experiments replay those worlds for their
        oracle columns, after the run."""
        self.log_rows: list[dict[str, float]] = []
        self.choice_counts = np.zeros(self.agent.n_choices, dtype=np.int64)
        self.train_seconds = 0.0
        self.resumed_from: int | None = None

    # -- the loop --------------------------------------------------------------------------
    def collect(self) -> None:
        """One rollout of ``rollout`` decisions of every env into the buffer."""
        cfg, buf = self.config, self.buf
        N = cfg.num_envs
        buf.reset()
        if self.noop is not None and cfg.masks.tried:  # the rule's schedule in training only
            self.noop.tried_on = self.step >= cfg.masks.tried_after * cfg.run.total_steps
        for _ in range(cfg.rollout):
            d = self.collector.step(self.obs)
            self.ep_return += d.env_rewards
            self.ep_rav += d.rewards
            self.ep_len += d.durations
            if cfg.offpolicy.enabled and d.infos is not None:
                for i, info in enumerate(d.infos):
                    if info.get("trace_actions"):
                        self._add_trace(
                            info, d.end_obs[i], float(d.env_rewards[i]), d.terminated[i]
                        )
            if self.sil is not None:
                # the base critic's discounts (base_gamma on its own steps, where set), so that
                # self-imitation's returns are the returns its critic learns
                disc = self.agent._base_discounts(d.discounts, d.base_actions >= 0)
                for i in range(N):
                    bm = None if d.base_masks is None else d.base_masks[i]
                    self.sil.record(i, d.obs[i], d.base_actions[i], bm, d.rewards[i], disc[i])
                for i in np.flatnonzero(d.ended):
                    self.sil.end_episode(int(i), bool(d.terminated[i]))
            for i in np.flatnonzero(d.ended):
                self.episodes.append(
                    (
                        self.step + N,
                        float(self.ep_return[i]),
                        bool(d.success[i]),
                        int(self.ep_len[i]),
                        float(self.ep_rav[i]),
                    )
                )
                if d.starts is not None and d.starts[i] is not None:
                    self.window_starts.append((len(self.episodes) - 1, d.starts[i]))
                self.ep_return[i], self.ep_rav[i], self.ep_len[i] = 0.0, 0.0, 0
            buf.add(
                d.obs,
                d.choices,
                d.base_actions,
                d.rewards,
                d.discounts,
                d.next_obs,
                d.terminated,
                d.truncated,
                d.durations,
                d.masks,
                d.base_masks,
            )
            self.choice_counts += np.bincount(d.choices, minlength=len(self.choice_counts))
            self.obs = d.new_obs
            self.step += N
        if cfg.masks.bootstrap:
            buf.last_masks = self.collector.option_masks()
        lo = self.step - cfg.run.window
        while self.window_starts and self.episodes[self.window_starts[0][0]][0] <= lo:
            self.window_starts.popleft()

    def _add_trace(self, info: dict[str, Any], end_obs: np.ndarray, reward: float, te: bool):
        acts = np.asarray(info["trace_actions"], dtype=np.int64)
        probs = info.get("trace_probs")
        mu = np.ones(len(acts), np.float32) if probs is None else np.asarray(probs, np.float32)
        self.buf.traces.append(
            OptionTrace(
                obs=np.asarray(info["trace_obs"], dtype=np.float32),
                actions=acts,
                behaviour_probs=mu,
                end_obs=np.asarray(end_obs, dtype=np.float32),
                reward=reward,
                terminated=bool(te),
            )
        )

    def run(self, until: int | None = None, desc: str = "") -> None:
        """Train until ``until`` steps (default: ``total_steps``), logging and checkpointing."""
        cfg = self.config
        stop = min(cfg.run.total_steps, until if until is not None else cfg.run.total_steps)
        writer = None
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            writer = _tensorboard_writer(self.out_dir, self.step)
        bar = progress(total=stop, desc=desc or f"{cfg.task} seed {cfg.run.seed}")
        bar.update(self.step)
        t0 = time.perf_counter()
        try:
            while self.step < stop:
                before = self.step
                self.collect()
                self.agent.progress = self.step / cfg.run.total_steps
                stats = self.agent.update(self.buf)
                if self.sil is not None:
                    stats.update(self.agent.sil_update(self.sil))
                bar.update(self.step - before)
                if (
                    self.step // cfg.run.log_every > before // cfg.run.log_every
                    or self.step >= cfg.run.total_steps
                ):
                    self._log(stats, writer)
                if (
                    self.out_dir is not None
                    and cfg.run.checkpoint_every > 0
                    and self.step // cfg.run.checkpoint_every > before // cfg.run.checkpoint_every
                ):
                    self.train_seconds += time.perf_counter() - t0
                    t0 = time.perf_counter()
                    if writer is not None:  # a resumed run logs only what comes after this
                        writer.flush()
                    self.save_checkpoint()
        finally:
            self.train_seconds += time.perf_counter() - t0
            bar.close()
            if writer is not None:
                writer.close()
        if self.out_dir is not None:
            self.save_checkpoint()

    def window_stats(self, upto: int | None = None) -> dict[str, float]:
        """The episodes ended in the last ``window`` steps: ``mean_reward`` (undiscounted),
        ``mean_rav`` (R_av), ``success_rate``, ``solved_steps`` (mean primitive length of the
        solved ones) and ``episodes`` (how many; the others are NaN when it is 0)."""
        upto = self.step if upto is None else upto
        lo = upto - self.config.run.window
        recent = []
        for st, r, s, n, rav in reversed(self.episodes):  # in step order: scan the tail
            if st <= lo:
                break
            if st <= upto:
                recent.append((r, rav, s, n))
        rs = np.array(recent, dtype=np.float64).reshape(-1, 4)
        solved = rs[rs[:, 2] > 0, 3]
        nan = float("nan")
        return {
            "mean_reward": float(rs[:, 0].mean()) if len(rs) else nan,
            "mean_rav": float(rs[:, 1].mean()) if len(rs) else nan,
            "success_rate": float(rs[:, 2].mean()) if len(rs) else nan,
            "solved_steps": float(solved.mean()) if len(solved) else nan,
            "episodes": float(len(rs)),
        }

    def window_episodes(self) -> list[dict[str, Any]]:
        """The episodes ended in the last ``window`` steps whose start is known: ``steps``
        (primitive), ``success`` and ``start`` (``envs.starts``), in the order they ended."""
        lo = self.step - self.config.run.window
        out = []
        for i, start in self.window_starts:
            st, _, ok, n, _ = self.episodes[i]
            if st > lo:
                out.append({"steps": n, "success": ok, "start": start})
        return out

    def mean_reward(self, upto: int | None = None) -> tuple[float, float, int]:
        """Mean return and success of the episodes ended in the last ``window`` steps."""
        w = self.window_stats(upto)
        return w["mean_reward"], w["success_rate"], int(w["episodes"])

    def _log(self, stats: dict[str, float], writer: Any) -> None:
        w = self.window_stats()
        row: dict[str, float] = {
            "step": float(self.step),
            "mean_reward": w["mean_reward"],
            "success_rate": w["success_rate"],
            "episodes": w["episodes"],
            "mean_rav": w["mean_rav"],
            "solved_steps": w["solved_steps"],
        }
        row.update({k: float(v) for k, v in stats.items()})
        self.log_rows.append(row)
        if writer is not None:
            for k, v in row.items():
                if k != "step" and np.isfinite(v):
                    writer.add_scalar(k, v, self.step)
        if self.out_dir is not None:
            self._write_csv()

    def _write_csv(self) -> None:
        assert self.out_dir is not None
        keys: list[str] = []
        for row in self.log_rows:
            keys += [k for k in row if k not in keys]
        f = io.StringIO(newline="")
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(self.log_rows)
        # one rename: a kill mid-write leaves the last complete log (rewritten in full on resume)
        ckpt.write_atomic(self.out_dir / LOG_CSV, f.getvalue().encode(), fsync=False)

    # -- checkpoints -----------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything the rest of the run depends on, as plain data (JSON values, numpy arrays
        and torch tensors: :mod:`optlib.adaptation.checkpoint` stores it)."""
        envs = []
        for i, env in enumerate(self.envs):
            if self.smdp is not None:
                envs.append(self.smdp.state_dict(i))
                continue
            inner = env.env.unwrapped
            if not hasattr(inner, "state_dict"):
                raise InvalidInputError(f"the {self.config.env} env cannot be checkpointed")
            envs.append(inner.state_dict())
        steps, returns, successes, lengths, ravs = (
            np.array([e[j] for e in self.episodes], dtype=dt)
            for j, dt in enumerate((np.int64, np.float64, bool, np.int64, np.float64))
        )
        return {
            "versions": versions(),
            "config": self.config.to_dict(),
            "step": self.step,
            "agent": self.agent.state_dict(),
            "rng": ckpt.generator_state(self.rng),
            "torch_rng": torch.get_rng_state(),
            "py_rng": random.getstate(),
            "np_global_rng": np.random.get_state(),
            "envs": envs,
            "options": [ckpt.option_state(o) for o in self.options],
            "obs": self.obs,
            "ep_return": self.ep_return,
            "ep_rav": self.ep_rav,
            "ep_len": self.ep_len,
            # one array per field (a long run ends many thousands of episodes)
            "episodes": {
                "step": steps,
                "return": returns,
                "success": successes,
                "length": lengths,
                "rav": ravs,
            },
            "log_rows": self.log_rows,
            "choice_counts": self.choice_counts,
            "train_seconds": self.train_seconds,
            "noop": None if self.noop is None else self.noop.state_dict(),
            "sil": None if self.sil is None else self.sil.state_dict(),
            "env_starts": getattr(self.collector.envs, "starts", None),
            "window_starts": [[i, start] for i, start in self.window_starts],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict` (this trainer made with the state's config)."""
        self.agent.load_state_dict(state["agent"])
        ckpt.set_generator_state(self.rng, state["rng"])
        torch.set_rng_state(state["torch_rng"])
        random.setstate(state["py_rng"])
        np.random.set_state(state["np_global_rng"])
        if len(state["envs"]) != len(self.envs) or len(state["options"]) != len(self.options):
            raise InvalidInputError("the checkpoint's envs or options do not match its config")
        for i, (env, env_state) in enumerate(zip(self.envs, state["envs"], strict=True)):
            if self.smdp is not None:
                self.smdp.load_state_dict(i, env_state)
            else:
                env.env.unwrapped.load_state_dict(env_state)
        for option, option_state in zip(self.options, state["options"], strict=True):
            ckpt.load_option_state(option, option_state)
        self.obs = state["obs"]
        self.ep_return, self.ep_len = state["ep_return"], state["ep_len"]
        self.ep_rav = state["ep_rav"]
        ep = state["episodes"]
        self.episodes = [
            (int(st), float(r), bool(ok), int(n), float(rav))
            for st, r, ok, n, rav in zip(
                ep["step"].tolist(),
                ep["return"].tolist(),
                ep["success"].tolist(),
                ep["length"].tolist(),
                ep["rav"].tolist(),
                strict=True,
            )
        ]
        self.log_rows = state["log_rows"]
        self.choice_counts = state["choice_counts"]
        self.train_seconds = state["train_seconds"]
        if self.noop is not None and state.get("noop") is not None:
            self.noop.load_state_dict(state["noop"])
        elif self.noop is not None and state.get("noop_last") is not None:  # older checkpoints
            self.noop.last = state["noop_last"]
        if self.sil is not None and state["sil"] is not None:
            self.sil.load_state_dict(state["sil"])
        envs = self.collector.envs
        if isinstance(envs, SingleEnvs | BatchedSMDPEnvs):  # older checkpoints: not recorded
            envs.starts = state.get("env_starts") or [None] * len(self.envs)
        self.window_starts = deque((int(i), start) for i, start in state.get("window_starts", []))
        self.step = state["step"]

    def save_checkpoint(self, path: str | Path | None = None) -> Path | None:
        """Write :meth:`state_dict` atomically to ``path`` (default: ``out_dir``'s
        checkpoint); None if batched."""
        if self.vec is not None:
            return None  # the batched env's state is not checkpointed (see Trainer's batched)
        if path is None:
            if self.out_dir is None:
                raise InvalidInputError("no checkpoint path and no out_dir")
            path = self.out_dir / CHECKPOINT
        return ckpt.write_checkpoint(path, self.state_dict())

    @classmethod
    def resume(cls, path: str | Path, out_dir: str | Path | None = None) -> Trainer:
        """A trainer that continues from a checkpoint exactly where it stopped."""
        path = Path(path)
        if not path.exists():
            raise NotFoundError(f"no checkpoint at {path}")
        state = ckpt.read_checkpoint(path)
        if not isinstance(state, dict) or "config" not in state:
            raise InvalidInputError(f"checkpoint {path} holds no training state")
        config = AgentConfig.from_dict(state["config"])
        self = cls(config, out_dir if out_dir is not None else path.parent)
        self.load_state_dict(state)
        self.resumed_from = self.step
        self.checkpoint_versions = state["versions"]
        return self

    # -- evaluation ------------------------------------------------------------------------
    def evaluate(
        self, episodes: int | None = None
    ) -> tuple[dict[str, float], dict[str, np.ndarray]]:
        """The trained agent on fresh envs, with its base segments
        (:func:`optlib.adaptation.evaluation.evaluate`)."""
        return evaluate(self, episodes)

    # -- results ---------------------------------------------------------------------------
    def result(self, evaluate: bool = True) -> TrainResult:
        """Final metrics (+ evaluation and the base network's artifacts)."""
        cfg = self.config
        w = self.window_stats()
        final = w["mean_reward"]
        metrics: dict[str, Any] = {
            "steps": self.step,
            "final_mean_reward": final,
            "final_rav": w["mean_rav"],
            "final_success_rate": w["success_rate"],
            "final_solved_steps": w["solved_steps"],
            "final_episodes": int(w["episodes"]),
            "steps_to_90pct": steps_to_fraction(self.log_rows, final, 0.9),
            "train_seconds": self.train_seconds,
            "steps_per_second": self.step / self.train_seconds if self.train_seconds else None,
            "choice_counts": {
                name: int(c)
                for name, c in zip(
                    [*cfg.options, *(["base"] if cfg.base else [])], self.choice_counts, strict=True
                )
            },
            "versions": versions(),
        }
        if self.resumed_from is not None:
            metrics["resumed_from_step"] = self.resumed_from
        artifacts: dict[str, dict[str, np.ndarray]] = {}
        if evaluate and cfg.run.eval_episodes > 0:
            ev, segments = self.evaluate()
            metrics.update(ev)
            if cfg.base:
                artifacts["base_segments"] = segments
        config = cfg.to_dict()
        if self.agent.base_actor is not None:
            assert self.agent.base_critic is not None
            artifacts["base_actor"] = numpy_state_dict(self.agent.base_actor)
            artifacts["base_critic"] = numpy_state_dict(self.agent.base_critic)
            config["architecture"] = {
                "base_actor": self.agent.base_actor.architecture(),  # type: ignore[operator]
                "base_critic": self.agent.base_critic.architecture(),  # type: ignore[operator]
                "obs_dim": self.obs_dim,
                "n_actions": self.n_primitive,
            }
        return TrainResult(
            config=config,
            metrics=metrics,
            curve=list(self.log_rows),
            artifacts=artifacts,
            window=self.window_episodes(),
        )


def train(
    config: AgentConfig,
    out_dir: str | Path | None = None,
    resume: bool = False,
    experience: int = 0,
) -> TrainResult:
    """Train one seed (continuing ``out_dir``'s checkpoint when ``resume``) and evaluate it;
    ``out_dir`` is held by this run throughout (``core.locks.folder_lock``: another process
    given the same folder is refused, never interleaved with it). ``experience``: then record
    that many of the trained agent's own episodes (``adaptation.experience``, the result's
    ``experience`` artifact: what annexation learns a new option from)."""
    with folder_lock(out_dir):
        return _train(config, out_dir, resume, experience)


def _differences(there: dict[str, Any], here: dict[str, Any], stem: str = "") -> list[str]:
    """``"field: A there, B here"`` for every (dotted) field where two configs differ."""
    out = []
    for key in sorted(set(there) | set(here)):
        a, b = there.get(key), here.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{stem}{key}.")
        elif a != b:
            out.append(f"{stem}{key}: {a!r} there, {b!r} here")
    return out


def _train(
    config: AgentConfig, out_dir: str | Path | None, resume: bool, experience: int
) -> TrainResult:
    path = Path(out_dir) / CHECKPOINT if out_dir is not None else None
    if resume and path is not None and not path.exists():
        legacy = path.with_name(ckpt.LEGACY_CHECKPOINT)
        if legacy.exists():  # refused rather than silently starting afresh beside it
            raise ckpt.legacy_refusal(legacy)
    if resume and path is not None and path.exists():
        trainer = Trainer.resume(path, out_dir)
        there = trainer.config.to_dict()
        here = {**config.to_dict(), "base_missing_last": trainer.config.base_missing_last}
        if there != here:
            differ = _differences(there, here)
            raise InvalidInputError(
                f"checkpoint {path} was made with another config ({'; '.join(differ[:3])}"
                f"{f'; {len(differ) - 3} more' if len(differ) > 3 else ''}); resume with that "
                "config, or start afresh in another --out"
            )
    else:
        trainer = Trainer(config, out_dir)
    trainer.run()
    result = trainer.result()
    if experience > 0:
        from optlib.adaptation.experience import ARTIFACT, record_experience

        result.artifacts[ARTIFACT] = record_experience(trainer, experience).to_arrays()
    return result
