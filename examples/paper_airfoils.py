"""Paper Figs. 10-11: a graded quad mesh with a very thin boundary layer around three
airfoil-like bodies, with folded cells; global target size against per-cell sizes.

The mesh (:func:`localsmooth.generate.airfoil_blocks`) is block-structured: unit blocks
of ``m x m`` quads, three of them holding a NACA profile inside an O-grid graded
geometrically towards the wall (first cell 0.2 % of each grid line: aspect ratio about
40 at the wall), with valence-5 nodes at the O-grid corners. Three nodes of bodiless
blocks are thrown 1.6 cell widths, folding the cells around them. The paper's grid
(adaptively fitted to a multi-airfoil domain) is not given; this one has its features.
Walls and the outer boundary are fixed.

The folded cells are first repaired with every node outside their 2-ring held (the
untangle phase), the same for every run; then the whole mesh is smoothed with the
global target (``target='mean'``) or with each cell's own size in the unfolded mesh
(the per-cell ``v`` of the paper's Fig. 11). Untangling the whole mesh with per-cell
targets in one go does not work: the penalty ``eps`` of the untangle phase is one global
value, far above the size of the wall cells, and the penalised dilation term then pulls
those cells inside out.

Measured (m = 8, 10 layers; the figure's m = 12, 12 layers in brackets): the
first-layer thickness (cell area over wall-edge length) grows by a factor of about 60
[48] with theta = 0.2 and 157 [123] with theta = 0.8 under the global target: the
boundary layer is undone, more so with more weight on size. With per-cell targets it
grows by about 13 [10] and 3.5 [2.9]: within a few per cent the thickening that one
wall cell of aspect ratio a would take alone, ``sqrt(1 + a (1 - theta) / theta)`` (the
minimum over the thickness factor k of ``(1 - theta) a / (2k) + theta (k + 1/k) / 2``).
The paper finds the same: per-cell v with theta = 0.8 keeps the layer much better, but
not all of it.
"""

from __future__ import annotations

import numpy as np

from paper_common import figure, out_dir_from_argv, save, signed_areas, write_vtu

import localsmooth as ls
from localsmooth import generate as g
from localsmooth.plot import plot_mesh


def first_layer_thickness(points, mesh) -> np.ndarray:
    """Area over wall-edge length of every first-layer cell."""
    a = signed_areas(points, mesh.quads[mesh.wall_cells])
    e = mesh.wall_edges
    return a / np.linalg.norm(points[e[:, 1]] - points[e[:, 0]], axis=1)


def repair(mesh, theta, rings: int = 2):
    """Untangle the folded cells with every node outside their ``rings``-ring held."""
    near = np.zeros(len(mesh.points), bool)
    near[mesh.folded] = True
    for _ in range(rings):
        near[mesh.quads[near[mesh.quads].any(axis=1)].ravel()] = True
    res = ls.Smoother(mesh.points, mesh.quads, fixed=~near).smooth(theta=theta, max_iterations=0)
    return res, near


def compute(m: int = 8, n_layers: int = 10, first: float = 2e-3, thetas=(0.2, 0.8), max_iterations: int = 1000):
    mesh = g.airfoil_blocks(m=m, n_layers=n_layers, first=first)
    sm = ls.Smoother(mesh.points, mesh.quads)
    t0 = first_layer_thickness(mesh.unfolded_points, mesh)
    wall_len = np.linalg.norm(np.diff(mesh.unfolded_points[mesh.wall_edges], axis=1)[:, 0], axis=1)
    per_cell = sm.target_sizes(mesh.unfolded_points, "initial")
    runs = {}
    for th in thetas:
        fixed_up, _ = repair(mesh, th)
        for name, target in (("mean", "mean"), ("per-cell", per_cell)):
            res = sm.smooth(fixed_up.points, theta=th, target=target, max_iterations=max_iterations)
            t1 = first_layer_thickness(res.points, mesh)
            runs[th, name] = {"result": res, "valid": res.valid, "repaired": fixed_up.valid,
                              "ratio": float(np.median(t1 / t0)), "q_min": res.after.q_theta_min}
    return {"mesh": mesh, "model": sm.model, "inverted_input": int(ls.quality(mesh.points, mesh.quads).n_inverted_cells),
            "aspect": float(np.median(wall_len / t0)), "runs": runs}


def main(out_dir=None):
    out_dir = out_dir or out_dir_from_argv()
    r = compute(m=12, n_layers=12)
    mesh = r["mesh"]
    window = dict(xlim=(1.0, 2.2), ylim=(1.15, 1.85))
    fig, axes = figure(1, 3, figsize=(16, 4.6))
    plot_mesh(r["model"], mesh.points, None, ax=axes[0], linewidth=0.15)
    axes[0].plot(*mesh.points[mesh.folded].T, "r.", ms=6)
    axes[0].set_title(f"input: {r['inverted_input']} folded cells (nodes in red)")
    for ax, key in zip(axes[1:], ((0.2, "mean"), (0.8, "mean"))):
        res = r["runs"][key]["result"]
        plot_mesh(r["model"], res.points, None, ax=ax, linewidth=0.15)
        ax.set_title(f"theta = {key[0]}, global v: first layer x{r['runs'][key]['ratio']:.0f} thicker")
    fig.suptitle("Fig. 10: three bodies with a thin boundary layer, global target size")
    fig.tight_layout()
    save(fig, "fig10_airfoils", dpi=55)
    fig, axes = figure(1, 3, figsize=(15, 3.6))
    plot_mesh(r["model"], mesh.unfolded_points, None, ax=axes[0], linewidth=0.2)
    axes[0].set_title(f"input near the first body (wall aspect ratio {r['aspect']:.0f})")
    for ax, th in zip(axes[1:], (0.2, 0.8)):
        res = r["runs"][th, "per-cell"]["result"]
        plot_mesh(r["model"], res.points, None, ax=ax, linewidth=0.2)
        ax.set_title(f"theta = {th}, per-cell v: first layer x{r['runs'][th, 'per-cell']['ratio']:.1f}")
    for ax in axes:
        ax.set_xlim(*window["xlim"])
        ax.set_ylim(*window["ylim"])
    fig.suptitle("Fig. 11: per-cell target sizes from the input keep most of the grading")
    fig.tight_layout()
    save(fig, "fig11_airfoils_per_cell", dpi=60)
    write_vtu(out_dir, "fig10_input", mesh.points, "quad", mesh.quads)
    for (th, name), run in r["runs"].items():
        res = run["result"]
        write_vtu(out_dir, f"fig10_theta{th}_{name}", res.points, "quad", mesh.quads, quality=res.after.cell_q_theta)
    return r


if __name__ == "__main__":
    r = main()
    print("aspect", r["aspect"], "folded cells", r["inverted_input"])
    for key, run in r["runs"].items():
        print(key, {k: v for k, v in run.items() if k != "result"})
