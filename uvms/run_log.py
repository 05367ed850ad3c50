"""Reading run logs back, for scripts, notebooks and ``uvms log``: a run's scenario, its
summary, its topics and any topic as a pandas table; a campaign folder's trials. A log cut
off by a crash has no summary section and its last chunk is lost, but a streaming read
recovers every message written before it: :func:`open_run` reads what is there and says
the log was truncated and up to which time, and :func:`recover` rewrites it as a
complete, indexed MCAP.

Tables (``RunLog.table``): the index is the log time in seconds (``t_s``); JSON records'
nested fields are flattened to ``a.b`` columns, lists of numbers to ``name[i]``; poses
(foxglove.PoseInFrame) give ``x_m, y_m, z_m`` and ``roll_rad, pitch_rad, yaw_rad`` (of the
frame in its parent, the ``frame_id``) beside the quaternion; frame transforms a row per
transform with its ``child_frame_id``; point clouds a row per point (``x_m, y_m, z_m`` and
their extra fields, in the cloud's frame).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from uvms.errors import UserError


def _stream(path: Path, state: dict):
    """Every record a streaming read of ``path`` gets; ``state['footer']`` set when the
    file ends with its footer (not cut off), ``state['error']`` what stopped the read."""
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if type(rec).__name__ == "Footer":
                    state["footer"] = True
                yield rec
        except Exception as e:  # EndOfFile, a bad magic, a cut record: what was read stays
            state["error"] = type(e).__name__ + (f": {e}" if str(e) else "")


def _messages(path: Path, state: dict):
    """(schema or None, channel, message record) of every message a streaming read gets."""
    schemas, channels = {}, {}
    for rec in _stream(path, state):
        kind = type(rec).__name__
        if kind == "Schema":
            schemas[rec.id] = rec
        elif kind == "Channel":
            channels[rec.id] = rec
        elif kind == "Message" and rec.channel_id in channels:
            ch = channels[rec.channel_id]
            yield schemas.get(ch.schema_id), ch, rec


class RunLog:
    """One run's MCAP log, read once for its topics, time span, scenario and summary."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise UserError(f"{self.path}: no such log")
        self.topics: Counter = Counter()
        self.start_s = self.end_s = None
        self.scenario = self.summary = None
        state = {"footer": False, "error": None}
        channels = {}
        n, header = 0, False
        for rec in _stream(self.path, state):
            kind = type(rec).__name__
            header = header or kind == "Header"
            if kind == "Channel":
                channels[rec.id] = rec.topic
            elif kind == "Message":
                n += 1
                topic = channels.get(rec.channel_id, "?")
                self.topics[topic] += 1
                t = rec.log_time * 1e-9
                self.start_s = t if self.start_s is None else min(self.start_s, t)
                self.end_s = t if self.end_s is None else max(self.end_s, t)
                if topic in ("/scenario", "/summary"):
                    setattr(self, topic[1:], json.loads(rec.data))
        if not header:
            raise UserError(f"{self.path}: not a readable MCAP log ({state['error']})")
        self.truncated = not state["footer"]
        self.error = state["error"]

    @property
    def messages(self) -> int:
        return sum(self.topics.values())

    def describe(self) -> dict:
        """What ``uvms log summary`` prints (and the recover hint for a truncated log)."""
        d = {
            "path": str(self.path),
            "topics": dict(sorted(self.topics.items())),
            "messages": self.messages,
            "start_s": self.start_s,
            "end_s": self.end_s,
            "duration_s": None if self.start_s is None else self.end_s - self.start_s,
            "truncated": self.truncated,
            "scenario": self.scenario,
            "summary": self.summary,
        }
        if self.truncated:
            d["note"] = (
                f"the log was cut off (no summary section; {self.error or 'no footer'}): "
                f"read up to t = {self.end_s if self.end_s is not None else 0:.2f} s; "
                f"uvms log recover {self.path} --out FIXED.mcap rewrites it whole"
            )
        return d

    def read(self, topic: str) -> Iterator[tuple[float, object]]:
        """(t in s, decoded message) of ``topic`` in log order: a dict for JSON, the
        protobuf message otherwise."""
        for _, t, msg in self.read_many([topic]):
            yield t, msg

    def read_many(self, topics) -> Iterator[tuple[str, float, object]]:
        """(topic, t in s, decoded message) of every message of ``topics``, in log order,
        in one pass over the file (each chunk decompressed once)."""
        from mcap_protobuf.decoder import DecoderFactory

        factory, wanted, decoders = DecoderFactory(), set(topics), {}

        def decode(schema, ch, data):
            if ch.message_encoding == "json":
                return json.loads(data)
            if ch.id not in decoders:
                decoders[ch.id] = factory.decoder_for(ch.message_encoding, schema)
            return decoders[ch.id](data)

        if not self.truncated:  # indexed: only the chunks that hold the topics
            from mcap.reader import make_reader

            with open(self.path, "rb") as f:
                for schema, ch, m in make_reader(f).iter_messages(topics=sorted(wanted)):
                    yield ch.topic, m.log_time * 1e-9, decode(schema, ch, m.data)
            return
        for schema, ch, rec in _messages(self.path, {}):
            if ch.topic in wanted:
                yield ch.topic, rec.log_time * 1e-9, decode(schema, ch, rec.data)

    def table(self, topic: str):
        """``topic`` as a pandas DataFrame indexed by ``t_s`` (see the module docstring)."""
        return self.tables([topic])[topic]

    def tables(self, topics=None) -> dict:
        """{topic: its :meth:`table`} of ``topics`` (default: every topic), read in one pass."""
        import pandas as pd

        topics = sorted(self.topics) if topics is None else list(topics)
        for topic in topics:
            if topic not in self.topics:
                known = ", ".join(sorted(self.topics))
                raise UserError(f"{self.path}: no topic {topic!r} (topics: {known})")
        rows = {t: ([], [], []) for t in topics}  # (rows, times, blocks)
        for topic, t, msg in self.read_many(topics):
            r, times, blocks = rows[topic]
            block = _block(msg)
            if block is None:
                r.append(_row(msg))
                times.append(t)
            else:
                blocks.append(block.set_index(pd.Index(np.full(len(block), t), name="t_s")))
        out = {}
        for topic, (r, times, blocks) in rows.items():
            df = pd.concat(blocks) if blocks else pd.DataFrame(r, index=pd.Index(times, name="t_s"))
            if {"qw", "qx", "qy", "qz"} <= set(df.columns):
                df["roll_rad"], df["pitch_rad"], df["yaw_rad"] = rpy_from_quaternions(
                    df[["qw", "qx", "qy", "qz"]].to_numpy(float)
                )
            out[topic] = df
        return out


