"""Invalid terrain parameters and profile files are refused with a message that says what is
wrong: TerrainParameterError (params.py) / ProfileError (profile.py) naming the parameter,
file, key and offending value.

Run: cd /work/main && PYTHONPATH=. python -m pytest tests/test_terrain_bad_input.py -q
"""
from __future__ import annotations

import math

import pytest

from terrain_fmu.params import YE_RULE_EXACT, YE_RULE_PAPER, TerrainParameterError, TerrainParams
from terrain_fmu.profile import ProfileError, load_profile

NAN, INF = float("nan"), float("inf")


def refused(**bad) -> str:
    """The message of the TerrainParameterError raised by TerrainParams(**bad)."""
    with pytest.raises(TerrainParameterError) as info:
        TerrainParams(**bad)
    return str(info.value)


# --- TerrainParams -------------------------------------------------------------------------

BAD_VALUES = [
    ("k_g", -4e5), ("k_g", 0.0), ("k_g", 0), ("k_g", NAN), ("k_g", INF), ("k_g", -INF),
    ("n", 0.0), ("n", -1.5), ("n", NAN), ("n", INF),
    ("c_a", -0.2), ("c_a", -1e-12), ("c_a", NAN), ("c_a", INF),
    ("a", -1.0), ("a", NAN), ("a", INF),
    ("beta", -0.5), ("beta", NAN),
    ("footprint", 0.0), ("footprint", -0.01), ("footprint", NAN), ("footprint", INF),
    # non-numbers, including strings that look like numbers and booleans
    ("k_g", "4e5"), ("k_g", "stiff"), ("c_a", "0.2"), ("n", "one and a half"), ("a", "x"),
    ("beta", ""), ("footprint", "1cm"), ("k_g", None), ("n", True), ("k_g", [4e5]),
]


@pytest.mark.parametrize("name, value", BAD_VALUES, ids=[f"{n}={v!r}" for n, v in BAD_VALUES])
def test_bad_material_value_is_refused_naming_parameter_and_value(name, value):
    msg = refused(**{name: value})
    assert name in msg
    assert repr(value) in msg


@pytest.mark.parametrize("value", [2, -1, True, False, "x", 0.5, None, NAN])
def test_bad_ye_rule_is_refused_naming_it_and_the_value(value):
    msg = refused(ye_rule=value)
    assert "ye_rule" in msg and repr(value) in msg


@pytest.mark.parametrize("rule", [YE_RULE_EXACT, YE_RULE_PAPER])
def test_both_ye_rules_are_accepted(rule):
    assert TerrainParams(ye_rule=rule).ye_rule == rule


@pytest.mark.parametrize("lc, lr", [(1.5, None), (None, 2.0)])
def test_lambda_fixed_pair_set_by_half_is_refused(lc, lr):
    msg = refused(lambda_c_fixed=lc, lambda_r_fixed=lr)
    assert "lambda_c_fixed" in msg and "lambda_r_fixed" in msg
    assert repr(lc if lc is not None else lr) in msg


@pytest.mark.parametrize("lc, lr, culprit", [
    (0.5, 2.0, "lambda_c_fixed"),          # below 1
    (0.999, 0.999, "lambda_c_fixed"),
    (-1.0, 1.0, "lambda_c_fixed"),
    (NAN, 2.0, "lambda_c_fixed"),
    (2.0, 1.5, "lambda_r_fixed"),          # lambda_r < lambda_c: restitution softer
    (1.0, 0.5, "lambda_r_fixed"),          # ... and below 1
    (1.0, INF, "lambda_r_fixed"),
    (1.0, "2", "lambda_r_fixed"),
])
def test_bad_lambda_fixed_pair_is_refused_naming_the_culprit(lc, lr, culprit):
    msg = refused(lambda_c_fixed=lc, lambda_r_fixed=lr)
    value = lc if culprit == "lambda_c_fixed" else lr
    assert culprit in msg and repr(value) in msg


def test_valid_lambda_fixed_pair_is_accepted():
    p = TerrainParams(lambda_c_fixed=1.0, lambda_r_fixed=1.0)
    assert (p.lambda_c_fixed, p.lambda_r_fixed) == (1.0, 1.0)
    p = TerrainParams(lambda_c_fixed=1.2, lambda_r_fixed=3.0)
    assert (p.lambda_c_fixed, p.lambda_r_fixed) == (1.2, 3.0)


def test_replaced_validates_again():
    with pytest.raises(TerrainParameterError, match="k_g"):
        TerrainParams().replaced(k_g=-1.0)


def test_boundary_values_that_are_allowed():
    # zero damping, zero hardening, zero growth rate are plain Hunt-Crossley, not errors
    p = TerrainParams(c_a=0.0, a=0.0, beta=0.0, n=1e-3, k_g=1e-300, footprint=1e-9)
    assert p.b_g == 0.0


# --- profile files -------------------------------------------------------------------------

