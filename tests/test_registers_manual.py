"""The generic register codec (``drivers.registers``) against the manuals' own encodings and
textbook number ranges.

Expected values come from outside the codec: two's-complement ranges (an n-bit signed
integer holds -2**(n-1)..2**(n-1)-1), IEEE 754 single precision (largest finite value
(2 - 2**-23) * 2**127, 1.0 = 3F800000H), the ASD-B2's low-word-first 32-bit parameters (its
FC10 example writes 0BB8H then 0000H for 3000) and the Proxitron laser's MSW-first layout
(docs/devices.md), and the WT901C485's temperature scale (raw / 100 degC).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from seabench.drivers.registers import RawBlock, Reg, RegisterMap, _raw_range, block_span, decode_block

FLT_MAX = (2 - 2 ** -23) * 2.0 ** 127


@pytest.mark.parametrize("dtype, low, high", [
    ("u16", 0, 2 ** 16 - 1), ("i16", -(2 ** 15), 2 ** 15 - 1),
    ("u32", 0, 2 ** 32 - 1), ("i32", -(2 ** 31), 2 ** 31 - 1),
    ("f32", -FLT_MAX, FLT_MAX)])
def test_raw_ranges_are_the_textbook_ones(dtype, low, high):
    assert _raw_range(dtype) == (low, high)
    assert Reg(0, dtype).raw_range() == (low, high)


@pytest.mark.parametrize("dtype, raw, words", [
    ("u16", 0xFFFF, [0xFFFF]), ("i16", -1, [0xFFFF]), ("i16", -32768, [0x8000]),
    ("u32", 0x12345678, [0x1234, 0x5678]), ("i32", -2, [0xFFFF, 0xFFFE]),
    ("f32", 1.0, [0x3F80, 0x0000])])
def test_big_endian_words_msw_first(dtype, raw, words):
    reg = Reg(0, dtype)
    assert reg.raw_to_words(raw) == words and reg.words_to_raw(words) == raw


def test_low_word_first_is_the_asd_b2_layout():
    reg = Reg(0x0112, "i32", word_order="little")
    assert reg.raw_to_words(3000) == [0x0BB8, 0x0000]
    assert reg.words_to_raw([0x0BB8, 0x0000]) == 3000


def test_a_reg_declared_on_a_map_takes_the_attribute_name():
    class Device(RegisterMap):
        temperature = Reg(0x40, "i16", scale=0.01, unit="degC")

    assert Device.temperature.name == "temperature"
    assert Device.registers() == {"temperature": Device.temperature}
    assert Device.temperature.label() == "temperature (0x0040)"
    assert Reg(0x12).label() == "register (0x0012)"


@pytest.mark.parametrize("kwargs, message", [
    (dict(address=0x10, dtype="u8"),
     r"register 0x10: dtype 'u8' not one of \['f32', 'i16', 'i32', 'u16', 'u32'\]"),
    (dict(address=0x10, word_order="middle"),
     r"register : word_order must be 'big' or 'little'"),
    (dict(address=0x10000), r"address 65536 outside 0\.\.0xFFFF"),
    (dict(address=-1), r"address -1 outside 0\.\.0xFFFF"),
    (dict(address=0x10, function=5), r"function must be 3 or 4")])
def test_malformed_registers_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Reg(**kwargs)


def test_the_edges_of_the_address_space_and_both_word_orders_are_allowed():
    assert Reg(0xFFFF).address == 0xFFFF and Reg(0).address == 0
    assert Reg(1, "u32", word_order="little").word_order == "little"
    assert Reg(1, function=4).function == 4


def test_a_wrong_word_count_is_refused_naming_the_register():
    with pytest.raises(ValueError, match=r"register \(0x0002\): needs 2 word\(s\), got 1"):
        Reg(2, "u32").words_to_raw([1])


def test_decode_applies_scale_then_offset():
    assert Reg(0, "u16", scale=2.0).decode([3]) == 6.0
    assert Reg(0, "u16", offset=5.0).decode([10]) == 15.0
    assert Reg(0, "i16", scale=0.01).decode([2512]) == pytest.approx(25.12)   # WT901 TEMP
    assert Reg(0, "i16", scale=0.5, offset=-10.0).decode([0xFFFE]) == -11.0   # -2 * 0.5 - 10


def test_an_unscaled_integer_decodes_to_an_int():
    value = Reg(0, "i32").decode([0xFFFF, 0xFFFF])
    assert value == -1 and isinstance(value, int)
    assert Reg(0, "f32").decode([0x3F80, 0x0000]) == 1.0


def test_encode_inverts_scale_and_offset():
    assert Reg(0, "i16", scale=0.1, offset=-20.0).encode(-10.0) == [100]   # (-10 + 20) / 0.1
    assert Reg(0, "u16", scale=2.0, offset=1.0).encode(7.0) == [3]


@pytest.mark.parametrize("value", [-10.5, 10.5])
def test_each_bound_of_the_allowed_range_is_checked_alone(value):
    reg = Reg(0, "i16", unit="mm", minimum=-10, maximum=10, name="stroke")
    with pytest.raises(ValueError, match=rf"stroke \(0x0000\): {value}mm outside the allowed "
                                         r"range -10\.\.10mm"):
        reg.encode(value)
    with pytest.raises(ValueError, match="outside the allowed range"):
        Reg(0, "i16", maximum=10).encode(11)
    with pytest.raises(ValueError, match="outside the allowed range"):
        Reg(0, "i16", minimum=-10).encode(-11)


def test_the_bounds_themselves_are_allowed():
    reg = Reg(0, "i16", minimum=-10, maximum=10)
    assert (reg.encode(-10), reg.encode(10)) == ([0xFFF6], [0x000A])


def test_at_copies_the_layout_to_another_address():
    channel = Reg(0x10, "i16", scale=0.5, unit="ue", name="a")
    other = channel.at(0x20, name="b")
    assert (other.address, other.dtype, other.scale, other.unit, other.name) == \
        (0x20, "i16", 0.5, "ue", "b")
    assert channel.at(0x30).scale == 0.5


def test_a_value_that_does_not_fit_names_the_engineering_range():
    reg = Reg(0, "u16", scale=0.5, offset=10.0, unit="mm", name="gap")
    # raw 0..65535 is 10..32777.5 mm
    with pytest.raises(ValueError, match=r"gap \(0x0000\): 40000.0mm does not fit u16 "
                                         r"\(allowed 10\.\.32777\.5mm\)"):
        reg.encode(40000.0)
    with pytest.raises(ValueError, match=r"allowed -32768\.\.32767"):
        Reg(0, "i16").encode(40000)
    flipped = Reg(0, "i16", scale=-2.0, offset=1.0)  # a negative scale: the range is sorted
    with pytest.raises(ValueError, match=r"allowed -65533\.\.65537\)"):
        flipped.encode(1e6)
    with pytest.raises(ValueError, match=r"value nan is not finite"):
        Reg(0, "i16", name="x").encode(math.nan)


def test_block_span_and_decode_block():
    regs = [Reg(0x10, "u16", name="a"), Reg(0x12, "i32", name="b")]
    assert block_span(regs) == (0x10, 4)
    assert decode_block(regs, 0x10, [7, 0, 0xFFFF, 0xFFFF]) == {"a": 7, "b": -1}


@pytest.mark.parametrize("start, words", [(0x11, [0, 0, 0, 0]), (0x10, [0, 0, 0])])
def test_a_register_outside_the_block_is_refused(start, words):
    """One register before the block's start, or one whose second word is past its end."""
    regs = [Reg(0x10, "u16", name="a"), Reg(0x12, "i32", name="b")]
    with pytest.raises(ValueError, match=rf"is not inside the block 0x{start:04X}\+{len(words)}"):
        decode_block(regs, start, words)


@pytest.mark.parametrize("dtype", ["u16", "i16", "u32", "i32", "f32"])
@pytest.mark.parametrize("order", ["big", "little"])
def test_a_raw_block_is_its_registers_one_by_one(dtype, order):
    # five registers of one type in a row, to and from their words in one struct call each
    # way: the same raws as Reg.words_to_raw register by register, and back
    reg = Reg(0x12, dtype, order)
    n = reg.words
    block = RawBlock(reg, 5)
    rng = np.random.default_rng(11)
    for _ in range(200):
        words = rng.integers(0, 1 << 16, 5 * n).tolist()
        raws = block.decode(words)
        expected = [reg.words_to_raw(words[k * n:(k + 1) * n]) for k in range(5)]
        if dtype == "f32":
            assert [r if math.isfinite(r) else repr(r) for r in raws] == \
                   [r if math.isfinite(r) else repr(r) for r in expected]
            continue
        assert list(raws) == expected
        assert list(block.encode(raws)) == words
    assert block.encode([3000] * 5)[:n] == tuple(Reg(0, dtype, order).raw_to_words(3000))
