"""Distilling a base actor into one that reads an abstracted observation.

Adaptation trains the base network on the raw observation. An option packaged with an
abstraction (the Kitchen's held-object one) must act on what the abstraction leaves, so annex
trains a *student* of the same architecture on the abstracted observation to match the base
actor's (the *teacher's*) action distribution on the raw one, on the states the teacher visits
from the sampled start states plus the recorded segment ends (Hinton et al.'s distillation with
a KL loss; DAgger-style: a second round labels the states the student itself visits).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from optlib.adaptation.conditions import Condition
from optlib.adaptation.neural_option import Abstraction, NeuralOption


def _visit(env: str, task: str, starts: Sequence[Any], player: NeuralOption, cap: int) -> list:
    """Raw observations along ``player``'s runs from every start state."""
    from optlib.envs.catalog import family
    from optlib.envs.smdp import SMDPEnv

    api = family(env)
    seen = []
    for s in starts:
        inner = api.make_env(task)
        smdp = SMDPEnv(inner, [], mode="primitive", base=True)
        smdp.reset(seed=s.seed)
        u = inner.unwrapped
        u.restore(s.snapshot)
        for _ in range(cap):
            seen.append(np.array(u.state.obs, np.float32))
            _, _, te, tr, _ = smdp.step(player.policy(u.state))
            if te or tr:
                break
    return seen


def distill(
    teacher: Mapping[str, np.ndarray],
    abstraction: Abstraction,
    *,
    env: str,
    task: str,
    starts: Sequence[Any],
    extra_obs: np.ndarray | None = None,
    cap: int = 30,
    epochs: int = 150,
    seed: int = 0,
) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """A student actor over ``abstraction(obs)`` that acts like ``teacher`` over ``obs``.

    Returns its numpy state dict (same keys and shapes as the teacher's) and fit figures:
    samples, final KL and the share of states where both pick the same most likely action.
    """
    import torch

    from optlib.adaptation.networks import actor, numpy_state_dict

    t_opt = NeuralOption(
        "teacher", teacher, initiation=Condition([]), termination=Condition([]), seed=seed
    )
    in_dim, n_act = t_opt.in_dim, t_opt.n_actions
    hidden = int(t_opt.layers[0][0].shape[0])
    torch.manual_seed(seed)
    student = actor(in_dim, n_act, hidden)

    def fit(raw: np.ndarray, rounds: int) -> float:
        x = torch.from_numpy(abstraction(raw).astype(np.float32))
        target = torch.from_numpy(t_opt.probs(raw).astype(np.float32))
        opt = torch.optim.Adam(student.parameters(), lr=2e-3)
        loss = torch.zeros(())
        for _ in range(rounds):
            logp = torch.log_softmax(student(x), -1)
            loss = torch.nn.functional.kl_div(logp, target, reduction="batchmean")
            opt.zero_grad()
            loss.backward()
            opt.step()
        return float(loss.item())

    raw = _visit(env, task, starts, t_opt, cap)
    if extra_obs is not None and len(extra_obs):
        raw += list(np.asarray(extra_obs, np.float32))
    data = np.stack(raw)
    fit(data, epochs)
    # DAgger round: where does the student go? Label those states with the teacher too.
    s_opt = NeuralOption(
        "student",
        numpy_state_dict(student),
        initiation=Condition([]),
        termination=Condition([]),
        abstraction=abstraction,
        seed=seed,
    )
    data = np.concatenate([data, np.stack(_visit(env, task, starts, s_opt, cap))])
    kl = fit(data, epochs)
    with torch.no_grad():
        agree = (
            (student(torch.from_numpy(abstraction(data).astype(np.float32))).argmax(-1).numpy())
            == t_opt.probs(data).argmax(-1)
        ).mean()
    return numpy_state_dict(student), {
        "samples": int(len(data)),
        "kl": kl,
        "argmax_agreement": float(agree),
    }
