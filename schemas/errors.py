"""Errors of the wire contract: one for bad payloads, one for bad recordings.

Both derive from `hiermap.errors.InputError`, so the CLI's single handler prints them as one line
and services can count them as rejected inputs without catching anything broader.
"""

from __future__ import annotations

from hiermap.errors import InputError


class MessageError(InputError):
    """A message whose fields break the contract (e.g. `Frame.ranges_m: 3 NaN values`).

    Raised when a message is constructed or encoded with bad values; `DecodeError` is its
    subclass for bytes that arrived from elsewhere.
    """


class DecodeError(MessageError):
    """Bytes that are not a valid message of the expected schema: the message names the field and
    the offending value. The only exception `schemas.codec.decode*` raises."""


class RecordingError(InputError):
    """An MCAP recording that is missing, truncated, corrupt or not a hiermap recording: the message
    names the path, what is wrong and how to fix it."""
