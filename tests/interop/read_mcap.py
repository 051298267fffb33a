#!/usr/bin/env python3
"""Read a sonotree recording with the official mcap package (PyPI mcap 1.6)
and Foxglove's protobuf decoder for it (PyPI mcap-protobuf-support): every
channel has a schema, every message decodes against it (JSON against its
JSON Schema's encoding, protobuf with the FileDescriptorSet in the file),
images hold step * height pixel bytes, the chunk and data CRCs hold, and
the summary's counts match what was read.

Usage: read_mcap.py FILE.mcap [FILE.mcap ...]; exit 0 when every file passes.
"""
import json
import os
import sys
import zlib

from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Chunk, DataEnd, Footer
from mcap_protobuf.decoder import DecoderFactory

EXPECTED = {"/tree/status", "/drivers/calls", "/drivers/rig", "/tf", "/commands", "/report"}
# A run records the frames its tree read: the contact check reads none (its
# frame guard reads the stamp alone), the femoral scan's template tracker both.
IMAGES = {"contact": set(), "femoral": {"/probe/bmode", "/probe/doppler"}}


def check(path):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None, "no summary section"
        assert summary.statistics is not None, "no statistics record"
        header = reader.get_header()
        assert header.library.startswith("sonotree"), header.library
        counts = {}
        images = 0
        factory = DecoderFactory()
        decoders = {}

        def decoder(schema, channel, message):
            if schema.id not in decoders:
                decoders[schema.id] = factory.decoder_for(channel.message_encoding, schema)
            assert decoders[schema.id] is not None, f"{channel.topic}: no protobuf decoder"
            return decoders[schema.id](message.data)
        for schema, channel, message in reader.iter_messages():
            assert schema is not None, f"{channel.topic}: no schema"
            if schema.name == "foxglove.RawImage":
                # Foxglove's own schema, as protobuf: what its image panel reads without configuration.
                assert (schema.encoding, channel.message_encoding) == ("protobuf", "protobuf"), channel.topic
                img = decoder(schema, channel, message)
                assert type(img).DESCRIPTOR.full_name == "foxglove.RawImage", type(img).DESCRIPTOR.full_name
                assert img.encoding in ("mono8", "rgb8"), img.encoding
                channels = 3 if img.encoding == "rgb8" else 1
                assert img.step == img.width * channels, (img.step, img.width)
                assert len(img.data) == img.step * img.height > 0, "image size"
                assert img.HasField("timestamp") and img.frame_id in ("image", "image_long"), img.frame_id
                images += 1
            else:
                assert schema.encoding == "jsonschema", schema.encoding
                json.loads(schema.data)
                assert channel.message_encoding == "json", channel.message_encoding
                json.loads(message.data)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        total = sum(counts.values())
        assert total == summary.statistics.message_count, (total, summary.statistics.message_count)
        for cid, n in summary.statistics.channel_message_counts.items():
            topic = summary.channels[cid].topic
            assert counts.get(topic, 0) == n, (topic, counts.get(topic, 0), n)
        kind = "femoral" if "femoral" in os.path.basename(path) else "contact"
        assert (images > 0) == bool(IMAGES[kind]), f"{images} images in a {kind} recording"
        missing = (EXPECTED | IMAGES[kind]) - set(counts)
        assert not missing, f"channels without messages: {sorted(missing)}"
        attachments = {a.name: a for a in reader.iter_attachments()}
        assert "procedure.yaml" in attachments, "no procedure attachment"
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert "procedure_sha256" in metadata.get("sonotree", {}), "no sonotree metadata"

    # CRCs: every chunk's uncompressed CRC and the data section CRC, checked by the package's own stream reader.
    with open(path, "rb") as f:
        data = f.read()
    chunks = 0
    data_end = footer = None
    with open(path, "rb") as f:
        for record in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
            if isinstance(record, Chunk):
                chunks += 1
                assert record.uncompressed_crc != 0, "chunk without CRC"
            elif isinstance(record, DataEnd):
                data_end = record
            elif isinstance(record, Footer):
                footer = record
    assert chunks > 0, "no chunks"
    assert data_end is not None and footer is not None, "no data end or footer record"
    # The data section CRC covers the file up to the DataEnd record (13 bytes: opcode, length, crc),
    # which the summary section follows.
    assert data_end.data_section_crc == zlib.crc32(data[: footer.summary_start - 13]), "data section CRC"
    print(f"{path}: ok: {total} messages on {len(counts)} channels in {chunks} chunks, CRCs valid, {len(data)} bytes")


def main():
    if len(sys.argv) < 2:
        print(__doc__)
        return 2
    for p in sys.argv[1:]:
        check(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
