"""Foxglove bridge node process (``python -m lightstage.nodes.foxglove_bridge``): a thin shell around the
Foxglove SDK's WebSocket server and ``messages/foxglove.py``'s mapping."""

from __future__ import annotations

import json

from lightstage.messages.foxglove import image_topic, json_schema, json_topic, raw_image, split_message
from lightstage.nodes.runtime import NodeLogic, main
from .spec import SPEC


class FoxgloveBridge(NodeLogic):
    def on_start(self):
        import foxglove
        from foxglove.channels import RawImageChannel
        from foxglove.messages import RawImage, Timestamp

        self._RawImage, self._Timestamp, self._RawImageChannel = RawImage, Timestamp, RawImageChannel
        self._Channel = foxglove.Channel
        self.channels: dict[str, object] = {}
        self.served = {"images": 0, "json": 0, "errors": 0}
        p = self.params
        try:
            self.server = foxglove.start_server(name=f"lightstage {self.ctx.name}", host=p["host"], port=p["port"])
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error for a taken port
            self.server = None
            self.ctx.log.error("foxglove.listen_failed", f"cannot listen on {p['host']}:{p['port']}: {exc}")
            self.ctx.set_health(False, f"cannot listen on {p['host']}:{p['port']}: {exc}")
            return
        self.ctx.log.info("foxglove.listening", f"Foxglove WebSocket on ws://{p['host']}:{self.server.port}",
                          host=p["host"], port=self.server.port)

    def _channel(self, topic: str, make):
        ch = self.channels.get(topic)
        if ch is None:
            ch = self.channels[topic] = make()
        return ch

    def on_message(self, port, msg, meta):
        if self.server is None:
            return
        images, rest = split_message(msg)
        stamp = getattr(msg, "capture_ns", 0) or meta.publish_ns
        frame_id = str(getattr(msg, "camera", "") or meta.topic.split("/")[0])
        try:
            for name, arr in images.items():
                encoding, step, data, rule = raw_image(name, arr)
                topic = image_topic(meta.topic, name, len(images))
                ch = self._channel(topic, lambda: self._RawImageChannel(topic, metadata={"lightstage_pixels": rule}))
                ch.log(self._RawImage(timestamp=self._Timestamp(stamp // 1_000_000_000, stamp % 1_000_000_000),
                                      frame_id=frame_id, width=int(arr.shape[1]), height=int(arr.shape[0]),
                                      encoding=encoding, step=step, data=data), log_time=meta.publish_ns)
                self.served["images"] += 1
            topic = json_topic(meta.topic, bool(images))
            ch = self._channel(topic, lambda: self._Channel(topic, schema=json_schema(meta.schema, rest),
                                                            message_encoding="json"))
            ch.log(json.dumps(rest, allow_nan=False).encode(), log_time=meta.publish_ns)
            self.served["json"] += 1
        except ValueError as exc:  # an array no Foxglove encoding takes: say so, keep serving the rest
            self.served["errors"] += 1
            self.ctx.log.warning("foxglove.unservable", f"{meta.topic}: {exc}", topic=meta.topic,
                                 count=self.served["errors"])

    def on_stop(self):
        if getattr(self, "server", None) is not None:
            self.server.stop()

    def stats_extra(self):
        return dict(getattr(self, "served", {}), channels=len(getattr(self, "channels", {})))


if __name__ == "__main__":
    main(SPEC, FoxgloveBridge)
