"""Figures of the experiments (matplotlib with the Agg backend: files only, no display).

Every axis carries its unit, every figure a legend, and the paper's value is drawn where
the paper gives one (dotted black lines and markers labelled "paper").
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence, TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from delta_bringup.experiments.admittance import AdmittanceResult
    from delta_bringup.experiments.grasp import GraspRun
    from delta_bringup.experiments.trajectories import TrajectoryRun

COLORS = {0.0: 'tab:blue', 1.0: 'tab:green', 2.0: 'tab:red', 3.0: 'tab:purple',
          4.0: 'tab:brown'}
"""The paper's colours: k* = 0 blue, k* = 2 red (Figs. 5-7); the sweep's other k* their own."""
PAPER_STYLE = {'color': 'k', 'linestyle': ':', 'linewidth': 1.2}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    return plt


def _color(k: float) -> str:
    return COLORS.get(float(k), 'tab:gray')


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)
    return path


# --------------------------------------------------------------------------- grasp


def grasp_time_histories(runs: Mapping[float, GraspRun], paper: Mapping[str, Any],
                         path: Path) -> Path:
    """Fig. 6: block, robot (z1) and finger (z4 = s/2) displacement and pad forces vs time."""
    plt = _pyplot()
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(8.0, 10.0))
    for k, run in runs.items():
        c = _color(k)
        lab = f'k* = {k:g}'
        axes[0].plot(run.t, 1e3 * run.shift[:, 0], color=c, label=f'block, {lab}')
        axes[1].plot(run.t, 1e3 * (run.z[:, 0] - run.z[0, 0]), color=c, label=f'robot z1, {lab}')
        axes[2].plot(run.t, 0.5e3 * (run.separation - run.separation[0]), color=c,
                     label=f'finger z4 = s/2, {lab}')
        axes[3].plot(run.t, run.tactile[:, 0], color=c, label=f'f1 (-x finger), {lab}')
        axes[3].plot(run.t, run.tactile[:, 1], color=c, linestyle='--',
                     label=f'f2 (+x finger), {lab}')
    paper_mm = paper['block_displacement_mm']
    axes[0].axhline(-paper_mm['0'], label=f'paper: final {paper_mm["0"]:g} mm (k* = 0)',
                    **PAPER_STYLE)
    axes[0].axhspan(-paper_mm['2'], paper_mm['2'], color='tab:red', alpha=0.08,
                    label=f'paper: < {paper_mm["2"]:g} mm (k* = 2)')
    first = next(iter(runs.values()))
    kv4r4 = first.summary()['final_force_predicted_n']
    axes[3].axhline(kv4r4, label=f'paper: f = r4_dot kv4 = {kv4r4:.2f} N', **PAPER_STYLE)
    axes[0].set_ylabel('block x shift (mm)')
    axes[1].set_ylabel('robot z1 shift (mm)')
    axes[2].set_ylabel('finger z4 change (mm)')
    axes[3].set_ylabel('tactile force (N)')
    axes[3].set_xlabel('time from the close command (s)')
    axes[0].set_title(f'Soft grasp, delta = {first.summary()["delta_mm"]:g} mm, closing '
                      f'{first.summary()["closing_speed_mm_s"]:g} mm/s (paper Fig. 6)')
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc='best')
    return _save(fig, path)


def grasp_top_view(runs: Mapping[float, GraspRun], path: Path) -> Path:
    """Fig. 7: top view of block and fingers before (left) and after (right) the grasp."""
    plt = _pyplot()
    from matplotlib.patches import Rectangle

    fig, axes = plt.subplots(len(runs), 2, figsize=(8.0, 3.4 * len(runs)), squeeze=False)
    for row, (k, run) in enumerate(runs.items()):
        g = run.settings.world_params.gripper
        bx, by = 0.025, 0.075
        for col, idx in enumerate((0, -1)):
            ax = axes[row][col]
            ax.add_patch(Rectangle((-45, -50), 90, 100, color='0.85', zorder=0))
            ax.axvline(1e3 * run.block_start[0], color='w', linewidth=2, zorder=1,
                       label='white line: block centre at the start')
            cx, cy = 1e3 * run.block[idx, 0], 1e3 * run.block[idx, 1]
            ax.add_patch(Rectangle((cx - 0.5e3 * bx, cy - 0.5e3 * by), 1e3 * bx, 1e3 * by,
                                   color='saddlebrown', alpha=0.85, zorder=2, label='block'))
            ax.plot([cx, cx], [cy - 0.5e3 * by, cy + 0.5e3 * by], color='w', linewidth=1.5,
                    zorder=3)
            gx = 1e3 * run.z[idx, 0]
            half = 0.5e3 * run.separation[idx]
            th, w = 1e3 * g.finger_thickness, 1e3 * g.finger_width
            for x0, name in ((gx - half - th, 'finger 1'), (gx + half, 'finger 2')):
                ax.add_patch(Rectangle((x0, -0.5 * w), th, w, color='tab:green', zorder=4,
                                       label='fingers' if name == 'finger 1' else None))
            ax.axvline(gx, color=_color(k), linestyle='--', linewidth=1, zorder=5,
                       label='gripper centreline')
            shift = 1e3 * (run.block[idx, 0] - run.block_start[0])
            ax.set_title(f'k* = {k:g}, {"before" if col == 0 else "after"}: block shift '
                         f'{shift:+.2f} mm', fontsize=9)
            ax.set_xlim(-35, 40)
            ax.set_ylim(-45, 45)
            ax.set_aspect('equal')
            ax.set_xlabel('x (mm)')
            ax.set_ylabel('y (mm)')
            ax.legend(fontsize=6, loc='lower left')
    fig.suptitle('Top view before and after the grasp (paper Fig. 7)', fontsize=10)
    return _save(fig, path)


def grasp_contact_force(runs: Mapping[float, GraspRun], path: Path) -> Path:
    """Draw the final pad forces against the paper's f_i = r4_dot kv4."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    labels, f1, f2 = [], [], []
    for k, run in runs.items():
        s = run.summary()
        labels.append(f'k* = {k:g}')
        f1.append(s['final_force_n'][0])
        f2.append(s['final_force_n'][1])
        predicted = s['final_force_predicted_n']
    x = np.arange(len(labels))
    ax.bar(x - 0.2, f1, 0.4, label='f1 (-x finger), simulated')
    ax.bar(x + 0.2, f2, 0.4, label='f2 (+x finger), simulated')
    ax.axhline(predicted, label=f'paper: r4_dot kv4 = {predicted:.2f} N', **PAPER_STYLE)
    ax.set_xticks(x, labels)
    ax.set_ylabel('final contact force (N)')
    ax.set_title("Final grip force vs the paper's f = r4_dot kv4")
    ax.legend(fontsize=8)
    ax.grid(True, axis='y', alpha=0.3)
    return _save(fig, path)


