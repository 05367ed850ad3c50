"""Run logs: MCAP files with Foxglove protobuf schemas (and JSON for plain records).

``McapLog`` writes a run's messages; it is finished on any exit (exception, Ctrl-C,
SIGTERM), so a run that is interrupted still leaves a valid file with its summary. A
Ctrl-C or SIGTERM that arrives while a record is being written is held until the record
is written (``_Whole``): the writer is never left half-way through a chunk.
``summarize`` reads a log back for ``uvms log summary`` (``uvms.run_log`` reads any).

Topics used by the simulations: ``/tf`` (foxglove.FrameTransforms), ``/vehicle/pose``
(foxglove.PoseInFrame, world frame), clouds (foxglove.PointCloud), ``/thrusters`` (JSON: commanded and produced thrust,
N), ``/current`` (JSON, m/s), ``/scenario`` and ``/summary`` (JSON records).
"""

from __future__ import annotations

import _signal
import json
import os
import signal
import threading
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.schema import register_schema

from uvms.errors import OutputError


def ns(t: float) -> int:
    """Seconds of simulated time to integer nanoseconds."""
    return int(round(t * 1e9))


def _set_pose(msg_pose, X) -> None:
    p = X.translation()
    q = X.rotation().ToQuaternion()
    msg_pose.position.x, msg_pose.position.y, msg_pose.position.z = (float(v) for v in p)
    msg_pose.orientation.w, msg_pose.orientation.x = q.w(), q.x()
    msg_pose.orientation.y, msg_pose.orientation.z = q.y(), q.z()


class _Whole:
    """Within it, SIGINT and SIGTERM are held and delivered on leaving it, to the handler
    that was in place (the main thread only: signals reach no other). Through ``_signal``,
    the C module under ``signal``: 0.7 us a call against 6 (a run writes thousands of
    records a second)."""

    SIGNALS = (int(signal.SIGINT), int(signal.SIGTERM))

    def __enter__(self):
        self.held, self.old = [], None
        if threading.current_thread() is threading.main_thread():
            # a handler set from C (getsignal None) cannot be put back: left alone
            self.old = {s: h for s in self.SIGNALS if (h := _signal.getsignal(s)) is not None}
            for s in self.old:
                _signal.signal(s, self._hold)
        return self

    def _hold(self, signum, frame):
        self.held.append((signum, frame))

    def __exit__(self, *exc):
        if self.old is None:
            return False
        for s, handler in self.old.items():
            _signal.signal(s, handler)
        for signum, frame in self.held[:1]:  # one delivery: the first signal held
            handler = self.old[signum]
            if callable(handler):
                handler(signum, frame)
            elif handler == signal.SIG_DFL:
                os.kill(os.getpid(), signum)
        return False


