"""``flowform formation``: a live formation command to a running world over the bus.

The world checks the command (follower index, distance, a bearing on the follower's side of
the abeam line), answers, and applies it at its next tick boundary; the change is recorded on
/formation exactly as a ``formation.schedule`` entry at that tick would be.
"""

from __future__ import annotations

from pathlib import Path
from urllib.parse import quote

from flowform_cli.errors import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK
from flowform_services.bus import Bus, ServiceError
from flowform_services.security import OPERATOR, certs_from


def send_formation(run_id: str, connect: str, setpoints: list[str], timeout: float, certs: Path | None = None) -> int:
    """Send ``setpoints`` (each ``ROBOT:DISTANCE,BEARING``); print the world's answer.  With
    ``certs`` (a --secure run) as the participant ``operator``, the one allowed to ask."""
    text = ";".join(setpoints)
    try:
        bus = Bus.open_client("formation", run_id, connect, timeout, certs_from(certs), identity=OPERATOR)
    except ServiceError as exc:
        print(f"flowform formation: error: {exc}")
        return EXIT_FAILED
    try:
        answer = bus.query("formation", timeout, quote(text, safe=""))
    except ServiceError as exc:
        print(f"flowform formation: error: {exc}")
        return EXIT_FAILED
    finally:
        bus.close()
    if "error" in answer:
        print(f"flowform formation: error: {answer['error']}")
        return EXIT_BAD_INPUT
    for c in answer["accepted"]:
        print(f"R{c['robot']}: rho_d {c['distance']:g} m, phi_d {c['bearing']:.4f} rad from the next tick")
    return EXIT_OK
