"""The checkpoint file: one safetensors file, its tensors plus the rest of the state as JSON.

A training checkpoint is plain data: nested dicts, lists, tuples, numbers, strings, numpy arrays
and torch tensors (the trainer, the envs, the self-imitation replay and the options each hand
theirs over explicitly; no object is ever stored whole). :func:`encode` splits such a state into
a JSON tree and named arrays: every array or tensor becomes ``{"__array__": name}`` /
``{"__tensor__": name}`` in the tree and a tensor of the safetensors file; tuples, dicts with
keys that JSON cannot keep (ints), non-finite floats, ints beyond 2**53 and numpy scalars get a
tagged JSON form, so :func:`decode` gives back exactly what was encoded (types included, floats
to the bit). The JSON tree sits in the safetensors header's ``__metadata__`` with the format,
its version and a sha256 of the tensors, so one file holds everything and one rename replaces
it (:func:`write_checkpoint`: temp file, fsync, rename, fsync of the folder; a SIGKILL leaves
the old checkpoint or the new one, never half of one). Reading runs no code: JSON and
safetensors only.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import struct
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load as _st_load
from safetensors.numpy import save as _st_save

from optlib.core.errors import IntegrityError, InvalidInputError

CHECKPOINT = "checkpoint.safetensors"
LEGACY_CHECKPOINT = "checkpoint.pkl"
"""What optlib wrote before this format; never read (see :class:`LegacyCheckpointError`)."""
FORMAT = "optlib-checkpoint"
FORMAT_VERSION = 1
_MAX_EXACT_INT = 2**53  # larger ints become strings: JSON readers other than Python's round them


class LegacyCheckpointError(InvalidInputError):
    """A checkpoint from an older optlib in a format that could run code when read."""


def legacy_refusal(path: str | Path) -> LegacyCheckpointError:
    """The one-line refusal of an old-format checkpoint at ``path``."""
    return LegacyCheckpointError(
        f"{path} is a pickle from an older optlib; pickles are never loaded (they can run "
        f"code): retrain without --resume (or with another --out)"
    )


# -- the state <-> (JSON tree, arrays) -----------------------------------------------------------
def encode(state: Any) -> tuple[Any, dict[str, np.ndarray]]:
    """``state`` as a JSON-able tree and the arrays it refers to by name."""
    arrays: dict[str, np.ndarray] = {}
    return _encode(state, "", arrays), arrays


def _name(path: str, arrays: dict[str, np.ndarray]) -> str:
    name = path.strip(".") or "value"
    if name.startswith("__"):  # safetensors reserves __metadata__
        name = "_" + name
    base, i = name, 1
    while name in arrays:
        name, i = f"{base}#{i}", i + 1
    return name


def _encode(obj: Any, path: str, arrays: dict[str, np.ndarray]) -> Any:
    if obj is None or isinstance(obj, bool):
        return obj
    if isinstance(obj, int):
        return obj if abs(obj) < _MAX_EXACT_INT else {"__int__": str(obj)}
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else {"__float__": repr(obj)}
    if isinstance(obj, str):
        return str(obj)  # also str subclasses (torch's version string)
    if isinstance(obj, np.generic):
        return {"__scalar__": obj.dtype.str, "value": _encode(obj.item(), path, arrays)}
    if isinstance(obj, np.ndarray):
        name = _name(path, arrays)
        arrays[name] = _plain_array(name, obj)
        return {"__array__": name}
    if _is_tensor(obj):
        name = _name(path, arrays)
        arrays[name] = _plain_array(name, obj.detach().cpu().contiguous().numpy())
        return {"__tensor__": name}
    if isinstance(obj, tuple):
        return {"__tuple__": [_encode(v, f"{path}.{i}", arrays) for i, v in enumerate(obj)]}
    if isinstance(obj, list):
        return [_encode(v, f"{path}.{i}", arrays) for i, v in enumerate(obj)]
    if isinstance(obj, Mapping):
        if all(isinstance(k, str) and not k.startswith("__") for k in obj):
            return {k: _encode(v, f"{path}.{k}", arrays) for k, v in obj.items()}
        return {
            "__items__": [
                [_encode(k, path, arrays), _encode(v, f"{path}.{k}", arrays)]
                for k, v in obj.items()
            ]
        }
    # Never an object: what a checkpoint holds must be plain data to be read back without code.
    raise InvalidInputError(f"checkpoint value at {path.strip('.')!r} is a {type(obj).__name__}")


def _is_tensor(obj: Any) -> bool:
    return type(obj).__module__.startswith("torch") and hasattr(obj, "detach")


def _plain_array(name: str, arr: np.ndarray) -> np.ndarray:
    if arr.dtype.kind not in "biuf":
        raise InvalidInputError(f"checkpoint array {name!r} has dtype {arr.dtype}")
    # (not ascontiguousarray: it turns a 0-d array, e.g. an optimizer's step count, into 1-d)
    return np.asarray(arr, dtype=arr.dtype.newbyteorder("<"), order="C")


def decode(tree: Any, arrays: Mapping[str, np.ndarray]) -> Any:
    """The state :func:`encode` was given (arrays are writable copies, tensors own them)."""
    if isinstance(tree, list):
        return [decode(v, arrays) for v in tree]
    if not isinstance(tree, dict):
        return tree
    if len(tree) == 1:
        ((tag, v),) = tree.items()
        if tag == "__array__":
            return _array(v, arrays)
        if tag == "__tensor__":
            import torch

            return torch.from_numpy(_array(v, arrays))
        if tag == "__tuple__":
            return tuple(decode(x, arrays) for x in v)
        if tag == "__items__":
            return {decode(k, arrays): decode(x, arrays) for k, x in v}
        if tag == "__float__":
            return float(v)
        if tag == "__int__":
            return int(v)
    if set(tree) == {"__scalar__", "value"}:
        return np.dtype(tree["__scalar__"]).type(decode(tree["value"], arrays))
    return {k: decode(v, arrays) for k, v in tree.items()}


def _array(name: str, arrays: Mapping[str, np.ndarray]) -> np.ndarray:
    if name not in arrays:
        raise IntegrityError(f"checkpoint names a tensor {name!r} that it does not hold")
    return np.array(arrays[name], dtype=arrays[name].dtype.newbyteorder("="), copy=True)


def _digest(arrays: Mapping[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = arrays[name]
        h.update(json.dumps([name, a.dtype.str, list(a.shape)]).encode())
        h.update(a.tobytes())
    return h.hexdigest()


# -- files -------------------------------------------------------------------------------------
def to_bytes(state: Any) -> bytes:
    """The checkpoint file's bytes for ``state``."""
    tree, arrays = encode(state)
    meta = {
        "format": FORMAT,
        "format_version": str(FORMAT_VERSION),
        "sha256": _digest(arrays),
        "state": json.dumps(tree, allow_nan=False, separators=(",", ":")),
    }
    return _st_save(arrays, metadata=meta)


