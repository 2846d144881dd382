"""What a recording's numbers depend on: the ``environment`` metadata record.

A recording replays bit for bit with the same code and libraries; when a replay differs, the
first question is what changed.  Every recording names it (metadata ``environment``, all
values strings, in this order):

    flowform   the installed flowform version
    core       the digest of the core's source (flowform/sources.py): the code itself, which a
               version number does not pin while it is being worked on
    python     major.minor ("3.11")
    numpy, numba, filterpy, mcap   their installed versions
    platform   ``<system>-<machine>`` ("Linux-x86_64")
    numerics   "portable" (the same bits on any CPU), or "per-machine" when the scenario's
               estimator is the filterpy reference (it goes through numpy's BLAS, whose
               results depend on the CPU)

Nothing else: no time, host name, CPU model or path, so the same run gives the same bytes on
every machine with these versions.  "unknown" for a package that is not installed.
"""

from __future__ import annotations

import functools
import platform
import sys
from importlib import metadata
from typing import Any

from flowform import sources

#: The packages whose versions are named, in the record's order.
PACKAGES = ("flowform", "numpy", "numba", "filterpy", "mcap")
#: Every key of the record, in order (``numerics`` is the scenario's, the rest this process's).
KEYS = ("flowform", "core", "python", "numpy", "numba", "filterpy", "mcap", "platform", "numerics")
PORTABLE, PER_MACHINE = "portable", "per-machine"


@functools.cache
def _process() -> tuple[tuple[str, str], ...]:
    """This process's versions and platform (they do not change while it runs)."""
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "unknown"
    versions["core"] = sources.core_digest()
    versions["python"] = f"{sys.version_info.major}.{sys.version_info.minor}"
    versions["platform"] = f"{platform.system()}-{platform.machine()}"
    return tuple((key, versions[key]) for key in KEYS if key in versions)


def numerics(scenario_dict: dict[str, Any]) -> str:
    """"per-machine" if the scenario's followers run the filterpy reference filter (a scenario
    from before ``estimator.implementation`` existed did), else "portable"."""
    estimator = scenario_dict.get("estimator")
    implementation = estimator.get("implementation", "filterpy") if isinstance(estimator, dict) else None
    return PER_MACHINE if implementation == "filterpy" else PORTABLE


def environment(scenario_dict: dict[str, Any]) -> dict[str, str]:
    """The ``environment`` record of a recording of ``scenario_dict`` made by this process."""
    return {**dict(_process()), "numerics": numerics(scenario_dict)}
