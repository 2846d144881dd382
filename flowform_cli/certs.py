"""``flowform certs DIR`` and the certificates of a ``flowform run --secure``.

The CA, the certificates and what each participant may do on the bus are those of
services/security.py; this module only chooses the participants and reports the files.
"""

from __future__ import annotations

import shutil
import stat
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from flowform_cli.cosim import follower_groups
from flowform_cli.errors import EXIT_OK, UsageError
from flowform_services.security import DEFAULT_WORLD_HOSTS, Certs, issue, participants


def make_certs(directory: Path, followers: int, groups: int | None, any_follower: bool, hosts: list[str],
               days: int) -> int:
    """Issue a CA and the certificates of a run of ``followers`` followers (``groups``
    processes of them, if given); print what was written."""
    if groups is not None and not 1 <= groups <= max(1, followers):
        raise UsageError(f"--follower-groups must be in 1..{max(1, followers)} (the number of followers), got {groups}")
    n_robots = followers + 1
    names = participants(n_robots, follower_groups(n_robots, groups) if groups else None, any_follower)
    world_hosts = list(dict.fromkeys([*DEFAULT_WORLD_HOSTS, *hosts]))
    written = issue(directory, names, world_hosts, days)
    keys = sum(1 for p in written if p.suffix == ".key")
    print(f"{directory}: a CA and {len(names)} certificates ({', '.join(names)}), valid {days} days; "
          f"the world's names {', '.join(world_hosts)}")
    print(f"  {keys} private keys, mode {stat.filemode(written[0].stat().st_mode)[1:]}; "
          f"{directory / 'ca.key'} only issues certificates: keep it off the hosts")
    return EXIT_OK


@contextmanager
def run_certs(directory: Path | None, names: list[str]) -> Iterator[Path]:
    """The certificate folder of a ``--secure`` run whose participants are ``names``: the one
    given (every participant's files checked now, before any process starts), or a new CA and
    certificates in a temporary folder, removed after the run."""
    if directory is not None:
        certs = Certs(directory)
        listed = set(certs.names())
        for name in names:
            certs.require(name)
            if name not in listed:
                raise UsageError(f"{directory}: '{name}' is not in participants.txt (issue its certificate "
                                 "with `flowform certs`)")
        yield directory
        return
    scratch = Path(tempfile.mkdtemp(prefix="flowform-certs-"))  # mode 0700
    try:
        issue(scratch, [*names, *[n for n in participants(1) if n not in names]])
        yield scratch
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
