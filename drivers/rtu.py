"""Modbus RTU framing and wire timing, shared by the links, the simulated buses and the
bus-time arithmetic in ``bench perf``.

References: Modbus over Serial Line v1.02 (character of 11 bits, t1.5/t3.5 rules, fixed
750 us / 1.75 ms above 19200 baud) and the Modbus Application Protocol v1.1b3 (PDUs).
"""
from __future__ import annotations

import functools
import struct
from dataclasses import dataclass
from typing import NamedTuple

READ_COILS = 0x01
READ_HOLDING = 0x03
READ_INPUT = 0x04
WRITE_SINGLE = 0x06
WRITE_MULTIPLE = 0x10

MAX_READ_WORDS = 125
MAX_WRITE_WORDS = 123


def _make_crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        table.append(crc)
    return table


_CRC_TABLE = _make_crc_table()


#: CRCs of recent frames by content: a frame's CRC is computed where it is encoded and looked
#: up where it is checked, and a control loop sends the same requests (and write echoes) over
#: and over. Bounded: cleared when full.
_CRC_MEMO: dict[bytes, int] = {}
_CRC_MEMO_MAX = 4096


def crc16(data: bytes) -> int:
    """Modbus CRC-16 (polynomial 0xA001 reflected, initial 0xFFFF)."""
    key = bytes(data)
    crc = _CRC_MEMO.get(key)
    if crc is not None:
        return crc
    crc = 0xFFFF
    table = _CRC_TABLE
    for b in key:
        crc = (crc >> 8) ^ table[(crc ^ b) & 0xFF]
    if len(_CRC_MEMO) >= _CRC_MEMO_MAX:
        _CRC_MEMO.clear()
    _CRC_MEMO[key] = crc
    return crc


def add_crc(frame: bytes) -> bytes:
    """Append the CRC, low byte first as it goes on the wire."""
    return frame + struct.pack("<H", crc16(frame))


def check_crc(adu: bytes) -> bool:
    return len(adu) >= 4 and crc16(adu[:-2]) == struct.unpack("<H", adu[-2:])[0]


# ---------------------------------------------------------------------------------------
# Timing


def bits_per_char(parity: str = "N", stopbits: int = 1, bytesize: int = 8) -> int:
    """Bits on the wire per character: start + data + parity + stop bits."""
    return 1 + bytesize + (0 if parity.upper() == "N" else 1) + stopbits


def char_time_s(baudrate: int, parity: str = "N", stopbits: int = 1, bytesize: int = 8) -> float:
    return bits_per_char(parity, stopbits, bytesize) / baudrate


def t35_s(baudrate: int, parity: str = "N", stopbits: int = 1, bytesize: int = 8) -> float:
    """Minimum silence between frames: 3.5 characters, fixed 1.75 ms above 19200 baud."""
    if baudrate > 19200:
        return 1.75e-3
    return 3.5 * char_time_s(baudrate, parity, stopbits, bytesize)


def t15_s(baudrate: int, parity: str = "N", stopbits: int = 1, bytesize: int = 8) -> float:
    """Largest gap allowed inside a frame: 1.5 characters, fixed 750 us above 19200 baud."""
    if baudrate > 19200:
        return 0.75e-3
    return 1.5 * char_time_s(baudrate, parity, stopbits, bytesize)


@dataclass(frozen=True)
class LineSettings:
    """Serial framing of one bus."""

    baudrate: int = 115200
    parity: str = "N"
    stopbits: int = 2
    bytesize: int = 8

    # (computed once per instance: every transaction asks for them, links and buses alike)
    @functools.cached_property
    def char_s(self) -> float:
        return char_time_s(self.baudrate, self.parity, self.stopbits, self.bytesize)

    @functools.cached_property
    def t35_s(self) -> float:
        return t35_s(self.baudrate, self.parity, self.stopbits, self.bytesize)

    def frame_s(self, nbytes: int) -> float:
        return nbytes * self.char_s


def request_size(function: int, count: int) -> int:
    """Bytes of an RTU request ADU (address + PDU + CRC)."""
    if function in (READ_HOLDING, READ_INPUT, WRITE_SINGLE):
        return 8
    if function == WRITE_MULTIPLE:
        return 9 + 2 * count
    raise ValueError(f"function 0x{function:02X} not supported")


def response_size(function: int, count: int) -> int:
    """Bytes of a normal RTU response ADU."""
    if function in (READ_HOLDING, READ_INPUT):
        return 5 + 2 * count
    if function in (WRITE_SINGLE, WRITE_MULTIPLE):
        return 8
    raise ValueError(f"function 0x{function:02X} not supported")


EXCEPTION_RESPONSE_SIZE = 5


def transaction_s(line: LineSettings, function: int, count: int, *, silence_s: float = 0.0,
                  response_delay_s: float = 0.0) -> float:
    """Theoretical minimum time one transaction occupies the bus.

    gap before the request (t3.5 or the device's required silence, whichever is longer)
    + request frame + t3.5 (the device detects the end of the request) + processing/response
    delay + response frame.
    """
    gap = max(line.t35_s, silence_s)
    frames = line.frame_s(request_size(function, count) + response_size(function, count))
    return gap + frames + line.t35_s + response_delay_s


# ---------------------------------------------------------------------------------------
# PDUs


def encode_read(unit: int, function: int, address: int, count: int) -> bytes:
    return add_crc(struct.pack(">BBHH", unit, function, address, count))


def encode_write_single(unit: int, address: int, value: int) -> bytes:
    return add_crc(struct.pack(">BBHH", unit, WRITE_SINGLE, address, value & 0xFFFF))


