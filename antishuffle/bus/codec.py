"""Encode and decode the bus frames by message name, with E2E protection and strict
range checks, on top of cantools.

Sending: ``MessageCodec.encode(message_name, values)`` takes the physical values of
every signal except ``CRC`` and ``AliveCounter`` (the codec fills both: the counter
advances by one per encoded frame of that message and wraps per the E2E profile), checks
each value against the DBC minimum..maximum and raises ``SignalRangeError`` naming
message, signal, value and bound.

Receiving: ``MessageCodec.decode(frame_id, data)`` never raises for bad input. It checks,
in this order, and stops at the first failure:

1. the id is a message of the DBC            else ``UNKNOWN_ID``
2. the length is the DBC length              else ``WRONG_DLC``
3. the E2E CRC matches                       else ``CRC_ERROR``
4. cantools can decode the payload           else ``DECODE_ERROR``
5. every signal (the counter too) is finite and within the DBC minimum..maximum
                                             else ``OUT_OF_RANGE``
6. the counter follows ``previous_counter``  else ``COUNTER_REPEATED`` / ``COUNTER_SKIPPED``

and returns the signals only with ``OK``. Decoding keeps no state: the receiver (see
``monitor.py``) passes the previous counter in.

Counter rule: ``delta = (received - previous) mod modulus``; 0 is a repeat, 1 is the
next frame, up to ``max_counter_delta`` (default 2: one lost frame is tolerated) is
accepted, anything larger is a skip.
"""

from __future__ import annotations

import enum
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import can
from cantools.database.can import Database, Message

from antishuffle.bus import e2e
from antishuffle.bus.dbc import signal_messages
from antishuffle.bus.e2e import COUNTER_SIGNAL, CRC_SIGNAL, E2EConfig
from antishuffle.bus.layout import FrameLayout

DEFAULT_MAX_COUNTER_DELTA = 2
"""Largest accepted counter step: 1 = next frame, 2 = one frame lost in between."""

_RANGE_TOLERANCE_STEPS = 1e-6
"""Range-check slack in scale steps (cantools uses the same, against float rounding)."""


class FrameStatus(enum.Enum):
    """Outcome of decoding one received frame."""

    OK = "ok"
    UNKNOWN_ID = "unknown_id"
    WRONG_DLC = "wrong_dlc"
    CRC_ERROR = "crc_error"
    COUNTER_REPEATED = "counter_repeated"
    COUNTER_SKIPPED = "counter_skipped"
    OUT_OF_RANGE = "out_of_range"
    DECODE_ERROR = "decode_error"


class CodecError(Exception):
    """Base of the errors ``MessageCodec`` raises when encoding."""


class UnknownMessageError(CodecError, KeyError):
    """The message name is not in the DBC."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0])


class SignalSetError(CodecError, ValueError):
    """The values given do not name exactly the message's payload signals."""


class SignalRangeError(CodecError, ValueError):
    """A value is outside its signal's DBC range, or is not a finite number.

    Attributes: ``message_name``, ``signal_name``, ``value``, ``bound_name``
    (``"minimum"``, ``"maximum"`` or ``"finite"``) and ``bound`` (None for ``"finite"``).
    """

    def __init__(self, *, message_name: str, signal_name: str, value: object,
                 bound_name: str, bound: float | None) -> None:
        self.message_name = message_name
        self.signal_name = signal_name
        self.value = value
        self.bound_name = bound_name
        self.bound = bound
        if bound_name == "finite":
            text = f"must be a finite number, got {value!r}"
        elif bound_name == "minimum":
            text = f"must be >= minimum {bound:g}, got {value!r}"
        else:
            text = f"must be <= maximum {bound:g}, got {value!r}"
        super().__init__(f"{message_name}.{signal_name} {text}")


@dataclass(frozen=True)
class SignalRange:
    """Physical range of one signal, in the signal's unit, from the DBC."""

    minimum: float
    maximum: float
    tolerance: float
    """Slack for float rounding: ``1e-6`` scale steps."""

    def contains(self, value: float) -> bool:
        return self.minimum - self.tolerance <= value <= self.maximum + self.tolerance


