"""MCAP log reader and writer: protobuf encoding, zstd chunks, crash recovery.

Every ballcal log (a capture, a centres log, a calibration log) is an MCAP
file with protobuf messages and the rig YAML stored inside it (metadata record
``ballcal.rig`` and attachment ``rig.yaml``), so a log describes itself.

* :class:`LogWriter` streams messages into 1 MiB zstd chunks and flushes the
  open chunk on a schedule (default every 1 s), so a crash loses at most that
  much; with ``reproducible=True`` it reads no clock (chunks close by size only, the
  rig attachment's times are 0), so the same messages give the same bytes. With
  ``atomic=True`` it writes a temporary ``PATH.<random>.partial``
  created exclusively beside ``PATH`` (:func:`schemas.safeio.create_temp`: never a
  pre-existing file or symlink, never shared with a concurrent writer) and renames
  it onto ``PATH`` on a clean close, so a failed stage never leaves an output that
  looks complete.
* :func:`open_log` reads with bounded memory (chunk by chunk), filtered by
  topic and time range. A file truncated by a crash is detected and read in
  recovery mode: every complete message is returned (complete chunks, plus the
  complete messages of a cut chunk), and :attr:`LogReader.recovery` says how
  many bytes were lost and how many messages were salvaged.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import struct
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol

from ballcal.schemas.errors import SchemaError
from ballcal.schemas.rig import Rig, dump_rig, parse_rig
from ballcal.schemas.safeio import create_temp
from ballcal.schemas.topics import LOG_METADATA, RIG_ATTACHMENT, RIG_METADATA


class ProtoMessage(Protocol):
    """The part of a protobuf message class the log helpers use."""

    DESCRIPTOR: Any

    def SerializeToString(self, **kwargs: Any) -> bytes: ...  # noqa: N802

    def ParseFromString(self, data: bytes) -> Any: ...  # noqa: N802


def message_classes() -> dict[str, type[Any]]:
    """Schema full name -> protobuf class for every message type ballcal writes."""
    from foxglove_schemas_protobuf import (
        CameraCalibration_pb2,
        CompressedImage_pb2,
        FrameTransform_pb2,
        FrameTransforms_pb2,
        ImageAnnotations_pb2,
        LaserScan_pb2,
        Log_pb2,
        PointCloud_pb2,
        RawImage_pb2,
    )

    from ballcal.schemas.gen import ballcal_pb2

    classes: list[type[Any]] = [
        CameraCalibration_pb2.CameraCalibration,
        CompressedImage_pb2.CompressedImage,
        RawImage_pb2.RawImage,
        FrameTransform_pb2.FrameTransform,
        FrameTransforms_pb2.FrameTransforms,
        ImageAnnotations_pb2.ImageAnnotations,
        Log_pb2.Log,
        PointCloud_pb2.PointCloud,
        LaserScan_pb2.LaserScan,
        ballcal_pb2.BallObservation,
        ballcal_pb2.BallGroundTruth,
        ballcal_pb2.Calibration,
        ballcal_pb2.SensorCalibration,
        ballcal_pb2.CaptureSummary,
    ]
    return {c.DESCRIPTOR.full_name: c for c in classes}


@dataclass(frozen=True)
class LogMessage:
    """One decoded message. Times are integer nanoseconds."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    schema_name: str
    message: Any


@dataclass
class RecoveryReport:
    """What was salvaged from a truncated or damaged log (no readable summary)."""

    file_bytes: int
    recovered_bytes: int
    messages_recovered: int = 0
    messages_from_cut_chunk: int = 0
    reason: str = ""
    chunks_skipped: int = 0
    """Damaged stretches skipped before the end (a chunk failing its CRC, or bytes that
    could not be parsed until the next whole chunk)."""
    bytes_skipped: int = 0

    @property
    def lost_bytes(self) -> int:
        """Bytes after the last complete record (the cut chunk's complete messages aside)."""
        return self.file_bytes - self.recovered_bytes

    @property
    def damaged(self) -> bool:
        """True when damaged parts were skipped before the end of the file."""
        return self.chunks_skipped > 0

    def describe(self, path: str | Path) -> str:
        """One line for the user."""
        what = "damaged" if self.damaged else "truncated"
        skipped = (
            f", {self.chunks_skipped} damaged part(s) of {self.bytes_skipped} bytes skipped"
            if self.damaged
            else ""
        )
        return (
            f"{path}: log is {what} ({self.reason}); recovered {self.messages_recovered} "
            f"messages ({self.messages_from_cut_chunk} from the cut chunk){skipped}, "
            f"{self.lost_bytes} of {self.file_bytes} bytes after the last complete record"
        )


