"""The bit layout of one DBC message, precomputed: pack and unpack a frame with a few shifts
and masks on one integer instead of cantools' generic path (bitstruct formats, a dict of raw
values, a conversion call per signal): ~10x less work in the 20 ms task.

Only what the layout can reproduce exactly takes this path: every signal little-endian
(Intel), integer (not IEEE float), and the message not multiplexed.  The values are the
same objects cantools computes: on unpack ``raw * scale + offset`` with the signal's own
``scale`` and ``offset`` (an int for an integer scaling, as cantools gives), on pack the raw
value from the signal's own ``conversion.numeric_scaled_to_raw``.  ``tests/bus`` checks both
against cantools over random frames and values.  ``FrameLayout.of(message)`` is None for a
message it cannot reproduce; the codec then uses cantools.
"""

from __future__ import annotations

from dataclasses import dataclass

from cantools.database.can import Message


@dataclass(frozen=True, slots=True)
class _Field:
    name: str
    start: int
    mask: int
    sign_bit: int          # 0 for unsigned
    scale: float | int
    offset: float | int
    raw_min: int
    raw_max: int
    to_raw: object         # the signal's conversion.numeric_scaled_to_raw


class FrameLayout:
    """Pack physical values into a frame's bytes and unpack them, for one message."""

    def __init__(self, message: Message) -> None:
        self.name = message.name
        self.length = message.length
        fields = []
        for s in message.signals:
            mask = (1 << s.length) - 1
            signed = bool(s.is_signed)
            fields.append(_Field(
                name=s.name, start=s.start, mask=mask, sign_bit=(1 << (s.length - 1)) if signed else 0,
                scale=s.conversion.scale, offset=s.conversion.offset,
                raw_min=-(1 << (s.length - 1)) if signed else 0,
                raw_max=(1 << (s.length - 1)) - 1 if signed else mask,
                to_raw=s.conversion.numeric_scaled_to_raw))
        self._fields = tuple(fields)
        self._unpack_plan = tuple((f.name, f.start, f.mask, f.sign_bit, f.scale, f.offset) for f in fields)

    @classmethod
    def of(cls, message: Message) -> FrameLayout | None:
        """The layout of ``message``, or None if it has a signal this class cannot reproduce
        bit for bit (big-endian, float, multiplexed, longer than the frame)."""
        if message.is_multiplexed() or message.length > 64:
            return None
        for s in message.signals:
            if (s.byte_order != "little_endian" or s.conversion.is_float or s.multiplexer_ids
                    or s.start + s.length > 8 * message.length):
                return None
        return cls(message)

    @property
    def signal_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self._fields)

    def unpack(self, data: bytes | bytearray) -> dict[str, float | int]:
        """Every signal's physical value (as ``Message.decode(data, decode_choices=False)``);
        ``data`` must have the message's length."""
        word = int.from_bytes(data, "little")
        out = {}
        for name, start, mask, sign_bit, scale, offset in self._unpack_plan:
            raw = (word >> start) & mask
            if raw & sign_bit:
                raw -= sign_bit << 1
            out[name] = raw * scale + offset
        return out

    def pack(self, values) -> bytearray:
        """The frame's bytes from physical ``values`` (every signal by name; padding bits 0),
        as ``Message.encode(values, scaling=True, padding=False, strict=False)``.  Raises
        ``ValueError`` if a value's raw integer does not fit its bits (as bitstruct does)."""
        word = 0
        for f in self._fields:
            raw = f.to_raw(values[f.name])
            if not f.raw_min <= raw <= f.raw_max:
                raise ValueError(f"{self.name}.{f.name}: raw value {raw} does not fit in its "
                                 f"{f.mask.bit_length()} bits")
            word |= (raw & f.mask) << f.start
        return bytearray(word.to_bytes(self.length, "little"))
