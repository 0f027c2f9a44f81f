"""adaptation.sparse: a wide first layer's products as sums over a sparse batch's nonzeros."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from optlib.adaptation import sparse
from optlib.adaptation.config import DEFAULT_PRESET, for_env, preset
from optlib.adaptation.fused import mm
from optlib.adaptation.networks import first_layer
from optlib.adaptation.sparse import FirstLayerBatch, row_sums, sparse_enough
from optlib.adaptation.trainer import Trainer


def batch(rows: int, cols: int, ones: int, seed: int = 0) -> np.ndarray:
    """A 0/1 batch of ``ones`` per row, every column touched (as a batch's touched columns)."""
    rng = np.random.default_rng(seed)
    x = np.zeros((rows, cols), dtype=np.float32)
    for r in range(rows):
        x[r, rng.choice(cols, ones, replace=False)] = 1.0
    return np.ascontiguousarray(x[:, x.any(axis=0)])


def one_add_at_a_time(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``x @ w`` for 0/1 ``x``: each row's weight rows added in column order, in float32."""
    out = np.zeros((len(x), w.shape[1]), dtype=np.float32)
    for r in range(len(x)):
        acc = np.zeros(w.shape[1], dtype=np.float32)
        for j in np.flatnonzero(x[r]):
            acc = acc + w[j]
        out[r] = acc
    return out


@pytest.mark.parametrize(("rows", "cols"), [(50, 320), (32, 200), (256, 600)])
def test_sums_run_in_index_order(rows, cols):
    """The sums are a fixed order of float32 adds, so the same bits on every CPU: forward (each
    row's columns ascending) and the gradient's product (each column's rows ascending)."""
    x = batch(rows, cols, 41)
    rng = np.random.default_rng(1)
    w = rng.standard_normal((x.shape[1], 512)).astype(np.float32)
    d = rng.standard_normal((rows, 512)).astype(np.float32)
    b = FirstLayerBatch(x, mm)
    assert np.array_equal(b.times(w), one_add_at_a_time(x, w))
    assert np.array_equal(b.t_times(d), one_add_at_a_time(np.ascontiguousarray(x.T), d))
    # and the dense product's function, to float rounding
    np.testing.assert_allclose(b.times(w), x @ w, rtol=0, atol=1e-5)
    np.testing.assert_allclose(b.t_times(d), x.T @ d, rtol=0, atol=1e-5)


def test_weighted_batch_and_empty_rows():
    """Values other than 1 weigh their rows; a row without nonzeros sums to 0."""
    x = batch(40, 300, 30) * np.float32(0.5)
    x[3] = 0.0
    x[7, 5] = 2.0
    rng = np.random.default_rng(2)
    w = rng.standard_normal((x.shape[1], 512)).astype(np.float32)
    d = rng.standard_normal((40, 512)).astype(np.float32)
    b = FirstLayerBatch(x, mm)
    out = b.times(w)
    assert not out[3].any()
    np.testing.assert_allclose(out, x @ w, rtol=0, atol=1e-5)
    np.testing.assert_allclose(b.t_times(d), x.T @ d, rtol=0, atol=1e-5)


@pytest.mark.parametrize(
    ("rows", "width", "ones"),
    [(50, 64, 41), (10, 512, 41), (50, 512, 120)],
    ids=["narrow", "few rows", "dense batch"],
)
def test_other_products_stay_dense(rows, width, ones):
    """Narrow products, acting-sized batches and dense batches are the dense product, bit for
    bit (their networks' results do not move)."""
    x = batch(rows, 320, ones)
    assert not sparse_enough(x, width)
    rng = np.random.default_rng(3)
    w = rng.standard_normal((x.shape[1], width)).astype(np.float32)
    d = rng.standard_normal((rows, width)).astype(np.float32)
    b = FirstLayerBatch(x, mm)
    assert np.array_equal(b.times(w), mm(x, w))
    assert np.array_equal(b.t_times(d), mm(x.T, d))


def test_rule_thresholds():
    """Sparse exactly from MIN_WIDTH wide, MIN_ROWS rows and up to DENSE_FRACTION nonzeros."""
    x = batch(sparse.MIN_ROWS, 400, 40)
    assert sparse_enough(x, sparse.MIN_WIDTH)
    assert not sparse_enough(x, sparse.MIN_WIDTH - 1)
    assert not sparse_enough(x[:-1], sparse.MIN_WIDTH)
    limit = np.zeros((sparse.MIN_ROWS, 8), dtype=np.float32)
    flat = limit.reshape(-1)
    flat[: int(sparse.DENSE_FRACTION * flat.size)] = 1.0
    assert sparse_enough(limit, 512)
    flat[int(sparse.DENSE_FRACTION * flat.size)] = 1.0
    assert not sparse_enough(limit, 512)


def test_autograd_path_sums_alike():
    """``networks.first_layer`` sums a wide product as the fused networks do (the same bits),
    and autograd's gradient of it is the dense product's to float rounding."""
    x = batch(50, 320, 41)
    rng = np.random.default_rng(4)
    w = torch.tensor(rng.standard_normal((x.shape[1], 512)).astype(np.float32), requires_grad=True)
    out = row_sums(x, w)
    assert np.array_equal(out.detach().numpy(), FirstLayerBatch(x, mm).times(w.detach().numpy()))
    d = torch.tensor(rng.standard_normal((50, 512)).astype(np.float32))
    (out * d).sum().backward()
    np.testing.assert_allclose(w.grad.numpy(), x.T @ d.numpy(), rtol=0, atol=1e-5)


def test_symmetric_first_layer_matches_dense_views():
    """The symmetric first layer (8 views side by side, 512 wide) on a sparse batch equals the
    views' dense products to float rounding."""
    G, H, n_in = 8, 64, 400
    rng = np.random.default_rng(5)
    x = np.zeros((50, n_in), dtype=np.float32)
    for r in range(50):  # untouched columns too: first_layer finds the touched ones
        x[r, rng.choice(320, 41, replace=False)] = 1.0
    w_in = torch.tensor(rng.standard_normal((n_in, H)).astype(np.float32))
    bias = torch.zeros(H)
    perms = [torch.randperm(n_in, generator=torch.Generator().manual_seed(g)) for g in range(G)]
    inv = torch.stack(perms)
    got = first_layer(torch.from_numpy(x), w_in, bias, inv).numpy().reshape(G, 50, H)
    for g in range(G):
        np.testing.assert_allclose(got[g], x @ w_in.numpy()[inv[g].numpy()], rtol=0, atol=1e-5)


def test_training_takes_the_sparse_sums_and_repeats_itself(monkeypatch):
    """The default agent's symmetric base network trains through the sparse sums (its update
    batches), the same seed twice gives the same weights bit for bit, and the high level's
    narrow products never take them."""
    widths: list[int] = []
    plain = FirstLayerBatch._sum

    def counted(bags, table):
        widths.append(table.shape[1])
        return plain(bags, table)

    monkeypatch.setattr(FirstLayerBatch, "_sum", staticmethod(counted))

    def run() -> dict[str, torch.Tensor]:
        cfg = for_env(
            "craftworld", task="plank", options=["get_wood"], base=True, total_steps=600,
            eval_episodes=0, seed=5, **preset(DEFAULT_PRESET, "craftworld"),
        )  # fmt: skip
        trainer = Trainer(cfg)
        trainer.run()
        return {k: v.clone() for k, v in trainer.agent.state_dict()["base_actor"].items()}

    first = run()
    assert widths and set(widths) == {512}  # 8 views x 64, the only wide products
    second = run()
    assert all(torch.equal(first[k], second[k]) for k in first)