BASE = TerrainParams(k_g=4e5, c_a=0.2, n=1.5, a=0.0, beta=1.0, footprint=0.02, ye_rule=YE_RULE_PAPER)


def write(tmp_path, text, name="profile.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def profile_error(path) -> str:
    with pytest.raises(ProfileError) as info:
        load_profile(path, BASE)
    assert isinstance(info.value, TerrainParameterError)      # one except clause catches both
    return str(info.value)


def test_missing_file_is_refused_naming_it(tmp_path):
    path = str(tmp_path / "no_such_profile.toml")
    msg = profile_error(path)
    assert path in msg


def test_directory_is_not_a_profile_file(tmp_path):
    msg = profile_error(str(tmp_path))
    assert str(tmp_path) in msg


@pytest.mark.parametrize("path", ["", None, 3])
def test_empty_or_non_string_path_is_refused(path):
    msg = profile_error(path)
    assert "profile" in msg and repr(path) in msg


@pytest.mark.parametrize("text", [
    "[[segment]\nk_g = 1e5\n",            # unclosed array-of-tables header
    "[[segment]]\nk_g = \n",              # value missing
    "[[segment]]\nk_g = 1e5\nk_g = 2e5\n",  # duplicate key
    "segment = [1, 2\n",                  # unclosed array
])
def test_malformed_toml_is_refused_naming_the_file(tmp_path, text):
    path = write(tmp_path, text)
    msg = profile_error(path)
    assert path in msg and "TOML" in msg


def test_unknown_top_level_key_is_refused_naming_it(tmp_path):
    path = write(tmp_path, 'regions = 3\n[[segment]]\nk_g = 1e5\n')
    msg = profile_error(path)
    assert path in msg and "regions" in msg


def test_no_segments_is_refused(tmp_path):
    path = write(tmp_path, "segment = []\n")
    msg = profile_error(path)
    assert path in msg and "segment" in msg


def test_unknown_segment_key_is_refused_naming_it(tmp_path):
    path = write(tmp_path, '[[segment]]\nx_end = 1.0\n[[segment]]\nstiffness = 1e5\n')
    msg = profile_error(path)
    assert path in msg and "segment[1]" in msg and "stiffness" in msg


@pytest.mark.parametrize("key", ["footprint", "ye_rule", "lambda_c_fixed"])
def test_non_material_params_cannot_be_set_per_segment(tmp_path, key):
    path = write(tmp_path, f'[[segment]]\n{key} = 1\n')
    msg = profile_error(path)
    assert path in msg and key in msg


@pytest.mark.parametrize("key, toml_value, shown", [
    ("k_g", '"stiff"', "'stiff'"),
    ("k_g", '"4e5"', "'4e5'"),
    ("c_a", "true", "True"),
    ("n", "[1.5]", "[1.5]"),
    ("a", "inf", "inf"),
    ("beta", "nan", "nan"),
])
def test_non_number_material_value_is_refused_naming_key_and_value(tmp_path, key, toml_value, shown):
    path = write(tmp_path, f'[[segment]]\nx_end = 1.0\n[[segment]]\n{key} = {toml_value}\n')
    msg = profile_error(path)
    assert path in msg and "segment[1]" in msg and key in msg and shown in msg


@pytest.mark.parametrize("key, value", [("k_g", "-5e4"), ("k_g", "0"), ("c_a", "-0.1"), ("n", "0.0"),
                                        ("a", "-2"), ("beta", "-1e-3")])
def test_out_of_range_material_value_is_refused_naming_key_and_value(tmp_path, key, value):
    path = write(tmp_path, f'[[segment]]\nx_end = 2.0\n{key} = {value}\n[[segment]]\n')
    msg = profile_error(path)
    assert path in msg and "segment[0]" in msg and key in msg
    assert repr(float(value)) in msg


def test_negative_k_g_in_a_segment_names_k_g_and_the_value(tmp_path):
    path = write(tmp_path, '[[segment]]\nx_end = 1.0\n[[segment]]\nk_g = -80000.0\n')
    msg = profile_error(path)
    assert "k_g" in msg and "-80000.0" in msg and path in msg


@pytest.mark.parametrize("ends", [(2.0, 1.0), (1.0, 1.0), (0.0, -3.0), (1.0, 2.0, 2.0)])
def test_non_increasing_x_end_is_refused_naming_the_values(tmp_path, ends):
    text = "".join(f"[[segment]]\nx_end = {e!r}\n" for e in ends) + "[[segment]]\n"
    path = write(tmp_path, text)
    msg = profile_error(path)
    assert path in msg and "x_end" in msg
    assert repr(ends[-1]) in msg and repr(ends[-2]) in msg


@pytest.mark.parametrize("value", ['"3 m"', "true", "nan", "inf"])
def test_non_number_x_end_is_refused(tmp_path, value):
    path = write(tmp_path, f"[[segment]]\nx_end = {value}\n[[segment]]\n")
    msg = profile_error(path)
    assert path in msg and "x_end" in msg


def test_x_end_on_the_last_segment_is_refused(tmp_path):
    path = write(tmp_path, "[[segment]]\nx_end = 1.0\n[[segment]]\nx_end = 5.5\n")
    msg = profile_error(path)
    assert path in msg and "segment[1]" in msg and "x_end" in msg and "5.5" in msg


def test_single_segment_with_x_end_is_refused(tmp_path):
    path = write(tmp_path, "[[segment]]\nx_end = 1.0\nk_g = 1e5\n")
    msg = profile_error(path)
    assert path in msg and "x_end" in msg


def test_missing_x_end_on_a_non_last_segment_is_refused(tmp_path):
    path = write(tmp_path, "[[segment]]\nx_end = 1.0\n[[segment]]\nk_g = 1e5\n[[segment]]\n")
    msg = profile_error(path)
    assert path in msg and "segment[1]" in msg and "x_end" in msg


def test_non_string_name_is_refused(tmp_path):
    path = write(tmp_path, "[[segment]]\nname = 7\n")
    msg = profile_error(path)
    assert path in msg and "name" in msg and "7" in msg


# --- a valid profile -------------------------------------------------------------------------

THREE_SEGMENTS = """
# stiff ground, then soft hardening ground, then damped ground to +infinity
[[segment]]
name = "stiff"
x_end = 1.0
k_g = 1e6

[[segment]]
name = "soft"
x_end = 2.5
k_g = 8e4
a = 1.0
beta = 2.0
n = 2

[[segment]]
c_a = 0.5
"""


def test_valid_three_segment_profile(tmp_path):
    profile = load_profile(write(tmp_path, THREE_SEGMENTS), BASE)
    assert len(profile.segments) == 3

    stiff = dict(k_g=1e6, c_a=0.2, n=1.5, a=0.0, beta=1.0)
    soft = dict(k_g=8e4, c_a=0.2, n=2.0, a=1.0, beta=2.0)
    damped = dict(k_g=4e5, c_a=0.5, n=1.5, a=0.0, beta=1.0)
    # Segment k covers [x_end of k-1, x_end of k): boundaries belong to the next segment.
    cases = [(-1e9, "stiff", stiff), (-1.0, "stiff", stiff), (0.0, "stiff", stiff),
             (0.999999, "stiff", stiff), (math.nextafter(1.0, -INF), "stiff", stiff),
             (1.0, "soft", soft), (1.7, "soft", soft), (math.nextafter(2.5, -INF), "soft", soft),
             (2.5, "segment 2", damped), (3.0, "segment 2", damped), (1e12, "segment 2", damped)]
    for x, name, material in cases:
        p = profile.params_at(x)
        assert profile.segment_at(x).name == name, x
        for key, value in material.items():
            assert getattr(p, key) == value, (x, key)
        # what a segment cannot set comes from the base params unchanged
        assert (p.footprint, p.ye_rule, p.lambda_c_fixed, p.lambda_r_fixed) == (0.02, YE_RULE_PAPER, None, None)
        assert p.b_g == 1.5 * material["c_a"] * material["k_g"]
    assert [s.x_end for s in profile.segments] == [1.0, 2.5, INF]


def test_single_segment_profile_inherits_everything(tmp_path):
    profile = load_profile(write(tmp_path, "[[segment]]\n"), BASE)
    assert len(profile.segments) == 1
    for x in (-1e6, 0.0, 1e6):
        assert profile.params_at(x) == BASE


# --- integers too large for a float (OverflowError in math.isfinite before the fix) --------

def test_huge_integer_k_g_is_refused_as_a_parameter_error():
    msg = refused(k_g=10 ** 400)
    assert "k_g" in msg and "1" + "0" * 400 in msg


def test_huge_integer_in_a_profile_is_refused_as_a_profile_error(tmp_path):
    path = write(tmp_path, "[[segment]]\nk_g = 1" + "0" * 400 + "\n")
    msg = profile_error(path)
    assert path in msg and "k_g" in msg


def test_paper_rule_with_n_below_one_is_refused_because_it_creates_energy():
    """With the paper's eq. (10) the restitution spring holds E_c (lambda_r/lambda_c)^((1-n)/2)
    at y_max: more than the compression spring stored when n < 1."""
    with pytest.raises(TerrainParameterError, match=r"n = 0.5 with ye_rule = 1"):
        TerrainParams(n=0.5, ye_rule=1)
    assert TerrainParams(n=0.5, ye_rule=0).n == 0.5
    assert TerrainParams(n=1.0, ye_rule=1).n == 1.0


def test_numpy_scalars_are_numbers_but_not_booleans_or_float_rules():
    import numpy as np
    assert TerrainParams(k_g=np.float32(4e5), ye_rule=np.int64(1)).ye_rule == 1
    for bad in ({"ye_rule": 1.0}, {"ye_rule": np.True_}, {"k_g": np.True_}):
        with pytest.raises(TerrainParameterError):
            TerrainParams(**bad)
