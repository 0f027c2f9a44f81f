"""The base network's action masks (a repeated no-op, the move back): which action they block,
and that training and annexed options use them."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from optlib.adaptation.config import for_env
from optlib.adaptation.noop import RepeatedNoop, mask_probs
from optlib.adaptation.trainer import Trainer
from optlib.core.errors import InvalidInputError
from optlib.envs.craftworld import api
from optlib.envs.craftworld.world import DX, DY, USE


def test_blocks_only_an_action_that_left_the_observation_unchanged():
    noop = RepeatedNoop(4, 5)
    before = np.zeros((4, 3))
    after = before.copy()
    after[1, 0] = 1.0  # env 1's action changed the observation
    noop.update(np.array([2, 2, -1, 4]), before, after, np.array([False, False, False, True]))
    # env 0: blocked 2; env 1: moved; env 2: an option ran; env 3: its episode ended
    assert noop.last.tolist() == [2, -1, -1, -1]
    m = noop.masks()
    assert m[0].tolist() == [True, True, False, True, True] and m[1:].all()


def test_mask_probs_renormalises():
    p = np.array([0.5, 0.25, 0.25])
    np.testing.assert_allclose(mask_probs(p, 0), [0.0, 0.5, 0.5])
    assert mask_probs(p, -1) is p
    np.testing.assert_allclose(mask_probs(np.array([1.0, 0.0]), 0), [1.0, 0.0])  # nothing left


def _rollouts(**masks):
    """Eight rollouts of plank [get_wood] + base (4 envs) under ``masks``: each trainer and
    buffer, yielded before the update that learns from it."""
    cfg = for_env(
        "craftworld",
        task="plank",
        options=["get_wood"],
        total_steps=400,
        num_envs=4,
        eval_episodes=0,
        **masks,
    )
    trainer = Trainer(cfg)
    for _ in range(8):
        trainer.collect()
        yield trainer, trainer.buf
        trainer.agent.update(trainer.buf)


def test_training_never_repeats_a_no_op_and_learns_from_the_masked_policy():
    repeats = 0
    for trainer, buf in _rollouts(mask_repeated_noop=True):
        base = buf.choices == trainer.agent.base_index
        # a masked action is never played
        played = buf.base_actions[base]
        assert buf.base_masks[base][np.arange(len(played)), played].all()
        repeats += int((~buf.base_masks).any(-1).sum())
    assert repeats > 0  # the situation occurs (blocked moves, USE on nothing)


BACK = api.reverse_moves()


def test_the_move_back_undoes_every_move():
    for a, back in enumerate(BACK[:USE]):
        assert (DY[a] + DY[back], DX[a] + DX[back]) == (0, 0)
    assert BACK[USE] == -1


def test_backtrack_blocks_the_move_back_after_a_move_that_changed_the_observation():
    before = np.zeros((5, 3))
    after = before.copy()
    after[[0, 2, 4], 0] = 1.0  # envs 0, 2 and 4 changed the observation
    actions = np.array([0, 0, 4, -1, 3])
    ended = np.array([False, False, False, False, True])
    both = RepeatedNoop(5, 5, back=BACK)
    both.update(actions, before, after, ended)
    # env 0 moved DOWN: UP is blocked; env 1 bumped: its no-op is; env 2 picked something up;
    # env 3 ran an option; env 4's episode ended
    assert both.last.tolist() == [1, 0, -1, -1, -1]
    alone = RepeatedNoop(5, 5, noop=False, back=BACK)
    alone.update(actions, before, after, ended)
    assert alone.last.tolist() == [1, -1, -1, -1, -1]


def test_training_with_backtrack_never_steps_straight_back():
    backs = 0
    for _, buf in _rollouts(mask_backtrack=True):
        for t in range(buf.T - 1):
            for i in range(buf.N):
                a, nxt = buf.base_actions[t, i], buf.base_actions[t + 1, i]
                moved = not np.array_equal(buf.obs[t, i], buf.next_obs[t, i])
                if a >= 0 and nxt >= 0 and moved and not buf.episode_ends[t, i]:
                    assert nxt != BACK[a] or BACK[a] < 0
                    backs += int(BACK[a] >= 0)
    assert backs > 0  # the situation occurs


def test_the_kitchen_has_no_moves_to_take_back():
    cfg = for_env("kitchen", task="put_egg_on_countertop-v000", options=["pickup_egg"])
    with pytest.raises(InvalidInputError, match="has no moves"):
        Trainer(cfg.replace(mask_backtrack=True))


def _walker(**rules):
    """A 4-input annexed option that always starts and stops when input 3 is set, with the
    masking ``rules`` it was trained under (NeuralOption's keywords)."""
    from optlib.adaptation.conditions import Condition
    from optlib.adaptation.networks import actor, numpy_state_dict
    from optlib.adaptation.neural_option import NeuralOption

    torch.manual_seed(0)
    always = Condition.from_spec({"type": "conjunction", "literals": []})
    off = Condition.from_spec({"type": "conjunction", "literals": [{"dim": 3, "value": 1}]})
    return NeuralOption(
        "walk", numpy_state_dict(actor(4, 5)), initiation=always, termination=off, **rules
    )


def test_an_annexed_option_keeps_the_rule():
    opt = _walker(back_moves=BACK.tolist())
    here, there = SimpleNamespace(obs=np.zeros(4)), SimpleNamespace(obs=np.eye(4)[0])
    a = opt.policy(here)
    p = opt.action_probs(there, 5)  # the observation changed: the way back is closed
    if BACK[a] >= 0:
        assert p[BACK[a]] == 0.0 and p.sum() == pytest.approx(1.0)
    opt._last = (np.zeros(4), 2)  # LEFT changed nothing: without the no-op rule nothing is closed
    assert (opt.action_probs(here, 5) > 0).all()
    opt.policy(here)
    assert opt.can_start(there)  # a new run starts with no move to take back
    assert (opt.action_probs(there, 5) > 0).all()


OFFSETS = api.move_offsets()
DOWN, UP, LEFT, RIGHT = 0, 1, 2, 3


def _walk(noop: RepeatedNoop, moves: list[tuple[int, bool]]) -> None:
    """Env 0 plays ``(action, changed the observation)`` in turn."""
    for a, changed in moves:
        before, after = np.zeros((1, 2)), np.zeros((1, 2))
        after[0, 0] = float(changed)
        noop.update(np.array([a]), before, after, np.array([False]))


def test_the_move_offsets_are_the_moves():
    for a in range(USE):
        assert tuple(OFFSETS[a]) == (DY[a], DX[a])
    assert tuple(OFFSETS[USE]) == (0, 0)


def test_revisit_blocks_the_moves_into_the_recent_cells_of_the_run():
    # (0,0) -DOWN-> (1,0) -RIGHT-> (1,1) -UP-> (0,1): LEFT would re-enter the start cell
    far = RepeatedNoop(1, 5, noop=False, offsets=OFFSETS, revisit=8)
    _walk(far, [(DOWN, True), (RIGHT, True), (UP, True)])
    assert far.masks()[0].tolist() == [False, True, False, True, True]  # DOWN, LEFT closed
    near = RepeatedNoop(1, 5, noop=False, offsets=OFFSETS, revisit=1)
    _walk(near, [(DOWN, True), (RIGHT, True), (UP, True)])
    assert near.masks()[0].tolist() == [False, True, True, True, True]  # the move back only
    # a bump and a USE move nobody; an option ends the run, and with it the trail
    _walk(far, [(UP, False), (USE, True)])
    assert far.trail[0] == [(0, 0), (1, 0), (1, 1), (0, 1)]
    _walk(far, [(-1, True)])
    assert far.trail[0] == [(0, 0)] and far.masks()[0].all()


def test_revisit_is_lifted_in_a_dead_end_until_a_new_cell():
    noop = RepeatedNoop(1, 5, noop=False, offsets=OFFSETS, revisit=8)
    _walk(noop, [(DOWN, True), (DOWN, False), (LEFT, False)])  # (1,0): walls below and left
    assert noop.masks()[0].tolist() == [True, False, True, True, True]  # RIGHT still unknown
    _walk(noop, [(RIGHT, False)])  # a wall too: every move is ruled out
    assert noop.masks()[0].all() and noop.lifted[0]
    _walk(noop, [(UP, True)])  # back onto the start cell: still lifted
    assert noop.lifted[0] and noop.masks()[0].all()
    _walk(noop, [(RIGHT, True)])  # a new cell: the rule is back
    assert not noop.lifted[0]
    assert noop.masks()[0].tolist() == [True, True, False, True, True]


def test_revisit_memory_round_trips_and_copies_fresh():
    noop = RepeatedNoop(1, 5, offsets=OFFSETS, revisit=8)
    _walk(noop, [(DOWN, True), (RIGHT, True), (UP, False)])
    again = RepeatedNoop(1, 5, offsets=OFFSETS, revisit=8)
    again.load_state_dict(noop.state_dict())
    assert again.trail == noop.trail and again.bumped == noop.bumped
    assert (again.masks() == noop.masks()).all()
    blank = noop.fresh(3)
    assert blank.revisit == 8 and blank.trail == [[(0, 0)]] * 3 and blank.masks().all()


def test_training_with_revisit_plays_only_unmasked_actions():
    closed = 0
    for trainer, buf in _rollouts(mask_revisit=8):
        assert trainer.noop.revisit == 8
        base = buf.choices == trainer.agent.base_index
        played = buf.base_actions[base]
        assert buf.base_masks[base][np.arange(len(played)), played].all()
        closed += int((~buf.base_masks[base]).sum())
    assert closed > 0  # the situation occurs


def test_the_kitchen_has_no_cells_to_revisit():
    cfg = for_env("kitchen", task="put_egg_on_countertop-v000", options=["pickup_egg"])
    with pytest.raises(InvalidInputError, match="has no moves"):
        Trainer(cfg.replace(mask_revisit=4))
    with pytest.raises(InvalidInputError, match="has no moves"):
        Trainer(cfg.replace(mask_tried=True))


def test_an_annexed_option_keeps_the_revisit_rule():
    opt = _walker(move_offsets=OFFSETS.tolist(), revisit=8)
    cells = [SimpleNamespace(obs=np.eye(4)[i % 3]) for i in range(4)]  # each move changes it
    assert opt.can_start(cells[0])
    # (0,0) -DOWN-> (1,0) -RIGHT-> (1,1) -UP-> (0,1), as if the policy had played them
    for state, a in zip(cells[:3], (DOWN, RIGHT, UP), strict=True):
        opt.action_probs(state, 5)  # folds the step before in
        opt._last, opt._pending = (np.asarray(state.obs), a), True
    p = opt.action_probs(cells[3], 5)
    assert opt._trail.trail[0] == [(0, 0), (1, 0), (1, 1), (0, 1)]
    assert p[LEFT] == 0.0 and p[DOWN] == 0.0 and p.sum() == pytest.approx(1.0)
    assert (p[[UP, RIGHT, USE]] > 0).all()
    assert (opt.action_probs(cells[3], 5) == p).all()  # asking again folds nothing twice
    assert opt.can_start(cells[0]) and opt._trail.trail[0] == [(0, 0)]  # a new run


def test_tried_keeps_every_no_op_since_the_observation_changed():
    """Two blocked moves in turn (UP into a workshop, RIGHT into a rock) each leave the
    observation as it was: the last-action rule lets them alternate, the tried rule masks both
    until a move changes the observation; it never masks every action."""
    last = RepeatedNoop(1, 5)
    tried = RepeatedNoop(1, 5, offsets=OFFSETS, tried=True)
    for noop in (last, tried):
        _walk(noop, [(UP, False), (RIGHT, False)])
    assert last.masks()[0].tolist() == [True, True, True, False, True]  # UP open again
    assert tried.masks()[0].tolist() == [True, False, True, False, True]
    _walk(tried, [(DOWN, False), (LEFT, False), (USE, False)])
    assert tried.masks()[0].tolist() == [True] * 4 + [False]  # nothing left: the last only
    _walk(tried, [(DOWN, True)])
    assert tried.masks()[0].all() and not tried.tried.any()
    _walk(tried, [(UP, False), (-1, True)])  # an option ran: a new start
    assert not tried.tried.any()
    again = RepeatedNoop(1, 5, offsets=OFFSETS, tried=True)
    _walk(tried, [(LEFT, False)])
    again.load_state_dict(tried.state_dict())
    assert (again.masks() == tried.masks()).all() and tried.fresh(2).tried_rule
    with pytest.raises(ValueError, match="move table"):
        RepeatedNoop(1, 5, tried=True)


def test_a_blocked_move_opens_use_again():
    """USE on nothing is masked until the next move: a blocked move turns the agent, and USE
    may then face the workshop."""
    tried = RepeatedNoop(1, 5, offsets=OFFSETS, tried=True)
    _walk(tried, [(USE, False)])
    assert tried.masks()[0].tolist() == [True] * 4 + [False]
    _walk(tried, [(UP, False)])  # turned to face something: USE may act on it now
    assert tried.masks()[0].tolist() == [True, False, True, True, True]


def test_training_and_an_annexed_option_keep_the_tried_rule():
    from optlib.adaptation.noop import option_rules

    for trainer, buf in _rollouts(mask_tried=True):
        assert trainer.noop.tried_rule
        base = buf.choices == trainer.agent.base_index
        played = buf.base_actions[base]
        assert buf.base_masks[base][np.arange(len(played)), played].all()
        assert option_rules(trainer.config.to_dict())["mask_tried"]
        break
    opt = _walker(mask_tried=True, move_offsets=OFFSETS.tolist())
    still = SimpleNamespace(obs=np.zeros(4))
    assert opt.can_start(still)
    for a in (UP, RIGHT):  # two blocked moves: the observation never changes
        opt.action_probs(still, 5)
        opt._last, opt._pending = (np.asarray(still.obs), a), True
    p = opt.action_probs(still, 5)
    assert p[UP] == 0.0 and p[RIGHT] == 0.0 and p.sum() == pytest.approx(1.0)


def test_the_tried_rule_starts_at_its_step_and_always_applies_outside_training():
    """Before ``tried_after`` of the run the rule is off while collecting and keeps no memory;
    from it on the blocked moves are remembered; an evaluation's or a replay's copy of the
    rules (``fresh``) always applies it."""
    remembered = []
    for trainer, _ in _rollouts(mask_tried=True, mask_tried_after=0.2):
        begun = trainer.step - 20  # each rollout: 4 envs x 5 decisions
        assert trainer.noop.tried_on == (begun >= 80) and trainer.noop.fresh(1).tried_on
        remembered.append((begun, int(trainer.noop.tried.sum())))
    early = [n for begun, n in remembered if begun < 80]  # 0.2 x 400 steps
    late = [n for begun, n in remembered if begun >= 100]
    assert early and not any(early) and late and any(late)
