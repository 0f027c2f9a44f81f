"""The OI-HRL index model: a key per option and a Query Generation Network (QGN).

affinity(task, option) = sigmoid(QGN(initial obs, goal descriptor) . key(option)), trained with
binary cross-entropy per (task, option) against "the option is in a solution of the task".
Pure torch on in-memory arrays; :mod:`optlib.retrieval.index` connects it to the library and envs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from optlib.core.errors import IntegrityError, InvalidInputError
from optlib.core.progress import progress
from optlib.core.threads import single_threaded


@dataclass
class ModelConfig:
    """Shapes of the index model (stored with the index so that it can be rebuilt)."""

    obs_dim: int
    goal_dim: int
    dim: int = 64
    hidden: list[int] = field(default_factory=lambda: [256, 256])
    dropout: float = 0.0
    """Dropout on the observation part of the input while training (worlds vary, the goal
    descriptor is never dropped: it alone names what the task is)."""
    state_dim: int = 0
    """Size of the state descriptor between observation and goal (0: none; never dropped)."""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        return cls(
            obs_dim=int(d["obs_dim"]),
            goal_dim=int(d["goal_dim"]),
            dim=int(d["dim"]),
            hidden=[int(h) for h in d["hidden"]],
            dropout=float(d.get("dropout", 0.0)),
            state_dim=int(d.get("state_dim", 0)),
        )


class QueryNet(nn.Module):
    """MLP over [initial observation, state descriptor, goal descriptor] -> query (``dim``)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.obs_dim = cfg.obs_dim
        self.obs_dropout = nn.Dropout(cfg.dropout) if cfg.dropout > 0 else nn.Identity()
        layers: list[nn.Module] = []
        width = cfg.obs_dim + cfg.state_dim + cfg.goal_dim
        for h in cfg.hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, cfg.dim))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training and isinstance(self.obs_dropout, nn.Dropout):
            x = torch.cat([self.obs_dropout(x[:, : self.obs_dim]), x[:, self.obs_dim :]], dim=1)
        return self.net(x)


