"""Plots of a run (matplotlib, Agg): the paper's Figs. 3-6 and the gait timeline."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from biped_sim.log import L_HEADZ, L_PIN, L_Q8, L_QD8, L_T, L_WAISTZ, mode_name


def pyplot():
    """matplotlib.pyplot on the Agg backend (imported on first use: plotting is optional)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def phase_portrait(log, path, *, split_t: float | None = None, title="waist joint q8"):
    """q8 against q8_dot (Figs. 3-4); with ``split_t`` [s] the transient and stable parts."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 4.5))
    t = log[:, L_T] * 1e-9
    if split_t is None:
        ax.plot(log[:, L_Q8], log[:, L_QD8], lw=0.5)
    else:
        m = t < split_t
        ax.plot(log[m, L_Q8], log[m, L_QD8], lw=0.5, color="0.6", label=f"transient (t < {split_t:.1f} s)")
        ax.plot(log[~m, L_Q8], log[~m, L_QD8], lw=0.5, color="C0", label="stable phase")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("q8 [rad]")
    ax.set_ylabel("q8_dot [rad/s]")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def heights(log, path):
    """Head and waist height against time (Fig. 5)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.2))
    t = log[:, L_T] * 1e-9
    ax.plot(t, log[:, L_HEADZ], lw=0.8, label="head (psi point)")
    ax.plot(t, log[:, L_WAISTZ], lw=0.8, label="waist (pelvis COM)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("height [m]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def power(log, path, *, labels=None):
    """Input power sum tau_i q_dot_i against time (Fig. 6); ``log`` may be a list of logs."""
    plt = pyplot()
    logs = log if isinstance(log, (list, tuple)) else [log]
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for i, lg in enumerate(logs):
        t = lg[:, L_T] * 1e-9
        # a 0.1 s moving mean keeps the plot readable at 5 kHz
        k = max(1, int(0.1 / max(np.median(np.diff(t)) if len(t) > 1 else 1, 1e-9)))
        pw = np.convolve(lg[:, L_PIN], np.ones(k) / k, mode="same") if len(lg) > k else lg[:, L_PIN]
        ax.plot(t, pw, lw=0.8, label=None if labels is None else labels[i])
    ax.set_xlabel("t [s]")
    ax.set_ylabel("power [W] (0.1 s mean)")
    if labels:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def timeline(log, path):
    """Gait mode against time."""
    plt = pyplot()
    codes = log[:, 8].astype(int)
    t = log[:, L_T] * 1e-9
    names = sorted({mode_name(c) for c in codes})
    idx = {n: i for i, n in enumerate(names)}
    y = np.array([idx[mode_name(c)] for c in codes])
    fig, ax = plt.subplots(figsize=(7, 0.6 + 0.3 * len(names)))
    ax.scatter(t, y, s=1, marker="|")
    side = log[:, 9]
    ax.fill_between(t, -0.5, len(names) - 0.5, where=side > 0.5, color="C1", alpha=0.08, step="post",
                    label="right foot supports")
    ax.set_yticks(range(len(names)))
    ax.set_yticklabels(names, fontsize=7)
    ax.set_xlabel("t [s]")
    ax.set_ylim(-0.5, len(names) - 0.5)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def steps(step_rows, path):
    """Step lengths and step times per step."""
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6, 4), sharex=True)
    k = [r["step"] for r in step_rows]
    a1.bar(k, [r["step_length_m"] for r in step_rows])
    a1.set_ylabel("step length [m]")
    a2.bar(k, [r["step_time_s"] for r in step_rows], color="C1")
    a2.set_ylabel("step time [s]")
    a2.set_xlabel("step")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


SEGMENTS = (("left_toe", "left_heel"), ("left_heel", "left_ankle"), ("left_ankle", "left_toe"),
            ("right_toe", "right_heel"), ("right_heel", "right_ankle"), ("right_ankle", "right_toe"))


def stick_strip(log, path, *, model, n_frames: int = 16):
    """A strip of stick figures (side view, y-z) at evenly spaced times of the run."""
    from biped_sim.kinematics import forward_kinematics, point_position
    from biped_sim.tree import Root

    from biped_sim.log import L_PIVTOE, L_Q, L_ROOT, L_SIDE
    plt = pyplot()
    idx = np.linspace(0, len(log) - 1, n_frames).astype(int)
    fig, ax = plt.subplots(figsize=(min(2 + 1.0 * n_frames, 24), 3.2))
    span = []
    for k, i in enumerate(idx):
        row = log[i]
        root = Root("right" if row[L_SIDE] > 0.5 else "left", "toe" if row[L_PIVTOE] > 0.5 else "heel")
        tree = model.tree(root)
        q = row[L_Q:L_Q + 18]
        W_root = row[L_ROOT:L_ROOT + 3]
        fr = forward_kinematics(tree, q=q, W_p_root=W_root)
        shift = 0.7 * k  # a strip: frame k drawn 0.7 m further right than its true y
        col = plt.cm.viridis(k / max(1, n_frames - 1))
        for i_b in range(2, tree.n):
            p = tree.parent[i_b]
            a, b = fr.W_p[p], fr.W_p[i_b]
            ax.plot([a[1] + shift, b[1] + shift], [a[2], b[2]], color=col, lw=1.2)
        head = point_position(tree, q=q, point="head_top", frames=fr)
        for seg in SEGMENTS:
            a = point_position(tree, q=q, point=seg[0], frames=fr)
            b = point_position(tree, q=q, point=seg[1], frames=fr)
            ax.plot([a[1] + shift, b[1] + shift], [a[2], b[2]], color=col, lw=1.0)
        ax.plot([fr.W_p[17][1] + shift, head[1] + shift], [fr.W_p[17][2], head[2]], color=col, lw=2.5)
        span.append(head[1])
        ax.text(head[1] + shift, head[2] + 0.05, f"{row[0] * 1e-9:.1f}s", fontsize=6, ha="center", color=col)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("y (forward) [m], frame k shifted by 0.7 k m")
    ax.set_ylabel("z [m]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_run_plots(out: Path, log, step_rows, *, split_t=None, model=None) -> list[str]:
    out = Path(out)
    files = []
    if len(log) == 0:
        return files
    for name, fn in (("phase_portrait.png", lambda p: phase_portrait(log, p, split_t=split_t)),
                     ("heights.png", lambda p: heights(log, p)),
                     ("power.png", lambda p: power(log, p)),
                     ("gait_timeline.png", lambda p: timeline(log, p))):
        fn(out / name)
        files.append(name)
    if step_rows:
        steps(step_rows, out / "steps.png")
        files.append("steps.png")
    if model is not None:
        stick_strip(log, out / "stick_figures.png", model=model)
        files.append("stick_figures.png")
    return files
