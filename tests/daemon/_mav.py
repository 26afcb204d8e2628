"""Test helpers: messages as they arrive off the wire (packed by system 1, decoded again)."""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink


class Wire:
    """Packs messages as system `sysid` would send them and decodes them back."""

    def __init__(self, sysid: int = 1, compid: int = 1) -> None:
        self._tx = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._tx.robust_parsing = True
        self._rx = mavlink.MAVLink(None)

    def __call__(self, msg: Any) -> Any:
        buf = msg.pack(self._tx)
        out = self._rx.parse_buffer(buf)
        assert out and len(out) == 1
        return out[0]


class Recorder:
    """A Sender that keeps what was sent."""

    def __init__(self) -> None:
        self.sent: list[Any] = []

    def send(self, msg: Any) -> None:
        self.sent.append(msg)

    def types(self) -> list[str]:
        return [m.get_type() for m in self.sent]


class FakeClock:
    """Virtual time: advanced by the test."""

    def __init__(self, t0_s: float = 100.0) -> None:
        self.t_s = t0_s

    def __call__(self) -> float:
        return self.t_s

    def advance(self, dt_s: float) -> None:
        self.t_s += dt_s
