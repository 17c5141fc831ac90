"""Config: Table I defaults, TOML loading, one-line errors naming file, key and range."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest

from quadlog.config import Config, config_from_dict, config_hash, load_config, to_toml
from quadlog.errors import ConfigError


def test_defaults_are_table_one() -> None:
    c = Config()
    ctl = c.controller
    table1 = dict(alpha=10, b1=10, b2=10, kp=3, kv=5, kx1=10, kx2=20, kx3=30, kr1=40, kr2=10,
                  kr3=5, beta=1, k1=5, k2=5)
    for k, v in table1.items():
        assert getattr(ctl, k) == v, k
    assert c.vehicle.m == 1.5 and c.vehicle.g == 9.81
    np.testing.assert_array_equal(np.diag(c.vehicle.J_array), [0.0756, 0.0756, 0.1277])
    assert ctl.gamma == 0.7
    # one metre above the target in the paper's z-down frame (ERRATA "Frames and signs")
    np.testing.assert_array_equal(ctl.s_d_array, [0.0, 0.0, -1.0])
    assert ctl.rise_sign == 1 and ctl.cbf is True
    # 1.8 mm lens, 3 um pitch: f = 1.8e-3 / 3e-6 = 600 px, the focal length the pose accuracy
    # targets are stated for
    assert c.camera.f_px == pytest.approx(600.0)


def test_toml_round_trip_is_identity() -> None:
    c = load_config(overrides={"controller": {"kp": 2.5, "s_d": [0, 0, -0.5]},
                               "vision": {"tag_sizes": {"3": 0.1}}})
    c2 = config_from_dict(tomllib.loads(to_toml(c)))
    assert c2 == c
    assert config_hash(c2) == config_hash(c)
    assert c.vision.size_of(3) == 0.1 and c.vision.size_of(0) == c.vision.tag_size


def test_file_then_overrides_precedence(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[controller]\nkp = 2.0\nkv = 4.0\n[vehicle]\nJ = [0.1, 0.2, 0.3]\n")
    c = load_config(p, overrides={"controller": {"kv": 6.0}})
    assert c.controller.kp == 2.0 and c.controller.kv == 6.0
    np.testing.assert_array_equal(c.vehicle.J_array, np.diag([0.1, 0.2, 0.3]))


def test_full_matrix_inertia(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[vehicle]\nJ = [[0.1, 0.01, 0], [0.01, 0.2, 0], [0, 0, 0.3]]\n")
    assert load_config(p).vehicle.J_array[0, 1] == 0.01


@pytest.mark.parametrize(
    "text, needle",
    [
        ("[controller]\nalpah = 3\n", "unknown key 'alpah' (did you mean 'alpha'?)"),
        ("[controler]\n", "unknown section [controler] (did you mean [controller]?)"),
        ("[controller]\nalpha = -1\n", "[controller.alpha] = -1 is out of range; allowed: > 0"),
        ("[controller]\nalpha = 0\n", "allowed: > 0"),
        ("[controller]\nrise_sign = 2\n", "allowed: one of 1, -1"),
        ("[controller]\ncbf = 1\n", "must be true or false"),
        ("[controller]\ns_d = [0, 0]\n", "must be a list of 3 numbers"),
        ("[controller]\nqp_solver = 'cvx'\n", "allowed: one of 'closed_form', 'osqp'"),
        ("[vehicle]\nJ = [[1, 2, 0], [0, 1, 0], [0, 0, 1]]\n", "must be symmetric"),
        ("[vehicle]\nJ = [1, -1, 1]\n", "positive definite"),
        ("[vehicle]\nm = 'heavy'\n", "must be a number"),
        ("[controller]\ncbf = true\napf = true\n", "choose one"),
        ("not toml = = =\n", "not valid TOML"),
        ("controller = 3\n", "must be a table"),
    ],
)
def test_bad_files_name_file_key_and_range(tmp_path: Path, text: str, needle: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    msg = str(ei.value)
    assert str(p) in msg and needle in msg
    assert "\n" not in msg
    assert ei.value.exit_code == 2


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_config("/nonexistent/q.toml")


def test_config_is_frozen() -> None:
    c = Config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.controller.alpha = 3.0  # type: ignore[misc]