class LogWriter:
    """Write a ballcal MCAP log. Use as a context manager.

    ``rig``: stored in the log (metadata + attachment). ``kind``: what the log
    holds (``capture``, ``centres``, ``calibration``), stored with ``extra``
    facts in the ``ballcal.log`` metadata record. ``flush_interval_s``: the open
    chunk is written out at least this often (bounding crash loss). ``reproducible``: no
    wall-clock fact in the file (no timed flush, attachment times 0): the file's bytes
    depend only on what is written (for outputs that must be byte-identical, such as a
    centres log; an atomic writer loses nothing by it, its partial file is never used).
    """

    def __init__(
        self,
        path: str | Path,
        rig: Rig | None = None,
        *,
        kind: str = "capture",
        extra: dict[str, str] | None = None,
        chunk_size_bytes: int = 1024 * 1024,
        compression: str = "zstd",
        flush_interval_s: float = 1.0,
        atomic: bool = False,
        reproducible: bool = False,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        comp = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }
        if compression not in comp:
            raise SchemaError(
                f"{path}: compression {compression!r}: expected one of {', '.join(comp)}"
            )
        self.path = Path(path)
        self._atomic = atomic
        try:
            if atomic:
                fd, self._target = create_temp(self.path)
                self._file = os.fdopen(fd, "wb")
            else:
                self._target = self.path
                self._file = open(self._target, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise SchemaError(f"{self.path}: cannot open for writing: {exc.strerror}") from exc
        self._writer = Writer(
            self._file, chunk_size=chunk_size_bytes, compression=comp[compression]
        )
        self._writer.start(profile="", library="ballcal")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._flush_interval_s = math.inf if reproducible else flush_interval_s
        self._last_flush = time.monotonic()
        self._closed = False
        self.messages_written = 0
        meta = {"kind": kind, **(extra or {})}
        self._writer.add_metadata(LOG_METADATA, meta)
        if rig is not None:
            text = dump_rig(rig)
            digest = hashlib.sha256(text.encode()).hexdigest()
            self._writer.add_metadata(
                RIG_METADATA, {"yaml": text, "name": rig.name, "sha256": digest}
            )
            now_ns = 0 if reproducible else time.time_ns()
            self._writer.add_attachment(
                create_time=now_ns,
                log_time=now_ns,
                name=RIG_ATTACHMENT,
                media_type="application/yaml",
                data=text.encode("utf-8"),
            )

    def _channel(self, topic: str, message: ProtoMessage) -> int:
        full_name = message.DESCRIPTOR.full_name
        known = self._channels.get(topic)
        if known is not None:
            if known[1] != full_name:
                raise SchemaError(
                    f"{self.path}: topic {topic} carries {known[1]}; cannot also write {full_name}"
                )
            return known[0]
        schema_id = self._schemas.get(full_name)
        if schema_id is None:
            from mcap_protobuf.schema import build_file_descriptor_set

            fds = build_file_descriptor_set(type(message))
            schema_id = self._writer.register_schema(
                name=full_name, encoding="protobuf", data=fds.SerializeToString()
            )
            self._schemas[full_name] = schema_id
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding="protobuf", schema_id=schema_id
        )
        self._channels[topic] = (channel_id, full_name)
        return channel_id

    def write(
        self,
        topic: str,
        message: ProtoMessage,
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        """Append one message. ``log_time_ns``: integer nanoseconds."""
        if self._closed:
            raise SchemaError(f"{self.path}: write after close")
        if isinstance(log_time_ns, bool) or not isinstance(log_time_ns, int) or log_time_ns < 0:
            raise SchemaError(
                f"{self.path}: topic {topic}: log_time_ns must be a non-negative int, "
                f"got {log_time_ns!r}"
            )
        channel_id = self._channel(topic, message)
        self._writer.add_message(
            channel_id=channel_id,
            log_time=log_time_ns,
            publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
            data=message.SerializeToString(),
            sequence=self.messages_written & 0xFFFFFFFF,
        )
        self.messages_written += 1
        now = time.monotonic()
        if now - self._last_flush >= self._flush_interval_s:
            self.flush()
            self._last_flush = now

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a metadata record (string values only, as MCAP requires)."""
        self._writer.add_metadata(name, data)

    def flush(self) -> None:
        """Write the open chunk and flush the file (a crash after this loses nothing before it)."""
        self._writer.flush()

    def bytes_written(self) -> int:
        """Bytes in the file so far."""
        return self._file.tell()

    def close(self) -> None:
        """Finish the file (summary, footer); rename into place when atomic."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
            self._file.close()
            if self._atomic:
                os.replace(self._target, self.path)
        except OSError as exc:
            self._file.close()
            if self._atomic:
                self._target.unlink(missing_ok=True)
            raise SchemaError(f"{self.path}: cannot write: {exc.strerror}") from exc

    def abort(self) -> None:
        """Close without completing; an atomic writer deletes its partial file."""
        if self._closed:
            return
        self._closed = True
        try:
            self._file.close()
        finally:
            if self._atomic:
                self._target.unlink(missing_ok=True)

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is not None and self._atomic:
            self.abort()
        else:
            self.close()


# --------------------------------------------------------------------------- reading


@dataclass
class _Channel:
    topic: str
    schema_name: str
    encoding: str


@dataclass
class TopicInfo:
    """A topic of a log: its schema and message count."""

    topic: str
    schema_name: str
    message_count: int


@dataclass
class LogReader:
    """Read a ballcal log. Build with :func:`open_log`."""

    path: Path
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    recovery: RecoveryReport | None = None
    damage: list[str] = field(default_factory=list)
    """One line per damaged part skipped so far by :meth:`messages` (a chunk whose CRC or
    compression fails): filled as the messages are read, so check it after reading."""
    _topics: dict[str, TopicInfo] = field(default_factory=dict)
    _decoders: dict[str, Any] = field(default_factory=dict)

    @property
    def truncated(self) -> bool:
        """True if the file was cut short and is read in recovery mode."""
        return self.recovery is not None

    @property
    def rig(self) -> Rig | None:
        """The rig stored in the log, if any."""
        meta = self.metadata.get(RIG_METADATA)
        if meta is None or "yaml" not in meta:
            return None
        damaged = self.rig_damage
        if damaged:
            raise SchemaError(damaged)
        return parse_rig(meta["yaml"], origin=f"{self.path} (embedded rig)", files_allowed=False)

    @property
    def rig_damage(self) -> str:
        """Why the embedded rig cannot be trusted (its SHA-256 does not match), or "".

        MCAP metadata records carry no CRC: the writer stores the rig's SHA-256 beside it
        (logs written before it have none), so that a changed digit is an error, not a
        silently moved sensor."""
        meta = self.metadata.get(RIG_METADATA)
        if meta is None or "yaml" not in meta or "sha256" not in meta:
            return ""
        if hashlib.sha256(meta["yaml"].encode()).hexdigest() == meta["sha256"]:
            return ""
        return (
            f"{self.path}: the embedded rig is damaged (its SHA-256 does not match the one "
            "written with it); pass the rig YAML explicitly or re-capture"
        )

    def require_rig(self) -> Rig:
        """The embedded rig, or a ``SchemaError`` saying the log has none."""
        rig = self.rig
        if rig is None:
            lost = (
                f" (the log is damaged or truncated, so it may have been lost: "
                f"{self.recovery.reason})"
                if self.recovery is not None
                else ""
            )
            raise SchemaError(
                f"{self.path}: the log carries no rig (metadata '{RIG_METADATA}'){lost}; "
                "pass the rig YAML explicitly"
            )
        return rig

    @property
    def kind(self) -> str:
        """The ``kind`` written by :class:`LogWriter` (``capture``, ``centres``, ...)."""
        return self.metadata.get(LOG_METADATA, {}).get("kind", "")

    def topics(self) -> dict[str, TopicInfo]:
        """Topic -> schema name and message count."""
        return dict(self._topics)

    def require_topics(self, topics: Iterable[str]) -> None:
        """Raise a ``SchemaError`` naming every topic the log lacks."""
        missing = [t for t in topics if t not in self._topics]
        if missing:
            have = ", ".join(sorted(self._topics)) or "none"
            raise SchemaError(f"{self.path}: missing topic(s) {', '.join(missing)}; log has {have}")

    def _decode(self, schema_name: str, encoding: str, schema_data: bytes, data: bytes) -> Any:
        decoder = self._decoders.get(schema_name)
        if decoder is None:
            classes = message_classes()
            cls = classes.get(schema_name)
            if cls is not None:

                def decoder(payload: bytes, cls: Any = cls) -> Any:
                    msg = cls()
                    msg.ParseFromString(payload)
                    return msg
            elif encoding == "protobuf":
                from mcap.records import Schema
                from mcap_protobuf.decoder import DecoderFactory

                factory_decoder = DecoderFactory().decoder_for(
                    "protobuf",
                    Schema(id=0, name=schema_name, encoding="protobuf", data=schema_data),
                )
                if factory_decoder is None:
                    raise SchemaError(f"{self.path}: cannot decode schema {schema_name}")
                decoder = factory_decoder
            else:
                raise SchemaError(
                    f"{self.path}: schema {schema_name} has encoding {encoding!r}; "
                    "ballcal reads protobuf logs (import ROS 2 bags with `ballcal import`)"
                )
            self._decoders[schema_name] = decoder
        try:
            return decoder(data)
        except Exception as exc:  # protobuf raises DecodeError, among others
            raise SchemaError(f"{self.path}: corrupt {schema_name} message: {exc}") from exc

    def messages(
        self,
        topics: Iterable[str] | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[LogMessage]:
        """Decoded messages in log-time order, optionally filtered.

        ``topics``: only these; ``start_ns`` inclusive, ``end_ns`` exclusive
        (integer nanoseconds). Memory stays bounded by the chunk size.
        """
        wanted = None if topics is None else set(topics)
        if self.recovery is None:
            yield from self._messages_indexed(wanted, start_ns, end_ns)
        else:
            yield from self._messages_recovered(wanted, start_ns, end_ns)

    def _messages_indexed(
        self, wanted: set[str] | None, start_ns: int | None, end_ns: int | None
    ) -> Iterator[LogMessage]:
        """Messages through the summary's chunk index, in log-time order (the order of
        ``mcap``'s own reader: log time, then chunk offset, then position in the chunk).

        Every chunk's CRC is checked; a chunk that cannot be read (bad CRC, corrupt
        compression, bad lengths) is skipped and described in :attr:`damage`, never used
        and never a traceback."""
        from mcap._message_queue import make_message_queue
        from mcap.reader import _chunks_matching_topics, make_reader
        from mcap.records import ChunkIndex, Message

        with open(self.path, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
            if summary is None or not summary.chunk_indexes:
                yield from self._messages_unchunked(reader, wanted, start_ns, end_ns)
                return
            queue = make_message_queue(log_time_order=True)
            topics = None if wanted is None else sorted(wanted)
            for chunk_index in _chunks_matching_topics(summary, topics, start_ns, end_ns):
                queue.push(chunk_index)
            while queue:
                item = queue.pop()
                if not isinstance(item, ChunkIndex):
                    yield self._log_message(*item[0])
                    continue
                records = self._read_chunk(f, item)
                if records is None:
                    continue
                for index, rec in enumerate(records):
                    if not isinstance(rec, Message):
                        continue
                    channel = summary.channels.get(rec.channel_id)
                    if channel is None:
                        self._note_damage(item, KeyError(f"unknown channel {rec.channel_id}"))
                        break
                    if wanted is not None and channel.topic not in wanted:
                        continue
                    if start_ns is not None and rec.log_time < start_ns:
                        continue
                    if end_ns is not None and rec.log_time >= end_ns:
                        continue
                    schema = summary.schemas.get(channel.schema_id)
                    queue.push(((schema, channel, rec), item.chunk_start_offset, index))

    def _log_message(self, schema: Any, channel: Any, rec: Any) -> LogMessage:
        name = schema.name if schema is not None else ""
        data = schema.data if schema is not None else b""
        return LogMessage(
            topic=channel.topic,
            log_time_ns=rec.log_time,
            publish_time_ns=rec.publish_time,
            schema_name=name,
            message=self._decode(name, channel.message_encoding, data, rec.data),
        )

    def _messages_unchunked(
        self, reader: Any, wanted: set[str] | None, start_ns: int | None, end_ns: int | None
    ) -> Iterator[LogMessage]:
        kwargs: dict[str, Any] = {"log_time_order": True}
        if start_ns is not None:
            kwargs["starting_at"] = start_ns
        if end_ns is not None:
            kwargs["ending_before"] = end_ns
        try:
            for schema, channel, message in reader.iter_messages(
                topics=None if wanted is None else sorted(wanted), **kwargs
            ):
                yield self._log_message(schema, channel, message)
        except SchemaError:
            raise
        except Exception as exc:
            raise SchemaError(f"{self.path}: unreadable log ({type(exc).__name__}: {exc})") from exc

    def verify(self) -> list[str]:
        """Read every chunk and check its CRC and compression, without decoding messages;
        returns the damage found (one line per bad chunk, also kept in :attr:`damage`).
        A log in recovery mode was checked while it was opened (see :attr:`recovery`)."""
        if self.recovery is not None:
            return []
        from mcap.reader import make_reader

        found: list[str] = []
        with open(self.path, "rb") as f:
            summary = make_reader(f).get_summary()
            for chunk_index in [] if summary is None else summary.chunk_indexes:
                if self._read_chunk(f, chunk_index) is None:
                    found.append(self.damage[-1])
        return found

    def _read_chunk(self, f: Any, chunk_index: Any) -> list[Any] | None:
        """The records of the chunk ``chunk_index`` points to, CRC checked; None (and the
        damage noted) when it cannot be read: zstd/lz4 errors, CRC mismatch, bad lengths."""
        from mcap.data_stream import ReadDataStream
        from mcap.records import Chunk
        from mcap.stream_reader import breakup_chunk

        try:
            f.seek(chunk_index.chunk_start_offset + 1 + 8)
            chunk = Chunk.read(ReadDataStream(f))
            return list(breakup_chunk(chunk, validate_crc=True))
        except Exception as exc:
            self._note_damage(chunk_index, exc)
            return None

    def _note_damage(self, chunk_index: Any, exc: BaseException) -> None:
        start_s = chunk_index.message_start_time * 1e-9
        end_s = chunk_index.message_end_time * 1e-9
        line = (
            f"{self.path}: damaged chunk at byte {chunk_index.chunk_start_offset} skipped "
            f"({type(exc).__name__}: {str(exc)[:80]}); its messages from t = {start_s:.3f} "
            f"to {end_s:.3f} s ({chunk_index.chunk_length} bytes) are lost"
        )
        if line not in self.damage:
            self.damage.append(line)

    def _messages_recovered(
        self, wanted: set[str] | None, start_ns: int | None, end_ns: int | None
    ) -> Iterator[LogMessage]:
        schemas: dict[int, tuple[str, bytes]] = {}
        channels: dict[int, _Channel] = {}
        for rec in _salvage_records(self.path, None):
            kind = type(rec).__name__
            if kind == "Schema":
                schemas[rec.id] = (rec.name, rec.data)
            elif kind == "Channel":
                name = schemas.get(rec.schema_id, ("", b""))[0]
                channels[rec.id] = _Channel(rec.topic, name, rec.message_encoding)
            elif kind == "Message":
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                if wanted is not None and ch.topic not in wanted:
                    continue
                if start_ns is not None and rec.log_time < start_ns:
                    continue
                if end_ns is not None and rec.log_time >= end_ns:
                    continue
                sdata = next((d for sid, (n, d) in schemas.items() if n == ch.schema_name), b"")
                yield LogMessage(
                    topic=ch.topic,
                    log_time_ns=rec.log_time,
                    publish_time_ns=rec.publish_time,
                    schema_name=ch.schema_name,
                    message=self._decode(ch.schema_name, ch.encoding, sdata, rec.data),
                )


def _read_cut_chunk(buf: bytes) -> list[Any]:
    """Complete records inside a chunk whose bytes were cut short.

    Chunk layout (MCAP spec): start u64, end u64, uncompressed size u64,
    crc u32, compression (u32 len + str), records (u64 len + bytes).
    """
    from mcap.records import Channel, Message, Schema

    try:
        off = 8 + 8 + 8 + 4
        (clen,) = struct.unpack_from("<I", buf, off)
        off += 4
        compression = buf[off : off + clen].decode()
        off += clen
        off += 8  # records length
        payload = buf[off:]
        if compression == "zstd":
            import zstandard

            raw = zstandard.ZstdDecompressor().decompressobj().decompress(payload)
        elif compression == "lz4":
            import lz4.frame

            raw = lz4.frame.LZ4FrameDecompressor().decompress(payload)
        elif compression == "":
            raw = payload
        else:
            return []
    except Exception:
        return []
    out: list[Any] = []
    pos = 0
    while pos + 9 <= len(raw):
        opcode = raw[pos]
        (length,) = struct.unpack_from("<Q", raw, pos + 1)
        body = raw[pos + 9 : pos + 9 + length]
        if len(body) < length:
            break
        try:
            if opcode == 0x05:  # Message
                cid, seq, lt, pt = struct.unpack_from("<HIQQ", body, 0)
                out.append(
                    Message(
                        channel_id=cid, sequence=seq, log_time=lt, publish_time=pt, data=body[22:]
                    )
                )
            elif opcode == 0x03:
                out.append(Schema.read(_stream(body)))
            elif opcode == 0x04:
                out.append(Channel.read(_stream(body)))
        except Exception:
            break
        pos += 9 + length
    return out


def _stream(body: bytes) -> Any:
    from mcap.data_stream import ReadDataStream

    return ReadDataStream(io.BytesIO(body))


CHUNK_OPCODE = 0x06
_COMPRESSIONS = (b"", b"zstd", b"lz4")


def _chunk_at(buf: Any, pos: int, size: int) -> Any | None:
    """The chunk record starting at ``pos`` of ``buf`` (mmap or bytes) if one is there
    whole and its CRC holds, else None. Cheap checks first (opcode, length, compression
    name), since resynchronisation tries many offsets."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk
    from mcap.stream_reader import breakup_chunk

    if pos + 9 + 8 * 3 + 4 + 4 > size or buf[pos] != CHUNK_OPCODE:
        return None
    (length,) = struct.unpack_from("<Q", buf, pos + 1)
    if length < 8 * 3 + 4 + 4 + 8 or pos + 9 + length > size:
        return None
    (clen,) = struct.unpack_from("<I", buf, pos + 9 + 28)
    if clen > 4 or bytes(buf[pos + 9 + 32 : pos + 9 + 32 + clen]) not in _COMPRESSIONS:
        return None
    try:
        chunk = Chunk.read(ReadDataStream(io.BytesIO(bytes(buf[pos + 9 : pos + 9 + length]))))
        records = list(breakup_chunk(chunk, validate_crc=True))
    except Exception:
        return None
    return records, pos + 9 + length


def _salvage_records(path: Path, report: RecoveryReport | None) -> Iterator[Any]:
    """Every readable record of the data section of a truncated or damaged file, in file
    order.

    Records are read in sequence; a chunk whose CRC or compression fails is skipped, and
    after a record that cannot be parsed at all (bytes zeroed or overwritten) the reader
    resynchronises on the next whole chunk with a valid CRC. A chunk cut by the end of the
    file gives its complete messages. The summary section (after ``DataEnd``; it repeats
    the schemas and channels) is read up to the footer but not yielded, and a file that
    ends with its footer and magic is whole. ``report`` counts what was recovered and
    skipped.
    """
    import mmap

    from mcap.records import Chunk, DataEnd, Footer
    from mcap.stream_reader import StreamReader, breakup_chunk

    size = path.stat().st_size
    count = 0

    def messages_in(records: list[Any]) -> int:
        return sum(1 for r in records if type(r).__name__ == "Message")

    with open(path, "rb") as f:
        buf: Any = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
        try:
            pos = 8  # after the magic
            good_end = pos
            finished = False
            in_summary = False
            while not finished and pos < size:
                f.seek(pos)
                reader = StreamReader(f, skip_magic=True, emit_chunks=True, validate_crcs=True)
                it = reader.records
                while True:
                    try:
                        rec = next(it)
                    except StopIteration:
                        finished = True
                        break
                    except Exception as exc:
                        if in_summary:  # every message is in: only the summary was cut
                            if report is not None and not report.reason:
                                report.reason = f"summary section cut ({type(exc).__name__})"
                            finished = True
                            break
                        if report is not None and not report.reason:
                            report.reason = f"{type(exc).__name__} at byte {good_end}"
                        break
                    if isinstance(rec, Chunk):
                        try:
                            inner = list(breakup_chunk(rec, validate_crc=True))
                        except Exception as exc:
                            if report is not None:
                                if not report.reason:
                                    report.reason = f"corrupt chunk at byte {good_end}: {exc}"
                                report.chunks_skipped += 1
                                report.bytes_skipped += f.tell() - good_end
                            good_end = f.tell()
                            continue
                        count += messages_in(inner)
                        yield from inner
                    elif isinstance(rec, Footer):
                        good_end = f.tell()
                        if size - good_end == len(MCAP_MAGIC):  # the trailing magic: whole
                            f.seek(good_end)
                            if f.read(len(MCAP_MAGIC)) == MCAP_MAGIC:
                                good_end = size
                        finished = True
                        break
                    elif isinstance(rec, DataEnd):
                        in_summary = True
                    elif in_summary:
                        pass  # summary records repeat the data section's schemas and channels
                    else:
                        if type(rec).__name__ == "Message":
                            count += 1
                        yield rec
                    good_end = f.tell()
                if finished:
                    break
                # A record at good_end cannot be read. A chunk cut by the end of the file?
                if good_end + 9 <= size and buf[good_end] == CHUNK_OPCODE:
                    (length,) = struct.unpack_from("<Q", buf, good_end + 1)
                    if good_end + 9 + length > size:
                        cut = _read_cut_chunk(bytes(buf[good_end + 9 :]))
                        n_msgs = messages_in(cut)
                        count += n_msgs
                        yield from cut
                        if report is not None:
                            report.messages_from_cut_chunk = n_msgs
                        break
                # Damaged bytes: resynchronise on the next whole chunk with a valid CRC.
                nxt = good_end + 1
                found = None
                while True:
                    nxt = buf.find(bytes([CHUNK_OPCODE]), nxt)
                    if nxt < 0:
                        break
                    found = _chunk_at(buf, nxt, size)
                    if found is not None:
                        break
                    nxt += 1
                if found is None:
                    break  # nothing readable after the damage: the rest is lost
                if report is not None:
                    report.chunks_skipped += 1
                    report.bytes_skipped += nxt - good_end
                records, end = found
                count += messages_in(records)
                yield from records
                pos = good_end = end
        finally:
            if size:
                buf.close()
        if report is not None:
            report.file_bytes = size
            report.recovered_bytes = good_end
            report.messages_recovered = count


def _scan(path: Path) -> LogReader:
    """Open a complete file through its summary."""
    from mcap.reader import make_reader

    log = LogReader(path=path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            raise ValueError("no summary section")
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            log._topics[ch.topic] = TopicInfo(
                topic=ch.topic,
                schema_name=schema.name if schema else "",
                message_count=int(counts.get(cid, 0)),
            )
        for meta in reader.iter_metadata():
            log.metadata[meta.name] = dict(meta.metadata)
    return log


def _scan_recovered(path: Path) -> LogReader:
    report = RecoveryReport(file_bytes=0, recovered_bytes=0)
    log = LogReader(path=path, recovery=report)
    schemas: dict[int, str] = {}
    channels: dict[int, str] = {}
    for rec in _salvage_records(path, report):
        kind = type(rec).__name__
        if kind == "Schema":
            schemas[rec.id] = rec.name
        elif kind == "Channel":
            channels[rec.id] = rec.topic
            log._topics.setdefault(
                rec.topic, TopicInfo(rec.topic, schemas.get(rec.schema_id, ""), 0)
            )
        elif kind == "Message":
            topic = channels.get(rec.channel_id)
            if topic is not None:
                log._topics[topic].message_count += 1
        elif kind == "Metadata":
            log.metadata[rec.name] = dict(rec.metadata)
    if not report.reason:
        report.reason = "no summary section (the writer did not finish)"
    return log


MCAP_MAGIC = b"\x89MCAP0\r\n"
"""The 8 bytes every MCAP file starts (and, when complete, ends) with."""


def _check_magic(p: Path) -> None:
    """A ``SchemaError`` naming ``p`` unless it starts with the MCAP magic."""
    with open(p, "rb") as f:
        magic = f.read(len(MCAP_MAGIC))
    if magic != MCAP_MAGIC:
        raise SchemaError(f"{p}: not an MCAP file (bad magic bytes {magic[:8]!r})")


def open_log(path: str | Path) -> LogReader:
    """Open a ballcal MCAP log for reading.

    A complete file is read through its index; a truncated one (crash, power
    loss) is read in recovery mode, with ``reader.recovery`` describing the loss.
    A file that is not MCAP at all gives a ``SchemaError`` naming it.
    """
    p = Path(path)
    if not p.is_file():
        if p.exists():
            raise SchemaError(f"{p}: not a log file (a directory, device or FIFO)")
        raise SchemaError(f"{p}: log file not found")
    _check_magic(p)
    try:
        return _scan(p)
    except Exception:
        return _scan_recovered(p)


def salvage_log(src: str | Path, dst: str | Path) -> RecoveryReport:
    """Re-write every complete message of a (truncated) log into a new, complete log."""
    from mcap.writer import Writer

    src_p, dst_p = Path(src), Path(dst)
    if not src_p.is_file():
        if src_p.exists():
            raise SchemaError(f"{src_p}: not a log file (a directory, device or FIFO)")
        raise SchemaError(f"{src_p}: log file not found")
    if dst_p.exists() and os.path.samefile(src_p, dst_p):
        raise SchemaError(f"{dst_p}: the output is the input log; give another output path")
    _check_magic(src_p)  # before anything is written
    report = RecoveryReport(file_bytes=0, recovered_bytes=0)
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    try:
        fd, tmp_p = create_temp(dst_p)
    except OSError as exc:
        raise SchemaError(f"{dst_p}: cannot open for writing: {exc.strerror}") from exc
    try:
        with os.fdopen(fd, "wb") as out:
            writer = Writer(out)
            writer.start(profile="", library="ballcal salvage")
            for rec in _salvage_records(src_p, report):
                kind = type(rec).__name__
                # A writer may repeat a schema or channel (e.g. in every chunk): one each.
                if kind == "Schema" and rec.id not in schema_map:
                    schema_map[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
                elif kind == "Channel" and rec.id not in channel_map:
                    channel_map[rec.id] = writer.register_channel(
                        rec.topic,
                        rec.message_encoding,
                        schema_map.get(rec.schema_id, 0),
                        rec.metadata,
                    )
                elif kind == "Message" and rec.channel_id in channel_map:
                    writer.add_message(
                        channel_map[rec.channel_id],
                        rec.log_time,
                        rec.data,
                        rec.publish_time,
                        rec.sequence,
                    )
                elif kind == "Metadata":
                    writer.add_metadata(rec.name, dict(rec.metadata))
                elif kind == "Attachment":
                    writer.add_attachment(
                        rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data
                    )
            writer.finish()
        os.replace(tmp_p, dst_p)
    except OSError as exc:
        tmp_p.unlink(missing_ok=True)
        raise SchemaError(f"{dst_p}: cannot write: {exc.strerror}") from exc
    except BaseException:
        tmp_p.unlink(missing_ok=True)
        raise
    return report


def metadata_json(value: Any) -> str:
    """Encode a value for a metadata record (MCAP metadata values are strings)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"))
