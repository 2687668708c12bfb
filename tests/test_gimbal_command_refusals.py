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
