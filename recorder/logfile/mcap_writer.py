"""A lean MCAP writer for the hot path: the same file as ``mcap.writer.Writer``, faster.

``mcap.writer.Writer`` (the reference) spends about 14 microseconds a message
in Python: a ``Message`` object, six small stream writes, statistics. A run
logs 3N + 1 messages a step, so at N = 30 the log alone would cap the
in-process runner below its target. This writer builds each Message record
with one ``struct.pack`` into a bytearray and keeps the indexes as plain lists;
the chunks, indexes, summary and footer are written with the mcap package's
own record classes, in the reference's order and with its chunking rule and
compression, so the output is byte for byte what the reference writes (a test
compares them). Only what this project uses is here: zstd chunks, schemas,
channels, messages, metadata, attachments.
"""

from __future__ import annotations

import struct
import zlib
from typing import IO

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC

from recorder.logfile.mcap_reader import MESSAGE_FIXED, MESSAGE_INDEX_HEAD

_MESSAGE_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, times
_FOOTER_PREFIX = struct.Struct("<BQQQ")


def _message_index(channel_id: int, records: list[tuple[int, int]]) -> bytes:
    """A MessageIndex record, packed at once (``MessageIndex.write`` packs field by field)."""
    body = struct.pack(f"<{2 * len(records)}Q", *(v for pair in records for v in pair))
    head = MESSAGE_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 2 + 4 + len(body), channel_id, len(body))
    return head + body