@dataclass(frozen=True)
class EncodedFrame:
    """One frame ready to send: ``data`` has the DBC length, CRC and counter filled."""

    message_name: str
    frame_id: int
    data: bytes
    counter: int
    is_extended_id: bool = False

    def to_can_message(self) -> can.Message:
        """A classic CAN data frame for ``bus.send()`` (python-can sets the timestamp)."""
        return can.Message(
            arbitration_id=self.frame_id,
            data=self.data,
            is_extended_id=self.is_extended_id,
            is_fd=False,    # pragma: no mutate (python-can's default, spelled out: dropping it is equivalent)
        )


@dataclass(frozen=True)
class DecodeResult:
    """Outcome of ``MessageCodec.decode``.

    ``signals`` (physical values by signal name, without CRC and counter) is set only
    when ``status`` is ``OK``. ``counter`` is set whenever the frame passed its CRC and
    range checks (also for ``COUNTER_REPEATED`` / ``COUNTER_SKIPPED``), so that a
    receiver can follow the sequence. ``detail`` says what failed, for logs.
    """

    status: FrameStatus
    frame_id: int
    message_name: str | None = None
    signals: Mapping[str, float] | None = None
    counter: int | None = None
    detail: str = ""

    @property
    def ok(self) -> bool:
        return self.status is FrameStatus.OK


def classify_counter(*, previous: int | None, received: int, modulus: int,
                     max_delta: int) -> FrameStatus:
    """``OK``, ``COUNTER_REPEATED`` or ``COUNTER_SKIPPED`` for a received alive counter.

    ``previous`` None means no reference (first frame, or after a timeout): any counter
    is accepted and becomes the reference.
    """
    if previous is None:
        return FrameStatus.OK
    delta = (received - previous) % modulus
    if delta == 0:
        return FrameStatus.COUNTER_REPEATED
    if delta > max_delta:
        return FrameStatus.COUNTER_SKIPPED
    return FrameStatus.OK


@dataclass(frozen=True)
class _MessageSpec:
    """What the codec needs of one DBC message, looked up once at construction."""

    message: Message
    e2e_config: E2EConfig
    ranges: Mapping[str, SignalRange]
    """Every signal, CRC and counter included."""
    payload_signal_names: frozenset[str]
    """The signals the caller provides: all but CRC and counter."""
    layout: FrameLayout | None
    """Pack/unpack without cantools' generic path, where that gives the same bits."""


def _signal_range(message: Message, signal_name: str) -> SignalRange:
    signal = message.get_signal_by_name(signal_name)
    if signal.minimum is None or signal.maximum is None:
        raise ValueError(f"{message.name}.{signal_name} has no minimum/maximum in the DBC")
    return SignalRange(
        minimum=float(signal.minimum),
        maximum=float(signal.maximum),
        tolerance=abs(signal.scale) * _RANGE_TOLERANCE_STEPS,
    )


