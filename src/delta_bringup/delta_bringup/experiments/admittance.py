"""x-axis admittance with and without the tactile loop: analytic and simulated (Fig. 5).

The linearised closed loop (docs/model.md, "Control"): the feedback linearisation makes the
x axis a unit mass driven by v1 = -kp x - kv x_dot + k* ks/(s + ks) F (the tactile term
with the sensor low-pass), while an external force F on the gripper accelerates the true
task-space mass m_x. So

    A(s) = s Z1(s) / F(s) = s (1/m_x + k* ks/(s + ks)) / (s^2 + kv s + kp),

before the finger drive, with m_x = (Jc^-T M_red Jc^-1)_11 from delta_control at the
operating point (0.8596 kg at z = (0, 0, 0.45) m). Inside the sensor bandwidth and below
the kp/kv corner, |A| rises by 20 log10(1 + k* m_x): 8.69 dB for k* = 2 (the paper's Fig. 5
shows about 10 dB, which would need m_x of about 1.08 kg).

Measured: the nonlinear closed loop (ImpedanceLoop, one sample of delay, the full DAE of
the simulated board) driven by a periodic multisine force along x applied through the
board's tau_v = Jv^T f path (:class:`ForceProbe`, a WorldModel that also reports the
force on the tactile channel: f2 = max(F, 0), f1 = max(-F, 0), so f2 - f1 = F reaches
the k* loop unfiltered and only the controller's ks filter acts, as in the formula).
All frequencies are integer multiples of the lowest one and excited together; each is
found by least squares over the window after the transient, with the closed loop's own
homogeneous terms (the roots of s^2 + kv s + kp) as extra columns. The y and z axes are
held stiff (kp = 400, kv = 40) so that only x moves.

The finger drive: the paper's A(s) = s (Z1 + Z4)/F adds the finger's own admittance. A
force on a finger of the velocity-servoed drive (delta_hw.world: m4 s_ddot = kv4
(s_dot_cmd - s_dot) + F) moves it by z4_dot = F / (2 (m4 s + kv4)): -52 dB at low
frequency with the world's kv4 = 200 N s/m, m4 = 2 kg, against -5 dB for the robot at
1 rad/s. Added to the robot's (the dashed lines of the figure) it changes |A| by at
most about 1 dB up to 100 rad/s (most near 100 rad/s, where the robot's 1/(m_x w) has
fallen to some 6 times the finger's), and above the drive's corner kv4/m4 = 100 rad/s
the finger's 1/(2 m4 w) stays 13 dB below the robot's 1/(m_x w). That is the paper's
point: with a large gear ratio the gripper's inertia and velocity-loop impedance are
large, so feeding the tactile force to the gripper's velocity loop instead of the
robot's v1 could only raise |A| where the drive can follow (below kv4/m4) and only as
far as kv4 and the drive's speed limit allow; the robot's low task-space mass is the
better place to shape the admittance.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
import time
from typing import Any, Optional, Sequence

import numpy as np
from numpy.typing import NDArray

from delta_bringup.experiments import DEFAULT_PARAMS, finish, SAMPLE_PERIOD
from delta_control import kinematics as kin
from delta_control.control import ControllerCore, gravity_compensation, task_space_inertia
from delta_control.loop import ImpedanceLoop, LoopConfig
from delta_control.model import DeltaParams
from delta_hw import closed_loop, plant
from delta_hw import world as world_mod

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

PAPER_RISE_DB = 10.0
"""The paper's rise of |A| inside the sensor bandwidth with k* = 2 (section 3)."""


def effective_mass(z: Sequence[float], params: DeltaParams = DEFAULT_PARAMS) -> float:
    """Return m_x = (Jc^-T M_red Jc^-1)_11 (kg) at gripper position z (m)."""
    q = kin.inverse_kinematics(np.asarray(z, dtype=np.float64), params)
    return float(task_space_inertia(q, params)[0, 0])


