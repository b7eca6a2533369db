"""The search behind `atr_ros.core.detect`: where the first metric can pass its threshold.

The detector (eq. 3.2) needs S1 = every window centre (i, q) and azimuth Omega whose normalised
first metric z1 = C(X, T(Omega)) / |T(Omega)| reaches the class's t1. Two ways find the window
centres to look at; both then evaluate z1 there with the same arithmetic (gathered windows times
the templates, one matrix product per azimuth group), so the two search modes return the same S1:

- exhaustive (the thesis' reference): z1 of every template at every pixel by frequency-domain
  correlation (eq. 2.3, one inverse real FFT per template against the shared image spectrum).
- fast (the region-of-interest pre-screen of section 3.3): a few correlations per *class* with
  templates that bound all of the class's azimuths, on a block-summed image, then the full
  template bank only at the window centres that survive.

The fast bound. Let U be the union of some of a class's silhouettes (an azimuth group), all
aligned at their window centres, c >= 0 a ground offset and Y = max(X - c, 0) (Y padded with
max(mu - c, 0) outside the image, mu the image mean, consistent with the mean padding of X).
For every azimuth a of the group,

    C(X, T_a) = c |T_a| + C(X - c, T_a) <= c |T_a| + C(Y, T_a) <= c |T_a| + C(Y, U)

because Y >= X - c and Y >= 0 with T_a inside U. So z1_a >= t1 implies

    C(Y, U) >= (t1 - c) min_a |T_a|,

a necessary condition: no window centre of S1 is ever screened out. With c = 0 and one group it
is the plain "C(X, U) >= t1 min|T_a|"; the offset c (default 0.4 t1) removes the dark
ground's share of the union's window, which makes the screen much tighter around real targets.

Two refinements keep the bound safe and make it cheap:

- Azimuth groups. The union of all azimuths of an elongated target is a disk far larger than any
  one silhouette (a 7 m truck: 2.4 x). Templates are merged agglomeratively (smallest resulting
  ratio first) while each group's |U_g| / min_(a in g) |T_a| stays <= GROUP_RATIO; every group
  gets its own bound and its survivors are evaluated with the group's templates only. A window
  centre in S1 passes the group holding its best azimuth, so the best over the evaluated
  templates is the best over all of them.
- Block sums. With B = the sums of Y over s x s blocks (s = `screen_scale`) and V the set of
  blocks that U can touch from any window centre inside a block (U dilated onto the coarse grid),
  C(Y, U) at each of the block's s^2 window centres is at most C(B, V) at the block (Y >= 0, and
  each pixel lies in one block). The correlations run at 1/s^2 of the pixels.

Where a group's survivors form a dense blob under a large canvas (an elongated target), one
patch FFT over their bounding box computes every template's z1 there more cheaply than the
gathered evaluation, and drops the survivors that cannot reach t1 (`refine_by_patch`); the exact
values still come from the gathered evaluation of what is left.

All arrays are float32. Pure numpy / scipy: no ROS here.
"""
from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field
from functools import cached_property

import numba
import numpy as np
import scipy.fft as sfft
from numpy.lib.stride_tricks import sliding_window_view

from atr_ros.core.operators import window_centre
from atr_ros.core.types import ClassTemplates

#: Bytes of gathered windows evaluated at once (bounds memory whatever the number of candidates).
GATHER_BYTES = 8 << 20
#: When the fast screen leaves more canvas-pixel products than this many per FFT butterfly
#: (sum over groups of survivors * Ju * Ku > FALLBACK * P * Q * log2(P * Q)), one FFT per template
#: is cheaper than evaluating the bank at every survivor: the class falls back to the exhaustive
#: candidate search (same results, bounded time where the screen cannot prune, e.g. a white image).
FALLBACK = 8.0
#: Slack on FFT-computed sums, relative to the template's pixel count (float32 FFT rounding is
#: ~1e-6 of that): centres near a threshold are kept and decided by the exact evaluation.
FFT_SLACK = 1e-4
#: Azimuth groups are merged while |union| / (smallest silhouette) stays at most this.
GROUP_RATIO = 2.0


