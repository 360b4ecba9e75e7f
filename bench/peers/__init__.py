"""Other mesh optimisers, driven on localsmooth's meshes for the comparison benchmark.

Each module takes points and cells (NumPy arrays, meshio cell names) and returns
the optimised points, with the wall time of the optimisation itself and what that
time includes; quality is always measured afterwards by localsmooth's own
evaluator, never by the peer.

* :mod:`bench.peers.tmop`: MFEM's TMOP (PyPI package ``mfem``), with the metric
  and target that make its energy an affine function of localsmooth's ``I_h``;
* :mod:`bench.peers.gmsh_opt`: Gmsh's mesh optimisers on a discrete model whose
  curves and surfaces carry the boundary nodes;
* :mod:`bench.peers.mmg`: Mmg's relocation-only mode, through the executables
  shipped in the ``mmgpy`` package.
"""
