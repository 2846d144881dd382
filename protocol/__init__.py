"""The wire contract of flowform: topics, key expressions, schemas and encoding.

Language-neutral description: ``protocol/README.md``; one JSON Schema per message kind in
``protocol/schemas/``.  This package is the one place the names live.
"""

from flowform_protocol.topics import (
    KINDS,
    channel_topics,
    key_expr,
    kind_of,
    topic_rank,
)

__all__ = ["KINDS", "channel_topics", "key_expr", "kind_of", "topic_rank"]
