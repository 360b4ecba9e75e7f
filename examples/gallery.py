"""Pictures for the README: what theta and the target size do, and the demo.

Run ``python examples/gallery.py`` to regenerate ``docs/*.png``. The numbers the
pictures show are computed at module level by :func:`compute` (the tests import it).
"""

from __future__ import annotations

import os

import numpy as np

import localsmooth as ls
from localsmooth import generate as g

DOCS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs")


def theta_case():
    """Half-disk with valence-3 nodes, outer arc fixed, diameter sliding: theta 0.2 vs 0.8."""
    p, q, arc, _ = g.half_disk()
    sm = ls.Smoother(p, q, fixed=arc, boundary="slide")
    return sm, {theta: sm.smooth(theta=theta, max_iterations=300) for theta in (0.2, 0.8)}


def target_case():
    """Quads graded towards x = 1 (widths shrink by 0.8 per column): target mean vs initial."""
    p, q, w = g.graded_quads(12, 0.8)
    fixed = g.boundary_mask_rectangle(p)
    p2 = g.perturb(p, 0.2 * w.min(), fixed, seed=5)
    sm = ls.Smoother(p2, q)
    return sm, {t: sm.smooth(theta=0.8, target=t, max_iterations=200) for t in ("mean", "initial")}


def area_spread(res, q):
    """Ratio of the largest to the smallest cell area: the dilation of a result."""
    x = res.points
    a, b = x[q[:, 2]] - x[q[:, 0]], x[q[:, 3]] - x[q[:, 1]]
    area = 0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    return float(area.max() / area.min())


def compute():
    sm_t, by_theta = theta_case()
    sm_v, by_target = target_case()
    q_t = sm_t.model.conn
    q_v = sm_v.model.conn
    return {
        "theta": {t: (r.after.q_theta_min, area_spread(r, q_t)) for t, r in by_theta.items()},
        "target": {t: (r.after.q_theta_min, area_spread(r, q_v)) for t, r in by_target.items()},
        "objects": (sm_t, by_theta, sm_v, by_target),
    }


def plot(results):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from localsmooth.plot import before_after, plot_mesh

    os.makedirs(DOCS, exist_ok=True)
    sm_t, by_theta, sm_v, by_target = results["objects"]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    first = next(iter(by_theta.values()))
    plot_mesh(sm_t.model, first.input_points, first.before.cell_q_theta, ax=axes[0], colorbar=False)
    axes[0].set_title("half-disk: input")
    for ax, (theta, r) in zip(axes[1:], by_theta.items()):
        plot_mesh(sm_t.model, r.points, r.after.cell_q_theta, ax=ax, colorbar=False)
        ax.set_title(f"theta = {theta}: Q_min {r.after.q_theta_min:.3f}, area max/min {results['theta'][theta][1]:.1f}")
    fig.tight_layout()
    fig.savefig(os.path.join(DOCS, "theta.png"), dpi=80)
    plt.close(fig)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    first = next(iter(by_target.values()))
    plot_mesh(sm_v.model, first.input_points, first.before.cell_q0, ax=axes[0], colorbar=False, label="Q_0")
    axes[0].set_title("graded input")
    for ax, (t, r) in zip(axes[1:], by_target.items()):
        plot_mesh(sm_v.model, r.points, r.after.cell_q0, ax=ax, colorbar=False, label="Q_0")
        ax.set_title(f"target = {t!r}: area max/min {results['target'][t][1]:.1f}")
    fig.tight_layout()
    fig.savefig(os.path.join(DOCS, "target.png"), dpi=80)
    plt.close(fig)
    from localsmooth.cli import demo_path

    demo = ls.smooth(ls.read(demo_path()))
    fig = before_after(demo, title="demo mesh")
    fig.savefig(os.path.join(DOCS, "demo.png"), dpi=70)
    plt.close(fig)


if __name__ == "__main__":
    res = compute()
    for k in ("theta", "target"):
        print(k, {a: tuple(round(v, 4) for v in b) for a, b in res[k].items()})
    plot(res)
