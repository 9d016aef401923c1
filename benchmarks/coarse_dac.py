"""Coverage of theta_snap's band under a coarse DAC (issue 18): the posterior band, and the band with
the rounding noise in it (:func:`lpvff.identification.rounding.with_rounding_noise`, what identify
does when the fault screen finds a coarse DAC).

    python benchmarks/coarse_dac.py [--realisations 20] [--json benchmarks/coarse_dac_results.json]

Two closed-loop records, feedback only, position noise 1e-7 m, ``--realisations`` independent noise
realisations each: the calibrated benchmark move of chapters 4 and 6 (1810 samples, Ts = 1 ms;
``noise_study.simulate_noisy``) and the 0.2 -> 0.8 -> 0.2 m move of ``long_records.py experiments``
(3000 samples, Ts = 2 ms, long rests). u is rounded to a DAC step q (none, 0.1, 1 and 10 mN). Each
realisation is identified with the default options and the rounding noise of step q added to the
band. Coverage: the fraction of 51 points on rho in [0.25, 0.75] at which the truth lies within
1.96 standard deviations of the mean, averaged over the realisations (0.95 for an honest band);
also the median over realisations of the theta_snap error (max |theta - true| / max |true|) and
of the band's half width over |theta_snap|.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

STEPS = (None, 1e-4, 1e-3, 1e-2)
RHO = np.linspace(0.25, 0.75, 51)


def records(realisations: int, seed: int = 3) -> dict:
    import long_records as L
    from lpvff.studies import noise_study as ns

    cal = ns.simulate_noisy(1e-7, realisations, seed=seed)
    tr = L._experiment_trajectory()
    m = int(round(tr.duration / L.TS)) + 1
    long = L._sim(tr, None, L.SIGMA * np.random.default_rng(seed).standard_normal((realisations, m)))
    return {"calibrated move (1810 samples)": (cal.t, cal.rho, cal.u, cal.y),
            "0.2-0.8-0.2 m move, long rests (3000 samples)": (long.t, long.r, long.u, long.y)}


def run(realisations: int = 20) -> dict:
    from lpvff.identification.identify import identify
    from lpvff.identification.rounding import with_rounding_noise
    from lpvff.systems.plant import TwoMassSpringDamper

    true = TwoMassSpringDamper().theta_snap(RHO)
    rows = []
    for name, (t, rho, U, Y) in records(realisations).items():
        for q in STEPS:
            cov = {"posterior": [], "with_rounding": []}
            err, width = [], []
            for k in range(realisations):
                u = U[k] if q is None else np.round(U[k] / q) * q
                ident = identify(t, u, Y[k], rho)
                bands = {"posterior": ident}
                if q is not None:
                    bands["with_rounding"] = with_rounding_noise(ident, t, Y[k], None, q)
                for key, it in bands.items():
                    m, sd = it.theta("snap", RHO, return_std=True)
                    cov[key].append(float(np.mean(np.abs(m - true) <= 1.96 * sd)))
                err.append(float(np.max(np.abs(m - true)) / np.max(np.abs(true))))
                width.append(float(np.median(1.96 * sd / np.abs(true))))
            row = {"record": name, "dac_step_N": q, "u_range_N": float(np.ptp(U[0])),
                   "theta_snap_error": float(np.median(err)), "band_half_width": float(np.median(width)),
                   "coverage_posterior": float(np.mean(cov["posterior"])),
                   "coverage_with_rounding": float(np.mean(cov["with_rounding"])) if q is not None else None}
            rows.append(row)
            step = "none" if q is None else f"{q * 1e3:g} mN"
            both = (f"{row['coverage_posterior']:.2f}" if q is None else
                    f"{row['coverage_posterior']:.2f} -> {row['coverage_with_rounding']:.2f}")
            print(f"{name:48s} q {step:>7s}: theta_snap error {row['theta_snap_error']:8.3g}, band +-"
                  f"{row['band_half_width']:8.3g} of |theta|, coverage {both}", flush=True)
    return {"realisations": realisations, "rows": rows}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--realisations", type=int, default=20)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    out = run(a.realisations)
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1) + "\n")
        print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
