"""The CAN bus as one line of configuration (YAML section `can:`).

    can: {interface: socketcan, channel: can0}                                  # the boat
    can: {interface: socketcan, channel: vcan0}                                 # SITL with vcan
    can: {interface: udp_multicast, channel: "ff01::6472:6f6e:6563:616e", port: 43200, hop_limit: 0}
    can: {interface: virtual, channel: test}                                    # in-process tests

IPv4 multicast groups (and IPv6 groups wider than interface-local) are refused with a
ConfigError: they would join and transmit on the host's network (docs/can.md).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

from autopilot.configio import ConfigError
from autopilot.dronecan_wire import CanBusError, WireBus, check_bus_params, open_can_bus

log = logging.getLogger(__name__)

__all__ = ["CanBusConfig", "CanBusError", "WireBus", "open_bus"]


@dataclass(frozen=True)
class CanBusConfig:
    """Which CAN bus to open.

    bitrate_bps is documentation/validation only: python-can's socketcan interface does
    not set it; the link is configured with `ip link` (tools/vcan_setup.sh --can0).
    """

    interface: Literal["socketcan", "udp_multicast", "virtual"] = "socketcan"
    channel: str = "can0"            # interface name, IPv6 group (udp_multicast) or any name
    port: int | None = None          # UDP port, udp_multicast only (None = python-can's 43113)
    hop_limit: int = 0               # udp_multicast only: 0 keeps every datagram on this host
    bitrate_bps: int | None = None   # real bus: 1_000_000 (ArduPilot/AP_Periph default)
    log_file: str | None = None      # .asc or .blf: python-can's own log writers

    def __post_init__(self) -> None:
        check_bus_params(self.interface, self.channel, self.port, self.hop_limit)
        if self.bitrate_bps is not None and not 10_000 <= self.bitrate_bps <= 1_000_000:
            raise ConfigError(f"can.bitrate_bps={self.bitrate_bps}: expected 10k..1M")


def open_bus(cfg: CanBusConfig) -> WireBus:
    """Open the configured bus.

    Args:
        cfg: the `can:` section.
    Returns:
        An open WireBus (context manager; close() is idempotent).
    Raises:
        ConfigError: bad log file name. CanBusError: the interface could not be opened
            (e.g. no SocketCAN in this kernel).
    """
    log.info("opening CAN bus %s %s port=%s", cfg.interface, cfg.channel, cfg.port)
    return open_can_bus(cfg.interface, cfg.channel, cfg.port, cfg.hop_limit, cfg.log_file)