def grasp_sweep(rows: Sequence[Mapping[str, Any]], key: str, xlabel: str,
                paper: Mapping[str, Any], path: Path) -> Path:
    """Draw the final block displacement and the first slide vs key, one line per k*."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.0), sharey=True)
    for k in sorted({r['k_star'] for r in rows}):
        sel = sorted((r for r in rows if r['k_star'] == k), key=lambda r: r[key])
        xs = [r[key] for r in sel]
        axes[0].plot(xs, [r['block_displacement_mm'] for r in sel], 'o-', color=_color(k),
                     label=f'k* = {k:g}')
        axes[1].plot(xs, [r['block_slide_toward_centre_mm'] for r in sel], 'o-',
                     color=_color(k), label=f'k* = {k:g}')
    for ax in axes:
        if key == 'delta_mm':
            ax.plot([paper['delta_mm']], [paper['block_displacement_mm']['0']], 'kx',
                    markersize=10, label='paper, k* = 0')
            ax.plot([paper['delta_mm']], [paper['block_displacement_mm']['2']], 'k+',
                    markersize=10, label='paper, k* = 2 (upper bound)')
        else:
            ax.axhline(paper['block_displacement_mm']['0'], label='paper, k* = 0',
                       **PAPER_STYLE)
        ax.set_xlabel(xlabel)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel('block displacement (mm)')
    axes[0].set_title('final (Fig. 7)', fontsize=9)
    axes[1].set_title('largest slide toward the centreline (first finger, Fig. 6)',
                      fontsize=9)
    return _save(fig, path)


# --------------------------------------------------------------------------- admittance


def admittance_bode(result: AdmittanceResult, path: Path) -> Path:
    """Fig. 5: |A(jw)| and phase, analytic lines and simulated markers, per k*."""
    plt = _pyplot()
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(8.0, 7.0))
    w_fine = result.omega_fine
    for k in result.k_stars:
        c = _color(k)
        a = result.analytic_fine[k]
        ax_m.semilogx(w_fine, 20 * np.log10(np.abs(a)), color=c,
                      label=f'analytic, k* = {k:g}')
        ax_p.semilogx(w_fine, np.degrees(np.angle(a)), color=c, label=f'analytic, k* = {k:g}')
        m = result.measured[k]
        ax_m.semilogx(result.omega, 20 * np.log10(np.abs(m)), 'o', color=c, mfc='none',
                      label=f'simulated (nonlinear closed loop), k* = {k:g}')
        ax_p.semilogx(result.omega, np.degrees(np.angle(m)), 'o', color=c, mfc='none',
                      label=f'simulated, k* = {k:g}')
        if result.with_finger is not None:
            af = result.with_finger[k]
            ax_m.semilogx(w_fine, 20 * np.log10(np.abs(af)), color=c, linestyle='--',
                          linewidth=1, label=f'analytic + finger drive, k* = {k:g}')
    low = result.analytic_fine[result.k_stars[0]]
    rise_w = w_fine[w_fine <= 10.0]
    ax_m.semilogx(rise_w, 20 * np.log10(np.abs(low[:rise_w.size])) + result.paper_rise_db,
                  label=f'paper: +{result.paper_rise_db:g} dB in the sensor bandwidth',
                  **PAPER_STYLE)
    ax_m.axvline(result.ks, color='0.5', linewidth=0.8, label=f'ks = {result.ks:g} rad/s')
    ax_m.set_ylabel('|A| (dB re 1 m/(s N))')
    ax_p.set_ylabel('phase of A (deg)')
    ax_p.set_xlabel('frequency (rad/s)')
    ax_m.set_title(f'x admittance, kp = {result.kp:g}, kv = {result.kv:g}, m_x = '
                   f'{result.m_x:.3f} kg (paper Fig. 5)')
    for ax in (ax_m, ax_p):
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=7)
    return _save(fig, path)


# --------------------------------------------------------------------------- trajectories


def trajectories(run: TrajectoryRun, path: Path) -> Path:
    """Fig. 9: reference and actual z1, z2, z3 vs time, and the tracking error."""
    plt = _pyplot()
    fig, (ax, ax_e) = plt.subplots(2, 1, sharex=True, figsize=(10.0, 7.0),
                                   gridspec_kw={'height_ratios': [2, 1]})
    names = ('z1', 'z2', 'z3')
    colors = ('tab:blue', 'tab:orange', 'tab:green')
    for i in range(3):
        ax.plot(run.t, 1e3 * run.r[:, i], color=colors[i], linestyle='--', linewidth=1,
                label=f'{names[i]} reference')
        ax.plot(run.t, 1e3 * run.z[:, i], color=colors[i], linewidth=1,
                label=f'{names[i]} actual')
        ax_e.plot(run.t, 1e3 * (run.z[:, i] - run.r[:, i]), color=colors[i], linewidth=1,
                  label=f'{names[i]} error')
    near = run.near_board
    if np.any(near):
        ymin, ymax = ax_e.get_ylim()
        ax_e.fill_between(run.t, ymin, ymax, where=near, color='0.85', step='mid',
                          label='near the board (detuned gains)')
        ax_e.set_ylim(ymin, ymax)
    ax.set_ylabel('position (mm, delta_base, z down)')
    ax_e.set_ylabel('tracking error z - r (mm)')
    ax_e.set_xlabel('time (s)')
    ax.set_title('Chess-like pick-and-place moves (paper Fig. 9; paper: larger z3 error '
                 'near the board)')
    for a in (ax, ax_e):
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7, ncol=3)
    return _save(fig, path)


def finger_forces(rows: Sequence[Mapping[str, Any]], clamped_target: float,
                  transient_target: float, path: Path) -> Path:
    """Bars of the peak and the sustained force on the finger per scenario and controller."""
    plt = _pyplot()
    scenarios = list(dict.fromkeys(r['scenario'] for r in rows))
    controllers = list(dict.fromkeys(r['controller'] for r in rows))
    kinds = {r['scenario']: r['kind'] for r in rows}
    cmap = plt.get_cmap('tab10')
    fig, axes = plt.subplots(2, 1, figsize=(9.0, 7.5), sharex=True)
    width = 0.8 / max(1, len(controllers))
    for ax, key, title in ((axes[0], 'peak_force_n', 'peak force'),
                           (axes[1], 'sustained_force_n',
                            'sustained force (50 ms into the first contact and later)')):
        for j, c in enumerate(controllers):
            xs, ys = [], []
            for i, s in enumerate(scenarios):
                r = next((r for r in rows if r['scenario'] == s and r['controller'] == c), None)
                if r is not None:
                    xs.append(i + (j - 0.5 * (len(controllers) - 1)) * width)
                    ys.append(max(r[key], 0.1))
            bars = ax.bar(xs, ys, width, label=c, color=cmap(j % 10))
            ax.bar_label(bars, labels=[f'{y:.0f}' if y >= 1 else '0' for y in ys], fontsize=6)
        labelled = set()
        for i, s in enumerate(scenarios):
            kind = kinds[s]
            target = clamped_target if kind == 'clamped' else transient_target
            ax.hlines(target, i - 0.45, i + 0.45, colors='k', linestyles='--', linewidth=1.2,
                      label=None if kind in labelled else f'target {kind} ({target:g} N)')
            labelled.add(kind)
        ax.set_yscale('log')
        ax.set_ylim(0.5, 400.0)
        ax.set_ylabel(f'{title} (N)')
    axes[1].set_xticks(range(len(scenarios)), [f'{s}\n({kinds[s]})' for s in scenarios])
    axes[0].set_title('simulated finger: ISO/TS 15066 hand model (0.6 kg, 75 N/mm)',
                      fontsize=9)
    axes[0].legend(fontsize=7, ncol=2)
    return _save(fig, path)
