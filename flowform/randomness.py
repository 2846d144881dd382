"""The one place randomness comes from.

Every random number in a run is drawn from a generator made here, from the scenario's seed
and a named stream, so the same scenario and seed give the same numbers whatever process and
whatever machine draws them. PCG64's integers and doubles are exact on every machine; normal
numbers are made from them here (:func:`standard_normal`) with flowform.fpmath, not with
numpy's ziggurat, whose rare slow path calls the C library's exp and log. Only the world
draws during a run (measurement noise); tests that need random inputs (obstacle fields,
poses) use their own named streams.
"""

from __future__ import annotations

import zlib

import numpy as np

from flowform import fpmath as fm

#: Stream of the bearing / relative-heading measurement noise (drawn by the world).
MEASUREMENT_NOISE = "measurement-noise"


def make_rng(seed: int, stream: str) -> np.random.Generator:
    """A PCG64 generator for ``(seed, stream)``; streams are independent of each other."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, zlib.crc32(stream.encode())])))


def derive_seed(seed: int, stream: str, *indices: int) -> int:
    """A seed (0 <= s < 2^31) for item ``indices`` of a named stream under ``seed``: how a
    campaign gives each field and each run its own seed (flowform_cli/campaign.py)."""
    sequence = np.random.SeedSequence([seed, zlib.crc32(stream.encode()), *indices])
    return int(sequence.generate_state(1, np.uint32)[0] >> 1)


def standard_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normal numbers of ``shape`` (last axis even) by the Box-Muller transform of
    uniform doubles: each pair (u1, u2) -> sqrt(-2 ln(1 - u1)) (cos 2 pi u2, sin 2 pi u2).

    Every operation is exact or correctly rounded (the doubles are PCG64's 53-bit integers
    over 2^53, the transcendentals flowform.fpmath's), so the numbers are the same on every
    machine.  Row-major: the numbers of one call of shape (B, 2) are those of B calls of (2,)."""
    if shape[-1] % 2:
        raise ValueError(f"standard_normal: the last axis must be even, got shape {shape}")
    u = rng.random((*shape[:-1], shape[-1] // 2, 2))
    radius = np.sqrt(-2.0 * fm.log(1.0 - u[..., 0]))
    angle = (2.0 * np.pi) * u[..., 1]
    out = np.empty((*shape[:-1], shape[-1] // 2, 2))
    out[..., 0] = radius * fm.cos(angle)
    out[..., 1] = radius * fm.sin(angle)
    return out.reshape(shape)
