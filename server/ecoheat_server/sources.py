"""The server's own input source: the car over CAN (``LiveSource``). The simulated car and the
replayed log are the loop's (``ecoheat_core.loop.sources``); the contract is
``ecoheat_core.loop.contracts.Source``."""

from __future__ import annotations

from ecoheat_core.loop.contracts import Source
from ecoheat_core.loop.params import LiveSettings, RunParams, SourceUnavailable
from ecoheat_core.types import TickInput, TickOutput
from ecoheat_server.can import CanBusError, CanLogWriter, CanStackLink
from ecoheat_server.v2i_feed import UdpV2IFeed, V2IFeedError

__all__ = ["LiveSettings", "LiveSource", "RunParams", "SourceUnavailable"]


class LiveSource(Source):
    """The car: vehicle signals from CAN (``ecoheat_server.can.CanStackLink``), HVAC commands back
    over CAN after every step. A stale or never-received signal gives ``valid=False`` (the stack
    then falls back); an invalid HVAC command releases the override, so the car's own HVAC
    setting is in force. V2I comes from a UDP feed (``v2i_feed``, ``ecoheat_server.v2i_feed``)
    when one is configured; a tick without news carries ``v2i=None`` (the planner keeps the last
    SPaT and judges its age). ``v2i_allow`` (CIDRs), ``v2i_key`` (the HMAC key) and
    ``v2i_window_s`` (its freshness window) go to the feed; ``None``: its defaults (``ECOHEAT_V2I_ALLOW`` / ``ECOHEAT_V2I_KEY``, else loopback, no
    authentication)."""

    def __init__(self, params: RunParams, live: LiveSettings | None = None, *, link=None,
                 v2i_feed=None, v2i_allow=None, v2i_key: str | bytes | None = None,
                 v2i_window_s: float | None = None) -> None:
        live = live if live is not None else LiveSettings()
        if link is None:
            try:
                link = CanStackLink.open(live.can_interface, live.can_channel)
            except CanBusError as exc:
                raise SourceUnavailable(f"live mode: {exc}") from None
        self.link = link
        self.commands_sent = 0
        self.send_failures = 0
        if v2i_feed is None and live.v2i_feed:
            try:
                v2i_feed = UdpV2IFeed(live.v2i_feed, allow=v2i_allow, key=v2i_key,
                                      window_s=v2i_window_s)
            except V2IFeedError as exc:
                link.close()
                raise SourceUnavailable(str(exc)) from None
        self.v2i_feed = v2i_feed

    def attach_can_log(self, path) -> bool:
        """Log the drive's bus traffic the stack sees and sends (ASC/BLF by suffix)."""
        if self.link.log is None:
            self.link.log = CanLogWriter(path)
        return True

    def read(self, k: int, t_s: float, last: TickOutput | None) -> TickInput | None:
        snap = self.link.poll(t_s)
        v2i = self.v2i_feed.poll(t_s) if self.v2i_feed is not None else None
        return TickInput(t_s=t_s, vehicle=snap.state, v2i=v2i)

    def apply(self, out: TickOutput, t_s: float) -> None:
        ok = self.link.send_command(out.hvac, t_s, override=out.hvac.valid)
        self.commands_sent += ok
        self.send_failures += not ok

    def close(self, t_s: float) -> None:
        try:
            self.link.release(t_s)  # hand the HVAC back to the car
        finally:
            self.link.close()
            if self.v2i_feed is not None:
                self.v2i_feed.close()
