"""The paper's Section 5 example, end to end.

1. Plan the reference (a fourth-order point-to-point move from 0.2 m to 0.8 m).
2. Run the closed loop with feedback only and record ``u``, ``y``, ``rho = r``.
3. Identify ``theta_velocity``, ``theta_acceleration`` and ``theta_snap(rho)`` in ``w``
   (Procedure 1): hyperparameters by marginal likelihood, the estimate by eq. (16).
4. Apply the LTI (21), static LPV (22) and dynamic LPV (23)-(24) feedforwards in
   closed loop and compare the RMS tracking errors with the paper's.

Every choice the paper leaves open is a field of :class:`BenchmarkSettings` and
is reported in the JSON ``settings``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from lpvff.systems.controller import LeadController, loop_margins
from lpvff.model.paper import true_feedforwards
from lpvff.identification.identify import identify
from lpvff.systems.plant import TwoMassSpringDamper
from lpvff.systems.simulation import simulate
from lpvff.systems.trajectory import Bounds, Trajectory, point_to_point

PAPER_RMS = {"lti": 9.9e-8, "static_lpv": 5.9e-8, "dynamic_lpv": 1.4e-9}


@dataclass(frozen=True)
class BenchmarkSettings:
    """Choices the paper leaves open, with the values used in the book.

    The paper fixes the plant, the 1810 samples and the rho range 0.2-0.8 m.  Its
    sample time, trajectory bounds and controller are open: we take a 2 ms sample
    time (1810 samples = 3.618 s), a 5 Hz lead controller (phase margin 48 deg, modulus
    margin 0.6 at every frozen rho), a move bounded by v = 0.5 m/s, a = 1 m/s^2,
    j = 4 m/s^3, centred in the record with rests before and after.  ONE number is
    calibrated on the paper: the snap bound ``d``, chosen by ``benchmarks/calibrate.py``
    so that the LTI feedforward with the true parameters (the paper's LTI case, no
    identification involved) gives the paper's 9.9e-8 m; static and dynamic LPV are then
    predictions.  (Calibrating the feedback bandwidth instead is not possible with a
    robust loop: above 8 Hz the modulus margin at rho = 0.5 collapses, 0.07 at 10.3 Hz,
    and from 10.9 Hz the loop is unstable.)
    """

    Ts: float = 2e-3
    n_samples: int = 1810
    rho_start: float = 0.2
    rho_end: float = 0.8
    v: float = 0.5
    a: float = 1.0
    j: float = 4.0
    d: float = 2.553            # calibrated: LTI RMS = the paper's 9.9e-8 m (benchmarks/calibrate.py)
    bandwidth_hz: float = 5.0
    lead_ratio: float = 4.0
    lowpass_hz: float = 30.0
    lowpass_damping: float = 0.7
    substeps: int = 8
    rho_bar: float = 0.5
    identification_feedforward: str = "none"
    solver: str = "exact"
    identification_method: str = "raw"     # Procedure 1 literally: clean data, every sample
    hyperparameters_from: str = "marginal likelihood (reduced-rank warm start, polished on the exact one)"
    w_from: str = "double integral of the sampled force (lpvff.signals.double_integral)"
    lti_parameters: str = "true parameters at rho_bar (paper Section 5.2)"
    lpv_parameters: str = "identified"
    calibrated: str = "snap bound d, so that the LTI RMS equals the paper's 9.9e-8 m (benchmarks/calibrate.py)"
    noise_std: float = 0.0
    seed: int = 0

    @property
    def controller(self) -> LeadController:
        return LeadController(self.bandwidth_hz, self.lead_ratio, self.lowpass_hz, self.lowpass_damping)

    @property
    def bounds(self) -> Bounds:
        return Bounds(self.v, self.a, self.j, self.d)

    def trajectory(self) -> Trajectory:
        """The move, with rests before and after so the record has ``n_samples`` samples."""
        move = point_to_point(self.rho_end - self.rho_start, self.bounds, Ts=self.Ts, start=self.rho_start)
        n_move = int(round(move.duration / self.Ts))
        n_rest = self.n_samples - 1 - n_move
        if n_rest < 0:
            raise ValueError(f"the move needs {n_move + 1} samples, more than n_samples={self.n_samples}")
        before = n_rest // 2
        after = n_rest - before
        t0 = before * self.Ts
        breaks = np.concatenate([[0.0], t0 + move.breaks, [t0 + move.breaks[-1] + after * self.Ts]])
        snap = np.concatenate([[0.0], move.snap, [0.0]])
        durations = np.concatenate([[t0], np.diff(move.breaks) if move.durations is None else move.durations,
                                    [after * self.Ts]])
        return Trajectory(breaks=breaks, snap=snap, initial=(self.rho_start, 0.0, 0.0, 0.0), durations=durations)


@dataclass(frozen=True)
class BenchmarkResult:
    """The Section 5 example, run: the settings, the simulated identification record, the identified
    model, the three feedforwards and their closed-loop runs (and the runs with the true parameters).
    :meth:`to_dict` is the ``benchmark`` command's JSON, :meth:`summary` its table."""

    settings: BenchmarkSettings
    plant: TwoMassSpringDamper
    trajectory: Trajectory
    data: object                 # identification record (ClosedLoopData)
    model: object                # IdentifiedFeedforward
    feedforwards: dict
    runs: dict                   # name -> ClosedLoopData with that feedforward
    true_runs: dict = field(default_factory=dict)

    def rms(self) -> dict:
        return {k: run.rms_error() for k, run in self.runs.items()}

    def theta3_relative_error(self, n: int = 201) -> float:
        rho = self.model.grid(n)
        est = self.model.theta("snap", rho)
        true = self.plant.theta_snap(rho)
        return float(np.max(np.abs(est - true) / np.abs(true)))

    def summary(self) -> str:
        """The RMS table (ours, the paper's and their ratio per approach) and theta3's largest error."""
        rms = self.rms()
        rows = [[k, f"{v:.3g}", f"{PAPER_RMS[k]:.3g}", f"{v / PAPER_RMS[k]:.3g}"] for k, v in rms.items()]
        header = ["approach", "RMS [m]", "paper RMS [m]", "ratio"]
        widths = [max(len(h), *(len(r[j]) for r in rows)) for j, h in enumerate(header)]
        lines = ["closed-loop tracking error (paper, Section 5)",
                 "  ".join(h.ljust(w) for h, w in zip(header, widths)).rstrip(),
                 "  ".join("-" * w for w in widths)]
        lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
        lines.append(f"theta3 max relative error: {self.theta3_relative_error():.3g}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        s = self.settings
        settings = asdict(s)
        settings["duration_s"] = float(self.trajectory.duration)
        settings["margins"] = loop_margins(s.controller, self.plant, [s.rho_start, 0.5, s.rho_end])
        settings["true_parameter_rms"] = {k: r.rms_error() for k, r in self.true_runs.items()}
        settings["hyperparameters"] = self.model.estimator.hyperparameters()
        settings["theta_velocity"] = self.model.theta_velocity
        settings["theta_acceleration"] = self.model.theta_acceleration
        return {
            "rms": self.rms(),
            "paper_rms": dict(PAPER_RMS),
            "theta3_max_relative_error": self.theta3_relative_error(),
            "settings": settings,
        }


def run(settings: BenchmarkSettings | None = None, *, with_true: bool = True) -> BenchmarkResult:
    """Simulate, identify and compare; see the module docstring."""
    s = settings or BenchmarkSettings()
    plant = TwoMassSpringDamper()
    traj = s.trajectory()
    sim = dict(plant=plant, controller=s.controller, Ts=s.Ts, substeps=s.substeps)
    noise = None
    if s.noise_std > 0:
        noise = np.random.default_rng(s.seed).normal(0.0, s.noise_std, s.n_samples)
    data = simulate(traj, None, noise=noise, **sim)
    model = identify(data.t, data.u, data.y, data.rho, method=s.identification_method, solver=s.solver)
    ffs = model.feedforwards(s.rho_bar)
    true_ffs = true_feedforwards(plant, s.rho_bar)
    ffs["lti"] = true_ffs["lti"]
    runs = {name: simulate(traj, ff, **sim) for name, ff in ffs.items()}
    true_runs = {name: simulate(traj, ff, **sim) for name, ff in true_ffs.items()} if with_true else {}
    return BenchmarkResult(s, plant, traj, data, model, ffs, runs, true_runs)