@dataclass
class Layout:
    """Template masks laid out for evaluation at window centres.

    Every template a (J_a x K_a, window centre (cj_a, ck_a)) is embedded in a common canvas
    Ju x Ku so that all window centres fall on the canvas's `anchor`; `matrix` holds the
    embedded templates as columns (Ju*Ku x A) so z1 of every template at a window centre is one
    row of (gathered canvas window) @ matrix. `union` is the union U of the embedded templates.
    """

    masks: list
    shapes: np.ndarray          # (A, 2) int: J_a, K_a
    centres: np.ndarray         # (A, 2) int: cj_a, ck_a
    inside: np.ndarray          # (A,) |T_a|
    anchor: tuple[int, int]     # canvas element of the window centre
    canvas: tuple[int, int]     # Ju, Ku
    union: np.ndarray           # Ju x Ku float32 0/1
    #: (Ju*Ku, A) bool: where each embedded template's mask is > 0 (the float32 columns the
    #: gathered evaluation multiplies by are `weights`, made on first use)
    matrix: np.ndarray
    #: (A,) each template's top region (Template.top, bool J_a x K_a, the very array), None for
    #: templates without one or whose top is the whole silhouette; None when no template has one
    tops: list | None = None
    top_inside: np.ndarray | None = None    # (A,) pixels of each top region (0: none)

    @cached_property
    def weights(self) -> np.ndarray:
        """(Ju*Ku, A) float32: the embedded templates as columns, for the gathered evaluation
        (`evaluate_layout`: only the thesis statistic's azimuth groups use it)."""
        return _embed_columns(self.masks, self.centres, self.anchor, self.canvas, np.float32)

    @property
    def extent(self) -> tuple[int, int, int, int]:
        """Canvas reach around the window centre: (up, down, left, right) pixels."""
        (ur, uc), (ju, ku) = self.anchor, self.canvas
        return ur, ju - 1 - ur, uc, ku - 1 - uc

    @cached_property
    def runs(self) -> tuple:
        """Each template's pixels as runs along rows, relative to the window centre, for sums
        from a row-wise cumulative sum (two reads a run instead of one a pixel): (row, first
        column, one-past-last column) arrays of all runs, template after template, and each
        template's first run (A + 1 bounds); the top regions' the same, or None."""
        ju, ku = self.canvas

        def runs_of(matrix):
            return row_runs(matrix.T.reshape(-1, ju, ku), self.anchor)
        tops = None if self.tops is None else _embed_columns(self.tops, self.centres, self.anchor, self.canvas, bool)
        return runs_of(self.matrix), None if tops is None else runs_of(tops)


def row_runs(masks: np.ndarray, anchor: tuple[int, int]) -> tuple:
    """The pixels of (A, J, K) masks as runs along their rows, relative to the element `anchor`:
    (row, first column, one-past-last column) int32 arrays of all runs, mask after mask, and
    each mask's first run (A + 1 int64 bounds)."""
    inside = np.ascontiguousarray(np.asarray(masks) > 0)
    return _row_runs(inside, int(anchor[0]), int(anchor[1]))


@numba.njit(cache=True, nogil=True)
def _row_runs(inside, ar, ac):
    """`row_runs` of a boolean (A, J, K) stack: one scan counts the runs, a second lists them."""
    A, J, K = inside.shape
    n = 0
    for a in range(A):
        for r in range(J):
            for c in range(K):
                if inside[a, r, c] and (c == 0 or not inside[a, r, c - 1]):
                    n += 1
    row, first, stop = np.empty(n, np.int32), np.empty(n, np.int32), np.empty(n, np.int32)
    bounds = np.empty(A + 1, np.int64)
    k = 0
    for a in range(A):
        bounds[a] = k
        for r in range(J):
            c = 0
            while c < K:
                if inside[a, r, c]:
                    c0 = c
                    while c < K and inside[a, r, c]:
                        c += 1
                    row[k], first[k], stop[k] = r - ar, c0 - ac, c - ac
                    k += 1
                else:
                    c += 1
    bounds[A] = k
    return row, first, stop, bounds


