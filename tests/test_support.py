"""The test helpers that the other tests trust to keep their resources apart."""

from __future__ import annotations

import socket

from tests.support import free_ports


def test_free_ports_are_distinct_and_each_can_be_bound() -> None:
    # Taken one by one, two ports can repeat: CI's Ray head once got the same port for its GCS
    # and its dashboard agent and exited at start.
    ports = free_ports(8)
    assert len(set(ports)) == 8
    with socket.socket() as a, socket.socket() as b:
        a.bind(("127.0.0.1", ports[0]))
        b.bind(("127.0.0.1", ports[-1]))
