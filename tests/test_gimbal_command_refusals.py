"""format_command refuses what is not a real angle by name (#23 item 3):
a 400-digit integer was an OverflowError, the string "1.5" and True were
accepted as angles."""

import math
from fractions import Fraction

import numpy as np
import pytest

from common.codec import gimbal_link as gl


@pytest.mark.parametrize("bad", [10 ** 400, -(10 ** 400), "1.5", True, False, None, b"1.5", [1.0],
                                 complex(1, 0)])
def test_format_command_refuses_non_angles_by_name(bad):
    with pytest.raises(ValueError) as e:
        gl.format_command("E", bad)
    msg = str(e.value)
    assert msg.startswith("angle_rad=")
    assert len(msg) < 200  # a 400-digit value is shortened, not printed whole


def test_format_command_huge_integer_says_what_is_allowed():
    with pytest.raises(ValueError, match=r"angle_rad=.*characters.*<= 100"):
        gl.format_command("A", 10 ** 400)


def test_format_command_takes_real_numbers_of_any_type():
    assert gl.format_command("E", 1) == b"E1.000000\n"
    assert gl.format_command("A", np.float32(0.5)) == b"A0.500000\n"
    assert gl.format_command("A", np.float64(-0.25)) == b"A-0.250000\n"
    assert gl.format_command("E", Fraction(1, 4)) == b"E0.250000\n"
    assert gl.format_command("E", np.int64(2)) == b"E2.000000\n"


def _pair_outcome(fn, el, az):
    try:
        return ("ok", fn(el, az))
    except Exception as e:  # noqa: BLE001 - the error is what is compared
        return ("error", type(e).__name__, str(e))


def test_command_pair_is_the_two_lines_with_the_same_errors():
    def two(el, az):
        return gl.format_command("E", el) + gl.format_command("A", az)
    rng = np.random.default_rng(7)
    values = [0.0, -0.0, 1e-7, -1e-7, -4.9e-7, -5e-7, -5.1e-7, 5e-7, 100.0, -100.0, 100.0000001,
              -100.0000001, math.nan, math.inf, -math.inf, 1, -3, True, "1.5", None, 2**2000,
              np.float64(0.25), Fraction(1, 3), 1.5707963267948966, -3.141592653589793]
    values += [float(x) for x in rng.uniform(-101.0, 101.0, 300)]
    values += [float(x) for x in rng.normal(0.0, 1e-6, 100)]
    for el in values:
        for az in values[:30] + [el]:
            assert _pair_outcome(gl.format_command_pair, el, az) == _pair_outcome(two, el, az), (el, az)
