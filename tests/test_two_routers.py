"""Two sites, one router each, linked: the README's two-router setup on loopback.

The robot cell's traffic is published at site A's router, fusion runs at site B behind its
own router (which connects to A's), and the decision comes back to site A.
"""

import time

from common.session import ZenohSettings, open_session
from tests.conftest import free_port, wait_for, wait_listening
from tests.test_fusion_service import ALL, Listener, publish, scripted_handover, tokens


def _router(spawn, *args: str) -> str:
    port = free_port()
    wait_listening(spawn("router", "--listen", f"tcp/127.0.0.1:{port}", *args), port)
    return f"tcp/127.0.0.1:{port}"


def test_a_decision_crosses_two_linked_routers(spawn) -> None:
    site_a = _router(spawn)
    site_b = _router(spawn, "--connect", site_a)
    cell = open_session(ZenohSettings(connect=[site_a], connect_timeout_s=10))
    try:
        spawn("fusion", "--connect", site_b, "--robot", "gen3", "--policy", "fusion")
        live = tokens(cell, ALL)  # liveliness crosses the link too
        listener = Listener(cell)
        wait_for(
            lambda: any(r.ok for r in cell.get("handover/gen3/status/fusion", timeout=1.0)), 30
        )
        time.sleep(0.5)
        publish(cell, scripted_handover(time.time_ns()))
        wait_for(lambda: listener.commands, 5)
        [decision] = [d for d in listener.decisions if d.release]
        assert decision.action == "pull" and "not alive" not in decision.reason
        assert listener.commands[0].decision_seq == decision.seq
        listener.close()
        for token in live:
            token.undeclare()
    finally:
        cell.close()