def rpy_from_quaternions(q: np.ndarray):
    """Roll, pitch, yaw (rad; Drake's RollPitchYaw: R = Rz(yaw) Ry(pitch) Rx(roll)) of
    quaternions (n, 4: w, x, y, z; normalised here)."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, name + "."))
        elif isinstance(v, list) and v and all(isinstance(x, int | float) for x in v):
            out.update({f"{name}[{i}]": x for i, x in enumerate(v)})
        elif isinstance(v, list):
            nested = any(isinstance(x, dict | list) for x in v)
            out[name] = json.dumps(v) if nested else ", ".join(map(str, v))
        else:
            out[name] = v
    return out


def _pose(position, orientation) -> dict:
    return {
        "x_m": position.x, "y_m": position.y, "z_m": position.z,
        "qw": orientation.w, "qx": orientation.x, "qy": orientation.y, "qz": orientation.z,
    }  # fmt: skip


def _row(msg) -> dict:
    """The table row of a message that makes one."""
    if isinstance(msg, dict):
        return _flatten(msg)
    if type(msg).DESCRIPTOR.full_name == "foxglove.PoseInFrame":
        return {"frame_id": msg.frame_id, **_pose(msg.pose.position, msg.pose.orientation)}
    from google.protobuf.json_format import MessageToDict

    return _flatten(MessageToDict(msg, preserving_proto_field_name=True))


def _block(msg):
    """The rows of a message that makes several (transforms, clouds) as a DataFrame; None
    for the others."""
    import pandas as pd

    if isinstance(msg, dict):
        return None
    name = type(msg).DESCRIPTOR.full_name
    if name == "foxglove.FrameTransforms":
        return pd.DataFrame(
            [{"parent_frame_id": tf.parent_frame_id, "child_frame_id": tf.child_frame_id,
              **_pose(tf.translation, tf.rotation)} for tf in msg.transforms]
        )  # fmt: skip
    if name == "foxglove.PointCloud":
        names = [f.name for f in msg.fields]
        a = np.frombuffer(msg.data, np.float32).reshape(-1, msg.point_stride // 4)
        units = {"x": "x_m", "y": "y_m", "z": "z_m"}
        df = pd.DataFrame({units.get(n, n): a[:, i] for i, n in enumerate(names)})
        df.insert(0, "frame_id", msg.frame_id)
        return df
    return None


class CampaignLog:
    """A campaign folder (uvms campaign): its aggregate, its trials' table and each
    trial's kept run log."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.summary = json.loads((self.path / "summary.json").read_text())
        self.scenario = json.loads((self.path / "campaign.json").read_text()).get("scenario")
        self.truncated = False

    def trials(self):
        """The trials as a pandas DataFrame (DIR/trials.parquet), indexed by trial."""
        import pandas as pd

        return pd.read_parquet(self.path / "trials.parquet").set_index("trial")

    def trial(self, k: int) -> RunLog:
        log = self.path / "trials" / str(k) / "run.mcap"
        if not log.is_file():
            raise UserError(f"{self.path}: trial {k} kept no run.mcap (see --keep-logs)")
        return RunLog(log)


