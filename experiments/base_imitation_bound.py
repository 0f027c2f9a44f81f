"""Diagnostic: can the base network's own architecture, on its own observation, walk 1.15x the
shortest path at all? (An oracle bound: it reads the exhaustive search, never the learner.)

Table 2's base rows walk 1.4-1.6x the shortest path (docs/experiments.md, "Where the steps go"),
and their greedy policy 1.2x with 4-20 % of the worlds lost to cycles. That was read as the limit
of a memoryless policy over an aliased observation. This tests the reading directly: the same
network as the default agent's base (``networks.actor`` made symmetric over CraftWorld's 8
views, 2,091 x 64 x 64 x 5) is trained by supervised learning to take the search's optimal
actions, with DAgger (Ross et al. 2011): the states it is taught on are the ones its own
policy reaches. Each state's label is every action after which the search's shortest path is
one step shorter (no unneeded pick-up). Then it plays plank [wood] + base as the Table 2 agents
do: ``get_wood`` teleported first, then the network, under the default agent's masks (no-op,
move-back, revisit over the last 8 cells), on the fixed worlds of Table 2's optimum columns
(seeds 123456..), sampling and greedily. Each figure is the solved episodes' mean primitive
steps over the mean shortest of the same worlds, beside the success rate.

If the network reaches 1.15x, the observation and the memoryless network allow the target and
what is missing is learning it from reward in 200k steps; if not, the network cannot represent
it on this observation.

With ``bridge`` as TASK it plays bridge [wood, workshop2] + base instead: ``get_wood`` first,
then the network until ``use_workshop2`` is available (wood and iron held), which then
teleports, as every bridge agent of Table 2 hands the last leg over. Each episode also reports
R_av's sum (the thesis's accounting: each decision's reward discounted over its own length),
the Table 2 figure whose bridge row misses 0.95: what a base network taught the fastest paths
earns under it.

With ``facing`` the network also reads the agent's facing (one-hot, turned with the views),
which the observation leaves out: what the aliasing costs when that is known. With
``factored`` its first layer is the agent's ``base_factored`` one (``networks.FactoredLinear``,
width 16): a kind embedding shared by every cell, so that what is learnt at one position holds
at all of them.

Usage: python experiments/base_imitation_bound.py WORLDS ITERATIONS EVAL_WORLDS [SEED]
[plain|facing|factored] [plank|bridge]
(docs/experiments.md: 600 8 200 0, with ``BC_UPDATES=3000``; ``BC_HIDDEN`` sets the width, 64
as the default agent's). Prints JSON.
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np
import torch

from optlib.adaptation.experiments import OPTIMUM_SEED
from optlib.adaptation.networks import SymmetricMLP, actor, factor, symmetric
from optlib.adaptation.noop import RepeatedNoop
from optlib.adaptation.paired_shortest import shortest_of_starts
from optlib.envs.catalog import family, move_offsets, obs_slots, reverse_moves, symmetries
from optlib.envs.craftworld.shortest import shortest_steps
from optlib.envs.craftworld.world import N_ACTIONS
from optlib.envs.smdp import SMDPEnv

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from steps_excess import ratio  # noqa: E402  (the sibling script's steps-over-shortest)

TASKS = {"plank": ["get_wood"], "bridge": ["get_wood", "use_workshop2"]}
"""Each task's options as its Table 2 base row has them: the first opens every episode, the
others take over where they are available (the last leg)."""
TRAIN_SEED = 2_000_000  # worlds apart from the evaluation's (123456..)
UPDATES = int(os.environ.get("BC_UPDATES", 1_000))  # minibatches per iteration
HIDDEN = int(os.environ.get("BC_HIDDEN", 64))  # the default agent's width


def optimal_actions(world, max_steps: int) -> np.ndarray | None:
    """``[5]`` bool: the actions after which the shortest path is one step shorter (None: the
    goal cannot be reached in time)."""
    best = shortest_steps(world.copy(), max_steps)
    if best is None:
        return None
    out = np.zeros(N_ACTIONS, dtype=bool)
    for a in range(N_ACTIONS):
        w = world.copy()
        if w.apply(a) < 0:  # an unneeded pick-up
            continue
        out[a] = shortest_steps(w, max_steps) == best
    return out


class Player:
    """A base row of Table 2: its first option teleported first, then one policy under the
    masks, until a later option is available, which then runs (bridge's ``use_workshop2``)."""

    def __init__(self, task: str = "plank") -> None:
        api = family("craftworld")
        self.task = task
        self.raw = api.make_env(task)
        self.options = [api.make_option(name) for name in TASKS[task]]
        self.smdp = SMDPEnv(self.raw, self.options, mode="teleport", base=True)
        self.rules = RepeatedNoop(
            1,
            N_ACTIONS,
            noop=True,
            back=reverse_moves("craftworld"),
            offsets=move_offsets("craftworld"),
            revisit=8,
        )

    facing = False
    """Append the agent's facing to the observation (the ``facing`` variant)."""

    def observe(self, obs: np.ndarray) -> np.ndarray:
        if not self.facing:
            return obs
        out = np.zeros(len(obs) + 4, dtype=obs.dtype)
        out[: len(obs)] = obs
        out[len(obs) + self.raw.unwrapped.state.facing] = 1
        return out

    def play(self, seed: int, policy, label: bool = False) -> dict:
        """One episode; ``policy(obs, mask) -> action``. With ``label`` the base part's
        observations and their optimal actions come back too."""
        self.smdp.reset(seed=seed)
        obs, rav, term, trunc, info = self.smdp.step(0)
        obs = self.observe(obs)
        steps = int(info["duration"])
        rules = self.rules.fresh(1)
        xs, ys = [], []
        k = len(self.options)
        while not (term or trunc):
            world = self.raw.unwrapped.state
            later = [i for i in range(1, k) if self.options[i].available(world)]
            if later:  # the last leg, handed over as soon as it can be
                obs, r, term, trunc, info = self.smdp.step(later[0])
                obs = self.observe(obs)
                rav += r
                steps += int(info["duration"])
                rules = self.rules.fresh(1)
                continue
            if label:
                best = optimal_actions(world, self.raw.max_steps)
                if best is not None and best.any():
                    xs.append(obs.copy())
                    ys.append(best)
            a = int(policy(obs, rules.masks()[0]))
            nxt, r, term, trunc, _ = self.smdp.step(k + a)
            nxt = self.observe(nxt)
            rules.update(np.array([a]), obs[None], nxt[None], np.array([term or trunc]))
            obs = nxt
            rav += r
            steps += 1
        return {
            "seed": seed,
            "steps": steps,
            "success": bool(self.raw.unwrapped.state.goal_reached),
            "rav": float(rav),
            "x": xs,
            "y": ys,
        }


def expert(player: Player, rng: np.random.Generator):
    """A random optimal action (the first iteration's teacher), masks permitting."""

    def act(obs: np.ndarray, mask: np.ndarray) -> int:
        best = optimal_actions(player.raw.unwrapped.state, player.raw.max_steps)
        allowed = mask if best is None or not (best & mask).any() else best & mask
        return int(rng.choice(np.flatnonzero(allowed)))

    return act


def learner(net, rng: np.random.Generator, greedy: bool):
    def act(obs: np.ndarray, mask: np.ndarray) -> int:
        with torch.no_grad():
            logits = net(torch.as_tensor(obs[None], dtype=torch.float32))[0].numpy()
        logits = np.where(mask, logits.astype(np.float64), -np.inf)
        if greedy:
            return int(np.argmax(logits))
        p = np.exp(logits - logits.max())
        return int(rng.choice(N_ACTIONS, p=p / p.sum()))

    return act


def network(n_obs: int, facing: bool) -> SymmetricMLP:
    """The default agent's base actor; with ``facing`` 4 more inputs, which each view permutes
    as it permutes the moves (a view's facing j is the original facing its action j stands for)."""
    if not facing:
        return symmetric(actor(n_obs, N_ACTIONS, HIDDEN), "craftworld", True)
    obs_perms, act_perms = symmetries("craftworld")
    inv = np.argsort(act_perms, axis=1)[:, :4]
    perms = np.concatenate([obs_perms, n_obs + inv], axis=1)
    net = SymmetricMLP(n_obs + 4, N_ACTIONS, HIDDEN, 0.01, "craftworld", perms, act_perms)
    net.load_state_dict(actor(n_obs + 4, N_ACTIONS, HIDDEN).state_dict())
    return net


def fit(net, x: np.ndarray, y: np.ndarray, updates: int, rng: np.random.Generator) -> float:
    """Maximise the probability of the optimal set, ``log sum_{a optimal} pi(a|s)``, over
    ``updates`` minibatches of 256 (Adam); returns the last minibatch's loss."""
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    xt, yt = torch.as_tensor(x, dtype=torch.float32), torch.as_tensor(y)
    loss = 0.0
    for _ in range(updates):
        idx = torch.as_tensor(rng.integers(0, len(x), size=256))
        logp = torch.log_softmax(net(xt[idx]), dim=-1)
        batch = -torch.logsumexp(logp.masked_fill(~yt[idx], -torch.inf), dim=-1).mean()
        opt.zero_grad()
        batch.backward()
        opt.step()
        loss = batch.item()
    return loss


def aliased_share(xs: list[np.ndarray], ys: list[np.ndarray]) -> float:
    """The share of the labelled states whose observation is shared with a state that has no
    optimal action in common with it (no policy of the observation takes both optimally)."""
    common: dict[bytes, np.ndarray] = {}
    keys = [x.tobytes() for x in xs]
    for k, y in zip(keys, ys, strict=True):
        common[k] = common.get(k, np.ones_like(y)) & y
    return float(np.mean([not common[k].any() for k in keys]))


def main() -> None:
    worlds, iterations, n_eval = (int(v) for v in sys.argv[1:4])
    seed = int(sys.argv[4]) if len(sys.argv) > 4 else 0
    t0 = time.perf_counter()
    torch.set_num_threads(1)  # one core per run: two runs side by side on two cores
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    variant = sys.argv[5] if len(sys.argv) > 5 else "plain"
    task = sys.argv[6] if len(sys.argv) > 6 else "plank"
    player = Player(task)
    player.facing = variant == "facing"
    net = network(player.raw.observation_space.shape[0], player.facing)
    if variant == "factored":  # the agent's own layer (``base_factored``, width 16)
        net = factor(net, *obs_slots("craftworld"), 16)
    xs: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    history = []
    for it in range(iterations):
        teacher = expert(player, rng) if it == 0 else learner(net, rng, greedy=False)
        base = TRAIN_SEED + it * worlds
        for s in range(base, base + worlds):
            ep = player.play(s, teacher, label=True)
            xs += ep["x"]
            ys += ep["y"]
        loss = fit(net, np.asarray(xs), np.asarray(ys), updates=UPDATES, rng=rng)
        history.append({"iteration": it, "states": len(xs), "loss": loss})
        print(json.dumps(history[-1]), file=sys.stderr)
    evals = [OPTIMUM_SEED + k for k in range(n_eval)]
    shortest = dict(
        zip(
            evals, shortest_of_starts("craftworld", task, [{"seed": s} for s in evals]), strict=True
        )
    )
    played = {
        name: [player.play(s, policy) for s in evals]
        for name, policy in (
            ("sampled", learner(net, rng, False)),
            ("greedy", learner(net, rng, True)),
            ("teacher", expert(player, rng)),
        )
    }
    report = {
        "task": task,
        "variant": variant,
        "facing": player.facing,
        "hidden": HIDDEN,
        "updates_per_iteration": UPDATES,
        "options": TASKS[task],
        "worlds_per_iteration": worlds,
        "iterations": history,
        "aliased_share": aliased_share(xs, ys),
        "eval_worlds": n_eval,
        **{
            name: {**ratio(eps, shortest), "rav": float(np.mean([e["rav"] for e in eps]))}
            for name, eps in played.items()
        },
        "seconds": time.perf_counter() - t0,
    }
    print(json.dumps(report))


if __name__ == "__main__":
    main()