@dataclass
class Group:
    """An azimuth group of a class: which templates (`indices` into the class's list), their
    own Layout, and the group's screening template on the block grid of each scale."""

    indices: np.ndarray
    layout: Layout
    min_inside: float
    _screens: dict = field(default_factory=dict)     # scale -> (coarse mask, anchor)
    _spectra: dict = field(default_factory=dict)     # (scale, P, Q) -> spectrum
    _patches: dict = field(default_factory=dict)     # (P, Q) -> template spectra of a patch size

    def screen(self, scale: int) -> tuple[np.ndarray, tuple[int, int]]:
        """V: the blocks of a `scale` x `scale` grid that the union can touch from a window
        centre anywhere inside a block, as a 0/1 mask and the block holding the centre."""
        hit = self._screens.get(scale)
        if hit is None:
            ur, uc = self.layout.anchor
            rows, cols = np.nonzero(self.layout.union)
            sub = np.arange(scale)[:, None]
            block_r = (sub + (rows - ur)[None, :]) // scale            # (s, n): by sub-row of the centre
            block_c = (sub + (cols - uc)[None, :]) // scale            # (s, n): by sub-column
            vr = np.broadcast_to(block_r[:, None, :], (scale, scale, len(rows))).ravel()
            vc = np.broadcast_to(block_c[None, :, :], (scale, scale, len(rows))).ravel()
            r0, c0 = int(vr.min()), int(vc.min())
            mask = np.zeros((int(vr.max()) - r0 + 1, int(vc.max()) - c0 + 1), np.float32)
            mask[vr - r0, vc - c0] = 1
            hit = (mask, (-r0, -c0))
            self._screens[scale] = hit
        return hit

    def screen_extent(self, scale: int) -> tuple[int, int, int, int]:
        mask, (ar, ac) = self.screen(scale)
        return ar, mask.shape[0] - 1 - ar, ac, mask.shape[1] - 1 - ac

    def patch_spectra(self, shape: tuple[int, int]) -> np.ndarray:
        """(A, P, Q//2+1): each template's anchored spectrum at a patch FFT size (few sizes are
        used: patch sizes are rounded up, and the cache keeps the most recent eight)."""
        spec = self._patches.pop(shape, None)
        if spec is None:
            spec = np.stack([anchored_spectrum(m, (int(c[0]), int(c[1])), shape)
                             for m, c in zip(self.layout.masks, self.layout.centres)])
        self._patches[shape] = spec
        while len(self._patches) > 8:
            self._patches.pop(next(iter(self._patches)))
        return spec

    def screen_spectrum(self, scale: int, shape: tuple[int, int]) -> np.ndarray:
        key = (scale, *shape)
        spec = self._spectra.get(key)
        if spec is None:
            mask, anchor = self.screen(scale)
            spec = anchored_spectrum(mask, anchor, shape)
            self._spectra[key] = spec
        return spec


@dataclass
class ClassLayout:
    """All of a class's templates (`full`), their azimuth groups (`group_indices`; each group's
    own Layout in `groups`, laid out on first use: only the thesis statistic's screen searches
    by group), and what the contrast search derives from them by key (its azimuth runs'
    proxies, the runs along rows of template subsets), made on first use."""

    full: Layout
    group_indices: list
    derived: dict = field(default_factory=dict)

    @cached_property
    def groups(self) -> list:
        out = []
        for idx in self.group_indices:
            sub = layout_of([self.full.masks[a] for a in idx])
            out.append(Group(indices=np.array(idx, np.int64), layout=sub, min_inside=float(sub.inside.min())))
        return out


def anchored_spectrum(mask: np.ndarray, anchor: tuple[int, int], shape: tuple[int, int]) -> np.ndarray:
    """conj(rfft2) of `mask` zero-padded to `shape` and rolled so `anchor` sits at (0, 0).

    With it, irfft2(rfft2(Xz, shape) * spectrum)[i, q] = sum_(u,v) Xz[i + u - ar, q + v - ac]
    mask[u, v]: the correlation at window centre (i, q), no shift or copy afterwards. It does not
    wrap as long as P >= M + max(ar, J - 1 - ar) (and likewise for columns), Xz being zero-padded.
    """
    P, Q = shape
    J, K = mask.shape
    placed = np.zeros((P, Q), np.float32)
    placed[:J, :K] = mask
    placed = np.roll(placed, (-anchor[0], -anchor[1]), axis=(0, 1))
    return np.conj(sfft.rfft2(placed))


def _embed_columns(arrays, centres, anchor, canvas, dtype) -> np.ndarray:
    """(Ju*Ku, A) C-contiguous: array a (J_a x K_a, None: nothing) embedded in the canvas so that
    its window centre centres[a] falls on `anchor`, as column a; bool: where it is > 0."""
    (up, left), (ju, ku) = anchor, canvas
    out = np.zeros((len(arrays), ju, ku), dtype)
    for a, m in enumerate(arrays):
        if m is None:
            continue
        r0, c0 = up - int(centres[a, 0]), left - int(centres[a, 1])
        out[a, r0:r0 + m.shape[0], c0:c0 + m.shape[1]] = (m > 0) if dtype is bool else m
    return np.ascontiguousarray(out.reshape(len(arrays), -1).T)


