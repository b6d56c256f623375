"""Record a robot's namespace off Zenoh: raw CDR payloads straight into the mission file.

Nothing is decoded on the way (a recorder must keep up and must keep what it got); a key that is
not in the wire table is counted and skipped, since it has no known message type.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import zenoh

from groundstation.recording.writer import MissionRecorder
from robot_agent.wire.keys import TOPICS

log = logging.getLogger("mirrax.record")


class NamespaceRecorder:
    """Subscribes to ``<ns>/**`` on ``session`` and writes every sample to ``recorder``."""

    def __init__(self, session: zenoh.Session, namespace: str, recorder: MissionRecorder) -> None:
        self.recorder = recorder
        self.namespace = namespace
        self._prefix = namespace + "/"
        self._sub = session.declare_subscriber(f"{namespace}/**", self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        if not key.startswith(self._prefix):
            return
        topic = key[len(self._prefix):]
        if topic not in TOPICS:
            self.recorder.dropped_unknown += 1
            return
        try:
            self.recorder.write(topic, sample.payload.to_bytes(), time.time_ns())
        except Exception:  # noqa: BLE001 - never raise into zenoh's thread
            log.exception("could not record a %s sample", topic)

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass
