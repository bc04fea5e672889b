"""The summary ``scripts/reproduce_paper.py`` prints (``diagrams.results.report.summary_lines``): every
float with 4 significant digits, trailing zeros included (the README promises 4; ``:.4g`` printed 0.198
for 0.1980 and 1.02 for 1.020), relative errors in percent, integers and ``None`` as they are."""
from __future__ import annotations

import re
from types import SimpleNamespace

import pytest

from diagrams.results.report import number, summary_lines

#: a number as the summary prints it: optional sign, digits with an optional point, optional exponent
NUMBER = re.compile(r"^-?(\d+(?:\.\d*)?)(e[+-]\d+)?$")


def significant_digits(token: str) -> int:
    """Significant digits of a printed number, trailing zeros counted (they are digits the printer kept)."""
    return len(NUMBER.match(token).group(1).replace(".", "").lstrip("0"))


@pytest.mark.parametrize("value, printed", [(0.198, "0.1980"), (1.02, "1.020"), (0.00422, "0.004220"),
                                            (130.0, "130.0"), (1234.0, "1234"), (12345.0, "1.234e+04"),
                                            (2.5e-3, "0.002500"), (1.0e-5, "1.000e-05"), (-3.0, "-3.000"),
                                            (0.99995, "1.000"), (0.0, "0"), (float("nan"), "nan")])
def test_a_float_prints_with_4_significant_digits(value, printed):
    assert number(value) == printed
    if printed not in ("0", "nan"):
        assert significant_digits(printed) == 4
        assert abs(float(printed) - value) <= 5e-4 * abs(value)   # rounded, to half a unit of the 4th digit


def test_integers_lists_and_none_print_as_they_are():
    assert number(112) == "112" and number([150, 301]) == "[150, 301]" and number(None) == "none"
    assert number(True) == "true" and number([0.5, 2]) == "[0.5000, 2]"


SECTIONS = {   # values whose 4-digit rounding ends in zeros: what printed 3 digits or fewer before
    "cartesian": {"x": {"max_reference_step_m": 0.00422, "gain_rel_error_median": 0.00198, "gain_rel_error_max": 0.0102,
                        "evaluation_window_samples": [150, 301], "steps_to_1pct": 112, "cost_ratio_vs_lqr": 1.02},
                  "y": {"max_reference_step_m": 0.0023, "gain_rel_error_median": 0.0013, "gain_rel_error_max": 0.02,
                        "evaluation_window_samples": [150, 301], "steps_to_1pct": 116, "cost_ratio_vs_lqr": 1.0}},
    "joint": {"rms_error_after_5s": {"dob": 0.00012, "no_dob": 0.00095, "pd": 0.0084}, "certified": True,
              "certified_bound": 0.0025},
}


def test_every_number_of_the_summary_has_4_significant_digits():
    lines = summary_lines(SimpleNamespace(label="two_link paper"), SECTIONS)
    assert [line.split(":")[0] for line in lines] == ["[two_link paper] cartesian x", "[two_link paper] cartesian y",
                                                      "[two_link paper] joint"]
    floats = 0
    for line in lines:
        body = line.split(": ", 1)[1]
        for token in re.findall(r"(?<![\w\[.])-?\d[\d.]*(?:e[+-]\d+)?(?![\w.])", body.replace("[150, 301]", "")):
            if "." in token or "e" in token:
                assert significant_digits(token) == 4, (token, line)
                floats += 1
    assert floats == 4 + 4 + 4      # every float of SECTIONS printed (the percent ones too), none skipped
    assert "gain_rel_error_median=0.1980 %" in lines[0] and "cost_ratio_vs_lqr=1.020" in lines[0]
    assert "max_reference_step_m=0.004220" in lines[0] and "steps_to_1pct=112" in lines[0]
    assert lines[2].endswith("certified true, bound 0.002500 rad")
