"""Formula-defined weights and images shared by the parity scripts (`*_reference.py`).

Every tensor of a `state_dict` is set by a formula of its name and index that the Rust tests
repeat (`crates/hrapr-learn/tests/common/mod.rs`), so the fixtures keep names, shapes and
outputs only, never a weight file.
"""
import json
import math
import os
import sys
import zlib

import numpy as np
import torch


def splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64's output function on uint64 (wrapping arithmetic)."""
    z = x + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def formula_values(name: str, shape) -> torch.Tensor:
    """The value of every element of tensor `name`, index i in row-major order:

    u_i = splitmix64(crc32(name) · 2³² + i) >> 11, scaled to [-1, 1) (u / 2⁵² − 1), and
    running_var: 0.35·(1 + 0.25·u), running_mean: 0.1·u, other 1-D `weight`: 1 + 0.1·u, other 1-D:
    0.05·u, tensors of 2 or more dimensions: sqrt(3 / fan_in)·u with fan_in = numel / shape[0]
    (so every layer keeps its input's scale; the variances' 0.35 keeps the images' differences
    alive through B0's 16 blocks, where 1 fades them to 1e-5 and 0.3 blows them up). Computed
    in float64, stored as float32.
    """
    n = 1
    for s in shape:
        n *= s
    seed = np.uint64(zlib.crc32(name.encode())) << np.uint64(32)
    with np.errstate(over="ignore"):
        bits = splitmix64(seed + np.arange(n, dtype=np.uint64)) >> np.uint64(11)
    u = torch.from_numpy(bits.astype(np.float64) / 2.0**52 - 1.0)
    leaf = name.rsplit(".", 1)[-1]
    if leaf == "running_var":
        v = 0.35 * (1.0 + 0.25 * u)
    elif leaf == "running_mean":
        v = 0.1 * u
    elif len(shape) == 1 and leaf == "weight":
        v = 1.0 + 0.1 * u
    elif len(shape) <= 1:
        v = 0.05 * u
    else:
        v = math.sqrt(3.0 / (n / shape[0])) * u
    return v.reshape(shape).float()


def fixed_images(batch: int, size: int) -> torch.Tensor:
    """x[b, c, y, x] = sin(0.05·(b+1)·x·(c+1) + 0.07·y) · cos(0.03·(x+y)/(b+1) + c)."""
    b = torch.arange(batch, dtype=torch.float64).reshape(batch, 1, 1, 1)
    c = torch.arange(3, dtype=torch.float64).reshape(1, 3, 1, 1)
    y = torch.arange(size, dtype=torch.float64).reshape(1, 1, size, 1)
    x = torch.arange(size, dtype=torch.float64).reshape(1, 1, 1, size)
    return (torch.sin(0.05 * (b + 1) * x * (c + 1) + 0.07 * y) * torch.cos(0.03 * (x + y) / (b + 1) + c)).float()


def set_formula_weights(model: torch.nn.Module) -> list:
    """Sets every tensor of `model`'s `state_dict` by `formula_values` (BatchNorm's
    `num_batches_tracked` stays) and returns the keys as the fixtures store them."""
    state = model.state_dict()
    keys = []
    for name, t in state.items():
        if name.endswith("num_batches_tracked"):
            keys.append({"name": name, "shape": list(t.shape), "dtype": "int64"})
            continue
        state[name] = formula_values(name, list(t.shape))
        keys.append({"name": name, "shape": list(t.shape), "dtype": "float32"})
    model.load_state_dict(state)
    return keys


def write_fixture(name: str, out: dict) -> None:
    """Writes `out` as `crates/hrapr-learn/tests/data/<name>`."""
    dst = os.path.join(os.path.dirname(__file__), "..", "crates", "hrapr-learn", "tests", "data", name)
    with open(dst, "w") as f:
        json.dump(out, f)
    print(f"wrote {os.path.normpath(dst)} ({os.path.getsize(dst)} bytes)", file=sys.stderr)
