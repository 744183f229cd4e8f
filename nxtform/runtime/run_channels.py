"""The run's Foxglove channels (docs/telemetry.md lists them), all made at once in one context.

With a live server they are made before the server is started in that context
(`runtime.foxglove_live.serve_live`), never after: a channel made while a viewer is connected is
advertised to it by foxglove-sdk's `ConnectedClient::advertise_channels`
(rust/foxglove/src/websocket/connected_client.rs), which queues the advertise first and records
the channel as advertised to that viewer only afterwards; a subscribe that arrives in between is
answered "Unknown channel ID" and dropped (`on_subscribe`), so a viewer that subscribes as soon
as it sees the advertise, as Foxglove does, may never get that channel. Channels that exist when
a viewer connects are advertised before the server reads anything from it (`handle_connection`:
`register_client_and_advertise`, then `client.run()`).
"""

from __future__ import annotations

from foxglove import Channel, Context
from foxglove.channels import (
    CompressedImageChannel,
    FrameTransformsChannel,
    LogChannel,
    PoseInFrameChannel,
    PosesInFrameChannel,
    SceneUpdateChannel,
)

COMMANDS_SCHEMA = {
    "title": "nxtform.Commands", "type": "object",
    "description": "One tick's commands per robot: body speeds (m/s, rad/s), wheel powers "
                   "(-100..100), the saturation scale, slot error (m), in formation, seen.",
    "properties": {"robots": {"type": "array", "items": {"type": "object", "properties": {
        "name": {"type": "string"}, "active": {"type": "boolean"}, "seen": {"type": "boolean"},
        "v": {"type": "number"}, "w": {"type": "number"}, "power_l": {"type": "number"},
        "power_r": {"type": "number"}, "saturation": {"type": "number"},
        "e_slot": {"type": ["number", "null"]}}}}},
}
LINKS_SCHEMA = {
    "title": "nxtform.Links", "type": "object",
    "description": "Each brick link's statistics (nxt_link.NxtLink.stats): state, battery, "
                   "round trips (ms), commands sent and dropped.",
    "properties": {"links": {"type": "object"}},
}
SUMMARY_SCHEMA = {"title": "nxtform.Summary", "type": "object",
                  "description": "summary.json of the run, at its end."}


class RunChannels:
    """Every channel a run logs on, made in `ctx` (each one's sinks: the context's)."""

    def __init__(self, ctx: Context) -> None:
        self.tf = FrameTransformsChannel("/tf", context=ctx)
        self.measured = PosesInFrameChannel("/robots/measured", context=ctx)
        self.true = PosesInFrameChannel("/robots/true", context=ctx)
        self.slots = PosesInFrameChannel("/formation/slots", context=ctx)
        self.target = PoseInFrameChannel("/formation/target", context=ctx)
        self.scene = SceneUpdateChannel("/arena", context=ctx)
        self.events = LogChannel("/events", context=ctx)
        self.image = CompressedImageChannel("/camera/image", context=ctx)
        self.commands = Channel("/commands", schema=COMMANDS_SCHEMA, context=ctx)
        self.links = Channel("/links", schema=LINKS_SCHEMA, context=ctx)
        self.summary = Channel("/summary", schema=SUMMARY_SCHEMA, context=ctx)

    def topics(self) -> set[str]:
        """Every channel's topic."""
        return {channel.topic() for channel in vars(self).values()}
