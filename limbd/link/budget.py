"""Will the chosen outputs fit the serial link?  Checked before GoToMeasurement, with the fix named.

An Xbus Master sends one MTData frame per sample period: ``5`` (short header + checksum; ``7``
with an extended length) ``+ 2`` (the XM's sample counter) ``+ Σ`` per-sensor block lengths. On
an asynchronous serial line each byte costs ``1 start + 8 data + stop`` bits. If ``frame bytes ×
rate × bits per byte`` exceeds the baud rate, the XM cannot keep up and refuses GoToMeasurement with
Error 0x18 ("period too short to collect all data"; XDA-era firmware says 0x29, "more data than
the bus can handle") — or samples silently go missing over Bluetooth. Independently,
the XM refuses a payload over its cap with Error 0x1A. We refuse such a plan ourselves, in one
line that names a fix that would work, instead of waiting for the device to fail.

Stop bits — the assumption: what matters is the **device's transmit** side. We *send* with 2
stop bits (Xsens practice: pre-2008 MTx need them to receive), but the manual says "one stop bit
is always possible in receive only mode" (MT0100P p39), i.e. the device's stream is 10-bit
characters. The budget therefore counts ``1 + 8 + 1 = 10`` bits per byte by default
(``DEVICE_TX_STOP_BITS``); ``limbd probe`` also shows the 11-bit (8N2) figure. With 8N2 the
common 3 MTx calibrated-only plan at 100 Hz needs 126,500 bit/s and would *not* fit 115200 baud;
with 8N1 it needs 115,000 bit/s (99.8 %) and fits — with no margin, so it is flagged ``tight``.

The payload cap: the XM's Error 0x1A fires above 255 bytes "including sample counter"; a
payload of 255 would need the extended length form that the legacy manual reserves, so we cap at
254 (short-form maximum). Payloads are always even here, so the two readings never disagree.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

from limbd.link.errors import LinkBudgetError
from limbd.link.plan import OutputPlan
from limbd.xbus.config import UnsupportedLayout

DEVICE_TX_STOP_BITS = 1
XM_PAYLOAD_CAP = 254
XM_COUNTER_BYTES = 2
STANDARD_BAUDRATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)
TIGHT_UTILISATION = 0.95  # above this a fit is reported as tight (no room for clock error, jitter)


@dataclass(frozen=True)
class Budget:
    """The arithmetic, kept so that ``probe``, the status message and the error can show it."""

    n_devices: int
    block_lengths: tuple[int, ...]
    payload_bytes: int
    frame_bytes: int
    rate_hz: float
    baudrate: int
    stop_bits: float
    bits_per_byte: float
    bits_per_second: float  # what the stream needs
    utilisation: float  # bits_per_second / baudrate
    payload_cap: int
    fits_payload: bool
    fits_baudrate: bool
    max_rate_hz: float  # highest rate this plan fits at this baud rate
    min_baudrate: int | None  # lowest standard baud rate this plan fits at this rate (None: none)

    @property
    def fits(self) -> bool:
        return self.fits_payload and self.fits_baudrate

    @property
    def tight(self) -> bool:
        return self.fits and self.utilisation > TIGHT_UTILISATION

    def summary(self) -> str:
        """One line, e.g. ``115-byte frames x 100 Hz x 10 bit = 115000 bit/s of 115200 (99.8 %, tight)``."""
        verdict = "fits" if self.fits else "does NOT fit"
        if self.tight:
            verdict = "fits, tight"
        return (f"{self.frame_bytes}-byte frames (payload {self.payload_bytes}/{self.payload_cap}) x "
                f"{_fmt_rate(self.rate_hz)} Hz x {_fmt_bits(self.bits_per_byte)} bit = "
                f"{self.bits_per_second:.0f} bit/s of {self.baudrate} "
                f"({100 * self.utilisation:.1f} %, {verdict})")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["block_lengths"] = list(self.block_lengths)
        d["fits"] = self.fits
        d["tight"] = self.tight
        return d

    def raise_if_unfit(self, plan: OutputPlan | None = None) -> None:
        """``LinkBudgetError`` (one line: what does not fit, and the fixes that would) unless it fits."""
        if self.fits:
            return
        raise LinkBudgetError(_refusal(self, plan), self)


def frame_overhead(payload_bytes: int) -> int:
    """Header + checksum: 5 bytes with the short length, 7 with the extended one (§1.2)."""
    return 5 if payload_bytes < 0xFF else 7


def link_budget(source: Any, rate_hz: float, baudrate: int, stop_bits: float = DEVICE_TX_STOP_BITS, *,
                n_devices: int | None = None, payload_cap: int = XM_PAYLOAD_CAP) -> Budget:
    """The budget of ``source`` at ``rate_hz`` over ``baudrate`` with ``stop_bits`` per character.

    ``source`` is a ``limbd.xbus.config.Configuration`` (uses the device-reported data lengths:
    the authority once the device is configured), an ``OutputPlan`` (needs ``n_devices``) or a
    sequence of per-device block lengths. Pure arithmetic, never raises for an unfit plan: call
    ``raise_if_unfit()`` on the result.
    """
    lengths = _block_lengths(source, n_devices)
    if rate_hz <= 0:
        raise ValueError(f"rate_hz must be > 0, not {rate_hz}")
    if baudrate <= 0:
        raise ValueError(f"baudrate must be > 0, not {baudrate}")
    payload = XM_COUNTER_BYTES + sum(lengths)
    frame = frame_overhead(payload) + payload
    bits = 1 + 8 + float(stop_bits)
    need = frame * rate_hz * bits
    fits_payload = payload <= payload_cap
    min_baud = next((b for b in STANDARD_BAUDRATES if frame * rate_hz * bits <= b), None)
    return Budget(
        n_devices=len(lengths), block_lengths=tuple(lengths), payload_bytes=payload, frame_bytes=frame,
        rate_hz=float(rate_hz), baudrate=int(baudrate), stop_bits=float(stop_bits), bits_per_byte=bits,
        bits_per_second=need, utilisation=need / baudrate, payload_cap=payload_cap,
        fits_payload=fits_payload, fits_baudrate=need <= baudrate,
        max_rate_hz=baudrate / (frame * bits), min_baudrate=min_baud if fits_payload else None,
    )


def _block_lengths(source: Any, n_devices: int | None) -> list[int]:
    if isinstance(source, OutputPlan):
        if n_devices is None or n_devices < 1:
            raise ValueError("an OutputPlan needs n_devices >= 1")
        return [source.block_length] * n_devices
    devices = getattr(source, "devices", None)
    if devices is not None:  # a Configuration: lengths from the modes (devices may report 0)
        return [_device_block(d) for d in devices]
    if isinstance(source, Sequence) and not isinstance(source, (str, bytes)):
        return [int(x) for x in source]
    raise TypeError(f"cannot compute a link budget from {type(source).__name__}")


def _device_block(d: Any) -> int:
    try:
        return int(d.block_length)
    except UnsupportedLayout:  # a layout limbd cannot decode: the reported length is all there is
        return int(d.data_length)


def _refusal(b: Budget, plan: OutputPlan | None) -> str:
    what = _what(b, plan)
    if not b.fits_payload:
        problem = (f"link budget: {what} make a {b.payload_bytes}-byte MTData payload, over the "
                   f"Xbus Master's {b.payload_cap}-byte cap (it would answer Error 0x1A)")
    else:
        problem = (f"link budget: {what} at {_fmt_rate(b.rate_hz)} Hz need {b.bits_per_second:.0f} bit/s "
                   f"({b.frame_bytes}-byte frames x {_fmt_bits(b.bits_per_byte)} bit), "
                   f"more than {b.baudrate} baud ({100 * b.utilisation:.0f} %; "
                   "the device would answer Error 0x18)")
    return f"{problem}; fix: {_fixes(b, plan)}"


def _what(b: Budget, plan: OutputPlan | None) -> str:
    if plan is not None and len(set(b.block_lengths)) <= 1:
        return f"{b.n_devices} sensors x {b.block_lengths[0] if b.block_lengths else 0} B ({plan.describe()})"
    return f"{b.n_devices} sensors ({'+'.join(str(x) for x in b.block_lengths)} B)"


def _fixes(b: Budget, plan: OutputPlan | None) -> str:
    """Every single change that would make it fit, cheapest first."""
    fixes: list[str] = []

    def fits(lengths: Sequence[int], rate: float = b.rate_hz, baud: int = b.baudrate) -> Budget | None:
        alt = link_budget(list(lengths), rate, baud, b.stop_bits, payload_cap=b.payload_cap)
        return alt if alt.fits else None

    n = b.n_devices
    if plan is not None and plan.output != "raw":
        from limbd.xbus.config import block_length

        slim = OutputPlan(output="calibrated", data_format="float")
        if (plan.orientation or plan.temperature or plan.data_format == "fixed16.32") \
                and (alt := fits([slim.block_length] * n)):
            extras = (("orientation", plan.orientation), ("temperature", plan.temperature))
            drop = [x for x, on in extras if on]
            change = f"set {' and '.join(f'{x} = false' for x in drop)}" if drop else "data_format = 'float'"
            fixes.append(f"fewer outputs: {change} ({100 * alt.utilisation:.0f} %)")
        raw_len = int(block_length(0x4000, 0))
        if alt := fits([raw_len] * n):
            fixes.append(f"output = 'raw' ({raw_len} B per sensor, {100 * alt.utilisation:.0f} %)")
    elif plan is None:
        fixes.append("fewer outputs per sensor (output = 'raw' is the smallest)")
    if b.fits_payload:
        rate = math.floor(b.max_rate_hz)
        if rate >= 10:
            fixes.append(f"sample_rate_hz <= {rate}")
        if b.min_baudrate is not None and b.min_baudrate > b.baudrate:
            fixes.append(f"baudrate >= {b.min_baudrate} (if the Xbus Master is set to it)")
    else:
        per = max(b.block_lengths) if b.block_lengths else 1
        most = max(0, (b.payload_cap - XM_COUNTER_BYTES) // per)
        fixes.append(f"at most {most} sensors with these outputs")
    return ", or ".join(fixes) if fixes else "no single change fits; use fewer sensors"


def _fmt_rate(hz: float) -> str:
    return f"{hz:.0f}" if abs(hz - round(hz)) < 0.05 else f"{hz:.2f}"


def _fmt_bits(bits: float) -> str:
    return f"{bits:.0f}" if bits == int(bits) else f"{bits:g}"