class McapLog:
    """An MCAP log being written. Use as a context manager, or call ``finish``."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            self._file = open(self.path, "wb")  # noqa: SIM115 (closed in finish)
        except OSError as e:
            raise OutputError(f"cannot write log {self.path}: {e.strerror}") from e
        # Small chunks: an interrupted run loses at most one chunk of messages.
        self._w = McapWriter(self._file, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="uvms")
        self._channels: dict[str, int] = {}
        self._finished = False

    def _channel(self, topic: str, message=None, record=None) -> int:
        if topic not in self._channels:
            if message is None:
                schema = self._w.register_schema(
                    name=topic.strip("/"),
                    encoding="jsonschema",
                    data=json.dumps(json_schema(record, title=topic)).encode(),
                )
                enc = "json"
            else:
                schema = register_schema(self._w, type(message))
                enc = "protobuf"
            self._channels[topic] = self._w.register_channel(
                topic=topic, message_encoding=enc, schema_id=schema
            )
        return self._channels[topic]

    def write_proto(self, topic: str, message, t: float) -> None:
        data = message.SerializeToString()
        with _Whole():
            cid = self._channel(topic, message)
            self._w.add_message(cid, log_time=ns(t), data=data, publish_time=ns(t))

    def write_json(self, topic: str, record: dict, t: float) -> None:
        data = json.dumps(record, default=_jsonable).encode()
        with _Whole():
            if topic not in self._channels:  # the schema from the first record, as JSON has it
                self._channel(topic, record=json.loads(data))
            self._w.add_message(
                self._channels[topic], log_time=ns(t), data=data, publish_time=ns(t)
            )

    def write_frames(self, t: float, frames: dict[str, object], parent: str = "world") -> None:
        """``frames``: child frame name -> X_parent_child (RigidTransform)."""
        msg = FrameTransforms()
        for child, X in frames.items():
            tf = msg.transforms.add()
            tf.timestamp.FromNanoseconds(ns(t))
            tf.parent_frame_id, tf.child_frame_id = parent, child
            p, q = X.translation(), X.rotation().ToQuaternion()
            tf.translation.x, tf.translation.y, tf.translation.z = (float(v) for v in p)
            tf.rotation.w, tf.rotation.x, tf.rotation.y, tf.rotation.z = q.w(), q.x(), q.y(), q.z()
        self.write_proto("/tf", msg, t)

    def write_log_message(self, topic: str, t: float, text: str, name: str = "", level=2) -> None:
        """A foxglove.Log line (level 2: INFO; 3: WARNING; 4: ERROR)."""
        from foxglove_schemas_protobuf.Log_pb2 import Log

        msg = Log()
        msg.timestamp.FromNanoseconds(ns(t))
        msg.level, msg.message, msg.name = level, text, name
        self.write_proto(topic, msg, t)

    def write_pose(self, topic: str, t: float, X, frame: str = "world") -> None:
        msg = PoseInFrame()
        msg.timestamp.FromNanoseconds(ns(t))
        msg.frame_id = frame
        _set_pose(msg.pose, X)
        self.write_proto(topic, msg, t)

    def write_cloud(
        self, topic: str, t: float, points: np.ndarray, frame: str = "world", fields=None
    ) -> None:
        """A foxglove.PointCloud of points (n,3, m, in ``frame``), with optional extra
        float32 fields: a dict name -> (n,) values (e.g. a distance for colouring)."""
        from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
        from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

        pts = np.asarray(points, np.float32).reshape(-1, 3)
        columns = [pts]
        names = ["x", "y", "z"]
        for name, values in (fields or {}).items():
            columns.append(np.asarray(values, np.float32).reshape(-1, 1))
            names.append(name)
        data = np.ascontiguousarray(np.concatenate(columns, axis=1))
        msg = PointCloud()
        msg.timestamp.FromNanoseconds(ns(t))
        msg.frame_id = frame
        msg.pose.orientation.w = 1.0
        msg.point_stride = 4 * len(names)
        for i, name in enumerate(names):
            f = msg.fields.add()
            f.name, f.offset, f.type = name, 4 * i, PackedElementField.FLOAT32
        msg.data = data.tobytes()
        self.write_proto(topic, msg, t)

    def finish(self) -> None:
        with _Whole():
            if not self._finished:
                self._finished = True
                self._w.finish()
                self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.finish()
        return False


def json_schema(value, title: str | None = None) -> dict:
    """The JSON Schema of a record as its channel's first message has it: objects with
    their properties, arrays with the schema of their first item, numbers, strings and
    booleans; a null allows anything (a value that is None at first may be set later)."""
    if isinstance(value, dict):
        s = {"type": "object", "properties": {k: json_schema(v) for k, v in value.items()}}
    elif isinstance(value, list):
        s = {"type": "array", "items": json_schema(value[0]) if value else {}}
    elif isinstance(value, bool):
        s = {"type": "boolean"}
    elif isinstance(value, int | float):
        s = {"type": "number"}
    elif isinstance(value, str):
        s = {"type": "string"}
    else:
        s = {}
    if title is not None:
        s = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, **s}
    return s


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


def summarize(path: str | Path) -> dict:
    """Topics, message counts, time span, the scenario and the summary record of an MCAP
    log, a cut-off one too (``uvms.run_log.RunLog.describe``)."""
    from uvms.run_log import RunLog

    return RunLog(path).describe()