def analytic_admittance(omega: FloatArray, m_x: float, kp: float, kv: float, k_star: float,
                        ks: float) -> ComplexArray:
    """Return A(j omega) = s (1/m_x + k* ks/(s + ks)) / (s^2 + kv s + kp), m/(s N)."""
    s = 1j * np.asarray(omega, dtype=np.float64)
    return np.asarray(s * (1.0 / m_x + k_star * ks / (s + ks)) / (s * s + kv * s + kp),
                      dtype=np.complex128)


def finger_admittance(omega: FloatArray, m4: float, kv4: float) -> ComplexArray:
    """Return s Z4 / F = 1 / (2 (m4 s + kv4)) of one finger of the velocity drive, m/(s N)."""
    s = 1j * np.asarray(omega, dtype=np.float64)
    return np.asarray(1.0 / (2.0 * (m4 * s + kv4)), dtype=np.complex128)


@dataclasses.dataclass(slots=True)
class ProbeOutput:
    """What ForceProbe.step returns (the fields plant.WorldOutput asks for)."""

    force_on_gripper: tuple[float, float, float]
    finger_separation: float
    finger_velocity: float
    tactile_force: tuple[float, float]


class ForceProbe:
    """A WorldModel applying F(t) = sum a_i sin(w_i t + phi_i) along x to the gripper.

    force_on_gripper is the exact mean of F over each step (the board holds it over the
    step through tau_v = Jv^T f); the tactile channel reports F at the end of the step on
    the finger it would press (f2 for F > 0, towards +x; f1 for F < 0).
    """

    def __init__(self, omega: FloatArray, amplitude: FloatArray, phase: FloatArray) -> None:
        self.omega = np.asarray(omega, dtype=np.float64)
        self.amplitude = np.asarray(amplitude, dtype=np.float64)
        self.phase = np.asarray(phase, dtype=np.float64)
        self.time = 0.0

    def force(self, t: float) -> float:
        """Return F(t) (N)."""
        return float(np.dot(self.amplitude, np.sin(self.omega * t + self.phase)))

    def step(self, dt: float, p: FloatArray, pd: FloatArray,
             finger_velocity_command: float) -> ProbeOutput:
        """Advance dt (s); the gripper state does not matter to a force source."""
        t0, t1 = self.time, self.time + dt
        c0 = np.cos(self.omega * t0 + self.phase)
        c1 = np.cos(self.omega * t1 + self.phase)
        mean = float(np.dot(self.amplitude, (c0 - c1) / (self.omega * dt)))
        self.time = t1
        f_end = self.force(t1)
        return ProbeOutput((mean, 0.0, 0.0), 0.04, 0.0, (max(-f_end, 0.0), max(f_end, 0.0)))


@dataclasses.dataclass(frozen=True)
class AdmittanceSettings:
    """Gains, operating point and excitation of the measurement (SI units)."""

    kp: float = 1.0
    """x position gain (1/s^2), Fig. 5."""
    kv: float = 2.0
    """x velocity gain (1/s), Fig. 5."""
    ks: float = 100.0
    """Tactile filter bandwidth (rad/s), Fig. 5."""
    k_stars: tuple[float, ...] = (0.0, 2.0)
    """Tactile gains to measure ((m/s^2)/N)."""
    position: tuple[float, float, float] = (0.0, 0.0, 0.45)
    """Operating point, gripper centre (m, delta_base, z down)."""
    stiff_kp: float = 400.0
    """y and z position gain (1/s^2)."""
    stiff_kv: float = 40.0
    """y and z velocity gain (1/s)."""
    fundamental: float = 0.1
    """Lowest excited frequency (rad/s); every other one is an integer multiple."""
    multiples: tuple[int, ...] = (1, 2, 3, 6, 10, 18, 32, 56, 100, 178, 316, 562, 1000,
                                  1778, 3162, 5623, 10000)
    """Excited frequencies / fundamental: 17 log-spaced from 0.1 to 1000 rad/s."""
    settle_s: float = 3.0
    """Transient left out of the fit (s); the fit also models the closed-loop transient."""
    window_s: float = 2.0 * math.pi / 0.1
    """Fit window (s): one period of the fundamental (the frequencies are orthogonal)."""
    displacement: float = 0.5e-3
    """Target x amplitude of each component (m), from the analytic A: small signal."""
    force_max: float = 2.0
    """Largest force amplitude of a component (N)."""

    @property
    def omega(self) -> FloatArray:
        """Return the excited frequencies (rad/s)."""
        return self.fundamental * np.asarray(self.multiples, dtype=np.float64)


