"""The compiled core against reference values: the controller stack in every mode the configs
allow (closed-form CBF with either bound, APF, CBF off, scheme euler / exact / exact with
sub-steps, U_applied, the psi guard, the RISE sign, the state copied through to_dict /
from_dict / set_state mid-run as --resync does), the plant (no disturbance, one of time alone,
the fan's state-dependent one), the lagging motors, the mixer's PX4 desaturation in each air
mode, 1 s closed-loop simulations of the built-in scenarios and re-flights of simulated
flights (each estimator the compiled loop flies, the limits on and off, the lag).

The reference (tests/data/compiled_reference.npz, written by tests/compiled_reference.py) was
produced by the interpreted implementation the compiled one replaced, the same equations in
float arithmetic: the compiled core must agree with it to 1e-12 relative to each column's
scale (it agrees bit for bit except where the motors' mixing sums a row in another order, a
few ulp)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import compiled_reference as cr  # noqa: E402

REF = np.load(Path(__file__).parent / "data" / "compiled_reference.npz")
REL = 1e-12


def _close(name: str, got: np.ndarray) -> None:
    ref = REF[name]
    assert got.shape == ref.shape, (name, got.shape, ref.shape)
    if ref.ndim == 1:
        ref, got = ref[:, None], got[:, None]
    scale = np.maximum(np.abs(ref), np.sqrt(np.mean(ref * ref, axis=0))[None, :])
    bad = np.abs(got - ref) > REL * scale
    both_nan = np.isnan(got) & np.isnan(ref)
    bad &= ~both_nan
    assert not bad.any(), (f"{name}: {int(bad.sum())} values off, first at "
                           f"{np.argwhere(bad)[0].tolist()}")


@pytest.mark.parametrize("mode", [m for m, _ in cr.STACK_MODES])
def test_stack_steps_agree_with_the_reference(mode: str) -> None:
    over = dict(cr.STACK_MODES)[mode]
    j = [m for m, _ in cr.STACK_MODES].index(mode)
    cfg = cr.config_with(**over)
    inp = cr.stack_inputs(100 + j)
    for ua in (False, True):
        rows, flags, fin = cr.run_stack(cfg, inp, ua, resync_at=80)
        _close(f"stack_{mode}_{int(ua)}", rows)
        assert np.array_equal(flags, REF[f"stackflags_{mode}_{int(ua)}"])
        _close(f"stackstate_{mode}_{int(ua)}", fin)


def test_reference_modes_are_exercised() -> None:
    """The reference is not vacuous: the CBF acts, the guard engages, each status occurs."""
    assert REF["stackflags_cbf_0"][:, 0].sum() > 10
    assert REF["stackflags_psi_guard_1"][:, 1].sum() > 10
    assert set(REF["stackflags_apf_0"][:, 2]) == {2.0}
    assert set(REF["stackflags_off_0"][:, 2]) == {3.0}
    assert REF["mixer"][:, 4].sum() > 100  # saturated cases


def test_plant_motors_and_mixer_agree_with_the_reference() -> None:
    for name, got in cr.plant_cases().items():
        _close(name, got)


@pytest.fixture(scope="module")
def sims() -> dict[str, np.ndarray]:
    return cr.sim_cases()


@pytest.mark.parametrize("scenario", cr.SCENARIOS)
def test_closed_loop_simulations_agree_with_the_reference(sims: dict[str, np.ndarray],
                                                          scenario: str) -> None:
    _close(f"sim_{scenario}", sims[f"sim_{scenario}"])


def test_reflights_agree_with_the_reference() -> None:
    got = cr.reflight_cases()
    assert set(got) == {k for k in REF.files if k.startswith("reflight_")}
    for name, a in got.items():
        _close(name, a)
