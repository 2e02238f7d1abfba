"""The parameter micro-service: PARAM_REQUEST_LIST / _READ and PARAM_SET over autopilot.params.

The table of names, config fields and units is `autopilot.params.PARAM_TABLE`; this file
only moves values. A list is streamed in bounded bursts per service() so a full listing
cannot starve the loop; a PARAM_SET echo goes to every link with the value in effect (the
old one when the config refuses the new value).
"""
from __future__ import annotations

from collections import deque
from typing import Any

from autopilot.links.mavlink.link import Handler, Link, LinkSet
from autopilot.mavlink_wire import dialect as M
from autopilot.modes.base import SEV_WARNING
from autopilot.params import ParamStore


def text_field(s: Any) -> str:
    """A char[] field as str: bytes decoded, cut at the first NUL."""
    if isinstance(s, bytes):
        s = s.decode("ascii", "replace")
    return str(s).split("\x00", 1)[0]


class ParamProtocol:
    """Serves the parameters on every link.

    Args:
        params: the parameter store. links: the link set.
        per_service: PARAM_VALUEs sent per link per service() while a list is pending.
    """

    def __init__(self, params: ParamStore, links: LinkSet, per_service: int) -> None:
        self.params = params
        self._links = links
        self._per_service = per_service
        self._queues: list[deque[int]] = [deque() for _ in links]   # indices still to list, per link

    def handlers(self) -> dict[int, Handler]:
        return {M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self.on_request_list,
                M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self.on_request_read,
                M.MAVLINK_MSG_ID_PARAM_SET: self.on_set}

    def value_message(self, index: int) -> Any:
        spec = self.params.specs[index]
        return M.MAVLink_param_value_message(spec.name.encode("ascii"), self.params.value(index),
                                             spec.param_type, self.params.count, index)

    def stream(self) -> None:
        """Send the next burst of every pending list."""
        for link in self._links:
            queue = self._queues[link.index]
            for _ in range(min(self._per_service, len(queue))):
                self._links.send(link, self.value_message(queue.popleft()))

    def on_request_list(self, link: Link, msg: Any) -> None:
        self._queues[link.index] = deque(range(self.params.count))

    def on_request_read(self, link: Link, msg: Any) -> None:
        if msg.param_index >= 0:
            index = msg.param_index if msg.param_index < self.params.count else None
        else:
            index = self.params.index_of(text_field(msg.param_id))
        if index is None:
            self._links.statustext(SEV_WARNING, f"Unknown parameter {text_field(msg.param_id)}"[:50])
            return
        self._links.send(link, self.value_message(index))

    def on_set(self, link: Link, msg: Any) -> None:
        self.set_and_echo(text_field(msg.param_id), float(msg.param_value))

    def set_and_echo(self, name: str, value: float) -> None:
        """A PARAM_SET from a ground station or from the vehicle's own modes (AUTO_HEAVY):
        applied, a refusal said, the value in effect broadcast on all links."""
        index, ok = self.params.set(name, value)
        if index is None:
            self._links.statustext(SEV_WARNING, f"Unknown parameter {name}"[:50])
            return
        if not ok:
            self._links.statustext(SEV_WARNING, f"{name}: value refused"[:50])
        self._links.broadcast(self.value_message(index))