def from_bytes(data: bytes, what: str = "checkpoint") -> Any:
    """The state in a checkpoint file's bytes; an :class:`OptlibError` for anything else."""
    header = None
    if len(data) >= 8:
        (n,) = struct.unpack("<Q", data[:8])
        try:
            header = json.loads(data[8 : 8 + n]) if 8 + n <= len(data) else None
        except (UnicodeDecodeError, ValueError):
            header = None
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        # Only now the pickle test: a safetensors header's length can begin with the same two
        # bytes (0x80, 2..5: a header of 0x050380 bytes does), so it must not come first.
        if len(data) > 1 and data[0] == 0x80 and 2 <= data[1] <= 5:
            raise legacy_refusal(what)  # the first two bytes of pickle protocols 2 to 5
        if len(data) < 8:
            raise InvalidInputError(f"{what} is not an optlib checkpoint (too short)")
        raise InvalidInputError(f"{what} is not an optlib checkpoint")
    version = int(meta.get("format_version", 0))
    if version > FORMAT_VERSION:
        raise InvalidInputError(
            f"{what} has checkpoint format {version}, newer than this optlib's {FORMAT_VERSION}"
        )
    try:
        arrays = _st_load(bytes(data))
        tree = json.loads(meta["state"])
    except (SafetensorError, ValueError, KeyError) as exc:
        raise IntegrityError(f"{what} is damaged: {exc}") from None
    if _digest(arrays) != meta.get("sha256"):
        raise IntegrityError(f"{what} is damaged: its tensors do not match their sha256")
    return decode(tree, arrays)


def write_checkpoint(path: str | Path, state: Any) -> Path:
    """Write ``state`` to ``path`` atomically (see the module docstring); returns the path."""
    path = Path(path)
    write_atomic(path, to_bytes(state))
    return path


def read_checkpoint(path: str | Path) -> Any:
    """The state in the checkpoint at ``path`` (an old pickle is refused unread)."""
    path = Path(path)
    if path.suffix == ".pkl":
        raise legacy_refusal(path)
    return from_bytes(path.read_bytes(), str(path))


def write_atomic(path: str | Path, data: bytes, *, fsync: bool = True) -> None:
    """Replace ``path`` by ``data`` in one rename: readers (and a kill at any moment) see the
    old file or the new one. ``fsync`` also makes it survive a power cut."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if fsync:
        _fsync_dir(path.parent)


def _fsync_dir(folder: Path) -> None:
    # The rename itself is durable only once the folder's entry is on disk (POSIX).
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:  # e.g. Windows, where folders cannot be opened
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# -- random generators and options -------------------------------------------------------------
def generator_state(rng: np.random.Generator) -> dict[str, Any]:
    """A numpy Generator's bit generator state (a dict of ints and strings)."""
    return dict(rng.bit_generator.state)


def set_generator_state(rng: np.random.Generator, state: Mapping[str, Any]) -> None:
    if state.get("bit_generator") != type(rng.bit_generator).__name__:
        raise InvalidInputError(
            f"checkpoint holds a {state.get('bit_generator')} generator state, "
            f"not {type(rng.bit_generator).__name__}"
        )
    rng.bit_generator.state = dict(state)


def option_state(option: Any) -> dict[str, Any]:
    """What an option carries from one run to the next: a learned option's sampling generator
    and its memory of the last action (pre-encoded options keep only caches: nothing)."""
    neural = sys.modules.get("optlib.adaptation.neural_option")  # not loaded: none exists
    if neural is None or not isinstance(option, neural.NeuralOption):
        return {}
    last = option._last
    return {
        "rng": generator_state(option._rng),
        "anchor": option._anchor,
        "last": None if last is None else {"obs": np.asarray(last[0]), "action": int(last[1])},
    }


def load_option_state(option: Any, state: Mapping[str, Any]) -> None:
    """Put :func:`option_state` back into ``option`` (the same option, freshly loaded)."""
    if not state:
        return
    set_generator_state(option._rng, state["rng"])
    option._anchor = state["anchor"]
    last = state["last"]
    option._last = None if last is None else (last["obs"], int(last["action"]))
