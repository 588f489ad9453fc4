"""Register maps declared as data.

A driver is a small class over a ``RegisterMap``: each ``Reg`` says where a value lives, its
type, word order, scale, offset and unit, and whether it may be written. The simulated twins
keep their own images of the devices (``sim/manuals.py``, transcribed separately from
docs/devices.md), so a driver and its twin disagree when one of them has a fact wrong.

Engineering value = raw * scale + offset, where raw is the integer (or float32) the words
encode.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field, replace
from typing import Iterable, Literal

WordOrder = Literal["big", "little"]

_DTYPES = {
    # name: (words, struct code, signed integer?)
    "u16": (1, "H", False),
    "i16": (1, "h", True),
    "u32": (2, "I", False),
    "i32": (2, "i", True),
    "f32": (2, "f", False),
}
#: per dtype, the two views of the same bytes (value, 16-bit words), compiled once
_CODECS = {name: (struct.Struct(">" + code), struct.Struct(">" + "H" * n))
           for name, (n, code, _) in _DTYPES.items()}


def _raw_range(dtype: str) -> tuple[float, float]:
    n, code, signed = _DTYPES[dtype]
    if code == "f":
        return (-3.4028234663852886e38, 3.4028234663852886e38)
    bits = 16 * n
    return (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)


_RAW_RANGES = {name: _raw_range(name) for name in _DTYPES}


class RawBlock:
    """The raw values of ``count`` consecutive registers of ``reg``'s type and word order (a
    drive's five monitors, say) to and from their words, one struct call each way instead
    of one ``words_to_raw`` per register. Integers unscaled, as ``Reg.words_to_raw``."""

    def __init__(self, reg: "Reg", count: int):
        n, code, _ = _DTYPES[reg.dtype]
        order = "<" if reg.word_order == "little" else ">"   # the words' order in each value
        self.first = reg.address
        self.count = count
        self.words = n * count
        self._values = struct.Struct(order + code * count)
        self._words = struct.Struct(order + "H" * self.words)

    def decode(self, words: Iterable[int]) -> tuple:
        return self._values.unpack(self._words.pack(*words))

    def encode(self, raws: Iterable[int | float]) -> tuple[int, ...]:
        return self._words.unpack(self._values.pack(*raws))


@dataclass(frozen=True)
class Reg:
    """One value in a device's register space."""

    address: int
    dtype: str = "u16"
    word_order: WordOrder = "big"
    scale: float = 1.0
    offset: float = 0.0
    unit: str = ""
    writable: bool = False
    function: int = 3  # 3 = holding registers, 4 = input registers
    minimum: float | None = None  # allowed engineering range for writes
    maximum: float | None = None
    doc: str = ""
    name: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        if self.dtype not in _DTYPES:
            raise ValueError(f"register {self.name or hex(self.address)}: dtype {self.dtype!r} "
                             f"not one of {sorted(_DTYPES)}")
        if self.word_order not in ("big", "little"):
            raise ValueError(f"register {self.name}: word_order must be 'big' or 'little'")
        if not 0 <= self.address <= 0xFFFF:
            raise ValueError(f"register {self.name}: address {self.address} outside 0..0xFFFF")
        if self.function not in (3, 4):
            raise ValueError(f"register {self.name}: function must be 3 or 4")

    def __set_name__(self, owner: type, name: str) -> None:  # when declared on a RegisterMap
        object.__setattr__(self, "name", name)

    @property
    def words(self) -> int:
        return _DTYPES[self.dtype][0]

    @property
    def is_float(self) -> bool:
        return self.dtype == "f32"

    def raw_range(self) -> tuple[float, float]:
        return _RAW_RANGES[self.dtype]

    def label(self) -> str:
        return f"{self.name or 'register'} (0x{self.address:04X})"

    # -- codec ---------------------------------------------------------------------------
    def raw_to_words(self, raw: int | float) -> list[int]:
        raw_codec, words_codec = _CODECS[self.dtype]
        words = list(words_codec.unpack(raw_codec.pack(raw)))
        return words[::-1] if self.word_order == "little" else words

    def words_to_raw(self, words: Iterable[int]) -> int | float:
        words = [int(w) & 0xFFFF for w in words]
        if len(words) != self.words:
            raise ValueError(f"{self.label()}: needs {self.words} word(s), got {len(words)}")
        if self.word_order == "little":
            words.reverse()
        raw_codec, words_codec = _CODECS[self.dtype]
        return raw_codec.unpack(words_codec.pack(*words))[0]

    def decode(self, words: Iterable[int]) -> float | int:
        """Words as read from the device → engineering value."""
        raw = self.words_to_raw(words)
        if self.scale == 1.0 and self.offset == 0.0 and not self.is_float:
            return raw
        return raw * self.scale + self.offset

    def encode(self, value: float) -> list[int]:
        """Engineering value → words to write. Raises ValueError naming the register and the
        allowed range when the value does not fit."""
        lo, hi = self.minimum, self.maximum
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise ValueError(f"{self.label()}: {value}{self.unit} outside the allowed range "
                             f"{lo}..{hi}{self.unit}")
        raw = (value - self.offset) / self.scale
        if not self.is_float:
            if not math.isfinite(raw):
                raise ValueError(f"{self.label()}: value {value} is not finite")
            raw = int(round(raw))
            rlo, rhi = self.raw_range()
            if not rlo <= raw <= rhi:
                elo, ehi = sorted((rlo * self.scale + self.offset, rhi * self.scale + self.offset))
                raise ValueError(f"{self.label()}: {value}{self.unit} does not fit {self.dtype} "
                                 f"(allowed {elo:g}..{ehi:g}{self.unit})")
        return self.raw_to_words(raw)

    def at(self, address: int, **changes) -> "Reg":
        """The same layout at another address (for arrays of channels)."""
        return replace(self, address=address, **changes)


class RegisterMap:
    """A device's registers, declared as ``Reg`` class attributes."""

    @classmethod
    def registers(cls) -> dict[str, Reg]:
        out: dict[str, Reg] = {}
        for klass in reversed(cls.__mro__):
            for name, value in vars(klass).items():
                if isinstance(value, Reg):
                    out[name] = value
        return out


def block_span(regs: Iterable[Reg]) -> tuple[int, int]:
    """(first address, word count) of the smallest block that covers ``regs``."""
    regs = list(regs)
    start = min(r.address for r in regs)
    end = max(r.address + r.words for r in regs)
    return start, end - start


def decode_block(regs: Iterable[Reg], start: int, words: list[int]) -> dict[str, float | int]:
    """Decode every register of ``regs`` from a block read starting at ``start``."""
    out = {}
    for r in regs:
        i = r.address - start
        if i < 0 or i + r.words > len(words):
            raise ValueError(f"{r.label()} is not inside the block 0x{start:04X}+{len(words)}")
        out[r.name] = r.decode(words[i:i + r.words])
    return out