def mask_iou(a, b) -> float:
    """Intersection over union of two silhouettes placed in one frame, each given as (mask, its
    centre element (row, col) in the mask, the frame pixel that element lies on)."""
    boxes = []
    for mask, centre, at in (a, b):
        m = np.asarray(mask) > 0
        boxes.append((m, int(at[0]) - int(centre[0]), int(at[1]) - int(centre[1])))
    r0, c0 = min(t for _, t, _ in boxes), min(l for _, _, l in boxes)
    r1, c1 = max(t + m.shape[0] for m, t, _ in boxes), max(l + m.shape[1] for m, _, l in boxes)
    canvas = np.zeros((2, r1 - r0, c1 - c0), bool)
    for k, (m, t, l) in enumerate(boxes):
        canvas[k, t - r0:t - r0 + m.shape[0], l - c0:l - c0 + m.shape[1]] = m
    union = int(np.count_nonzero(canvas[0] | canvas[1]))
    return float(np.count_nonzero(canvas[0] & canvas[1]) / union) if union else 0.0


def layout_of(masks, tops=None) -> Layout:
    """The Layout of these template masks (and their top regions: Template.top, or None)."""
    masks = [np.ascontiguousarray(m, dtype=np.float32) for m in masks]
    tops = [None] * len(masks) if tops is None else list(tops)
    shapes = np.array([m.shape for m in masks], dtype=np.int64)
    centres = np.array([window_centre(J, K) for J, K in shapes], dtype=np.int64).reshape(-1, 2)
    up, left = centres.max(axis=0)
    down, right = (shapes - 1 - centres).max(axis=0)
    ju, ku = int(up + down + 1), int(left + right + 1)
    embedded = _embed_columns(masks, centres, (up, left), (ju, ku), np.float32)
    kept_tops = [None] * len(masks)
    top_inside = np.zeros(len(masks), np.float64)
    for a, m in enumerate(masks):
        t = tops[a]
        if t is not None and t.sum() < m.sum():
            kept_tops[a] = t = np.ascontiguousarray(t)
            top_inside[a] = t.sum(dtype=np.float64)
    return Layout(masks=masks, shapes=shapes, centres=centres,
                  inside=np.array([m.sum(dtype=np.float64) for m in masks]),
                  anchor=(int(up), int(left)), canvas=(ju, ku), union=embedded.max(axis=1).reshape(ju, ku),
                  matrix=embedded > 0,
                  # no top region at all (an azimuth group's layout): no tops to keep
                  tops=kept_tops if top_inside.any() else None,
                  top_inside=top_inside)


def azimuth_groups(layout: Layout, ratio: float = GROUP_RATIO) -> list[list[int]]:
    """Agglomerative grouping of a layout's templates: repeatedly merge the two groups whose
    merged union is smallest relative to their smallest silhouette, while that ratio <= `ratio`."""
    inside = np.ascontiguousarray(layout.matrix.T > 0)          # (G, Ju*Ku)
    words = np.packbits(inside, axis=1)
    words = np.ascontiguousarray(np.pad(words, ((0, 0), (0, -words.shape[1] % 8)))).view(np.uint64)  # 64 px a word
    owner = _merge_groups(words, layout.inside.astype(np.float64), float(ratio))
    groups: dict = {}
    for a, g in enumerate(owner):
        groups.setdefault(int(g), []).append(a)
    return sorted(groups.values())


@numba.njit(cache=True, nogil=True)
def _popcount(x):
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return (x * np.uint64(0x0101010101010101)) >> np.uint64(56)


@numba.njit(cache=True, nogil=True)
def _shared(words, i, k):
    """Pixels the bit sets of rows i and k of `words` share."""
    n = 0
    for w in range(words.shape[1]):
        n += _popcount(words[i, w] & words[k, w])
    return n


@numba.njit(cache=True, nogil=True)
def _merge_groups(words, mins, ratio):
    """`azimuth_groups`' merges on the unions as bit sets: each template's group (the index of
    its group's first template). Merged groups stay in place and the absorbed one is marked
    gone; the survivors keep their order, so the first smallest ratio in row order is the pair
    the matrix of survivors alone would give."""
    G = words.shape[0]
    common = np.empty((G, G), np.int64)
    for i in range(G):
        for k in range(i, G):
            common[i, k] = common[k, i] = _shared(words, i, k)
    counts = np.diag(common).copy()
    mins = mins.copy()
    owner = np.arange(G)
    gone = np.zeros(G, np.bool_)
    for _ in range(G - 1):
        best, bi, bj = np.inf, -1, -1
        for i in range(G):
            if gone[i]:
                continue
            for j in range(i + 1, G):
                if not gone[j]:
                    merged = (counts[i] + counts[j] - common[i, j]) / min(mins[i], mins[j])
                    if merged < best:
                        best, bi, bj = merged, i, j
        if bi < 0 or best > ratio:
            break
        words[bi] |= words[bj]
        mins[bi] = min(mins[bi], mins[bj])
        gone[bj] = True
        for a in range(G):
            if owner[a] == bj:
                owner[a] = bi
        for k in range(G):
            common[bi, k] = common[k, bi] = _shared(words, bi, k)
        counts[bi] = common[bi, bi]
    return owner