class FastWriter:
    """Writes an MCAP stream; call ``start`` first and ``finish`` last."""

    def __init__(self, stream: IO[bytes], chunk_size: int = 1024 * 1024) -> None:
        self._stream = stream
        self._chunk_size = chunk_size
        self._records = RecordBuilder()
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._chunk = bytearray()
        self._chunk_messages: dict[int, list[tuple[int, int]]] = {}
        self._message_count = 0
        self._start_time = 0
        self._end_time = 0
        self._channel_counts: dict[int, int] = {}
        self._metadata_count = 0
        self._chunk_count = 0
        self._attachment_indexes: list[AttachmentIndex] = []

    def _flush_records(self) -> None:
        self._stream.write(self._records.end())

    def start(self, profile: str = "", library: str = "") -> None:
        self._stream.write(MCAP0_MAGIC)
        Header(profile, library).write(self._records)
        self._flush_records()

    def _add_to_chunk(self, record: Schema | Channel) -> None:
        builder = RecordBuilder()
        record.write(builder)
        self._chunk += builder.end()
        self._maybe_finish_chunk()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema_id = len(self._schemas) + 1
        schema = Schema(id=schema_id, data=data, encoding=encoding, name=name)
        self._schemas[schema_id] = schema
        self._add_to_chunk(schema)
        return schema_id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        channel_id = len(self._channels) + 1
        channel = Channel(
            id=channel_id,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata={},
        )
        self._channels[channel_id] = channel
        self._add_to_chunk(channel)
        return channel_id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._flush_records()
        offset = self._stream.tell()
        self._metadata_count += 1
        Metadata(name=name, metadata=data).write(self._records)
        self._metadata_indexes.append(
            MetadataIndex(offset=offset, length=self._records.count, name=name)
        )
        self._flush_records()

    def add_attachment(
        self, create_time: int, log_time: int, name: str, media_type: str, data: bytes
    ) -> None:
        """An attachment (a file carried by the log), as the reference writes it."""
        self._flush_records()
        offset = self._stream.tell()
        attachment = Attachment(
            create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data
        )
        attachment.write(self._records)
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=offset,
                length=self._records.count,
                create_time=create_time,
                log_time=log_time,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )
        self._flush_records()

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        # the times and counts are read from the chunk's message indexes as it is finished
        chunk = self._chunk
        index = self._chunk_messages.get(channel_id)
        if index is None:
            index = self._chunk_messages[channel_id] = []
        index.append((log_time, len(chunk)))
        chunk += _MESSAGE_HEADER.pack(
            Opcode.MESSAGE,
            MESSAGE_FIXED + len(data),
            channel_id,
            sequence,
            log_time,
            publish_time,
        )
        chunk += data
        if len(chunk) > self._chunk_size:
            self._finish_chunk()

    def _maybe_finish_chunk(self) -> None:
        if len(self._chunk) > self._chunk_size:
            self._finish_chunk()

    def _count_chunk(self) -> tuple[int, int]:
        """The chunk's (start, end) time, its messages counted into the statistics, as the
        reference counts each message as it comes (a start time the least, an end time the
        greatest and at least 0)."""
        indexes = self._chunk_messages.values()
        start = min(min(records)[0] for records in indexes)
        end = max(0, *(max(records)[0] for records in indexes))
        if self._message_count == 0 or start < self._start_time:
            self._start_time = start
        self._end_time = max(self._end_time, end)
        counts = self._channel_counts
        for channel_id, records in self._chunk_messages.items():
            counts[channel_id] = counts.get(channel_id, 0) + len(records)
            self._message_count += len(records)
        return start, end

    def _finish_chunk(self) -> None:
        if not self._chunk_messages:
            return
        start_time, end_time = self._count_chunk()
        self._chunk_count += 1
        data = bytes(self._chunk)
        compressed = zstandard.compress(data)
        chunk = Chunk(
            compression="zstd",
            data=compressed,
            message_start_time=start_time,
            message_end_time=end_time,
            uncompressed_crc=zlib.crc32(data),
            uncompressed_size=len(data),
        )
        self._flush_records()
        chunk_start = self._stream.tell()
        chunk.write(self._records)
        chunk_index = ChunkIndex(
            message_start_time=chunk.message_start_time,
            message_end_time=chunk.message_end_time,
            chunk_start_offset=chunk_start,
            chunk_length=self._records.count,
            message_index_offsets={},
            message_index_length=0,
            compression="zstd",
            compressed_size=len(compressed),
            uncompressed_size=len(data),
        )
        self._flush_records()
        index_start = self._stream.tell()
        for channel_id, records in self._chunk_messages.items():
            chunk_index.message_index_offsets[channel_id] = index_start + self._records.count
            self._records.write(_message_index(channel_id, records))
        chunk_index.message_index_length = self._records.count
        self._flush_records()
        self._chunk_indexes.append(chunk_index)
        self._chunk = bytearray()
        self._chunk_messages = {}

    def flush(self) -> None:
        """Finish the chunk in progress and push everything to the stream."""
        self._finish_chunk()
        self._flush_records()
        self._stream.flush()

    def finish(self) -> None:
        """Write the indexes, the summary and the footer (as the reference does)."""
        self._finish_chunk()
        DataEnd(0).write(self._records)
        self._flush_records()
        summary_start = self._stream.tell()
        summary = RecordBuilder()
        offsets = []

        def group(opcode: Opcode, records) -> None:
            start = summary.count
            for record in records:
                record.write(summary)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + start,
                    group_length=summary.count - start,
                )
            )

        statistics = Statistics(
            attachment_count=len(self._attachment_indexes),
            channel_count=len(self._channels),
            channel_message_counts=self._channel_counts,
            chunk_count=self._chunk_count,
            message_count=self._message_count,
            metadata_count=self._metadata_count,
            message_start_time=self._start_time,
            message_end_time=self._end_time,
            schema_count=len(self._schemas),
        )
        group(Opcode.SCHEMA, self._schemas.values())
        group(Opcode.CHANNEL, self._channels.values())
        group(Opcode.STATISTICS, [statistics])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + summary.count
        for offset in offsets:
            offset.write(summary)
        summary_data = summary.end()
        crc = zlib.crc32(summary_data)
        crc = zlib.crc32(
            _FOOTER_PREFIX.pack(Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start), crc
        )
        self._stream.write(summary_data)
        Footer(
            summary_start=summary_start,
            summary_offset_start=summary_offset_start,
            summary_crc=crc,
        ).write(self._records)
        self._flush_records()
        self._stream.write(MCAP0_MAGIC)