def encode_write_multiple(unit: int, address: int, values: list[int]) -> bytes:
    body = struct.pack(">BBHHB", unit, WRITE_MULTIPLE, address, len(values), 2 * len(values))
    body += _words(len(values)).pack(*[v & 0xFFFF for v in values])
    return add_crc(body)


@functools.lru_cache(maxsize=256)
def _words(count: int) -> struct.Struct:
    """The big-endian codec of ``count`` 16-bit words (compiled once per count)."""
    return struct.Struct(f">{count}H")


def expected_request_length(buf: bytes) -> int | None:
    """Length of the request ADU at the start of ``buf``; None if not yet known.

    Used by a server that frames by length (as pymodbus does) instead of by silence.
    """
    if len(buf) < 2:
        return None
    fc = buf[1]
    if fc in (READ_COILS, 0x02, READ_HOLDING, READ_INPUT, 0x05, WRITE_SINGLE):
        return 8
    if fc in (0x0F, WRITE_MULTIPLE):
        if len(buf) < 7:
            return None
        return 9 + buf[6]
    return -1  # unknown function: caller resynchronises on silence


def expected_response_length(buf: bytes) -> int | None:
    """Length of the response ADU at the start of ``buf``; None if not yet known."""
    if len(buf) < 2:
        return None
    fc = buf[1]
    if fc & 0x80:
        return EXCEPTION_RESPONSE_SIZE
    if fc in (READ_COILS, 0x02, READ_HOLDING, READ_INPUT):
        if len(buf) < 3:
            return None
        return 5 + buf[2]
    return 8


class Request(NamedTuple):
    """A decoded request ADU (a named tuple: two are made per transaction, by the driver
    and by the device that decodes it, and a tuple is several times cheaper to make than a
    frozen dataclass)."""

    unit: int
    function: int
    address: int
    count: int
    values: tuple[int, ...] = ()


def decode_request(adu: bytes) -> Request:
    """Decode a request ADU (CRC already checked). Raises ValueError for malformed frames."""
    unit, fc = adu[0], adu[1]
    if fc in (READ_HOLDING, READ_INPUT):
        address, count = struct.unpack(">HH", adu[2:6])
        return Request(unit, fc, address, count)
    if fc == WRITE_SINGLE:
        address, value = struct.unpack(">HH", adu[2:6])
        return Request(unit, fc, address, 1, (value,))
    if fc == WRITE_MULTIPLE:
        address, count, nbytes = struct.unpack(">HHB", adu[2:7])
        if nbytes != 2 * count or len(adu) != 9 + nbytes:
            raise ValueError("byte count does not match register count")
        values = _words(count).unpack(adu[7:7 + nbytes])
        return Request(unit, fc, address, count, values)
    return Request(unit, fc, 0, 0)


def encode_read_response(unit: int, function: int, values: list[int]) -> bytes:
    body = struct.pack(">BBB", unit, function, 2 * len(values))
    body += _words(len(values)).pack(*[v & 0xFFFF for v in values])
    return add_crc(body)


def encode_write_response(unit: int, function: int, address: int, value_or_count: int) -> bytes:
    return add_crc(struct.pack(">BBHH", unit, function, address, value_or_count & 0xFFFF))


def encode_exception(unit: int, function: int, code: int) -> bytes:
    return add_crc(struct.pack(">BBB", unit, function | 0x80, code))


class FrameError(ValueError):
    """A response frame is malformed (bad CRC, wrong length, wrong echo)."""


class ExceptionResponse(Exception):
    """The device answered with a Modbus exception (internal; the link translates it)."""

    def __init__(self, code: int, function: int):
        super().__init__(code, function)
        self.code, self.function = code, function


def decode_response(req: Request, adu: bytes) -> list[int]:
    """Check and decode a response ADU to ``req``.

    Returns the register values read (empty for writes). Raises ``FrameError`` for a frame
    that cannot be trusted and ``ExceptionResponse`` for an exception reply.
    """
    if not check_crc(adu):
        raise FrameError(f"CRC mismatch in {adu.hex(' ')}")
    if adu[0] != req.unit:
        raise FrameError(f"reply from unit {adu[0]} to a request for unit {req.unit}")
    fc = adu[1]
    if fc == req.function | 0x80:
        if len(adu) != EXCEPTION_RESPONSE_SIZE:
            raise FrameError(f"exception reply of {len(adu)} bytes")
        raise ExceptionResponse(adu[2], req.function)
    if fc != req.function:
        raise FrameError(f"reply function 0x{fc:02X} to request 0x{req.function:02X}")
    if fc in (READ_HOLDING, READ_INPUT):
        nbytes = adu[2]
        if nbytes != 2 * req.count or len(adu) != 5 + nbytes:
            raise FrameError(f"read reply with {nbytes} data bytes, expected {2 * req.count}")
        return list(_words(req.count).unpack(adu[3:3 + nbytes]))
    if fc in (WRITE_SINGLE, WRITE_MULTIPLE):
        if len(adu) != 8:
            raise FrameError(f"write reply of {len(adu)} bytes")
        address, value = struct.unpack(">HH", adu[2:6])
        expected = req.values[0] if fc == WRITE_SINGLE else req.count
        if address != req.address or value != expected:
            raise FrameError("write reply does not echo the request")
        return []
    raise FrameError(f"unsupported function 0x{fc:02X}")


def encode_request(req: Request) -> bytes:
    if req.function in (READ_HOLDING, READ_INPUT):
        return encode_read(req.unit, req.function, req.address, req.count)
    if req.function == WRITE_SINGLE:
        return encode_write_single(req.unit, req.address, req.values[0])
    if req.function == WRITE_MULTIPLE:
        return encode_write_multiple(req.unit, req.address, list(req.values))
    raise ValueError(f"function 0x{req.function:02X} not supported")