def class_layout(masks, tops=None) -> ClassLayout:
    """The ClassLayout of these template masks (and top regions): all of them and their azimuth groups."""
    full = layout_of(masks, tops)
    return ClassLayout(full=full, group_indices=azimuth_groups(full, GROUP_RATIO))


class LayoutCache:
    """ClassLayouts by an explicit key: the `layout_key` a TemplateBank puts in the meta of every
    ClassTemplates it hands out, (the bank's serial number, its ViewKey, the class id). One key
    means one rendering of one class for one quantised view, so the layout made from its masks
    serves every frame that view recurs (the ClassTemplates around it are fresh each lookup,
    with that frame's azimuth labels and thresholds). The bank's templates bring their own slot
    (meta `layout_slot`, a dict of the bank's entry): the layout is kept there, so it and the
    caches the search hangs on it live as long as the bank keeps the view, not longer (a view
    dropped and rendered again, as a climbing UAV's are, would otherwise leave its layouts here).
    Keyed templates without a slot (made by hand) are kept here, least recently used out;
    ClassTemplates without a key get a layout made from their masks anew on each call."""

    def __init__(self, capacity: int = 384):
        self.capacity = capacity
        self._items: OrderedDict = OrderedDict()

    def get(self, ct: ClassTemplates) -> ClassLayout:
        masks, tops = [t.mask for t in ct.templates], [t.top for t in ct.templates]
        meta = ct.meta if isinstance(ct.meta, dict) else {}
        key = meta.get("layout_key")
        if key is None:
            return class_layout(masks, tops)
        slot = meta.get("layout_slot")
        items = self._items if slot is None else slot
        hit = items.get(key)
        # the key names a rendering; a layout made from other arrays (the view rendered again
        # after the bank let it go) is made anew
        if hit is not None and len(hit.full.masks) == len(masks) and all(
                a is b for a, b in zip(hit.full.masks, masks)):
            if slot is None:
                self._items.move_to_end(key)
            return hit
        layout = class_layout(masks, tops)
        items[key] = layout
        if slot is None:
            while len(self._items) > self.capacity:
                self._items.popitem(last=False)
        return layout


LAYOUTS = LayoutCache()


@dataclass
class PreparedClass:
    """One class as searched in one call: its cached ClassLayout, this call's template labels
    (offsets, azimuths) and the second metric's windows (each silhouette inside a border of
    `margins[a]` zero pixels, so T' has pixels even where the silhouette fills its box)."""

    layout: ClassLayout
    offsets: np.ndarray         # (A, 2) d_row, d_col: window centre to footprint centre
    azimuths: np.ndarray        # (A,)
    margins: np.ndarray         # (A,) int
    #: (A,) each template's Template.surface (None for templates made by hand)
    surfaces: tuple = ()

    @property
    def masks(self):
        return self.layout.full.masks

    @property
    def shapes(self):
        return self.layout.full.shapes

    @property
    def centres(self):
        return self.layout.full.centres

    @property
    def inside(self):
        return self.layout.full.inside

    @property
    def windows(self) -> np.ndarray:
        """(A, 2) J, K of the second metric's windows (silhouette box plus margins)."""
        return self.shapes + 2 * self.margins[:, None]

    @property
    def outside(self) -> np.ndarray:
        """(A,) |T'| of the second metric's windows."""
        return self.windows.prod(axis=1) - self.inside

    @property
    def count(self) -> int:
        return len(self.masks)


def prepare(ct: ClassTemplates, margin: float = 0.0) -> PreparedClass:
    """A class ready to search; `margin` = border of the second metric's window as a fraction of
    the silhouette box's mean side (J + K) / 2, rounded up (0: the template as given)."""
    layout = LAYOUTS.get(ct)
    half_sides = layout.full.shapes.sum(axis=1) / 2.0
    margins = np.ceil(margin * half_sides - 1e-9).astype(np.int64) if margin > 0 \
        else np.zeros(len(half_sides), np.int64)
    return PreparedClass(
        layout=layout,
        offsets=np.array([t.offset for t in ct.templates], dtype=np.float64).reshape(-1, 2),
        azimuths=np.array([t.azimuth for t in ct.templates], dtype=np.float64),
        margins=margins, surfaces=tuple(t.surface for t in ct.templates))