class MessageCodec:
    """Encoder/decoder of the DBC's signal messages; every one must be E2E protected (the
    XCP transport frames are not signal messages: ``dbc.signal_messages``).

    Args:
        database: the strict-loaded DBC (``antishuffle.bus.dbc.load_database()``).
        max_counter_delta: largest accepted counter step on decode (see module doc).

    The only state is the next alive counter of each message, for encoding: use one
    codec per sending node and do not share it between threads.
    """

    def __init__(self, database: Database, *,
                 max_counter_delta: int = DEFAULT_MAX_COUNTER_DELTA) -> None:
        e2e_configs = e2e.e2e_table(database)
        specs: dict[str, _MessageSpec] = {}
        for message in signal_messages(database):
            if message.name not in e2e_configs:
                raise ValueError(f"{message.name} has no E2E profile (DBC attribute E2EProfile)")
            e2e.check_layout(message)
            config = e2e_configs[message.name]
            if not 1 <= max_counter_delta < config.counter_modulus:
                raise ValueError(
                    f"max_counter_delta must be 1..{config.counter_modulus - 1}, "
                    f"got {max_counter_delta}"
                )
            signal_names = [signal.name for signal in message.signals]
            specs[message.name] = _MessageSpec(
                message=message,
                e2e_config=config,
                ranges=MappingProxyType(
                    {name: _signal_range(message, name) for name in signal_names}),
                payload_signal_names=frozenset(signal_names) - {CRC_SIGNAL, COUNTER_SIGNAL},
                layout=FrameLayout.of(message),   # pragma: no mutate (None: cantools' path, the same bits, only slower)
            )
        self._specs: Mapping[str, _MessageSpec] = MappingProxyType(specs)
        self._specs_by_frame: Mapping[tuple[int, bool], _MessageSpec] = MappingProxyType({
            (spec.message.frame_id, spec.message.is_extended_frame): spec
            for spec in specs.values()
        })
        self._max_counter_delta = max_counter_delta
        self._next_counter: dict[str, int] = {name: 0 for name in specs}

    # ----------------------------------------------------------------- lookup

    @property
    def message_names(self) -> tuple[str, ...]:
        return tuple(self._specs)

    def frame_id(self, message_name: str) -> int:
        """The frame id of ``message_name``; ``UnknownMessageError`` if not in the DBC."""
        return self._spec(message_name).message.frame_id

    def message_name(self, frame_id: int, *, is_extended_id: bool = False) -> str | None:
        """The message name of ``frame_id``, or None if the DBC has no such frame."""
        spec = self._specs_by_frame.get((frame_id, is_extended_id))
        return None if spec is None else spec.message.name

    def signal_range(self, message_name: str, signal_name: str) -> SignalRange:
        """The DBC range of one signal, in the signal's unit."""
        spec = self._spec(message_name)
        if signal_name not in spec.ranges:
            raise SignalSetError(f"{message_name} has no signal {signal_name!r}")
        return spec.ranges[signal_name]

    def payload_signal_names(self, message_name: str) -> frozenset[str]:
        """The signals ``encode`` expects for ``message_name`` (all but CRC and counter)."""
        return self._spec(message_name).payload_signal_names

    def e2e_config(self, message_name: str) -> E2EConfig:
        return self._spec(message_name).e2e_config

    # --------------------------------------------------------------- encoding

    def saturate(self, message_name: str, values: Mapping[str, float]) -> dict[str, float]:
        """``values`` with each one clipped to its DBC range: an explicit choice of the
        sender (e.g. a sensor that cannot report below 0). Non-finite values and
        unknown signal names are passed on unchanged, for ``encode`` to reject."""
        spec = self._spec(message_name)
        saturated = dict(values)
        for name, value in values.items():
            limits = spec.ranges.get(name)
            if limits is not None and isinstance(value, numbers.Real) and math.isfinite(value):
                saturated[name] = min(max(value, limits.minimum), limits.maximum)
        return saturated

    def encode(self, message_name: str, values: Mapping[str, float]) -> EncodedFrame:
        """Encode one frame of ``message_name`` from physical ``values``.

        ``values`` must name every payload signal and nothing else (not the CRC or the
        counter). Raises ``UnknownMessageError``, ``SignalSetError`` or
        ``SignalRangeError``; a failed call does not advance the counter.
        """
        spec = self._spec(message_name)
        if values.keys() != spec.payload_signal_names:
            given = frozenset(values)
            missing = sorted(spec.payload_signal_names - given)
            unexpected = sorted(given - spec.payload_signal_names)
            raise SignalSetError(
                f"{message_name}: missing signals {missing}, unexpected signals {unexpected}"
                + (f" ({CRC_SIGNAL} and {COUNTER_SIGNAL} are filled by the codec)"
                   if {CRC_SIGNAL, COUNTER_SIGNAL} & given else "")
            )
        for name, value in values.items():
            self._check_value(message_name, name, value, spec.ranges[name])

        counter = self._next_counter[message_name]
        with_e2e = {**values, COUNTER_SIGNAL: counter}
        with_e2e[CRC_SIGNAL] = 0   # pragma: no mutate (a placeholder: e2e.protect writes the CRC over it)
        if spec.layout is not None:
            frame = spec.layout.pack(with_e2e)
        else:
            # Unused bits stay 0 (cantools' default padding), as on the fast path.  The range
            # check with its slack is done above: cantools' own (strict) passes whatever it let
            # through, so turning it on again is equivalent, as is dropping the default scaling.
            frame = bytearray(spec.message.encode(
                with_e2e,
                scaling=True,    # pragma: no mutate
                strict=False))   # pragma: no mutate
        e2e.protect(frame, spec.e2e_config)
        self._next_counter[message_name] = (counter + 1) % spec.e2e_config.counter_modulus
        return EncodedFrame(
            message_name=message_name,
            frame_id=spec.message.frame_id,
            data=bytes(frame),
            counter=counter,
            is_extended_id=spec.message.is_extended_frame,
        )

    @staticmethod
    def _check_value(message_name: str, signal_name: str, value: object,
                     limits: SignalRange) -> None:
        # The type tests are a fast path: float and int are numbers.Real as well, so that
        # weakening them (an `and` for an `or`, a `type(None)`) is equivalent.
        real = type(value) is float or type(value) is int or isinstance(value, numbers.Real)  # pragma: no mutate
        if not real or not math.isfinite(value):
            raise SignalRangeError(message_name=message_name, signal_name=signal_name,
                                   value=value, bound_name="finite", bound=None)
        if value < limits.minimum - limits.tolerance:
            raise SignalRangeError(message_name=message_name, signal_name=signal_name,
                                   value=value, bound_name="minimum", bound=limits.minimum)
        if value > limits.maximum + limits.tolerance:
            raise SignalRangeError(message_name=message_name, signal_name=signal_name,
                                   value=value, bound_name="maximum", bound=limits.maximum)

    # --------------------------------------------------------------- decoding

    def decode(self, frame_id: int, data: bytes | bytearray, *, dlc: int | None = None,
               is_extended_id: bool = False,
               previous_counter: int | None = None) -> DecodeResult:
        """Decode one received frame; never raises for bad input (see module doc).

        Args:
            frame_id: arbitration id.
            data: payload bytes.
            dlc: the frame's DLC if known (e.g. ``can.Message.dlc``); a DLC that
                disagrees with ``len(data)`` is ``WRONG_DLC``.
            is_extended_id: True for a 29-bit id (the DBC has 11-bit ids only).
            previous_counter: the alive counter of the previous accepted frame of this
                message, or None for no reference.
        """
        spec = self._specs_by_frame.get((frame_id, bool(is_extended_id)))
        if spec is None:
            return DecodeResult(status=FrameStatus.UNKNOWN_ID, frame_id=frame_id,
                                detail="id not in the DBC")
        name = spec.message.name

        def reject(status: FrameStatus, detail: str, counter: int | None = None) -> DecodeResult:
            return DecodeResult(status=status, frame_id=frame_id, message_name=name,
                                counter=counter, detail=detail)

        length = len(data)
        if length != spec.message.length or (dlc is not None and dlc != length):
            return reject(FrameStatus.WRONG_DLC,
                          f"{length} data bytes, DLC {dlc}, DBC length {spec.message.length}")
        if not e2e.check(data, spec.e2e_config):
            return reject(FrameStatus.CRC_ERROR, f"{spec.e2e_config.profile} CRC mismatch")
        if spec.layout is not None:
            decoded = spec.layout.unpack(data)     # integers scaled: always finite numbers
        else:
            try:
                # the keywords spell out cantools' defaults: dropping them, or None for them, is equivalent
                decoded = spec.message.decode(bytes(data), decode_choices=False, scaling=True)  # pragma: no mutate
            except Exception as error:  # any failure of cantools is a bad frame
                return reject(FrameStatus.DECODE_ERROR, f"{type(error).__name__}: {error}")

        ranges = spec.ranges
        for signal_name, value in decoded.items():
            limits = ranges[signal_name]
            # a fast path, as in _check_value: weakening the type tests is equivalent
            real = type(value) is float or type(value) is int or isinstance(value, numbers.Real)  # pragma: no mutate
            if not (real and math.isfinite(value) and limits.contains(value)):
                return reject(FrameStatus.OUT_OF_RANGE,
                              f"{signal_name} = {value!r} outside "
                              f"[{limits.minimum:g}, {limits.maximum:g}]")

        counter = int(decoded[COUNTER_SIGNAL])
        counter_status = classify_counter(
            previous=previous_counter, received=counter,
            modulus=spec.e2e_config.counter_modulus, max_delta=self._max_counter_delta,
        )
        if counter_status is not FrameStatus.OK:
            return reject(counter_status, f"counter {counter} after {previous_counter}", counter)
        signals = {key: value for key, value in decoded.items()
                   if key not in (CRC_SIGNAL, COUNTER_SIGNAL)}
        return DecodeResult(status=FrameStatus.OK, frame_id=frame_id, message_name=name,
                            signals=MappingProxyType(signals), counter=counter)

    def _spec(self, message_name: str) -> _MessageSpec:
        try:
            return self._specs[message_name]
        except KeyError:
            raise UnknownMessageError(
                f"unknown message {message_name!r}; the DBC has {sorted(self._specs)}"
            ) from None
