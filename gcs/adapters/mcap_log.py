"""run.mcap: the run as Foxglove (and any MCAP reader) opens it.

One :class:`McapLog` per run, handed to the station driver as one of its ``loggers``:
:meth:`McapLog.cycle` after every GCS cycle, :meth:`McapLog.event` for every mission
event. Every channel is JSON (message encoding ``json``, schema encoding
``jsonschema``), the pairing Foxglove decodes without plugins:

===========================  ==========================  =================================
topic                        schema                      content
===========================  ==========================  =================================
``/mocap/<body>``            ``foxglove.PoseInFrame``    each pose sample the cycle ingested
                                                         (timestamp: the sender's mid-exposure stamp)
``/estimate/<body>``         ``foxglove.PoseInFrame``    the fused estimate (position, heading)
``/truth/<vehicle>``         ``foxglove.PoseInFrame``    the simulator's truth (simulation only)
``/reference/<uav>``         ``tandem.Reference``        the formation reference x_RF (eq. 5)
``/setpoint/<uav>``          ``tandem.AttitudeSetpoint`` roll, pitch, yaw, thrust sent
``/drive``                   ``tandem.Drive``            the UGV command, one per cycle
``/phase``                   ``tandem.Phase``            the mission phase, at each change
``/events``                  ``tandem.Event``            every mission event (events.jsonl's rows)
``/path``                    ``foxglove.SceneUpdate``    the planned path as a line strip, once
``/scene``                   ``foxglove.SceneUpdate``    a box for the UGV, a quadrotor per UAV
                                                         (frame-locked to their /tf frames), 2 Hz
``/tf``                      ``foxglove.FrameTransforms`` world -> each body (estimate), and
                                                         world -> ``<body>_truth``
===========================  ==========================  =================================

The Foxglove schemas are written here as the subset of fields used, with the field
names of Foxglove's published JSON schemas (foxglove.SceneUpdate, FrameTransforms,
PoseInFrame); Foxglove picks its built-in renderers by schema name.

Log time is the cycle's time in ns on the run's own clock (monotonic on a host,
simulated in ``tandem simulate``). The file is written incrementally and survives a
SIGKILL: the writer is chunked, every ``FLUSH_EVERY_S`` of run time the open chunk is
closed and the bytes reach the file in a single ``os.write`` (:class:`_AppendFile`), so
the file always ends on a record boundary. A file cut short has no summary or footer;
:func:`mcap.reader.make_reader` then reads it linearly (tested with a SIGKILL).

Set ``TANDEM_MCAP=0`` to run without it (the bench's on/off figure).
"""

from __future__ import annotations

import logging
import math
import os
import pathlib
from collections import deque
from collections.abc import Sequence

import msgspec
from mcap.data_stream import RecordBuilder
from mcap.records import DataEnd, Footer
from mcap.writer import CompressionType, Writer

from gcs.config import Config
from gcs.core.control.trajectory import Path
from gcs.core.frames import quat_from_euler
from gcs.core.mission import Event

log = logging.getLogger("tandem.mcap")

FLUSH_EVERY_S = 0.5
"""Run time between flushes: what a SIGKILL may lose."""
CHUNK_SIZE_B = 256 * 1024
"""A chunk also closes at this size (a flush usually closes it first)."""
SCENE_EVERY_S = 0.5
PATH_POINTS_MAX = 400
"""The path's line strip is decimated to about this many points (the path is dense)."""

UGV_BOX_M = (0.43, 0.19, 0.18)
"""QCar-sized body box (length, width, height), drawn ahead of the rear-axle pose."""

_enc = msgspec.json.Encoder()
MCAP0_MAGIC = b"\x89MCAP0\r\n"
"""The magic that opens and closes every MCAP file (the MCAP specification)."""


def mcap_enabled() -> bool:
    """False when ``TANDEM_MCAP=0``: the run writes no run.mcap (bench on/off)."""
    return os.environ.get("TANDEM_MCAP", "1").strip() not in ("0", "false", "no", "off")


def run_loggers(out_dir: str | pathlib.Path, cfg: Config, *, planned: Path | None = None,
                background: bool = False) -> list:
    """The station driver's extra loggers for a run folder: ``[McapLog]`` or ``[]``."""
    if not mcap_enabled():
        return []
    return [McapLog(pathlib.Path(out_dir) / "run.mcap", cfg, planned=planned, background=background)]


# --- schemas ---------------------------------------------------------------------------

