"""Checking a recorder MCAP file as Foxglove reads it: every channel is either the project's
JSON schema or one of Foxglove's standard schemas, and every message decodes with it."""

from __future__ import annotations

import inspect
import json
from pathlib import Path
from typing import Any

import foxglove.messages
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.unknown_fields import UnknownFieldSet
from mcap.reader import make_reader

from daemon.messages import TOPICS
from daemon.schemas import decode, schema, schema_name

FOXGLOVE_SCHEMAS = {cls.get_schema().name: cls.get_schema()
                    for _, cls in inspect.getmembers(foxglove.messages, inspect.isclass)
                    if hasattr(cls, "get_schema")}
"""Foxglove's own definitions (foxglove-sdk), by schema name."""


def message_class(name: str, data: bytes) -> Any:
    """The protobuf message class of schema ``name`` from its FileDescriptorSet ``data``."""
    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(data).file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def read_checked(path: Path) -> dict[str, list[Any]]:
    """Every message of ``path`` by topic (protobuf messages for the standard channels, JSON
    dicts for the others), asserting that each channel's schema is the project's JSON schema
    of its topic or Foxglove's definition byte for byte, and that each message decodes
    with its schema without unknown fields."""
    topics: dict[str, list[Any]] = {}
    classes: dict[int, Any] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for s in reader.get_summary().schemas.values():
            if s.encoding == "jsonschema":
                cls = next(c for c in TOPICS.values() if schema_name(c) == s.name)
                assert json.loads(s.data) == schema(cls), s.name
            else:
                assert s.encoding == "protobuf", s.encoding
                definition = FOXGLOVE_SCHEMAS[s.name]
                assert s.data == definition.data, f"{s.name} is not Foxglove's definition"
                classes[s.id] = message_class(s.name, s.data)
        for s, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                assert s.encoding == "jsonschema" and s.name == schema_name(TOPICS[channel.topic])
                decode(TOPICS[channel.topic], message.data)
                topics.setdefault(channel.topic, []).append(json.loads(message.data))
            else:
                assert channel.message_encoding == "protobuf"
                decoded = classes[s.id].FromString(message.data)
                assert len(UnknownFieldSet(decoded)) == 0, channel.topic
                topics.setdefault(channel.topic, []).append(decoded)
    return topics
