"""The one place randomness comes from.

Every random number in a run is drawn from a generator made here, from the scenario's seed
and a named stream, so the same scenario and seed give the same numbers whatever process
draws them.  Only the world draws during a run (measurement noise); tests that need random
inputs (obstacle fields, poses) use their own named streams.
"""

from __future__ import annotations

import zlib

import numpy as np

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
