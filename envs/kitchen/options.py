"""The Kitchen's 42 pre-encoded options.

Each option is a small state machine over the symbolic world (``next_act``): it names the next
object action (e.g. ``puton_microwave`` opens a closed microwave, then puts), or says it is done
or cannot go on. The same machine drives both execution modes:

* teleport (``KitchenEnv.teleport``): jump to the nearest pose from which the act's target is
  interactable, play the acts; one SMDP step;
* primitive (``policy``): walk the shortest path on the pose graph (MoveAhead, turns, tilts) to
  such a pose, then play the acts; ``should_stop`` once the machine is done.

Policies are functions of the state (no hidden memory), so ``action_probs`` is exact for
off-policy learning.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

from optlib.core.errors import NotFoundError
from optlib.envs.kitchen.spec import (
    ACT,
    COFFEE,
    COOKED,
    OBJ,
    OPEN,
    SPEC,
)
from optlib.envs.kitchen.world import World
from optlib.envs.options import Option

DONE, FAIL, NAV = -1, -2, -3
_MW = OBJ["Microwave"]
_ST = OBJ["StoveBurner"]
_TO = OBJ["Toaster"]


def _lower(i: int) -> str:
    return SPEC.objects[i].lower()


@dataclass(frozen=True)
class _Def:
    name: str
    kind: str
    target: int
    description: str


def _definitions() -> list[_Def]:
    out: list[_Def] = []
    for x in SPEC.pickupable:
        out.append(_Def(f"pickup_{_lower(x)}", "pickup", x, f"Pick up the {SPEC.objects[x]}."))
    for y in SPEC.receptacles:
        extra = " (opens it first if closed)" if y == _MW else ""
        out.append(
            _Def(
                f"puton_{_lower(y)}",
                "put",
                y,
                f"Put the held object on/in the {SPEC.objects[y]}{extra}.",
            )
        )
    for x in sorted(SPEC.sliceable):
        out.append(_Def(f"slice_{_lower(x)}", "slice", x, f"Slice the {SPEC.objects[x]}."))
    out.append(_Def("break_egg", "break", OBJ["Egg"], "Break the Egg (it becomes EggCracked)."))
    for c in sorted(SPEC.fillable):
        out.append(
            _Def(
                f"fill_{_lower(c)}_with_coffee",
                "fill",
                c,
                f"Fill the {SPEC.objects[c]} with coffee.",
            )
        )
    out += [
        _Def("open_microwave", "open", _MW, "Open the Microwave."),
        _Def("close_microwave", "close", _MW, "Close the Microwave."),
        _Def("toggleon_microwave", "toggle_on", _MW, "Switch the (closed) Microwave on."),
        _Def("toggleoff_microwave", "toggle_off", _MW, "Switch the Microwave off."),
        _Def(
            "cookon_microwave",
            "cook_microwave",
            _MW,
            "Cook what is in the Microwave: close it, switch it on, open it again.",
        ),
        _Def(
            "cookon_stoveburner",
            "cook_stove",
            _ST,
            "Switch the stove on to cook what is in a Pan/Pot on a burner.",
        ),
        _Def("cookon_toaster", "cook_toaster", _TO, "Toast the bread slice in the Toaster."),
    ]
    for f in SPEC.fixtures:
        out.append(
            _Def(
                f"goto_{_lower(f)}", "goto", f, f"Walk until the {SPEC.objects[f]} is interactable."
            )
        )
    return out


_ACTION_OF = {
    "pickup": lambda t: ACT[f"Pickup{SPEC.objects[t]}"],
    "put": lambda t: ACT[f"Put{SPEC.objects[t]}"],
    "slice": lambda t: ACT[f"Slice{SPEC.objects[t]}"],
    "break": lambda t: ACT["BreakEgg"],
    "fill": lambda t: ACT[f"Fill{SPEC.objects[t]}WithCoffee"],
    "open": lambda t: ACT["OpenMicrowave"],
    "close": lambda t: ACT["CloseMicrowave"],
    "toggle_on": lambda t: ACT[f"ToggleOn{SPEC.objects[t]}"],
    "toggle_off": lambda t: ACT["ToggleOffMicrowave"],
}


def _uncooked_inside(world: World, container: int) -> bool:
    cookable = SPEC.cooks[container]
    return any(d in cookable and not world.attr[d, COOKED] for d in world.descendants(container))


class KitchenOption(Option):
    """A pre-encoded Kitchen option (see the module docstring)."""

    max_steps = 200

    def __init__(self, d: _Def) -> None:
        self.name = d.name
        self.kind = d.kind
        self.target = d.target
        self.description = d.description
        self._act = _ACTION_OF[d.kind](d.target) if d.kind in _ACTION_OF else -1
        self.objects = frozenset({d.target})
        """Objects the option touches (the planner keeps options over a task's objects)."""

    # -- the state machine ---------------------------------------------------------------------
    def next_act(self, world: World, state: Any = None) -> int:
        """Next primitive object action, or DONE / FAIL (NAV: goto, still walking)."""
        k, t = self.kind, self.target
        a = self._act
        if k == "pickup":
            if world.held == t:
                return DONE
        elif k == "put":
            if world.held < 0:
                return DONE  # the put happened (can_start requires holding something)
            if t == _MW and not world.attr[_MW, OPEN]:
                return ACT["OpenMicrowave"]
        elif k in ("slice", "break"):
            col = 3 if k == "slice" else 2
            if world.attr[t, col]:
                return DONE
        elif k == "fill":
            if world.attr[t, COFFEE]:
                return DONE
        elif k == "open":
            if world.attr[t, OPEN]:
                return DONE
        elif k == "close":
            if not world.attr[t, OPEN]:
                return DONE
        elif k == "toggle_on":
            if world.microwave_on:
                return DONE
        elif k == "toggle_off":
            if not world.microwave_on:
                return DONE
        elif k == "cook_microwave":
            if _uncooked_inside(world, _MW):
                a = ACT["CloseMicrowave"] if world.attr[_MW, OPEN] else ACT["ToggleOnMicrowave"]
            elif world.attr[_MW, OPEN] or not world.descendants(_MW):
                return DONE
            else:
                a = ACT["OpenMicrowave"]
        elif k == "cook_stove":
            if not _uncooked_inside(world, _ST):
                return DONE
            a = ACT["ToggleOnStoveBurner"]
        elif k == "cook_toaster":
            if not _uncooked_inside(world, _TO):
                return DONE
            a = ACT["ToggleOnToaster"]
        elif k == "goto":
            if state is None or state.env.target_interactable(t):
                return DONE
            return NAV
        if a >= 0 and self._check(world, a):
            return FAIL
        return a

    @staticmethod
    def _check(world: World, a: int) -> str:
        """Why the world would refuse action ``a`` ("" if it would not), without changing it."""
        act = SPEC.actions[a]
        if act.kind == "put":
            return world.check_put(act.target)
        return world.copy().act(act)

    def simulate(self, world: World) -> World | None:
        """The world after running the option symbolically (geometry ignored); None if it
        cannot start or fails on the way."""
        if self.kind == "goto":
            return None
        if self.kind.startswith("cook") and not _uncooked_inside(world, self.target):
            return None
        w = world.copy()
        first = True
        for _ in range(6):
            a = self.next_act(w)
            if a == DONE:
                return None if first else w
            if a < 0 or w.act(SPEC.actions[a]):
                return None
            first = False
        return None

    # -- the Option interface ------------------------------------------------------------------
    def can_start(self, state: Any) -> bool:
        if self.kind == "goto":
            return bool(state.world.present[self.target]) and not state.env.target_interactable(
                self.target
            )
        return self.simulate(state.world) is not None

    def policy(self, state: Any) -> int:
        a = self.next_act(state.world, state)
        env = state.env
        if a == NAV:
            return max(env.nav_action_to_target(self.target), 0)  # unreachable: stops next
        if a < 0:
            return 0  # done or stuck: should_stop is True; any action is as good
        if env.can_act(a):
            return a
        nav = env.nav_action_for(a)
        return a if nav < 0 else nav

    def should_stop(self, state: Any) -> bool:
        a = self.next_act(state.world, state)
        if a in (DONE, FAIL):
            return True
        env = state.env
        if a == NAV:
            return env.nav_action_to_target(self.target) < 0
        return not env.can_act(a) and env.nav_action_for(a) < 0

    def spec(self) -> dict[str, Any]:
        """The option's library row (see ``api.option_specs``)."""
        init, term = _conditions(self)
        return {
            "name": self.name,
            "kind": "scripted",
            "description": self.description,
            "initiation": init,
            "termination": term,
            "action_space": {"type": "Discrete", "n": len(SPEC.actions)},
            "tags": ["kitchen", self.kind, _lower(self.target)],
            "abstraction": "none",
            "abstraction_params": {},
        }


def _conditions(o: KitchenOption) -> tuple[dict, dict]:
    """Initiation and termination as JSON specs (documentation of the state machine)."""
    t = SPEC.objects[o.target]
    init = {
        "pickup": {"all": [{"hand": "empty"}, {"accessible": t}]},
        "put": {"all": [{"hand": "holding"}, {"fits": t}, {"has_room": t}]},
        "slice": {"all": [{"accessible": t}, {"not_held": t}, {"not": {"isSliced": t}}]},
        "break": {"all": [{"accessible": t}, {"not_held": t}, {"not": {"isBroken": t}}]},
        "fill": {"all": [{"accessible": t}, {"not": {"fillLiquid==coffee": t}}]},
        "open": {"not": {"isOpen": t}},
        "close": {"isOpen": t},
        "toggle_on": {"all": [{"not": {"isOpen": t}}, {"not": {"isOn": t}}]},
        "toggle_off": {"isOn": t},
        "cook_microwave": {"uncooked_inside": t},
        "cook_stove": {"uncooked_inside": t},
        "cook_toaster": {"uncooked_inside": t},
        "goto": {"all": [{"present": t}, {"not": {"interactable": t}}]},
    }[o.kind]
    term = {
        "pickup": {"isPickedUp": t},
        "put": {"hand": "empty"},
        "slice": {"isSliced": t},
        "break": {"isBroken": t},
        "fill": {"fillLiquid==coffee": t},
        "open": {"isOpen": t},
        "close": {"not": {"isOpen": t}},
        "toggle_on": {"isOn": t},
        "toggle_off": {"not": {"isOn": t}},
        "cook_microwave": {"all": [{"not": {"uncooked_inside": t}}, {"isOpen": t}]},
        "cook_stove": {"not": {"uncooked_inside": t}},
        "cook_toaster": {"not": {"uncooked_inside": t}},
        "goto": {"interactable": t},
    }[o.kind]
    return init, term


@functools.cache
def all_options() -> tuple[KitchenOption, ...]:
    return tuple(KitchenOption(d) for d in _definitions())


@functools.cache
def _by_name() -> dict[str, KitchenOption]:
    return {o.name: o for o in all_options()}


def option_names() -> list[str]:
    return [o.name for o in all_options()]


def make_option(name: str) -> KitchenOption:
    """A Kitchen option by name; unknown -> NotFoundError."""
    try:
        return _by_name()[name]
    except KeyError:
        raise NotFoundError(
            f"unknown kitchen option {name!r} (e.g. {', '.join(option_names()[:4])}, ...)"
        ) from None
