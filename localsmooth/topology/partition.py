"""Pieces of a mesh for a distributed run whose updates are exactly the single process's.

The nodes are cut, in the internal (space-filling) order, into ``n_parts`` ranges at
block boundaries of the sweep's block colouring: part ``p`` owns the internal nodes
``cuts[p]:cuts[p + 1]`` and with them whole blocks of the single-process sweep (or, with
``method='metis'``, the blocks METIS gives it on the blocks' conflict graph). A part holds

* the cells of its owned moving nodes' patches, so that it updates its nodes from the
  same cells, in the same order, as the single process does;
* the cells of its monitor chunks: chunk ``k`` (cells ``bounds[k, 0]:bounds[k, 1]`` of
  :func:`localsmooth.metric.evaluate.chunk_bounds`) belongs to the owner of its first
  cell (a cell's owner is the owner of its smallest internal node), so each chunk is
  evaluated whole, by one part, and the chunks' partial sums are those of one process;
* the nodes of those cells (the others' are its ghost nodes) and, where nodes slide,
  every node of the boundary geometry (only its original coordinates are read).

Local numbers keep the internal order (nodes and cells ascending), so each node's cell
incidences come in the single process's order. The blocks of every colour are the
single process's blocks the part owns, those with nodes that other parts hold as
ghosts first; after those, the nodes of that colour that other parts hold as ghosts are
sent to them while the others are swept (``send``, ``recv``: per colour, ``(peer,
local ids)`` pairs in ascending internal order on both sides).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .adjacency import node_adjacency


class Piece(NamedTuple):
    """One part's share of the mesh (local numbering unless named global)."""

    part: int
    nodes: np.ndarray  # (n_local,) internal (global) id of each local node, ascending
    cells: np.ndarray  # (n_local_cells,) internal id of each local cell, ascending
    conn: np.ndarray  # local connectivity (-1 padded)
    ctype: np.ndarray
    node_ptr: np.ndarray  # CSR local node -> local cells (node_adjacency)
    node_cell: np.ndarray
    node_corner: np.ndarray
    owned: np.ndarray  # local ids of the moving nodes this part owns (it sends them back), ascending
    colour_ptr: np.ndarray  # the sweep's colours (all of them, empty ones too) over this part's blocks
    block_ptr: np.ndarray
    colour_nodes: np.ndarray  # local ids
    interface_end: np.ndarray  # per colour: its blocks with nodes that are ghosts elsewhere come first, up to here
    chunks: np.ndarray  # global ids of the monitor chunks this part evaluates, ascending
    bounds: np.ndarray  # (len(chunks), 2) their first and end local cell
    send: tuple  # per colour: ((peer, local ids), ...)
    recv: tuple  # per colour: ((peer, local ids), ...)


def _gather_ranges(ptr, values, ids):
    """``values[ptr[i]:ptr[i + 1]]`` for each ``i`` of ``ids``, concatenated."""
    lo, hi = ptr[ids], ptr[ids + 1]
    n = hi - lo
    if n.sum() == 0:
        return values[:0]
    start = np.repeat(lo - np.concatenate(([0], np.cumsum(n)[:-1])), n)
    return values[start + np.arange(int(n.sum()))]


def node_cuts(n_nodes: int, colour_nodes, block_ptr, n_parts: int) -> np.ndarray:
    """``(n_parts + 1,)`` first internal node of each part: the blocks, in the order of
    their nodes, are shared out in ``n_parts`` runs of (nearly) equal counts."""
    first = np.sort(colour_nodes[block_ptr[:-1]]) if block_ptr.size > 1 else np.zeros(0, np.int64)
    n_blocks = first.size
    cuts = np.empty(n_parts + 1, np.int64)
    cuts[0], cuts[-1] = 0, n_nodes
    for p in range(1, n_parts):
        b = (n_blocks * p) // n_parts
        cuts[p] = first[b] if b < n_blocks else n_nodes
    return cuts


def owners(cuts, ids) -> np.ndarray:
    """The part that owns each internal node of ``ids``."""
    return np.searchsorted(cuts, ids, side="right") - 1


#: how the blocks are shared out among the parts: runs of the space-filling order, or METIS
PARTITION_METHODS = ("blocks", "metis")


