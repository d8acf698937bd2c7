"""The MCAP writer backends of the recorder: the ``mcap`` library's, or foxglove-sdk's compiled one.

Why two: the pure-Python ``mcap`` writer costs ~6 µs a message (a ``Message`` record object, a
dozen small stream writes, the index bookkeeping, all in Python). ``limbd process --out`` of a
10-minute session writes ~90 000 messages, so the writer alone was a third of the processing.
foxglove-sdk (already the live view's library, ``[foxglove]`` extra) ships the official Rust
``mcap`` writer: ~1.5 µs a message, the chunking, zstd, message indexes and summary in compiled
code. :class:`FoxgloveWriter` gives it the subset of ``mcap.writer.Writer``'s interface the
recorder uses, so the recorder's layout code is the same for both.

What the compiled writer cannot do (its Python ``Channel.log`` takes only a log time): a
message's ``publish_time`` is its ``log_time`` and its ``sequence`` is the channel's own counter
(1, 2, ...). That is why it is used for ``limbd process --out`` only, where every stamp is the
message's own and nothing reads those two fields (``docs/recording-layout.md``); the live
recorder keeps the ``mcap`` writer, whose ``/xbus/raw`` carries host receive time, sensor time and
the frame index apart, and whose crash and full-disk behaviour is tested with it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from typing import Any, BinaryIO

#: the SDK's loggers for a failed write: "error logging message: ..." once per message after it,
#: and "Failed to close MCAP writer" when the dropped writer is collected. The recorder reports
#: the failure once, from the ``OSError`` the file saw (one line, as with the ``mcap`` writer).
_SDK_LOGGERS = ("foxglove.log_sink_set", "foxglove_py.mcap")


def foxglove_available() -> bool:
    """Whether foxglove-sdk (the ``[foxglove]`` extra) can be imported."""
    try:
        import foxglove  # noqa: F401
    except ImportError:
        return False
    return True


class _File:
    """The recorder's open file as the SDK's writable: remembers the first ``OSError``.

    The SDK turns a failed write into a ``RuntimeError`` (at ``flush``/``close``) and log lines;
    the recorder needs the ``OSError`` itself (``ENOSPC``: "disk full", not "error"). Every call
    can be the one that fails: a buffered file writes its buffer out on ``seek`` as well (a disk
    that filled there came out as the SDK's "attempted another write after a write method failed").
    """

    __slots__ = ("error", "f")

    def __init__(self, f: BinaryIO) -> None:
        self.f = f
        self.error: OSError | None = None

    def write(self, data: bytes | bytearray) -> int:
        return self._noting(self.f.write, data)  # type: ignore[no-any-return]

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._noting(self.f.seek, offset, whence)  # type: ignore[no-any-return]

    def flush(self) -> None:
        self._noting(self.f.flush)

    def _noting(self, call: Callable[..., Any], *args: Any) -> Any:
        try:
            return call(*args)
        except OSError as exc:
            if self.error is None:
                self.error = exc
            raise


class FoxgloveWriter:
    """foxglove-sdk's MCAP writer behind the part of ``mcap.writer.Writer`` the recorder calls.

    Each file has a ``foxglove.Context`` of its own, so the live view's server (the default
    context) never sees these messages and two files never share channels. Channels are created
    at :meth:`register_channel`; the SDK writes a channel (and its schema) into the file with its
    first message, so a channel that gets none (``/limb/imu`` when off) is not in the file.
    """

    def __init__(self, f: BinaryIO, *, chunk_size: int = 1024 * 1024, compression: str = "zstd") -> None:
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        import foxglove

        for name in _SDK_LOGGERS:
            logging.getLogger(name).setLevel(logging.CRITICAL)
        self._foxglove = foxglove
        self._out = _File(f)
        self._ctx = foxglove.Context()
        codec = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}[compression]
        self._options = MCAPWriteOptions(
            compression=codec,
            profile="",
            chunk_size=chunk_size,
            # one thread, as the ``mcap`` writer: a recording must not take the second core
            compression_threads=0,
        )
        self._writer: Any = None
        self._schemas: list[Any] = []
        self._channels: list[Any] = []

    # -- mcap.writer.Writer's interface -------------------------------------------------------
    def start(self, profile: str = "", library: str = "") -> None:
        """Open the file (the header carries the SDK's library string; limbd's version is in the
        ``limbd`` metadata record of every file)."""
        self._writer = self._foxglove.open_mcap(self._out, context=self._ctx, writer_options=self._options)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        self._schemas.append(self._foxglove.Schema(name=name, encoding=encoding, data=bytes(data)))
        return len(self._schemas)

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: Mapping[str, str] | None = None
    ) -> int:
        schema = self._schemas[schema_id - 1] if schema_id else None
        channel = self._foxglove.Channel(
            topic, schema=schema, message_encoding=message_encoding, context=self._ctx, metadata=dict(metadata or {})
        )
        self._channels.append(channel.base)
        return len(self._channels)

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int = 0, sequence: int = 0
    ) -> None:
        """``publish_time`` and ``sequence`` are not the SDK's to set (see the module docstring)."""
        self._channels[channel_id - 1].log(data, log_time=log_time)

    def logger(self, channel_id: int) -> Callable[..., None]:
        """The bare ``log(data, log_time=ns)`` of a channel: the recorder's per-message call."""
        return self._channels[channel_id - 1].log  # type: ignore[no-any-return]

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        if data:
            self._call(lambda: self._writer.write_metadata(name, dict(data)))

    def flush(self) -> None:
        self._call(self._writer.flush)

    def finish(self) -> None:
        self._call(self._writer.close)

    @property
    def failed(self) -> OSError | None:
        """The first write error the file saw (then every later message is lost)."""
        return self._out.error

    def _call(self, fn: Callable[[], Any]) -> None:
        """Run a writer call; a failed write comes out as the ``OSError`` the file saw."""
        try:
            fn()
        except RuntimeError as exc:
            if self._out.error is not None:
                raise self._out.error from exc
            raise OSError(str(exc)) from exc
        if self._out.error is not None:
            raise self._out.error