class IndexModel(nn.Module):
    """The QGN plus one learned key per option (rows of ``keys``)."""

    def __init__(self, cfg: ModelConfig, n_options: int) -> None:
        super().__init__()
        self.cfg = cfg
        self.query_net = QueryNet(cfg)
        # small keys: initial affinities near 0.5 carry no preference
        self.keys = nn.Parameter(torch.randn(n_options, cfg.dim) * (1.0 / np.sqrt(cfg.dim)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits [batch, n_options]."""
        return self.query_net(x) @ self.keys.T

    # -- (de)serialisation as plain numpy arrays (safetensors in the library: no code runs) --
    def query_state(self) -> dict[str, np.ndarray]:
        return {
            k: v.detach().cpu().numpy().astype(np.float32)
            for k, v in self.query_net.state_dict().items()
        }

    def load_query_state(self, weights: dict[str, np.ndarray]) -> None:
        own = self.query_net.state_dict()
        missing = sorted(set(own) - set(weights))
        if missing:
            raise IntegrityError(f"query network weights lack {', '.join(missing)}")
        state = {}
        for k, ref in own.items():
            arr = np.asarray(weights[k])
            if tuple(arr.shape) != tuple(ref.shape):
                raise IntegrityError(
                    f"query network weight {k} has shape {tuple(arr.shape)}, expected {tuple(ref.shape)}"
                )
            state[k] = torch.from_numpy(np.ascontiguousarray(arr, dtype=np.float32))
        self.query_net.load_state_dict(state)


def features(obs: np.ndarray, goal: np.ndarray, state: np.ndarray | None = None) -> np.ndarray:
    """QGN input rows: observation, state descriptor (if any) and goal descriptor side by side
    (float32)."""
    obs = np.atleast_2d(np.asarray(obs, dtype=np.float32))
    goal = np.atleast_2d(np.asarray(goal, dtype=np.float32))
    if obs.shape[0] != goal.shape[0]:
        raise InvalidInputError(f"{obs.shape[0]} observations but {goal.shape[0]} goal descriptors")
    if state is None:
        return np.concatenate([obs, goal], axis=1)
    state = np.atleast_2d(np.asarray(state, dtype=np.float32))
    if state.shape[0] != obs.shape[0]:
        raise InvalidInputError(f"{obs.shape[0]} observations but {state.shape[0]} state rows")
    return np.concatenate([obs, state, goal], axis=1)


def train_bce(
    model: IndexModel,
    x: np.ndarray,
    y: np.ndarray,
    *,
    epochs: int,
    seed: int,
    lr: float = 1e-3,
    batch_size: int = 128,
    weight_decay: float = 0.0,
    params: Sequence[nn.Parameter] | None = None,
    columns: np.ndarray | None = None,
    desc: str = "index",
) -> list[float]:
    """Minimise mean BCE(logits, y) over ``epochs`` shuffled passes; returns the loss per epoch.

    ``params`` restricts what is trained (the rest stays frozen, e.g. only a new option's key);
    ``columns`` restricts the loss to those option columns (the labels of the others are unknown).
    """
    if x.shape[0] != y.shape[0] or x.shape[0] == 0:
        raise InvalidInputError(
            f"need matching, non-empty inputs and labels ({x.shape[0]} vs {y.shape[0]})"
        )
    if epochs < 1:
        raise InvalidInputError(f"epochs must be >= 1, got {epochs}")
    gen = torch.Generator().manual_seed(int(seed))
    xt = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))
    yt = torch.from_numpy(np.ascontiguousarray(y, dtype=np.float32))
    cols = None if columns is None else torch.as_tensor(np.asarray(columns), dtype=torch.long)
    trainable = list(params) if params is not None else list(model.parameters())
    opt = torch.optim.AdamW(trainable, lr=lr, weight_decay=weight_decay)
    loss_fn = nn.BCEWithLogitsLoss()
    history: list[float] = []
    model.train()
    n = xt.shape[0]
    with single_threaded():  # the same rounding whatever the cores and their load
        for _ in progress(range(epochs), total=epochs, desc=desc):
            perm = torch.randperm(n, generator=gen)
            total, seen = 0.0, 0
            for i in range(0, n, batch_size):
                b = perm[i : i + batch_size]
                logits = model(xt[b])
                target = yt[b]
                if cols is not None:
                    logits, target = logits[:, cols], target[:, cols]
                loss = loss_fn(logits, target)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += float(loss.detach()) * b.shape[0]
                seen += b.shape[0]
            history.append(total / seen)
    model.eval()
    return history


def fit_key(
    q: np.ndarray,
    y: np.ndarray,
    *,
    seed: int,
    epochs: int = 1000,
    lr: float = 0.05,
    balance: float = 0.5,
) -> np.ndarray:
    """A key for frozen queries ``q`` [n, dim] and 0/1 labels ``y``: a logistic regression
    (full batch Adam, positives weighted by (negatives / positives) ** ``balance``: full balance
    buys recall with false hits), the one way a single option's key is fitted."""
    qt = torch.from_numpy(np.ascontiguousarray(q, dtype=np.float32))
    yt = torch.from_numpy(np.ascontiguousarray(y, dtype=np.float32))
    g = torch.Generator().manual_seed(int(seed))
    key = torch.nn.Parameter(torch.randn(q.shape[1], generator=g) * 0.01)
    n_pos = float(yt.sum())
    pos_weight = torch.tensor(max(1.0, (len(yt) - n_pos) / max(n_pos, 1.0)) ** balance)
    opt = torch.optim.Adam([key], lr=lr)
    loss_fn = torch.nn.BCEWithLogitsLoss(pos_weight=pos_weight)
    with single_threaded():
        for _ in range(int(epochs)):
            loss = loss_fn(qt @ key, yt) + 1e-4 * key.pow(2).sum()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    return key.detach().numpy().astype(np.float32)


@torch.no_grad()
def predict_logits(model: IndexModel, x: np.ndarray, *, batch_size: int = 1024) -> np.ndarray:
    """Logits [n, n_options] as float32 numpy."""
    model.eval()
    out = []
    with single_threaded():
        for i in range(0, x.shape[0], batch_size):
            xb = np.ascontiguousarray(x[i : i + batch_size], dtype=np.float32)
            out.append(model(torch.from_numpy(xb)))
    return torch.cat(out).numpy() if out else np.zeros((0, model.keys.shape[0]), np.float32)


@torch.no_grad()
def predict_queries(model: IndexModel, x: np.ndarray) -> np.ndarray:
    """Queries [n, dim] of the QGN as float32 numpy (single-threaded: the same rounding)."""
    model.eval()
    with single_threaded():
        return model.query_net(torch.from_numpy(np.ascontiguousarray(x, np.float32))).numpy()
