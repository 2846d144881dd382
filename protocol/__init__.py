"""The wire contract of flowform: one table of message types (spec.py) and what derives
from it: topics and keys (topics.py), typed messages (messages.py), frames (frames.py),
encoding and schemas (codec.py, schemas/), the recording format (recording.py); and the
participants as pure message-in / message-out steps (nodes.py) and the tables a recording's
messages give (tables.py).

Language-neutral description: ``protocol/README.md``.
"""