@dataclass
class SearchImage:
    """One image as the search sees it (one polarity): X, its mean, X padded with that mean far
    enough for every window of the classes searched, and the binarisation of the second metric."""

    X: np.ndarray               # float32 M x N in [0, 1]
    mean: float
    pad: tuple[int, int, int, int]  # up, down, left, right
    padded: np.ndarray
    binarize: float             # T of X-bar(T)
    binary_mean: float          # mean of X-bar: the padding value of its windows
    fft_shape: tuple[int, int]  # (P, Q): real-FFT fast lengths that never wrap (anchored_spectrum)

    @classmethod
    def build(cls, X: np.ndarray, preps: list[PreparedClass], binarize: float) -> "SearchImage":
        M, N = X.shape
        canvas = np.array([p.layout.full.extent for p in preps]).max(axis=0)
        up, down, left, right = (int(e) for e in canvas)
        for p in preps:     # the second metric's windows reach a margin beyond their silhouette
            sh, ce, m = p.shapes, p.centres, p.margins
            up, left = max(up, int((ce[:, 0] + m).max())), max(left, int((ce[:, 1] + m).max()))
            down = max(down, int((sh[:, 0] - 1 - ce[:, 0] + m).max()))
            right = max(right, int((sh[:, 1] - 1 - ce[:, 1] + m).max()))
        mean = float(X.mean(dtype=np.float64))
        padded = np.empty((M + up + down, N + left + right), np.float32)
        padded[:up], padded[up + M:], padded[up:up + M, :left], padded[up:up + M, left + N:] = mean, mean, mean, mean
        padded[up:up + M, left:left + N] = X
        (cu, cd, cl, cr) = (int(e) for e in canvas)
        shape = (sfft.next_fast_len(M + max(cu, cd), real=True),
                 sfft.next_fast_len(N + max(cl, cr), real=True))
        binary_mean = float(np.count_nonzero(X >= binarize)) / X.size
        return cls(X, mean, (up, down, left, right), padded, float(binarize), binary_mean, shape)

    def windows(self, layout: Layout, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """(n, Ju*Ku) canvas windows of the mean-padded X at window centres (rows, cols)."""
        (ur, uc), (ju, ku) = layout.anchor, layout.canvas
        view = sliding_window_view(self.padded, (ju, ku))
        return view[rows + (self.pad[0] - ur), cols + (self.pad[2] - uc)].reshape(len(rows), ju * ku)


def evaluate_layout(img: SearchImage, layout: Layout, flat: np.ndarray):
    """z1 of every template of `layout` at the window centres `flat` (indices into X.ravel()):
    (best template index, its z1) per centre; ties go to the lower template index."""
    n = len(flat)
    best_a = np.zeros(n, np.int64)
    best_z = np.zeros(n, np.float32)
    N = img.X.shape[1]
    inv_inside = (1.0 / layout.inside).astype(np.float32)
    weights = layout.weights
    step = max(1, GATHER_BYTES // (4 * weights.shape[0]))
    for s in range(0, n, step):
        idx = flat[s:s + step]
        z = img.windows(layout, idx // N, idx % N) @ weights
        z *= inv_inside
        a = np.argmax(z, axis=1)
        best_a[s:s + step] = a
        best_z[s:s + step] = z[np.arange(len(idx)), a]
    return best_a, best_z


def evaluate_first(img: SearchImage, prep: PreparedClass, flats: list):
    """Best template and its z1 at window centres, evaluating each azimuth group's templates at
    that group's centres (`flats[g]`, flat indices). Returns (centres, template index, z1) over
    the union of the centres, sorted; ties go to the lower template index."""
    groups = prep.layout.groups
    nonempty = [f for f in flats if len(f)]
    centres = np.unique(np.concatenate(nonempty)) if nonempty else np.zeros(0, np.int64)
    best_a = np.zeros(len(centres), np.int64)
    best_z = np.full(len(centres), -np.inf, np.float32)
    for group, flat in zip(groups, flats):
        if not len(flat):
            continue
        local, z = evaluate_layout(img, group.layout, flat)
        a = group.indices[local]
        pos = np.searchsorted(centres, flat)
        better = (z > best_z[pos]) | ((z == best_z[pos]) & (a < best_a[pos]))
        best_z[pos[better]] = z[better]
        best_a[pos[better]] = a[better]
    return centres, best_a, best_z


def evaluate_second(img: SearchImage, prep: PreparedClass, rows, cols, a_idx) -> np.ndarray:
    """z2 = 1 - C(X-bar, T_a') / |T_a'| of template a_idx[k] (inside its margin) at window centre
    (rows[k], cols[k]); window pixels outside the image take the mean of X-bar (the thesis'
    windowing). 1 where |T_a'| = 0."""
    M, N = img.X.shape
    up, _, left, _ = img.pad
    outside = prep.outside
    out = np.ones(len(rows), np.float32)
    for k, (i, q, a) in enumerate(zip(rows, cols, a_idx)):
        if outside[a] == 0:
            continue
        J, K = prep.shapes[a]
        m = int(prep.margins[a])
        r0, c0 = int(i - prep.centres[a, 0] - m), int(q - prep.centres[a, 1] - m)
        win = img.padded[r0 + up:r0 + up + J + 2 * m, c0 + left:c0 + left + K + 2 * m]
        binary = (win >= img.binarize).astype(np.float32)
        rr, cc = np.arange(r0, r0 + J + 2 * m), np.arange(c0, c0 + K + 2 * m)
        beyond = ~(((rr >= 0) & (rr < M))[:, None] & ((cc >= 0) & (cc < N))[None, :])
        binary[beyond] = img.binary_mean
        inner = binary[m:m + J, m:m + K]
        bright_outside = float(binary.sum(dtype=np.float64) - (inner * prep.masks[a]).sum(dtype=np.float64))
        out[k] = 1 - bright_outside / outside[a]
    return out


def image_spectrum(Z: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """rfft2 of a zero-padded float32 image at the search's FFT size."""
    return sfft.rfft2(Z, s=shape)


def exhaustive_candidates(img: SearchImage, prep: PreparedClass, t1: float, spectrum: np.ndarray) -> list:
    """Window centres (flat indices) where some template's z1 reaches t1 (less FFT slack), from
    the frequency-domain z1 of every template at every pixel (eq. 2.3 with mean padding), given
    to every azimuth group. `spectrum` = image_spectrum(X - mean)."""
    full = prep.layout.full
    M, N = img.X.shape
    best = np.full((M, N), -np.inf, np.float32)
    for a, mask in enumerate(full.masks):
        corr = sfft.irfft2(spectrum * anchored_spectrum(mask, tuple(full.centres[a]), img.fft_shape),
                           s=img.fft_shape, overwrite_x=True)[:M, :N]
        z1 = (corr + np.float32(img.mean * full.inside[a])) * np.float32(1.0 / full.inside[a])
        np.maximum(best, z1, out=best)
    flat = np.flatnonzero(best >= t1 - FFT_SLACK)
    return [flat] * len(prep.layout.groups)


@dataclass
class Screen:
    """The fast screen's image: block sums B of Y = max(X - c, 0) (padded with
    max(mean - c, 0)), their spectrum, and the block grid's geometry."""

    offset: float               # c
    scale: int                  # s
    block_pad: float            # s^2 max(mean - c, 0): B's value outside the image
    blocks: tuple[int, int]     # Mc, Nc
    fft_shape: tuple[int, int]
    spectrum: np.ndarray        # rfft2(B - block_pad)

    @classmethod
    def build(cls, img: SearchImage, preps: list[PreparedClass], offset: float, scale: int) -> "Screen":
        M, N = img.X.shape
        s = int(scale)
        mc, nc = -(-M // s), -(-N // s)
        pad = max(img.mean - offset, 0.0)
        y = np.empty((mc * s, nc * s), np.float32)
        y[M:], y[:M, N:] = pad, pad                 # the last partial blocks reach outside X
        core = y[:M, :N]
        np.subtract(img.X, np.float32(offset), out=core)
        np.maximum(core, np.float32(0), out=core)
        if s == 1:
            blocks = y
        else:
            blocks = y[0::s, 0::s].copy()           # strided adds: far faster than reshape().sum()
            for r in range(s):
                for c in range(s):
                    if r or c:
                        blocks += y[r::s, c::s]
        ext = np.array([g.screen_extent(s) for p in preps for g in p.layout.groups]).max(axis=0)
        shape = (sfft.next_fast_len(mc + int(max(ext[0], ext[1])), real=True),
                 sfft.next_fast_len(nc + int(max(ext[2], ext[3])), real=True))
        block_pad = float(s * s * pad)
        spectrum = sfft.rfft2(blocks - np.float32(block_pad), s=shape)
        return cls(float(offset), s, block_pad, (mc, nc), shape, spectrum)


def screen_level(t1_min: float, fraction: float) -> float:
    """The ground offset c of the fast screen: `fraction` of the smallest t1 searched."""
    return float(fraction) * float(t1_min)


def fast_candidates(img: SearchImage, prep: PreparedClass, t1: float, screen: Screen, x_spectrum,
                    fallback: bool = True) -> list:
    """Per azimuth group, the window centres (flat indices) whose block passes the group's bound
    C(B, V_g) >= (t1 - c) min_(a in g) |T_a| (module docstring). When the screen leaves too many
    centres to evaluate cheaply, the class's exhaustive candidates are returned instead
    (`x_spectrum()` gives the spectrum of X - mean); `fallback=False` returns the screen's own."""
    M, N = img.X.shape
    mc, nc = screen.blocks
    s = screen.scale
    sub = np.arange(s)
    flats, work = [], 0.0
    for group in prep.layout.groups:
        mask, _ = group.screen(s)
        corr = sfft.irfft2(screen.spectrum * group.screen_spectrum(s, screen.fft_shape),
                           s=screen.fft_shape, overwrite_x=True)[:mc, :nc]
        count = float(mask.sum())
        need = (t1 - screen.offset) * group.min_inside - screen.block_pad * count \
            - FFT_SLACK * s * s * count
        cells = np.flatnonzero(corr >= np.float32(need))
        if s == 1:
            flat = cells
        else:
            rows = ((cells // nc) * s)[:, None, None] + sub[None, :, None]
            cols = ((cells % nc) * s)[:, None, None] + sub[None, None, :]
            rows, cols = np.broadcast_arrays(rows, cols)
            inside = (rows < M) & (cols < N)
            flat = (rows[inside] * N + cols[inside]).astype(np.int64)
        flats.append(flat)
        ju, ku = group.layout.canvas
        work += len(flat) * ju * ku
    P, Q = img.fft_shape
    if fallback and work > FALLBACK * P * Q * math.log2(P * Q):
        return exhaustive_candidates(img, prep, t1, x_spectrum())
    return [refine_by_patch(img, group, flat, t1) for group, flat in zip(prep.layout.groups, flats)]


def refine_by_patch(img: SearchImage, group: Group, flat: np.ndarray, t1: float) -> np.ndarray:
    """The window centres of `flat` where some template of the group has z1 >= t1 (less FFT
    slack), computed by one patch FFT over their bounding box, when that is cheaper than
    evaluating the group's templates at every one of them (a dense blob under a large canvas:
    an elongated target). Otherwise `flat` as it is. Either way the exact values come from
    `evaluate_first` afterwards; this only drops centres that cannot be in S1."""
    n = len(flat)
    if n < 64:
        return flat
    layout = group.layout
    N = img.X.shape[1]
    rows, cols = flat // N, flat % N
    r0, r1, c0, c1 = int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(cols.max()) + 1
    (ur, uc), (ju, ku) = layout.anchor, layout.canvas
    h, w = r1 - r0, c1 - c0
    # patch sizes rounded up to multiples of 16 so a few FFT sizes (and cached spectra) recur
    P = sfft.next_fast_len(-(-(h + ju - 1) // 16) * 16, real=True)
    Q = sfft.next_fast_len(-(-(w + ku - 1) // 16) * 16, real=True)
    A = len(layout.masks)
    # the two costs in the same units (calibrated on this machine: ~0.3 ns each, single core)
    if (A + 1) * P * Q * math.log2(P * Q) >= n * ju * ku * (1 + A / 4):
        return flat
    up, _, left, _ = img.pad
    patch = img.padded[r0 - ur + up:r1 - ur + up + ju - 1, c0 - uc + left:c1 - uc + left + ku - 1]
    corr = sfft.irfft2(sfft.rfft2(patch, s=(P, Q))[None] * group.patch_spectra((P, Q)),
                       s=(P, Q), axes=(-2, -1))
    # the correlation of template a at window centre (i, q) sits at (i - r0 + ur, q - c0 + uc)
    z1 = corr[:, ur:ur + h, uc:uc + w] * (1.0 / layout.inside).astype(np.float32)[:, None, None]
    best = z1.max(axis=0)
    return flat[best[rows - r0, cols - c0] >= np.float32(t1 - FFT_SLACK)]


def correlate_anchored(X: np.ndarray, mask: np.ndarray, anchor: tuple[int, int]) -> np.ndarray:
    """Mean-padded correlation (eq. 2.2 computed as eq. 2.3) of X with a mask of any size whose
    window centre is `anchor`: sum over the mask of X's window (padded with X's mean) at every
    pixel. Unlike `operators.correlate_fft` the mask may exceed the image (a margin can)."""
    M, N = X.shape
    J, K = mask.shape
    mean = float(X.mean(dtype=np.float64))
    shape = (sfft.next_fast_len(M + max(anchor[0], J - 1 - anchor[0]), real=True),
             sfft.next_fast_len(N + max(anchor[1], K - 1 - anchor[1]), real=True))
    spec = sfft.rfft2((X - mean).astype(np.float32), s=shape) * anchored_spectrum(mask, anchor, shape)
    return sfft.irfft2(spec, s=shape)[:M, :N] + np.float32(mean * float(mask.sum(dtype=np.float64)))