QUICK = AdmittanceSettings(multiples=(1, 3, 10, 30, 100, 300, 1000, 3000, 10000),
                           settle_s=2.0, window_s=28.0)
"""Short run (test and --quick): 9 frequencies 0.1-1000 rad/s, 30 s of simulated time."""


@dataclasses.dataclass
class AdmittanceResult:
    """Measured and analytic admittance per k*."""

    settings: AdmittanceSettings
    m_x: float
    omega: FloatArray
    measured: dict[float, ComplexArray]
    analytic: dict[float, ComplexArray]
    omega_fine: FloatArray
    analytic_fine: dict[float, ComplexArray]
    with_finger: Optional[dict[float, ComplexArray]]
    wall_s: dict[float, float]

    @property
    def k_stars(self) -> tuple[float, ...]:
        """Return the measured tactile gains."""
        return self.settings.k_stars

    @property
    def kp(self) -> float:
        """Return the x position gain."""
        return self.settings.kp

    @property
    def kv(self) -> float:
        """Return the x velocity gain."""
        return self.settings.kv

    @property
    def ks(self) -> float:
        """Return the tactile bandwidth."""
        return self.settings.ks

    @property
    def paper_rise_db(self) -> float:
        """Return the paper's rise inside the bandwidth (dB)."""
        return PAPER_RISE_DB

    def error_db(self, k_star: float, omega_max: float = 100.0) -> float:
        """Return the largest |20 log10 |A_sim / A_analytic|| up to omega_max (dB)."""
        sel = self.omega <= omega_max * (1 + 1e-9)
        ratio = np.abs(self.measured[k_star][sel]) / np.abs(self.analytic[k_star][sel])
        return float(np.max(np.abs(20.0 * np.log10(ratio))))

    def rise_db(self, k_star: float, source: str = 'measured') -> float:
        """Return 20 log10 |A(k*) / A(0)| at the lowest frequency (dB)."""
        table = self.measured if source == 'measured' else self.analytic
        return float(20.0 * np.log10(abs(table[k_star][0]) / abs(table[0.0][0])))

    def predicted_rise_db(self, k_star: float) -> float:
        """Return 20 log10(1 + k* m_x) (dB), the low-frequency rise of the formula."""
        return float(20.0 * math.log10(1.0 + k_star * self.m_x))


