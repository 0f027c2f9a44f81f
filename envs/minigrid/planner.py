"""The MiniGrid family's planner: the option sequences that solve a level's instance.

It reads the mission from the level's verifier (which objects it names), proposes the
sequences BabyAI's subgoals compose into (fetch the key and unlock the door in front of the
target, move a ball that blocks that door, drop what is held before a pick-up), and keeps the
ones that solve *this* instance: each is played in teleport mode on a snapshot of the env, which
is then restored. Shortest first.
"""

from __future__ import annotations

from typing import Any

from minigrid.envs.babyai.core.verifier import GoToInstr, OpenInstr, PickupInstr, PutNextInstr

from optlib.envs.minigrid.env import DIR_VEC, BabyAIEnv, MiniGridState
from optlib.envs.minigrid.options import make_option

MAX_PLANS = 2
"""Verified plans returned per instance (the shortest first)."""


def _env_of(state: Any) -> BabyAIEnv:
    if isinstance(state, MiniGridState):
        return state.env
    inner = getattr(state, "unwrapped", state)
    if isinstance(inner, BabyAIEnv):
        return inner
    raise TypeError(f"expected a minigrid state or env, got {type(state).__name__}")


def _name(verb: str, obj: Any) -> str:
    return f"open_{obj.color}_door" if verb == "open" else f"{verb}_{obj.color}_{obj.type}"


def _by_distance(env: BabyAIEnv, objs: list[Any]) -> list[Any]:
    x, y, _ = env.pose
    return sorted(objs, key=lambda o: abs(o.cur_pos[0] - x) + abs(o.cur_pos[1] - y))


def _unlock_chains(env: BabyAIEnv) -> list[list[str]]:
    """Ways to open a locked door first: fetch its key (moving a ball that blocks the door
    first), open it, drop the key."""
    g = env.level.grid
    objs = env.objects()
    chains: list[list[str]] = []
    for (t, color), poss in objs.items():
        if t != "door" or not objs.get(("key", color)):
            continue
        for p in poss:
            door = g.get(*p)
            if not door.is_locked:
                continue
            unlock = [f"pick_up_{color}_key", f"open_{color}_door", "drop"]
            chains.append(unlock)
            for a, b in DIR_VEC:
                x, y = p[0] + a, p[1] + b
                v = g.get(x, y) if 0 <= x < g.width and 0 <= y < g.height else None
                if v is not None and v.type in ("ball", "box", "key"):
                    chains.append([f"pick_up_{v.color}_{v.type}", "drop", *unlock])
    return chains


def candidates(env: BabyAIEnv) -> list[list[str]]:
    """Option sequences that may solve the instance (unverified), in order of preference."""
    lv = env.level
    instr = lv.instrs
    prefix = ["drop"] if lv.carrying is not None else []
    out: list[list[str]] = []
    if isinstance(instr, GoToInstr):
        out = [[_name("go_to", o)] for o in _by_distance(env, instr.desc.obj_set)]
    elif isinstance(instr, PickupInstr):
        for o in _by_distance(env, instr.desc.obj_set):
            step = [_name("pick_up", o)]
            out.append([*prefix, *step])
            out += [[*prefix, *c, *step] for c in _unlock_chains(env)]
    elif isinstance(instr, OpenInstr):
        for d in _by_distance(env, instr.desc.obj_set):
            step = [_name("open", d)]
            held = lv.carrying
            if d.is_locked and not (
                held is not None and held.type == "key" and held.color == d.color
            ):
                key = [f"pick_up_{d.color}_key"]
                out.append([*prefix, *key, *step])
                for c in _unlock_chains(env):
                    if c[-3:] == [*key, step[0], "drop"] and len(c) > 3:
                        out.append([*prefix, *c[:-2], step[0]])
            else:
                out.append(step)
    elif isinstance(instr, PutNextInstr):
        for a in _by_distance(env, instr.desc_move.obj_set):
            for b in _by_distance(env, instr.desc_fixed.obj_set):
                out.append([*prefix, _name("pick_up", a), _name("put_next_to", b)])
    seen: set[tuple[str, ...]] = set()
    unique = []
    for seq in out:
        if tuple(seq) not in seen:
            seen.add(tuple(seq))
            unique.append(seq)
    return unique


def solves(env: BabyAIEnv, seq: list[str]) -> bool:
    """Whether teleporting through ``seq`` from the env's current moment completes the mission
    (the env is put back as it was)."""
    snap = env.snapshot()
    try:
        for name in seq:
            out = env.teleport(make_option(name))
            if out.terminated:
                return bool(out.info.get("success"))
            if out.truncated:
                return False
        return False
    finally:
        env.restore(snap)


def plan(task: str, state: Any) -> list[list[str]]:
    """Option sequences that solve ``task`` from ``state`` (a state or an env), shortest first
    (at most :data:`MAX_PLANS`; empty if none of the candidates solves this instance)."""
    env = _env_of(state)
    found: list[list[str]] = []
    for seq in sorted(candidates(env), key=len):
        if found and len(seq) > len(found[0]) + 2:
            break
        if solves(env, seq):
            found.append(seq)
            if len(found) >= MAX_PLANS:
                break
    return found