def open_run(path: str | Path) -> RunLog | CampaignLog:
    """A run's log (a run.mcap, or a run's folder holding one) or a campaign's folder."""
    path = Path(path)
    if path.is_dir():
        if (path / "trials.parquet").is_file() and (path / "campaign.json").is_file():
            return CampaignLog(path)
        if (path / "run.mcap").is_file():
            return RunLog(path / "run.mcap")
        raise UserError(f"{path}: neither a run's folder (run.mcap) nor a campaign's")
    return RunLog(path)


def recover(path: str | Path, out: str | Path) -> dict:
    """Rewrite the log ``path`` (truncated or not) as a complete, indexed MCAP ``out``
    holding every message a streaming read gets. Returns {messages, end_s, truncated}."""
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapWriter

    path, out = Path(path), Path(out)
    if not path.is_file():
        raise UserError(f"{path}: no such log")
    if out.resolve() == path.resolve():
        raise UserError("--out must be another file than the log")
    state = {"footer": False, "error": None}
    n, end = 0, None
    schema_ids, channel_ids = {}, {}
    with open(out, "wb") as f:
        w = McapWriter(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="uvms recover")
        for s, ch, rec in _messages(path, state):
            if ch.id not in channel_ids:
                sid = 0
                if s is not None:
                    if s.id not in schema_ids:
                        schema_ids[s.id] = w.register_schema(s.name, s.encoding, s.data)
                    sid = schema_ids[s.id]
                channel_ids[ch.id] = w.register_channel(
                    ch.topic, ch.message_encoding, sid, dict(ch.metadata)
                )
            w.add_message(channel_ids[ch.id], rec.log_time, rec.data, rec.publish_time,
                          rec.sequence)  # fmt: skip
            n += 1
            end = rec.log_time * 1e-9
        w.finish()
    return {"messages": n, "end_s": end, "truncated": not state["footer"], "out": str(out)}
