"""Joining the slices of one continuous surface additively (beyond the paper; issue 12).

Eq 22 puts every layer *under* the ones before it: ``C += (1 − α_a) C_k``. That is right where a
nearer layer occludes a farther one, and wrong where two layers hold neighbouring slices of one
surface (a floor, a sphere cut by a seam), which do not occlude each other: a lens sees, at a
pixel near the seam, the share ``a_f`` of its disc that falls on the front slice and the share
``a_b`` on the back one, ``C = a_f F_f + a_b F_b``, and the blurred layers are exactly
``C_f = a_f F_f`` and ``C_b = a_b F_b`` (eq 3's disc, per layer). "Over" gives
``C_f + (1 − a_f) C_b``: a crack ``a_f a_b`` through which what lies behind the surface shows, and
once the slices are narrower than the blur (σ halved: every disc covers three slices or more) the
front slices weigh ever more.

Here, where a layer's content continues the surface of the layer before it (a mask the caller
makes, :class:`app.shoot.fidelity.SurfaceJoinMasks`), it is *added* with the transmittance that
lay in front of the surface, ``T_s = 1 − α_a`` before the surface's first slice:
``C += T_s C_k``, ``α_a += T_s α_k``. The surface's own coverage ``S`` (what its slices added to
``α_a``) is taken out of the accumulated alpha before the layer's "under" and put back after, so
that any "under" kernel does the addition (``1 − (α_a − S) = T_s``). Where the coverages of the
slices sum past 1 (camera noise, a slice's dissolve), the accumulators are scaled back to
``α_a = 1``: the picture stays the weighted mean (eq 23) and later layers get no negative share.
"""

from __future__ import annotations

import numpy as np

from app.errors import InvalidParameterError


def _box(mask: np.ndarray):
    """The rows and columns (two slices) that hold every set pixel of ``mask``, or None."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return None
    return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)


class SurfaceJoin:
    """The coverage ``S`` and premultiplied colour of the surface that the last layer added to
    (H×W, per pixel), carried from layer to layer. Call :meth:`before` and :meth:`after` around
    each layer's "under", front to back, on the blend's own accumulators (changed in place), and
    read the picture through :meth:`closed`. Dense work is kept to the masks' bounding boxes
    (the work after a shot's last capture counts)."""

    def __init__(self, height: int, width: int):
        self.shape = (int(height), int(width))
        self.surface_alpha = np.zeros(self.shape, np.float32)
        self.surface_colour = np.zeros((*self.shape, 3), np.float32)
        self.cover = np.zeros(self.shape, np.float32)    # the least coverage of the surface joined here
        self._cover_box = None
        self._mask = self._box = self._transmit = None

    def before(self, acc_colour: np.ndarray, acc_alpha: np.ndarray, mask, cover=None) -> None:
        """Before a layer's "under": ``mask`` (H×W, 1 where the layer continues the surface of the
        layer before it, 0 elsewhere; None: nowhere); ``cover`` (H×W, 0..1, within ``mask``): the
        least share of the blur disc that the surface covers there (1 a disc's radius away from its
        silhouettes; 0: no bound), which its slices together must reach."""
        if acc_alpha.shape != self.shape:
            raise InvalidParameterError(f"accumulated alpha must be {self.shape}, got {acc_alpha.shape}")
        joined = None if mask is None else np.asarray(mask, np.float32) > 0.5
        if joined is not None and joined.shape != self.shape:
            raise InvalidParameterError(f"a surface-join mask must be {self.shape}, got {joined.shape}")
        box = None if joined is None else _box(joined)
        # A surface that this layer does not continue is complete: its least coverage where known.
        if self._cover_box is not None:
            ending = self.cover[self._cover_box] > 0
            if joined is not None:
                ending &= ~joined[self._cover_box]
            self._close(acc_colour, acc_alpha, self._cover_box, ending)
            self.cover[self._cover_box] = 0.0
            self._cover_box = None
        self._mask, self._box = joined, box
        if box is None:
            self._mask = None
            self.surface_alpha[...] = 0.0
            self.surface_colour[...] = 0.0
        else:
            self.surface_alpha *= joined
            self.surface_colour *= joined[..., None]
            self.cover[box] = np.where(joined[box], 1.0 if cover is None else np.asarray(cover, np.float32)[box], 0.0)
            self._cover_box = box
            acc_alpha[box] -= self.surface_alpha[box]
        # The share the layer's "under" gives it: T_s where it is joined, 1 − α_a elsewhere.
        self._transmit = 1.0 - acc_alpha

    def after(self, acc_colour: np.ndarray, acc_alpha: np.ndarray, colour: np.ndarray, alpha: np.ndarray) -> None:
        """After the layer's "under" of ``(colour, alpha)`` (the layer's premultiplied pair): the
        surface's coverage back into ``acc_alpha``; where the slices' coverages sum past 1 (they
        overlap: a slice's spill beside the blur of a nearer one, camera noise), the nearer keep
        their share and this layer adds only what is left ("over" where the surface is opaque)."""
        if self._transmit is None:
            raise InvalidParameterError("SurfaceJoin.after without before")
        added_alpha = self._transmit * alpha
        added_colour = self._transmit[..., None] * colour
        box = self._box
        if box is not None:
            acc_alpha[box] += self.surface_alpha[box]
            a = acc_alpha[box]
            over = a > 1.0
            if over.any():
                before = a - added_alpha[box]
                factor = np.where(over, (1.0 - before) / np.maximum(added_alpha[box], 1e-6), 1.0).astype(np.float32)
                acc_colour[box] -= added_colour[box] * (1.0 - factor)[..., None]
                added_colour[box] *= factor[..., None]
                added_alpha[box] *= factor
                np.minimum(a, 1.0, out=a)
        # What this layer added is the surface's from now on, for a layer that continues it.
        self.surface_alpha += added_alpha
        self.surface_colour += added_colour
        self._transmit = None

    def _close(self, acc_colour, acc_alpha, box, where) -> None:
        """Scale the surface's share up to its least coverage ``cover × T_s`` (``T_s = 1 − (α_a −
        S)``) at ``where`` (a bool map of ``box``), never down: where the blurs of the slices
        differ (a sharp slice beside a blurred one) their sum falls short of the surface's coverage
        by a crack."""
        if not where.any():
            return
        s = self.surface_alpha[box]
        a = acc_alpha[box]
        t = (1.0 - (a - s)) * self.cover[box]
        factor = np.where(where & (s > 1e-3), np.maximum(t / np.maximum(s, 1e-3), 1.0), 1.0).astype(np.float32)
        acc_colour[box] += self.surface_colour[box] * (factor - 1.0)[..., None]
        acc_alpha[box] = np.minimum(a + s * (factor - 1.0), 1.0)

    def closed(self, acc_colour: np.ndarray, acc_alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The accumulators as they are once every open surface is complete (copies where any is
        open; the accumulators themselves otherwise): for the picture after the last layer."""
        if self._cover_box is None:
            return acc_colour, acc_alpha
        colour, alpha = acc_colour.copy(), acc_alpha.copy()
        self._close(colour, alpha, self._cover_box, self.cover[self._cover_box] > 0)
        return colour, alpha


__all__ = ["SurfaceJoin"]
