"""The lossy link proxy drops, duplicates, reorders and delays as configured, reproducibly."""

from __future__ import annotations

import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sitl.linkproxy import FaultSpec, LinkProxy, mavlink_msgids


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.5)
    return s


def _pump(spec: FaultSpec, n: int, seed: int = 1, payloads: list[bytes] | None = None
          ) -> tuple[list[bytes], LinkProxy]:
    """Send n datagrams A→B through a proxy; return what B received, in order."""
    b = _udp()
    a = _udp()
    proxy = LinkProxy(("127.0.0.1", 0), b.getsockname(), faults_a2b=spec, seed=seed).start()
    got: list[bytes] = []
    done = threading.Event()

    def receive() -> None:  # drain B concurrently so its socket buffer never overflows
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            try:
                got.append(b.recvfrom(65535)[0])
            except TimeoutError:
                if done.is_set():
                    return

    rx = threading.Thread(target=receive)
    rx.start()
    try:
        for i in range(n):
            data = payloads[i] if payloads else i.to_bytes(4, "big")
            a.sendto(data, proxy.listen_address)
            if i % 20 == 0:
                time.sleep(0.001)
        done.set()
        rx.join(12.0)
    finally:
        proxy.stop()
        a.close()
        b.close()
    return got, proxy


def test_a_clean_link_delivers_everything_in_order() -> None:
    got, proxy = _pump(FaultSpec(), 300)
    assert [int.from_bytes(g, "big") for g in got] == list(range(300))
    assert proxy.stats.forwarded["a2b"] == 300


def test_drops_about_the_configured_share() -> None:
    got, proxy = _pump(FaultSpec(drop_p=0.2), 1000)
    assert 100 <= proxy.stats.dropped["a2b"] <= 300
    assert len(got) == 1000 - proxy.stats.dropped["a2b"]


def test_duplicates_and_reorders() -> None:
    got, proxy = _pump(FaultSpec(duplicate_p=0.1, reorder_p=0.1, reorder_hold_s=0.02), 500)
    seq = [int.from_bytes(g, "big") for g in got]
    assert len(seq) == 500 + proxy.stats.duplicated["a2b"] > 500
    assert seq != sorted(seq), "reordering should change the arrival order"
    assert set(seq) == set(range(500))


def test_same_seed_same_faults() -> None:
    _, p1 = _pump(FaultSpec(drop_p=0.3), 200, seed=7)
    _, p2 = _pump(FaultSpec(drop_p=0.3), 200, seed=7)
    assert p1.stats.dropped == p2.stats.dropped


def test_faults_can_target_mission_messages_only() -> None:
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav)
    req = mav.mission_request_int_encode(1, 1, 0).pack(mav)
    assert mavlink_msgids(hb) == [0] and mavlink_msgids(req) == [51]
    payloads = [hb if i % 2 else req for i in range(200)]
    got, proxy = _pump(FaultSpec(drop_p=1.0, only_msgids=frozenset({51})), 200,
                       payloads=payloads)
    assert all(mavlink_msgids(g) == [0] for g in got)
    assert len(got) == 100 and proxy.stats.dropped["a2b"] == 100


def test_bad_probability_is_rejected() -> None:
    with pytest.raises(ValueError, match="drop_p"):
        FaultSpec(drop_p=1.5)
