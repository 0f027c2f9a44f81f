"""Training the augmented agent over *library* options (pre-encoded and annexed alike).

Adaptation's :class:`~optlib.adaptation.trainer.Trainer` builds its options from the env's
pre-encoded catalogue by name. A task stream trains over whatever the library holds, including
neural options annexed by earlier tasks, so :class:`LibraryTrainer` resolves each name of the
config through :func:`optlib.adaptation.neural_option.load_option` first and falls back to the
env's catalogue; everything else (rollouts, updates, evaluation, segments) is adaptation's.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from types import ModuleType
from typing import Any

from optlib.adaptation.config import AgentConfig
from optlib.adaptation.trainer import Trainer, TrainResult
from optlib.core.locks import folder_lock
from optlib.envs.options import Option


class _OptionSource:
    """An env family's api module whose ``make_option`` knows some extra, ready options."""

    def __init__(self, api: ModuleType, extra: Mapping[str, Option]) -> None:
        self._api = api
        self._extra = dict(extra)

    def make_option(self, name: str) -> Option:
        if name in self._extra:
            return self._extra[name]
        return self._api.make_option(name)

    def __getattr__(self, attr: str) -> Any:
        return getattr(self._api, attr)


class LibraryTrainer(Trainer):
    """A :class:`Trainer` whose options may be any :class:`Option` objects (given by name)."""

    _given: dict[str, Option] = {}

    def __init__(
        self,
        config: AgentConfig,
        options: Mapping[str, Option],
        out_dir: str | Path | None = None,
    ) -> None:
        self._given = dict(options)
        super().__init__(config, out_dir)

    # Trainer.__init__ assigns ``self.api = family(env)`` and then builds options through it;
    # intercepting the assignment routes the names through the given options first.
    @property
    def api(self) -> Any:
        return self._api

    @api.setter
    def api(self, value: Any) -> None:
        self._api = _OptionSource(value, self._given)


def train_with_options(
    config: AgentConfig, options: Mapping[str, Option], out_dir: str | Path | None = None
) -> tuple[LibraryTrainer, TrainResult]:
    """Train one seed over ``options`` (name -> Option) and evaluate it; keep the trainer.
    ``out_dir`` is held by this run throughout (``core.locks.folder_lock``)."""
    with folder_lock(out_dir):
        trainer = LibraryTrainer(config, options, out_dir)
        trainer.run()
        # Learned options sample their actions: restart their generators for the evaluation,
        # so that evaluating again later with the same option versions gives the same result.
        for opt in trainer.options:
            if hasattr(opt, "seed") and callable(opt.seed):
                opt.seed(config.run.seed)
        return trainer, trainer.result()