def _excitation(settings: AdmittanceSettings, m_x: float,
                k_star: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    omega = settings.omega
    a = np.abs(analytic_admittance(omega, m_x, settings.kp, settings.kv, k_star, settings.ks))
    amplitude = np.minimum(settings.force_max, settings.displacement * omega / a)
    n = omega.size
    idx = np.arange(n)
    phase = -math.pi * idx * (idx + 1) / n          # Schroeder phases: a low crest factor
    return omega, amplitude, phase


def _homogeneous_terms(t: FloatArray, kp: float, kv: float) -> list[FloatArray]:
    """Return the free responses of s^2 + kv s + kp (the closed loop's transient) at t."""
    disc = kv * kv - 4.0 * kp
    scale = max(kv * kv, 4.0 * kp, 1e-12)
    if abs(disc) <= 1e-9 * scale:                       # repeated root -kv/2
        e = np.exp(-0.5 * kv * t)
        return [e, t * e]
    if disc > 0.0:
        root = math.sqrt(disc)
        return [np.exp(0.5 * (-kv + root) * t), np.exp(0.5 * (-kv - root) * t)]
    wd = 0.5 * math.sqrt(-disc)
    e = np.exp(-0.5 * kv * t)
    return [e * np.cos(wd * t), e * np.sin(wd * t)]


def measure(settings: AdmittanceSettings, k_star: float, m_x: float,
            params: DeltaParams = DEFAULT_PARAMS) -> tuple[ComplexArray, float]:
    """Return (A(j omega) at settings.omega, wall time) from one closed-loop run."""
    wall0 = time.perf_counter()
    omega, amplitude, phase = _excitation(settings, m_x, k_star)
    probe = ForceProbe(omega, amplitude, phase)
    board = plant.SimulatedServoBoard(params, plant.SimConfig(start_position=settings.position),
                                      world=probe)
    core = ControllerCore(params, kp=[settings.kp, settings.stiff_kp, settings.stiff_kp],
                          kv=[settings.kv, settings.stiff_kv, settings.stiff_kv],
                          k_star=k_star, ks=settings.ks)
    loop = ImpedanceLoop(core, LoopConfig())
    board.arm()
    sample = board.measure()
    loop.on_sample(sample.seq, sample.t, sample.y, sample.y_dot, 0.0, 0.0, 0.04)
    ok, message = loop.arm()
    if not ok:
        raise RuntimeError(f'controller did not arm: {message}')
    # Held before t = 0: the interval after sample 0 has a (gravity) command too.
    board.submit(plant.Command(-1, tuple(gravity_compensation(board.q, params))))
    n = round((settings.settle_s + settings.window_s) / SAMPLE_PERIOD)
    rec = closed_loop.run(board, loop, n)
    if board.mode != plant.Mode.ARMED:
        raise RuntimeError(f'the board left the armed mode: {board.fault_message}')
    t = np.asarray(rec.t)
    x = np.asarray(rec.z)[:, 0] - settings.position[0]
    sel = t >= settings.settle_s
    tt, xx = t[sel], x[sel]
    cols = _homogeneous_terms(tt, settings.kp, settings.kv)
    n_h = len(cols)
    for w in omega:
        cols += [np.cos(w * tt), np.sin(w * tt)]
    coef, *_ = np.linalg.lstsq(np.stack(cols, axis=1), xx, rcond=None)
    x_c = coef[n_h::2] - 1j * coef[n_h + 1::2]          # x = Re(x_c e^(j w t))
    f_c = amplitude * np.exp(1j * (phase - math.pi / 2))  # F = Re(f_c e^(j w t))
    return np.asarray(1j * omega * x_c / f_c, dtype=np.complex128), time.perf_counter() - wall0


def compute(settings: AdmittanceSettings,
            params: DeltaParams = DEFAULT_PARAMS) -> AdmittanceResult:
    """Measure every k* of settings and evaluate the analytic admittance."""
    m_x = effective_mass(settings.position, params)
    omega = settings.omega
    fine = np.logspace(-1, 3, 400)
    measured, analytic, analytic_fine, with_finger, walls = {}, {}, {}, {}, {}
    gripper = world_mod.GripperParams()
    for k in settings.k_stars:
        measured[k], walls[k] = measure(settings, k, m_x, params)
        analytic[k] = analytic_admittance(omega, m_x, settings.kp, settings.kv, k, settings.ks)
        analytic_fine[k] = analytic_admittance(fine, m_x, settings.kp, settings.kv, k,
                                               settings.ks)
        with_finger[k] = analytic_fine[k] + finger_admittance(fine, gripper.m4, gripper.kv4)
    return AdmittanceResult(settings, m_x, omega, measured, analytic, fine, analytic_fine,
                            with_finger, walls)


def summarize(result: AdmittanceResult) -> dict[str, Any]:
    """Return the numbers of the experiment (dB, rad/s, kg)."""
    gripper = world_mod.GripperParams()
    fine = result.omega_fine
    band = fine <= 100.0
    out: dict[str, Any] = {
        'experiment': 'x admittance, paper section 3, Fig. 5',
        'kp': result.kp, 'kv': result.kv, 'ks': result.ks, 'm_x_kg': result.m_x,
        'operating_point_m': list(result.settings.position),
        'omega_rad_s': result.omega,
        'paper_rise_db': PAPER_RISE_DB,
        'per_k_star': {},
    }
    for k in result.k_stars:
        m, a = result.measured[k], result.analytic[k]
        finger_change = 20 * np.log10(np.abs(result.with_finger[k][band])  # type: ignore[index]
                                      / np.abs(result.analytic_fine[k][band]))
        out['per_k_star'][format(k, 'g')] = {
            'measured_db': 20 * np.log10(np.abs(m)), 'measured_phase_deg': np.degrees(
                np.angle(m)),
            'analytic_db': 20 * np.log10(np.abs(a)), 'analytic_phase_deg': np.degrees(
                np.angle(a)),
            'max_error_db_0p1_to_100': result.error_db(k, 100.0),
            'max_error_db_all': result.error_db(k, float(np.max(result.omega))),
            'finger_drive_max_change_db_0p1_to_100': float(np.max(np.abs(finger_change))),
            'wall_s': result.wall_s[k],
        }
        if k != 0.0 and 0.0 in result.measured:
            out['per_k_star'][format(k, 'g')].update({
                'rise_db_measured': result.rise_db(k, 'measured'),
                'rise_db_analytic': result.rise_db(k, 'analytic'),
                'rise_db_predicted_1_plus_kstar_mx': result.predicted_rise_db(k)})
    out['finger_drive'] = {'m4_kg': gripper.m4, 'kv4_n_s_m': gripper.kv4,
                           'low_frequency_db': float(20 * np.log10(1 / (2 * gripper.kv4)))}
    return out


def run(out_dir: Optional[Path], quick: bool = False) -> dict[str, Any]:
    """Run the admittance experiment; print, and write a PNG and admittance.json."""
    wall0 = time.perf_counter()
    settings = QUICK if quick else AdmittanceSettings()
    result = compute(settings)
    summary = summarize(result)
    print(f'admittance (paper Fig. 5): kp = {settings.kp:g}, kv = {settings.kv:g}, ks = '
          f'{settings.ks:g} rad/s, m_x = {result.m_x:.4f} kg at z = {list(settings.position)}')
    print('  omega (rad/s) ' + ' '.join(f'{k:>22s}' for k in
                                         (f'k*={k:g} sim/analytic dB' for k in result.k_stars)))
    for i, w in enumerate(result.omega):
        cells = [f'{20 * math.log10(abs(result.measured[k][i])):9.2f} / '
                 f'{20 * math.log10(abs(result.analytic[k][i])):7.2f}' for k in result.k_stars]
        print(f'  {w:13.1f} ' + ' '.join(f'{c:>22s}' for c in cells))
    for key, s in summary['per_k_star'].items():
        line = (f'  k* = {key}: largest |sim - analytic| over 0.1-100 rad/s '
                f'{s["max_error_db_0p1_to_100"]:.2f} dB (over all: {s["max_error_db_all"]:.2f}'
                f' dB); finger drive changes |A| by at most '
                f'{s["finger_drive_max_change_db_0p1_to_100"]:.3f} dB there')
        if 'rise_db_measured' in s:
            line += (f'; rise at {result.omega[0]:g} rad/s: simulated '
                     f'{s["rise_db_measured"]:.2f} dB, analytic {s["rise_db_analytic"]:.2f} dB,'
                     f' 20 log10(1 + k* m_x) = {s["rise_db_predicted_1_plus_kstar_mx"]:.2f} dB'
                     f' (paper: about {PAPER_RISE_DB:g} dB)')
        print(line)
    return finish('admittance', summary, wall0, out_dir,
                  lambda plots, out: [plots.admittance_bode(result, out / 'admittance_fig5.png')])
