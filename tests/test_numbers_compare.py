"""Sim C comparison: ties are ties, differences are sized against their spread.

Finding: `quadlog simulate compare` said "the paper's claim holds: CBF smoother" and "lower
energy" on energies of 6990.04 vs 6990.22 N^2 s (0.003 %), while the CBF's peak jerk was higher
(6.14 vs 5.56); with ideal sensors the runs are bit-identical across seeds.
"""

from __future__ import annotations

from quadlog.sim.compare import TIE_REL, claim


def test_no_spread_uses_the_relative_threshold():
    assert TIE_REL == 0.01
    c = claim([6990.04], [6990.22])
    assert c["status"] == "tie" and c["spread"] is None
    assert claim([4.08], [4.17])["status"] == "holds"          # -2.2 %
    assert claim([6.14], [5.56])["status"] == "does NOT hold"  # the CBF's peak is higher


def test_over_seeds_the_spread_decides():
    noisy = claim([4.0, 4.3, 3.9, 4.4], [4.1, 4.2, 4.0, 4.3])  # paired differences +-0.1
    assert noisy["status"] == "tie" and noisy["n"] == 4 and noisy["spread"] > 0
    clear = claim([4.0, 4.11, 3.9, 4.0], [4.2, 4.3, 4.1, 4.2])  # ~0.2 lower, spread 0.005
    assert clear["status"] == "holds"
    tiny = claim([6990.04, 6990.05], [6990.22, 6990.22])  # consistent but 0.003 %
    assert tiny["status"] == "tie"


def test_findings_call_a_tie_a_tie():
    from quadlog.sim.compare import compare_sim_c

    c = compare_sim_c("sim_c", duration_s=3.0)
    lines = c.findings()
    assert len(lines) == 4
    assert all(x.split(":")[0] in ("holds", "does NOT hold", "tie") for x in lines)
    assert "peak jerk" in lines[1]