_NUM = {"type": "number"}
_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}}}
_VEC3 = {"type": "object", "title": "foxglove.Vector3", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_QUAT = {"type": "object", "title": "foxglove.Quaternion", "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}}
_POSE = {"type": "object", "title": "foxglove.Pose", "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {"type": "object", "title": "foxglove.Color", "properties": {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM}}


def _obj(title: str, props: dict, description: str = "") -> dict:
    return {"title": title, "description": description, "type": "object", "properties": props}


_SCHEMAS: dict[str, dict] = {
    "foxglove.PoseInFrame": _obj("foxglove.PoseInFrame", {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE}, "A timestamped pose in a named frame"),
    "foxglove.FrameTransforms": _obj("foxglove.FrameTransforms", {
        "transforms": {"type": "array", "items": _obj("foxglove.FrameTransform", {
            "timestamp": _TIME, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
            "translation": _VEC3, "rotation": _QUAT})}}, "An array of FrameTransform messages"),
    "foxglove.SceneUpdate": _obj("foxglove.SceneUpdate", {
        "deletions": {"type": "array", "items": _obj("foxglove.SceneEntityDeletion", {
            "timestamp": _TIME, "type": {"type": "integer"}, "id": {"type": "string"}})},
        "entities": {"type": "array", "items": _obj("foxglove.SceneEntity", {
            "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
            "lifetime": _TIME, "frame_locked": {"type": "boolean"},
            "cubes": {"type": "array", "items": _obj("foxglove.CubePrimitive", {
                "pose": _POSE, "size": _VEC3, "color": _COLOR})},
            "spheres": {"type": "array", "items": _obj("foxglove.SpherePrimitive", {
                "pose": _POSE, "size": _VEC3, "color": _COLOR})},
            "cylinders": {"type": "array", "items": _obj("foxglove.CylinderPrimitive", {
                "pose": _POSE, "size": _VEC3, "bottom_scale": _NUM, "top_scale": _NUM, "color": _COLOR})},
            "lines": {"type": "array", "items": _obj("foxglove.LinePrimitive", {
                "type": {"type": "integer", "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST"},
                "pose": _POSE, "thickness": _NUM, "scale_invariant": {"type": "boolean"},
                "points": {"type": "array", "items": _obj("foxglove.Point3", {"x": _NUM, "y": _NUM, "z": _NUM})},
                "color": _COLOR})},
        })}}, "An update to the entities displayed in a 3D scene"),
    "tandem.Reference": _obj("tandem.Reference", {
        "x_m": _NUM, "y_m": _NUM, "z_m": _NUM}, "Formation reference x_RF in world ENU (eq. 5), m"),
    "tandem.AttitudeSetpoint": _obj("tandem.AttitudeSetpoint", {
        "roll_rad": _NUM, "pitch_rad": _NUM, "yaw_rad": _NUM,
        "thrust": {"type": "number", "description": "normalised collective thrust 0..1"}},
        "The attitude setpoint sent to the UAV (ENU angles; NED only on the wire)"),
    "tandem.Drive": _obj("tandem.Drive", {
        "speed_mps": _NUM, "steer_rad": _NUM,
        "s_ref_m": {"type": "number", "description": "arc length of the time-parameterised reference"}},
        "The UGV's speed/steering command of one cycle"),
    "tandem.Phase": _obj("tandem.Phase", {"phase": {"type": "string"}}, "The mission phase (written at each change)"),
    "tandem.Event": {**_obj("tandem.Event", {"t_s": _NUM, "kind": {"type": "string"}},
                            "A mission event: one events.jsonl row"), "additionalProperties": True},
}


# --- helpers ---------------------------------------------------------------------------

def _time(t_ns: int) -> dict:
    t_ns = max(0, int(t_ns))
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _vec(p: Sequence[float]) -> dict:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _quat(q_wxyz: Sequence[float]) -> dict:
    # Foxglove's order is x, y, z, w; ours is wxyz (frames.py): converted here only.
    return {"x": float(q_wxyz[1]), "y": float(q_wxyz[2]), "z": float(q_wxyz[3]), "w": float(q_wxyz[0])}


def _pose(p: Sequence[float], q_wxyz: Sequence[float]) -> dict:
    return {"position": _vec(p), "orientation": _quat(q_wxyz)}


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


def _finite(values: Sequence[float]) -> bool:
    return all(v is not None and math.isfinite(v) for v in values)


_IDENT = (1.0, 0.0, 0.0, 0.0)


def _provisional_tail() -> bytes:
    """DataEnd + a Footer with no summary + the closing magic: what makes the bytes
    written so far a complete MCAP file. Readers that seek (``make_reader`` on a file)
    need a footer; with ``summary_start`` 0 they read the data section linearly."""
    b = RecordBuilder()
    DataEnd(data_section_crc=0).write(b)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
    return bytes(b.end()) + MCAP0_MAGIC


class _AppendFile:
    """The writer's output stream: bytes gather in memory and reach the file in one
    ``os.pwrite`` per :meth:`flush`, each followed by a provisional tail (DataEnd,
    footer, magic) that the next flush overwrites. A process killed at any moment
    leaves a file that ends where a flush ended, closed by that tail: a valid MCAP
    file without a summary, never one cut in the middle of a chunk."""

    _TAIL = _provisional_tail()

    def __init__(self, path: pathlib.Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._buf = bytearray()
        self._pos = 0
        self.final = False
        """Set before the writer's own summary and footer: no provisional tail after them."""

    def write(self, data) -> int:
        self._buf += data
        return len(data)

    def tell(self) -> int:
        return self._pos + len(self._buf)

    def seekable(self) -> bool:
        return False

    def flush(self) -> None:
        if not self._buf and self._pos:
            return  # nothing new: the tail written last time still closes the file
        payload = bytes(self._buf) if self.final else bytes(self._buf) + self._TAIL
        view, at = memoryview(payload), self._pos
        while view:
            n = os.pwrite(self._fd, view, at)
            view, at = view[n:], at + n
        self._pos += len(self._buf)
        self._buf = bytearray()
        if self.final:
            # The final tail (summary, footer) is never shorter than the provisional one,
            # but cut the file at its end in any case.
            os.ftruncate(self._fd, self._pos)

    def close(self) -> None:
        if self._fd >= 0:
            try:
                self.flush()
            finally:
                os.close(self._fd)
                self._fd = -1


class McapLog:
    """run.mcap of one run. Step signature: ``cycle(t_s, samples, out, row)`` after
    every GCS cycle (the :class:`~gcs.processes.driver.PoseSample` list it ingested, its
    :class:`~gcs.core.station.StationOutput`, its ``tandem.telemetry.v1`` row);
    ``event(ev)`` per mission event; ``close()`` writes the summary and footer.

    ``background=True`` (the wall-clock GCS): the hooks only queue what they were given
    (the cycle's objects are not mutated afterwards) and the owner's loop encodes and
    writes them with :meth:`pump` in the time it waits for the next frame, one item at
    a time, so the cost on the cycle is a deque append. No writer thread: a thread of
    its own took the GIL whenever the loop released it (a sendto, a Zenoh put) and
    the cycle waited for it back (issue 12). ``False`` (``tandem simulate``): written
    in the call, so a run stays deterministic and single-threaded.
    """

    def __init__(self, path: str | pathlib.Path, cfg: Config, *, planned: Path | None = None,
                 background: bool = False) -> None:
        self.path = pathlib.Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.cfg = cfg
        self.ugv = cfg.ugv.name
        self.uavs = [f.name for f in cfg.team.followers]
        self.bodies = [self.ugv, *self.uavs]
        tr = cfg.trajectory
        self._planned = planned if planned is not None else Path.from_waypoints(tr.waypoints_m, spacing_m=tr.spacing_m)
        self._arm_m = float(cfg.uav.airframe.arm_length_m)
        self._file = _AppendFile(self.path)
        # LZ4: cheap on the loop (zstd costs more CPU per chunk for little gain here).
        self._w = Writer(self._file, chunk_size=CHUNK_SIZE_B, compression=CompressionType.LZ4)
        self._w.start(profile="", library="tandem")
        self._file.flush()  # the header (and a closing tail) on disk before the first cycle
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self._last_t_ns = 0
        self._next_flush_ns: int | None = None
        self._next_scene_ns: int | None = None
        self._phase: str | None = None
        self._path_written = False
        self._closed = False
        self.messages = 0
        self.errors = 0
        """Items the writer failed on (logged, counted, skipped: the run goes on)."""
        for body in self.bodies:
            self._channel(f"/mocap/{body}", "foxglove.PoseInFrame")
            self._channel(f"/estimate/{body}", "foxglove.PoseInFrame")
        for name in self.uavs:
            self._channel(f"/reference/{name}", "tandem.Reference")
            self._channel(f"/setpoint/{name}", "tandem.AttitudeSetpoint")
        for topic, schema in (("/drive", "tandem.Drive"), ("/phase", "tandem.Phase"), ("/events", "tandem.Event"),
                              ("/path", "foxglove.SceneUpdate"), ("/scene", "foxglove.SceneUpdate"),
                              ("/tf", "foxglove.FrameTransforms")):
            self._channel(topic, schema)
        self._q: deque | None = deque() if background else None

    # --- writer plumbing -----------------------------------------------------------

    def _channel(self, topic: str, schema: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schema_ids.get(schema)
            if sid is None:
                sid = self._w.register_schema(name=schema, encoding="jsonschema", data=_enc.encode(_SCHEMAS[schema]))
                self._schema_ids[schema] = sid
            cid = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = cid
            self._seq[cid] = 0
        return cid

    def _put(self, topic: str, t_ns: int, msg: dict, schema: str | None = None) -> None:
        cid = self._channels.get(topic)
        if cid is None:  # a body first seen mid-run (truth of a vehicle the config names)
            cid = self._channel(topic, schema or "foxglove.PoseInFrame")
        self._seq[cid] += 1
        self._w.add_message(cid, log_time=t_ns, data=_enc.encode(msg), publish_time=t_ns, sequence=self._seq[cid])
        self.messages += 1

    # --- the hooks -----------------------------------------------------------------

    def cycle(self, t_s: float, samples, out, row: dict | None) -> None:
        if self._closed:
            return
        if self._q is not None:
            self._q.append((self._cycle, (t_s, samples, out, row)))
        else:
            self._guarded(self._cycle, (t_s, samples, out, row))

    def event(self, ev: Event) -> None:
        if self._closed:
            return
        if self._q is not None:
            self._q.append((self._event, (ev,)))
        else:
            self._guarded(self._event, (ev,))

    @property
    def pending(self) -> int:
        """Items queued by the hooks and not yet written (``background=True``)."""
        return len(self._q) if self._q is not None else 0

    def pump(self, max_items: int = 1) -> int:
        """Write up to ``max_items`` queued items (oldest first); returns how many. The
        owner calls it when it has nothing more urgent to do; an item is one cycle's
        messages (~0.1 ms), so a frame arriving meanwhile waits at most that long."""
        q = self._q
        n = 0
        while q and n < max_items:
            self._guarded(*q.popleft())
            n += 1
        return n

    def _guarded(self, fn, args) -> None:
        try:
            fn(*args)
        except Exception:  # a log must never stop the run
            self.errors += 1
            if self.errors <= 3:
                log.exception("run.mcap: an item could not be written")

    def _cycle(self, t_s: float, samples, out, row: dict | None) -> None:
        t_ns = int(round(t_s * 1e9))
        self._last_t_ns = t_ns
        if self._next_flush_ns is None:
            self._next_flush_ns = t_ns + int(FLUSH_EVERY_S * 1e9)
            self._next_scene_ns = t_ns
        if not self._path_written:
            self._path_written = True
            self._put("/path", t_ns, self._path_scene(t_ns))
        for p in samples:
            if p.body in self.bodies and _finite(p.position_m) and _finite(p.quaternion_wxyz):
                self._put(f"/mocap/{p.body}", t_ns,
                          {"timestamp": _time(p.t_ns), "frame_id": "world", "pose": _pose(p.position_m, p.quaternion_wxyz)})
        phase = str(out.phase)
        if phase != self._phase:
            self._phase = phase
            self._put("/phase", t_ns, {"phase": phase})
        self._put("/drive", t_ns, {"speed_mps": out.drive.speed_mps, "steer_rad": out.drive.steer_rad,
                                    "s_ref_m": out.ugv_s_ref_m})
        for name, v in out.followers.items():
            if v.setpoint is not None:
                s = v.setpoint
                self._put(f"/setpoint/{name}", t_ns, {"roll_rad": s.roll_rad, "pitch_rad": s.pitch_rad,
                                                       "yaw_rad": s.yaw_rad, "thrust": s.thrust},
                          "tandem.AttitudeSetpoint")
            if v.reference is not None:
                x, y, z = v.reference.position_m
                self._put(f"/reference/{name}", t_ns, {"x_m": x, "y_m": y, "z_m": z}, "tandem.Reference")
        tfs = []
        stamp = _time(t_ns)
        if row is not None:
            for body, (x, y, z, yaw) in row.get("est", {}).items():
                pose = _pose((x, y, z), quat_from_euler(0.0, 0.0, yaw))
                self._put(f"/estimate/{body}", t_ns, {"timestamp": stamp, "frame_id": "world", "pose": pose})
                tfs.append({"timestamp": stamp, "parent_frame_id": "world", "child_frame_id": body,
                            "translation": pose["position"], "rotation": pose["orientation"]})
            for body, (x, y, z, r, p, yaw) in row.get("truth", {}).items():
                pose = _pose((x, y, z), quat_from_euler(r, p, yaw))
                self._put(f"/truth/{body}", t_ns, {"timestamp": stamp, "frame_id": "world", "pose": pose})
                tfs.append({"timestamp": stamp, "parent_frame_id": "world", "child_frame_id": f"{body}_truth",
                            "translation": pose["position"], "rotation": pose["orientation"]})
        if tfs:
            self._put("/tf", t_ns, {"transforms": tfs})
        if t_ns >= self._next_scene_ns:
            self._next_scene_ns = t_ns + int(SCENE_EVERY_S * 1e9)
            self._put("/scene", t_ns, self._team_scene(t_ns))
        if t_ns >= self._next_flush_ns:
            self._next_flush_ns = t_ns + int(FLUSH_EVERY_S * 1e9)
            self.flush()

    def _event(self, ev: Event) -> None:
        from gcs.adapters.recorder import _clean, event_row

        t_ns = int(round(ev.t_s * 1e9))
        self._put("/events", t_ns, _clean(event_row(ev.t_s, ev.kind, ev.data)))

    def flush(self) -> None:
        """Close the open chunk and put it on disk (one write)."""
        self._w.flush()

    def close(self) -> None:
        """Write what is queued, then the summary and footer; close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._q is not None:
                self.pump(len(self._q))
            self._file.final = True
            self._w.finish()
        finally:
            self._file.close()

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the 3D scene --------------------------------------------------------------

    def _path_scene(self, t_ns: int) -> dict:
        x, y = self._planned.x_m, self._planned.y_m
        step = max(1, len(x) // PATH_POINTS_MAX)
        idx = list(range(0, len(x), step))
        if idx[-1] != len(x) - 1:
            idx.append(len(x) - 1)
        pts = [{"x": float(x[i]), "y": float(y[i]), "z": 0.0} for i in idx]
        return {"deletions": [], "entities": [{
            "timestamp": _time(t_ns), "frame_id": "world", "id": "path", "lifetime": _time(0),
            "frame_locked": False,
            "lines": [{"type": 0, "pose": _pose((0, 0, 0), _IDENT), "thickness": 0.02, "scale_invariant": False,
                       "points": pts, "color": _color(0.1, 0.1, 0.1, 0.8)}],
        }]}

    def _team_scene(self, t_ns: int) -> dict:
        """The UGV's box and each UAV's quadrotor, locked to their /tf frames, so they
        move with the transforms between scene messages."""
        stamp = _time(t_ns)
        L, W, H = UGV_BOX_M
        wb = float(self.cfg.ugv.wheelbase_m)
        ents = [{
            "timestamp": stamp, "frame_id": self.ugv, "id": self.ugv, "lifetime": _time(0), "frame_locked": True,
            # The pose is the rear axle's at body height: the box centre is half a wheelbase ahead.
            "cubes": [{"pose": _pose((0.5 * wb, 0.0, 0.0), _IDENT), "size": _vec((L, W, H)),
                       "color": _color(0.85, 0.2, 0.15, 0.9)}],
        }]
        a = self._arm_m
        d = 2.0 * a
        diag = math.sqrt(0.5)
        arms = [
            {"pose": _pose((0, 0, 0), quat_from_euler(0, 0, math.pi / 4)), "size": _vec((d, 0.02, 0.01)),
             "color": _color(0.2, 0.2, 0.2)},
            {"pose": _pose((0, 0, 0), quat_from_euler(0, 0, -math.pi / 4)), "size": _vec((d, 0.02, 0.01)),
             "color": _color(0.2, 0.2, 0.2)},
        ]
        rotors = [
            {"pose": _pose((sx * a * diag, sy * a * diag, 0.015), _IDENT), "size": _vec((0.5 * a, 0.5 * a, 0.005)),
             "bottom_scale": 1.0, "top_scale": 1.0, "color": _color(0.1, 0.4, 0.9, 0.7)}
            for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1))
        ]
        for name in self.uavs:
            ents.append({"timestamp": stamp, "frame_id": name, "id": name, "lifetime": _time(0), "frame_locked": True,
                         "cubes": arms, "cylinders": rotors})
        return {"deletions": [], "entities": ents}
