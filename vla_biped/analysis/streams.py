"""The replay's row stores: log rows appended in blocks, and the not yet paired full-rate
rows of one topic (late and duplicate rows counted and left out)."""

from typing import Dict, List, Optional, Tuple

import numpy as np

#: how far (header stamps) a full-rate message may come after later ones and still be used
REORDER_WINDOW_NS = 100_000_000


class Growing:
    """Rows appended in blocks; ``array()`` concatenates (the only copy)."""

    def __init__(self, ncols):
        self.ncols = ncols
        self.blocks: List[np.ndarray] = []

    def add(self, rows):
        if len(rows):
            self.blocks.append(rows)

    def array(self):
        if not self.blocks:
            return np.zeros((0, self.ncols))
        return np.concatenate(self.blocks, axis=0)


class Stream:
    """Not yet paired full-rate rows of one topic, kept in the blocks they came in and put
    in stamp order when taken (a stamp twice: the copy is counted in ``duplicates`` and
    left out)."""

    def __init__(self):
        self.blocks: List[Tuple[np.ndarray, Dict[str, np.ndarray]]] = []
        self.pending = 0
        self.max_seen: Optional[int] = None
        self.present = False
        self.duplicates = 0
        self.late = 0            #: rows more than REORDER_WINDOW_NS older than a stamp before them

    def add(self, st, **cols):
        """Rows in arrival (log-time) order; those more than REORDER_WINDOW_NS older than a
        stamp that came before them are counted in ``late`` and left out, whatever the
        chunking, so what is used does not depend on the layout."""
        if not len(st):
            return
        self.present = True
        prev = self.max_seen
        run = np.maximum.accumulate(st if prev is None else np.concatenate(([prev], st)))
        before = run[:-1] if prev is not None else np.concatenate((st[:1], run[:-1]))
        late = st < before - REORDER_WINDOW_NS
        if late.any():
            self.late += int(np.sum(late))
            st = st[~late]
            cols = {k: v[~late] for k, v in cols.items()}
        self.max_seen = int(run[-1])
        if not len(st):
            return
        self.blocks.append((st, cols))
        self.pending += len(st)

    def take_upto(self, h):
        """Remove and return the rows with stamp <= h (all with h None), in stamp order."""
        if not self.blocks:
            return np.zeros(0, np.int64), {}
        if len(self.blocks) == 1:
            st, cols = self.blocks[0]
        else:
            st = np.concatenate([b[0] for b in self.blocks])
            cols = {k: np.concatenate([b[1][k] for b in self.blocks]) for k in self.blocks[0][1]}
        if len(st) > 1 and np.any(st[1:] <= st[:-1]):
            o = np.argsort(st, kind='stable')
            st = st[o]
            cols = {k: v[o] for k, v in cols.items()}
            keep = np.concatenate(([True], st[1:] != st[:-1]))
            if not keep.all():
                self.duplicates += int(np.sum(~keep))
                st = st[keep]
                cols = {k: v[keep] for k, v in cols.items()}
        k = int(np.searchsorted(st, h, side='right')) if h is not None else len(st)
        out = (st[:k], {c: v[:k] for c, v in cols.items()})
        self.blocks = [(st[k:], {c: v[k:] for c, v in cols.items()})] if k < len(st) else []
        self.pending = len(st) - k
        return out