def block_graph(conn, colour_ptr, block_ptr, colour_nodes, n_nodes: int):
    """CSR ``(xadj, adjncy)`` of the blocks' conflict graph: two blocks are neighbours when
    a cell has nodes of both (blocks numbered as in ``block_ptr``)."""
    n_blocks = block_ptr.size - 1
    block_of = np.full(n_nodes, -1, np.int64)
    block_of[colour_nodes] = np.repeat(np.arange(n_blocks), np.diff(block_ptr))
    bc = np.where(conn >= 0, block_of[np.maximum(conn, 0)], -1)
    keys = [np.zeros(0, np.int64)]
    for i in range(bc.shape[1]):
        for j in range(i + 1, bc.shape[1]):
            u, v = bc[:, i], bc[:, j]
            k = (u >= 0) & (v >= 0) & (u != v)
            keys.append(np.unique(np.minimum(u[k], v[k]) * n_blocks + np.maximum(u[k], v[k])))
    e = np.unique(np.concatenate(keys))
    src = np.concatenate([e // max(n_blocks, 1), e % max(n_blocks, 1)])
    dst = np.concatenate([e % max(n_blocks, 1), e // max(n_blocks, 1)])
    order = np.lexsort((dst, src))
    xadj = np.zeros(n_blocks + 1, np.int64)
    np.cumsum(np.bincount(src, minlength=n_blocks), out=xadj[1:])
    return xadj, dst[order]


def node_owners(topo, colour_ptr, block_ptr, colour_nodes, n_nodes: int, n_parts: int, method: str = "blocks"):
    """The part of every internal node. ``'blocks'``: the ranges of :func:`node_cuts`;
    ``'metis'``: the blocks split by METIS (pymetis) on their conflict graph, weighted by
    their sizes, and each node that no block holds given to the part of the moving node
    before it in the internal order (the first one's, at the start)."""
    if method == "blocks":
        return owners(node_cuts(n_nodes, colour_nodes, block_ptr, n_parts), np.arange(n_nodes))
    if method != "metis":
        raise ValueError(f"partition must be one of {', '.join(PARTITION_METHODS)}, got {method!r}")
    n_blocks = block_ptr.size - 1
    if n_parts == 1 or n_blocks == 0:
        return np.zeros(n_nodes, np.int64)
    try:
        import pymetis
    except ImportError:
        raise ValueError("partition='metis' needs pymetis: pip install pymetis") from None
    xadj, adjncy = block_graph(topo.conn, colour_ptr, block_ptr, colour_nodes, n_nodes)
    if n_blocks < n_parts:
        part = np.arange(n_blocks) % n_parts
    else:
        graph = pymetis.CSRAdjacency(xadj, adjncy)
        _, part = pymetis.part_graph(n_parts, graph, vweights=np.diff(block_ptr))
    owner = np.full(n_nodes, -1, np.int64)
    owner[colour_nodes] = np.repeat(np.asarray(part, np.int64), np.diff(block_ptr))
    last = np.maximum.accumulate(np.where(owner >= 0, np.arange(n_nodes), -1))
    first = int(np.flatnonzero(owner >= 0)[0])
    return np.where(last >= 0, owner[np.maximum(last, 0)], owner[first])


def partition(topo, colour_ptr, block_ptr, colour_nodes, n_nodes: int, n_parts: int, chunk_bounds,
              geometry_nodes=None, method: str = "blocks"):
    """``(owner, pieces)``: the part of every node (:func:`node_owners`) and one
    :class:`Piece` per part. ``topo`` is the smoother's
    :class:`~localsmooth.topology.adjacency.Topology`, ``colour_ptr``, ``block_ptr``,
    ``colour_nodes`` its block colouring, ``chunk_bounds`` the monitor chunks
    (``(n_chunks, 2)``) and ``geometry_nodes`` the nodes every part must hold besides its
    cells' (the boundary geometry of sliding nodes)."""
    conn, ctype = topo.conn, topo.ctype
    n_cells = conn.shape[0]
    n_colours = colour_ptr.size - 1
    owner = node_owners(topo, colour_ptr, block_ptr, colour_nodes, n_nodes, n_parts, method)
    big = np.iinfo(np.int64).max
    cell_min = np.where(conn >= 0, conn, big).min(axis=1) if n_cells else np.zeros(0, np.int64)
    cell_owner = owner[cell_min]
    n_chunks = chunk_bounds.shape[0]
    first_cell = np.minimum(chunk_bounds[:, 0], max(n_cells - 1, 0))
    chunk_owner = cell_owner[first_cell] if n_cells else np.zeros(n_chunks, np.int64)
    # the block of each colour-ordered block slot, its colour and owner
    n_blocks = block_ptr.size - 1
    block_colour = np.repeat(np.arange(n_colours), np.diff(colour_ptr))
    block_owner = owner[colour_nodes[block_ptr[:-1]]] if n_blocks else np.zeros(0, np.int64)
    node_colour = np.full(n_nodes, -1, np.int64)
    node_colour[colour_nodes] = np.repeat(block_colour, np.diff(block_ptr))
    moving_owner = owner[colour_nodes]
    geometry_nodes = np.zeros(0, np.int64) if geometry_nodes is None else np.asarray(geometry_nodes, np.int64)
    pieces = []
    ghosts = []  # per part: (global ids of its moving ghost nodes, their owner, their colour)
    cell_mark = np.zeros(n_cells, np.bool_)
    node_mark = np.zeros(n_nodes, np.bool_)
    local_id = np.full(n_nodes, -1, np.int64)
    for p in range(n_parts):
        own_moving = np.sort(colour_nodes[moving_owner == p])
        patch = _gather_ranges(topo.node_ptr, topo.node_cell, own_moving)
        own_chunks = np.flatnonzero(chunk_owner == p)
        b = chunk_bounds[own_chunks]
        span = b[:, 1] - b[:, 0]
        chunk_cells = (np.repeat(b[:, 0], span) + np.arange(int(span.sum()))
                       - np.repeat(np.concatenate(([0], np.cumsum(span)[:-1])), span)) if span.size else b[:0, 0]
        # sets by marks (linear, no sort): the cells, the nodes they use, with the geometry's
        cell_mark[patch] = True
        cell_mark[chunk_cells] = True
        cells = np.flatnonzero(cell_mark)
        cell_mark[cells] = False
        sub = conn[cells]
        node_mark[sub[sub >= 0]] = True
        used = np.flatnonzero(node_mark)
        node_mark[geometry_nodes] = True
        nodes = np.flatnonzero(node_mark)
        node_mark[nodes] = False
        local_id[nodes] = np.arange(nodes.size)
        lconn = np.where(sub >= 0, local_id[np.maximum(sub, 0)], -1).astype(np.int64)
        lctype = np.ascontiguousarray(ctype[cells])
        ptr, ncell, ncorner = node_adjacency(lconn, lctype, nodes.size)
        # this part's blocks, colour by colour, in the single process's order
        mine = np.flatnonzero(block_owner == p)
        lcolour_ptr = np.zeros(n_colours + 1, np.int64)
        np.cumsum(np.bincount(block_colour[mine], minlength=n_colours), out=lcolour_ptr[1:])
        sizes = np.diff(block_ptr)[mine]
        lblock_ptr = np.zeros(mine.size + 1, np.int64)
        np.cumsum(sizes, out=lblock_ptr[1:])
        gnodes = _gather_ranges(block_ptr, colour_nodes, mine)
        lnodes = local_id[gnodes]
        lbounds = np.empty((own_chunks.size, 2), np.int64)
        lbounds[:, 0] = np.searchsorted(cells, b[:, 0])
        lbounds[:, 1] = lbounds[:, 0] + span
        ghost = used[(node_colour[used] >= 0) & (owner[used] != p)]
        ghosts.append((ghost, owner[ghost], node_colour[ghost]))
        owned = local_id[own_moving]
        local_id[nodes] = -1
        pieces.append(dict(part=p, nodes=nodes, cells=cells, conn=lconn, ctype=lctype, node_ptr=ptr, node_cell=ncell,
                           node_corner=ncorner, owned=owned,
                           colour_ptr=lcolour_ptr, block_ptr=lblock_ptr, colour_nodes=lnodes, chunks=own_chunks,
                           bounds=lbounds))
    send = [[[] for _ in range(n_colours)] for _ in range(n_parts)]
    recv = [[[] for _ in range(n_colours)] for _ in range(n_parts)]
    for p, (ghost, ghost_owner, colour) in enumerate(ghosts):
        for q in np.unique(ghost_owner):
            for c in np.unique(colour[ghost_owner == q]):
                g = ghost[(ghost_owner == q) & (colour == c)]  # ascending
                recv[p][c].append((int(q), np.searchsorted(pieces[p]["nodes"], g).astype(np.int64)))
                send[q][c].append((p, np.searchsorted(pieces[q]["nodes"], g).astype(np.int64)))
    out = []
    for p in range(n_parts):
        d = pieces[p]
        sent = np.zeros(d["nodes"].size, bool)
        for per_colour in send[p]:
            for _, ids in per_colour:
                sent[ids] = True
        d["block_ptr"], d["colour_nodes"], d["interface_end"] = _interface_first(d["colour_ptr"], d["block_ptr"],
                                                                                 d["colour_nodes"], sent)
        out.append(Piece(send=tuple(tuple(sorted(s, key=lambda e: e[0])) for s in send[p]),
                         recv=tuple(tuple(sorted(r, key=lambda e: e[0])) for r in recv[p]), **d))
    return owner, out


def _interface_first(colour_ptr, block_ptr, nodes, sent):
    """The blocks of every colour reordered so that those with a node other parts hold as
    a ghost come first (the exchange can start while the others are swept; blocks of one
    colour are independent, so their order changes nothing). Returns the new
    ``block_ptr`` and ``nodes`` and, per colour, the end of its interface blocks."""
    n_blocks = block_ptr.size - 1
    has = np.zeros(n_blocks, bool)
    if nodes.size:
        block_of = np.repeat(np.arange(n_blocks), np.diff(block_ptr))
        has[np.unique(block_of[sent[nodes]])] = True
    order = np.empty(n_blocks, np.int64)
    end = np.empty(colour_ptr.size - 1, np.int64)
    for c in range(colour_ptr.size - 1):
        blocks = np.arange(colour_ptr[c], colour_ptr[c + 1])
        first = blocks[has[blocks]]
        order[colour_ptr[c]:colour_ptr[c + 1]] = np.concatenate([first, blocks[~has[blocks]]])
        end[c] = colour_ptr[c] + first.size
    sizes = np.diff(block_ptr)[order]
    new_ptr = np.zeros(n_blocks + 1, np.int64)
    np.cumsum(sizes, out=new_ptr[1:])
    new_nodes = _gather_ranges(block_ptr, nodes, order).astype(np.int64)
    return new_ptr, np.ascontiguousarray(new_nodes), end


def local_constraints(con, nodes):
    """The constraint arrays (:class:`~localsmooth.topology.constraints.Constraints`) of
    the local ``nodes`` (internal ids, ascending): per node arrays taken at them, the
    polyline segments and boundary triangles kept whole (their ids, which ``loc`` holds,
    unchanged) with their nodes in local numbers (-1 where a part does not hold the node:
    then no node of the part slides on it), and each node's segments and triangles in the
    single process's order."""
    n_local = nodes.size

    def local(a):
        if a.size == 0:
            return a.copy()
        pos = np.searchsorted(nodes, a)
        pos = np.minimum(pos, max(n_local - 1, 0))
        held = (n_local > 0) & (nodes[pos] == a) if n_local else np.zeros(a.shape, bool)
        return np.where(held, pos, -1).astype(np.int64)

    def csr(ptr, values):
        counts = ptr[nodes + 1] - ptr[nodes]
        lptr = np.zeros(n_local + 1, np.int64)
        np.cumsum(counts, out=lptr[1:])
        return lptr, np.ascontiguousarray(_gather_ranges(ptr, values, nodes), dtype=np.int64)

    seg_ptr, seg = csr(con.node_seg_ptr, con.node_seg)
    tri_ptr, tri = csr(con.node_tri_ptr, con.node_tri)
    return con._replace(kind=np.ascontiguousarray(con.kind[nodes]), loc=np.ascontiguousarray(con.loc[nodes]),
                        gx=np.ascontiguousarray(con.gx[nodes]), seg=local(con.seg), node_seg_ptr=seg_ptr,
                        node_seg=seg, corner=np.ascontiguousarray(con.corner[nodes]), tri=local(con.tri),
                        node_tri_ptr=tri_ptr, node_tri=tri)


def geometry_nodes(con) -> np.ndarray:
    """The nodes of the boundary geometry sliding nodes follow (segments, triangles)."""
    return np.unique(np.concatenate([con.seg.ravel(), con.tri.ravel(), np.zeros(0, np.int64)]).astype(np.int64))
