"""Copy everything readable from a damaged MCAP log into a new, complete file (``omnifuse log recover``)."""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType

from omnifuse import __version__
from omnifuse.io.mcap_reader import LossReport
from omnifuse.io.mcap_scan import McapWalker
from omnifuse.io.mcap_writer import LeanMcapWriter
from omnifuse.io.outputs import OutputFile

_MSG_HEADER = struct.Struct("<HIQQ")


def recover(source: str | Path, target: str | Path, force: bool = False) -> dict[str, Any]:
    """Write every readable message (exact bytes, times and sequence numbers), schema, channel, attachment and
    metadata record of ``source`` to ``target``, plus a metadata record ``omnifuse.recovery`` saying what was
    lost. Returns the counts (``messages``, ``channels``, ``loss``).

    ``target`` follows :mod:`omnifuse.io.outputs`: never the source (same device and inode), an existing file
    only with ``force``, written beside and renamed into place when complete; a write error is one clear line."""
    with OutputFile(target, option="log recover OUT", inputs=[source], force=force) as output:
        return _recover(source, target, output.path)


def _recover(source: str | Path, target: str | Path, temp: Path) -> dict[str, Any]:
    with McapWalker(source) as walker:
        index = walker.index
        with open(temp, "wb") as out:
            writer = LeanMcapWriter(out, compression=CompressionType.ZSTD)
            writer.start(profile=walker.profile, library=f"omnifuse {__version__} log recover")
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}
            written = 0
            for _log_time, channel_id, record in walker.messages(with_header=True):
                new_id = channel_ids.get(channel_id)
                if new_id is None:
                    channel = index.channels[channel_id]
                    schema_id = 0
                    schema = index.schemas.get(channel.schema_id)
                    if schema is not None:
                        schema_id = schema_ids.get(schema.id) or writer.register_schema(schema.name, schema.encoding,
                                                                                      schema.data)
                        schema_ids[schema.id] = schema_id
                    new_id = writer.register_channel(channel.topic, channel.message_encoding, schema_id,
                                                     dict(channel.metadata))
                    channel_ids[channel_id] = new_id
                _cid, sequence, log_time, publish_time = _MSG_HEADER.unpack_from(record)
                writer.add_message(new_id, log_time, bytes(record[22:]), publish_time, sequence)
                written += 1
            for attachment in index.attachments:
                writer.add_attachment(attachment.create_time, attachment.log_time, attachment.name,
                                      attachment.media_type, attachment.data)
            for meta in index.metadata:
                writer.add_metadata(meta.name, dict(meta.metadata))
            loss = LossReport.from_index(index, sum(index.message_counts.values()))
            writer.add_metadata("omnifuse.recovery", {
                "source": str(source), "messages_recovered": str(written),
                "messages_lost": "unknown" if loss.messages_lost is None else str(loss.messages_lost),
                "messages_lost_estimate": str(loss.messages_lost_estimate),
                "chunks_damaged": str(loss.chunks_damaged), "bytes_lost": str(loss.bytes_lost),
                "problems": "; ".join(loss.problems),
            })
            writer.finish()
    return {"input": str(source), "output": str(target), "messages": written, "channels": len(channel_ids),
            "attachments": len(index.attachments), "metadata": len(index.metadata), "loss": loss.to_dict()}
