"""Calibrate the one open setting that the benchmark fits to the paper: the snap bound of the move.

The paper gives the plant, 1810 samples and the 0.2 -> 0.8 m range, but not the sample time,
the trajectory bounds or the controller.  The book keeps its controller (5 Hz lead, phase margin
48 deg, modulus margin 0.6: a stiffer loop of this structure loses its modulus margin at rho = 0.5,
0.07 at 10.3 Hz, and is unstable from 10.9 Hz) and fits ONE number, the snap bound ``d`` of the
fourth-order move, so that the LTI feedforward with the true parameters at rho_bar (the paper's
LTI case, which involves no identification) gives the paper's 9.9e-8 m.  Static and dynamic LPV
are then predictions.  Run:  python benchmarks/calibrate.py
"""
import dataclasses

from lpvff.studies.benchmark import PAPER_RMS, BenchmarkSettings
from lpvff.model.paper import true_feedforwards
from lpvff.systems.plant import TwoMassSpringDamper
from lpvff.systems.simulation import simulate


def lti_rms(d: float) -> float:
    s = dataclasses.replace(BenchmarkSettings(), d=d)
    ff = true_feedforwards(TwoMassSpringDamper(), s.rho_bar)["lti"]
    return simulate(s.trajectory(), ff, controller=s.controller, Ts=s.Ts, substeps=s.substeps).rms_error()


def calibrate(target: float = PAPER_RMS["lti"], lo: float = 2.0, hi: float = 4.0, tol: float = 1e-3) -> float:
    """Bisection on d: the LTI error grows with the snap bound (measured 8.0e-8 at 2, 1.1e-7 at 3)."""
    f_lo, f_hi = lti_rms(lo) - target, lti_rms(hi) - target
    if f_lo * f_hi > 0:
        raise ValueError(f"the target {target:g} m is not between d = {lo} and {hi}")
    while hi - lo > tol:
        mid = (lo + hi) / 2
        if (lti_rms(mid) - target) * f_lo > 0:
            lo = mid
        else:
            hi = mid
    return round((lo + hi) / 2, 3)


if __name__ == "__main__":
    d = calibrate()
    print(f"snap bound d = {d:.3f} m/s^4 gives LTI RMS {lti_rms(d):.4g} m (paper {PAPER_RMS['lti']:.3g} m)")
